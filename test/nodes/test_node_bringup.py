"""bringup's process plan (pure) and the node entry points the console scripts name."""

import importlib
import subprocess
import sys

import pytest

from trpl_ros.nodes.bringup import plan_children

ENTRY_POINTS = {"sim_node": "trpl_ros.nodes.sim_node:main", "controller_node": "trpl_ros.nodes.controller_node:main",
                "planner_node": "trpl_ros.nodes.planner_node:main", "bringup": "trpl_ros.nodes.bringup:main"}


def test_two_stacks_and_one_learner_get_namespaced_command_lines(tmp_path):
    (tmp_path / "p.yaml").write_text("{}\n")
    children = plan_children({"stacks": ["/env0", "/env1"], "stack_nodes": ["sim_node", "controller_node"],
                              "shared_nodes": [], "params_file": "p.yaml",
                              "node_args": {"sim_node": ["-p", "seed:=3"]}}, tmp_path, python="PY")
    assert [c.label for c in children] == ["env0/sim_node", "env0/controller_node", "env1/sim_node",
                                          "env1/controller_node"]
    assert children[0].argv == ("PY", "-m", "trpl_ros.nodes.sim_node", "--ros-args", "-r", "__ns:=/env0",
                                "--params-file", str(tmp_path / "p.yaml"), "-p", "seed:=3")


@pytest.mark.parametrize("config,match", [
    ({"stacks": ["env0"]}, "namespaces like '/env0'"),
    ({"stacks": ["/a", "/a"]}, "distinct"),
    ({"stack_nodes": ["rviz"]}, "expected names from"),
    ({"params_file": "missing.yaml"}, "no such file"),
    ({"colour": 1}, "unknown keys"),
])
def test_bad_bringup_config_names_the_key(config, match, tmp_path):
    with pytest.raises(ValueError, match=match):
        plan_children(config, tmp_path)


def test_entry_points_are_callable_and_dry_run_lists_the_default_suite(repo_root):
    for target in ENTRY_POINTS.values():
        module, func = target.split(":")
        assert callable(getattr(importlib.import_module(module), func))
    out = subprocess.run([sys.executable, "-m", "trpl_ros.nodes.bringup", "--dry-run"], capture_output=True,
                         text=True, timeout=60, cwd=repo_root, env={"PYTHONPATH": str(repo_root), "PATH": ""})
    assert out.returncode == 0, out.stderr
    assert [line.split(":")[0] for line in out.stdout.splitlines()] == ["sim_node", "controller_node", "planner_node"]
