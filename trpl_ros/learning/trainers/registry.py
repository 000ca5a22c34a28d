"""One registry of training algorithms: ``algorithm.name`` -> (config class, trainer class).

Every entry point asks it: ``train`` (which trainer a config or a checkpoint builds),
``evaluate`` (how a checkpoint is evaluated) and ``learner_node`` (which trainer it drives). A
config without ``algorithm.name`` is the on-policy trainer (PPO or TRPL by
``algorithm.surrogate``). Episodic algorithms train on MP episodes: they need an episode source
(``trpl_ros.sim.mp3_wiring`` in-process, or ``learner_node``'s episodes over ROS).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from trpl_ros.learning.config import ConfigError, ExperimentConfig, from_dict, read_config_data
from trpl_ros.learning.mp3_config import MP3ExperimentConfig
from trpl_ros.learning.trainers.mp3 import MP3Trainer
from trpl_ros.learning.trainers.mp3_vlearn import MP3VlearnExperimentConfig, MP3VlearnTrainer
from trpl_ros.learning.trainers.onpolicy import Trainer
from trpl_ros.learning.trainers.vlearn import VlearnExperimentConfig, VlearnTrainer


@dataclasses.dataclass(frozen=True)
class Algorithm:
    """One registered training algorithm."""

    name: str
    config_class: type
    trainer_class: type
    episodic: bool
    """Trains on MP episodes (the trainer takes ``make_rollouts``; checkpoints carry a skill)."""
    evaluation: str
    """How ``evaluate`` runs a checkpoint: ``mp3`` (skill episodes), ``vlearn`` or ``step``
    (Gymnasium envs)."""


ON_POLICY = "onpolicy"
"""The name of the algorithm of a config without ``algorithm.name``."""

ALGORITHMS = {a.name: a for a in (
    Algorithm(ON_POLICY, ExperimentConfig, Trainer, episodic=False, evaluation="step"),
    Algorithm("vlearn", VlearnExperimentConfig, VlearnTrainer, episodic=False, evaluation="vlearn"),
    Algorithm("mp3", MP3ExperimentConfig, MP3Trainer, episodic=True, evaluation="mp3"),
    Algorithm("mp3_vlearn", MP3VlearnExperimentConfig, MP3VlearnTrainer, episodic=True, evaluation="mp3"),
)}
"""``algorithm.name`` -> ``Algorithm``."""


def _declared_name(data: Any) -> Any:
    algorithm = data.get("algorithm") if isinstance(data, dict) else None
    return algorithm.get("name") if isinstance(algorithm, dict) else None


def algorithm_of(data: dict) -> Algorithm:
    """The algorithm of a raw experiment mapping (a YAML file's, or a checkpoint's ``config``).

    Raises
    ------
    ConfigError
        For an ``algorithm.name`` that is not registered (on-policy configs have none).
    """
    name = _declared_name(data)
    if name is None:
        return ALGORITHMS[ON_POLICY]
    if name not in ALGORITHMS or name == ON_POLICY:
        known = sorted(n for n in ALGORITHMS if n != ON_POLICY)
        raise ConfigError(f"algorithm.name: expected one of {known} (or none for PPO / TRPL), got {name!r}")
    return ALGORITHMS[name]


def algorithm_of_config(cfg: Any) -> Algorithm:
    """The algorithm whose config class ``cfg`` is an instance of (exactly)."""
    for algorithm in ALGORITHMS.values():
        if type(cfg) is algorithm.config_class:
            return algorithm
    raise TypeError(f"cfg: expected the config of a registered algorithm, got {type(cfg).__name__}")


def load_experiment(path: str | Path | None, overrides: list[str] | None = None) -> tuple[Algorithm, Any]:
    """(algorithm, typed config) of the experiment YAML ``path`` plus ``key=value`` overrides."""
    data = read_config_data(path, overrides)
    algorithm = algorithm_of(data)
    return algorithm, from_dict(algorithm.config_class, data)


def checkpoint_evaluation(meta: dict[str, Any]) -> str:
    """``evaluate``'s kind (``mp3``, ``vlearn`` or ``step``) of a checkpoint's metadata ``meta``.

    A checkpoint with a ``skill`` description is an MP skill; otherwise the config's
    ``algorithm.name``, then the trainer's ``algorithm`` marker (Vlearn's), decide; anything
    else is a step-based policy.
    """
    if not isinstance(meta, dict):
        raise ValueError(f"meta: expected the checkpoint's JSON mapping, got {type(meta).__name__}")
    if "skill" in meta:
        return "mp3"
    for name in (_declared_name(meta.get("config")), meta.get("algorithm")):
        if name in ALGORITHMS:
            return ALGORITHMS[name].evaluation
    return ALGORITHMS[ON_POLICY].evaluation
