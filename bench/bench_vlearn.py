"""Vlearn vs on-policy TRPL vs PPO at a fixed env-step budget: sample efficiency as a ratio.

Every algorithm runs ``--seeds`` seeds for (at least) ``--budget`` env steps, evaluating the
deterministic policy after every epoch / iteration. The threshold is set from the same run's
baseline: the initial policy's evaluation return R0 (seed-averaged; the initial mean action is
~0) improved by ``--improvement`` of |R0|. Figures, one JSON line each:

- ``<name>_final_eval``: final evaluation return IQM over seeds with a 95% bootstrap CI, the
  env steps at which each seed first reached the threshold (null: never within the budget),
  wall seconds per 1000 env steps.
- ``steps_to_threshold_ratio``: median steps-to-threshold of each baseline / that of Vlearn
  (> 1: Vlearn needs fewer env steps; seeds that never reach it count as infinitely many;
  null where a median is infinite, i.e. the threshold was not reached within the budget).

    PYTHONPATH=. python bench/bench_vlearn.py                                  # Panda reach
    PYTHONPATH=. python bench/bench_vlearn.py --env Ant-v5 --budget 1000000    # thesis scale (hours)
    PYTHONPATH=. python bench/bench_vlearn.py --space weights --budget 600000  # MP weight space

``--space weights``: the thesis' motivation for Vlearn, a state-value critic where the action is
a movement primitive's weight vector. Panda reach (temporally sparse reward), MP3-BB with one
ProDMP goal per episode: weight-space Vlearn (``mp3bb_vlearn_reach``) vs on-policy MP3-BB with
the TRPL surrogate (``mp3bb_reach``) and with PPO (same config, ``surrogate=ppo``). The
threshold is a success rate (``--success-threshold``, deterministic evaluation on 20 fixed
goals every 10 iterations); the ratio is the baseline's median steps to it / Vlearn's.

The on-policy baselines use the thesis' Gymnasium settings (table C.1: 2048 samples per
iteration, ``ppo_mujoco`` / ``trpl_kl_mujoco``), Vlearn ``vlearn_reach`` (table C.1 values).
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from trpl_ros.cli.report import stratified_bootstrap_ci
from trpl_ros.cli.train import ensure_registered
from trpl_ros.learning.config import load_config
from trpl_ros.learning.trainers.onpolicy import Trainer
from trpl_ros.learning.trainers.vlearn import VlearnTrainer, load_vlearn_config

CONFIG_DIR = Path(__file__).resolve().parents[1] / "config" / "experiments"


class _Curve:
    """Callback recording (env steps, evaluation return) after every iteration."""

    def __init__(self):
        self.points: list[tuple[int, float]] = []

    def on_train_start(self, trainer) -> None:
        pass

    def on_iteration_end(self, trainer, metrics) -> None:
        if "eval/return_mean" in metrics:
            self.points.append((trainer.env_steps, metrics["eval/return_mean"]))

    def on_train_end(self, trainer) -> None:
        pass


def _run(kind: str, name: str, env_id: str, seed: int, budget: int, eval_episodes: int, overrides: list[str]):
    with tempfile.TemporaryDirectory() as out:
        common = [f"env.id={env_id}", f"seed={seed}", f"trainer.out_dir={out}", "trainer.eval_every=1",
                  f"trainer.eval_episodes={eval_episodes}", "trainer.progress_bar=false", "trainer.tensorboard=false",
                  "trainer.checkpoint_every=0"]
        if kind == "vlearn":
            cfg = load_vlearn_config(CONFIG_DIR / f"{name}.yaml", common + overrides)
            per_iteration = cfg.algorithm.updates_per_epoch * cfg.env.num_envs
            cfg.trainer.iterations = math.ceil(budget / per_iteration)
            make = VlearnTrainer
        else:
            cfg = load_config(CONFIG_DIR / f"{name}.yaml", common + overrides)
            cfg.trainer.iterations = math.ceil(budget / cfg.trainer.samples_per_iteration)
            make = Trainer
        curve = _Curve()
        trainer = make(cfg, callbacks=[curve], default_callbacks=False)
        initial = trainer.evaluate()["eval/return_mean"]
        start = time.perf_counter()
        trainer.train()
        wall = time.perf_counter() - start
        steps = trainer.env_steps
        trainer.close()
    return initial, curve.points, wall, steps


def _run_weights(name: str, seed: int, budget: int, overrides: list[str]):
    """One MP3-BB reach run; (initial eval success, [(env steps, eval success)], wall s, steps)."""
    from trpl_ros.learning.trainers.registry import load_experiment
    from trpl_ros.sim.mp3_wiring import build_trainer

    with tempfile.TemporaryDirectory() as out:
        path = CONFIG_DIR / f"{name}.yaml"
        _, cfg = load_experiment(path, [f"seed={seed}", f"trainer.out_dir={out}", "trainer.eval_every=10",
                                        "trainer.eval_episodes=20", "trainer.progress_bar=false",
                                        "trainer.tensorboard=false", "trainer.checkpoint_every=0", *overrides])
        trainer = build_trainer(cfg, default_callbacks=False)
        initial = trainer.evaluate()["eval/success_rate"]
        points, start = [], time.perf_counter()
        while trainer.env_steps < budget:
            metrics = trainer.train_iteration()
            if "eval/success_rate" in metrics:
                points.append((trainer.env_steps, metrics["eval/success_rate"]))
        wall, steps = time.perf_counter() - start, trainer.env_steps
        if not points or points[-1][0] != steps:
            points.append((steps, trainer.evaluate()["eval/success_rate"]))
        trainer.close()
    return initial, points, wall, steps


def weights_main(args) -> None:
    methods = {"mp3bb_vlearn": ("mp3bb_vlearn_reach", args.vlearn_set),
               "mp3bb_trpl": ("mp3bb_reach", []), "mp3bb_ppo": ("mp3bb_reach", ["algorithm.surrogate=ppo"])}
    runs = {m: [_run_weights(name, seed, args.budget, extra) for seed in range(args.seeds)]
            for m, (name, extra) in methods.items()}
    medians = {}
    for m, seeds in runs.items():
        finals = np.array([points[-1][1] for _, points, _, _ in seeds])
        to_threshold = [_steps_to(points, args.success_threshold) for _, points, _, _ in seeds]
        medians[m] = float(np.median([math.inf if s is None else s for s in to_threshold]))
        iqm, lo, hi = stratified_bootstrap_ci({"reach_sparse": finals})
        print(json.dumps({"figure": f"weights_{m}_final_eval", "task": "reach_sparse (MP3-BB)", "seeds": args.seeds,
                          "env_steps": int(seeds[0][3]), "initial_success": float(np.mean([s[0] for s in seeds])),
                          "success_iqm": iqm, "success_ci95": [lo, hi], "success_per_seed": finals.tolist(),
                          "threshold_success": args.success_threshold, "steps_to_threshold": to_threshold,
                          "wall_s_per_1000_steps": float(np.mean([1000 * s[2] / s[3] for s in seeds])),
                          "curve_seed0": seeds[0][1]}), flush=True)
    for m in ("mp3bb_trpl", "mp3bb_ppo"):
        finite = lambda x: x if math.isfinite(x) else None  # noqa: E731
        ratio = medians[m] / medians["mp3bb_vlearn"] if math.isfinite(medians["mp3bb_vlearn"]) else math.nan
        print(json.dumps({"figure": "weights_steps_to_threshold_ratio", "baseline": m, "vlearn": "mp3bb_vlearn",
                          "baseline_median_steps": finite(medians[m]),
                          "vlearn_median_steps": finite(medians["mp3bb_vlearn"]),
                          "ratio": None if math.isnan(ratio) else ("inf" if math.isinf(ratio) else ratio)}), flush=True)


def _steps_to(points: list[tuple[int, float]], threshold: float) -> int | None:
    return next((s for s, r in points if r >= threshold), None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="trpl_ros/PandaReachDense-v0")
    ap.add_argument("--budget", type=int, default=30_000, help="env steps per run")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--improvement", type=float, default=0.25,
                    help="threshold = R0 + improvement * |R0| (R0: initial evaluation return)")
    ap.add_argument("--vlearn", default="vlearn_reach")
    ap.add_argument("--baselines", nargs="+", default=["trpl_kl_mujoco", "ppo_mujoco"])
    ap.add_argument("--vlearn-set", action="append", default=[], help="override for the Vlearn config")
    ap.add_argument("--space", choices=["steps", "weights"], default="steps",
                    help="steps: step-based agents on --env; weights: MP3-BB reach in MP weight space")
    ap.add_argument("--success-threshold", type=float, default=0.5, help="--space weights: success rate to reach")
    args = ap.parse_args()
    if args.space == "weights":
        torch.set_num_threads(1)
        return weights_main(args)
    ensure_registered(args.env)
    torch.set_num_threads(1)
    runs = {}
    for kind, name, overrides in [("vlearn", args.vlearn, args.vlearn_set),
                                  *[("onpolicy", b, []) for b in args.baselines]]:
        runs[name] = [_run(kind, name, args.env, seed, args.budget, args.eval_episodes, overrides)
                      for seed in range(args.seeds)]
    r0 = float(np.mean([run[0] for name in runs for run in runs[name]]))
    threshold = r0 + args.improvement * abs(r0)
    medians = {}
    for name, seeds in runs.items():
        finals = np.array([points[-1][1] for _, points, _, _ in seeds])
        to_threshold = [_steps_to(points, threshold) for _, points, _, _ in seeds]
        medians[name] = float(np.median([math.inf if s is None else s for s in to_threshold]))
        iqm, lo, hi = stratified_bootstrap_ci({args.env: finals})
        print(json.dumps({
            "figure": f"{name}_final_eval", "env": args.env, "seeds": args.seeds,
            "env_steps": int(seeds[0][3]), "initial_return_mean": float(np.mean([s[0] for s in seeds])),
            "return_iqm": iqm, "return_ci95": [lo, hi], "threshold": threshold,
            "steps_to_threshold": to_threshold,
            "wall_s_per_1000_steps": float(np.mean([1000 * s[2] / s[3] for s in seeds])),
            "curve_seed0": seeds[0][1]}))
    for name in args.baselines:
        ratio = medians[name] / medians[args.vlearn] if math.isfinite(medians[args.vlearn]) else None
        finite = lambda x: x if x is not None and math.isfinite(x) else None  # noqa: E731  (JSON has no inf)
        print(json.dumps({"figure": "steps_to_threshold_ratio", "env": args.env, "baseline": name,
                          "vlearn": args.vlearn, "baseline_median_steps": finite(medians[name]),
                          "vlearn_median_steps": finite(medians[args.vlearn]),
                          "ratio": finite(ratio) if ratio is None or not math.isinf(ratio) else "inf"}))


if __name__ == "__main__":
    main()
