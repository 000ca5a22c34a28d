"""A/B timing of the full-covariance CPU projection path (``_small_full`` and its kernels
``_full_kernels``): the working tree's against a git revision's, interleaved rep by rep in one
process so that the machine's load hits both alike; optionally the general torch path too.

Each figure is the issue-17 measure of ``bench_projections.py --small-only``: ``project`` then
``(proj_mean.sum() + proj_cov.sum()).backward()`` on its ``make_batch`` (full covariances, nearly
every state violates both bounds), bounds 0.03 / 0.005, one JSON line per size and kind with
median and min ms per variant and ``new/old`` (median ratio). The revision's two modules are
written once to a folder named by their blob hashes under the temp dir (so numba's cache keeps
their compiled kernels from run to run; the first run compiles, about a minute) and swapped in
as ``trust_region_layer._small_full``; they must import only what the working tree still has.

    python bench/bench_small_full_ab.py --old HEAD~1                 # 32 x 17, kl and frob
    python bench/bench_small_full_ab.py --old HEAD~1 --sizes 1x17 8x17 32x17 --torch
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_projections import make_batch  # noqa: E402

from trpl_ros.learning.projections import _small_full, project, trust_region_layer  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "trpl_ros/learning/projections"


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], check=True, capture_output=True, text=True, cwd=ROOT).stdout


def _load(name: str, path: Path) -> types.ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # numba's cache wants the module importable by name
    spec.loader.exec_module(module)
    return module


def load_old(rev: str) -> types.ModuleType:
    """The revision's ``_small_full``, wired to the revision's ``_full_kernels``."""
    blobs = [_git("rev-parse", f"{rev}:{PACKAGE}/{name}.py").strip() for name in ("_small_full", "_full_kernels")]
    folder = Path(tempfile.gettempdir()) / "trpl_full_ab" / "_".join(b[:12] for b in blobs)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name in ("_small_full", "_full_kernels"):
        path = folder / f"{name}_old.py"
        if not path.is_file():  # an unchanged file keeps numba's cache valid
            path.write_text(_git("show", f"{rev}:{PACKAGE}/{name}.py"))
        paths[name] = path
    kernels = _load("full_kernels_old", paths["_full_kernels"])
    module = _load("small_full_old", paths["_small_full"])
    module._KERNELS = kernels
    return module


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--old", required=True, help="git revision of the other _small_full / _full_kernels")
    parser.add_argument("--sizes", nargs="+", default=["32x17"], help="batch x dim")
    parser.add_argument("--kinds", nargs="+", default=["kl", "frob"])
    parser.add_argument("--reps", type=int, default=200)
    parser.add_argument("--torch", action="store_true", help="also the general torch path")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    variants = {"old": load_old(args.old), "new": _small_full}
    if args.torch:
        variants["torch"] = types.SimpleNamespace(applies=lambda *a: False)
    for size in args.sizes:
        n, dim = (int(v) for v in size.split("x"))
        mean, cov, old_mean, old_cov = make_batch(n, dim, False)
        mean.requires_grad_()
        cov.requires_grad_()
        for kind in args.kinds:
            times = {name: [] for name in variants}
            for i in range(args.reps + 5):
                for name, module in variants.items():
                    trust_region_layer._small_full = module
                    start = time.perf_counter()
                    proj_mean, proj_cov = project(kind, mean, cov, old_mean, old_cov, 0.03, 0.005, diag=False)
                    (proj_mean.sum() + proj_cov.sum()).backward()
                    elapsed = time.perf_counter() - start
                    mean.grad = cov.grad = None
                    if i >= 5:  # warm-up (and, on a first run, compilation)
                        times[name].append(elapsed)
            trust_region_layer._small_full = _small_full
            record = {"figure": "projection_small_full_ab", "kind": kind, "batch": n, "dim": dim,
                      "old": args.old, "reps": args.reps, "threads": torch.get_num_threads(),
                      "load_avg_1min": round(os.getloadavg()[0], 2)}
            for name, samples in times.items():
                record[f"{name}_ms"] = round(1e3 * statistics.median(samples), 4)
                record[f"{name}_min_ms"] = round(1e3 * min(samples), 4)
            record["new/old"] = round(statistics.median(times["new"]) / statistics.median(times["old"]), 3)
            print(json.dumps(record), flush=True)


if __name__ == "__main__":
    main()
