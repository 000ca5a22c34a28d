"""Wall time of the trust-region projection layer: forward and forward+backward, per kind, diagonal
and full covariance, batch x action dimension (issue 5).

Prints one JSON line per figure: median milliseconds over ``--reps`` runs, the fraction of states
projected, and the ratio to the closed-form Frobenius projection of the same batch, timed in the
same run, interleaved rep by rep (the floor), and the machine's 1-minute load average. Goals (2-core CPU): diag KL at 4096 x 17 fwd+bwd < 5 ms; full KL at
512 x 17 fwd < 20 ms.

    python bench/bench_projections.py                  # the issue's grid (minutes)
    python bench/bench_projections.py --goals          # only the two goal figures
    python bench/bench_projections.py --batches 512 4096 --dims 17 --kinds kl --covs full
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time

import torch

from trpl_ros.learning.projections import project, project_with_stats

# Full covariances beyond this many matrix entries (n d^2) are skipped: 65,536 x 38 x 38 in
# float64 is 0.76 GB per tensor, and the layer's autograd graph holds about ten of them.
MAX_FULL_ENTRIES = 2.5e7


def make_batch(n: int, dim: int, diag: bool, seed: int = 0):
    """A batch where (nearly) every state violates both bounds, as in the thesis' timing."""
    gen = torch.Generator().manual_seed(seed)
    f64 = torch.float64
    old_mean = torch.randn(n, dim, generator=gen, dtype=f64)
    mean = old_mean + 0.5 * torch.randn(n, dim, generator=gen, dtype=f64)
    if diag:
        old_cov = torch.exp(torch.randn(n, dim, generator=gen, dtype=f64))
        cov = old_cov * torch.exp(0.3 * torch.randn(n, dim, generator=gen, dtype=f64))
    else:
        a = torch.randn(n, dim, dim, generator=gen, dtype=f64)
        old_cov = a @ a.transpose(-1, -2) / dim + 0.5 * torch.eye(dim, dtype=f64)
        factor = torch.eye(dim, dtype=f64) + 0.3 / math.sqrt(dim) * torch.randn(n, dim, dim, generator=gen, dtype=f64)
        cov = factor @ old_cov @ factor.transpose(-1, -2)
    return mean, cov, old_mean, old_cov


def time_kinds(kinds, batch, diag: bool, backward: bool, reps: int, mean_bound: float,
               cov_bound: float) -> dict[str, float]:
    """Median ms per kind; the kinds take turns within every repetition, so a change of the
    machine's load during the run hits the figure and its Frobenius floor alike."""
    mean, cov, old_mean, old_cov = batch
    mean = mean.clone().requires_grad_(backward)
    cov = cov.clone().requires_grad_(backward)
    samples = {kind: [] for kind in kinds}
    for i in range(reps + 2):
        for kind in kinds:
            start = time.perf_counter()
            proj_mean, proj_cov = project(kind, mean, cov, old_mean, old_cov, mean_bound, cov_bound,
                                          diag=diag)
            if backward:
                (proj_mean.sum() + proj_cov.sum()).backward()
                mean.grad = cov.grad = None
            if i >= 2:  # two warm-up runs
                samples[kind].append(time.perf_counter() - start)
    return {kind: 1e3 * statistics.median(times) for kind, times in samples.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batches", type=int, nargs="+", default=[512, 4096, 65536])
    parser.add_argument("--dims", type=int, nargs="+", default=[7, 17, 38])
    parser.add_argument("--kinds", nargs="+", default=["kl", "w2"], help="besides frob, always timed")
    parser.add_argument("--reps", type=int, default=15)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--goals", action="store_true", help="only the issue's two goal figures")
    parser.add_argument("--covs", nargs="+", choices=["diag", "full"], default=["diag", "full"],
                        help="covariance representations of the grid")
    parser.add_argument("--mean-bound", type=float, default=0.03)
    parser.add_argument("--cov-bound", type=float, default=0.005)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    if args.goals:
        configs = [(4096, 17, True, True), (512, 17, False, False)]
    else:
        configs = [(n, d, diag, bwd) for diag in (True, False) if ("diag" if diag else "full") in args.covs
                   for n in args.batches for d in args.dims for bwd in (False, True)]
    for n, dim, diag, backward in configs:
        base = {"bench": "projection", "batch": n, "dim": dim, "diag": diag,
                "pass": "fwd+bwd" if backward else "fwd", "threads": torch.get_num_threads()}
        if not diag and n * dim * dim > MAX_FULL_ENTRIES:
            print(json.dumps({**base, "skipped": f"n*d^2 > {MAX_FULL_ENTRIES:g} (memory)"}), flush=True)
            continue
        batch = make_batch(n, dim, diag)
        kinds = ["frob", *(["kl"] if args.goals else [k for k in args.kinds if k != "frob"])]
        times = time_kinds(kinds, batch, diag, backward, args.reps, args.mean_bound, args.cov_bound)
        floor_ms = times["frob"]
        for kind in kinds if not args.goals else ["kl"]:
            ms = times[kind]
            _, _, stats = project_with_stats(kind, *batch, args.mean_bound, args.cov_bound, diag=diag)
            record = {**base, "kind": kind, "ms": round(ms, 3), "frob_ms": round(floor_ms, 3),
                      "ratio_to_frob": round(ms / floor_ms, 3),
                      "cov_projected_fraction": round(stats.cov_projected_fraction, 4),
                      "mean_projected_fraction": round(stats.mean_projected_fraction, 4),
                      "solver_iterations": stats.solver_iterations,
                      "load_avg_1min": round(os.getloadavg()[0], 2)}
            if (n, dim, diag, backward) == (4096, 17, True, True) and kind == "kl":
                record["goal_ms"] = 5.0
            if (n, dim, diag, backward) == (512, 17, False, False) and kind == "kl":
                record["goal_ms"] = 20.0
            print(json.dumps(record), flush=True)


if __name__ == "__main__":
    main()
