"""The setup path is idempotent: a second run with unchanged requirements does nothing."""

import subprocess
import time

from conftest import REPO_ROOT


def test_setup_is_a_noop_when_nothing_changed():
    start = time.monotonic()
    out = subprocess.run(["bash", str(REPO_ROOT / "scripts/setup.sh")], capture_output=True, text=True,
                         timeout=600, cwd=REPO_ROOT)
    elapsed = time.monotonic() - start
    assert out.returncode == 0, out.stderr
    assert "up to date" in out.stdout
    assert elapsed < 5.0, f"warm setup took {elapsed:.1f} s"
