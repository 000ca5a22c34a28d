"""Helpers of the node tests: node command lines and waiting for a stack to come up."""

from __future__ import annotations

import json


def ros_args(**params) -> list[str]:
    """``--ros-args -p k:=v ...`` for a node command line (lists and strings as YAML)."""

    out = ["--ros-args"]
    for key, value in params.items():
        if key == "__ns":
            out += ["-r", f"__ns:={value}"]
            continue
        text = json.dumps(value) if isinstance(value, (list, dict, str)) else (
            str(value).lower() if isinstance(value, bool) else str(value))
        out += ["-p", f"{key}:={text}"]
    return out


def node_cmd(python: str, node: str, **params) -> list[str]:
    """``python -m trpl_ros.nodes.<node> --ros-args -p ...`` (``task_overrides`` may be a dict)."""
    if isinstance(params.get("task_overrides"), dict):
        params["task_overrides"] = json.dumps(params["task_overrides"])
    return [python, "-m", f"trpl_ros.nodes.{node}", *ros_args(**params)]


def wait_ready(*procs, timeout_s: float = 30.0) -> None:
    for proc in procs:
        name = proc.args[2].rsplit(".", 1)[-1]
        assert proc.wait_for_log(f"{name} ready", timeout_s), proc.log()
