"""sim_node: the MuJoCo Panda scene of a task (``trpl_ros.sim.simulator.PandaSim``) on topics.

Driver (``mode: driver``, the default): the node behaves like a robot's driver. A wall-clock
timer steps the physics every control period with the latest command, as in realtime (below:
watchdog and safe hold included), and publishes joint_states and /clock at the control rate for
as long as it runs. Episodes run only when asked: ``sim/reset`` (a planner calls it) starts one,
and after its end (truncated, terminated, diverged) the node keeps stepping and publishing the
arm held by the controller's last command (or the safe hold), tagged with that episode and in
its time (t_H, t_{H+1}, ...), with no task/observation or task/reward, until the next
``sim/reset``. Before the first ``sim/reset`` the arm is held at the task's start pose at rest:
that hold is episode 0 (tags are never negative), so the first ``sim/reset`` starts episode 1.
controller_node with its defaults answers every state and holds the pose it saw first in an
episode (after a planner's segment, its last knot), so the pair started with defaults holds the
arm. Training and evaluation name ``mode: lockstep``.

Lockstep (``mode: lockstep``, deterministic): the node publishes task/observation, /clock and
joint_states at t_k, then steps only when the joint_commands message stamped t_k of the same
episode arrives; after the step it publishes task/reward of step k and the state at t_{k+1}.
When the episode ends (terminated / truncated / diverged) it goes idle until ``sim/reset``.
A state that nobody answers within ``resend_after_s`` is published again (a subscriber that
was not yet matched, a lost message); answers are pure functions of the state, so a duplicate
answer changes nothing. A running episode (at least one step done) whose current state stays
unanswered for ``stall_s`` (a killed controller or planner) is ended unscored: no task/reward
for it, one log line, ``stalled`` in the stats; the node goes idle until ``sim/reset``.

Realtime (``mode: realtime``): a wall-clock timer steps every control period with the latest
command (joint_commands or effort_controller/commands). When the latest command answers a state
older than ``watchdog_s`` the node applies the safe hold, gravity compensation plus damping
(tau = g(q) - hold_kd * qd), and says so once; it says once again when commands resume.
Episodes restart by themselves at their end (a driver's wait for ``sim/reset`` instead).

Control (``control``): ``topics`` (the default) leaves the control law to a controller node that
answers joint_states on joint_commands, as above. ``composed`` runs it in this node's loop, as a
ros2_control controller manager runs its controllers beside the hardware interface: the
``SegmentTracker`` controller_node uses (its parameters too: ``gains``, ``kp``, ``kd``,
``require_trajectory``, ``use_ruckig``, ``ruckig_dt_s``, ``publish_diagnostics``) tracks the
``planner/joint_trajectory`` segments and gives the torque of each step. joint_commands,
controller/desired_state and controller/tracking_error are published by this node then, with the
stamps and values controller_node would publish, so recorders see the same topics; it subscribes
to no joint_commands, and effort_controller/commands is refused (one throttled line, counted). A
bad segment (unknown or missing joints, wrong sizes, NaN/inf, non-increasing knots, an earlier
episode's) is refused the same way and the tracker keeps what it had (the hold, or the last
segment). Lockstep: after publishing the state at t_k the node steps at once, unless
``require_trajectory`` is set and no segment covers t_k (then the planner's segment wakes it);
it steps for at most ``COMPOSED_BUDGET_S`` per callback, so services, goals and segments keep
their turn, and the episode is the one the two processes give, to the last bit. Driver and
realtime: a thread of the node runs the loop on its own wall-clock grid (the executor's turn
costs about a period at 1 kHz); a cycle that starts a whole period late counts the slots it
missed and skips them (``missed_cycles``; ``cycle_jitter_ms_*`` is how late cycles start,
``cycle_busy_ms_*`` what one costs, ``tracked_steps`` / ``tracking_error_rad_max`` the steps inside
a segment and the largest |q_des - q| on them, all in the stats at exit). ``rt_priority`` > 0 puts
the loop at that SCHED_FIFO priority and every other thread of the process at 1 (needs
CAP_SYS_NICE; refused: one line, normal scheduling): on a busy machine a thread that holds the GIL
or a DDS writer's mutex and is preempted by another process otherwise stalls the loop for
milliseconds.

Planner feed (``planner_feed``, lockstep + composed + ``require_trajectory`` only): ``step`` (the
default) publishes joint_states, task/observation and task/reward at every control step as
above. ``segment`` publishes joint_states and task/observation only at the steps where the sim
waits for the next segment (a replanning planner needs no others), and the rewards since the last
such step as one ``task/rewards`` message (with the episode's last step at its end): a
training stack with three messages per segment instead of three per control step. The planner
takes both kinds; recorders of per-step topics see only those steps.

Goals: any node may publish ``task/goal`` (PoseStamped in the frame ``world``) to move the
task's target mid-episode. The goal is in force from the control step after the current state's
(or from the step its header.stamp names, if later): the observation of that step shows it, so
a replanning planner adapts at its next replanning step, and the rewards from that step on
score it. The task decides what a pose may be (``Task.goal_from_pose``: box pushing within the
context's x/y ranges on the table, yaw only; reach inside the goal box); the built-in switch of
``box_pushing_goal_switch`` enters through the same ``PandaSim.set_goal``. A refused goal
(NaN/inf, another frame, outside the task's range, after the episode's last step, no episode
running) costs one throttled line and a count (``goals_refused`` in the stats); the episode
keeps the goal in force. With ``await_goal_s > 0`` (lockstep) every episode waits at step 0,
its first command held, until a goal is applied to it (or ``await_goal_s`` passes: one line,
``goal_waits_timed_out``), so a goal published for a later step (goal_switch_node's switch) is in
the sim before the episode moves; the first state is published again every ``resend_after_s``
meanwhile, for a goal publisher that joined late.

Viewers: ``robot_description`` (the URDF of ``trpl_ros.robot.urdf``, latched) once at startup,
``sim/markers`` (goal, box, rod tip) at every episode start and then, during the episode, at most
every ``markers_period_s``.

Every mode: a diverging simulation (NaN/inf or a MuJoCo warning) is reported, the episode ends
with ``diverged = 1`` on task/reward, and the physics is reset to the episode's start (a driver
holds it there). A driver's hold that diverges costs one throttled line and a count (``diverged``)
and is put back at the task's start pose, at rest.
Services: sim/reset (context from the parameter ``reset_context``), sim/pause, sim/step.
~/stats and /diagnostics carry ``state.mode`` and, besides ``steps`` (episode steps), ``hold_steps``
(a driver's physics steps between episodes).
"""

from __future__ import annotations

import gc
import json
import os
import sys
import threading
import time
import traceback

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from trpl_ros.control import PDGravityController
from trpl_ros.control.gains import select_gains
from trpl_ros.nodes import cdr, common, convert, tracking
from trpl_ros.nodes.contract import joint_names
from trpl_ros.nodes.task_codec import OBSERVATION, REWARD, REWARDS, StepReward, TaskObservation
from trpl_ros.robot import WORLD_FRAME
from trpl_ros.robot.kinematics import load_pinocchio_model
from trpl_ros.robot.urdf import panda_urdf
from trpl_ros.sim.simulator import PandaSim
from trpl_ros.sim.tasks import make_task

DEFAULTS = {
    "task": "reach_dense",
    "task_overrides": "{}",     # JSON object passed to make_task(name, **overrides)
    "seed": 0,                  # seeds the sim's context sampling
    "mode": "driver",           # driver | realtime | lockstep (see the module docstring)
    "auto_start": True,         # realtime, lockstep: start episode 0 at startup (else wait for sim/reset);
                                # a driver holds the arm until sim/reset
    "reset_context": [],  # context for the next sim/reset; empty = sample from the task
    "reset_seed": [],  # seed words of the next reset's generator (numpy default_rng(words));
                            # empty = the node's own generator. The planner sets [seed, i] exactly as
                            # RolloutPool.run does for episode i, so contexts and goal switches match.
    "resend_after_s": 0.5,      # lockstep: publish an unanswered state again after this wall time
    "stall_s": 5.0,             # lockstep: end a started episode whose state is unanswered this long (0 = never)
    "await_goal_s": 0.0,        # lockstep: hold each episode at step 0 until a task/goal is applied to it, at
                                # most this long (0 = off). A goal publisher that switches mid-episode
                                # (goal_switch_node) then never races the sim to the switch step.
    "realtime_factor": 1.0,     # driver, realtime: sim seconds per wall second
    "watchdog_s": 0.02,         # driver, realtime: command older than this (sim time) -> safe hold
    "hold_kd": [],              # safe-hold damping [7], N m s/rad; empty = the task's PD damping
                                # (a damping gain is only stable below ~2 inertia / control_dt)
    "markers_period_s": 0.1,    # sim/markers at each episode start, then at most this often (wall s; 0 = off)
    "control": "topics",        # topics: a controller node answers joint_states on joint_commands; composed:
                                # the control law runs in this node's loop (see the module docstring)
    **tracking.DEFAULTS,        # control: composed: controller_node's parameters (gains, kp, kd, ...)
    "rt_priority": 0,           # control: composed, driver/realtime: SCHED_FIFO priority of the control loop
                                # (1..99; needs CAP_SYS_NICE; 0 = normal scheduling)
    "executor": "events",       # or single (twice the CPU per lockstep round trip: docs/nodes.md)
    "log_episodes": True,       # one info line per episode's end (rclpy finds each line's caller with
                                # inspect: ~2 ms; training stacks turn it off)
    "planner_feed": "step",     # lockstep, composed, require_trajectory: "segment" publishes joint_states and
                                # task/observation only where the sim waits for a segment, and the rewards as
                                # one task/rewards per segment (a training stack; other readers miss the rest)
}
PLANNER_FEEDS = ("step", "segment")
MODES = ("driver", "realtime", "lockstep")
CONTROLS = ("topics", "composed")
RAISE_EVERY = 1000        # rt_priority: cycles between two looks for new threads
CYCLE_WINDOW = 120_000    # composed, driver/realtime: cycles kept for the jitter statistics (2 min at 1 kHz)
GIL_SWITCH_S = 1e-4       # composed, driver/realtime: how soon a Python thread hands the GIL to the control loop
COMPOSED_BUDGET_S = 0.02  # lockstep, composed: wall time stepped per callback before others get their turn


class SimNode(Node):
    def __init__(self):
        super().__init__("sim_node")
        self.p = common.params(self, DEFAULTS)
        self.executor_kind = self.p["executor"]
        if self.p["mode"] not in MODES:
            raise ValueError(f"mode: expected one of {list(MODES)}, got {self.p['mode']!r}")
        if self.p["control"] not in CONTROLS:
            raise ValueError(f"control: expected one of {list(CONTROLS)}, got {self.p['control']!r}")
        self.lockstep = self.p["mode"] == "lockstep"
        self.driver = self.p["mode"] == "driver"
        self.composed = self.p["control"] == "composed"
        if self.p["planner_feed"] not in PLANNER_FEEDS:
            raise ValueError(f"planner_feed: expected one of {list(PLANNER_FEEDS)}, got {self.p['planner_feed']!r}")
        self.segment_feed = self.p["planner_feed"] == "segment"
        if self.segment_feed and not (self.composed and self.lockstep and self.p["require_trajectory"]):
            raise ValueError("planner_feed: segment needs control: composed, mode: lockstep and "
                             "require_trajectory: true (the sim must know where a segment ends)")
        self.reward_batch: list[StepReward] = []  # planner_feed segment: rewards not sent yet
        self.fed: tuple[int, int] | None = None   # planner_feed segment: (episode, step) last sent
        self.names = joint_names()
        overrides = json.loads(self.p["task_overrides"])
        self.task = make_task(self.p["task"], **overrides)
        self.sim = PandaSim(self.task, seed=int(self.p["seed"]))
        self.rng = np.random.default_rng(int(self.p["seed"]))
        self.dt_ns = int(self.task.control_dt_ns)
        kd = (np.asarray(self.p["hold_kd"], dtype=float) if self.p["hold_kd"]
              else select_gains(self.task.gains, self.task.control_dt_s)[1])
        self.hold_kd = kd
        self.safe_hold = PDGravityController(load_pinocchio_model(), np.zeros(7), kd)
        self.tracker = tracking.make_tracker(self.p, self.sim.pin_model) if self.composed else None
        self.warn = convert.ThrottledLog(self.get_logger().warning)
        self.info = convert.ThrottledLog(self.get_logger().info)

        self.episode = -1
        self.active = False          # an episode is running (lockstep: states are being answered)
        self.paused = False
        self.held: np.ndarray | None = None  # lockstep: a command that arrived while paused
        self.awaiting_goal = False           # lockstep, await_goal_s > 0: step 0 waits for a task/goal
        self.await_since = 0.0
        self.last_tau = np.zeros(7)
        self.hold_k = 0                            # driver, no episode running: k of the held state's t_k
        self.cmd_tau: np.ndarray | None = None    # driver, realtime: latest command (N m)
        self.cmd_answers_ns = -1                   # driver, realtime: the state time it answers
        self.cmd_episode = -1
        self.stale = False
        self.published_at = 0.0
        self.stepped_at = 0.0                      # lockstep: wall time of the last step (or reset)
        self.episode_context = None
        self.episode_return = 0.0
        self.cmd_order = convert.StampOrder()
        self.refused = common.Refusals()
        self.stats = {"steps": 0, "hold_steps": 0, "resent": 0, "safe_hold_steps": 0, "diverged": 0,
                      "goals_applied": 0, "goals_refused": 0,
                      "stalled": 0, "goal_waits": 0, "goal_waits_timed_out": 0, "stretches": 0}
        self.published_wall = np.zeros(256)   # wall time (monotonic s) state k went out, at k % 256
        self.rt_age_s: list[float] = []       # realtime: wall age of each applied command
        self.rt_missed = 0                    # realtime: ticks whose command answers an older state
        self.rt_late = 0                      # realtime: ticks more than half a period late
        self.rt_last_tick = None
        self.tracked = 0                          # composed: steps inside a segment's [start, end]
        self.tracking_error_max = 0.0             # composed: max |q_des - q| over those steps, rad
        self.cycles = 0                           # composed, driver/realtime: control-loop cycles run
        self.cycle_late_s = np.zeros(CYCLE_WINDOW)  # composed: start of cycle i after its deadline, s, at i % window
        self.cycle_busy_s = np.zeros(CYCLE_WINDOW)  # composed: wall time cycle i took (physics, law, publishing), s
        # Callbacks and the control loop (composed, driver/realtime: a thread of its own) take
        # turns on the sim and the tracker.
        self.lock = threading.RLock()
        self.loop_stop = threading.Event()
        self.loop: threading.Thread | None = None
        self.raised: set[int] = set()             # rt_priority: threads already at SCHED_FIFO 1

        self.pub_clock = common.publisher(self, "clock")
        self.pub_state = common.publisher(self, "joint_states")
        self.state_out = convert.JointStateOut(self.names)
        self.clock_msg = Clock()  # refilled per step, as state_out
        self.pub_obs = common.publisher(self, "task/observation")
        self.pub_rew = common.publisher(self, "task/reward")
        self.pub_rews = common.publisher(self, "task/rewards")
        self.pub_markers = common.publisher(self, "sim/markers")
        self.markers_at = -np.inf
        # The URDF for viewers, latched (transient_local) like robot_state_publisher's.
        self.pub_description = common.publisher(self, "robot_description")
        self.pub_description.publish(String(data=panda_urdf()))
        if self.composed:
            # The commands are this node's own (published for recorders): no subscription to them.
            self.pub_cmd = common.publisher(self, "joint_commands")
            self.cmd_out = convert.JointStateOut(self.names)
            self.diagnostics = tracking.TrackingDiagnostics(self, self.names)
            common.subscription(self, "planner/joint_trajectory", self.on_trajectory, raw=True)
            # A one-shot wake: a zero-period timer kept cancelled and reset to run the loop once
            # more; not a guard condition, which rclpy 7.1.6's EventsExecutor refuses at spin.
            self.wake = self.create_timer(0.0, self._serial(self._run_composed))
            self.wake.cancel()
        else:
            common.subscription(self, "joint_commands", self._serial(self.on_command))
        common.subscription(self, "effort_controller/commands", self._serial(self.on_effort_array))
        common.subscription(self, "task/goal", self._serial(self.on_goal))
        common.service(self, "sim/reset", self._serial(self.on_reset))
        common.service(self, "sim/pause", self._serial(self.on_pause))
        common.service(self, "sim/step", self._serial(self.on_step))
        self.add_on_set_parameters_callback(self._check_params)
        common.stats_service(self, self._serial(self.snapshot), rate_of="steps",
                             health=lambda: "watchdog: safe hold (no fresh joint_commands)" if self.stale else None)

        if self.lockstep:
            period = max(0.05, self.p["resend_after_s"] / 2)
            if self.p["await_goal_s"] > 0:
                period = min(period, max(0.01, self.p["await_goal_s"] / 10))
            self.create_timer(period, self._serial(self._resend))
        elif not self.composed:
            period = self.task.control_dt_s / float(self.p["realtime_factor"])
            self.create_timer(period, self._serial(self._tick))
        if self.driver:
            # Episode 0 is the hold before the first sim/reset: joint states tagged episode:0 from
            # t = 0 (tags are never negative), so the first sim/reset starts episode 1.
            self.episode = 0
            self.sim.place_at_start()
            if self.composed:
                self.tracker.start_episode(0, *self._joint_state())
            self._publish_state()
        elif self.p["auto_start"]:
            self._new_episode(None)
        if self.composed and not self.lockstep:
            # The executor's turn around its wait set costs about a period at 1 kHz on its own, so
            # the torque loop keeps its own clock, as a controller manager's update thread does.
            sys.setswitchinterval(GIL_SWITCH_S)
            # What is alive now (models, modules) lives on: the collector's full passes then skip
            # it instead of pausing the loop for milliseconds.
            gc.freeze()
            self.loop = threading.Thread(target=self._control_loop, name="sim_node control loop", daemon=True)
            self.loop.start()

    def _serial(self, callback):
        """``callback`` under the node's lock (the control loop's thread takes it per cycle)."""
        def locked(*args):
            with self.lock:
                return callback(*args)
        return locked

    def close(self) -> None:
        if self.loop is not None:
            self.loop_stop.set()
            self.loop.join(timeout=5.0)
        if self.cycles:
            late_ms = self.cycle_late_s[:min(self.cycles, CYCLE_WINDOW)] * 1e3
            busy_ms = self.cycle_busy_s[:min(self.cycles, CYCLE_WINDOW)] * 1e3
            self.stats.update(cycle_busy_ms_p50=float(np.percentile(busy_ms, 50)),
                              cycle_busy_ms_p99=float(np.percentile(busy_ms, 99)),
                              cycle_jitter_ms_p50=float(np.percentile(late_ms, 50)),
                              cycle_jitter_ms_p99=float(np.percentile(late_ms, 99)),
                              cycle_jitter_ms_max=float(late_ms.max()), missed_cycles=self.rt_missed,
                              ticks=self.cycles)
        if self.composed:
            self.stats.update(tracked_steps=self.tracked, tracking_error_rad_max=self.tracking_error_max)
        if self.rt_age_s:
            age_ms = np.array(self.rt_age_s) * 1e3
            self.stats.update(command_age_ms_p50=float(np.percentile(age_ms, 50)),
                              command_age_ms_p99=float(np.percentile(age_ms, 99)),
                              missed_cycles=self.rt_missed, late_ticks=self.rt_late, ticks=len(self.rt_age_s))
        print(f"sim_node stats: {json.dumps({**self.stats, 'refused': self.refused})}", flush=True)  # rosout is gone by now

    def snapshot(self) -> dict:
        """Counters and the episode's state (what ``~/stats`` answers)."""
        q, qd = self._joint_state()
        return {**self.stats, "refused": self.refused, "state": {
            "episode": self.episode, "step": self._k(), "active": self.active, "paused": self.paused,
            "held": self.held is not None, "awaiting_goal": self.awaiting_goal, "return": self.episode_return,
            "mode": self.p["mode"], "watchdog": "safe hold" if self.stale else "ok", "missed_cycles": self.rt_missed,
            "q": q.tolist(), "qd": qd.tolist(),
            # (before the first sim/reset the sim has no goal schedule, so no observation)
            "observation": (np.asarray(self.sim.observation()).tolist() if self.sim.goal_schedule is not None
                            else None),
            # realtime: the command in force (what a refused command must leave alone)
            "command": {"answers_ns": self.cmd_answers_ns, "order": self.cmd_order.last,
                        "tau": None if self.cmd_tau is None else np.asarray(self.cmd_tau).tolist()}}}

    # ---- episodes ------------------------------------------------------------------------

    def _check_params(self, params) -> SetParametersResult:
        # reset_context / reset_seed are dynamically typed (an empty list has no type), so any
        # type can arrive here: anything but a number array (seed: integers >= 0) is refused.
        for prm in params:
            if prm.name == "reset_context":
                if prm.type_ not in (Parameter.Type.NOT_SET, Parameter.Type.DOUBLE_ARRAY,
                                     Parameter.Type.INTEGER_ARRAY):
                    return self._refuse_param(f"reset_context: expected a number array, got {prm.type_.name}")
                ctx = np.asarray(prm.value if prm.value is not None else [], dtype=float)
                if ctx.size and not np.all(np.isfinite(ctx)):
                    return self._refuse_param("reset_context: NaN/inf")
            if prm.name == "reset_seed":
                if prm.type_ not in (Parameter.Type.NOT_SET, Parameter.Type.INTEGER_ARRAY):
                    return self._refuse_param(f"reset_seed: expected an integer array, got {prm.type_.name}")
                if any(int(w) < 0 for w in (prm.value or [])):
                    return self._refuse_param("reset_seed: expected integers >= 0")
        return SetParametersResult(successful=True)

    def _refuse_param(self, reason: str) -> SetParametersResult:
        self.refused.add("sim/set_parameters")
        self.warn(f"{reason}; parameter not set")
        return SetParametersResult(successful=False, reason=reason)

    def _new_episode(self, context, rng=None) -> None:
        self.sim.reset(context=context, rng=self.rng if rng is None else rng)  # ValueError on a bad context
        self.episode += 1
        self.episode_context = context
        self.cmd_order.reset()
        self.active = True
        self.held = None
        self.last_tau = np.zeros(7)
        self.episode_return = 0.0
        self.cmd_tau, self.cmd_answers_ns = None, -1
        self.stepped_at = time.monotonic()
        self.awaiting_goal = self.lockstep and self.p["await_goal_s"] > 0
        self.await_since = self.stepped_at
        self.stats["goal_waits"] += int(self.awaiting_goal)
        if self.composed:
            self.tracker.start_episode(self.episode, *self.sim.state())
        self.reward_batch, self.fed = [], (self.episode, 0)
        self._publish_state()
        self._wake()

    def _release_held(self) -> None:
        """Step the command held at the current state once nothing holds it any more."""
        if self.held is not None and not self.paused and not self.awaiting_goal:
            tau, self.held = self.held, None
            self._advance(tau)
        self._wake()

    def on_reset(self, request, response):
        ctx = common.list_param(self, "reset_context")
        was = (self.episode, self.sim.step_index, self.episode_return, self.active)
        try:
            # (_check_params keeps both numeric; a value given at startup was never checked.)
            context = np.asarray(ctx, dtype=float) if ctx else None
            words = [int(w) for w in common.list_param(self, "reset_seed")]
            rng = np.random.default_rng(words) if words else None
            self._new_episode(context, rng)
        except (ValueError, TypeError) as err:
            response.success = False
            response.message = f"sim/reset: rejected reset_context {ctx}: {err}; episode not reset"
            self.refused.add("sim/reset")
            self.warn("sim/reset", response.message)
            return response
        if was[3]:
            self.get_logger().info(f"sim/reset: episode {was[0]} cut at step {was[1]} (return so far "
                                   f"{was[2]:.6g}); episode {self.episode} started")
        response.success = True
        response.message = convert.episode_tag(self.episode)
        return response

    def on_pause(self, request, response):
        self.paused = bool(request.data)
        response.success = True
        response.message = "paused" if self.paused else "running"
        self._release_held()
        return response

    def on_step(self, request, response):
        if not self.paused or not self.active:
            response.success = False
            response.message = "sim/step: only while paused during an episode; nothing done"
            self.refused.add("sim/step")
            return response
        if self.composed:
            if self.lockstep and self.p["require_trajectory"] and not self.tracker.covers(self._k() * self.dt_ns):
                response.success = False
                response.message = "sim/step: no planner/joint_trajectory segment covers the current state yet; nothing done"
                self.refused.add("sim/step")
                return response
            tau = self._composed_torque()
        elif self.lockstep:
            if self.held is None:
                response.success = False
                response.message = "sim/step: no command for the current state yet; nothing done"
                self.refused.add("sim/step")
                return response
            tau, self.held = self.held, None
        else:
            tau = self._realtime_torque()
        k = self.sim.step_index
        self._advance(tau)
        response.success = True
        response.message = f"{convert.episode_tag(self.episode)}/step:{k}"
        return response

    # ---- commands ------------------------------------------------------------------------

    def on_command(self, msg) -> None:
        action = "command ignored"
        try:
            c = convert.read_joint_state(msg, "joint_commands", self.names, fields=("effort",), action=action)
        except convert.Rejected as err:
            self.refused.add("joint_commands")
            self.warn(str(err))
            return
        t_k = self.sim.step_index * self.dt_ns
        if c.episode != self.episode or not (self.active or self.driver):
            # Answers to an earlier episode arrive after a reset: expected, not worth a line each.
            self.refused.add("joint_commands")
            self.warn("joint_commands_episode", f"joint_commands: answer for episode {c.episode} while "
                      f"episode {self.episode} is {'running' if self.active else 'over'}; {action}")
            return
        if self.lockstep:
            if c.stamp_ns == t_k - self.dt_ns and self.sim.step_index > 0:
                return  # a duplicate answer to a resent state that was already stepped
            if c.stamp_ns != t_k:
                self.refused.add("joint_commands")
                self.warn("joint_commands_stamp", f"joint_commands: stamp {c.stamp_ns} ns does not answer "
                          f"the current state at {t_k} ns (episode {self.episode}); {action}")
                return
            if self.paused or self.awaiting_goal:
                self.held = c.effort
                return
            self._advance(c.effort)
        else:
            try:
                self.cmd_order.check(c.episode, c.stamp_ns, "joint_commands", action, allow_equal=True)
            except convert.Rejected as err:
                self.refused.add("joint_commands")
                self.warn(str(err))
                return
            self.cmd_tau, self.cmd_answers_ns = c.effort, c.stamp_ns

    def on_effort_array(self, msg) -> None:
        action = "command ignored"
        try:
            tau = convert.read_effort_array(msg, "effort_controller/commands", self.names, action)
        except convert.Rejected as err:
            self.refused.add("effort_controller/commands")
            self.warn(str(err))
            return
        if self.composed:
            self.refused.add("effort_controller/commands")
            self.warn("effort_composed", "effort_controller/commands: this sim runs the control law itself "
                      "(control: composed) and tracks planner/joint_trajectory; start it with control:=topics "
                      "to command torques; command ignored")
            return
        if self.lockstep:
            self.refused.add("effort_controller/commands")
            self.warn("effort_lockstep", "effort_controller/commands: carries no stamp, so it cannot "
                      "answer a state in lockstep; use joint_commands or mode:=driver (or realtime); "
                      "command ignored")
            return
        self.cmd_tau, self.cmd_answers_ns = tau, self._k() * self.dt_ns

    def on_trajectory(self, msg) -> None:
        """control: composed: a planner's segment, for the tracker in this node's loop (checked
        outside the lock: the control loop waits only for the hand-over)."""
        try:
            seg = cdr.read_trajectory_bytes(msg, "planner/joint_trajectory", self.names)
        except convert.Rejected as err:
            with self.lock:
                self.refused.add("planner/joint_trajectory")
            self.warn(str(err))
            return
        with self.lock:
            if tracking.offer_segment(self, self.tracker, seg):
                self._wake()

    def on_goal(self, msg) -> None:
        action = "goal ignored"
        try:
            pose = convert.read_goal_pose(msg, "task/goal", WORLD_FRAME, action)
            if not self.active:
                raise convert.Rejected(f"task/goal: no episode running (sim/reset starts one); {action}")
            # Step k's observation is out: the earliest step that can show the goal is k + 1.
            at_step = max(self.sim.step_index + 1, -(-pose.stamp_ns // self.dt_ns))
            if at_step >= self.task.horizon:
                raise convert.Rejected(
                    f"task/goal: would hold from step {at_step} (header.stamp {pose.stamp_ns} ns, current step "
                    f"{self.sim.step_index}), but episode {self.episode} ends after step {self.task.horizon - 1}; "
                    f"{action}")
            goal = self.sim.set_goal(pose.position, pose.quaternion, at_step)
        except convert.Rejected as err:
            self._refuse_goal(str(err))
            return
        except ValueError as err:
            self._refuse_goal(f"task/goal: {err} (task {self.task.name}); {action}, episode {self.episode} "
                              "keeps the goal in force")
            return
        self.stats["goals_applied"] += 1
        self.info(f"task/goal: episode {self.episode}: goal {np.round(goal.pos, 6).tolist()} m, "
                  f"(w, x, y, z) {np.round(goal.quat, 6).tolist()} in force from step {at_step}")
        if self.awaiting_goal:
            self.awaiting_goal = False
            self._release_held()

    def _refuse_goal(self, line: str) -> None:
        self.stats["goals_refused"] += 1
        self.refused.add("task/goal")
        self.warn(line)

    # ---- stepping ------------------------------------------------------------------------

    def _k(self) -> int:
        """k of the current state's t_k: the episode's step, or the driver's held state."""
        return self.hold_k if self.driver and not self.active else self.sim.step_index

    def _joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """q [7] rad, qd [7] rad/s of the current state (a driver's hold is not in the episode log)."""
        return self.sim.live_state() if self.driver and not self.active else self.sim.state()

    def _realtime_torque(self) -> np.ndarray:
        t_k = self._k() * self.dt_ns
        age_s = (t_k - self.cmd_answers_ns) * 1e-9
        if self.cmd_tau is None or age_s > self.p["watchdog_s"]:
            if not self.stale:
                self.stale = True
                what = "no command yet" if self.cmd_tau is None else f"last command {age_s * 1e3:.1f} ms old"
                self.get_logger().warning(
                    f"watchdog: {what} (limit {self.p['watchdog_s'] * 1e3:.1f} ms); safe hold: gravity "
                    f"compensation + damping {self.hold_kd.tolist()} N m s/rad until commands resume")
            self.stats["safe_hold_steps"] += 1
            q, qd = self._joint_state()
            return self.safe_hold.torque(q, qd, q, np.zeros(7))
        if self.stale:
            self.stale = False
            self.get_logger().info(f"watchdog: commands resumed (age {age_s * 1e3:.1f} ms); safe hold off")
        return self.cmd_tau

    def _tick(self) -> None:
        if self.paused:
            return
        if not self.active:
            if self.driver:
                self._account_tick()
                self._hold(self._composed_torque() if self.composed else self._realtime_torque())
            else:
                self._new_episode(None)
            return
        self._account_tick()
        self._advance(self._composed_torque() if self.composed else self._realtime_torque())

    def _composed_torque(self) -> np.ndarray:
        """control: composed: the tracker's torque for the current state, published on joint_commands
        (and the diagnostics) as controller_node would answer it."""
        k = self._k()
        t_ns = k * self.dt_ns
        q, qd = self._joint_state()
        tau, q_des, qd_des = self.tracker.command(t_ns, q, qd)
        if self.tracker.span_ns is not None and self.tracker.span_ns[0] <= t_ns <= self.tracker.span_ns[1]:
            self.tracked += 1
            self.tracking_error_max = max(self.tracking_error_max, float(np.max(np.abs(q_des - q))))
        if common.has_readers(self.pub_cmd):  # volatile: with no reader it would reach nobody
            self.pub_cmd.publish(self.cmd_out.fill(t_ns, self.episode, effort=tau))
        if self.p["publish_diagnostics"]:
            self.diagnostics.publish(t_ns, self.episode, q, qd, q_des, qd_des)
        return tau

    def _control_loop(self) -> None:
        """Composed, driver/realtime: one ``_tick`` per period on the wall clock's grid. A cycle
        that starts a whole period or more after its deadline has missed those slots: they are
        counted (``missed_cycles``) and skipped, so the sim falls behind the wall clock instead
        of running cycles back to back."""
        prio = int(self.p["rt_priority"])
        if prio > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
                self._raise_threads()
            except OSError as err:
                self.get_logger().warning(f"rt_priority: SCHED_FIFO {prio} refused ({err}); the control loop "
                                          "runs at normal priority")
                prio = 0
        period = self.task.control_dt_s / float(self.p["realtime_factor"])
        deadline = time.monotonic() + period
        while not self.loop_stop.is_set():
            wait = deadline - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            late = time.monotonic() - deadline
            if late >= period:
                skipped = int(late // period)
                self.rt_missed += skipped
                deadline += skipped * period
                late -= skipped * period
            with self.lock:
                i = self.cycles % CYCLE_WINDOW
                self.cycle_late_s[i] = late
                self.cycles += 1
                started = time.monotonic()
                try:
                    self._tick()
                except Exception:
                    if self.context.ok():
                        # A bug, not bad input: say so and stop the node rather than hold a stale arm.
                        self.get_logger().error(f"control loop failed, node stops:\n{traceback.format_exc()}")
                        self.context.try_shutdown()
                    return  # (else Ctrl-C shut rclpy down under the cycle's publications: close() follows)
                self.cycle_busy_s[i] = time.monotonic() - started
            if prio > 0 and self.cycles % RAISE_EVERY == 0:
                self._raise_threads()
            deadline += period

    def _raise_threads(self) -> None:
        """rt_priority: every other thread of the process to SCHED_FIFO 1, above the normal ones.
        One of them (the executor's, DDS's) preempted by another process while it holds the GIL
        or a writer's mutex stalls the loop for milliseconds on a busy machine. DDS starts
        threads as peers come and go, so the loop calls this again now and then."""
        me = threading.get_native_id()
        for tid in map(int, os.listdir("/proc/self/task")):
            if tid != me and tid not in self.raised:
                try:
                    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(1))
                except OSError:
                    continue  # ended meanwhile
                self.raised.add(tid)

    def _wake(self) -> None:
        if self.composed and self.lockstep:
            self.wake.reset()

    def _run_composed(self) -> None:
        """Lockstep, composed: step while the current state can be answered (a segment covers it,
        or ``require_trajectory`` is off), at most ``COMPOSED_BUDGET_S`` of wall time per call so
        that services, goals and segments get their turn; a segment that comes into force, a
        reset, an unpause or a goal wakes it again."""
        self.wake.cancel()
        until = time.monotonic() + COMPOSED_BUDGET_S
        while self.active and not self.paused and not self.awaiting_goal:
            if self.p["require_trajectory"] and not self.tracker.covers(self.sim.step_index * self.dt_ns):
                if self.segment_feed:
                    self._feed_planner()
                return
            if self._stretch_possible():
                self._advance_stretch()
            else:
                self._advance(self._composed_torque())
            if time.monotonic() > until:
                self.wake.reset()
                return

    def _hold(self, tau: np.ndarray) -> None:
        """Driver, no episode running: one control step of physics with the latest command (or the
        safe hold), then the state at t_{k+1}; nothing scored, no task/observation."""
        if self.sim.hold_step(tau):
            self.stats["diverged"] += 1
            self.warn("hold_diverged", f"sim diverged while holding the arm after episode {self.episode} at "
                      f"t = {self.hold_k * self.dt_ns} ns; arm put back at the task's start pose, at rest")
            self.sim.place_at_start()
        self.stats["hold_steps"] += 1
        self.hold_k += 1
        self.last_tau = np.asarray(tau, dtype=float)
        self._publish_state()

    def _account_tick(self) -> None:
        """Realtime statistics: wall age of the command about to be applied (since the state it
        answers went out), missed cycles (the latest state is unanswered), late timer ticks.
        (Composed: the control loop counts its own cycles.)"""
        if self.composed:
            return
        now = time.monotonic()
        period = self.task.control_dt_s / float(self.p["realtime_factor"])
        if self.rt_last_tick is not None and now - self.rt_last_tick > 1.5 * period:
            self.rt_late += 1
        self.rt_last_tick = now
        k = self._k()
        j = self.cmd_answers_ns // self.dt_ns
        if self.cmd_tau is None or self.cmd_answers_ns < 0:
            return
        if j < k:
            self.rt_missed += 1
        if k - len(self.published_wall) < j <= k:
            self.rt_age_s.append(now - self.published_wall[j % len(self.published_wall)])

    def _advance(self, tau: np.ndarray) -> None:
        k = self.sim.step_index
        self.awaiting_goal = False  # (a sim/step while paused steps past the wait, too)
        out = self.sim.step(tau)
        self.stats["steps"] += 1
        self.stepped_at = time.monotonic()
        self.last_tau = np.asarray(tau, dtype=float)
        self.episode_return += float(out.reward)
        info = out.info
        diverged = bool(info.get("diverged", False))
        done = bool(out.terminated or out.truncated or diverged)
        metrics = info.get("metrics")  # the episode's last step also carries its final errors
        reward = StepReward(
            k, out.reward, bool(out.terminated), bool(out.truncated), bool(info.get("success", False)), diverged,
            None if metrics is None else metrics.final_position_error_m,
            None if metrics is None else metrics.final_rotation_error_rad)
        if self.segment_feed:
            self.reward_batch.append(reward)
        if done:
            if not self.segment_feed:
                self._publish_reward(REWARD.encode(self.episode, reward))
            self._end_episode(k + 1, diverged, info.get("diverged_reason"))
            if self.driver:
                # The hold goes on in the episode's time, so each listener's stamps keep increasing.
                self.hold_k = k + 1
                self._publish_state()
            return
        if self.segment_feed:
            return  # the planner hears of this step where the sim next waits for a segment
        # The next state first: it is what the controller waits for (the lockstep critical path);
        # the reward of step k follows (the planner does not need it before the state).
        self._publish_state()
        self._publish_reward(REWARD.encode(self.episode, reward))

    def _stretch_possible(self) -> bool:
        """planner_feed segment with nothing to publish per step (no Ruckig state, no diagnostics,
        no joint_commands reader): the rest of the segment can run as one stretch."""
        return (self.segment_feed and self.tracker.ruckig is None and not self.p["publish_diagnostics"]
                and not common.has_readers(self.pub_cmd))

    def _advance_stretch(self) -> None:
        """Every remaining step the segment in force covers, as the in-process rollouts run them:
        one ``PandaSim.advance_tracking`` (the tracker's samples and control law) and one
        ``score``; the same floats as ``_advance`` step by step, a fraction of its Python."""
        t = self.tracker
        k0 = self.sim.step_index
        k_end = min(int(self.task.horizon), -(-t.span_ns[1] // self.dt_ns))  # first step not covered
        # sample_many is sample(t_k)'s formula elementwise; k dt_ns / 1e9 in int64 -> float64 is
        # ns_to_s's one correctly rounded division (exact integers below 2^53).
        q_des, qd_des = t.sampler.sample_many(np.arange(k0, k_end, dtype=np.int64) * self.dt_ns / convert.NS_PER_S)
        self.awaiting_goal = False
        diverged = self.sim.advance_tracking(t.controller, q_des, qd_des)
        k1 = self.sim.step_index
        rewards, _ = self.sim.score(k0, k1)
        self.stats["steps"] += k1 - k0
        self.stats["stretches"] += 1
        self.tracked += k1 - k0
        self.stepped_at = time.monotonic()
        self.last_tau = self.sim.applied_torque(k1 - 1)
        truncated = not diverged and k1 >= self.task.horizon
        done = diverged or truncated
        metrics = self.sim.episode_metrics() if done else None
        for j, r in enumerate(rewards):
            self.episode_return += float(r)
            end = done and k0 + j == k1 - 1
            self.reward_batch.append(StepReward(
                k0 + j, float(r), end and diverged, end and truncated, bool(end and metrics.success), end and diverged,
                metrics.final_position_error_m if end else None, metrics.final_rotation_error_rad if end else None))
        if done:
            self._end_episode(k1, diverged)

    def _end_episode(self, steps: int, diverged: bool, reason: str | None = None) -> None:
        """The episode ended after ``steps`` steps: a divergence is counted, reported (with the
        physics' reason where it gave one) and the physics reset to the episode's start; the
        batched rewards go out (planner_feed segment); the episode stops answering."""
        if diverged:
            self.stats["diverged"] += 1
            self.get_logger().error(
                f"sim diverged in episode {self.episode} at step {steps - 1} "
                f"({reason or 'NaN/inf or MuJoCo warning'}); "
                "episode ended with diverged = 1, physics reset to the episode start")
            self.sim.reset(context=self.episode_context, rng=self.rng)
        if self.segment_feed:
            self._send_rewards()
        self.active = False
        if self.p["log_episodes"]:
            self.get_logger().info(
                f"episode {self.episode} over after {steps} steps: return {self.episode_return:.6g}"
                f"{', diverged' if diverged else ''}")

    def _feed_planner(self) -> None:
        """planner_feed segment, waiting at step k for a segment: the rewards since the last feed,
        then the state and observation of t_k (once per step: the loop is woken again by
        services and segments that do not end the wait)."""
        here = (self.episode, self.sim.step_index)
        if self.fed == here:
            return
        self._send_rewards()
        self._publish_state()
        self.fed = here

    def _send_rewards(self) -> None:
        if self.reward_batch:
            self.pub_rews.publish(REWARDS.encode(self.episode, self.reward_batch))
            self.reward_batch = []

    def _publish_reward(self, msg) -> None:
        if common.has_readers(self.pub_rew):
            self.pub_rew.publish(msg)

    def _publish_state(self) -> None:
        """joint_states (and /clock) at the current t_k; during an episode also task/observation
        and the markers (a driver's hold between episodes has no task state to show)."""
        k = self._k()
        t_ns = k * self.dt_ns
        q, qd = self._joint_state()
        self.pub_state.publish(self.state_out.fill(t_ns, self.episode, q, qd, self.last_tau))
        self.published_at = time.monotonic()
        self.published_wall[k % len(self.published_wall)] = self.published_at
        # Observation and clock after the state, so the controller's answer is on its way while
        # they are built (the planner waits for both observation and state of t_k, in any order).
        # Those two, the reward and the markers go out only to matched readers (common.has_readers):
        # the planner-less lockstep pair has none for the observation and the clock.
        if self.active and common.has_readers(self.pub_obs):
            self.pub_obs.publish(OBSERVATION.encode(self.episode, TaskObservation(
                k, np.asarray(self.sim.observation(), dtype=float),
                np.asarray(self.sim.context_observation(), dtype=float))))
        if common.has_readers(self.pub_clock):
            self.clock_msg.clock.sec, self.clock_msg.clock.nanosec = divmod(t_ns, convert.NS_PER_S)
            self.pub_clock.publish(self.clock_msg)
        if self.active:
            self._publish_markers(t_ns, k == 0)

    def _publish_markers(self, t_ns: int, episode_start: bool) -> None:
        period = float(self.p["markers_period_s"])
        now = time.monotonic()
        if (period <= 0 or (not episode_start and now - self.markers_at < period)
                or not common.has_readers(self.pub_markers)):
            return
        self.markers_at = now
        r = self.sim.readings()
        goal = self.sim.goal_schedule.at(self.sim.step_index)
        boxed = r.box_pos is not None
        self.pub_markers.publish(convert.make_scene_markers(
            t_ns, WORLD_FRAME, goal.pos, goal.quat if boxed else None, r.box_pos, r.box_quat, r.rod_tip_pos))

    def _resend(self) -> None:
        if self.awaiting_goal:
            now = time.monotonic()
            if now - self.await_since > self.p["await_goal_s"]:
                self.awaiting_goal = False
                self.stats["goal_waits_timed_out"] += 1
                self.warn("await_goal", f"await_goal_s: no task/goal for episode {self.episode} within "
                          f"{self.p['await_goal_s']:g} s; episode {self.episode} runs with its drawn goal (is "
                          "goal_switch_node running and subscribed to task/observation?)")
                self.stepped_at = now
                self._release_held()
            elif now - self.published_at > self.p["resend_after_s"]:
                self._publish_state()  # a goal publisher that joined late still sees step 0
            return
        stall = float(self.p["stall_s"])
        if (self.active and not self.paused and self.held is None and stall > 0 and self.sim.step_index > 0
                and time.monotonic() - self.stepped_at > stall):
            self.active = False
            self.stats["stalled"] += 1
            self.get_logger().error(
                f"episode {self.episode} stalled: no joint_commands for step {self.sim.step_index} in {stall:g} s "
                "(controller or planner gone?); episode ended unscored, sim/reset starts the next")
            return
        if (self.active and not self.paused and self.held is None
                and time.monotonic() - self.published_at > self.p["resend_after_s"]):
            self.stats["resent"] += 1
            self._publish_state()


def main(args=None) -> int:
    return common.run(SimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
