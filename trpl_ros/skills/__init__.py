"""Shipped skills: trained checkpoints that run without training one first (issue 18, item 2).

``skills.json`` beside this file lists each skill: its checkpoint, method, task, how it was
trained and the success it reached in its documented evaluation. ``resolve`` turns what a user
passes as ``policy_checkpoint`` (a shipped skill's name or a path) into a checkpoint path; the
planner node, ``evaluate`` and the demo accept either. The files are installed with the Python
package and under ``share/trpl_ros/skills/`` (setup.py). Loading goes through
``trpl_ros.learning.checkpoint`` like every checkpoint: safetensors plus a SHA-256 digest, never
unpickled, a corrupt file refused with its path named.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

SKILLS_DIR = Path(__file__).resolve().parent
INDEX = SKILLS_DIR / "skills.json"


@dataclass(frozen=True)
class ShippedSkill:
    """One entry of ``skills.json``; ``success`` is the documented success rate (0..1)."""

    name: str
    path: Path
    method: str
    task: str
    trained: str
    success: float
    evaluated: str


def shipped() -> dict[str, ShippedSkill]:
    """{name: ShippedSkill} of every skill in ``skills.json`` whose checkpoint file exists."""
    out = {}
    for name, entry in json.loads(INDEX.read_text()).items():
        path = SKILLS_DIR / entry["file"]
        if path.is_file():
            out[name] = ShippedSkill(name, path, entry["method"], entry["task"], entry["trained"],
                                     float(entry["success"]), entry["evaluated"])
    return out


def resolve(source: str | Path, what: str = "policy_checkpoint") -> Path:
    """The checkpoint path of ``source``: a shipped skill's name, or a path to a checkpoint file.

    Raises ``ValueError`` naming ``what``, the source and the shipped skills when it is neither.
    """
    text = str(source).strip()
    skills = shipped()
    if text in skills:
        return skills[text].path
    path = Path(text).expanduser()
    if path.is_file():
        return path
    names = ", ".join(sorted(skills)) or "none"
    raise ValueError(f"{what}: {text!r} is neither a checkpoint file nor a shipped skill (shipped: {names}; "
                     "train one with `train --config ...` or `make demo`)")


__all__ = ["INDEX", "SKILLS_DIR", "ShippedSkill", "resolve", "shipped"]
