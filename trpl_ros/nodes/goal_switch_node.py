"""goal_switch_node: plays a goal-switching task's mid-episode switch on ``task/goal``.

The sim runs the base task (``box_pushing_dense``: no switch of its own); this node, a process
of its own, moves the goal the way ``box_pushing_goal_switch`` would. Per sim episode it reads
the sim's ``reset_seed`` (and ``reset_context``) through ``<sim_node>/get_parameters``, draws
the episode with ``Task.draw_episode`` of the switching task from ``default_rng(reset_seed)``,
exactly as ``PandaSim.reset`` of that task draws it, and publishes the second goal stamped
t = switch_step * control_dt (step 20 of 100 by default). The episode then equals the built-in
switch's, reward for reward; a replanning planner sees the new goal at its next replanning step.

Lockstep delivery: the sim runs with ``await_goal_s > 0`` (the evaluation and the demo set it),
so each episode waits at step 0 until this node's goal is applied to it; the goal is in force
from the switch step whatever the DDS and scheduling delays, and nothing races. (An earlier
version paused the sim over ``sim/pause`` and resumed it 50 ms after publishing, hoping the goal
had arrived; a loaded machine lost that race now and then: one warm-up episode in one suite run.) On the switch
step's observation the node checks that the sim shows the goal; a goal that missed it is logged
and counted (``late``). Realtime sims: leave ``await_goal_s`` at 0 (a wait would stop the
clock); the goal then only has the steps before the switch to arrive.
"""

from __future__ import annotations

import json
import numpy as np
from rcl_interfaces.srv import GetParameters
from rclpy.node import Node

from trpl_ros.nodes import common, convert
from trpl_ros.nodes.task_codec import OBSERVATION
from trpl_ros.robot import WORLD_FRAME
from trpl_ros.sim.tasks import make_task

DEFAULTS = {
    "task": "box_pushing_goal_switch",  # the switching task whose switch this node plays
    "task_overrides": "{}",             # JSON object for make_task (horizon, switch_step, ...)
    "sim_node": "sim_node",             # name of the sim node in this namespace (its reset_seed parameter)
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
        self.warn = convert.ThrottledLog(self.get_logger().warning)
        self.pub_goal = common.publisher(self, "task/goal")
        # Every observation, also when this process lags: the switch step's one is checked (on_time /
        # late), and the contract's depth 10 lost it under load (one warm-up episode in a CI run).
        self.sub_obs = common.subscription(self, "task/observation", self.on_obs, depth=1000)
        self.cli_params = self.create_client(GetParameters, f"{self.p['sim_node']}/get_parameters")
        self.episode = -1            # the sim episode whose goal is handled
        self.sent: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # {sim episode: goal published}, latest only
        self.stats = {"goals_published": 0, "on_time": 0, "late": 0, "no_seed": 0}
        self.refused = common.Refusals()
        common.stats_service(self, self.snapshot)

    def close(self) -> None:
        print(f"goal_switch_node stats: {json.dumps({**self.stats, 'refused': self.refused})}", flush=True)

    def snapshot(self) -> dict:
        return {**self.stats, "refused": self.refused, "state": {
            "episode": self.episode, "sent": sorted(self.sent)}}

    # ---- episodes ------------------------------------------------------------------------

    def on_obs(self, msg) -> None:
        try:
            episode, observation = OBSERVATION.decode(msg, "observation ignored")
            k, obs = observation.step, observation.observation
            if obs.size < _GOAL_Q.stop:
                raise convert.Rejected(f"task/observation: expected a box-pushing observation (>= {_GOAL_Q.stop} "
                                       f"values), got {obs.size}; observation ignored")
        except convert.Rejected as err:
            self.refused.add("task/observation")
            self.warn(str(err))
            return
        if episode > self.episode:
            self.episode = episode
            if k >= self.switch_step:
                self.warn("joined_late", f"task/observation: episode {episode} first seen at step {k}, after the "
                          f"switch step {self.switch_step}; no goal for it")
                return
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

def main(args=None) -> int:
    return common.run(GoalSwitchNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
