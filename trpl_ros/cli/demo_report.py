"""The demo's report: ``summary.json``, ``report.md`` and the closing lines (step 4 of
``trpl_ros.cli.demo``), and the progress bars of its training and evaluation steps.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path


class Progress:
    """A tqdm bar over training iterations on a terminal; a line every 10 % otherwise."""

    def __init__(self, total: int, desc: str, unit: str = "iteration"):
        self.total, self.desc, self.unit, self.last_eval = int(total), desc, unit, "-"
        self.tty = sys.stderr.isatty()
        self.bar = None
        self.t0 = time.perf_counter()
        self.shown = -1
        if self.tty:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, desc=desc, unit=unit[:3], dynamic_ncols=True)

    def update(self, iteration: int, metrics: dict) -> None:
        if metrics.get("eval/success_rate") is not None:
            self.last_eval = f"{metrics['eval/success_rate']:.0%}"
        train = metrics.get("charts/success_rate")
        post = {"eval_success": self.last_eval, "train_success": "-" if train is None else f"{train:.0%}"}
        if self.bar is not None:
            if self.unit == "iteration":
                self.bar.set_postfix(post, refresh=False)
            self.bar.update(iteration - self.bar.n)
            return
        step = max(1, self.total // 10)
        if iteration // step > self.shown or iteration == self.total:
            self.shown = iteration // step
            extra = (f", eval success {post['eval_success']}, train success {post['train_success']}"
                     if self.unit == "iteration" else "")
            print(f"{self.desc}: {self.unit} {iteration}/{self.total}{extra}, {time.perf_counter() - self.t0:.0f} s",
                  file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def finish_report(run_dir: Path, summary: dict, notes: list[str]) -> Path:
    """``summary.json`` and ``report.md`` of the run."""
    from trpl_ros.cli import artifacts as art

    files = summary.pop("_files")
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    files = {**files, "summary (JSON)": "summary.json", "node logs": "logs/"}
    shown = {k: v for k, v in summary.items() if k != "run_folder"}
    return art.write_report(run_dir / "report.md", shown, files, notes)


def print_summary(summary: dict, namespaces: list[str]) -> None:
    """The demo's closing lines."""
    n = summary["episodes"]
    ok = round(summary["success_rate"] * n)
    stacks = f"{len(namespaces)} stack{'s' if len(namespaces) > 1 else ''}"
    lines = [
        f"trpl_ros demo: {summary['method']} on {summary['task']}, {n} evaluation episodes through sim_node + controller_node + "
        f"planner_node{' + goal_switch_node' if summary.get('goal_switch', '').startswith('task/goal') else ''} "
        f"(lockstep, {stacks})",
        f"  success rate      {summary['success_rate']:.2f} ({ok}/{n})",
        f"  mean final error  {summary['mean_final_error_m'] * 1e3:.1f} mm",
        f"  mean energy       {summary['mean_energy']:.1f} N^2 m^2 (sum over steps of |tau - g(q)|^2)",
        f"  mean return       {summary['mean_return']:.3f}",
        f"  training          {summary['training_iterations']} iterations by {summary['trained_by']}, "
        f"{summary['training_s']:.0f} s",
        f"  evaluation        {summary['evaluation_s']:.1f} s through the nodes",
        f"  wall time         {summary['wall_time_s']:.0f} s",
        f"  artifacts         {summary['run_folder']}/ (report.md)",
    ]
    if "goal_switch" in summary:
        lines.insert(2, f"  goal switch       {summary['goal_switch']}; drawn switch seen in "
                        f"{summary['episodes_with_the_drawn_switch']} episodes")
    print("\n".join(lines), flush=True)
