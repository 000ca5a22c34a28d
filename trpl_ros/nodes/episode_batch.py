"""Episodes from ``learner/episodes`` -> the MP3 update's batch, with sequence accounting.

``EpisodeLedger`` decides for each arriving record whether the learner uses it. Each source
(a stack's namespace) numbers its records 0, 1, 2, ...; per source the ledger keeps the next
expected number, so a record is *accepted* once, a repeated number is a *duplicate* (ignored)
and a jump is counted as *lost*. On-policy: a record whose ``policy_version`` is older than the
learner's current version is *stale* (dropped and counted); a newer one is *ahead* (a learner
that restarted behind its planners; dropped and counted). Off-policy (Vlearn) learners accept
both and count them as *off_policy*. A source first heard at sequence n > 0
(it published before this learner listened; the topic is volatile) counts n as
``before_start``, not as lost.

``assemble`` turns the accepted episodes of one iteration into what ``mp3_batch`` reads: a
``SegmentSampler`` whose ``records`` hold, per segment slot s, the rows of the episodes that
have a segment s, and the matching ``SegmentBatch``-like slots (``episodes``, ``returns``,
``done``), exactly the layout ``RolloutPool.run`` produces for the in-process path.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from trpl_ros.learning.algorithms.mp3 import SegmentSampler

COUNTS = ("accepted", "off_policy", "stale", "ahead", "evaluation", "duplicate", "lost", "before_start", "rejected")


@dataclass
class Episode:
    """One decoded, accepted record: ``tensors`` (episode_record layout, S segments) and ``meta``."""

    source: str
    sequence: int
    tensors: dict
    meta: dict

    @property
    def segments(self) -> int:
        return int(self.tensors["segment_returns"].shape[0])


@dataclass
class EpisodeLedger:
    """Per-source sequence numbers and the counts of what happened to every record."""

    next_sequence: dict = field(default_factory=dict)
    counts: dict = field(default_factory=lambda: {k: 0 for k in COUNTS})
    accepted_by_source: dict = field(default_factory=dict)

    def admit(self, meta: dict, version: int, problem: str = "", off_policy: bool = False) -> tuple[str, str]:
        """Classify a record's ``meta`` (source, sequence, policy_version, deterministic) against
        the learner's current policy ``version``; returns (verdict, one-line reason).

        The verdict is one of ``accepted``, ``stale``, ``ahead``, ``evaluation`` (a
        mean-weights episode: not a sample of the behaviour policy), ``duplicate``,
        ``rejected`` (``problem`` non-empty: the caller found the tensors unusable; the
        sequence still counts as heard); ``lost`` and ``before_start`` are counted on the side.
        With ``off_policy`` (a Vlearn learner: each record carries its behaviour log-densities)
        records of any other policy version are ``accepted`` too, and also counted as
        ``off_policy``; nothing is stale or ahead then.
        """
        try:
            source, seq, ver = str(meta["source"]), int(meta["sequence"]), int(meta["policy_version"])
        except (KeyError, TypeError, ValueError):
            self.counts["rejected"] += 1
            return "rejected", "metadata lacks an integer sequence / policy_version or a source"
        if seq < 0:
            self.counts["rejected"] += 1
            return "rejected", f"sequence {seq} is negative"
        note = ""
        expected = self.next_sequence.get(source)
        if expected is None:
            if seq > 0:
                self.counts["before_start"] += seq
                note = f"first record of {source} has sequence {seq} (published before this learner listened)"
        elif seq < expected:
            self.counts["duplicate"] += 1
            return "duplicate", f"sequence {seq} of {source} already seen (next expected {expected})"
        elif seq > expected:
            self.counts["lost"] += seq - expected
            note = f"sequences {expected}..{seq - 1} of {source} never arrived"
        self.next_sequence[source] = seq + 1
        if problem:
            self.counts["rejected"] += 1
            return "rejected", problem
        if meta.get("deterministic"):
            self.counts["evaluation"] += 1
            return "evaluation", note or "mean-weights (deterministic) episode"
        if ver != version and off_policy:
            self.counts["off_policy"] += 1
        elif ver < version:
            self.counts["stale"] += 1
            return "stale", note or f"policy version {ver} < current {version}"
        elif ver > version:
            self.counts["ahead"] += 1
            return "ahead", note or f"policy version {ver} > current {version}"
        self.counts["accepted"] += 1
        self.accepted_by_source[source] = self.accepted_by_source.get(source, 0) + 1
        return "accepted", note

    def last_sequences(self) -> dict[str, int]:
        """The last sequence number heard per source."""
        return {s: n - 1 for s, n in sorted(self.next_sequence.items())}


def check_layout(tensors: dict, obs_dim: int, act_dim: int, starts: list[int],
                 dtype: torch.dtype = torch.float32) -> str:
    """'' if an episode fits the learner's policy and segment grid, else a one-line reason.

    ``starts`` are the control steps of the segment slots (0, k, 2k, ...; [0] for MP3-BB).
    """
    s = int(tensors["segment_returns"].shape[0])
    if s > len(starts):
        return f"{s} segments, but an episode has at most {len(starts)}"
    if tensors["segment_steps"].tolist() != starts[:s]:
        return f"segment steps {tensors['segment_steps'].tolist()} != the learner's grid {starts[:s]}"
    if tuple(tensors["obs"].shape[1:]) != (obs_dim,) or tuple(tensors["actions"].shape[1:]) != (act_dim,):
        return (f"obs / actions of shape {tuple(tensors['obs'].shape)} / {tuple(tensors['actions'].shape)}, "
                f"expected [S, {obs_dim}] / [S, {act_dim}]")
    cov_ok = tuple(tensors["cov"].shape[1:]) in ((act_dim,), (act_dim, act_dim))
    if not cov_ok or tuple(tensors["mean"].shape[1:]) != (act_dim,) or tensors["log_probs"].ndim != 1:
        return "mean / cov / log_probs do not match the policy's action size"
    dtypes = {key: tensors[key].dtype for key in ("obs", "actions", "mean", "cov", "log_probs")}
    if any(d != dtype for d in dtypes.values()):
        return f"tensor dtypes {({k: str(d) for k, d in dtypes.items()})}, expected {dtype} (the policy's)"
    cov = tensors["cov"]
    diag = cov if cov.ndim == 2 else torch.diagonal(cov, dim1=-2, dim2=-1)
    if not bool((diag > 0).all()):
        return "cov has entries <= 0 on its diagonal (a covariance is positive definite)"
    return ""


@dataclass(frozen=True)
class Slot:
    """One segment slot in ``SegmentBatch`` layout: ``episodes`` [A] (indices into the batch),
    ``returns`` [A], ``done`` [A] (the episode's last segment)."""

    step_index: int
    episodes: np.ndarray
    returns: np.ndarray
    done: np.ndarray


def assemble(episodes: list[Episode], sampler: SegmentSampler) -> list[Slot]:
    """Fill ``sampler.records`` with the episodes' segments slot by slot; return the slots.

    ``episodes`` [E] are used in the order given (the caller sorts them by (source, sequence),
    so the batch does not depend on arrival order). Slot s holds the episodes with more than s
    segments; an episode's last segment is ``done`` (it ended: horizon, success or divergence).
    """
    if not episodes:
        raise ValueError("episodes: expected at least one episode")
    sampler.records = []
    slots = []
    for s in range(max(e.segments for e in episodes)):
        rows = [i for i, e in enumerate(episodes) if e.segments > s]
        sampler.records.append({key: torch.cat([episodes[i].tensors[key][s:s + 1] for i in rows])
                                for key in ("obs", "actions", "mean", "cov", "log_probs")})
        slots.append(Slot(sampler.step_of_call(s), np.array(rows, dtype=int),
                          np.array([float(episodes[i].tensors["segment_returns"][s]) for i in rows]),
                          np.array([episodes[i].segments == s + 1 for i in rows])))
    return slots
