"""Vlearn in movement-primitive weight space: off-policy MP3 / MP3-BB (thesis ch. 5 on ch. 4).

The thesis motivates Vlearn by exactly this case: the action is a high-dimensional MP weight
vector, so a Q-function over (s, w) is hard to learn, while V(s) only sees the state. Each
replanning segment is one transition of Algorithm 1:

    s  = the policy input at the segment start (context for MP3-BB, full state + t/T for MP3)
    a  = the sampled weights w (no squashing: weights are unbounded)
    r  = the segment return R_t^k = sum_{i<k} r_{t+i} (what the rollout reports)
    s' = the policy input at the next segment start; done at the episode's last segment
    log pi_b(a|s) = the log-density of w under the policy version that planned the segment.

``algorithm.gamma`` discounts per *decision* (segment), not per control step; the thesis' MP3
box-pushing setting is 1.0 either way. MP3-BB transitions are all terminal: the critics learn
V(context) (the bandit of thesis sec. 5.2.2, estimated self-normalized), the advantage is
R - min_i V_i(context).

``MP3VlearnTrainer`` keeps ``MP3Trainer``'s interface (``sampler``, ``evaluate``,
``train_iteration``, ``policy_payload``, ``save`` / ``from_checkpoint``, callbacks), so the
``train`` CLI, the evaluate CLI (its checkpoints carry the ``skill`` description and
``policy/*``) and ``learner_node`` drive it like the on-policy trainer. One iteration (epoch):
``episodes_per_iteration`` episodes go into the replay buffer, ``updates_per_epoch`` Vlearn
updates run on uniform minibatches, then pi_old <- pi. In the learner node the episodes come
from ``/learner/episodes`` of any policy version (``learn_from_segments``): off-policy data is
kept, not dropped.
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np
import torch

from trpl_ros.learning.algorithms.vlearn import ReplayBatch, ReplayBuffer, VlearnConfig, make_agent
from trpl_ros.learning.checkpoint import (CheckpointError, load_checkpoint, load_module, load_optimizers,
                                          module_tensors, optimizers_tensors)
from trpl_ros.learning.config import (ConfigError, PolicyConfig, TrainerConfig, apply_overrides, from_dict,
                                      to_dict)
from trpl_ros.learning.logging import CsvLogger, ProgressBar, TensorBoardLogger
from trpl_ros.learning.mp3_config import MP3TaskConfig, MPConfig, read_experiment_yaml
from trpl_ros.learning.mp3_metrics import episode_metrics
from trpl_ros.learning.mp3_skill import skill_bytes
from trpl_ros.learning.mp3_trainer import MPEpisodesMixin
from trpl_ros.learning.trainer import CheckpointCallback, build_policy, derived_seeds, record_if_best, run_training

METHOD = "mp3_vlearn"
"""Value of ``algorithm.name`` that marks a weight-space Vlearn experiment."""
_COLLECT = 0


@dataclass
class MP3VlearnAlgorithmConfig(VlearnConfig):
    name: str = METHOD
    """Must be ``mp3_vlearn``: Vlearn on MP segments (``vlearn`` is the step-based trainer)."""
    updates_per_epoch: int = 100
    """Vlearn updates after each iteration's episodes (table C.1's 1000 is per env step there)."""
    squash: bool = False
    """Must stay false: MP weights are unbounded."""
    layer_norm: bool = True
    """LayerNorm after the first linear layer of policy and critics (the planner rebuilds it)."""


@dataclass
class MP3VlearnValueConfig:
    hidden: list = field(default_factory=lambda: [256, 256])
    """Hidden layer widths of each twin critic (table C.1: [256, 256])."""
    activation: str = "relu"
    """Hidden activation of the critics."""


@dataclass
class MP3VlearnTrainerConfig(TrainerConfig):
    save_buffer: bool = True
    """Store the replay buffer in checkpoints (exact resume; up to buffer_size rows). False keeps
    checkpoints small: resuming then starts with an empty buffer."""


@dataclass
class MP3VlearnExperimentConfig:
    name: str = "mp3_vlearn"
    """Experiment name (logged)."""
    seed: int = 0
    """Seed of network init, weight sampling, replay sampling and episode contexts."""
    task: MP3TaskConfig = field(default_factory=MP3TaskConfig)
    mp: MPConfig = field(default_factory=MPConfig)
    policy: PolicyConfig = field(default_factory=lambda: PolicyConfig(hidden=[256, 256], activation="relu"))
    value: MP3VlearnValueConfig = field(default_factory=MP3VlearnValueConfig)
    algorithm: MP3VlearnAlgorithmConfig = field(default_factory=MP3VlearnAlgorithmConfig)
    trainer: MP3VlearnTrainerConfig = field(default_factory=MP3VlearnTrainerConfig)

    def __post_init__(self):
        if self.algorithm.name != METHOD:
            raise ConfigError(f"algorithm.name: expected {METHOD!r} for weight-space Vlearn, "
                              f"got {self.algorithm.name!r}")
        if self.algorithm.squash:
            raise ConfigError("algorithm.squash: MP weights are unbounded; set it to false")

    @property
    def black_box(self) -> bool:
        """True for MP3-BB (one decision per episode)."""
        return self.task.replan_every is None


def is_mp3_vlearn_data(data: dict) -> bool:
    """Whether a parsed experiment mapping says ``algorithm: {name: mp3_vlearn}``."""
    algorithm = data.get("algorithm") if isinstance(data, dict) else None
    return isinstance(algorithm, dict) and algorithm.get("name") == METHOD


def load_mp3_vlearn_config(path: str | Path | None = None,
                           overrides: list[str] | None = None) -> MP3VlearnExperimentConfig:
    """An ``MP3VlearnExperimentConfig`` from YAML ``path`` (or the defaults) plus overrides."""
    data = {} if path is None else read_experiment_yaml(path)
    apply_overrides(data, overrides or [])
    data.setdefault("algorithm", {}).setdefault("name", METHOD)
    return from_dict(MP3VlearnExperimentConfig, data)


def segment_transitions(records: list[dict], slots) -> ReplayBatch:
    """The replay transitions of one batch of MP episodes, one per planned segment.

    Parameters
    ----------
    records : list of dict
        Per segment slot s: ``obs`` [A_s, obs_dim] (policy inputs), ``actions`` [A_s, P],
        ``log_probs`` [A_s] (``SegmentSampler.records`` or ``episode_batch.assemble``'s).
    slots : sequence of SegmentBatch-like
        Per slot s: ``episodes`` [A_s] (episode index of each row), ``returns`` [A_s] (segment
        returns), ``done`` [A_s] (the episode's last segment).

    Returns
    -------
    ReplayBatch with sum_s A_s rows; ``next_obs`` is the same episode's row in slot s + 1, or
    the segment's own observation where ``done`` (never bootstrapped).
    """
    if len(records) != len(slots) or not slots:
        raise ValueError(f"records, slots: expected one record per slot (>= 1), got {len(records)} and {len(slots)}")
    parts = []
    for s, (rec, slot) in enumerate(zip(records, slots)):
        episodes, done = np.asarray(slot.episodes, dtype=int), np.asarray(slot.done, dtype=bool)
        if rec["obs"].shape[0] != episodes.size:
            raise ValueError(f"records[{s}].obs: expected {episodes.size} rows (one per episode of slot {s}), "
                             f"got {rec['obs'].shape[0]}")
        next_obs = rec["obs"].clone()
        if not done.all():
            if s + 1 == len(slots):
                raise ValueError(f"slots[{s}]: episodes {episodes[~done].tolist()} continue after the last slot")
            row_of = {int(e): i for i, e in enumerate(np.asarray(slots[s + 1].episodes, dtype=int))}
            missing = [int(e) for e in episodes[~done] if int(e) not in row_of]
            if missing:
                raise ValueError(f"slots[{s + 1}]: episodes {missing} are not done at slot {s} but have no segment here")
            rows = torch.as_tensor([row_of[int(e)] for e in episodes[~done]])
            next_obs[torch.as_tensor(~done)] = records[s + 1]["obs"][rows]
        parts.append(ReplayBatch(obs=rec["obs"], actions=rec["actions"],
                                 rewards=torch.as_tensor(np.asarray(slot.returns), dtype=torch.float32),
                                 next_obs=next_obs, dones=torch.as_tensor(done), log_probs=rec["log_probs"]))
    return ReplayBatch(**{f: torch.cat([getattr(p, f) for p in parts]) for f in ReplayBuffer._FIELDS})


class MP3VlearnTrainer(MPEpisodesMixin):
    """Owns the MP, the Vlearn agent, the replay buffer, the RNG and the episode source of one run.

    Parameters
    ----------
    cfg : MP3VlearnExperimentConfig
    make_rollouts : callable
        ``make_rollouts(cfg) -> episode source`` with ``task`` and ``run`` (``mp3_trainer``'s
        module docstring); the learner node's topic mode passes one that only has ``task``.
    callbacks, default_callbacks, recorder
        As ``MP3Trainer``.
    """

    config_class = MP3VlearnExperimentConfig
    off_policy = True
    """The learner node keeps episodes of older policy versions for this trainer."""
    sampler_updates_normalizer = False
    """Normalizers are merged after collection (``learn_from_segments``), policy and critics alike."""

    def __init__(self, cfg: MP3VlearnExperimentConfig, make_rollouts: Callable[[Any], Any],
                 callbacks: Sequence[Any] = (), default_callbacks: bool = True,
                 recorder: Optional[Callable] = None):
        self.cfg = cfg
        t, a = cfg.trainer, cfg.algorithm
        torch.set_num_threads(t.torch_threads)
        torch.manual_seed(cfg.seed)
        self.rollouts = make_rollouts(cfg)
        obs_dim = self._init_layout(cfg, self.rollouts.task)
        self.agent = make_agent(build_policy(cfg, obs_dim, self.mp.num_params), obs_dim, cfg.value.hidden,
                                cfg.value.activation, a, cfg.policy.normalize_obs, cfg.policy.obs_clip)
        self.buffer = ReplayBuffer(a.buffer_size, obs_dim, self.mp.num_params)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.recorder = recorder
        self.iteration, self.env_steps = 0, 0
        self.best: Optional[list[float]] = None
        self.out_dir = Path(t.out_dir)
        self.callbacks: list[Any] = []
        if default_callbacks:
            self.callbacks.append(CsvLogger(self.out_dir / "progress.csv"))
            if t.tensorboard:
                self.callbacks.append(TensorBoardLogger(self.out_dir / "tb"))
            self.callbacks += [CheckpointCallback(), ProgressBar(t.progress_bar)]
        self.callbacks += list(callbacks)

    @property
    def policy(self):
        """pi_phi, the policy the planners run (a ``GaussianPolicy`` with its LayerNorm)."""
        return self.agent.policy

    # ---------------------------------------------------------------- learning
    def learn_from_segments(self, records: list[dict], slots) -> dict[str, float]:
        """Add one batch of episodes' segments to the buffer, then run one epoch of updates.

        ``records`` / ``slots`` as ``segment_transitions`` takes them; returns the epoch's mean
        ``losses/*``, ``vlearn/*`` and ``projection/*`` diagnostics plus ``buffer/size``.
        Advances ``iteration`` (the policy version).
        """
        a = self.cfg.algorithm
        batch = segment_transitions(records, slots)
        self.agent.update_normalizers(batch.obs)
        self.buffer.add(batch)
        sums: dict[str, float] = defaultdict(float)
        counts: dict[str, int] = defaultdict(int)
        if len(self.buffer) >= max(a.learning_starts, 1):
            for _ in range(a.updates_per_epoch):
                for key, value in self.agent.update(self.buffer.sample(a.batch_size, self.generator)).items():
                    sums[key] += value
                    counts[key] += 1
        self.agent.end_epoch()
        self.iteration += 1
        metrics = {key: sums[key] / counts[key] for key in sums}
        metrics.update({"buffer/size": float(len(self.buffer)), "charts/samples": float(len(batch))})
        return metrics

    def learn_from_episodes(self, sampler, slots, num_episodes: int) -> dict[str, float]:
        """The update from a batch of received episodes (``learner_node``'s topic mode):
        ``learn_from_segments`` on the sampler's records; as ``MP3Trainer.learn_from_episodes``."""
        return self.learn_from_segments(sampler.records, slots)

    def train_iteration(self) -> dict[str, float]:
        """One iteration with the trainer's own rollouts: collect, learn, evaluate when due."""
        t0 = time.perf_counter()
        sampler = self.sampler()
        seed = derived_seeds(self.cfg.seed, _COLLECT, self.iteration, n=1)[0]
        rollout = self.rollouts.run(sampler, self.mp, self.episodes_per_iteration, seed)
        self.env_steps += int(np.sum(rollout.lengths))
        stats = {"charts/episodes": float(self.episodes_per_iteration),
                 **{k.replace("return_mean", "episodic_return"): v
                    for k, v in episode_metrics(rollout, "charts").items()}}
        t1 = time.perf_counter()
        metrics = {**stats, **self.learn_from_segments(sampler.records, rollout.segments)}
        t2 = time.perf_counter()
        t = self.cfg.trainer
        if (t.eval_every and self.iteration % t.eval_every == 0) or self.iteration == t.iterations:
            metrics.update(self.evaluate())
        metrics["time/collect_s"] = t1 - t0
        metrics["time/update_s"] = t2 - t1
        return metrics

    def train(self) -> dict[str, float]:
        """Run until ``trainer.iterations``; returns the last iteration's metrics."""
        return run_training(self)

    is_best = record_if_best

    # ---------------------------------------------------------------- skill and checkpoints
    def skill_meta(self) -> dict:
        """``MPEpisodesMixin.skill_meta`` plus the LayerNorm flag the planner rebuilds the policy with."""
        meta = super().skill_meta()
        meta["policy"]["layer_norm"] = bool(self.cfg.algorithm.layer_norm)
        return meta

    def policy_payload(self) -> bytes:
        """The ``/learner/policy`` bytes of pi_phi (``mp3_skill.load_skill`` reads them)."""
        return skill_bytes(self.policy, {"config": to_dict(self.cfg), "iteration": self.iteration,
                                         "skill": self.skill_meta()})

    def state_tensors(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        # policy/* duplicates agent/policy.* so that load_skill reads these checkpoints as it
        # reads MP3 ones (planner_node skill files, evaluate --checkpoint).
        policy = {k: v.clone() for k, v in module_tensors("policy", self.policy).items()}  # no shared storage
        tensors = {**policy, **module_tensors("agent", self.agent),
                   "rng/generator": self.generator.get_state(), "rng/torch": torch.get_rng_state()}
        if self.cfg.trainer.save_buffer:
            tensors.update(self.buffer.state_tensors("buffer"))
        opt_tensors, groups = optimizers_tensors({name: getattr(self.agent, f"{name}_optimizer")
                                                  for name in ("policy", "critic")})
        tensors.update(opt_tensors)
        meta = {"config": to_dict(self.cfg), "algorithm": METHOD, "iteration": self.iteration,
                "env_steps": self.env_steps, "best": self.best, "optimizer_param_groups": groups,
                "skill": self.skill_meta()}
        return tensors, meta

    def load_state(self, path: str | Path) -> None:
        """Restore the full training state from checkpoint ``path`` (written by ``save``)."""
        path = Path(path)
        tensors, meta = load_checkpoint(path)
        if meta.get("algorithm") != METHOD:
            raise CheckpointError(f"checkpoint {path}: not an {METHOD} training checkpoint")
        load_module("agent", self.agent, tensors, path)
        load_optimizers(path, {name: getattr(self.agent, f"{name}_optimizer") for name in ("policy", "critic")},
                        tensors, meta)
        if "buffer/obs" in tensors:
            try:
                self.buffer.load_state_tensors(tensors, "buffer")
            except (KeyError, ValueError) as err:
                raise CheckpointError(f"checkpoint {path}: replay buffer does not fit ({err})") from None
        self.generator.set_state(tensors["rng/generator"])
        torch.set_rng_state(tensors["rng/torch"])
        self.iteration, self.env_steps = int(meta["iteration"]), int(meta["env_steps"])
        self.best = meta.get("best")
