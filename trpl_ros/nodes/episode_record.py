"""The ``learner/episodes`` record: one MP3 episode as safetensors bytes (never pickle).

Tensors (msg_schemas/learner_episodes.yaml): per planning segment the policy input, weights,
behaviour mean / covariance / log-probability (what ``SegmentSampler`` records), the segment
return and its start step; the JSON metadata ``trpl_episode`` names the source stack, its
sequence number and the policy version that acted.
"""

from __future__ import annotations

import json
import math

import numpy as np
import torch
from safetensors.torch import load as load_bytes
from safetensors.torch import save as save_bytes

META_KEY = "trpl_episode"
_TENSORS = ("obs", "actions", "mean", "cov", "log_probs", "segment_returns", "segment_steps")
_META = ("source", "sequence", "policy_version", "episode_return", "steps", "success")


class RecordError(ValueError):
    """Bytes that are not a valid episode record; the message is one line."""


def encode_episode(records: list[dict], starts: list[int], segment_returns, meta: dict) -> bytes:
    """Bytes of one episode: ``records`` [S] of SegmentSampler dicts (A = 1 each), ``starts`` [S]
    control steps, ``segment_returns`` [S], JSON-serializable ``meta``."""
    if not (len(records) == len(starts) == len(segment_returns)):
        raise ValueError(f"records, starts, segment_returns: expected equal lengths, got "
                         f"{len(records)}, {len(starts)}, {len(segment_returns)}")
    tensors = {key: torch.cat([r[key] for r in records]).contiguous() for key in ("obs", "actions", "mean", "cov", "log_probs")}
    tensors["segment_returns"] = torch.as_tensor(np.asarray(segment_returns, dtype=np.float64))
    tensors["segment_steps"] = torch.as_tensor(np.asarray(starts, dtype=np.int64))
    return save_bytes(tensors, metadata={META_KEY: json.dumps(meta)})


def decode_episode(data: bytes) -> tuple[dict[str, torch.Tensor], dict]:
    """(tensors, meta) of an episode record; RecordError on anything malformed."""
    try:
        tensors = load_bytes(bytes(data))
        n = int.from_bytes(bytes(data[:8]), "little")
        meta = json.loads(json.loads(bytes(data[8:8 + n]))["__metadata__"][META_KEY])
    except Exception as err:  # safetensors and json raise several types for garbage
        raise RecordError(f"not an episode record ({type(err).__name__}: {str(err)[:80]})") from None
    if not isinstance(meta, dict):
        raise RecordError(f"episode record: metadata {META_KEY!r} is a JSON {type(meta).__name__}, not an object")
    missing = [k for k in _TENSORS if k not in tensors] + [k for k in _META if k not in meta]
    if missing:
        raise RecordError(f"episode record lacks {missing}")
    _check_meta(meta)
    flat = [k for k in _TENSORS if tensors[k].ndim < 1]
    if flat:
        raise RecordError(f"episode record: tensors {flat} are scalars, expected one row per segment")
    s = tensors["segment_returns"].shape[0]
    if any(tensors[k].shape[0] != s for k in _TENSORS) or s < 1:
        raise RecordError(f"episode record: tensors disagree on the number of segments "
                          f"{ {k: tuple(tensors[k].shape) for k in _TENSORS} }")
    if not all(torch.isfinite(tensors[k].double()).all() for k in _TENSORS):
        raise RecordError("episode record: non-finite values")
    return tensors, meta


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_meta(meta: dict) -> None:
    """The metadata fields the learner computes with have the types the planner writes; a record
    that says e.g. ``"steps": "x"`` or ``"sequence": 1e400`` is refused here, not at the update."""
    bad = []
    if not isinstance(meta["source"], str):
        bad.append("source (a string)")
    if not (_is_int(meta["sequence"]) and meta["sequence"] >= 0):
        bad.append("sequence (an integer >= 0)")
    if not _is_int(meta["policy_version"]):
        bad.append("policy_version (an integer)")
    if not (_is_int(meta["steps"]) and meta["steps"] >= 1):
        bad.append("steps (an integer >= 1)")
    ret = meta["episode_return"]
    if not (isinstance(ret, (int, float)) and not isinstance(ret, bool) and math.isfinite(ret)):
        bad.append("episode_return (a finite number)")
    for key in ("success", "diverged", "deterministic"):
        if key in meta and not isinstance(meta[key], bool):
            bad.append(f"{key} (true / false)")
    for key in ("final_position_error_m", "final_rotation_error_rad"):
        v = meta.get(key)
        if v is not None and not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)):
            bad.append(f"{key} (a finite number or null)")
    if bad:
        raise RecordError(f"episode record: metadata fields of the wrong type or range: {', '.join(bad)}")
