"""The README's two commands are what CI and the demo smoke test exercise; its topic table is generated."""

import re

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]

README = (REPO_ROOT / "README.md").read_text()


def first_code_block(text: str) -> str:
    match = re.search(r"```bash\n(.*?)```", text, re.S)
    assert match, "README has no bash code block"
    return match.group(1)


def test_the_two_commands_come_first_and_ci_runs_the_test_command():
    commands = [line.split("#")[0].strip() for line in first_code_block(README).splitlines()]
    assert commands == ["make demo", "make test"]
    ci = (REPO_ROOT / ".ci/run").read_text()
    assert re.search(r"^make test$", ci, re.M), ".ci/run must call exactly the README's test command"


def test_make_targets_run_the_suite_and_the_demo_in_the_ros_sandbox():
    makefile = (REPO_ROOT / "Makefile").read_text()
    # test and demo set up .venv (through warm: the projection kernels, compiled once per machine).
    assert re.search(r"^warm: setup\n\t.*warm_up\(\)", makefile, re.M)
    test_recipe = re.search(r"^test: warm\n\t(.*)$", makefile, re.M).group(1)
    demo_recipe = re.search(r"^demo: warm\n\t(.*)$", makefile, re.M).group(1)
    assert "scripts/ros_sandbox.sh" in test_recipe and "-m pytest test" in test_recipe
    assert "scripts/ros_sandbox.sh" in demo_recipe and "-m trpl_ros.cli.demo" in demo_recipe


def test_readme_topic_table_is_the_generated_one():
    from trpl_ros.nodes.contract_table import render_table

    start = README.index("<!-- topic table: generated")
    end = README.index("<!-- end of topic table -->")
    table = README[start:end].split("\n", 1)[1].strip()
    assert table == render_table().strip(), (
        "README topic table is stale: regenerate it with python -m trpl_ros.nodes.contract_table"
    )
