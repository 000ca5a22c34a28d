"""bench_mp3.py eval: a checkpoint scored on its own task, on contexts of another seed.

With the run's own seed and evaluation size the command must give back exactly the evaluation
the run logged when it saved the checkpoint (the same mean-weight episodes), and with another
seed other contexts.
"""

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "bench"))

import bench_mp3 as bench  # noqa: E402


def test_eval_with_the_runs_seed_gives_back_its_logged_evaluation(tmp_path):
    cfg = bench.load_mp3_config(bench.CFG / "mp3bb_reach.yaml", bench.COMMON + [
        "task.name=reach_sparse", "task.num_workers=0", "trainer.iterations=2", "trainer.samples_per_iteration=8",
        "trainer.eval_every=2", "trainer.eval_episodes=4", f"trainer.out_dir={tmp_path}", "seed=3"])
    trainer = bench.build_trainer(cfg, default_callbacks=False)
    try:
        trainer.train_iteration()
        logged = trainer.train_iteration()
        path = trainer.save(tmp_path / "ckpt.safetensors")
    finally:
        trainer.close()
    evals = {k: v for k, v in logged.items() if k.startswith("eval/")}
    assert "eval/success_rate" in evals
    same = bench.own_eval(path, 4, 3)
    assert (same["figure"], same["task"], same["episodes"], same["eval_seed"]) == ("eval_episodes", "reach_sparse", 4, 3)
    assert {k: same[k] for k in evals} == evals
    other = bench.own_eval(path, 4, 12345)
    assert other["eval/return_mean"] != evals["eval/return_mean"]
