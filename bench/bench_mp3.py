"""MP3 benchmarks (issue 8): success IQM with 95% bootstrap CIs over seeds, at a stated
env-step budget, one JSON line per figure; each figure is a ratio against a same-run baseline.

Each (figure, method, seed) is one job, so the runs of a figure can be spread over time and
cores; a job writes ``<out>/<figure>/<method>_s<seed>.json`` (final evaluation + learning curve):

    python bench/bench_mp3.py run box_pushing_dense mp3bb --seed 1 --steps 1e7 [--eval-every 50]
    python bench/bench_mp3.py run box_pushing_dense mp3bb --seed 0 --existing RUN_DIR   # import a past run
    python bench/bench_mp3.py run box_pushing_dense mp3bb --seed 1 --steps 2e7 --extend  # continue a job
    python bench/bench_mp3.py summarize box_pushing_dense [--steps 1e7] [--energy-png out.png]
    python bench/bench_mp3.py all reach_sparse --steps 3e5          # every job, then summarize
    python bench/bench_mp3.py switch-eval RUN/checkpoints/latest.safetensors   # goal-switch transfer
    python bench/bench_mp3.py eval CHECKPOINT --episodes 100 --seed 12345       # own task, other contexts
    python bench/bench_mp3.py reacher-eval reacher_sparse   # dense score of stored reacher jobs

Figures and methods:
- ``reach_sparse``: mp3bb vs step-based ppo and trpl on reach with the temporally sparse reward
  (thesis chapter 4: episodic learning keeps working where step-based methods degrade). Ratio:
  MP3-BB IQM success / the better step-based IQM success (nan when all are 0).
- ``box_pushing_dense`` / ``box_pushing_sparse``: mp3bb and mp3 (table B.2 configs) vs step-based
  ppo; ratio MP3-BB / PPO.
- ``goal_switch``: mp3 vs mp3bb on box pushing with a goal switch at 20 % of the episode; ratio
  MP3 / MP3-BB.
- ``reach_dense``: MP3-BB alone (the dense half of the energy plot).
- ``reacher_dense`` / ``reacher_sparse``: mp3bb vs step-based ppo on Gymnasium's Reacher-v5
  (issue 22 item 3; sparse = sparse_sum on both sides). No success flag: ``run`` adds
  ``reacher_eval`` (dense return and final fingertip distance on 100 resets shared by all jobs)
  and ``summarize`` reports those; ratio MP3-BB / PPO of the IQMs (``reacher-eval FIGURE``
  scores jobs stored without it).
- ``reacher5_dense`` / ``reacher5_sparse``: the same on the five-joint reacher of
  ``trpl_ros.sim.reacher5`` (thesis appendix B.2.1; sparse = the thesis' reward at the last step,
  with the step value in the step-based observation), scored the same way on its dense env.
``summarize box_pushing_dense --energy-png F`` (or ``reach_sparse``) also draws energy vs final
position error of the MP3-BB runs on the dense and the temporally sparse reward (thesis fig.
4.4c) from both figures' stored results.

Budgets are env steps per run; a run stops at the first iteration that reaches them. Success is
the final evaluation (deterministic mean action / weights, 20 fixed contexts); with
``summarize --steps`` a longer run is read at the last evaluation of its curve within the budget.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from trpl_ros.sim.mp3_wiring import build_trainer, resume_trainer  # noqa: E402
from trpl_ros.learning.config import apply_overrides  # noqa: E402
from trpl_ros.learning.config import load_config  # noqa: E402
from trpl_ros.learning.mp3_config import load_mp3_config  # noqa: E402
from trpl_ros.learning.trainers.onpolicy import Trainer  # noqa: E402

import trpl_ros.sim  # noqa: E402,F401  (registers the Gymnasium ids)

CFG = ROOT / "config" / "experiments"
COMMON = ["trainer.progress_bar=false", "trainer.tensorboard=false", "trainer.checkpoint_every=0"]
_REACH_STEP = ["env.num_envs=16", "trainer.samples_per_iteration=4096", "algorithm.num_minibatches=8",
               "trainer.eval_episodes=20"]
_BOX_ENV = {"dense": "trpl_ros/PandaBoxPushingDense-v0", "sparse": "trpl_ros/PandaBoxPushingTemporalSparse-v0"}
_SWITCH = ["task.name=box_pushing_goal_switch"]
# Reacher-v5 (issue 22 item 3): the sparse reward is sparse_sum on both sides (0 until the last
# step, which gets the episode's summed dense reward), so every evaluation return is the dense one.
_REACHER_ENV = {"dense": "Reacher-v5", "sparse": "trpl_ros/ReacherSparse-v5"}
_REACHER_MP = {"dense": "dense", "sparse": "sparse_sum"}
# The five-joint reacher (thesis B.2.1) has both rewards built in: MP3-BB keeps env.reward dense
# (the env's own reward) and picks the env; PPO's sparse env also observes the step value.
_REACHER5_ENV = {"dense": "trpl_ros/Reacher5-v0", "sparse": "trpl_ros/Reacher5Sparse-v0"}
# 8 envs of 256 steps per 2048-sample iteration (the config's 1 env x 2048): the same PPO update,
# collection about 5x cheaper (measured: 1.6 vs 4.7 CPU-s per iteration on this machine).
_REACHER_STEP = ["env.num_envs=8"]

# figure -> method -> (kind, config file, extra overrides); kind "mp3" or a step-based env id
JOBS: dict[str, dict[str, tuple[str, str, list[str]]]] = {
    "reach_dense": {"mp3bb": ("mp3", "mp3bb_reach.yaml", ["task.name=reach_dense"])},
    "reach_sparse": {"mp3bb": ("mp3", "mp3bb_reach.yaml", ["task.name=reach_sparse"]),
                     "ppo": ("trpl_ros/PandaReachSparse-v0", "ppo_reach.yaml", _REACH_STEP),
                     "trpl": ("trpl_ros/PandaReachSparse-v0", "trpl_reach.yaml", _REACH_STEP)},
    **{f"box_pushing_{r}": {"mp3bb": ("mp3", f"mp3bb_box_pushing_{r}.yaml", []),
                            "mp3": ("mp3", f"mp3_box_pushing_{r}.yaml", []),
                            "ppo": (_BOX_ENV[r], "ppo_box_pushing.yaml", [])} for r in ("dense", "sparse")},
    "goal_switch": {"mp3": ("mp3", "mp3_box_pushing_dense.yaml", _SWITCH),
                    "mp3bb": ("mp3", "mp3bb_box_pushing_dense.yaml", _SWITCH)},
    **{f"reacher_{r}": {"mp3bb": ("mp3", "mp3bb_reacher.yaml", [f"env.reward={_REACHER_MP[r]}"]),
                        "ppo": (_REACHER_ENV[r], "ppo_reacher_sparse.yaml", _REACHER_STEP)} for r in ("dense", "sparse")},
    **{f"reacher5_{r}": {"mp3bb": ("mp3", "mp3bb_reacher5.yaml", [f"env.id={_REACHER5_ENV[r]}"]),
                         "ppo": (_REACHER5_ENV[r], "ppo_reacher_sparse.yaml", _REACHER_STEP)} for r in ("dense", "sparse")},
}
# figure -> (subject, baselines) of the ratio
RATIOS = {"reach_dense": ("mp3bb", []), "reach_sparse": ("mp3bb", ["ppo", "trpl"]), "box_pushing_dense": ("mp3bb", ["ppo"]),
          "box_pushing_sparse": ("mp3bb", ["ppo"]), "goal_switch": ("mp3", ["mp3bb"]),
          "reacher_dense": ("mp3bb", ["ppo"]), "reacher_sparse": ("mp3bb", ["ppo"]),
          "reacher5_dense": ("mp3bb", ["ppo"]), "reacher5_sparse": ("mp3bb", ["ppo"])}
# Scored by return and final distance (summarize_reacher), each on the dense env of its family:
# figure -> the env of reacher_eval's episodes.
REACHER = {"reacher_dense": "Reacher-v5", "reacher_sparse": "Reacher-v5",
           "reacher5_dense": "trpl_ros/Reacher5-v0", "reacher5_sparse": "trpl_ros/Reacher5-v0"}
DEFAULT_STEPS = {"reach_dense": 3e5, "reach_sparse": 3e5, "box_pushing_dense": 2e7, "box_pushing_sparse": 2e7, "goal_switch": 2e7,
                 "reacher_dense": 2e5, "reacher_sparse": 2e5,
                 "reacher5_dense": 5e5, "reacher5_sparse": 5e5}


def iqm_ci(scores: np.ndarray, reps: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """IQM of ``scores`` [runs] and its 95% percentile-bootstrap CI over runs.

    rliable's ``aggregate_iqm`` (a 25 % trimmed mean); the bootstrap is written out here
    because ``rliable.library`` fails to import with the pinned plotting stack.
    """
    from rliable import metrics

    scores = np.asarray(scores, float)
    if scores.size and np.all(scores == scores[0]):  # every resample is the same runs: no spread
        return float(scores[0]), float(scores[0]), float(scores[0])
    rng = np.random.default_rng(seed)
    boot = [metrics.aggregate_iqm(rng.choice(scores, scores.size)[:, None]) for _ in range(reps)]
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return float(metrics.aggregate_iqm(scores[:, None])), float(lo), float(hi)


def _evals(metrics: dict) -> dict:
    return {k: float(v) for k, v in metrics.items() if k.startswith("eval/")}


def train_job(figure: str, method: str, seed: int, budget: int, out: Path, eval_every: int,
              previous: dict | None = None, overrides: list[str] = (), label: str | None = None,
              checkpoint: Path | None = None, on_progress=None, workers: int = 1) -> dict:
    """Train one run until ``budget`` env steps; final evaluation + the curve of periodic ones.

    The run's state is saved to ``checkpoint`` (default ``out/final.safetensors``) at every
    curve evaluation and at the end, and ``on_progress(result)`` receives the partial result
    (``"complete": false``) each time, so a job cut off by the end of a session continues with
    ``--extend`` from its last evaluation. With ``previous`` (an earlier result of the same job)
    training continues from that checkpoint and the curves are joined. ``overrides`` are extra
    ``key=value`` config settings (an ablation variant, stored in the result as ``label``).
    ``workers``: rollout worker processes of an MP job (new or extended); episode i keeps its
    seed whatever the count, so it changes the wall time, not the numbers.
    """
    kind, config, extra = JOBS[figure][method]
    checkpoint = Path(checkpoint or Path(out) / "final.safetensors")
    if previous is not None:
        path = Path(previous.get("checkpoint", ""))
        if not path.is_file():
            raise SystemExit(f"--extend: {figure}/{method}/s{seed} has no checkpoint to continue from ({path})")
        settings = [f"trainer.eval_every={eval_every}"] + ([f"task.num_workers={workers}"] if kind == "mp3" else [])
        edit = lambda data: apply_overrides(data, settings)  # noqa: E731
        trainer = (resume_trainer(path, edit, default_callbacks=False) if kind == "mp3" else
                   Trainer.from_checkpoint(path, config_edit=edit, default_callbacks=False))
        overrides = previous.get("overrides", list(overrides))
    else:
        cfg_overrides = COMMON + [f"seed={seed}", f"trainer.out_dir={out}", f"trainer.eval_every={eval_every}",
                                  *extra, *overrides]
        if kind == "mp3":
            trainer = build_trainer(load_mp3_config(CFG / config, cfg_overrides + [f"task.num_workers={workers}"]),
                                    default_callbacks=False)
        else:
            trainer = Trainer(load_config(CFG / config, cfg_overrides + [f"env.id={kind}"]), default_callbacks=False)
    t0 = time.perf_counter()
    wall0 = float((previous or {}).get("wall_s", 0.0))
    curve = [c for c in (previous or {}).get("curve", [])[:-1]]  # its last point is the final evaluation
    base = {"figure": figure, "method": label or method, "job_method": method, "overrides": list(overrides),
            "seed": seed}

    def result(final: dict, complete: bool) -> dict:
        return {**base, "env_steps": trainer.env_steps, "wall_s": time.perf_counter() - t0 + wall0,
                "final": final, "curve": curve, "checkpoint": str(checkpoint), "complete": complete}

    try:
        while trainer.env_steps < budget:
            metrics = trainer.train_iteration()
            if "eval/success_rate" in metrics:
                curve.append({"env_steps": trainer.env_steps, **_evals(metrics)})
                print(json.dumps({"job": f"{figure}/{label or method}/s{seed}", **curve[-1]}), file=sys.stderr,
                      flush=True)
                if on_progress is not None:
                    checkpoint.parent.mkdir(parents=True, exist_ok=True)
                    trainer.save(checkpoint)
                    curve.append(curve[-1])  # the partial result's "final" point, dropped by --extend
                    on_progress(result(_evals(metrics), False))
                    curve.pop()
        final = _evals(trainer.evaluate())
        checkpoint.parent.mkdir(parents=True, exist_ok=True)
        trainer.save(checkpoint)
    finally:
        trainer.close()
    curve.append({"env_steps": trainer.env_steps, **final})
    return result(final, True)


def import_job(figure: str, method: str, seed: int, run_dir: Path) -> dict:
    """A job result from a past training run's ``progress.csv`` (its periodic evaluations)."""
    with open(run_dir / "progress.csv") as f:
        rows = [r for r in csv.DictReader(f) if r.get("eval/success_rate")]
    if not rows:
        raise SystemExit(f"{run_dir}/progress.csv has no evaluations; train with trainer.eval_every > 0")
    curve = [{"env_steps": int(float(r["env_steps"])),
              **{k: float(v) for k, v in r.items() if k.startswith("eval/") and v not in ("", None)}} for r in rows]
    return {"figure": figure, "method": method, "seed": seed, "env_steps": curve[-1]["env_steps"],
            "wall_s": float("nan"), "final": {k: v for k, v in curve[-1].items() if k != "env_steps"},
            "curve": curve, "imported_from": str(run_dir)}


def at_budget(result: dict, budget: int | None) -> dict:
    """The evaluation of ``result`` at ``budget``: the last curve point within it (or the final)."""
    if budget is None:
        return {"env_steps": result["env_steps"], **result["final"]}
    points = [c for c in result["curve"] if c["env_steps"] <= budget]
    if not points:
        raise SystemExit(f"{result['figure']}/{result['method']}/s{result['seed']}: no evaluation within "
                         f"{budget:.3g} env steps (first at {result['curve'][0]['env_steps']})")
    return points[-1]


def load_results(out: Path, figure: str) -> dict[str, list[dict]]:
    runs: dict[str, list[dict]] = {}
    for path in sorted((out / figure).glob("*_s*.json")):
        result = json.loads(path.read_text())
        runs.setdefault(result["method"], []).append(result)
    return runs


def steps_to(result: dict, threshold: float, budget: int | None) -> int | None:
    """Env steps of the first curve evaluation with success >= ``threshold`` (within ``budget``)."""
    return next((c["env_steps"] for c in result["curve"]
                 if c["eval/success_rate"] >= threshold and (budget is None or c["env_steps"] <= budget)), None)


def summarize(figure: str, runs: dict[str, list[dict]], budget: int | None, threshold: float = 0.8) -> dict:
    subject, baseline = RATIOS[figure]
    methods = {}
    for method, results in runs.items():
        points = [at_budget(r, budget) for r in results]
        success = np.array([p["eval/success_rate"] for p in points])
        iqm, lo, hi = iqm_ci(success)
        mean = lambda key: float(np.mean([p.get(key, np.nan) for p in points]))  # noqa: E731
        methods[method] = {"success_iqm": iqm, "ci95": [lo, hi], "success_per_seed": success.tolist(),
                           "seeds": [r["seed"] for r in results],
                           "env_steps_per_seed": [p["env_steps"] for p in points],
                           f"steps_to_success_{threshold:g}": [steps_to(r, threshold, budget) for r in results],
                           # step-based evaluations report neither (nan there)
                           "final_position_error_m": mean("eval/final_position_error_m"),
                           "energy_mean": mean("eval/energy_mean"), "jerk_rms_rad_s3": mean("eval/jerk_rms"),
                           "return_mean": mean("eval/return_mean")}
    present = [m for m in baseline if m in methods]
    base = max((methods[m]["success_iqm"] for m in present), default=float("nan"))
    top = methods[subject]["success_iqm"] if subject in methods else float("nan")
    ratio = top / base if base > 0 else (float("inf") if top > 0 and present else float("nan"))
    return {"figure": f"{figure}_{subject}_vs_{'_'.join(baseline)}", "env_step_budget": budget,
            "ratio": ratio, "ratio_of": f"{subject} / best of {present} (success IQM)", "methods": methods}


REACHER_EVAL_SEED = 2026  # episode i of a reacher_eval resets with mp_wrapper.episode_seed(2026, i)


def _fingertip_distance(env) -> float:
    """Reacher's fingertip-to-target distance (m), the quantity its reward_dist penalizes."""
    u = env.unwrapped
    return float(np.linalg.norm(u.get_body_com("fingertip") - u.get_body_com("target")))


def _target(env) -> list[float]:
    """The target x, y (m): the last two qpos entries (its two slide joints) in both reachers."""
    return env.unwrapped.data.qpos[-2:].tolist()


def _dense_reward(reward: float, info: dict) -> float:
    """The dense reward of a reacher step whatever reward the env hands out: the five-joint
    reacher's sparse env reports ``reward_ctrl`` (-tau_t) and ``distance`` (d) in every step's
    info, and its dense reward is -tau_t - d; Reacher-v5 is scored on its own (dense) reward."""
    return info["reward_ctrl"] - info["distance"] if "distance" in info else reward


def reacher_eval(result: dict, episodes: int = 100, seed: int = REACHER_EVAL_SEED) -> dict:
    """The stored checkpoint of a reacher job scored on its family's dense env (``REACHER``:
    Reacher-v5, or the dense five-joint reacher), deterministically (mean action / mean weights),
    on ``episodes`` resets that are the same for every job: episode i resets with
    ``mp_wrapper.episode_seed(seed, i)`` (same target, same start pose for MP3-BB and PPO,
    whatever reward they were trained on). A step-based policy runs in the env it was trained on
    when that observes more than the dense one (the five-joint sparse env's step value; the same
    physics and resets) and is scored with ``_dense_reward``.

    Returns the dense return (sum of the per-step dense rewards) and the fingertip-to-target
    distance after the last of the 50 steps, per episode and averaged, and the targets.
    """
    import gymnasium as gym
    import torch

    from trpl_ros.learning.algorithms.mp3 import SegmentSampler
    from trpl_ros.learning.checkpoint import load_checkpoint
    from trpl_ros.learning.mp3_skill import skill_from_parts
    from trpl_ros.learning.trainers.onpolicy import clip_to_box
    from trpl_ros.sim.mp3_wiring import experiment_config
    from trpl_ros.sim.mp_wrapper import GymMPEpisodes, episode_seed

    path = Path(result["checkpoint"])
    dense_env = REACHER[result["figure"]]
    kind = JOBS[result["figure"]][result.get("job_method", result["method"])][0]
    returns, distances, targets = [], [], []
    if kind == "mp3":
        tensors, meta = load_checkpoint(path)
        cfg = experiment_config(apply_overrides(dict(meta["config"]), ["env.reward=dense", f"env.id={dense_env}"]))
        skill = skill_from_parts(tensors, meta, str(path))
        source = GymMPEpisodes.from_config(cfg)
        try:
            mean = SegmentSampler(skill.policy, skill.meta["horizon"], skill.replan_every, skill.meta["append_phase"],
                                  None, True, update_normalizer=False)
            trace = source.trace(mean, skill.mp, episodes, seed)
            returns = trace.dense_rewards.sum(axis=1).tolist()
            for env in source._envs[:episodes]:  # each still holds its episode's last state
                distances.append(_fingertip_distance(env))
                targets.append(_target(env))
        finally:
            source.close()
    else:
        trainer = Trainer.from_checkpoint(path, default_callbacks=False)
        policy = trainer.policy
        trainer.close()
        env, trained_env = gym.make(dense_env), gym.make(kind)
        if trained_env.observation_space.shape != env.observation_space.shape:
            env, trained_env = trained_env, env
        trained_env.close()
        try:
            for i in range(episodes):
                obs, _ = env.reset(seed=episode_seed(seed, i))
                total, done = 0.0, False
                while not done:
                    with torch.no_grad():
                        action = policy.mode(torch.as_tensor(np.asarray(obs)[None], dtype=torch.float32))
                    obs, reward, terminated, truncated, info = env.step(clip_to_box(action, env.action_space)[0])
                    total += float(_dense_reward(reward, info))
                    done = terminated or truncated
                returns.append(total)
                distances.append(_fingertip_distance(env))
                targets.append(_target(env))
        finally:
            env.close()
    return {"env": dense_env, "reward": "dense", "episodes": episodes, "seed": seed,
            "return_mean": float(np.mean(returns)), "final_distance_m_mean": float(np.mean(distances)),
            "returns": returns, "final_distance_m": distances, "targets": targets}


def reacher_zero_action(episodes: int = 100, seed: int = REACHER_EVAL_SEED, env_id: str = "Reacher-v5") -> dict:
    """The reference of an arm that never moves: action 0 on ``reacher_eval``'s resets of
    ``env_id`` (dense return, final fingertip distance). A policy that scores like this has not
    learned to reach."""
    import gymnasium as gym

    from trpl_ros.sim.mp_wrapper import episode_seed

    env = gym.make(env_id)
    returns, distances = [], []
    try:
        zero = np.zeros(env.action_space.shape, env.action_space.dtype)
        for i in range(episodes):
            env.reset(seed=episode_seed(seed, i))
            total, done = 0.0, False
            while not done:
                _, reward, terminated, truncated, info = env.step(zero)
                total, done = total + float(_dense_reward(reward, info)), terminated or truncated
            returns.append(total)
            distances.append(_fingertip_distance(env))
    finally:
        env.close()
    return {"episodes": episodes, "return_mean": float(np.mean(returns)), "final_distance_m_mean": float(np.mean(distances))}


def summarize_reacher(figure: str, runs: dict[str, list[dict]]) -> dict:
    """Reacher has no success flag: IQM and 95% CI over seeds of the dense evaluation return
    (``reacher_eval``: the same 100 resets for every job) and of the final fingertip distance,
    beside the training run's own final evaluation (20 episodes of the reward it was trained on:
    sparse_sum's return equals the dense return), and the zero-action reference on the same resets.
    Jobs still running (``"complete": false``) are left out and listed in ``incomplete_skipped``.
    Ratios MP3-BB / PPO of both IQMs (returns are negative costs and distances errors, so below 1
    means MP3-BB is better on both); ``ratios_vs`` has them against every other method stored
    (e.g. a PPO variant such as ``ppo-g099``)."""
    subject, (baseline,) = RATIOS[figure]
    incomplete = {m: sorted(r["seed"] for r in rs if not r.get("complete", True)) for m, rs in runs.items()}
    runs = {m: [r for r in rs if r.get("complete", True)] for m, rs in runs.items()}
    methods = {}
    for method, results in runs.items():
        if not results:
            continue
        results = sorted(results, key=lambda r: r["seed"])
        missing = [r["seed"] for r in results if "reacher_eval" not in r]
        if missing:
            raise SystemExit(f"{figure}/{method}: seeds {missing} have no reacher_eval; run "
                             f"`bench/bench_mp3.py reacher-eval {figure}` first")
        ret = np.array([r["reacher_eval"]["return_mean"] for r in results])
        dist = np.array([r["reacher_eval"]["final_distance_m_mean"] for r in results])
        own = np.array([r["final"]["eval/return_mean"] for r in results])
        (ri, rlo, rhi), (di, dlo, dhi), (oi, olo, ohi) = iqm_ci(ret), iqm_ci(dist), iqm_ci(own)
        methods[method] = {"seeds": [r["seed"] for r in results], "env_steps_per_seed": [r["env_steps"] for r in results],
                           "dense_return_iqm": ri, "dense_return_ci95": [rlo, rhi], "dense_return_per_seed": ret.tolist(),
                           "final_distance_m_iqm": di, "final_distance_m_ci95": [dlo, dhi],
                           "final_distance_m_per_seed": dist.tolist(),
                           "train_eval_return_iqm": oi, "train_eval_return_ci95": [olo, ohi],
                           "train_eval_return_per_seed": own.tolist(),
                           "wall_s_per_seed": [round(r.get("wall_s", float("nan")), 1) for r in results]}
    episodes = sorted({r["reacher_eval"]["episodes"] for rs in runs.values() for r in rs})
    ratio = lambda key: (methods[subject][key] / methods[baseline][key]  # noqa: E731
                         if subject in methods and baseline in methods else float("nan"))
    return {"figure": f"{figure}_{subject}_vs_{baseline}", "ratio": ratio("dense_return_iqm"),
            "ratio_of": f"{subject} / {baseline} dense-return IQM (negative returns: < 1 = {subject} better)",
            "ratio_final_distance": ratio("final_distance_m_iqm"),
            "ratios_vs": {m: {"dense_return": methods[subject]["dense_return_iqm"] / v["dense_return_iqm"],
                              "final_distance": methods[subject]["final_distance_m_iqm"] / v["final_distance_m_iqm"]}
                          for m, v in methods.items() if m != subject and subject in methods},
            "eval_episodes": episodes, "zero_action": reacher_zero_action(max(episodes), env_id=REACHER[figure]), "methods": methods,
            "incomplete_skipped": {m: seeds for m, seeds in incomplete.items() if seeds}}


def energy_png(out: Path, budget: int | None, path: Path, family: str) -> dict:
    """Energy vs final position error of MP3-BB trained on the dense vs the temporally sparse
    reward of ``family`` (reach or box_pushing), per seed (thesis fig. 4.4c)."""
    from trpl_ros.learning.plots import plot_energy_vs_precision

    points, summary = {}, {}
    for reward in ("dense", "sparse"):
        results = load_results(out, f"{family}_{reward}").get("mp3bb", [])
        if not results:
            continue
        evals = [at_budget(r, budget) for r in results]
        energy = [e["eval/energy_mean"] for e in evals]
        error = [e["eval/final_position_error_m"] for e in evals]
        points[f"MP3-BB {reward} ({len(evals)} seeds)"] = (energy, error)
        summary[reward] = {"energy_mean": float(np.mean(energy)), "final_position_error_m": float(np.mean(error)),
                           "success_per_seed": [e["eval/success_rate"] for e in evals]}
    if not points:
        raise SystemExit(f"no MP3-BB results for {family}_dense / {family}_sparse under {out}")
    plot_energy_vs_precision(points, path, f"{family.replace('_', ' ')}, MP3-BB: energy vs precision")
    ratio = (summary["sparse"]["energy_mean"] / summary["dense"]["energy_mean"]
             if len(summary) == 2 else float("nan"))
    return {"figure": f"{family}_energy_sparse_over_dense", "env_step_budget": budget, "ratio": ratio,
            "png": str(path), **summary}


def curves_png(out: Path, figure: str, path: Path, methods: list[str] | None = None) -> dict:
    """Success and final box/goal error against env steps for every stored job of ``figure``
    (one line per seed, one colour per method); marks the 0.8 success line."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = load_results(out, figure)
    chosen = [m for m in (methods or sorted(runs)) if m in runs]
    if not chosen:
        raise SystemExit(f"no results for {methods or 'any method'} under {out / figure}")
    fig, (ax_s, ax_e) = plt.subplots(1, 2, figsize=(11, 4.2))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    summary = {}
    for colour, method in zip(colours, chosen):
        for i, result in enumerate(sorted(runs[method], key=lambda r: r["seed"])):
            steps = np.array([c["env_steps"] for c in result["curve"]]) / 1e6
            label = f"{method} ({len(runs[method])} seed{'s' * (len(runs[method]) > 1)})" if i == 0 else None
            ax_s.plot(steps, [c["eval/success_rate"] for c in result["curve"]], color=colour, lw=1.2, label=label)
            ax_e.plot(steps, [100 * c["eval/final_position_error_m"] for c in result["curve"]], color=colour, lw=1.2)
        summary[method] = {"seeds": [r["seed"] for r in runs[method]],
                           "env_steps": [r["env_steps"] for r in runs[method]]}
    ax_s.axhline(0.8, color="grey", ls=":", lw=1)
    ax_s.set(xlabel="env steps (millions)", ylabel="success rate (20 fixed contexts)", ylim=(-0.02, 1.02),
             title=f"{figure.replace('_', ' ')}: success")
    ax_e.set(xlabel="env steps (millions)", ylabel="final box position error (cm)", yscale="log",
             title="final position error")
    ax_e.axhline(5.0, color="grey", ls=":", lw=1)  # the 5 cm success radius
    plain = matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}")
    ax_e.yaxis.set_major_formatter(plain)
    ax_e.yaxis.set_minor_formatter(plain)
    ax_s.legend(fontsize=8, loc="upper left")
    for ax in (ax_s, ax_e):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"figure": f"{figure}_curves", "png": str(path), "methods": summary}


def _skill_for_eval(path: Path):
    """The experiment config, skill and metadata of checkpoint ``path``, and a function giving the
    config for a task evaluated in this process (``num_workers=0``): what ``own_eval`` and
    ``switch_eval`` share."""
    import dataclasses

    from trpl_ros.learning.checkpoint import load_checkpoint
    from trpl_ros.learning.mp3_skill import skill_from_parts
    from trpl_ros.sim.mp3_wiring import experiment_config

    tensors, meta = load_checkpoint(path)
    cfg = experiment_config(meta["config"])
    skill = skill_from_parts(tensors, meta, str(path))

    def in_process(task: str):
        return dataclasses.replace(cfg, task=dataclasses.replace(cfg.task, name=task, num_workers=0))

    return cfg, skill, meta, in_process


def own_eval(path: Path, episodes: int, seed: int) -> dict:
    """A checkpoint on its own task: ``episodes`` mean-weight episodes whose contexts come from
    ``seed`` (not the run's seed: the curve's 20 evaluation contexts are the ones it was
    selected on), in this process. One line ``eval_episodes`` with the ``eval/*`` metrics."""
    from trpl_ros.sim.mp3_wiring import evaluate_skill

    cfg, skill, meta, in_process = _skill_for_eval(path)
    return {"figure": "eval_episodes", "checkpoint": str(path), "task": cfg.task.name,
            "env_steps": meta.get("env_steps"), "episodes": episodes, "eval_seed": seed,
            **evaluate_skill(in_process(cfg.task.name), skill, episodes, seed)}


def switch_eval(path: Path, episodes: int, tasks: list[str] | None = None) -> dict:
    """A box-pushing skill evaluated on its own task and with the goal switch (same contexts):
    the ratio goal-switch success / own-task success says how much of the skill survives a goal
    that moves after 20 % of the episode (an MP3-BB skill cannot react; thesis sec. 4.4).
    ``tasks`` replaces the second task (e.g. ``reach_dense`` for a skill trained on
    ``reach_sparse``: the same skill scored by another reward); the ratio is then of the last."""
    from trpl_ros.sim.mp3_wiring import evaluate_skill

    cfg, skill, meta, in_process = _skill_for_eval(path)
    others = tasks or ["box_pushing_goal_switch"]
    out = {task: evaluate_skill(in_process(task), skill, episodes, cfg.seed) for task in [cfg.task.name, *others]}
    own, other = out[cfg.task.name]["eval/success_rate"], out[others[-1]]["eval/success_rate"]
    return {"figure": "goal_switch_transfer" if tasks is None else "task_transfer", "checkpoint": str(path),
            "trained_on": cfg.task.name, "replan_every": cfg.task.replan_every, "iteration": meta.get("iteration"),
            "env_steps": meta.get("env_steps"), "episodes": episodes,
            "ratio": other / own if own > 0 else float("nan"), "ratio_of": f"{others[-1]} success / own-task success",
            **{f"{task}/{k.split('/')[1]}": v for task, m in out.items() for k, v in m.items()}}


def throughput(config: str, iterations: int, workers: int, eval_every: int, repeats: int) -> list[dict]:
    """End-to-end ``train`` throughput against rollout-only throughput, same run, same settings.

    Rollout-only: the iteration's episodes alone (``SegmentSampler`` of the current policy +
    ``RolloutPool.run``, what ``bench/bench_rollout.py`` times). End to end: ``train_iteration``
    (collection, update, the evaluation when due, as ``train`` runs it).
    The two alternate in blocks of ``iterations`` so load drifts hit both; one JSON line each
    for the collection, update and evaluation shares and the ratio.
    """
    from trpl_ros.learning.trainers.onpolicy import derived_seeds

    cfg = load_mp3_config(CFG / config, COMMON + ["trainer.out_dir=/tmp/bench_mp3_throughput",
                                                  f"trainer.eval_every={eval_every}", f"task.num_workers={workers}"])
    trainer = build_trainer(cfg, default_callbacks=False)
    rows = []
    try:
        trainer.train_iteration()  # warm-up: worker start, first allocations
        rollout_s = train_s = 0.0
        rollout_steps = train_steps = 0
        parts = {"time/collect_s": 0.0, "time/update_s": 0.0}
        for _ in range(repeats):
            t0 = time.perf_counter()
            for i in range(iterations):
                seed = derived_seeds(cfg.seed, 7, i, n=1)[0]
                batch = trainer.rollouts.run(trainer.sampler(), trainer.mp, trainer.episodes_per_iteration, seed)
                rollout_steps += int(np.sum(batch.lengths))
            rollout_s += time.perf_counter() - t0
            t0 = time.perf_counter()
            for _ in range(iterations):
                before = trainer.env_steps
                metrics = trainer.train_iteration()
                train_steps += trainer.env_steps - before
                for key in parts:
                    parts[key] += metrics[key]
            train_s += time.perf_counter() - t0
        eval_s = train_s - sum(parts.values())
        rollout_rate, train_rate = rollout_steps / rollout_s, train_steps / train_s
        rows.append({"figure": "mp3_train_throughput", "config": config, "workers": workers,
                     "eval_every": eval_every, "iterations": iterations * repeats,
                     "rollout_env_steps_per_s": rollout_rate, "train_env_steps_per_s": train_rate,
                     "ratio": train_rate / rollout_rate, "ratio_of": "end-to-end train / rollout-only env steps per s",
                     "share_collect": parts["time/collect_s"] / train_s, "share_update": parts["time/update_s"] / train_s,
                     "share_eval": eval_s / train_s, "minutes_per_2e7_steps": 2e7 / train_rate / 60})
    finally:
        trainer.close()
    return rows


def main() -> int:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    run_p = sub.add_parser("run", help="train (or import) one (figure, method, seed) job")
    run_p.add_argument("figure", choices=list(JOBS))
    run_p.add_argument("method")
    run_p.add_argument("--seed", type=int, default=0)
    run_p.add_argument("--existing", type=Path, default=None, help="import this run dir instead of training")
    run_p.add_argument("--extend", action="store_true",
                       help="continue the stored job from its final checkpoint up to --steps")
    run_p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                       help="config override of an ablation variant (repeatable; needs --variant)")
    run_p.add_argument("--variant", default=None,
                       help="name of the variant: stored as <method>-<variant>_s<seed>.json")
    all_p = sub.add_parser("all", help="every method and seed of a figure, then summarize")
    all_p.add_argument("figure", choices=list(JOBS))
    all_p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    all_p.add_argument("--success-threshold", type=float, default=0.8)
    sum_p = sub.add_parser("summarize", help="one JSON line from the stored jobs of a figure")
    sum_p.add_argument("figure", choices=list(JOBS))
    sum_p.add_argument("--energy-png", type=Path, default=None)
    sum_p.add_argument("--curves-png", type=Path, default=None,
                       help="also draw success and error vs env steps of the stored jobs")
    sum_p.add_argument("--methods", nargs="+", default=None, help="methods drawn by --curves-png")
    sum_p.add_argument("--success-threshold", type=float, default=0.8,
                       help="report each seed's env steps to its first evaluation at this success")
    for p in (run_p, all_p, sum_p):
        p.add_argument("--steps", type=float, default=None, help="env-step budget per run")
        p.add_argument("--out", type=Path, default=Path("bench/results/mp3"))
    for p in (run_p, all_p):
        p.add_argument("--eval-every", type=int, default=50, help="iterations between curve evaluations")
        p.add_argument("--reacher-episodes", type=int, default=100,
                       help="reacher figures: episodes of the dense reacher_eval of each finished job")
        p.add_argument("--workers", type=int, default=1,
                       help="rollout worker processes per MP job (one seed per core: 1; a job alone: the cores)")
    sw_p = sub.add_parser("switch-eval", help="evaluate a box-pushing checkpoint with and without the goal switch")
    sw_p.add_argument("checkpoint", type=Path)
    sw_p.add_argument("--episodes", type=int, default=40)
    sw_p.add_argument("--tasks", nargs="+", default=None,
                      help="evaluate on these tasks instead of box_pushing_goal_switch (e.g. reach_dense)")
    ev_p = sub.add_parser("eval", help="evaluate a checkpoint on its own task on other contexts")
    ev_p.add_argument("checkpoint", type=Path)
    ev_p.add_argument("--episodes", type=int, default=100)
    ev_p.add_argument("--seed", type=int, default=12345, help="seed of the evaluation contexts")
    re_p = sub.add_parser("reacher-eval", help="score a reacher figure's stored checkpoints on dense Reacher-v5")
    re_p.add_argument("figure", choices=[f for f in JOBS if f in REACHER])
    re_p.add_argument("--episodes", type=int, default=100)
    re_p.add_argument("--again", action="store_true", help="also re-score jobs that have a reacher_eval")
    re_p.add_argument("--out", type=Path, default=Path("bench/results/mp3"))
    tp_p = sub.add_parser("throughput", help="end-to-end train vs rollout-only env steps/s, same run")
    tp_p.add_argument("--config", default="mp3_box_pushing_dense.yaml")
    tp_p.add_argument("--iterations", type=int, default=25, help="iterations per block (one evaluation each)")
    tp_p.add_argument("--repeats", type=int, default=4, help="alternating blocks of each kind")
    tp_p.add_argument("--workers", type=int, default=2)
    tp_p.add_argument("--eval-every", type=int, default=25)
    args = ap.parse_args()
    if args.cmd == "throughput":
        for row in throughput(args.config, args.iterations, args.workers, args.eval_every, args.repeats):
            print(json.dumps(row), flush=True)
        return 0
    if args.cmd == "eval":
        print(json.dumps(own_eval(args.checkpoint, args.episodes, args.seed)), flush=True)
        return 0
    if args.cmd == "switch-eval":
        print(json.dumps(switch_eval(args.checkpoint, args.episodes, args.tasks)), flush=True)
        return 0
    if args.cmd == "reacher-eval":
        for path in sorted((args.out / args.figure).glob("*_s*.json")):
            result = json.loads(path.read_text())
            if "reacher_eval" in result and not args.again:
                continue
            result["reacher_eval"] = reacher_eval(result, args.episodes)
            result["reacher_eval"]["command"] = " ".join(["python", "bench/bench_mp3.py", *sys.argv[1:]])
            path.write_text(json.dumps(result, indent=1))
            print(json.dumps({"job": path.name, **{k: v for k, v in result["reacher_eval"].items()
                                                   if not isinstance(v, list)}}), flush=True)
        return 0
    budget = int(args.steps) if args.steps else None
    if args.cmd in ("run", "all"):
        methods = [args.method] if args.cmd == "run" else list(JOBS[args.figure])
        if args.cmd == "run" and args.method not in JOBS[args.figure]:
            ap.error(f"method: {args.figure} has {sorted(JOBS[args.figure])}, not {args.method!r}")
        seeds = [args.seed] if args.cmd == "run" else args.seeds
        variant = getattr(args, "variant", None)
        overrides = getattr(args, "overrides", [])
        if overrides and not variant:
            ap.error("--set: name the variant with --variant (its results must not pass for the table config)")
        for method in methods:
            label = f"{method}-{variant}" if variant else method
            for seed in seeds:
                dest = args.out / args.figure / f"{label}_s{seed}.json"
                dest.parent.mkdir(parents=True, exist_ok=True)
                if args.cmd == "run" and args.existing:
                    result = import_job(args.figure, method, seed, args.existing)
                else:
                    previous = json.loads(dest.read_text()) if args.cmd == "run" and args.extend else None
                    write = lambda r, dest=dest: dest.write_text(json.dumps(r, indent=1))  # noqa: E731
                    result = train_job(args.figure, method, seed, budget or int(DEFAULT_STEPS[args.figure]),
                                       Path("/tmp/bench_mp3_runs") / args.figure / f"{label}_s{seed}",
                                       args.eval_every, previous, overrides, label,
                                       args.out / args.figure / "checkpoints" / f"{label}_s{seed}.safetensors",
                                       write, args.workers)
                if args.figure in REACHER and result.get("complete", True):
                    result["reacher_eval"] = reacher_eval(result, args.reacher_episodes)
                result["command"] = " ".join(["python", "bench/bench_mp3.py", *sys.argv[1:]])
                dest.write_text(json.dumps(result, indent=1))
                print(json.dumps({"job": dest.name, "env_steps": result["env_steps"], **result["final"]}),
                      file=sys.stderr, flush=True)
        if args.cmd == "run":
            return 0
    runs = load_results(args.out, args.figure)
    if not runs:
        raise SystemExit(f"no results under {args.out / args.figure}; run the jobs first")
    if args.figure in REACHER:
        if args.cmd == "summarize" and budget is not None:
            raise SystemExit(f"summarize {args.figure}: --steps is not supported (reacher_eval scores the final checkpoint)")
        print(json.dumps(summarize_reacher(args.figure, runs)), flush=True)
        return 0
    print(json.dumps(summarize(args.figure, runs, budget, args.success_threshold)), flush=True)
    if args.cmd == "summarize" and args.curves_png:
        print(json.dumps(curves_png(args.out, args.figure, args.curves_png, args.methods)), flush=True)
    if args.cmd == "summarize" and args.energy_png:
        family = "box_pushing" if args.figure.startswith("box_pushing") else "reach"
        print(json.dumps(energy_png(args.out, budget, args.energy_png, family)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
