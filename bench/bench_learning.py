"""Step-based PPO and TRPL-KL for a fixed budget over seeds: success / return IQM and wall time.

One JSON line per algorithm. Learning figures are IQMs over seeds with 95% stratified-bootstrap
CIs. Speed is reported as ``ratio`` = training env-steps/s (collect + update) / raw env-steps/s
of the same vector env stepped with random actions in the same run, plus absolutes.

    PYTHONPATH=. python bench/bench_learning.py                        # Panda reach, thesis configs
    PYTHONPATH=. python bench/bench_learning.py --env trpl_ros/ContextualBandit-v0 --iterations 20 \
        --set env.num_envs=8 --set trainer.samples_per_iteration=256 --set policy.hidden=[32,32] \
        --set value.hidden=[32,32] --set algorithm.num_minibatches=4
    # thesis table 3.1 stretch (1e6 steps, takes hours):
    PYTHONPATH=. python bench/bench_learning.py --env HalfCheetah-v5 --iterations 488 \
        --configs ppo_mujoco trpl_kl_mujoco trpl_w2_mujoco trpl_frob_mujoco
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from trpl_ros.cli.report import stratified_bootstrap_ci
from trpl_ros.cli.train import ensure_registered
from trpl_ros.learning.config import load_config
from trpl_ros.learning.trainers.onpolicy import Trainer, make_vector_env

CONFIG_DIR = Path(__file__).resolve().parents[1] / "config" / "experiments"


def raw_env_steps_per_s(env_id: str, num_envs: int, steps: int, seed: int = 0) -> float:
    """Random-action throughput of the same SyncVectorEnv (the floor the trainer runs on)."""
    envs = make_vector_env(env_id, num_envs)
    envs.reset(seed=seed)
    envs.action_space.seed(seed)
    start = time.perf_counter()
    for _ in range(steps):
        envs.step(envs.action_space.sample())
    elapsed = time.perf_counter() - start
    envs.close()
    return steps * num_envs / elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="trpl_ros/PandaReachDense-v0")
    ap.add_argument("--configs", nargs="+", default=["ppo_reach", "trpl_reach"])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=50)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args()
    ensure_registered(args.env)
    torch.set_num_threads(1)
    raw = None
    for name in args.configs:
        success, returns, walls, sps = [], [], [], []
        for seed in range(args.seeds):
            with tempfile.TemporaryDirectory() as out:
                cfg = load_config(CONFIG_DIR / f"{name}.yaml",
                                  [f"env.id={args.env}", f"seed={seed}", f"trainer.iterations={args.iterations}",
                                   f"trainer.out_dir={out}", "trainer.progress_bar=false",
                                   "trainer.tensorboard=false", *args.overrides])
                trainer = Trainer(cfg)
                start = time.perf_counter()
                metrics = trainer.train()
                walls.append(time.perf_counter() - start)
                sps.append(trainer.env_steps / walls[-1])
                trainer.close()
            success.append(metrics.get("eval/success_rate", float("nan")))
            returns.append(metrics["eval/return_mean"])
        if raw is None:
            raw = raw_env_steps_per_s(args.env, cfg.env.num_envs, cfg.trainer.samples_per_iteration // cfg.env.num_envs)
        ret_iqm, ret_lo, ret_hi = stratified_bootstrap_ci({args.env: np.array(returns)})
        line = {"figure": f"{name}_final_eval", "env": args.env, "seeds": args.seeds,
                "env_steps": trainer.env_steps, "return_iqm": ret_iqm, "return_ci95": [ret_lo, ret_hi]}
        if not np.isnan(success).any():
            s_iqm, s_lo, s_hi = stratified_bootstrap_ci({args.env: np.array(success)})
            line.update(success_iqm=s_iqm, success_ci95=[s_lo, s_hi])
        line.update(wall_s_mean=float(np.mean(walls)), train_env_steps_per_s=float(np.mean(sps)),
                    raw_env_steps_per_s=raw, ratio=float(np.mean(sps)) / raw)
        print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
