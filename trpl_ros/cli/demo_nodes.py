"""The demo's evaluation through the nodes: per stack sim_node + controller_node + planner_node
(+ goal_switch_node) in lockstep, their parameters, their processes, and a recorder of every
stack's topics (step 2 of ``trpl_ros.cli.demo``; ``goal_switch_eval`` runs it too).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from trpl_ros.cli.demo_report import Progress

REPO_ROOT = Path(__file__).resolve().parents[2]


def stack_namespaces(stacks: int) -> list[str]:
    """``["/"]`` for one stack, ``["/env0", ..., "/env{n-1}"]`` for several."""
    if stacks < 1:
        raise ValueError(f"stacks: expected >= 1, got {stacks}")
    return ["/"] if stacks == 1 else [f"/env{s}" for s in range(stacks)]


def split_episodes(episodes: int, stacks: int) -> list[int]:
    """Episodes per stack: as even as possible, earlier stacks take the remainder."""
    if episodes < stacks:
        raise ValueError(f"episodes: expected at least one per stack ({stacks}), got {episodes}")
    return [episodes // stacks + (s < episodes % stacks) for s in range(stacks)]


def _node_name(ns: str, node: str) -> str:
    return f"/{node}" if ns == "/" else f"{ns}/{node}"


TOPIC_GOAL_BASE_TASK = {"box_pushing_goal_switch": "box_pushing_dense"}
"""Goal-switching task -> the task its sim runs when the switch arrives over ``task/goal``: the
same reward and contexts without a switch of its own (goal_switch_node plays it)."""


def goal_from_topic_default(task: str) -> bool:
    """``--goal-from-topic`` unless given: on for a skill of a goal-switching task."""
    return task in TOPIC_GOAL_BASE_TASK


def node_parameters(skill_meta: dict, checkpoint: Path, namespaces: list[str], episodes: list[int],
                    eval_seed: int, goal_from_topic: bool = False) -> dict:
    """``ros__parameters`` of every evaluation node, keyed by its full name (``/env0/sim_node``).

    ``goal_from_topic``: the sims run the base task (``TOPIC_GOAL_BASE_TASK``) and one
    goal_switch_node per stack publishes the skill task's switch on ``task/goal``.
    """
    task, overrides = skill_meta["task"], json.dumps(skill_meta["task_overrides"])
    sim_task = task
    if goal_from_topic:
        if task not in TOPIC_GOAL_BASE_TASK:
            raise ValueError(f"--goal-from-topic: the skill's task {task!r} has no goal switch to publish "
                             f"(goal-switching tasks: {sorted(TOPIC_GOAL_BASE_TASK)})")
        sim_task = TOPIC_GOAL_BASE_TASK[task]
    params = {}
    for s, (ns, n) in enumerate(zip(namespaces, episodes)):
        params[_node_name(ns, "sim_node")] = {"ros__parameters": {
            "task": sim_task, "task_overrides": overrides, "mode": "lockstep", "auto_start": False,
            "seed": eval_seed + s,
            # each episode waits at step 0 for goal_switch_node's goal (the switch never races the sim)
            "await_goal_s": 5.0 if goal_from_topic else 0.0}}
        if goal_from_topic:
            params[_node_name(ns, "goal_switch_node")] = {"ros__parameters": {
                "task": task, "task_overrides": overrides}}
        params[_node_name(ns, "controller_node")] = {"ros__parameters": {
            "task": task, "task_overrides": overrides, "gains": "task", "require_trajectory": True,
            "publish_diagnostics": True}}
        params[_node_name(ns, "planner_node")] = {"ros__parameters": {
            "policy_checkpoint": str(checkpoint), "episodes": int(n) + WARMUP_EPISODES, "seed": eval_seed + s,
            "deterministic": True,
            # the controller and the demo's recorder: every segment must reach both
            "min_trajectory_subscribers": 2}}
    return params



def policy_auth_env() -> str:
    """The environment variable that names the policy signing key (``policy_auth.ENV``)."""
    from trpl_ros.nodes import policy_auth

    return policy_auth.ENV


class Children:
    """Node processes of the demo, each logging to ``logs/<label>.log``; all stopped on exit."""

    def __init__(self, log_dir: Path):
        from trpl_ros.nodes import policy_auth

        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        # learner/policy is signed: every child inherits $TRPL_POLICY_KEY_FILE (a configured key,
        # else a random one for this run, in a private temporary folder removed at exit).
        self.key_path, _ = policy_auth.ensure_key_env(export=False)
        self.procs: list[tuple[str, subprocess.Popen, object]] = []

    def start(self, label: str, argv: list[str]) -> subprocess.Popen:
        log = open(self.log_dir / f"{label.replace('/', '_')}.log", "wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env[policy_auth_env()] = str(self.key_path)
        env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=REPO_ROOT,
                                start_new_session=True)
        self.procs.append((label, proc, log))
        return proc

    def log_tail(self, label: str, lines: int = 15) -> str:
        path = self.log_dir / f"{label.replace('/', '_')}.log"
        text = path.read_text(errors="replace").splitlines() if path.exists() else []
        return "\n".join(f"  [{label}] {line}" for line in text[-lines:])

    def dead(self) -> list[tuple[str, int]]:
        """(label, exit code) of children that ended with an error."""
        return [(label, p.returncode) for label, p, _ in self.procs if p.poll() not in (None, 0)]

    def stop_all(self, timeout_s: float = 5.0) -> None:
        import signal

        for _, proc, _ in self.procs:
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout_s
        for _, proc, log in self.procs:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait()
            log.close()


def _node_argv(ns: str, node: str, params_file: Path) -> list[str]:
    return [sys.executable, "-m", f"trpl_ros.nodes.{node}", "--ros-args", "-r", f"__ns:={ns}",
            "--params-file", str(params_file)]



STAGE_TOPICS = (("joint_states", "task/observation", "task/reward", "joint_commands", "controller/desired_state"),
                ("planner/joint_trajectory",))
"""Topics the recorder must hear after each start stage: sim + controller (+ goal_switch_node,
whose ``task/goal`` joins stage 0), then the planner."""
PEER_DISCOVERY_MARGIN_S = 1.5
"""Extra time for the sim's and controller's publishers to match the recorder's subscriptions."""
WARMUP_EPISODES = 2
"""Unscored episodes at the start of every planner (indices 0, 1): the planner's publishers finish
matching the recorder during them (one 0.45 s reach episode was not always enough under load)."""


def _spin_for(node, duration_s: float) -> None:
    import rclpy

    deadline = time.monotonic() + duration_s
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)


class TopicRecorder:
    """An rclpy node that keeps every evaluation message of the given stacks, per sim episode."""

    TOPICS = ("joint_states", "joint_commands", "controller/desired_state", "task/observation", "task/reward",
              "planner/joint_trajectory")

    def __init__(self, namespaces: list[str], goals: bool = False):
        import rclpy

        from trpl_ros.nodes.contract import endpoint, joint_names

        self.node = rclpy.create_node("demo_recorder")
        self.names = joint_names()
        self.data = {ns: {"states": {}, "commands": {}, "desired": {}, "obs": {}, "rewards": {}, "segments": {},
                          "records": [], "goals": []} for ns in namespaces}
        self.rejected = 0
        self.subs = []
        for ns in namespaces:
            for topic in self.TOPICS + (("task/goal",) if goals else ()):
                ep = endpoint(topic)
                qos = ep.qos.profile()
                qos.depth = 100_000  # keep up with a lockstep stack even when this process lags
                name = topic if ns == "/" else f"{ns}/{topic}"
                self.subs.append((topic, self.node.create_subscription(
                    ep.msg_class(), name, lambda msg, ns=ns, topic=topic: self._on(ns, topic, msg), qos)))
        # The planners publish their records on the one learner's topic (/learner/episodes), for
        # every stack; a record names its stack in ``source``.
        ep = endpoint("learner/episodes")
        self.subs.append(("learner/episodes", self.node.create_subscription(
            ep.msg_class(), "/learner/episodes", lambda msg: self._on("", "learner/episodes", msg), ep.qos.profile())))

    def wait_matched(self, topics, children: "Children", timeout_s: float) -> None:
        """Spin until every subscription to ``topics`` (relative names) has a publisher."""
        import rclpy

        deadline = time.monotonic() + timeout_s
        while True:
            missing = [sub.topic_name for topic, sub in self.subs if topic in topics and sub.get_publisher_count() == 0]
            if not missing:
                return
            dead = children.dead()
            if dead:
                raise RuntimeError(f"{dead[0][0]} exited with code {dead[0][1]} at startup:\n{children.log_tail(dead[0][0])}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"no publisher on {missing} after {timeout_s} s; logs in {children.log_dir}")
            rclpy.spin_once(self.node, timeout_sec=0.05)

    def _on(self, ns: str, topic: str, msg) -> None:
        from trpl_ros.nodes import convert
        from trpl_ros.nodes.episode_record import decode_episode
        from trpl_ros.nodes.task_codec import OBSERVATION, REWARD

        d = self.data.get(ns)
        try:
            if topic in ("joint_states", "controller/desired_state"):
                s = convert.read_joint_state(msg, topic, self.names, action="not recorded")
                table = d["states"] if topic == "joint_states" else d["desired"]
                table.setdefault(s.episode, {}).setdefault(s.stamp_ns, (s.position, s.velocity))
            elif topic == "joint_commands":
                c = convert.read_joint_state(msg, topic, self.names, fields=("effort",), action="not recorded")
                d["commands"].setdefault(c.episode, {}).setdefault(c.stamp_ns, c.effort)
            elif topic == "task/observation":
                episode, obs = OBSERVATION.decode(msg, "not recorded")
                d["obs"].setdefault(episode, {}).setdefault(obs.step, (obs.observation, obs.context))
            elif topic == "task/reward":
                episode, reward = REWARD.decode(msg, "not recorded")
                d["rewards"].setdefault(episode, {}).setdefault(reward.step, reward)
            elif topic == "planner/joint_trajectory":
                seg = convert.read_trajectory(msg, topic, self.names)
                d["segments"].setdefault(seg.episode, []).append(seg)
            elif topic == "task/goal":
                from trpl_ros.robot import WORLD_FRAME

                d["goals"].append(convert.read_goal_pose(msg, topic, WORLD_FRAME, "not recorded"))
            else:
                _, meta = decode_episode(bytes(msg.data))
                source = meta.get("source") or "/"
                if source in self.data:
                    self.data[source]["records"].append(meta)
        except (convert.Rejected, ValueError):
            self.rejected += 1

    def records(self, ns: str) -> list[dict]:
        """The scored episode records of stack ``ns`` (warm-up episodes left out), in order."""
        return sorted((r for r in self.data[ns]["records"] if int(r["episode_index"]) >= WARMUP_EPISODES),
                      key=lambda r: int(r["episode_index"]))

    def trace(self, ns: str, episode: int, index: int, control_dt_ns: int, episode_return: float, steps: int):
        """The ``EpisodeTrace`` of sim episode ``episode`` of stack ``ns`` (ValueError if incomplete)."""
        from trpl_ros.cli.recording import assemble_trace

        d = self.data[ns]
        what = f"stack {ns}, episode {index}"

        def by_step(table):
            return {t // control_dt_ns: v for t, v in table.get(episode, {}).items()}

        segments = [(np.asarray(s.times_ns), np.asarray(s.positions), np.asarray(s.velocities))
                    for s in sorted(d["segments"].get(episode, []), key=lambda s: s.start_ns)]
        try:
            return assemble_trace(ns, index, control_dt_ns, by_step(d["states"]), by_step(d["commands"]),
                                  by_step(d["desired"]), d["rewards"].get(episode, {}), d["obs"].get(episode, {}),
                                  segments, episode_return, steps)
        except ValueError as err:
            raise ValueError(f"{what}: {err}") from None


def evaluate_through_nodes(checkpoint: Path, namespaces: list[str], episodes: list[int], eval_seed: int,
                           run_dir: Path, timeout_s: float, log=print, goal_from_topic: bool = False):
    """Run the evaluation stacks, record them, and return (traces per stack, wall time s).

    ``goal_from_topic``: each stack also runs goal_switch_node, which publishes the skill task's
    goal switch on ``task/goal`` while the sim runs the base task (``node_parameters``).
    """
    import rclpy

    from trpl_ros.learning.checkpoint import read_meta

    skill = read_meta(checkpoint)["skill"]
    params = node_parameters(skill, checkpoint, namespaces, episodes, eval_seed, goal_from_topic)
    params_file = run_dir / "eval_nodes.yaml"
    params_file.write_text(yaml.safe_dump(params, sort_keys=False))
    children = Children(run_dir / "logs")
    recorder = TopicRecorder(namespaces, goals=goal_from_topic)
    stages = ((("sim_node", "controller_node") + (("goal_switch_node",) if goal_from_topic else ()),
               STAGE_TOPICS[0] + (("task/goal",) if goal_from_topic else ())),
              (("planner_node",), STAGE_TOPICS[1]))
    t0 = time.perf_counter()
    try:
        # Start order against DDS discovery races: a message published before the publisher has
        # matched its subscriber is lost (volatile QoS). Sims (idle until reset) and controllers
        # first; once the recorder hears them, plus a margin for the publishers' side of the
        # match, the planners, whose first reset starts the episodes. Each planner's first episodes
        # are a warm-up that is not scored: it absorbs the planner's own publishers matching late.
        # With a goal_switch_node each sim waits at step 0 of every episode until its goal is applied.
        for stage, (nodes, topics) in enumerate(stages):
            for ns in namespaces:
                for node in nodes:
                    children.start(_node_name(ns, node).strip("/"), _node_argv(ns, node, params_file))
            recorder.wait_matched(topics, children, timeout_s=60.0)
            if stage == 0:
                _spin_for(recorder.node, PEER_DISCOVERY_MARGIN_S)
        bar = Progress(sum(episodes), f"evaluation through the nodes ({len(namespaces)} stack"
                                      f"{'s' if len(namespaces) > 1 else ''})", unit="episode")
        deadline = time.monotonic() + timeout_s
        while True:
            rclpy.spin_once(recorder.node, timeout_sec=0.05)
            done = sum(min(len(recorder.records(ns)), n) for ns, n in zip(namespaces, episodes))
            bar.update(done, {})
            if done == sum(episodes):
                break
            dead = children.dead()
            if dead:
                label = dead[0][0]
                raise RuntimeError(f"{label} exited with code {dead[0][1]} during the evaluation:\n"
                                   f"{children.log_tail(label)}")
            if time.monotonic() > deadline:
                got = {ns: {k: len(v) for k, v in recorder.data[ns].items()} for ns in namespaces}
                got["publishers"] = {sub.topic_name: sub.get_publisher_count() for _, sub in recorder.subs}
                raise RuntimeError(f"evaluation: {done} of {sum(episodes)} episodes after {timeout_s} s "
                                   f"(recorded {got}, {recorder.rejected} rejected); logs in {run_dir / 'logs'}")
        bar.close()
        wall_s = time.perf_counter() - t0
        control_dt_ns = int(round(skill["control_dt_s"] * 1e9))
        traces: dict[str, list] = {}
        settle = time.monotonic() + 10.0
        while True:  # the last messages of an episode may arrive just after its record
            try:
                traces = {ns: [recorder.trace(ns, int(r["episode_index"]), int(r["episode_index"]), control_dt_ns,
                                              float(r["episode_return"]), int(r["steps"])) for r in recorder.records(ns)]
                          for ns in namespaces}
                break
            except ValueError:
                if time.monotonic() > settle:
                    raise
                rclpy.spin_once(recorder.node, timeout_sec=0.05)
        return traces, wall_s
    finally:
        children.stop_all()
        recorder.node.destroy_node()
