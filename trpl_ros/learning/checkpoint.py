"""Self-describing checkpoints: one safetensors file whose header carries the JSON metadata.

Tensors (network weights, normalizer statistics, optimizer moments, RNG states) are the
safetensors payload; everything else (resolved config, iteration, env steps, optimizer
hyperparameters, library version) is one JSON document stored under the header key
``trpl_ros``. Keeping both in one file makes the write atomic (temp file + ``os.replace``), so
a crash never leaves a half-written checkpoint. Nothing is ever unpickled.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Optional

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

import trpl_ros

FORMAT = "trpl_ros.checkpoint/1"
"""Format tag; a file without it (or with another tag) is rejected as foreign."""
_META_KEY = "trpl_ros"


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt or foreign; the message is one line."""


def save_checkpoint(path: str | Path, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> Path:
    """Atomically write ``tensors`` and JSON-serializable ``meta`` to ``path``.

    Returns the path written. ``meta`` gains ``format`` and ``version`` entries.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {**meta, "format": FORMAT, "version": trpl_ros.__version__}
    payload = {k: v.detach().contiguous().cpu() for k, v in tensors.items()}
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        save_file(payload, tmp, metadata={_META_KEY: json.dumps(meta)})
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_meta(path: str | Path) -> dict[str, Any]:
    """The JSON metadata of checkpoint ``path``; raises ``CheckpointError`` (one line)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: no such file")
    try:
        with safe_open(str(path), framework="pt") as f:
            header = f.metadata() or {}
    except Exception as err:  # safetensors raises its own error types for damaged headers
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise CheckpointError(f"checkpoint {path}: not a readable safetensors file ({first})") from None
    if _META_KEY not in header:
        raise CheckpointError(f"checkpoint {path}: not a trpl_ros checkpoint (no '{_META_KEY}' metadata)")
    try:
        meta = json.loads(header[_META_KEY])
    except json.JSONDecodeError:
        raise CheckpointError(f"checkpoint {path}: metadata is not valid JSON") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise CheckpointError(f"checkpoint {path}: foreign format {found!r}, expected {FORMAT!r}")
    return meta


def load_checkpoint(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Tensors and metadata of checkpoint ``path``; raises ``CheckpointError`` (one line)."""
    meta = read_meta(path)
    try:
        tensors = load_file(str(path))
    except Exception as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise CheckpointError(f"checkpoint {path}: tensor data is damaged ({first})") from None
    return tensors, meta


def module_tensors(prefix: str, module: torch.nn.Module) -> dict[str, torch.Tensor]:
    """``module``'s state dict under ``prefix/``."""
    return {f"{prefix}/{k}": v for k, v in module.state_dict().items()}


def load_module(prefix: str, module: torch.nn.Module, tensors: dict[str, torch.Tensor], path: Path) -> None:
    """Load ``prefix/*`` tensors into ``module`` strictly; mismatches give ``CheckpointError``."""
    state = {k[len(prefix) + 1:]: v for k, v in tensors.items() if k.startswith(prefix + "/")}
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as err:
        raise CheckpointError(f"checkpoint {path}: '{prefix}' does not match the configured network "
                              f"({str(err).splitlines()[0]})") from None


def optimizer_tensors(prefix: str, optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], list]:
    """Flatten an optimizer's state into tensors ``prefix/<param>/<name>`` and JSON param groups."""
    state = optimizer.state_dict()
    tensors = {}
    for index, entry in state["state"].items():
        for name, value in entry.items():
            tensors[f"{prefix}/{index}/{name}"] = torch.as_tensor(value)
    return tensors, state["param_groups"]


def load_optimizer(prefix: str, optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor],
                   param_groups: list) -> None:
    """Inverse of ``optimizer_tensors``."""
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        if key.startswith(prefix + "/"):
            index, name = key[len(prefix) + 1:].split("/", 1)
            state.setdefault(int(index), {})[name] = value
    optimizer.load_state_dict({"state": state, "param_groups": param_groups})


def optimizers_tensors(optimizers: dict[str, torch.optim.Optimizer]) -> tuple[dict[str, torch.Tensor], dict]:
    """Each ``name -> optimizer`` flattened as ``optim/<name>/...`` tensors, plus the JSON param
    groups by name (the ``optimizer_param_groups`` entry of a trainer checkpoint)."""
    tensors, groups = {}, {}
    for name, optimizer in optimizers.items():
        opt_tensors, groups[name] = optimizer_tensors(f"optim/{name}", optimizer)
        tensors.update(opt_tensors)
    return tensors, groups


def load_optimizers(path: str | Path, optimizers: dict[str, torch.optim.Optimizer],
                    tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
    """Restore each ``name -> optimizer`` saved as ``optim/<name>`` by a trainer; a mismatch is a
    one-line ``CheckpointError``."""
    for name, optimizer in optimizers.items():
        try:
            load_optimizer(f"optim/{name}", optimizer, tensors, meta["optimizer_param_groups"][name])
        except (KeyError, ValueError, RuntimeError) as err:
            raise CheckpointError(f"checkpoint {path}: optimizer '{name}' does not match ({err})") from None


def checkpoint_config(path: str | Path, config_edit: Optional[Callable[[dict], dict]] = None) -> dict:
    """The experiment config a trainer checkpoint was written with (optionally edited), as a dict."""
    _, meta = load_checkpoint(path)
    data = meta.get("config")
    if not isinstance(data, dict):
        raise CheckpointError(f"checkpoint {path}: no config in metadata")
    return config_edit(data) if config_edit is not None else data
