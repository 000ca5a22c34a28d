"""The setup path is idempotent: with unchanged requirements it only checks a hash."""

import subprocess
import time

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]


def test_setup_is_a_noop_when_nothing_changed():
    # --check never installs, so running the tests from a stale venv cannot rebuild it under them.
    start = time.monotonic()
    out = subprocess.run(["bash", str(REPO_ROOT / "scripts/setup.sh"), "--check"], capture_output=True,
                         text=True, timeout=60, cwd=REPO_ROOT)
    elapsed = time.monotonic() - start
    assert out.returncode == 0, f"{out.stdout}{out.stderr}: run `make setup` (make test does it first)"
    assert "up to date" in out.stdout
    assert elapsed < 5.0, f"the up-to-date check took {elapsed:.1f} s"
