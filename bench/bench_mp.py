"""Throughput of ProDMP / ProMP trajectory generation against a bare batched matmul floor.

One JSON line per figure. The floor is a bare einsum of the same tabulated pos and vel basis
[T, K] with the same weight tensor [B, D, K] (two GEMMs), i.e. what is left if interpolation,
conditioning (B.11) and input checks cost nothing; ``ratio`` = trajectory time / floor time
(goal: <= 3 at batch 1024). Precompute is reported in ms and as a ratio to a same-run
reference op (1e6-element float64 exp), since its goal (< 50 ms) is absolute.

    PYTHONPATH=. python bench/bench_mp.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from trpl_ros.learning.mp import ProDMP, ProMP

NUM_DOF, NUM_BASIS, NUM_TIMES = 7, 4, 100


def seconds_per_call(fn, min_time_s: float) -> float:
    """Best of 5 repeats of the mean time per call, each repeat running >= min_time_s / 5.

    The best, not the median: on a shared machine other processes only ever add time, and the
    floor and the trajectory are then compared under the least disturbed conditions each.
    """
    fn()
    calls = 1
    while True:
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        elapsed = time.perf_counter() - start
        if elapsed >= min_time_s / 5:
            break
        calls *= 2
    samples = []
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter() - start) / calls)
    return min(samples)


def bench_prodmp(batch: int, dtype: torch.dtype, min_time_s: float) -> dict:
    mp = ProDMP(num_dof=NUM_DOF, num_basis=NUM_BASIS, tau=2.0, alpha=10.0, alpha_phase=3.0,
                basis_bandwidth_factor=3.0, weights_scale=0.3, goal_scale=0.3,
                auto_scale_basis=True, dt=0.01, dtype=dtype)
    gen = torch.Generator().manual_seed(0)
    params = torch.randn(batch, mp.num_params, generator=gen).to(dtype)
    init_time = torch.full((batch,), 0.5, dtype=dtype)
    init_pos = torch.randn(batch, NUM_DOF, generator=gen).to(dtype)
    init_vel = torch.randn(batch, NUM_DOF, generator=gen).to(dtype)
    times = 0.5 + 0.01 * torch.arange(NUM_TIMES, dtype=dtype)
    pos_basis, vel_basis = mp.basis(times)
    weights = params.unflatten(-1, (NUM_DOF, NUM_BASIS + 1))  # [B, D, N+1]

    t_traj = seconds_per_call(lambda: mp.trajectory(params, times, init_time, init_pos, init_vel), min_time_s)
    t_floor = seconds_per_call(lambda: _floor(pos_basis, vel_basis, weights), min_time_s)
    return _line("prodmp_trajectory", batch, dtype, t_traj, t_floor)


def bench_promp(batch: int, dtype: torch.dtype, min_time_s: float) -> dict:
    mp = ProMP(NUM_DOF, NUM_BASIS + 1, tau=2.0, num_basis_zero_start=1, dtype=dtype)
    params = torch.randn(batch, mp.num_params, generator=torch.Generator().manual_seed(0)).to(dtype)
    times = 0.02 * torch.arange(NUM_TIMES, dtype=dtype)
    pos_basis, vel_basis = mp.basis(times)
    weights = params.unflatten(-1, (NUM_DOF, NUM_BASIS + 1))
    t_traj = seconds_per_call(lambda: mp.trajectory(params, times), min_time_s)
    t_floor = seconds_per_call(lambda: _floor(pos_basis, vel_basis, weights), min_time_s)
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
    t_build = seconds_per_call(build, min_time_s)
    t_reference = seconds_per_call(lambda: torch.exp(reference_input), min_time_s)
    return {
        "figure": "prodmp_precompute", "ms": round(1e3 * t_build, 3), "goal_ms": 50.0,
        "reference": "exp of 1e6 float64", "reference_ms": round(1e3 * t_reference, 3),
        "ratio": round(t_build / t_reference, 3), "threads": torch.get_num_threads(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short timing windows (smoke run)")
    args = parser.parse_args()
    min_time_s = 0.05 if args.quick else 0.5
    print(json.dumps(bench_precompute(min_time_s)), flush=True)
    for dtype in (torch.float32, torch.float64):
        for batch in (1, 64, 1024):
            print(json.dumps(bench_prodmp(batch, dtype, min_time_s)), flush=True)
    for dtype in (torch.float32, torch.float64):
        print(json.dumps(bench_promp(1024, dtype, min_time_s)), flush=True)


if __name__ == "__main__":
    main()
