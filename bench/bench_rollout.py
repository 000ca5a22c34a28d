"""Box-pushing MP3-BB rollout throughput with 1 and 2 workers against raw MuJoCo physics.

One JSON line per figure:

- ``physics_fraction`` (per setting and worker count): physics steps per second achieved by the
  rollout (env steps/s x physics steps per control step) divided by the raw ``mj_step``
  throughput of the same scene measured in the same run, single process, the arm holding its
  start pose on the resting box, ``mj_step(model, data, nstep=substeps)`` in a loop (the best
  case: no Python between physics steps). Goal for one worker: >= 0.85.
- ``two_worker_speedup`` (per setting): episodes/s with 2 workers / with 1. Goal: >= 1.7.

Settings: ``thesis`` (2 ms physics, 100 control steps of 20 ms, GAINS_THESIS_50HZ) and
``default`` (the project's 100 Hz control: 2 ms physics, 200 control steps of 10 ms,
GAINS_100HZ). Policy: the start pose plus small fixed random weights (the arm moves a little;
the physics stays comparable to the raw baseline). The parent's torch runs on one thread.

    PYTHONPATH=. python bench/bench_rollout.py [--episodes 160] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco
import numpy as np
import torch

from trpl_ros.learning.mp import ProDMP
from trpl_ros.sim.rollout import RolloutConfig, RolloutPool
from trpl_ros.sim.simulator import PandaSim
from trpl_ros.sim.tasks import make_task

SETTINGS = {
    "thesis": {"control_dt_s": 0.02, "horizon": 100},
    "default": {"control_dt_s": 0.01, "horizon": 200},
}


def raw_physics_rate(task, seconds: float) -> float:
    """Physics steps per second of bare ``mj_step`` on the task's scene at its start state."""
    sim = PandaSim(task)
    sim.reset(context=[0.5, -0.3, 0.0])
    gravity = sim.data.qfrc_bias[:7].copy()  # at rest the bias force is gravity
    sim.data.ctrl[:] = gravity
    model, data, n = sim.model, sim.data, task.substeps
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(100):
            mujoco.mj_step(model, data, n)
        steps += 100 * n
    return steps / (time.perf_counter() - start)


def rollout_rate(pool, mp, episodes: int, repeats: int) -> float:
    """Episodes per second (best of ``repeats`` after one warm-up batch)."""
    task = pool.task
    start_q = task.start_q(PandaSim(task).pin_model)
    noise = np.random.default_rng(0).normal(scale=0.02, size=(episodes, 7, mp.num_basis + 1))

    def policy(obs):
        params = noise[: obs.shape[0]].copy()
        params[:, :, -1] += start_q
        return params.reshape(obs.shape[0], -1)

    pool.run(policy, mp, min(episodes, 4 * max(pool.num_workers, 1)), seed=0)
    best = 0.0
    for r in range(repeats):
        start = time.perf_counter()
        pool.run(policy, mp, episodes, seed=r)
        best = max(best, episodes / (time.perf_counter() - start))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=160)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    for setting, overrides in SETTINGS.items():
        task = make_task("box_pushing_dense", **overrides)
        config = RolloutConfig(task="box_pushing_dense", task_overrides=overrides)
        mp = ProDMP(num_dof=7, num_basis=4, tau=task.duration_s, alpha=25.0, dt=task.control_dt_s)
        rates = {}
        raws = []
        for workers in (1, 2):
            with RolloutPool(config, num_workers=workers) as pool:
                raws.append(raw_physics_rate(task, 1.0))
                rates[workers] = rollout_rate(pool, mp, args.episodes, args.repeats)
                raws.append(raw_physics_rate(task, 1.0))
            raw = float(np.mean(raws[-2:]))
            env_steps = rates[workers] * task.horizon
            print(json.dumps({
                "figure": "physics_fraction", "setting": setting, "workers": workers,
                "value": round(env_steps * task.substeps / raw, 4),
                "episodes_per_s": round(rates[workers], 2), "env_steps_per_s": round(env_steps, 1),
                "raw_mj_steps_per_s": round(raw, 1), "physics_dt_s": task.physics_dt_s,
                "control_dt_s": task.control_dt_s, "horizon": task.horizon, "episodes": args.episodes,
                "goal": ">= 0.85 (1 worker)",
            }), flush=True)
        print(json.dumps({
            "figure": "two_worker_speedup", "setting": setting, "value": round(rates[2] / rates[1], 4),
            "episodes_per_s_1": round(rates[1], 2), "episodes_per_s_2": round(rates[2], 2), "goal": ">= 1.7",
        }), flush=True)


if __name__ == "__main__":
    main()
