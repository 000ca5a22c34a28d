"""Issue 18 item 3, live: sim_node publishes the URDF on ``robot_description`` (latched: a viewer
that starts seconds later still gets it, as from robot_state_publisher) and the scene on
``sim/markers``: goal, box and rod tip where the sim's observation says they are."""

import time

import numpy as np
import pytest
from std_srvs.srv import Trigger

from nodes_stack import node_cmd, wait_ready
from trpl_ros.nodes import convert
from trpl_ros.robot.urdf import panda_urdf

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]
BOX = slice(14, 17)      # box position in a box-pushing observation (docs/tasks.md)
GOAL = slice(21, 24)     # goal position
GOAL_Q = slice(24, 28)   # goal quaternion (w, x, y, z)


def test_a_late_viewer_gets_the_urdf_and_the_markers_show_the_scene(spawn, python, probe):
    sim = spawn("sim", *node_cmd(python, "sim_node", task="box_pushing_dense", auto_start=False))
    wait_ready(sim)
    time.sleep(2.0)  # the viewer joins late: only a latched description reaches it
    p = probe()
    description = p.record("robot_description")
    markers = p.record("sim/markers")
    observations = p.record("task/observation")
    assert p.spin_until(lambda: description, 15.0), sim.log()
    assert len(description) == 1 and description[0].data == panda_urdf()
    p.spin_for(0.5)  # discovery of the markers and observation readers
    p.call("sim/reset", Trigger.Request())
    assert p.spin_until(lambda: markers and observations, 15.0), sim.log()
    _, k, data = convert.read_tagged_array(observations[0], "task/observation", "", min_size=2)
    obs = data[2:2 + int(data[1])]
    shown = {m.ns: m for m in markers[0].markers}
    assert k == 0 and set(shown) == {"goal", "box", "rod_tip"}
    assert all(m.header.frame_id == "world" and m.header.stamp.sec == 0 == m.header.stamp.nanosec
               for m in shown.values())
    goal, box = shown["goal"].pose, shown["box"].pose
    np.testing.assert_array_equal([goal.position.x, goal.position.y, goal.position.z], obs[GOAL])
    np.testing.assert_array_equal([goal.orientation.w, goal.orientation.x, goal.orientation.y, goal.orientation.z],
                                  obs[GOAL_Q])
    np.testing.assert_array_equal([box.position.x, box.position.y, box.position.z], obs[BOX])
    assert sim.alive()
