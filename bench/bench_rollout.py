"""Box-pushing MP3-BB rollout throughput against raw MuJoCo physics, and 1 vs 2 workers.

One JSON line per figure:

- ``physics_fraction`` (per setting): physics steps per CPU-second of the whole rollout
  pipeline (policy call, batched ProDMP planning, sampler, PD + gravity controller, MuJoCo,
  scoring) run in-process (``num_workers=0``: the code a worker runs, without the pipe),
  divided by the raw ``mj_step`` physics steps per CPU-second of the same scene measured in
  the same run (single process, the arm holding its start pose on the resting box,
  ``mj_step(model, data, nstep=substeps)`` in a loop: no Python between physics steps).
  CPU time (``time.process_time``) rather than wall time, because this machine is shared:
  it charges each side only for its own work. Goal: >= 0.85.
- ``two_worker_speedup`` (per setting): wall-clock episodes/s with 2 worker processes / with 1
  (best of the repeats). Goal: >= 1.7. Only meaningful when two cores are free.

Settings: ``thesis`` (2 ms physics, 100 control steps of 20 ms, GAINS_THESIS_50HZ) and
``default`` (the project's 100 Hz control: 2 ms physics, 200 control steps of 10 ms,
GAINS_100HZ). Policy: the start pose plus small fixed random weights (the arm moves a little;
the physics stays comparable to the raw baseline). The parent's torch runs on one thread.

    PYTHONPATH=. python bench/bench_rollout.py [--episodes 160] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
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


def raw_physics_rate(task, cpu_seconds: float) -> float:
    """Physics steps per CPU-second of bare ``mj_step`` on the task's scene at its start state."""
    sim = PandaSim(task)
    sim.reset(context=[0.5, -0.3, 0.0])
    sim.data.ctrl[:] = sim.data.qfrc_bias[:7]  # at rest the bias force is gravity
    model, data, n = sim.model, sim.data, task.substeps
    steps, start = 0, time.process_time()
    while time.process_time() - start < cpu_seconds:
        for _ in range(100):
            mujoco.mj_step(model, data, n)
        steps += 100 * n
    return steps / (time.process_time() - start)


def _policy_for(task, mp, episodes):
    start_q = task.start_q(PandaSim(task).pin_model)
    noise = np.random.default_rng(0).normal(scale=0.02, size=(episodes, 7, mp.num_basis + 1))

    def policy(obs):
        params = noise[: obs.shape[0]].copy()
        params[:, :, -1] += start_q
        return params.reshape(obs.shape[0], -1)

    return policy


def episodes_per_s(pool, mp, episodes: int, repeats: int, clock) -> float:
    """Best episodes per second of ``clock`` over ``repeats`` batches, after a warm-up batch
    of the same size (which also builds the workers' simulations)."""
    policy = _policy_for(pool.task, mp, episodes)
    pool.run(policy, mp, episodes, seed=0)
    best = 0.0
    for r in range(repeats):
        start = clock()
        pool.run(policy, mp, episodes, seed=r)
        best = max(best, episodes / (clock() - start))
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
        raw_before = raw_physics_rate(task, 1.0)
        with RolloutPool(config, num_workers=0) as pool:
            cpu_rate = episodes_per_s(pool, mp, args.episodes, args.repeats, time.process_time)
        raw = max(raw_before, raw_physics_rate(task, 1.0))
        physics = cpu_rate * task.horizon * task.substeps
        print(json.dumps({
            "figure": "physics_fraction", "setting": setting, "value": round(physics / raw, 4),
            "episodes_per_cpu_s": round(cpu_rate, 2), "env_steps_per_cpu_s": round(cpu_rate * task.horizon, 1),
            "physics_steps_per_cpu_s": round(physics, 1), "raw_mj_steps_per_cpu_s": round(raw, 1),
            "physics_dt_s": task.physics_dt_s, "control_dt_s": task.control_dt_s,
            "horizon": task.horizon, "episodes": args.episodes, "goal": ">= 0.85",
        }), flush=True)
        wall = {}
        for workers in (1, 2):
            with RolloutPool(config, num_workers=workers) as pool:
                wall[workers] = episodes_per_s(pool, mp, args.episodes, args.repeats, time.perf_counter)
        print(json.dumps({
            "figure": "two_worker_speedup", "setting": setting, "value": round(wall[2] / wall[1], 4),
            "episodes_per_s_1": round(wall[1], 2), "episodes_per_s_2": round(wall[2], 2),
            "env_steps_per_s_1": round(wall[1] * task.horizon, 1),
            "env_steps_per_s_2": round(wall[2] * task.horizon, 1),
            "load_average_1min": round(os.getloadavg()[0], 2), "goal": ">= 1.7",
        }), flush=True)


if __name__ == "__main__":
    main()
