"""The lifecycle of one training run around a trainer, for every driver of it.

``run_training`` (the ``train`` CLI, the bench) drives a trainer iteration by iteration;
``learner_node`` drives one from a timer (local rollouts) or from episodes arriving over ROS.
Both open a ``TrainingSession``: ``start`` runs the callbacks' ``on_train_start``,
``after_iteration`` their ``on_iteration_end`` (any False stops) and says whether the run is
over, ``finish`` saves the latest state if no checkpoint holds it yet and runs
``on_train_end`` once. The trainer is anything with ``cfg``, ``callbacks``, ``iteration``,
``out_dir`` and ``save``.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from trpl_ros.learning.config import to_dict


class TrainingSession:
    """Start, per-iteration and end hooks of one run of ``trainer``.

    Attributes
    ----------
    saved_iteration : int
        The iteration the latest checkpoint on disk holds (``CheckpointCallback`` writes one
        every ``trainer.checkpoint_every`` iterations and at the last).
    """

    def __init__(self, trainer):
        self.trainer = trainer
        self.saved_iteration = int(trainer.iteration)
        self.finished = False

    @property
    def latest_path(self) -> Path:
        """``<out_dir>/checkpoints/latest.safetensors``."""
        return Path(self.trainer.out_dir) / "checkpoints" / "latest.safetensors"

    def write_config(self) -> Path:
        """Write the resolved config to ``<out_dir>/config.yaml`` (creating ``out_dir``)."""
        out = Path(self.trainer.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        path = out / "config.yaml"
        path.write_text(yaml.safe_dump(to_dict(self.trainer.cfg), sort_keys=False))
        return path

    def start(self) -> None:
        """The callbacks' ``on_train_start``."""
        for cb in self.trainer.callbacks:
            cb.on_train_start(self.trainer)

    def after_iteration(self, metrics: dict[str, float]) -> bool:
        """Run every callback's ``on_iteration_end`` (all of them, even after a stop); whether
        the run is over (a callback returned False, or ``trainer.iterations`` is reached)."""
        t = self.trainer
        stop = False
        for cb in t.callbacks:
            stop |= cb.on_iteration_end(t, metrics) is False
        every = t.cfg.trainer.checkpoint_every
        if (every and t.iteration % every == 0) or t.iteration == t.cfg.trainer.iterations:
            self.saved_iteration = t.iteration  # what CheckpointCallback has just written
        return stop or t.iteration >= t.cfg.trainer.iterations

    def finish(self, save_latest: bool = True) -> None:
        """End the run once: save the latest state if newer than ``saved_iteration`` (only
        between iterations, where it is complete) and run the callbacks' ``on_train_end``."""
        if self.finished:
            return
        self.finished = True
        t = self.trainer
        if save_latest and t.iteration > self.saved_iteration:
            t.save(self.latest_path)
            self.saved_iteration = t.iteration
        for cb in t.callbacks:
            cb.on_train_end(t)
