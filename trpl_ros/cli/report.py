"""``report``: aggregate runs over seeds into IQM with 95% stratified-bootstrap CIs and draw
learning curves.

    report RUN_DIR [RUN_DIR ...] [--metric eval/success_rate] [--out curves.png]

Runs are grouped by the experiment ``name`` in their ``config.yaml``; each group is one
algorithm, and (as in rliable) runs are stratified by environment id. Prints one JSON line per
group: the IQM of the final value of ``--metric`` and its 95% CI.

The interval is a percentile bootstrap that resamples runs with replacement *within each
environment* (Agarwal et al., 2021). The statistic is ``rliable.metrics.aggregate_iqm``; the
resampling is done here because ``rliable.library`` needs the ``arch`` package, which does not
import with pandas 3.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import yaml
from rliable.metrics import aggregate_iqm


def stratified_bootstrap_ci(scores: dict[str, np.ndarray], reps: int = 2000, confidence: float = 0.95,
                            seed: int = 0) -> tuple[float, float, float]:
    """IQM and its percentile CI over runs, resampling within each task.

    Parameters
    ----------
    scores : dict of task -> array, shape [runs_of_task]
    reps : int, confidence : float, seed : int

    Returns
    -------
    (iqm, low, high)
    """
    if not scores or any(len(v) == 0 for v in scores.values()):
        raise ValueError("scores: expected at least one run per task")
    rng = np.random.default_rng(seed)
    point = float(aggregate_iqm(np.concatenate(list(scores.values()))))
    stats = np.empty(reps)
    for r in range(reps):
        resampled = [v[rng.integers(0, len(v), len(v))] for v in scores.values()]
        stats[r] = aggregate_iqm(np.concatenate(resampled))
    alpha = (1.0 - confidence) / 2.0
    return point, float(np.quantile(stats, alpha)), float(np.quantile(stats, 1.0 - alpha))


def read_run(run_dir: Path, metric: str) -> tuple[str, str, np.ndarray, np.ndarray]:
    """(name, env id, env_steps [k], metric [k]) of the rows of ``progress.csv`` that have it."""
    config_path, csv_path = run_dir / "config.yaml", run_dir / "progress.csv"
    if not csv_path.is_file():
        raise ValueError(f"{run_dir}: no progress.csv (is it a run directory written by train?)")
    cfg = yaml.safe_load(config_path.read_text()) if config_path.is_file() else {}
    steps, values = [], []
    with csv_path.open(newline="") as f:
        for row in csv.DictReader(f):
            if row.get(metric) not in (None, "") and not math.isnan(float(row[metric])):
                steps.append(int(row["env_steps"]))
                values.append(float(row[metric]))
    if not values:
        raise ValueError(f"{run_dir}: progress.csv has no values of {metric!r}")
    name = cfg.get("name", run_dir.parent.name)
    return name, cfg.get("env", {}).get("id", "?"), np.array(steps), np.array(values)


def plot_curves(curves: dict[str, list[tuple[np.ndarray, np.ndarray]]], metric: str, path: Path,
                reps: int) -> None:
    """IQM across runs at each logged step, with its 95% bootstrap band, one line per group."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, runs in sorted(curves.items()):
        n = min(len(v) for _, v in runs)
        steps = runs[0][0][:n]
        table = np.stack([v[:n] for _, v in runs])  # [runs, points]
        band = np.array([stratified_bootstrap_ci({"all": table[:, j]}, reps=reps) for j in range(n)])
        ax.plot(steps, band[:, 0], label=f"{name} ({len(runs)} runs)")
        ax.fill_between(steps, band[:, 1], band[:, 2], alpha=0.25)
    ax.set_xlabel("environment steps")
    ax.set_ylabel(f"{metric} (IQM, 95% CI)")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="report", description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run directories (written by train)")
    ap.add_argument("--metric", default="eval/return_mean", help="column of progress.csv")
    ap.add_argument("--out", type=Path, default=Path("learning_curves.png"), help="PNG of the curves")
    ap.add_argument("--reps", type=int, default=2000, help="bootstrap resamples")
    args = ap.parse_args(argv)
    finals: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    curves: dict[str, list] = defaultdict(list)
    try:
        for run in args.runs:
            name, env_id, steps, values = read_run(run, args.metric)
            finals[name][env_id].append(values[-1])
            curves[name].append((steps, values))
    except ValueError as err:
        print(f"report: error: {err}", file=sys.stderr)
        return 2
    for name, by_env in sorted(finals.items()):
        iqm, low, high = stratified_bootstrap_ci({k: np.array(v) for k, v in by_env.items()}, reps=args.reps)
        print(json.dumps({"group": name, "metric": args.metric, "iqm": iqm, "ci95": [low, high],
                          "runs": sum(len(v) for v in by_env.values()), "envs": sorted(by_env)}))
    plot_curves(curves, args.metric, args.out, reps=min(args.reps, 500))
    return 0


if __name__ == "__main__":
    sys.exit(main())
