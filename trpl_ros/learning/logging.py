"""Run logs: a CSV table, TensorBoard scalars and a terminal progress bar.

Each is a trainer callback (``on_train_start`` / ``on_iteration_end`` / ``on_train_end``).
Rows are keyed by ``iteration``; on resume, rows beyond the resumed iteration (written after
the last checkpoint of a crashed run) are dropped so the table matches the run it continues.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from pathlib import Path
from typing import Any


class CsvLogger:
    """Appends one row per iteration to ``path``; new metric keys widen the header."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.header: list[str] = []

    def _read(self) -> list[dict[str, str]]:
        if not self.path.is_file():
            return []
        with self.path.open(newline="") as f:
            return list(csv.DictReader(f))

    def _rewrite(self, rows: list[dict[str, Any]]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.header, restval="")
            writer.writeheader()
            writer.writerows(rows)

    def on_train_start(self, trainer) -> None:
        rows = [r for r in self._read() if int(r["iteration"]) <= trainer.iteration]
        self.header = list(rows[0].keys()) if rows else []
        if rows or self.path.exists():
            self._rewrite(rows)

    def on_iteration_end(self, trainer, metrics: dict[str, float]) -> None:
        row = {"iteration": trainer.iteration, "env_steps": trainer.env_steps, **metrics}
        new = [k for k in row if k not in self.header]
        if new or not self.path.exists():
            rows = self._read()
            self.header += new
            self._rewrite(rows + [row])
            return
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.header, restval="").writerow(row)

    def on_train_end(self, trainer) -> None:
        pass


class TensorBoardLogger:
    """Scalars at ``global_step = env_steps`` in ``log_dir``."""

    def __init__(self, log_dir: str | Path):
        self.log_dir = Path(log_dir)
        self.writer = None

    def on_train_start(self, trainer) -> None:
        from torch.utils.tensorboard import SummaryWriter  # heavy import, only when used
        self.writer = SummaryWriter(str(self.log_dir), purge_step=trainer.env_steps or None)

    def on_iteration_end(self, trainer, metrics: dict[str, float]) -> None:
        for key, value in metrics.items():
            if isinstance(value, (int, float)) and math.isfinite(value):
                self.writer.add_scalar(key, value, global_step=trainer.env_steps)
        self.writer.flush()

    def on_train_end(self, trainer) -> None:
        if self.writer is not None:
            self.writer.close()


class ProgressBar:
    """tqdm bar over iterations with env steps, steps/s, last evaluation and ETA."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled and sys.stderr.isatty()
        self.bar = None
        self.last_eval = "-"

    def on_train_start(self, trainer) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm
        self.bar = tqdm(total=trainer.cfg.trainer.iterations, initial=trainer.iteration, unit="it",
                        dynamic_ncols=True)
        self._t0, self._steps0 = time.perf_counter(), trainer.env_steps

    def on_iteration_end(self, trainer, metrics: dict[str, float]) -> None:
        if self.bar is None:
            return
        if "eval/return_mean" in metrics:
            succ = metrics.get("eval/success_rate", float("nan"))
            self.last_eval = f"{metrics['eval/return_mean']:.3g}" + ("" if math.isnan(succ) else f" ({succ:.0%})")
        sps = (trainer.env_steps - self._steps0) / max(time.perf_counter() - self._t0, 1e-9)
        self.bar.set_postfix(steps=trainer.env_steps, sps=f"{sps:.0f}", eval=self.last_eval, refresh=False)
        self.bar.update(1)

    def on_train_end(self, trainer) -> None:
        if self.bar is not None:
            self.bar.close()
