"""Typed codecs of the array-packed task topics: ``task/observation``, ``task/reward`` and
``task/rewards`` (several task/reward records in one message).

Both topics carry a ``std_msgs/Float64MultiArray`` labelled ``episode:<n>/step:<k>`` whose values
are packed in the order of the ``layout`` list of their schema (``msg_schemas/task_*.yaml``).
This module reads that list once and packs (sim_node) and unpacks (planner_node,
goal_switch_node) by field name, so the two ends cannot drift apart; the dataclasses below must
name the schema's fields (checked at import). Layout entries:

- ``{name, type: int | bool | float}``: one value (bools as 0/1);
- ``{name, type: array, size: <int field> | rest}``: a run of values whose length is an earlier
  int field (filled in when packing) or everything that is left;
- ``last_step: true``: a trailing value present only in an episode's last message.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from std_msgs.msg import Float64MultiArray

from trpl_ros.nodes import convert
from trpl_ros.nodes.contract import endpoint

_TYPES = ("int", "bool", "float", "array")


@dataclasses.dataclass(frozen=True)
class LayoutField:
    """One entry of a schema's ``layout``."""

    name: str
    type: str
    size: str | None = None
    """For arrays: the int field that holds the length, or ``"rest"``."""
    last_step: bool = False


@dataclasses.dataclass(frozen=True)
class TaskObservation:
    """One ``task/observation``: what the task shows at t_k.

    Attributes
    ----------
    step : int
        Control step k.
    observation : array, shape [obs_dim]
        The full observation (``PandaSim.observation``).
    context : array, shape [context_obs_dim]
        The context observation (``PandaSim.context_observation``).
    """

    step: int
    observation: np.ndarray
    context: np.ndarray


@dataclasses.dataclass(frozen=True)
class StepReward:
    """One ``task/reward``: the reward and end flags of step k (t_k -> t_{k+1}).

    The final errors (m, rad) are set on the episode's last step only, None elsewhere.
    """

    step: int
    reward: float
    terminated: bool
    truncated: bool
    success: bool
    diverged: bool
    final_position_error_m: float | None = None
    final_rotation_error_rad: float | None = None

    @property
    def ends_episode(self) -> bool:
        """Whether the sim ended the episode with this step."""
        return self.terminated or self.truncated or self.diverged


class ArrayCodec:
    """Packs and unpacks the values of one tagged-array topic by the field names of its schema.

    Parameters
    ----------
    topic : str
        Relative topic name of the contract (``"task/reward"``).
    record : type
        The dataclass of one message; its fields are the layout's, less the array sizes.
    """

    def __init__(self, topic: str, record: type):
        self.topic, self.record = topic, record
        self.fields = tuple(_field(topic, raw) for raw in endpoint(topic).layout)
        if not self.fields:
            raise RuntimeError(f"msg_schemas: {topic} has no layout; add one (see trpl_ros.nodes.task_codec)")
        self.size_fields = {f.size for f in self.fields if f.type == "array" and f.size != "rest"}
        names = [f.name for f in self.fields if f.name not in self.size_fields]
        expected = [f.name for f in dataclasses.fields(record)]
        if names != expected:
            raise RuntimeError(f"msg_schemas: the layout of {topic} names {names}, {record.__name__} has "
                               f"{expected}; make them the same fields in the same order")
        self.min_size = sum(1 for f in self.fields if f.type != "array" and not f.last_step)

    def pack(self, value) -> np.ndarray:
        """The values [n] (float64) of ``value``, an instance of ``record``, in layout order."""
        values = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
        arrays = {f.size: np.asarray(values[f.name], dtype=np.float64).ravel()
                  for f in self.fields if f.type == "array" and f.size != "rest"}
        parts = []
        for f in self.fields:
            if f.name in self.size_fields:
                parts.append([arrays[f.name].size])
            elif f.type == "array":
                parts.append(np.asarray(values[f.name], dtype=np.float64).ravel())
            elif f.last_step and values[f.name] is None:
                continue
            else:
                parts.append([float(values[f.name])])
        return np.concatenate(parts).astype(np.float64, copy=False)

    def unpack(self, data, action: str):
        """The ``record`` of values ``data`` [n]; raises ``convert.Rejected`` saying what is wrong."""
        data = np.asarray(data, dtype=np.float64)
        values, sizes, at = {}, {}, 0
        for f in self.fields:
            if f.type == "array":
                n = data.size - at if f.size == "rest" else sizes[f.size]
                if n < 0 or at + n > data.size:
                    raise convert.Rejected(f"{self.topic}: {f.name} needs {n} values at {at}, the message has "
                                           f"{data.size} in all; {action}")
                values[f.name], at = data[at:at + n].copy(), at + n
                continue
            if at == data.size and f.last_step:
                values[f.name] = None
                continue
            if at >= data.size:
                raise convert.Rejected(f"{self.topic}: no value for {f.name} (message of {data.size}); {action}")
            raw, at = data[at], at + 1
            if (f.type == "int" or f.name in self.size_fields) and not (math.isfinite(raw) and raw == math.floor(raw)):
                # a fractional count or step would slice (or label) some other vector
                raise convert.Rejected(f"{self.topic}: {f.name} = {raw:g} is not a whole number; {action}")
            if f.name in self.size_fields:
                sizes[f.name] = int(raw)
            else:
                values[f.name] = int(raw) if f.type == "int" else bool(raw) if f.type == "bool" else float(raw)
        if at != data.size:
            raise convert.Rejected(f"{self.topic}: {data.size - at} values after the last field; {action}")
        return self.record(**values)

    def encode(self, episode: int, value) -> Float64MultiArray:
        """The tagged message of ``value`` (an instance of ``record``) in ``episode``."""
        return convert.make_tagged_array(f"{convert.episode_tag(episode)}/step:{int(value.step)}", self.pack(value))

    def decode(self, msg, action: str):
        """(episode, ``record``) of a message; raises ``convert.Rejected`` saying what is wrong."""
        episode, step, data = convert.read_tagged_array(msg, self.topic, action, min_size=self.min_size)
        value = self.unpack(data, action)
        if value.step != step:
            raise convert.Rejected(f"{self.topic}: the label says step {step}, the values step {value.step}; "
                                   f"{action}")
        return episode, value


def _field(topic: str, raw: dict) -> LayoutField:
    field = LayoutField(**raw)
    if field.type not in _TYPES or (field.type == "array") != (field.size is not None):
        raise RuntimeError(f"msg_schemas: {topic} layout entry {raw} is malformed; expected a type of {_TYPES} "
                           f"and a size exactly for arrays")
    return field


OBSERVATION = ArrayCodec("task/observation", TaskObservation)
"""The codec of ``task/observation``: ``OBSERVATION.encode(episode, TaskObservation(...))``."""
REWARD = ArrayCodec("task/reward", StepReward)
"""The codec of ``task/reward``: ``REWARD.decode(msg, action) -> (episode, StepReward)``."""


class RewardBatchCodec:
    """``task/rewards``: the ``task/reward`` records of consecutive steps k0, k0 + 1, ... in one
    message labelled ``episode:<n>/step:<k0>`` (sim_node with ``planner_feed: segment`` sends one
    per segment instead of one message per control step). Only the last record may end the
    episode, and only that one carries the final errors."""

    topic = "task/rewards"

    def __init__(self):
        # The per-step values as one [n, per_step] table (a segment's 25 records at once, not 25
        # ``REWARD.pack`` / ``unpack`` calls): task/reward's layout is scalars, the last-step
        # ones trailing. Any other layout, or values the table cannot hold, take the generic path.
        head = REWARD.fields[:REWARD.min_size]
        self._table = (all(f.type != "array" and not f.last_step for f in head)
                       and all(f.last_step and f.type != "array" for f in REWARD.fields[REWARD.min_size:]))
        self._head = [f.name for f in head]
        self._tail = [f.name for f in REWARD.fields[REWARD.min_size:]]
        self._casts = [int if f.type == "int" else bool if f.type == "bool" else float for f in head]
        self._whole = [i for i, f in enumerate(head) if f.type == "int"]

    def encode(self, episode: int, rewards: list[StepReward]) -> Float64MultiArray:
        if not rewards:
            raise ValueError("task/rewards: no rewards to send")
        return convert.make_tagged_array(f"{convert.episode_tag(episode)}/step:{int(rewards[0].step)}",
                                         self._pack(rewards))

    def _pack(self, rewards: list[StepReward]) -> np.ndarray:
        """The values of ``rewards`` in order: what ``REWARD.pack`` gives record by record."""
        tail = [getattr(rewards[-1], name) for name in self._tail]
        tail_ok = all(v is None for v in tail) or all(v is not None for v in tail)
        if not (self._table and tail_ok
                and all(getattr(r, name) is None for r in rewards[:-1] for name in self._tail)):
            return np.concatenate([REWARD.pack(r) for r in rewards])
        rows = np.array([[getattr(r, name) for name in self._head] for r in rewards], dtype=np.float64).ravel()
        return rows if not tail or tail[0] is None else np.concatenate([rows, np.array(tail, dtype=np.float64)])

    def _unpack(self, data: np.ndarray, n: int, extra: int, action: str) -> list[StepReward]:
        """``n`` records from ``data`` (``extra`` trailing last-step values): ``REWARD.unpack``'s
        records, its errors where a value is not what its field holds."""
        per_step = REWARD.min_size
        rows = data[:n * per_step].reshape(n, per_step)
        if not self._table or not np.all(rows[:, self._whole] == np.floor(rows[:, self._whole])):
            return [REWARD.unpack(data[per_step * i:per_step * (i + 1) + (extra if i == n - 1 else 0)], action)
                    for i in range(n)]
        casts = self._casts
        out = [StepReward(*[cast(v) for cast, v in zip(casts, row)]) for row in rows.tolist()]
        if extra:
            out[-1] = dataclasses.replace(out[-1], **dict(zip(self._tail, data[n * per_step:].tolist())))
        return out

    def decode(self, msg, action: str) -> tuple[int, list[StepReward]]:
        """(episode, records); raises ``convert.Rejected`` saying what is wrong."""
        per_step = REWARD.min_size
        episode, k0, data = convert.read_tagged_array(msg, self.topic, action, min_size=per_step)
        n, extra = divmod(data.size, per_step)
        if extra not in (0, len(REWARD.fields) - per_step):
            raise convert.Rejected(f"{self.topic}: {data.size} values is not {per_step} per step (plus "
                                   f"{len(REWARD.fields) - per_step} after the episode's last); {action}")
        rewards = self._unpack(data, n, extra, action)
        for i, r in enumerate(rewards):
            if r.step != k0 + i:
                raise convert.Rejected(f"{self.topic}: record {i} is step {r.step}, expected {k0 + i} (label "
                                       f"step {k0}, consecutive steps); {action}")
            if i < n - 1 and r.ends_episode:
                raise convert.Rejected(f"{self.topic}: step {r.step} ends the episode but is not the last "
                                       f"record; {action}")
        return episode, rewards


REWARDS = RewardBatchCodec()
"""The codec of ``task/rewards``: ``REWARDS.decode(msg, action) -> (episode, [StepReward, ...])``."""
