"""Fault injection at the topic level (issue 20, item 2): ``kill -9`` of a node mid-episode.

Each test prints its figure (``FIGURE ...``; run with ``-s`` to see it)."""

from __future__ import annotations

import re
import time

import numpy as np

import pytest
from std_srvs.srv import SetBool, Trigger

from nodes_stack import make_checkpoint, node_cmd, wait_ready
from trpl_ros.nodes import convert
from trpl_ros.nodes.contract import joint_names
from trpl_ros.nodes.episode_record import decode_episode
from trpl_ros.sim.tasks import make_task

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

TASK = "box_pushing_dense"
HORIZON = 60          # 3 segments of 25, 25, 10 steps
STALL_S = 2.0
SEED = 5


def _step_until(p, sim, k_target, timeout_s=30.0):
    """With the sim paused, advance it one step at a time (sim/step) until step ``k_target``."""
    deadline = time.monotonic() + timeout_s
    k = 0
    while k < k_target:
        assert time.monotonic() < deadline, sim.log()
        reply = p.call("sim/step", Trigger.Request())
        if reply.success:
            k += 1
        else:
            p.spin_for(0.02)  # no command for the current state yet
    return k


def test_planner_killed_mid_episode_ends_it_unscored_and_a_new_planner_runs_the_next(
        spawn, python, probe, tmp_path, repo_root):
    ckpt = tmp_path / "policy.safetensors"
    make_checkpoint(ckpt, repo_root, TASK, HORIZON)
    overrides = {"horizon": HORIZON}
    sim = spawn("sim", *node_cmd(python, "sim_node", task=TASK, task_overrides=overrides, auto_start=False,
                                 stall_s=STALL_S))
    ctrl = spawn("ctrl", *node_cmd(python, "controller_node", task=TASK, task_overrides=overrides,
                                   require_trajectory=True))
    p = probe()
    records = p.record("learner/episodes")
    states = p.record("joint_states")
    wait_ready(sim, ctrl)
    p.call("sim/pause", SetBool.Request(data=True))
    planner = spawn("planner", *node_cmd(python, "planner_node", policy_checkpoint=str(ckpt), episodes=2, seed=SEED))
    wait_ready(planner)
    _step_until(p, sim, 10)  # mid-episode: inside the first segment, the second not yet planned
    planner.proc.kill()
    planner.proc.wait()
    t_kill = time.monotonic()
    p.call("sim/pause", SetBool.Request(data=False))  # runs on to step 25, where a new segment is due
    assert sim.wait_for_log("stalled", STALL_S + 10.0), sim.log()
    t_ended = time.monotonic()
    assert "episode 0 stalled: no joint_commands for step 25" in sim.log(), sim.log()
    assert "episode 0 over" not in sim.log()
    p.spin_for(1.0)
    assert records == []  # no partial record of the killed planner's episode
    last = convert.read_joint_state(states[-1], "joint_states", joint_names())
    assert (last.episode, last.stamp_ns // make_task(TASK).control_dt_ns) == (0, 25)

    t_restart = time.monotonic()
    planner2 = spawn("planner2", *node_cmd(python, "planner_node", policy_checkpoint=str(ckpt), episodes=1,
                                           seed=SEED))
    assert p.spin_until(lambda: len(records) == 1, 60.0), planner2.log() + sim.log()
    t_done = time.monotonic()
    _, meta = decode_episode(bytes(records[0].data))
    assert meta["steps"] == HORIZON and not meta["diverged"]
    # the record can reach the probe before sim_node's own log line about the episode is written
    assert sim.wait_for_log("episode 1 over after 60 steps", 10.0), sim.log()
    assert sim.alive() and ctrl.alive()
    print(f"\nFIGURE planner kill -9: episode ended {t_ended - t_kill:.2f} s after the kill "
          f"(stall_s {STALL_S}); restarted planner's episode record {t_done - t_restart:.2f} s after its start")


def test_controller_killed_mid_episode_lockstep_a_new_controller_resumes_it_unchanged(
        spawn, python, probe, tmp_path, repo_root):
    ckpt = tmp_path / "policy.safetensors"
    make_checkpoint(ckpt, repo_root, TASK, HORIZON)
    overrides = {"horizon": HORIZON}
    sim = spawn("sim", *node_cmd(python, "sim_node", task=TASK, task_overrides=overrides, auto_start=False,
                                 stall_s=60.0))
    ctrl_args = node_cmd(python, "controller_node", task=TASK, task_overrides=overrides, require_trajectory=True)
    ctrl = spawn("ctrl", *ctrl_args)
    p = probe()
    records = p.record("learner/episodes")
    states = p.record("joint_states")
    wait_ready(sim, ctrl)
    p.call("sim/pause", SetBool.Request(data=True))
    planner = spawn("planner", *node_cmd(python, "planner_node", policy_checkpoint=str(ckpt), episodes=1, seed=SEED))
    wait_ready(planner)
    _step_until(p, sim, 10)
    ctrl.proc.kill()
    ctrl.proc.wait()
    p.call("sim/pause", SetBool.Request(data=False))  # steps the held answer to step 10, then waits
    dt_ns = make_task(TASK).control_dt_ns
    names = joint_names()

    def last_step():
        s = convert.read_joint_state(states[-1], "joint_states", names)
        return s.stamp_ns // dt_ns

    p.spin_for(1.5)
    waiting = last_step()  # 11, or 10 when the old controller died before answering step 10
    assert waiting in (10, 11) and records == []  # the sim waits (and resends that state)
    p.spin_for(0.6)
    assert last_step() == waiting
    assert "stalled" not in sim.log()
    t_restart = time.monotonic()
    ctrl2 = spawn("ctrl2", *ctrl_args)
    assert p.spin_until(lambda: last_step() > waiting, 30.0), ctrl2.log() + planner.log() + sim.log()
    t_resumed = time.monotonic()
    assert p.spin_until(lambda: len(records) == 1, 30.0), planner.log() + sim.log()
    assert planner.wait_for_log("last segment published again", 10.0), planner.log()
    _, resumed = decode_episode(bytes(records[0].data))
    assert resumed["steps"] == HORIZON

    # The same episode without a fault (same seed, same policy): the same record.
    ref = spawn("planner_ref", *node_cmd(python, "planner_node", policy_checkpoint=str(ckpt), episodes=1,
                                         seed=SEED))
    assert p.spin_until(lambda: len(records) == 2, 60.0), ref.log() + sim.log()
    _, clean = decode_episode(bytes(records[1].data))
    assert resumed["episode_return"] == clean["episode_return"]
    assert resumed["final_position_error_m"] == clean["final_position_error_m"]
    for key in ("obs", "actions", "segment_returns"):
        assert decode_episode(bytes(records[0].data))[0][key].equal(decode_episode(bytes(records[1].data))[0][key])
    print(f"\nFIGURE controller kill -9 (lockstep): the sim waited on step {waiting} (resending it); the "
          f"episode resumed {t_resumed - t_restart:.2f} s after the new controller's process started, record identical "
          "to a fault-free run")


def test_controller_killed_realtime_safe_hold_drifts_under_5e_3_rad_and_recovers(spawn, python, probe):
    task = "reach_dense"
    dt_ns = make_task(task).control_dt_ns
    sim = spawn("sim", *node_cmd(python, "sim_node", task=task, mode="realtime",
                                 task_overrides={"horizon": 100_000}, watchdog_s=0.1))
    ctrl_args = node_cmd(python, "controller_node", task=task)
    ctrl = spawn("ctrl", *ctrl_args)
    wait_ready(sim, ctrl)
    p = probe()
    states = p.record("joint_states")
    commands = p.record("joint_commands")
    names = joint_names()
    assert p.spin_until(lambda: len(commands) > 10, 20.0), sim.log()
    ctrl.proc.kill()
    ctrl.proc.wait()
    t_kill = time.monotonic()
    # In safe hold (a trip a loaded machine caused before the kill may have started it already);
    # the controller is dead, so the resume count taken now can only grow through ctrl2.
    assert sim.wait_for_hold(5.0), sim.log()
    t_hold = time.monotonic()
    resumed = sim.log().count("watchdog: commands resumed")
    start = len(states)
    assert p.spin_until(lambda: len(states) - start > 1_000_000_000 // dt_ns + 10, 10.0)
    window = [convert.read_joint_state(m, "joint_states", names) for m in states[start:]]
    inside = np.array([s.position for s in window if s.stamp_ns - window[0].stamp_ns <= 1_000_000_000])
    drift = float(np.max(np.abs(inside - inside[0])))
    assert drift <= 5e-3, f"a joint moved {drift} rad in 1 s of safe hold"
    t_restart = time.monotonic()
    ctrl2 = spawn("ctrl2", *ctrl_args)
    assert p.spin_until(lambda: sim.log().count("watchdog: commands resumed") > resumed, 30.0, 0.02), \
        ctrl2.log() + sim.log()
    t_back = time.monotonic()
    n = len(commands)
    assert p.spin_until(lambda: len(commands) > n + 10, 10.0)
    assert sim.alive()
    print(f"\nFIGURE controller kill -9 (realtime, watchdog 0.1 s): safe hold said {t_hold - t_kill:.2f} s after "
          f"the kill; drift over 1 s of hold {drift:.2e} rad (limit 5e-3); commands resumed "
          f"{t_back - t_restart:.2f} s after the new controller's process started")


def test_controller_gone_past_stall_s_lockstep_the_episode_is_ended_and_the_next_one_runs(
        spawn, python, probe, tmp_path, repo_root):
    ckpt = tmp_path / "policy.safetensors"
    make_checkpoint(ckpt, repo_root, TASK, HORIZON)
    overrides = {"horizon": HORIZON}
    sim = spawn("sim", *node_cmd(python, "sim_node", task=TASK, task_overrides=overrides, auto_start=False,
                                 stall_s=1.0))
    ctrl_args = node_cmd(python, "controller_node", task=TASK, task_overrides=overrides, require_trajectory=True)
    ctrl = spawn("ctrl", *ctrl_args)
    p = probe()
    records = p.record("learner/episodes")
    wait_ready(sim, ctrl)
    p.call("sim/pause", SetBool.Request(data=True))
    planner = spawn("planner", *node_cmd(python, "planner_node", policy_checkpoint=str(ckpt), episodes=2, seed=SEED,
                                         episode_timeout_s=3.0))
    wait_ready(planner)
    _step_until(p, sim, 10)
    ctrl.proc.kill()
    ctrl.proc.wait()
    t_kill = time.monotonic()
    p.call("sim/pause", SetBool.Request(data=False))
    assert sim.wait_for_log("episode 0 stalled", 10.0), sim.log()
    t_ended = time.monotonic()
    assert planner.wait_for_log("episode dropped, no record", 10.0), planner.log()
    t_dropped = time.monotonic()
    assert records == []
    ctrl2 = spawn("ctrl2", *ctrl_args)
    assert p.spin_until(lambda: len(records) == 1, 60.0), ctrl2.log() + planner.log() + sim.log()
    _, meta = decode_episode(bytes(records[0].data))
    assert (meta["episode_index"], meta["sequence"], meta["steps"]) == (1, 0, HORIZON)
    print(f"\nFIGURE controller kill -9 (lockstep, gone past stall_s 1 s): sim ended the episode "
          f"{t_ended - t_kill:.2f} s after the kill, planner dropped it {t_dropped - t_kill:.2f} s after "
          "(episode_timeout_s 3), next episode's record arrived with a new controller")


@pytest.mark.timeout(150)
def test_one_of_two_stacks_killed_the_learner_goes_on_and_the_dead_one_shows(spawn, python, probe, tmp_path,
                                                                           repo_root):
    import json

    from test_node_learner import HORIZON as L_HORIZON, TOPIC_OVERRIDES, stack

    config = str(repo_root / "config/experiments/mp3_box_pushing_dense.yaml")
    p = probe()
    metrics_msgs = p.record("learner/metrics")
    learner = spawn("learner", *node_cmd(python, "learner_node", config=config, overrides=TOPIC_OVERRIDES,
                                         rollouts="topic", out_dir=str(tmp_path / "run"), iterations=100,
                                         on_done="stay"))
    stacks = {ns: stack(spawn, python, ns, i, {"horizon": L_HORIZON}) for i, ns in enumerate(("/env0", "/env1"))}
    wait_ready(learner, *stacks["/env0"], *stacks["/env1"], timeout_s=80.0)

    def metrics():
        return [json.loads(m.data) for m in metrics_msgs]

    def fed(ns, more_than=0):
        got = metrics()
        return bool(got) and got[-1]["learner/accepted_by_source"].get(ns, 0) > more_than

    assert p.spin_until(lambda: fed("/env0") and fed("/env1"), 60.0), learner.log()
    for node in stacks["/env1"]:
        node.proc.kill()
        node.proc.wait()
    t_kill = time.monotonic()
    p.spin_for(0.5)  # what env1 had in flight arrives
    at_kill = metrics()[-1]
    dead = at_kill["learner/accepted_by_source"]["/env1"]
    alive = at_kill["learner/accepted_by_source"]["/env0"]
    it0 = at_kill["iteration"]
    assert p.spin_until(lambda: metrics()[-1]["iteration"] >= it0 + 3 and
                        metrics()[-1]["learner/silent_s_by_source"]["/env1"] > 3.0, 60.0), learner.log()
    t_on = time.monotonic()
    final = metrics()[-1]
    assert final["learner/accepted_by_source"]["/env1"] == dead
    assert final["learner/accepted_by_source"]["/env0"] > alive
    assert final["learner/silent_s_by_source"]["/env0"] < final["learner/silent_s_by_source"]["/env1"]
    assert final["learner/episodes_lost"] == 0 and final["learner/episodes_duplicate"] == 0
    assert learner.alive() and all(n.alive() for n in stacks["/env0"])
    print(f"\nFIGURE one of two stacks kill -9: learner went on {final['iteration'] - it0} iterations in "
          f"{t_on - t_kill:.1f} s on /env0 alone; accepted_by_source {final['learner/accepted_by_source']}, "
          f"silent_s_by_source {final['learner/silent_s_by_source']}, lost {final['learner/episodes_lost']}")


@pytest.mark.timeout(200)
def test_learner_killed_mid_training_resumes_versions_in_order_and_counts_each_record_once(
        spawn, python, probe, tmp_path, repo_root):
    """kill -9 of learner_node in topic mode, restarted with resume:=auto. The checkpoint holds
    the ledger, so the resumed learner continues the accounting: records it had before the
    checkpoint come back (the planners' transient_local history) as duplicates, the ones in
    flight (heard after the checkpoint, or published while no learner ran) are accounted once,
    a gap would be lost; policy versions only go up."""
    import json

    from test_node_learner import HORIZON as L_HORIZON, TOPIC_OVERRIDES, stack
    from trpl_ros.learning.checkpoint import read_meta
    from trpl_ros.nodes.planner_node import payload_version

    config = str(repo_root / "config/experiments/mp3_box_pushing_dense.yaml")
    out = tmp_path / "run"
    args = dict(config=config, overrides=TOPIC_OVERRIDES, rollouts="topic", out_dir=str(out), iterations=100,
                on_done="stay")
    p = probe()
    metrics_msgs = p.record("learner/metrics")
    policies = p.record("learner/policy")
    learner = spawn("learner", *node_cmd(python, "learner_node", **args))
    sim, ctrl, planner = stack(spawn, python, "/env0", 0, {"horizon": L_HORIZON})
    wait_ready(learner, sim, ctrl, planner, timeout_s=80.0)

    def metrics():
        return [json.loads(m.data) for m in metrics_msgs]

    def planner_sequence():
        seqs = [int(s) for s in re.findall(r", sequence (\d+)", planner.log())]
        return seqs[-1] if seqs else -1

    assert p.spin_until(lambda: bool(metrics()) and metrics()[-1]["iteration"] >= 3, 90.0), learner.log()
    it_killed = metrics()[-1]["iteration"]
    learner.proc.kill()
    learner.proc.wait()
    t_kill = time.monotonic()
    latest = out / "checkpoints" / "latest.safetensors"
    saved = read_meta(latest)
    frontier = saved["ledger"]["next_sequence"]["/env0"]  # records 0..frontier-1 are in the checkpoint's ledger
    seq_at_kill = planner_sequence()
    # The stack goes on without a learner; its records wait in the planner's writer history.
    assert p.spin_until(lambda: planner_sequence() >= seq_at_kill + 2, 30.0), planner.log()
    learner2 = spawn("learner2", *node_cmd(python, "learner_node", resume="auto", **args))
    assert learner2.wait_for_log("ledger resumed from", 60.0), learner2.log()
    seq_at_restart = planner_sequence()
    it_saved = saved["iteration"]
    assert p.spin_until(lambda: metrics()[-1]["iteration"] >= it_saved + 3, 90.0), \
        learner2.log()[-3000:] + planner.log()[-6000:]
    t_on = time.monotonic()
    p.spin_for(0.3)
    final = metrics()[-1]

    # Policy versions only go up: at the probe (in arrival order) and at the planner.
    versions = [payload_version(bytes(m.data)) for m in policies]
    assert versions == sorted(versions) and it_saved in versions and versions[-1] >= it_saved + 3, versions
    loaded = [int(v) for v in re.findall(r"policy version (\d+) loaded", planner.log())]
    assert loaded == sorted(loaded) and loaded[-1] > it_saved, loaded
    # The resumed learner's iterations continue from the checkpoint's, none repeated.
    after = [m["iteration"] for m in metrics() if m["iteration"] > it_saved]
    assert after[:3] == [it_saved + 1, it_saved + 2, it_saved + 3], [m["iteration"] for m in metrics()]
    # No episode counted twice: the accepted ones (across both processes) are exactly those trained
    # on plus the pending ones, and every sequence heard is in exactly one bucket.
    n = int(final["charts/episodes"])
    assert final["learner/episodes_accepted"] == final["iteration"] * n + final["learner/episodes_pending"], final
    heard = final["learner/last_sequence"]["/env0"] + 1
    buckets = sum(final[f"learner/episodes_{k}"] for k in ("accepted", "stale", "ahead", "evaluation", "rejected",
                                                          "lost", "before_start"))
    assert buckets == heard, (buckets, heard, final)
    assert final["learner/episodes_before_start"] == 0
    in_flight = seq_at_restart + 1 - frontier
    assert in_flight >= 2
    # The planner's history (depth 100) still held every record in flight: none lost.
    assert final["learner/episodes_lost"] == 0 and final["learner/episodes_duplicate"] >= 1, final
    assert planner.alive() and sim.alive() and ctrl.alive() and learner2.alive()
    print(f"\nFIGURE learner kill -9 after iteration {it_killed} (checkpoint "
          f"{it_saved}, ledger frontier {frontier}): resumed and went on {final['iteration'] - it_saved} iterations in "
          f"{t_on - t_kill:.1f} s; versions {versions[0]}..{versions[-1]} in order; {in_flight} records in flight "
          f"accounted once, {final['learner/episodes_duplicate']} replayed ones counted duplicate, "
          f"lost {final['learner/episodes_lost']}; accepted {final['learner/episodes_accepted']} = "
          f"{final['iteration']} x {n} + {final['learner/episodes_pending']} pending")
