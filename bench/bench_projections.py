"""Wall time of the trust-region projection layer: forward and forward+backward, per kind, diagonal
and full covariance, batch x action dimension (issue 5).

Prints one JSON line per figure: median milliseconds over ``--reps`` runs, the fraction of states
projected, and the ratio to the closed-form Frobenius projection of the same batch, timed in the
same run, interleaved rep by rep (the floor), and the machine's 1-minute load average. Goals (2-core CPU): diag KL at 4096 x 17 fwd+bwd < 5 ms; full KL at
512 x 17 fwd < 20 ms.

    python bench/bench_projections.py                  # the issue's grid (minutes)
    python bench/bench_projections.py --goals          # only the two goal figures
    python bench/bench_projections.py --batches 512 4096 --dims 17 --kinds kl --covs full
    python bench/bench_projections.py --small --threads 1   # issue 17: batches 1 .. 256, x 17

``--small`` adds (or, with ``--small-only``, prints only) the fixed-cost figures of issue 17: per
kind and covariance, batches 1, 8, 32, 64, 256 at ``--small-dim`` (17), one JSON line
``{"figure": "projection_small", "kind", "cov", "batch", "dim", "fwd_ms", "fwd_bwd_ms", "ratio"}``
with min and median over ``--small-reps`` and ``ratio`` the median forward + backward over that
of a plain PPO clipped-surrogate forward + backward on the same batch, timed in the same run,
interleaved rep by rep. Goals (one thread): diag KL 32 x 17 fwd+bwd <= 0.15 ms, full KL <= 0.6 ms.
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


SMALL_BATCHES = (1, 8, 32, 64, 256)
SMALL_GOALS_MS = {("kl", "diag", 32): 0.15, ("kl", "full", 32): 0.6}


def ppo_surrogate_step(mean, cov, actions, old_log_prob, advantages, diag: bool, clip: float = 0.2):
    """A plain PPO clipped surrogate, forward + backward: the small-batch reference."""
    diff = actions - mean
    if diag:
        log_prob = -0.5 * ((diff.square() / cov).sum(-1) + cov.log().sum(-1))
    else:
        chol = torch.linalg.cholesky(cov)
        z = torch.linalg.solve_triangular(chol, diff.unsqueeze(-1), upper=False).squeeze(-1)
        log_prob = -0.5 * z.square().sum(-1) - torch.diagonal(chol, dim1=-2, dim2=-1).log().sum(-1)
    ratio = torch.exp(log_prob - old_log_prob)
    loss = -torch.minimum(ratio * advantages, ratio.clamp(1.0 - clip, 1.0 + clip) * advantages).mean()
    loss.backward()


def time_small(kind: str, batch, diag: bool, reps: int, mean_bound: float, cov_bound: float):
    """Forward, forward + backward and the PPO reference, interleaved; lists of seconds."""
    mean, cov, old_mean, old_cov = batch
    mean = mean.clone().requires_grad_()
    cov = cov.clone().requires_grad_()
    gen = torch.Generator().manual_seed(1)
    actions = old_mean + torch.randn(old_mean.shape, generator=gen, dtype=old_mean.dtype)
    old_log_prob = torch.randn(old_mean.shape[0], generator=gen, dtype=old_mean.dtype)
    advantages = torch.randn(old_mean.shape[0], generator=gen, dtype=old_mean.dtype)
    fwd, fwd_bwd, ppo = [], [], []
    for i in range(reps + 5):
        start = time.perf_counter()
        project(kind, mean, cov, old_mean, old_cov, mean_bound, cov_bound, diag=diag)
        t_fwd = time.perf_counter() - start
        start = time.perf_counter()
        proj_mean, proj_cov = project(kind, mean, cov, old_mean, old_cov, mean_bound, cov_bound, diag=diag)
        (proj_mean.sum() + proj_cov.sum()).backward()
        t_fwd_bwd = time.perf_counter() - start
        mean.grad = cov.grad = None
        start = time.perf_counter()
        ppo_surrogate_step(mean, cov, actions, old_log_prob, advantages, diag)
        t_ppo = time.perf_counter() - start
        mean.grad = cov.grad = None
        if i >= 5:  # warm-up
            fwd.append(t_fwd)
            fwd_bwd.append(t_fwd_bwd)
            ppo.append(t_ppo)
    return fwd, fwd_bwd, ppo


def run_small(args) -> None:
    for diag in (True, False):
        cov_name = "diag" if diag else "full"
        if cov_name not in args.covs:
            continue
        for n in SMALL_BATCHES:
            batch = make_batch(n, args.small_dim, diag)
            for kind in ("kl", "w2", "frob"):
                fwd, fwd_bwd, ppo = time_small(kind, batch, diag, args.small_reps, args.mean_bound,
                                               args.cov_bound)
                med = statistics.median
                record = {"figure": "projection_small", "kind": kind, "cov": cov_name, "batch": n,
                          "dim": args.small_dim, "fwd_ms": round(1e3 * med(fwd), 4),
                          "fwd_bwd_ms": round(1e3 * med(fwd_bwd), 4),
                          "ratio": round(med(fwd_bwd) / med(ppo), 3),
                          "fwd_min_ms": round(1e3 * min(fwd), 4),
                          "fwd_bwd_min_ms": round(1e3 * min(fwd_bwd), 4),
                          "ppo_fwd_bwd_ms": round(1e3 * med(ppo), 4),
                          "ppo_fwd_bwd_min_ms": round(1e3 * min(ppo), 4),
                          "reps": args.small_reps, "threads": torch.get_num_threads(),
                          "load_avg_1min": round(os.getloadavg()[0], 2)}
                goal = SMALL_GOALS_MS.get((kind, cov_name, n))
                if goal is not None and args.small_dim == 17:
                    record["goal_fwd_bwd_ms"] = goal
                print(json.dumps(record), flush=True)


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
    parser.add_argument("--small", action="store_true",
                        help="add the small-batch figures (issue 17): batches 1, 8, 32, 64, 256")
    parser.add_argument("--small-only", action="store_true", help="only the small-batch figures")
    parser.add_argument("--small-dim", type=int, default=17)
    parser.add_argument("--small-reps", type=int, default=200)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.small or args.small_only:
        run_small(args)
        if args.small_only:
            return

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
