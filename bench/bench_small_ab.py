"""A/B timing of the diagonal CPU projection path (``_small_diag``): the working tree's module
against the one of a git revision (or a file), interleaved rep by rep in one process so that the
machine's load hits both alike; optionally the general torch path as a third column.

Each figure is the issue-17 measure of ``bench_projections.py --small-only``: ``project`` then
``(proj_mean.sum() + proj_cov.sum()).backward()``, on its ``make_batch`` (nearly every state
violates both bounds), bounds 0.03 / 0.005, one JSON line per size and kind with median and min
ms per variant and ``new/old`` (median ratio). The other module is swapped in as
``trust_region_layer._small_diag``; it must import only what the working tree still has.

    python bench/bench_small_ab.py --old HEAD~1                       # 32x17, 160x35; kl w2 frob
    python bench/bench_small_ab.py --old HEAD~1 --sizes 4096x17 65536x17 --torch --reps 20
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

from trpl_ros.learning.projections import _small_diag, project, trust_region_layer  # noqa: E402

MODULE = "trpl_ros/learning/projections/_small_diag.py"


def load_old(spec: str) -> types.ModuleType:
    path = Path(spec)
    if not path.is_file():  # a git revision
        source = subprocess.run(["git", "show", f"{spec}:{MODULE}"], check=True, capture_output=True,
                                text=True, cwd=Path(__file__).resolve().parents[1]).stdout
        handle = tempfile.NamedTemporaryFile("w", suffix="_small_diag_old.py", delete=False)
        handle.write(source)
        handle.close()
        path = Path(handle.name)
    module_spec = importlib.util.spec_from_file_location("small_diag_old", path)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    if path != Path(spec):
        path.unlink()
    return module


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--old", required=True, help="git revision or path of the other _small_diag.py")
    parser.add_argument("--sizes", nargs="+", default=["32x17", "160x35"], help="batch x dim")
    parser.add_argument("--kinds", nargs="+", default=["kl", "w2", "frob"])
    parser.add_argument("--reps", type=int, default=300)
    parser.add_argument("--torch", action="store_true", help="also the general torch path")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    variants = {"old": load_old(args.old), "new": _small_diag}
    if args.torch:
        variants["torch"] = types.SimpleNamespace(applies=lambda *a: False)
    for size in args.sizes:
        n, dim = (int(v) for v in size.split("x"))
        mean, cov, old_mean, old_cov = make_batch(n, dim, True)
        mean.requires_grad_()
        cov.requires_grad_()
        for kind in args.kinds:
            times = {name: [] for name in variants}
            for i in range(args.reps + 5):
                for name, module in variants.items():
                    trust_region_layer._small_diag = module
                    start = time.perf_counter()
                    proj_mean, proj_cov = project(kind, mean, cov, old_mean, old_cov, 0.03, 0.005, diag=True)
                    (proj_mean.sum() + proj_cov.sum()).backward()
                    elapsed = time.perf_counter() - start
                    mean.grad = cov.grad = None
                    if i >= 5:  # warm-up
                        times[name].append(elapsed)
            trust_region_layer._small_diag = _small_diag
            record = {"figure": "projection_small_ab", "kind": kind, "batch": n, "dim": dim,
                      "old": args.old, "reps": args.reps, "threads": torch.get_num_threads(),
                      "load_avg_1min": round(os.getloadavg()[0], 2)}
            for name, samples in times.items():
                record[f"{name}_ms"] = round(1e3 * statistics.median(samples), 4)
                record[f"{name}_min_ms"] = round(1e3 * min(samples), 4)
            record["new/old"] = round(statistics.median(times["new"]) / statistics.median(times["old"]), 3)
            print(json.dumps(record), flush=True)


if __name__ == "__main__":
    main()
