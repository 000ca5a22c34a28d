"""Each node imports only what it uses: which heavy modules a fresh import of a node loads.

A controller beside a real Panda runs on its control PC without torch or MuJoCo; a simulator
without torch. Each import runs in a fresh interpreter (this process has imported everything).
"""

import json
import subprocess
import sys

import pytest

HEAVY = ("torch", "mujoco", "pinocchio", "gymnasium")

EXPECTED = {
    "controller_node": {"pinocchio"},
    "sim_node": {"mujoco", "pinocchio", "gymnasium"},
    "goal_switch_node": {"pinocchio", "gymnasium"},
    "planner_node": {"torch", "pinocchio", "gymnasium"},
    "learner_node": {"torch", "pinocchio", "gymnasium"},
}
"""Node -> the heavy modules its import may load (and does: each one is a real need)."""

CONTROLLER_RSS_MB = 120.0
"""Peak resident memory of a process that has imported controller_node (issue 21: rclpy,
numpy and Pinocchio alone are about 98 MB here; with torch and MuJoCo it was 315 MB)."""

# Peak RSS from VmHWM, the high-water mark of this process image: getrusage's ru_maxrss survives
# exec on Linux and would report the (large) pytest process that forked us.
CODE = ("import json, sys, trpl_ros.nodes.{node}; "
        "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM:')][0].split()[1]; "
        "print(json.dumps([sorted(m for m in {heavy!r} if m in sys.modules), int(hwm) / 1024]))")


def import_node(node: str, repo_root) -> tuple[set[str], float]:
    """(heavy modules loaded, peak RSS in MB) of a fresh interpreter that imports ``node``."""
    out = subprocess.run([sys.executable, "-c", CODE.format(node=node, heavy=HEAVY)], cwd=repo_root,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    modules, rss_mb = json.loads(out.stdout.strip().splitlines()[-1])
    return set(modules), rss_mb


@pytest.mark.parametrize("node", sorted(EXPECTED))
def test_a_node_import_loads_only_what_the_node_uses(node, repo_root):
    assert import_node(node, repo_root)[0] == EXPECTED[node], (
        f"{node}: the import loads other heavy modules than it needs; import them where they are used "
        "or move the code that needs them out of the node's import chain")


def test_the_controller_fits_a_control_pc(repo_root):
    rss_mb = import_node("controller_node", repo_root)[1]
    assert rss_mb <= CONTROLLER_RSS_MB, f"controller_node import: {rss_mb:.0f} MB resident"
