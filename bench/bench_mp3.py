"""MP3 benchmarks (issue 8): success IQM with 95% bootstrap CIs over seeds, at a stated
env-step budget, one JSON line per figure; each figure is a ratio against a same-run baseline.

    python bench/bench_mp3.py reach_sparse [--steps 3e5] [--seeds 0 1 2]
    python bench/bench_mp3.py box_pushing_dense [--steps 2e7] [--seeds 0 1 2]
    python bench/bench_mp3.py goal_switch [--steps ...]

Figures:
- ``reach_sparse``: MP3-BB vs step-based PPO and TRPL on reach with the temporally sparse reward
  (thesis chapter 4: episodic learning keeps working where step-based methods degrade). Ratio:
  MP3-BB IQM success / the better step-based IQM success (nan when all are 0).
  Also writes the energy-vs-precision PNG (MP3-BB trained on dense vs sparse reward, thesis
  fig. 4.4c) when ``--energy-png`` is given.
- ``box_pushing_dense`` / ``box_pushing_sparse``: MP3-BB and MP3 (table B.2 configs) vs step-based PPO.
- ``goal_switch``: MP3 vs MP3-BB on box pushing with a goal switch at 20 % of the episode.

Budgets are env steps per run; a run stops at the first iteration that reaches them. Success
is the final evaluation (deterministic mean action / weights, 20 fixed contexts).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from trpl_ros.cli.mp3_wiring import build_trainer  # noqa: E402
from trpl_ros.learning.config import load_config  # noqa: E402
from trpl_ros.learning.mp3_config import load_mp3_config  # noqa: E402
from trpl_ros.learning.trainer import Trainer  # noqa: E402

import trpl_ros.sim  # noqa: E402,F401  (registers the Gymnasium ids)

CFG = ROOT / "config" / "experiments"
COMMON = ["trainer.progress_bar=false", "trainer.tensorboard=false", "trainer.eval_every=0",
          "trainer.checkpoint_every=0"]


def iqm_ci(scores: np.ndarray, reps: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """IQM of ``scores`` [runs] and its 95% percentile-bootstrap CI over runs.

    rliable's ``aggregate_iqm`` (a 25 % trimmed mean); the bootstrap is written out here
    because ``rliable.library`` fails to import with the pinned plotting stack.
    """
    from rliable import metrics

    scores = np.asarray(scores, float)
    rng = np.random.default_rng(seed)
    boot = [metrics.aggregate_iqm(rng.choice(scores, scores.size)[:, None]) for _ in range(reps)]
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return float(metrics.aggregate_iqm(scores[:, None])), float(lo), float(hi)


def run(trainer, budget: int) -> dict:
    """Train until ``budget`` env steps, then evaluate; returns the final eval metrics + steps."""
    t0 = time.perf_counter()
    try:
        while trainer.env_steps < budget:
            trainer.train_iteration()
        metrics = trainer.evaluate()
    finally:
        trainer.close()
    result = {**metrics, "env_steps": trainer.env_steps, "wall_s": time.perf_counter() - t0}
    print(json.dumps({"run": trainer.cfg.name, "seed": trainer.cfg.seed, **result}), file=sys.stderr, flush=True)
    return result


def step_based(config: str, env_id: str, seed: int, budget: int, out: Path, extra=()) -> dict:
    cfg = load_config(CFG / config, COMMON + [f"seed={seed}", f"env.id={env_id}", f"trainer.out_dir={out}",
                                              *extra])
    return run(Trainer(cfg, default_callbacks=False), budget)


def mp3(config: str, seed: int, budget: int, out: Path, extra=()) -> dict:
    cfg = load_mp3_config(CFG / config, COMMON + [f"seed={seed}", f"trainer.out_dir={out}", *extra])
    return run(build_trainer(cfg, default_callbacks=False), budget)


def summarize(name: str, runs: dict[str, list[dict]], budget: int, baseline: list[str], subject: str) -> dict:
    methods = {}
    for method, results in runs.items():
        success = np.array([r["eval/success_rate"] for r in results])
        iqm, lo, hi = iqm_ci(success)
        methods[method] = {"success_iqm": iqm, "ci95": [lo, hi], "success_per_seed": success.tolist(),
                           # step-based evaluations report neither (nan there)
                           "final_position_error_m": float(np.mean([r.get("eval/final_position_error_m", np.nan)
                                                                    for r in results])),
                           "energy_mean": float(np.mean([r.get("eval/energy_mean", np.nan) for r in results])),
                           "env_steps_mean": float(np.mean([r["env_steps"] for r in results])),
                           "wall_s_mean": float(np.mean([r["wall_s"] for r in results]))}
        if "eval/jerk_rms" in results[0]:
            methods[method]["jerk_rms_rad_s3"] = float(np.mean([r["eval/jerk_rms"] for r in results]))
    base = max(methods[m]["success_iqm"] for m in baseline)
    top = methods[subject]["success_iqm"]
    ratio = top / base if base > 0 else (float("inf") if top > 0 else float("nan"))
    return {"figure": name, "env_step_budget": budget, "seeds": len(next(iter(runs.values()))),
            "ratio": ratio, "ratio_of": f"{subject} / best of {baseline} (success IQM)", "methods": methods}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("figure", choices=["reach_sparse", "box_pushing_dense", "box_pushing_sparse", "goal_switch"])
    ap.add_argument("--steps", type=float, default=None, help="env-step budget per run")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench_mp3"))
    ap.add_argument("--energy-png", type=Path, default=None)
    args = ap.parse_args()
    out = args.out
    if args.figure == "reach_sparse":
        budget = int(args.steps or 3e5)
        env, small = "trpl_ros/PandaReachSparse-v0", ["env.num_envs=16", "trainer.samples_per_iteration=4096",
                                                       "algorithm.num_minibatches=8", "trainer.eval_episodes=20"]
        runs = {"mp3bb": [mp3("mp3bb_reach.yaml", s, budget, out / f"bb{s}", ["task.name=reach_sparse"])
                          for s in args.seeds],
                "ppo": [step_based("ppo_reach.yaml", env, s, budget, out / f"ppo{s}", small) for s in args.seeds],
                "trpl": [step_based("trpl_reach.yaml", env, s, budget, out / f"trpl{s}", small) for s in args.seeds]}
        print(json.dumps(summarize("reach_sparse_mp3bb_vs_step_based", runs, budget, ["ppo", "trpl"], "mp3bb")),
              flush=True)
        if args.energy_png:
            from trpl_ros.learning.plots import plot_energy_vs_precision
            points = {}
            for task in ("reach_dense", "reach_sparse"):
                res = [mp3("mp3bb_reach.yaml", s, budget, out / f"ep_{task}{s}", [f"task.name={task}"])
                       for s in args.seeds]
                points[f"MP3-BB {task.split('_')[1]}"] = ([r["eval/energy_mean"] for r in res],
                                                          [r["eval/final_position_error_m"] for r in res])
            plot_energy_vs_precision(points, args.energy_png, "reach: energy vs precision (per seed)")
    elif args.figure in ("box_pushing_dense", "box_pushing_sparse"):
        budget = int(args.steps or 2e7)
        suffix = args.figure.split("_")[-1]
        env = {"dense": "trpl_ros/PandaBoxPushingDense-v0", "sparse": "trpl_ros/PandaBoxPushingTemporalSparse-v0"}[suffix]
        runs = {"mp3bb": [mp3(f"mp3bb_box_pushing_{suffix}.yaml", s, budget, out / f"bb{s}") for s in args.seeds],
                "mp3": [mp3(f"mp3_box_pushing_{suffix}.yaml", s, budget, out / f"mp3{s}") for s in args.seeds],
                "ppo": [step_based("ppo_box_pushing.yaml", env, s, budget, out / f"ppo{s}") for s in args.seeds]}
        print(json.dumps(summarize(f"{args.figure}_mp3_vs_ppo", runs, budget, ["ppo"], "mp3bb")), flush=True)
    else:
        budget = int(args.steps or 2e7)
        switch = ["task.name=box_pushing_goal_switch"]
        runs = {"mp3": [mp3("mp3_box_pushing_dense.yaml", s, budget, out / f"mp3{s}", switch) for s in args.seeds],
                "mp3bb": [mp3("mp3bb_box_pushing_dense.yaml", s, budget, out / f"bb{s}", switch) for s in args.seeds]}
        print(json.dumps(summarize("goal_switch_mp3_vs_mp3bb", runs, budget, ["mp3bb"], "mp3")), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
