"""Topic-level tests of sim_node + controller_node as separate processes over real DDS.

Issue 9 tests 1 (hold the start pose in lockstep), 5 (bad input on every subscribed topic and
service) and 6 (realtime watchdog when the controller dies, recovery when one comes back).
"""

import math

import numpy as np
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool, Trigger

from nodes_stack import node_cmd, wait_ready
from trpl_ros.nodes import convert
from trpl_ros.nodes.contract import joint_names
from trpl_ros.robot import HOME_Q
from trpl_ros.sim.tasks import make_task

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]
NAMES = joint_names()
TASK = make_task("reach_dense")
STEPS_1S = math.ceil(1_000_000_000 / TASK.control_dt_ns)


def positions(states, episode):
    """[(stamp_ns, q [7])] of the recorded joint states of ``episode`` (the probe's own bad ones skipped)."""
    out = []
    for m in states:
        try:
            s = convert.read_joint_state(m, "joint_states", NAMES)
        except convert.Rejected:
            continue
        if s.episode == episode:
            out.append((s.stamp_ns, s.position))
    return out


def test_lockstep_sim_and_controller_hold_the_home_pose(spawn, python, probe):
    sim = spawn("sim", *node_cmd(python, "sim_node", task="reach_dense",
                                 task_overrides={"horizon": STEPS_1S + 5}, auto_start=False))
    ctrl = spawn("ctrl", *node_cmd(python, "controller_node", task="reach_dense"))
    wait_ready(sim, ctrl)
    p = probe()
    states = p.record("joint_states")
    reply = p.call("sim/reset", Trigger.Request())
    assert reply.success, reply.message
    episode = convert.parse_episode(reply.message, "sim/reset", "")
    assert p.spin_until(lambda: any(t >= 1_000_000_000 for t, _ in positions(states, episode)), 30.0), sim.log()
    got = positions(states, episode)
    stamps = [t for t, _ in got]
    # A state nobody answered yet (controller not matched) is resent with the same stamp.
    assert stamps == sorted(stamps)
    assert sorted(set(stamps))[:STEPS_1S + 1] == [k * TASK.control_dt_ns for k in range(STEPS_1S + 1)]
    np.testing.assert_array_equal(got[0][1], HOME_Q)  # reach starts at home, at rest
    drift = max(np.max(np.abs(q - HOME_Q)) for _, q in got)
    assert drift < 1e-3, f"joint drift {drift} rad"
    assert sim.alive() and ctrl.alive()


def _set_param(p, node, name, kind, **value):
    req = SetParameters.Request(parameters=[Parameter(name=name, value=ParameterValue(type=kind, **value))])
    return p.call(f"/{node}/set_parameters", req, srv_type=SetParameters).results[0]


def test_bad_input_is_logged_once_per_kind_and_the_stack_stays_safe(spawn, python, probe):
    # A long episode: the reset below must cut it mid-way however fast lockstep runs (with the
    # events executor 400 steps took less than the test's own turnaround).
    sim = spawn("sim", *node_cmd(python, "sim_node", task="reach_dense", task_overrides={"horizon": 100_000},
                                 auto_start=False))
    ctrl = spawn("ctrl", *node_cmd(python, "controller_node", task="reach_dense"))
    wait_ready(sim, ctrl)
    p = probe()
    states = p.record("joint_states")
    p.call("sim/pause", SetBool.Request(data=True))
    ep = convert.parse_episode(p.call("sim/reset", Trigger.Request()).message, "sim/reset", "")
    zeros = np.zeros(7)

    def cmd(names, effort, stamp_ns=0, episode=ep):
        return convert.make_joint_state(stamp_ns, episode, names, effort=effort)

    bad_commands = [
        (cmd(NAMES, [0.0] * 6), "joint_commands: expected 7 efforts for panda_joint1..7, got 6; command ignored"),
        (cmd(NAMES, [0.0] * 6 + [math.nan]), "joint_commands: non-finite efforts (NaN/inf) for ['panda_joint7']"),
        (cmd(NAMES, [math.inf] + [0.0] * 6), "joint_commands: non-finite efforts (NaN/inf) for ['panda_joint1']"),
        (cmd(NAMES[:6] + ("panda_finger",), zeros), "unknown ['panda_finger'] and missing ['panda_joint7']"),
        (cmd(NAMES, zeros, stamp_ns=5 * TASK.control_dt_ns), "does not answer the current state at 0 ns"),
    ]
    for msg, line in bad_commands:
        p.publish("joint_commands", msg)
        p.wait_matched("joint_commands")
        p.publish("joint_commands", msg)
        assert sim.wait_for_log(line, 10.0), f"missing {line!r}:\n{sim.log()}"
    p.publish("effort_controller/commands", Float64MultiArray(data=[0.0] * 7))
    p.wait_matched("effort_controller/commands")
    p.publish("effort_controller/commands", Float64MultiArray(data=[0.0] * 7))
    assert sim.wait_for_log("effort_controller/commands: carries no stamp", 10.0), sim.log()

    bad_states = [
        (convert.make_joint_state(0, ep, NAMES, HOME_Q[:5], zeros), "joint_states: expected 7 positions"),
        (convert.make_joint_state(0, ep, NAMES, HOME_Q, [math.nan] * 7), "joint_states: non-finite velocities"),
    ]
    for msg, line in bad_states:
        p.publish("joint_states", msg)
        p.wait_matched("joint_states", count=2)  # the controller and this probe's own recorder
        p.publish("joint_states", msg)
        assert ctrl.wait_for_log(line, 10.0), f"missing {line!r}:\n{ctrl.log()}"
    times = np.array([0, TASK.control_dt_ns], dtype=np.int64)
    good = convert.make_trajectory(times, np.stack([HOME_Q] * 2), np.zeros((2, 7)), ep, NAMES)
    good.points[1].positions = [math.nan] * 7
    p.publish("planner/joint_trajectory", good)
    p.wait_matched("planner/joint_trajectory")
    p.publish("planner/joint_trajectory", good)
    assert ctrl.wait_for_log("planner/joint_trajectory: non-finite positions at point 1", 10.0), ctrl.log()

    # A context of the wrong size is refused by reset, which leaves the episode running.
    assert _set_param(p, "sim_node", "reset_context", ParameterType.PARAMETER_DOUBLE_ARRAY,
                      double_array_value=[0.1]).successful
    reply = p.call("sim/reset", Trigger.Request())
    assert not reply.success and "rejected reset_context" in reply.message
    assert _set_param(p, "sim_node", "reset_context", ParameterType.PARAMETER_DOUBLE_ARRAY,
                      double_array_value=[]).successful

    # Nothing bad reached the physics: resume, run, the arm holds the home pose.
    p.call("sim/pause", SetBool.Request(data=False))
    assert p.spin_until(lambda: len(positions(states, ep)) > 60, 20.0), sim.log()
    # Reset during the episode: one line, a new episode starts at t = 0 and runs.
    reply = p.call("sim/reset", Trigger.Request())
    assert reply.success
    assert sim.wait_for_log(f"sim/reset: episode {ep} cut at step", 5.0), sim.log()
    new = convert.parse_episode(reply.message, "sim/reset", "")
    assert p.spin_until(lambda: len(positions(states, new)) > 20, 20.0), sim.log()
    assert positions(states, new)[0][0] == 0
    drift = max(np.max(np.abs(q - HOME_Q)) for _, q in positions(states, ep) + positions(states, new))
    assert drift < 1e-3
    for line, proc in [(l, sim) for _, l in bad_commands] + [(l, ctrl) for _, l in bad_states]:
        assert proc.log().count(line) == 1, f"{line!r} logged {proc.log().count(line)} times"
    assert sim.alive() and ctrl.alive()


def test_realtime_watchdog_holds_the_arm_and_recovers(spawn, python, probe):
    sim = spawn("sim", *node_cmd(python, "sim_node", task="reach_dense", mode="realtime",
                                 task_overrides={"horizon": 100_000}, watchdog_s=0.1))
    ctrl = spawn("ctrl", *node_cmd(python, "controller_node", task="reach_dense"))
    wait_ready(sim, ctrl)
    p = probe()
    states = p.record("joint_states")
    commands = p.record("joint_commands")
    assert p.spin_until(lambda: len(commands) > 10, 20.0), sim.log()
    ctrl.proc.kill()
    ctrl.proc.wait()
    # A loaded machine can starve the controller past 0.1 s before the kill (CI saw one such trip,
    # and its resume): the hold is the state the log is in, not a count of lines since the start.
    assert sim.wait_for_hold(5.0), sim.log()
    held = sim.log()  # the controller is dead: no resume can follow until ctrl2
    tripped, resumed = held.count("watchdog: last command"), held.count("watchdog: commands resumed")
    start = len(states)
    assert p.spin_until(lambda: len(states) - start > STEPS_1S + 10, 10.0)
    window = [convert.read_joint_state(m, "joint_states", NAMES) for m in states[start:]]
    t0 = window[0].stamp_ns
    inside = [s.position for s in window if s.stamp_ns - t0 <= 1_000_000_000]
    moved = np.max(np.abs(np.array(inside) - inside[0]))
    assert moved < 5e-3, f"a joint moved {moved} rad in 1 s of safe hold"
    assert sim.log().count("watchdog: last command") == tripped  # said once per outage
    ctrl2 = spawn("ctrl2", *node_cmd(python, "controller_node", task="reach_dense"))
    wait_ready(ctrl2)
    assert p.spin_until(lambda: sim.log().count("watchdog: commands resumed") > resumed, 20.0), sim.log()
    n = len(commands)
    assert p.spin_until(lambda: len(commands) > n + 10, 10.0)
    assert sim.alive()
