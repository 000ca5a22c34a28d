"""Issue 18 item 4: every node reports on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray) at
1 Hz, the ROS convention: its counters and state as key/values, the rate of its main counter,
and WARN while it refuses messages (the refused endpoint named), OK again after."""

import time

import pytest
from std_srvs.srv import SetBool, Trigger

from nodes_stack import node_cmd, wait_ready
from trpl_ros.nodes import convert
from trpl_ros.nodes.contract import joint_names

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]
OK, WARN = b"\x00", b"\x01"


def test_each_node_reports_at_1_hz_and_warns_while_it_refuses(spawn, python, probe):
    sim = spawn("sim", *node_cmd(python, "sim_node", task="reach_dense", auto_start=False))
    ctrl = spawn("ctrl", *node_cmd(python, "controller_node", task="reach_dense"))
    wait_ready(sim, ctrl)
    p = probe()
    diag = p.record("diagnostics")
    t0 = time.monotonic()
    assert p.spin_until(lambda: all(len([s for m in diag for s in m.status if s.name == n]) >= 4
                                    for n in ("/sim_node", "/controller_node")), 15.0)
    elapsed = time.monotonic() - t0
    for name in ("/sim_node", "/controller_node"):
        got = [s for m in diag for s in m.status if s.name == name]
        assert len(got) <= elapsed / 1.0 + 2  # about 1 Hz, not more
        assert all(s.level == OK and s.message == "ok" and s.hardware_id == "trpl_ros" for s in got), got
    values = {kv.key: kv.value for kv in [s for m in diag for s in m.status if s.name == "/sim_node"][-1].values}
    assert values["state.mode"] == "lockstep" and values["state.watchdog"] == "ok" and values["steps"] == "0"
    assert values["rate_hz"] == "0.000" and values["state.episode"] == "-1"

    p.call("sim/pause", SetBool.Request(data=True))
    ep = convert.parse_episode(p.call("sim/reset", Trigger.Request()).message, "sim/reset", "")
    bad = convert.make_joint_state(0, ep, joint_names(), effort=[0.0] * 6)  # 6 efforts for 7 joints
    p.publish("joint_commands", bad)
    p.wait_matched("joint_commands")
    p.publish("joint_commands", bad)
    n = len(diag)

    def warned():
        return [s for m in diag[n:] for s in m.status if s.name == "/sim_node" and s.level == WARN]

    assert p.spin_until(warned, 10.0), sim.log()
    warn = warned()[0]
    assert warn.message.startswith("refused in the last 1 s: {\"joint_commands\": ")
    refused = int({kv.key: kv.value for kv in warn.values}["refused.joint_commands"])
    assert refused >= 1
    m = len(diag)  # nothing refused since: the next report is OK again, the count kept
    assert p.spin_until(lambda: [s for msg in diag[m:] for s in msg.status if s.name == "/sim_node"
                                 and s.level == OK], 10.0)
    assert sim.alive() and ctrl.alive()
