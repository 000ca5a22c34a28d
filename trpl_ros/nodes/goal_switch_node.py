"""goal_switch_node: plays a goal-switching task's mid-episode switch on ``task/goal``.

The sim runs the base task (``box_pushing_dense``: no switch of its own); this node, a process
of its own, moves the goal the way ``box_pushing_goal_switch`` would. Per sim episode it reads
the sim's ``reset_seed`` (and ``reset_context``) through ``<sim_node>/get_parameters``, draws
the episode with ``Task.draw_episode`` of the switching task from ``default_rng(reset_seed)``,
exactly as ``PandaSim.reset`` of that task draws it, and publishes the second goal stamped
t = switch_step * control_dt (step 20 of 100 by default). The episode then equals the built-in
switch's, reward for reward; a replanning planner sees the new goal at its next replanning step.

Lockstep delivery (``hold_until_delivered``, default on): a goal must reach the sim before the
sim's step reaches the switch step, whatever the DDS and scheduling delays. So the node pauses
the sim (``sim/pause``) at startup and after each episode's last reward, lets the next episode's
first state wait at step 0 (the controller's answer is held), publishes the goal, and resumes
the sim once the goal is acknowledged (reliable QoS) or ``deliver_wait_s`` later, whichever comes
first; the sim then still has switch_step - 1 lockstep steps to take it in. If a pause lands
late the goal still holds from the switch step as long as the sim is before it. On the switch step's observation the node
checks that the sim shows the goal; a goal that missed it is logged and counted (``late``).
Realtime sims: ``hold_until_delivered: false`` (pausing would stop the clock).
"""

from __future__ import annotations

import json
import time

import numpy as np
from rcl_interfaces.srv import GetParameters
from rclpy.duration import Duration
from rclpy.node import Node
from std_srvs.srv import SetBool

from trpl_ros.nodes import common, convert
from trpl_ros.sim.robot import WORLD_FRAME
from trpl_ros.sim.tasks import make_task

DEFAULTS = {
    "task": "box_pushing_goal_switch",  # the switching task whose switch this node plays
    "task_overrides": "{}",             # JSON object for make_task (horizon, switch_step, ...)
    "sim_node": "sim_node",             # name of the sim node in this namespace (its parameters, sim/pause)
    "hold_until_delivered": True,       # lockstep: hold each episode at step 0 until its goal is delivered
    "min_goal_subscribers": 1,          # task/goal readers before the first hold (the sim; +1 for a recorder)
    "deliver_wait_s": 0.05,             # resume the sim once the goal is acknowledged or after this long
                                        # (Fast DDS acknowledges lazily, on its heartbeat period; on
                                        # loopback a sample arrives in well under a millisecond)
    "max_hold_s": 10.0,                 # release a hold that no new episode claimed after this long
                                        # (the idle sim after the last episode; a lost first state)
    "executor": "single",
}

_GOAL = slice(21, 24)   # goal position in a box-pushing observation (docs/tasks.md)
_GOAL_Q = slice(24, 28)


class GoalSwitchNode(Node):
    def __init__(self):
        super().__init__("goal_switch_node")
        self.p = common.params(self, DEFAULTS)
        self.executor_kind = self.p["executor"]
        self.task = make_task(self.p["task"], **json.loads(self.p["task_overrides"]))
        if not getattr(self.task, "goal_switch", False):
            raise ValueError(f"task: expected a goal-switching task (box_pushing_goal_switch), got "
                             f"{self.p['task']!r}, which has no switch to play")
        self.switch_step = int(self.task.switch_step)
        self.dt_ns = int(self.task.control_dt_ns)
        self.hold = bool(self.p["hold_until_delivered"])
        self.warn = convert.ThrottledLog(self.get_logger().warning)
        self.pub_goal = common.publisher(self, "task/goal")
        self.sub_obs = common.subscription(self, "task/observation", self.on_obs)
        common.subscription(self, "task/reward", self.on_reward)
        self.cli_pause = common.client(self, "sim/pause")
        self.cli_params = self.create_client(GetParameters, f"{self.p['sim_node']}/get_parameters")
        self.episode = -1            # the sim episode whose goal is handled
        self.sent: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # {sim episode: goal published}, latest only
        self.paused = False          # we asked the sim to pause and have not resumed it
        self.paused_at = 0.0
        self.pending = False         # a goal is being drawn (get_parameters in flight)
        self.waiting_ack_since: float | None = None
        self.ready_at: float | None = None
        self.startup_hold = False    # the hold before the first episode was placed
        self.stats = {"goals_published": 0, "on_time": 0, "late": 0, "no_seed": 0, "held_episodes": 0,
                      "acked": 0}
        self.create_timer(0.005, self._poll)

    def close(self) -> None:
        print(f"goal_switch_node stats: {json.dumps(self.stats)}", flush=True)

    # ---- holding the sim -----------------------------------------------------------------

    def _ready(self) -> bool:
        """Services up and both topics matched, plus a margin for the sim's publisher side of the
        observation match: a hold whose first state this node never sees would last max_hold_s."""
        if self.ready_at is None:
            if (self.cli_pause.service_is_ready() and self.cli_params.service_is_ready()
                    and self.pub_goal.get_subscription_count() >= int(self.p["min_goal_subscribers"])
                    and self.sub_obs.get_publisher_count() > 0):
                self.ready_at = time.monotonic() + 1.0
            return False
        return time.monotonic() >= self.ready_at

    def _pause(self, on: bool) -> None:
        if self.hold and self.paused != on:
            self.paused, self.paused_at = on, time.monotonic()
            self.cli_pause.call_async(SetBool.Request(data=on))

    def _poll(self) -> None:
        if not self._ready():
            return
        if not self.startup_hold:
            self.startup_hold = True
            self._pause(True)  # before the first episode: its first state waits at step 0
        if (self.paused and not self.pending and self.waiting_ack_since is None
                and time.monotonic() - self.paused_at > self.p["max_hold_s"]):
            self._pause(False)  # nobody started an episode: do not keep the sim paused for good
        if self.waiting_ack_since is not None:
            acked = self.pub_goal.wait_for_all_acked(Duration(seconds=0))
            if acked or time.monotonic() - self.waiting_ack_since > self.p["deliver_wait_s"]:
                self.stats["acked"] += int(acked)
                self.waiting_ack_since = None
                self._pause(False)

    # ---- episodes ------------------------------------------------------------------------

    def on_obs(self, msg) -> None:
        try:
            episode, k, data = convert.read_tagged_array(msg, "task/observation", "observation ignored", min_size=2)
            obs = data[2:2 + int(data[1])]
            if obs.size < _GOAL_Q.stop:
                raise convert.Rejected(f"task/observation: expected a box-pushing observation (>= {_GOAL_Q.stop} "
                                       f"values), got {obs.size}; observation ignored")
        except convert.Rejected as err:
            self.warn(str(err))
            return
        if episode > self.episode:
            self.episode = episode
            if k >= self.switch_step:
                self.warn("joined_late", f"task/observation: episode {episode} first seen at step {k}, after the "
                          f"switch step {self.switch_step}; no goal for it")
                return
            self._pause(True)  # (no-op when the hold after the last episode landed first)
            self.stats["held_episodes"] += int(self.hold)
            self.pending = True
            request = GetParameters.Request(names=["reset_seed", "reset_context"])
            self.cli_params.call_async(request).add_done_callback(
                lambda future, episode=episode, first=(obs[_GOAL].copy(), obs[_GOAL_Q].copy()):
                self._publish(episode, first, future))
        elif episode == self.episode and k == self.switch_step and episode in self.sent:
            pos, quat = self.sent[episode]
            if np.array_equal(obs[_GOAL], pos) and np.array_equal(obs[_GOAL_Q], quat):
                self.stats["on_time"] += 1
            else:
                self.stats["late"] += 1
                self.get_logger().error(f"episode {episode}: the sim shows goal {obs[_GOAL].tolist()} at step {k}, "
                                        f"not the one published for it ({pos.tolist()}); the switch was late")

    def _publish(self, episode: int, first: tuple[np.ndarray, np.ndarray], future) -> None:
        self.pending = False
        values = future.result().values
        words = list(values[0].integer_array_value) if values else []
        context = list(values[1].double_array_value) if len(values) > 1 else []
        if not words:
            # The sim drew from its own generator: its random numbers cannot be replayed here.
            self.stats["no_seed"] += 1
            self.warn("no_seed", f"{self.p['sim_node']}: reset_seed is empty (the sim drew episode {episode} from "
                      "its own generator); goal drawn from a generator seeded by the episode number")
            words = [int(episode)]
        _, schedule = self.task.draw_episode(np.random.default_rng([int(w) for w in words]), context or None)
        if not (np.allclose(schedule.goals[0].pos, first[0], rtol=0, atol=1e-12)
                and np.allclose(schedule.goals[0].quat, first[1], rtol=0, atol=1e-12)):
            self.warn("context", f"episode {episode}: the sim's first goal {first[0].tolist()} is not the one "
                      f"reset_seed {words} draws for {self.task.name} ({schedule.goals[0].pos.tolist()}); is the sim "
                      "running another task's contexts?")
        goal = schedule.at(self.switch_step)
        self.pub_goal.publish(convert.make_goal_pose(goal.pos, goal.quat, WORLD_FRAME, self.switch_step * self.dt_ns))
        self.sent = {episode: (goal.pos.copy(), goal.quat.copy())}
        self.stats["goals_published"] += 1
        self.waiting_ack_since = time.monotonic()

    def on_reward(self, msg) -> None:
        try:
            episode, _, data = convert.read_tagged_array(msg, "task/reward", "reward ignored", min_size=6)
        except convert.Rejected as err:
            self.warn(str(err))
            return
        if episode == self.episode and (any(data[2:4]) or data[5]) and self.waiting_ack_since is None:
            self._pause(True)  # the next episode's first state waits for its goal


def main(args=None) -> int:
    return common.run(GoalSwitchNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
