"""ament_python package definition for trpl_ros (Jazzy template)."""

import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "trpl_ros"


def tree(folder):
    """Data-file entries installing ``folder`` (recursively) under ``share/trpl_ros/``."""
    entries = []
    for root, _dirs, files in os.walk(folder):
        paths = [os.path.join(root, f) for f in files if not f.endswith((".pyc", "~"))]
        if paths:
            entries.append((os.path.join("share", PACKAGE, root), paths))
    return entries


# Console scripts: every ROS node and command-line tool; `ros2 run trpl_ros <name>` finds them
# under <prefix>/lib/trpl_ros (setup.cfg).
CONSOLE_SCRIPTS = [
    "train = trpl_ros.cli.train:main",
    "evaluate = trpl_ros.cli.evaluate:main",
    "report = trpl_ros.cli.report:main",
    "sim_node = trpl_ros.nodes.sim_node:main",
    "controller_node = trpl_ros.nodes.controller_node:main",
    "planner_node = trpl_ros.nodes.planner_node:main",
    "learner_node = trpl_ros.nodes.learner_node:main",
    "goal_switch_node = trpl_ros.nodes.goal_switch_node:main",
    "bringup = trpl_ros.nodes.bringup:main",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, PACKAGE + ".*"]),
    # skills/: shipped skill checkpoints (trpl_ros.cli.goal_switch_eval.SHIPPED_SKILL)
    package_data={PACKAGE: ["robot/assets/*.xml", "robot/assets/**/*.xml", "skills/*.safetensors", "skills/*.json"]},
    include_package_data=True,
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        *tree("config"),
        *tree("msg_schemas"),
        *tree("launch"),
        # shipped skills (trpl_ros.skills): also where a ROS user looks for a package's data
        ("share/" + PACKAGE + "/skills", sorted(glob("trpl_ros/skills/*.safetensors")) + ["trpl_ros/skills/skills.json"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="trpl_ros maintainers",
    maintainer_email="maintainers@trpl-ros.org",
    description="TRPL and MP3 on a simulated Franka Panda, as ROS 2 Jazzy nodes",
    license="MIT",
    tests_require=["pytest"],
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
