"""Shared fixtures: the repository root, the ROS sandbox check and a process launcher.

Tests that talk ROS must run inside ``scripts/ros_sandbox.sh`` (``make test`` does that): DDS then
only sees loopback, so the tests neither leak traffic nor pick up strangers' nodes.
"""

from __future__ import annotations

import itertools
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


@pytest.fixture(scope="session", autouse=True)
def one_torch_thread():
    """Every entry point plans and trains on one torch thread (``trainer.torch_threads: 1``,
    planner_node's ``torch_threads``, the rollout workers), and torch's GEMMs round differently on
    1 and 2 threads: the references the tests build in this process use one thread too, whatever
    subset of the suite runs (in a full run the first in-process Trainer used to set it)."""
    import torch

    torch.set_num_threads(1)


_DOMAINS = itertools.count()


def _processes_marked(token: str) -> list[int]:
    """PIDs of this machine's processes whose environment carries TRPL_TEST_TOKEN=token."""
    marker = f"TRPL_TEST_TOKEN={token}".encode()
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            with open(f"/proc/{entry}/environ", "rb") as f:
                if marker in f.read().split(b"\0"):
                    pids.append(int(entry))
        except OSError:
            continue
    return pids


@pytest.fixture(autouse=True)
def _isolated_ros_test():
    """Every test gets its own ROS_DOMAIN_ID, and every process it started, grandchildren included
    (bringup and the demo start their nodes in sessions of their own), is gone at its end. So a test
    that fails half-way cannot leave nodes behind that talk into the next test."""
    if os.environ.get("TRPL_IN_SANDBOX") != "1":
        yield
        return
    saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "TRPL_TEST_TOKEN")}
    base = int(saved["ROS_DOMAIN_ID"] or 0)
    domain = (base + next(_DOMAINS)) % 100 + 1  # 1..100: valid DDS domains on Linux
    token = f"{os.getpid()}-{domain}-{time.monotonic_ns()}"
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["TRPL_TEST_TOKEN"] = token
    try:
        yield
    finally:
        for sig, pause in ((signal.SIGINT, 3.0), (signal.SIGKILL, 1.0)):
            left = _processes_marked(token)
            for pid in left:
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + pause
            while left and time.monotonic() < deadline:
                time.sleep(0.05)
                left = _processes_marked(token)
            if not left:
                break
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@pytest.fixture
def ros_env() -> dict:
    """Environment for ROS child processes (this test's own domain); fails (not skips) outside the
    loopback sandbox."""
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

    def wait_for_hold(self, timeout_s: float) -> bool:
        """True once sim_node's log says it is in the watchdog's safe hold: its last "watchdog:
        last command" line comes after its last "watchdog: commands resumed" (a hold that a
        loaded machine started before, and that is still on, counts; one that ended does not)."""
        deadline = time.monotonic() + timeout_s
        while True:
            log = self.log()
            if log.rfind("watchdog: last command") > log.rfind("watchdog: commands resumed"):
                return True
            if time.monotonic() >= deadline or not self.alive():
                return False
            time.sleep(0.05)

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
