"""The one training loop: seeding, counters, callbacks, evaluation cadence, save / resume, close.

Every trainer (``onpolicy.Trainer``, ``vlearn.VlearnTrainer``, ``mp3.MP3Trainer``,
``mp3_vlearn.MP3VlearnTrainer``) is a ``TrainerBase`` with small hooks:

- ``iterate() -> (metrics, timings)``: collect and update once, advancing ``iteration``;
- ``evaluate() -> metrics``: the deterministic evaluation (run when due, after ``iterate``);
- ``checkpoint_modules()`` / ``checkpoint_optimizers()``: what a checkpoint holds, by prefix;
- ``extra_tensors()`` / ``load_extra(tensors, path)``: anything else (a replay buffer);
- ``checkpoint_meta()`` / ``restore_meta(meta)`` / ``check_checkpoint(meta, path)``: the
  metadata of this kind of trainer and the check that a file is one of its checkpoints;
- ``close()``: release environments or episode sources.

Callbacks are the extension point (objects with ``on_train_start(trainer)``,
``on_iteration_end(trainer, metrics)`` and ``on_train_end(trainer)``; returning False from
``on_iteration_end`` stops training), run in a ``TrainingSession``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np
import torch

from trpl_ros.learning.checkpoint import (CheckpointError, checkpoint_config, load_checkpoint, load_module,
                                          load_optimizers, module_tensors, optimizers_tensors, save_checkpoint)
from trpl_ros.learning.config import from_dict, to_dict
from trpl_ros.learning.logging import CsvLogger, ProgressBar, TensorBoardLogger
from trpl_ros.learning.trainers.session import TrainingSession


def derived_seeds(seed: int, *keys: int, n: int) -> list[int]:
    """``n`` independent 31-bit seeds for the stream (seed, *keys) (numpy SeedSequence)."""
    return [int(s) for s in np.random.SeedSequence([seed, *keys]).generate_state(n) % (2 ** 31)]


def run_training(trainer) -> dict[str, float]:
    """The loop every trainer shares: ``train_iteration`` until ``cfg.trainer.iterations``, in a
    ``TrainingSession`` (an ``on_iteration_end`` returning False stops); the last metrics."""
    metrics: dict[str, float] = {}
    session = TrainingSession(trainer)
    session.start()
    try:
        while trainer.iteration < trainer.cfg.trainer.iterations:
            metrics = trainer.train_iteration()
            if session.after_iteration(metrics):
                break
    finally:
        session.finish(save_latest=False)
    return metrics


def record_if_best(trainer, metrics: dict[str, float]) -> bool:
    """Whether this evaluation beats ``trainer.best`` (success rate first, then return; a missing
    success rate ranks lowest); updates ``trainer.best`` when it does."""
    if "eval/return_mean" not in metrics:
        return False
    succ = metrics.get("eval/success_rate", float("nan"))
    key = [-math.inf if math.isnan(succ) else succ, metrics["eval/return_mean"]]
    if trainer.best is None or key > trainer.best:
        trainer.best = key
        return True
    return False


def restore_replay_buffer(buffer, tensors: dict[str, torch.Tensor], path: Path, prefix: str = "buffer") -> None:
    """Refill ``buffer`` from a checkpoint's ``<prefix>/*`` tensors, if it saved them."""
    if f"{prefix}/obs" not in tensors:
        return
    try:
        buffer.load_state_tensors(tensors, prefix)
    except (KeyError, ValueError) as err:
        raise CheckpointError(f"checkpoint {path}: replay buffer does not fit ({err})") from None


class TrainerBase:
    """Owns the seeding, counters, callbacks and checkpoints of one run (see the module docstring).

    A subclass's ``__init__`` calls ``_seed(cfg)`` first (before any network is built, so that
    initialisation draws from the seeded global generator) and ``_start_run(...)`` last.
    """

    config_class: type
    """The experiment config dataclass checkpoints of this trainer are read back into."""
    required_meta = ("iteration", "env_steps", "optimizer_param_groups")
    """Metadata keys without which a file is not a training checkpoint of this trainer."""

    # ---------------------------------------------------------------- construction
    def _seed(self, cfg) -> None:
        self.cfg = cfg
        torch.set_num_threads(cfg.trainer.torch_threads)
        torch.manual_seed(cfg.seed)

    def _start_run(self, callbacks: Sequence[Any], default_callbacks: bool) -> None:
        """Generator, counters, run directory and callbacks (CSV, TensorBoard, checkpoints,
        progress bar, then ``callbacks``; only ``callbacks`` without ``default_callbacks``)."""
        t = self.cfg.trainer
        self.generator = torch.Generator().manual_seed(self.cfg.seed)
        self.iteration = 0
        self.env_steps = 0
        self.best: Optional[list[float]] = None
        self.out_dir = Path(t.out_dir)
        self.callbacks: list[Any] = []
        if default_callbacks:
            self.callbacks.append(CsvLogger(self.out_dir / "progress.csv"))
            if t.tensorboard:
                self.callbacks.append(TensorBoardLogger(self.out_dir / "tb"))
            self.callbacks += [CheckpointCallback(), ProgressBar(t.progress_bar)]
        self.callbacks += list(callbacks)

    # ---------------------------------------------------------------- hooks
    def iterate(self) -> tuple[dict[str, float], dict[str, float]]:
        """Collect and update once, advancing ``iteration``: (metrics, ``time/*`` metrics)."""
        raise NotImplementedError

    def evaluate(self) -> dict[str, float]:
        raise NotImplementedError

    def checkpoint_modules(self) -> dict[str, torch.nn.Module]:
        """Prefix -> module of every network (and normalizer) a checkpoint holds."""
        raise NotImplementedError

    def checkpoint_optimizers(self) -> dict[str, torch.optim.Optimizer]:
        raise NotImplementedError

    def extra_tensors(self) -> dict[str, torch.Tensor]:
        """Tensors beyond modules, optimizers and generators (e.g. the replay buffer)."""
        return {}

    def load_extra(self, tensors: dict[str, torch.Tensor], path: Path) -> None:
        pass

    def checkpoint_meta(self) -> dict[str, Any]:
        """Metadata of this trainer beyond config, counters, best and optimizer groups."""
        return {}

    def restore_meta(self, meta: dict[str, Any]) -> None:
        pass

    def check_checkpoint(self, meta: dict[str, Any], path: Path) -> None:
        """Raise ``CheckpointError`` unless ``meta`` is a training checkpoint of this trainer."""
        for key in self.required_meta:
            if key not in meta:
                raise CheckpointError(f"checkpoint {path}: not a training checkpoint (no '{key}')")

    def close(self) -> None:
        pass

    # ---------------------------------------------------------------- loop
    def eval_due(self) -> bool:
        """Whether the iteration just finished is evaluated (every ``eval_every``, and the last)."""
        t = self.cfg.trainer
        return bool(t.eval_every and self.iteration % t.eval_every == 0) or self.iteration == t.iterations

    def train_iteration(self) -> dict[str, float]:
        """One ``iterate`` (+ evaluation when due); advances ``iteration``."""
        metrics, timings = self.iterate()
        if self.eval_due():
            metrics.update(self.evaluate())
        metrics.update(timings)
        return metrics

    def train(self) -> dict[str, float]:
        """Run until ``trainer.iterations``; returns the last iteration's metrics."""
        return run_training(self)

    def is_best(self, metrics: dict[str, float]) -> bool:
        """Record and report whether this evaluation beats the best (success, then return)."""
        return record_if_best(self, metrics)

    # ---------------------------------------------------------------- checkpoints
    def state_tensors(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """The full training state: (tensors, JSON metadata) of a checkpoint."""
        tensors: dict[str, torch.Tensor] = {}
        for prefix, module in self.checkpoint_modules().items():
            tensors.update(module_tensors(prefix, module))
        tensors.update({"rng/generator": self.generator.get_state(), "rng/torch": torch.get_rng_state()})
        tensors.update(self.extra_tensors())
        opt_tensors, groups = optimizers_tensors(self.checkpoint_optimizers())
        tensors.update(opt_tensors)
        meta = {"config": to_dict(self.cfg), "iteration": self.iteration, "env_steps": self.env_steps,
                "best": self.best, "optimizer_param_groups": groups, **self.checkpoint_meta()}
        return tensors, meta

    def save(self, path: str | Path) -> Path:
        """Write the full training state to ``path`` (atomic)."""
        return save_checkpoint(path, *self.state_tensors())

    def load_state(self, path: str | Path) -> None:
        """Restore the full training state from checkpoint ``path`` (written by ``save``)."""
        path = Path(path)
        tensors, meta = load_checkpoint(path)
        self.check_checkpoint(meta, path)
        for prefix, module in self.checkpoint_modules().items():
            load_module(prefix, module, tensors, path)
        load_optimizers(path, self.checkpoint_optimizers(), tensors, meta)
        self.load_extra(tensors, path)
        self.generator.set_state(tensors["rng/generator"])
        torch.set_rng_state(tensors["rng/torch"])
        self.iteration, self.env_steps = int(meta["iteration"]), int(meta["env_steps"])
        self.best = meta.get("best")
        self.restore_meta(meta)

    @classmethod
    def from_checkpoint(cls, path: str | Path, *args, config_edit: Optional[Callable[[dict], dict]] = None,
                        **kwargs):
        """A trainer resumed from ``path`` with the checkpoint's config (optionally edited);
        ``args`` / ``kwargs`` go to the constructor after the config."""
        data = checkpoint_config(path, config_edit)
        trainer = cls(from_dict(cls.config_class, data), *args, **kwargs)
        trainer.load_state(path)
        return trainer


class CheckpointCallback:
    """Writes ``checkpoints/latest.safetensors`` every ``checkpoint_every`` iterations and at
    the end, and ``checkpoints/best.safetensors`` whenever an evaluation is the best so far."""

    def on_train_start(self, trainer) -> None:
        pass

    def on_iteration_end(self, trainer, metrics: dict[str, float]) -> None:
        directory = trainer.out_dir / "checkpoints"
        every = trainer.cfg.trainer.checkpoint_every
        best = trainer.is_best(metrics)
        if (every and trainer.iteration % every == 0) or trainer.iteration == trainer.cfg.trainer.iterations:
            trainer.save(directory / "latest.safetensors")
        if best:
            trainer.save(directory / "best.safetensors")

    def on_train_end(self, trainer) -> None:
        pass
