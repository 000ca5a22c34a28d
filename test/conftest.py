"""Shared fixtures: the repository root, the ROS sandbox check and a process launcher.

Tests that talk ROS must run inside ``scripts/ros_sandbox.sh`` (``make test`` does that): DDS then
only sees loopback, so the tests neither leak traffic nor pick up strangers' nodes.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def ros_env() -> dict:
    """Environment for ROS child processes; fails (not skips) outside the loopback sandbox."""
    if os.environ.get("TRPL_IN_SANDBOX") != "1":
        pytest.fail(
            "ROS tests must run inside the loopback-only network namespace: "
            "use `make test` (or scripts/ros_sandbox.sh python -m pytest ...)"
        )
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


class Spawned:
    """A child process whose combined output goes to a log file."""

    def __init__(self, args, log_path: Path, env: dict, cwd: Path):
        self.args = list(args)
        self.log_path = log_path
        self._log = open(log_path, "wb")
        self.proc = subprocess.Popen(
            self.args, stdout=self._log, stderr=subprocess.STDOUT, env=env, cwd=cwd,
            start_new_session=True,
        )

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def wait_for_log(self, text: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.log():
                return True
            if not self.alive():
                return text in self.log()
            time.sleep(0.05)
        return False

    def stop(self, timeout_s: float = 5.0) -> int | None:
        if self.alive():
            try:
                os.killpg(self.proc.pid, signal.SIGINT)
                self.proc.wait(timeout=timeout_s)
            except (subprocess.TimeoutExpired, ProcessLookupError):
                try:
                    os.killpg(self.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                self.proc.wait(timeout=timeout_s)
        self._log.close()
        return self.proc.returncode


@pytest.fixture
def spawn(tmp_path, ros_env, repo_root):
    """Start processes (``spawn(name, args...)``); all are stopped at teardown."""
    started: list[Spawned] = []

    def _spawn(name: str, *args, env: dict | None = None) -> Spawned:
        full_env = dict(ros_env)
        if env:
            full_env.update(env)
        proc = Spawned(args, tmp_path / f"{name}.log", full_env, repo_root)
        started.append(proc)
        return proc

    yield _spawn
    for proc in reversed(started):
        proc.stop()


@pytest.fixture(scope="session")
def python() -> str:
    return sys.executable
