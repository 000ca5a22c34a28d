"""Ray rollouts against the forkserver pool: throughput at box-pushing batch sizes, fixed overhead.

One JSON line per figure, both backends measured in the same run, batches interleaved (one
forkserver batch, one Ray batch, ...) so that the load of this shared machine hits both alike:

- ``ray_vs_forkserver``: wall-clock episodes/s with 2 Ray actors (a local Ray started by the
  pool: 2 CPUs, small object store, no dashboard) / with 2 forkserver workers, best batch of
  each over the repeats (the median ratio is given too). Batches as one iteration of
  config/experiments/mp3_box_pushing_dense.yaml: 40 episodes x 4 segments of 25 control steps.
  Goal: >= 0.9.
  ``cpu_ratio``: CPU seconds (parent + workers, from /proc) per batch of the forkserver pool / of
  Ray, the figure the machine's load cannot move (Ray's own raylet and GCS processes are not
  counted; they idle at a few ms per batch).
- ``batch_overhead_ms``: the fixed cost per batch of each backend: median wall time of a batch
  with (almost) no physics (2 episodes, 4 control steps, replanning every step: the same 5
  round trips as the box-pushing batch) minus the median of the same batch in this process
  (``num_workers=0``: same planning and physics, no messages); the three pools' batches
  interleaved too.

Policy: the start pose plus small fixed random weights (the arm moves a little).

    PYTHONPATH=. python bench/bench_ray.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from trpl_ros.learning.mp import ProDMP
from trpl_ros.learning.mp3_config import load_mp3_config
from trpl_ros.sim.mp3_wiring import rollout_config
from trpl_ros.sim.rollout import RolloutPool
from trpl_ros.sim.simulator import PandaSim
from trpl_ros.sim.tasks import make_task

CONFIG = Path(__file__).resolve().parents[1] / "config/experiments/mp3_box_pushing_dense.yaml"


def _mp_and_policy(task, num_basis: int, episodes: int):
    mp = ProDMP(num_dof=7, num_basis=num_basis, tau=task.duration_s, alpha=25.0, dt=task.control_dt_s)
    start_q = task.start_q(PandaSim(task).pin_model)
    noise = np.random.default_rng(0).normal(scale=0.02, size=(episodes, 7, num_basis + 1))

    def policy(obs):
        params = noise[: obs.shape[0]].copy()
        params[:, :, -1] += start_q
        return params.reshape(obs.shape[0], -1)

    return mp, policy


def _batch_s(pool, mp, policy, episodes: int, seed: int) -> float:
    start = time.perf_counter()
    pool.run(policy, mp, episodes, seed=seed)
    return time.perf_counter() - start


def _worker_pids(pool) -> list[int]:
    if pool.ray_workers is not None:
        return [d["pid"] for d in pool.ray_workers.describe()]
    return [process.pid for process in pool._processes]


def _cpu_s(pids: list[int]) -> np.ndarray:
    """CPU seconds (user + system) used so far by this process and by ``pids`` together: [2]."""
    workers = 0.0
    for pid in pids:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        workers += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return np.array([time.process_time(), workers])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--overhead-batches", type=int, default=30)
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = load_mp3_config(CONFIG, [])
    config = rollout_config(cfg)
    task = make_task(config.task, **config.task_overrides)
    episodes = cfg.trainer.samples_per_iteration // -(-task.horizon // config.replan_every)  # 160 / 4 segments
    tiny = dataclasses.replace(config, task_overrides={**config.task_overrides, "horizon": 4}, replan_every=1)

    with RolloutPool(config, num_workers=2) as local, RolloutPool(config, num_workers=2, backend="ray") as ray_pool:
        mp, policy = _mp_and_policy(task, cfg.mp.num_basis, episodes)
        segments = len(local.run(policy, mp, episodes, seed=0).segments)  # warm-up: builds the simulations
        ray_pool.run(policy, mp, episodes, seed=0)
        times = {"forkserver": [], "ray": []}
        cpu = {"forkserver": np.zeros(2), "ray": np.zeros(2)}
        for r in range(args.repeats):
            for name, pool in (("forkserver", local), ("ray", ray_pool)):
                pids = _worker_pids(pool)
                before = _cpu_s(pids)
                times[name].append(_batch_s(pool, mp, policy, episodes, r + 1))
                cpu[name] += _cpu_s(pids) - before
    best = {name: episodes / min(values) for name, values in times.items()}
    median = {name: episodes / statistics.median(values) for name, values in times.items()}
    print(json.dumps({
        "figure": "ray_vs_forkserver", "value": round(best["ray"] / best["forkserver"], 4),
        "median_ratio": round(median["ray"] / median["forkserver"], 4),
        "episodes_per_s_ray": round(best["ray"], 2), "episodes_per_s_forkserver": round(best["forkserver"], 2),
        "cpu_ratio": round(cpu["forkserver"].sum() / cpu["ray"].sum(), 4),
        **{f"cpu_ms_per_batch_{side}_{name}": round(1e3 * cpu[name][i] / args.repeats, 2)
           for name in ("ray", "forkserver") for i, side in enumerate(("parent", "workers"))},
        "workers": 2, "episodes": episodes, "segments": segments, "repeats": args.repeats,
        "load_average_1min": round(os.getloadavg()[0], 2), "goal": ">= 0.9",
    }), flush=True)

    kinds = (("in_process", {"num_workers": 0}), ("forkserver", {"num_workers": 2}),
             ("ray", {"num_workers": 2, "backend": "ray"}))
    pools = {}
    try:
        for name, kwargs in kinds:
            pools[name] = RolloutPool(tiny, **kwargs)
        mp, policy = _mp_and_policy(pools["in_process"].task, cfg.mp.num_basis, 2)
        for pool in pools.values():
            pool.run(policy, mp, 2, seed=0)
        overhead = {name: [] for name in pools}
        for s in range(args.overhead_batches):  # interleaved, as the batches above
            for name, pool in pools.items():
                overhead[name].append(_batch_s(pool, mp, policy, 2, s))
    finally:
        for pool in pools.values():
            pool.close()
    medians = {name: statistics.median(values) for name, values in overhead.items()}
    print(json.dumps({
        "figure": "batch_overhead_ms",
        "value": round(1e3 * (medians["ray"] - medians["in_process"]), 3),
        "forkserver_ms": round(1e3 * (medians["forkserver"] - medians["in_process"]), 3),
        "in_process_batch_ms": round(1e3 * medians["in_process"], 3),
        "round_trips_per_batch": 5, "workers": 2, "batches": args.overhead_batches,
        "load_average_1min": round(os.getloadavg()[0], 2),
    }), flush=True)


if __name__ == "__main__":
    main()
