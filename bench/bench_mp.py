"""Throughput of ProDMP / ProMP trajectory generation against a bare batched matmul floor.

One JSON line per figure. The floor is a bare einsum of the same tabulated pos and vel basis
[T, K] with the same weight tensor [B, D, K] (two GEMMs), i.e. what is left if interpolation,
conditioning (B.11) and input checks cost nothing; ``ratio`` = trajectory time / floor time
(goal: <= 3 at batch 1024). Precompute is reported in ms and as a ratio to a same-run
reference op (1e6-element float64 exp), since its goal (< 50 ms) is absolute.

    PYTHONPATH=. python bench/bench_mp.py [--quick] [--threads N]
"""

from __future__ import annotations

import argparse
import json
import math
import time

import torch

from trpl_ros.learning.mp import ProDMP, ProMP

NUM_DOF, NUM_BASIS, NUM_TIMES = 7, 4, 100


def seconds_per_call(fns, min_time_s: float, repeats: int = 7) -> list[float]:
    """Best-of-``repeats`` mean time per call of each function, the functions interleaved.

    Interleaving puts the trajectory and its floor under the same load; the best, not the
    median, because other processes on a shared machine only ever add time. Time is this
    process's CPU time (time.process_time): with one torch thread it excludes the waits for a
    core that dominate wall time when the machine is oversubscribed.
    """
    counts = []
    for fn in fns:
        fn()
        calls = 1
        while True:
            start = time.process_time()
            for _ in range(calls):
                fn()
            if time.process_time() - start >= min_time_s / repeats:
                break
            calls *= 2
        counts.append(calls)
    best = [math.inf] * len(fns)
    for _ in range(repeats):
        for i, (fn, calls) in enumerate(zip(fns, counts)):
            start = time.process_time()
            for _ in range(calls):
                fn()
            best[i] = min(best[i], (time.process_time() - start) / calls)
    return best


def bench_prodmp(batch: int, dtype: torch.dtype, min_time_s: float, distinct_starts: bool = False) -> dict:
    """``distinct_starts``: every trajectory has its own t_b (learner batches), which takes the
    per-element c1, c2 path instead of the shared-t_b folded basis (rollouts, planner)."""
    mp = ProDMP(num_dof=NUM_DOF, num_basis=NUM_BASIS, tau=2.0, alpha=10.0, alpha_phase=3.0,
                basis_bandwidth_factor=3.0, weights_scale=0.3, goal_scale=0.3,
                auto_scale_basis=True, dt=0.01, dtype=dtype)
    gen = torch.Generator().manual_seed(0)
    params = torch.randn(batch, mp.num_params, generator=gen).to(dtype)
    init_time = torch.full((batch,), 0.5, dtype=dtype)
    if distinct_starts:
        init_time = init_time - 0.4 * torch.rand(batch, generator=gen).to(dtype)
    init_pos = torch.randn(batch, NUM_DOF, generator=gen).to(dtype)
    init_vel = torch.randn(batch, NUM_DOF, generator=gen).to(dtype)
    times = 0.5 + 0.01 * torch.arange(NUM_TIMES, dtype=dtype)
    pos_basis, vel_basis = mp.basis(times)
    weights = params.unflatten(-1, (NUM_DOF, NUM_BASIS + 1))  # [B, D, N+1]

    t_traj, t_floor = seconds_per_call([
        lambda: mp.trajectory(params, times, init_time, init_pos, init_vel),
        lambda: _floor(pos_basis, vel_basis, weights),
    ], min_time_s)
    figure = "prodmp_trajectory_distinct_t_b" if distinct_starts else "prodmp_trajectory"
    return _line(figure, batch, dtype, t_traj, t_floor)


def bench_promp(batch: int, dtype: torch.dtype, min_time_s: float) -> dict:
    mp = ProMP(NUM_DOF, NUM_BASIS + 1, tau=2.0, num_basis_zero_start=1, dtype=dtype)
    params = torch.randn(batch, mp.num_params, generator=torch.Generator().manual_seed(0)).to(dtype)
    times = 0.02 * torch.arange(NUM_TIMES, dtype=dtype)
    pos_basis, vel_basis = mp.basis(times)
    weights = params.unflatten(-1, (NUM_DOF, NUM_BASIS + 1))
    t_traj, t_floor = seconds_per_call([
        lambda: mp.trajectory(params, times), lambda: _floor(pos_basis, vel_basis, weights),
    ], min_time_s)
    return _line("promp_trajectory", batch, dtype, t_traj, t_floor)


def _floor(pos_basis: torch.Tensor, vel_basis: torch.Tensor, weights: torch.Tensor):
    """The fastest bare form found: einsum runs one GEMM and returns a permuted
    (non-contiguous) view, so the floor does not even pay for the [B, T, D] layout."""
    return (torch.einsum("tk,bdk->btd", pos_basis, weights),
            torch.einsum("tk,bdk->btd", vel_basis, weights))


def _line(figure: str, batch: int, dtype: torch.dtype, t_traj: float, t_floor: float) -> dict:
    return {
        "figure": figure, "batch": batch, "dof": NUM_DOF, "times": NUM_TIMES,
        "dtype": str(dtype).removeprefix("torch."), "threads": torch.get_num_threads(),
        "trajectories_per_s": round(batch / t_traj, 1),
        "floor_trajectories_per_s": round(batch / t_floor, 1),
        "ratio": round(t_traj / t_floor, 3), "goal_ratio_at_1024": 3.0,
    }


def bench_precompute(min_time_s: float) -> dict:
    def build():
        ProDMP(num_dof=NUM_DOF, num_basis=NUM_BASIS, tau=2.0, alpha=10.0, alpha_phase=3.0,
               auto_scale_basis=True, dt=0.01)

    reference_input = torch.rand(1_000_000, dtype=torch.float64)
    t_build, t_reference = seconds_per_call([build, lambda: torch.exp(reference_input)], min_time_s)
    return {
        "figure": "prodmp_precompute", "ms": round(1e3 * t_build, 3), "goal_ms": 50.0,
        "reference": "exp of 1e6 float64", "reference_ms": round(1e3 * t_reference, 3),
        "ratio": round(t_build / t_reference, 3), "threads": torch.get_num_threads(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short timing windows (smoke run)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch intra-op threads (1: reproducible on a shared machine)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    min_time_s = 0.05 if args.quick else 0.5
    print(json.dumps(bench_precompute(min_time_s)), flush=True)
    for dtype in (torch.float32, torch.float64):
        for batch in (1, 64, 1024):
            print(json.dumps(bench_prodmp(batch, dtype, min_time_s)), flush=True)
    for dtype in (torch.float32, torch.float64):
        print(json.dumps(bench_prodmp(1024, dtype, min_time_s, distinct_starts=True)), flush=True)
    for dtype in (torch.float32, torch.float64):
        print(json.dumps(bench_promp(1024, dtype, min_time_s)), flush=True)


if __name__ == "__main__":
    main()
