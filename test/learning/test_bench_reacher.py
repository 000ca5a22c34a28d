"""Issue 22 item 3: the reacher_dense / reacher_sparse figures of bench/bench_mp3.py.

Reacher has no success flag, so the figure is scored by ``reacher_eval``: every job's checkpoint
on plain Reacher-v5 (the dense return) on the same resets. These tests run each method of the
sparse figure for two iterations and check that what lands on disk is complete and comparable.
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "bench"))

import bench_mp3 as bench  # noqa: E402

from trpl_ros.learning.config import load_config  # noqa: E402
from trpl_ros.learning.mp3_config import load_mp3_config  # noqa: E402


def test_each_reacher_figure_gives_both_methods_the_same_reward():
    for reward, env_id, mp_reward in (("dense", "Reacher-v5", "dense"),
                                      ("sparse", "trpl_ros/ReacherSparse-v5", "sparse_sum")):
        jobs = bench.JOBS[f"reacher_{reward}"]
        assert sorted(jobs) == ["mp3bb", "ppo"]
        kind, config, extra = jobs["mp3bb"]
        mp3 = load_mp3_config(bench.CFG / config, extra)
        assert kind == "mp3" and mp3.env.id == "Reacher-v5" and mp3.env.reward == mp_reward
        kind, config, extra = jobs["ppo"]
        ppo = load_config(bench.CFG / config, extra + [f"env.id={kind}"])
        assert ppo.env.id == env_id
        # the same update as the config's single env: only the collection is split
        assert ppo.trainer.samples_per_iteration == 2048 and ppo.env.num_envs == 8
        assert bench.RATIOS[f"reacher_{reward}"] == ("mp3bb", ["ppo"])


def _run(args: list[str], capsys) -> str:
    argv, sys.argv = sys.argv, ["bench_mp3.py", *args]
    try:
        assert bench.main() == 0
    finally:
        sys.argv = argv
    return capsys.readouterr().out


@pytest.fixture(scope="module")
def sparse_jobs(tmp_path_factory):
    """Two iterations of each method on reacher_sparse, stored under a temporary --out."""
    out = tmp_path_factory.mktemp("bench_reacher")
    for method, steps in (("mp3bb", 6400), ("ppo", 4096)):  # 2 x 64 episodes of 50 steps; 2 x 2048
        argv, sys.argv = sys.argv, ["bench_mp3.py", "run", "reacher_sparse", method, "--seed", "0", "--steps",
                                    str(steps), "--eval-every", "1", "--reacher-episodes", "12", "--out", str(out)]
        try:
            assert bench.main() == 0
        finally:
            sys.argv = argv
    return out


def test_a_tiny_reacher_job_writes_a_complete_scored_result(sparse_jobs):
    results = {m: json.loads((sparse_jobs / "reacher_sparse" / f"{m}_s0.json").read_text()) for m in ("mp3bb", "ppo")}
    for method, steps in (("mp3bb", 6400), ("ppo", 4096)):
        r = results[method]
        assert r["complete"] is True and r["env_steps"] == steps  # stops at the iteration that reaches the budget
        assert r["command"] == (f"python bench/bench_mp3.py run reacher_sparse {method} --seed 0 --steps {steps} "
                                f"--eval-every 1 --reacher-episodes 12 --out {sparse_jobs}")
        assert [c["env_steps"] for c in r["curve"]] == [steps // 2, steps, steps]  # 2 evaluations + the final one
        assert Path(r["checkpoint"]).is_file()
        e = r["reacher_eval"]
        assert (e["env"], e["reward"], e["episodes"]) == ("Reacher-v5", "dense", 12)
        assert len(e["returns"]) == len(e["final_distance_m"]) == len(e["targets"]) == 12
        assert e["return_mean"] == pytest.approx(np.mean(e["returns"]))
        d = np.array(e["final_distance_m"])
        assert np.all(d > 0) and np.all(d < 0.45)  # links 0.1 + 0.11 m, targets within 0.2 m
        assert np.all(np.array(e["returns"]) < 0)  # every dense step costs -distance - |a|^2
        assert np.all(np.linalg.norm(e["targets"], axis=1) < 0.2)
        assert len({tuple(t) for t in e["targets"]}) == 12
    # both methods are scored on the same resets
    assert results["mp3bb"]["reacher_eval"]["targets"] == results["ppo"]["reacher_eval"]["targets"]
    # and the score of a checkpoint is deterministic
    again = bench.reacher_eval(results["mp3bb"], episodes=5)
    assert again["returns"] == results["mp3bb"]["reacher_eval"]["returns"][:5]
    assert again["final_distance_m"] == results["mp3bb"]["reacher_eval"]["final_distance_m"][:5]


def test_the_reacher_summary_reports_return_distance_and_their_ratios(sparse_jobs, capsys):
    line = json.loads(_run(["summarize", "reacher_sparse", "--out", str(sparse_jobs)], capsys))
    results = {m: json.loads((sparse_jobs / "reacher_sparse" / f"{m}_s0.json").read_text()) for m in ("mp3bb", "ppo")}
    assert line["figure"] == "reacher_sparse_mp3bb_vs_ppo" and sorted(line["methods"]) == ["mp3bb", "ppo"]
    assert line["incomplete_skipped"] == {}
    for method, r in results.items():
        m = line["methods"][method]
        assert m["seeds"] == [0]
        assert m["dense_return_per_seed"] == [r["reacher_eval"]["return_mean"]]
        assert m["dense_return_iqm"] == pytest.approx(r["reacher_eval"]["return_mean"])
        assert m["final_distance_m_per_seed"] == [r["reacher_eval"]["final_distance_m_mean"]]
        assert m["train_eval_return_per_seed"] == [r["final"]["eval/return_mean"]]
    zero = line["zero_action"]  # an arm that holds still pays its distance at each of the 50 steps
    assert zero["episodes"] == 12 and zero["return_mean"] == pytest.approx(-50 * zero["final_distance_m_mean"], rel=0.02)
    assert zero == bench.reacher_zero_action(12)
    mp3, ppo = line["methods"]["mp3bb"], line["methods"]["ppo"]
    assert line["ratio"] == pytest.approx(mp3["dense_return_iqm"] / ppo["dense_return_iqm"])
    assert line["ratio_final_distance"] == pytest.approx(mp3["final_distance_m_iqm"] / ppo["final_distance_m_iqm"])
    assert line["ratios_vs"] == {"ppo": {"dense_return": line["ratio"], "final_distance": line["ratio_final_distance"]}}


def test_summarize_refuses_a_reacher_job_without_its_dense_score(sparse_jobs, tmp_path):
    figure = tmp_path / "reacher_sparse"
    figure.mkdir()
    r = json.loads((sparse_jobs / "reacher_sparse" / "ppo_s0.json").read_text())
    del r["reacher_eval"]
    (figure / "ppo_s0.json").write_text(json.dumps(r))
    with pytest.raises(SystemExit, match="reacher_sparse/ppo: seeds \\[0\\] have no reacher_eval"):
        bench.summarize_reacher("reacher_sparse", bench.load_results(tmp_path, "reacher_sparse"))


def test_summarize_leaves_out_a_job_that_is_still_running(sparse_jobs, tmp_path):
    figure = tmp_path / "reacher_sparse"
    figure.mkdir()
    for name in ("mp3bb_s0.json", "ppo_s0.json"):
        (figure / name).write_text((sparse_jobs / "reacher_sparse" / name).read_text())
    r = json.loads((sparse_jobs / "reacher_sparse" / "ppo_s0.json").read_text())
    del r["reacher_eval"]
    r.update(seed=1, complete=False)  # what on_progress stores mid-run
    (figure / "ppo_s1.json").write_text(json.dumps(r))
    line = bench.summarize_reacher("reacher_sparse", bench.load_results(tmp_path, "reacher_sparse"))
    assert line["methods"]["ppo"]["seeds"] == [0] and line["incomplete_skipped"] == {"ppo": [1]}


def test_the_five_joint_figures_train_on_the_thesis_rewards_and_score_on_the_dense_one():
    for reward, env_id in (("dense", "trpl_ros/Reacher5-v0"), ("sparse", "trpl_ros/Reacher5Sparse-v0")):
        figure = f"reacher5_{reward}"
        jobs = bench.JOBS[figure]
        kind, config, extra = jobs["mp3bb"]
        mp3 = load_mp3_config(bench.CFG / config, extra)
        # the env's own reward is the thesis' one: the wrapper must not replace it
        assert kind == "mp3" and mp3.env.id == env_id and mp3.env.reward == "dense"
        kind, config, extra = jobs["ppo"]
        assert load_config(bench.CFG / config, extra + [f"env.id={kind}"]).env.id == env_id
        assert bench.REACHER[figure] == "trpl_ros/Reacher5-v0" and bench.RATIOS[figure] == ("mp3bb", ["ppo"])


def test_the_dense_score_of_a_sparse_five_joint_step_is_the_dense_envs_reward():
    import gymnasium as gym

    dense, sparse = gym.make("trpl_ros/Reacher5-v0"), gym.make("trpl_ros/Reacher5Sparse-v0")
    rng = np.random.default_rng(0)
    try:
        dense.reset(seed=3)
        sparse.reset(seed=3)
        for t in range(50):
            a = rng.uniform(-1, 1, 5)
            _, r_dense, _, _, info_dense = dense.step(a)
            _, r_sparse, _, last, info_sparse = sparse.step(a)
            # the same physics: -|a|^2 - d exactly, whatever the sparse env paid at this step
            assert bench._dense_reward(r_sparse, info_sparse) == r_dense
            assert bench._dense_reward(r_dense, info_dense) == r_dense
            assert r_dense == pytest.approx(-np.sum(a ** 2) - info_dense["distance"], abs=1e-12)
        assert last
    finally:
        dense.close()
        sparse.close()
    zero = bench.reacher_zero_action(6, env_id="trpl_ros/Reacher5-v0")
    # a still arm pays its (constant) distance at each of the 50 steps
    assert zero["return_mean"] == pytest.approx(-50 * zero["final_distance_m_mean"], rel=0.02)
