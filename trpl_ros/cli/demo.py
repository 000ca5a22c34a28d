"""``demo``: train an MP3-BB skill, then run it through the ROS 2 node suite and show the result.

    python -m trpl_ros.cli.demo [--task reach] [--episodes 20] [--stacks 1] [--iterations N]
                                [--out DIR] [--train-via learner|inprocess] [--checkpoint PATH]
                                [--[no-]goal-from-topic] [--no-video] [--set KEY=VALUE ...]

1. Training: ``learner_node`` (separate process) trains the demo config's experiment with local
   rollouts and publishes ``learner/metrics`` after every update; the demo draws a progress bar
   from those messages. ``--train-via inprocess`` trains with ``MP3Trainer`` in this process
   instead; ``--checkpoint`` skips training.
2. Evaluation: per stack (``/`` for one, ``/env0``, ``/env1``, ... for several) sim_node +
   controller_node + planner_node run in lockstep, the planner in deterministic mode with the
   trained checkpoint. The demo records every stack's topics while the episodes run. For a
   goal-switching skill (``box_pushing_goal_switch``) the switch is a topic-level event by default
   (``--goal-from-topic``): the sims run ``box_pushing_dense`` and goal_switch_node, a separate
   process per stack, publishes the built-in switch's goal on ``task/goal`` for step 20.
3. Artifacts in the run folder (default ``runs/demo-<timestamp>/``): the checkpoint, the learning
   curve, desired vs executed joints of one episode (replanning instants and goal switch marked),
   the rod-tip path in 3-D with the goal, for box pushing a top view per shown episode, an
   optional MuJoCo GIF, the episodes as a rosbag2 MCAP bag, ``summary.json`` and ``report.md``.

ROS processes run inside the loopback-only sandbox: started outside it, the demo re-executes
itself through ``scripts/ros_sandbox.sh``. Demo configs: ``config/demo/<task>.yaml``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

REPO_ROOT = Path(__file__).resolve().parents[2]
DEMO_CONFIG_DIR = REPO_ROOT / "config" / "demo"
TASKS = ("reach", "box_pushing_dense", "box_pushing_sparse", "box_pushing_goal_switch")


@dataclass
class DemoConfig:
    """One ``config/demo/*.yaml``: what to train, for how long, and how to evaluate."""

    experiment: str
    """Experiment YAML (``config/experiments/*.yaml``), relative to the repository root."""
    iterations: int
    """Training iterations (``trainer.iterations``)."""
    overrides: list = field(default_factory=list)
    """Extra ``key=value`` overrides of the experiment."""
    episodes: int = 20
    """Evaluation episodes through the nodes (all stacks together)."""
    eval_seed: int = 1000
    """Stack s runs episode i with reset seed [eval_seed + s, i]: contexts neither training nor
    the trainer's evaluation saw."""
    checkpoint: str = "best"
    """Which checkpoint to evaluate: best (highest evaluation success, then return) or latest."""
    train_timeout_s: float = 1800.0
    eval_timeout_s: float = 600.0


def load_demo_config(path: str | Path) -> DemoConfig:
    """A ``DemoConfig`` from YAML; ValueError naming unknown or missing keys."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"config: no such file {path} (demo configs: {sorted(p.stem for p in DEMO_CONFIG_DIR.glob('*.yaml'))})")
    data = yaml.safe_load(path.read_text()) or {}
    known = set(DemoConfig.__dataclass_fields__)
    if set(data) - known:
        raise ValueError(f"{path}: unknown keys {sorted(set(data) - known)} (known: {sorted(known)})")
    try:
        cfg = DemoConfig(**data)
    except TypeError as err:
        raise ValueError(f"{path}: {err}") from None
    if cfg.checkpoint not in ("best", "latest"):
        raise ValueError(f"{path}: checkpoint: expected 'best' or 'latest', got {cfg.checkpoint!r}")
    return cfg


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


# ----------------------------------------------------------------------------------- processes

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


# ----------------------------------------------------------------------------------- progress

class Progress:
    """A tqdm bar over training iterations on a terminal; a line every 10 % otherwise."""

    def __init__(self, total: int, desc: str, unit: str = "iteration"):
        self.total, self.desc, self.unit, self.last_eval = int(total), desc, unit, "-"
        self.tty = sys.stderr.isatty()
        self.bar = None
        self.t0 = time.perf_counter()
        self.shown = -1
        if self.tty:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, desc=desc, unit=unit[:3], dynamic_ncols=True)

    def update(self, iteration: int, metrics: dict) -> None:
        if metrics.get("eval/success_rate") is not None:
            self.last_eval = f"{metrics['eval/success_rate']:.0%}"
        train = metrics.get("charts/success_rate")
        post = {"eval_success": self.last_eval, "train_success": "-" if train is None else f"{train:.0%}"}
        if self.bar is not None:
            if self.unit == "iteration":
                self.bar.set_postfix(post, refresh=False)
            self.bar.update(iteration - self.bar.n)
            return
        step = max(1, self.total // 10)
        if iteration // step > self.shown or iteration == self.total:
            self.shown = iteration // step
            extra = (f", eval success {post['eval_success']}, train success {post['train_success']}"
                     if self.unit == "iteration" else "")
            print(f"{self.desc}: {self.unit} {iteration}/{self.total}{extra}, {time.perf_counter() - self.t0:.0f} s",
                  file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# ----------------------------------------------------------------------------------- training

def experiment_overrides(demo: DemoConfig, iterations: int | None, out_dir: Path, extra: list[str]) -> list[str]:
    """The ``key=value`` overrides the demo applies to its experiment."""
    return [*demo.overrides, f"trainer.iterations={iterations or demo.iterations}", f"trainer.out_dir={out_dir}",
            "trainer.progress_bar=false", "trainer.tensorboard=false", *extra]


def train_in_process(experiment: Path, overrides: list[str]) -> tuple[Path, list[dict]]:
    """Train with ``MP3Trainer`` here; returns (run folder, metric rows)."""
    from trpl_ros.sim.mp3_wiring import build_trainer
    from trpl_ros.learning.config import to_dict
    from trpl_ros.learning.mp3_config import load_mp3_config

    cfg = load_mp3_config(experiment, overrides)
    rows: list[dict] = []
    bar = Progress(cfg.trainer.iterations, "training (in-process)")

    class Collect:
        def on_train_start(self, trainer):
            pass

        def on_iteration_end(self, trainer, metrics):
            rows.append({"iteration": trainer.iteration, **metrics})
            bar.update(trainer.iteration, metrics)

        def on_train_end(self, trainer):
            bar.close()

    trainer = build_trainer(cfg, callbacks=[Collect()])
    trainer.out_dir.mkdir(parents=True, exist_ok=True)
    (trainer.out_dir / "config.yaml").write_text(yaml.safe_dump(to_dict(trainer.cfg), sort_keys=False))
    try:
        trainer.train()
    finally:
        trainer.close()
    return trainer.out_dir, rows


def read_progress_csv(path: Path) -> list[dict]:
    """Metric rows of a trainer's ``progress.csv`` (empty cells left out)."""
    import csv

    rows = []
    with open(path, newline="") as f:
        for raw in csv.DictReader(f):
            row = {k: float(v) for k, v in raw.items() if v not in ("", None)}
            row["iteration"] = int(row["iteration"])
            rows.append(row)
    return rows


def train_with_learner(experiment: Path, overrides: list[str], run_dir: Path, timeout_s: float,
                       rollouts: str = "local", namespaces: list[str] = ("/",), seed: int = 0) -> tuple[Path, list[dict]]:
    """Train through ``learner_node`` (a separate process); returns (run folder, metric rows).

    ``rollouts="local"``: the learner's in-process rollouts. ``"topic"``: one sim + controller +
    planner stack per namespace feeds the learner its episodes over ``/learner/episodes`` (stack
    s draws contexts with seed ``seed + s``).
    """
    import rclpy
    from std_msgs.msg import String

    from trpl_ros.learning.mp3_config import load_mp3_config
    from trpl_ros.nodes.contract import endpoint

    cfg = load_mp3_config(experiment, overrides)
    train_dir = Path(cfg.trainer.out_dir)
    params = {"/learner_node": {"ros__parameters": {
        "config": str(experiment), "overrides": list(overrides), "rollouts": rollouts, "out_dir": str(train_dir),
        "on_done": "exit"}}}
    if rollouts == "topic":
        task, task_overrides = cfg.task.name, json.dumps(cfg.task.overrides)
        for s, ns in enumerate(namespaces):
            params[_node_name(ns, "sim_node")] = {"ros__parameters": {
                "task": task, "task_overrides": task_overrides, "mode": "lockstep", "auto_start": False, "seed": seed + s}}
            params[_node_name(ns, "controller_node")] = {"ros__parameters": {
                "task": task, "task_overrides": task_overrides, "gains": "task", "require_trajectory": True,
                "publish_diagnostics": False}}
            params[_node_name(ns, "planner_node")] = {"ros__parameters": {
                "policy_checkpoint": "", "episodes": 0, "seed": seed + s, "deterministic": False}}
    params_file = run_dir / "train_nodes.yaml"
    params_file.write_text(yaml.safe_dump(params, sort_keys=False))
    children = Children(run_dir / "logs")
    node = rclpy.create_node("demo_training_monitor")
    ep = endpoint("learner/metrics")
    latest: dict = {}
    node.create_subscription(String, "/learner/metrics", lambda msg: latest.update(json.loads(msg.data)),
                             ep.qos.profile())
    bar = Progress(cfg.trainer.iterations, f"training ({'learner_node, ' + rollouts + ' rollouts'}"
                   f"{', ' + str(len(namespaces)) + ' stacks' if rollouts == 'topic' else ''})")
    try:
        learner = children.start("learner_node", _node_argv("/", "learner_node", params_file))
        if rollouts == "topic":
            for ns in namespaces:
                for name in ("sim_node", "controller_node", "planner_node"):
                    children.start(_node_name(ns, name).strip("/"), _node_argv(ns, name, params_file))
        deadline = time.monotonic() + timeout_s
        while learner.poll() is None:
            rclpy.spin_once(node, timeout_sec=0.1)
            if latest.get("iteration") is not None:
                bar.update(int(latest["iteration"]), latest)
            dead = [d for d in children.dead() if d[0] != "learner_node"]
            if dead:
                raise RuntimeError(f"{dead[0][0]} exited with code {dead[0][1]} during training:\n"
                                   f"{children.log_tail(dead[0][0])}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"training: not done after {timeout_s} s; logs in {children.log_dir}")
        if learner.returncode != 0:
            raise RuntimeError(f"learner_node exited with code {learner.returncode}:\n{children.log_tail('learner_node')}")
        bar.update(cfg.trainer.iterations, latest)
    finally:
        bar.close()
        children.stop_all()
        node.destroy_node()
    return train_dir, read_progress_csv(train_dir / "progress.csv")


# ----------------------------------------------------------------------------------- recording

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


# ----------------------------------------------------------------------------------- artifacts

SHOWN_EPISODES = 4
"""Box pushing: top views of the first this many evaluation episodes."""


def write_artifacts(run_dir: Path, checkpoint: Path, traces: dict, rows: list[dict], eval_seed: int,
                    namespaces: list[str], video: bool, notes: list[str], goal_from_topic: bool = False) -> dict:
    """Figures, bag, video, per-episode table; returns the summary figures."""
    from trpl_ros.cli import artifacts as art
    from trpl_ros.cli.recording import write_bag
    from trpl_ros.learning.checkpoint import read_meta
    from trpl_ros.robot.kinematics import load_pinocchio_model
    from trpl_ros.sim.tasks import make_task

    skill = read_meta(checkpoint)["skill"]
    task = make_task(skill["task"], **skill["task_overrides"])
    boxed = task.name.startswith("box_pushing")
    pin_model = load_pinocchio_model()
    figures, flat, tips, goals, finals, boxes = [], [], [], [], [], []
    mismatch = 0.0
    for s, ns in enumerate(namespaces):
        for trace in traces[ns]:
            # The skill's task: for a goal switch over task/goal this replays the built-in switch,
            # so a difference here would show a published goal other than the built-in one.
            replay = art.replay_final_state(task, trace, eval_seed + s)
            check = art.goal_switch_check(task, trace, eval_seed + s)
            mismatch = max(mismatch, abs(replay["episode_return"] - trace.episode_return)
                           / max(1.0, abs(trace.episode_return)), replay["max_abs_q_diff_rad"])
            q_all = np.vstack([trace.q, replay["final_q"][None]])
            tips.append(art.rod_tip_path(pin_model, q_all))
            goals.append(art.goal_positions(task.name, trace.observations))
            boxes.append(np.vstack([art.box_poses(trace.observations), replay["final_box_pose"][None]])
                         if boxed else None)
            finals.append(q_all)
            flat.append(trace)
            figures.append({"stack": ns, "episode": trace.index, "success": trace.success, "diverged": trace.diverged,
                            "episode_return": trace.episode_return, "energy": art.policy_energy(pin_model, trace),
                            "final_position_error_m": replay["final_position_error_m"],
                            "final_rotation_error_rad": replay["final_rotation_error_rad"], "steps": trace.steps,
                            "goal_switch_steps": check["switch_steps"], "goals_as_drawn": check["goals_as_drawn"]})
    k = skill.get("replan_every")
    method = "MP3-BB" if k is None else f"MP3 (replanning every {k} steps)"
    summary = {"method": method, "task": task.name, **art.summarize(figures), "stacks": len(namespaces)}
    switching = bool(getattr(task, "goal_switch", False))
    if switching:
        on_time = sum(f["goals_as_drawn"] for f in figures)
        summary["goal_switch"] = (f"task/goal from goal_switch_node (a separate process), for step {task.switch_step}"
                                  if goal_from_topic else f"built into the sim's task (step {task.switch_step})")
        summary["episodes_with_the_drawn_switch"] = f"{on_time}/{len(figures)}"
        notes.append(f"Goal switch: {summary['goal_switch']}; the sim ran "
                     f"{TOPIC_GOAL_BASE_TASK[task.name] if goal_from_topic else task.name}. In {on_time} of "
                     f"{len(figures)} episodes the observed goals (old until step {task.switch_step - 1}, new from "
                     f"step {task.switch_step}) are exactly those {task.name} draws in-process for the same reset "
                     "seed, so the episodes are comparable with the built-in switch.")
    notes.append(f"Final errors come from replaying each episode's recorded joint_commands in an in-process "
                 f"PandaSim reset like the sim node (no topic carries the state after the last step); "
                 f"largest replay-vs-node difference (return, relative; joint positions, rad): {mismatch:.2g}"
                 f"{f' (the replay runs {task.name} with its built-in switch)' if switching and goal_from_topic else ''}.")
    summary["replay_max_difference"] = mismatch
    files = {"checkpoint": checkpoint.name}
    first, dt_s = flat[0], task.control_dt_s

    def title_of(i):
        tr = flat[i]
        return (f"{task.name}: episode {tr.index} of stack {tr.source} ({'success' if tr.success else 'failure'}, "
                f"final error {figures[i]['final_position_error_m'] * 100:.1f} cm)")

    times_s = np.arange(first.steps + 1) * dt_s
    starts_s = np.array(art.replan_steps(first)) * dt_s
    art.plot_joints(times_s, first.q_des, finals[0], run_dir / "joints.png", replan_times_s=starts_s,
                    switch_times_s=np.array(figures[0]["goal_switch_steps"]) * dt_s, title=title_of(0))
    files["desired vs executed joints"] = "joints.png"
    art.plot_rod_tip_path(tips[0], goals[0], run_dir / "rod_tip_path.png",
                          box=art.box_positions(task.name, first.observations), title=title_of(0))
    files["rod-tip path with the goal"] = "rod_tip_path.png"
    if boxed:
        for i, tr in enumerate(flat[:SHOWN_EPISODES]):
            stack = "" if tr.source == "/" else tr.source.strip("/") + "_"
            name = f"top_view_{stack}ep{tr.index}.png"
            art.plot_top_view(boxes[i], tips[i], art.goal_segments(task.name, tr.observations), run_dir / name,
                              replan=art.replan_steps(tr), title=title_of(i))
            files[f"top view, episode {tr.index}{f' of {tr.source}' if stack else ''}"] = name
    if rows:
        art.plot_learning_curve(rows, run_dir / "learning_curve.png", title=f"{method} on {task.name}")
        files["learning curve"] = "learning_curve.png"
        (run_dir / "learning_curve.json").write_text(json.dumps(rows))
    bag = write_bag(run_dir / "episodes_bag", flat, sim_episodes=[t.index for t in flat], rod_tips=tips, goals=goals,
                    goal_quats=[t.observations[:, art.GOAL_QUAT_SLICE] for t in flat] if boxed else None,
                    boxes=boxes if boxed else None)
    files["evaluation episodes (rosbag2, MCAP)"] = str(bag.relative_to(run_dir))
    if video:
        # In a child process: the GL backend must be chosen before MuJoCo is imported, and a GL
        # failure must not take the demo down.
        frames = run_dir / "episode_frames.npz"
        np.savez(frames, q=finals[0], goal=goals[0], **({} if not boxed else {
            "box_pose": boxes[0], "goal_quat": first.observations[:, art.GOAL_QUAT_SLICE]}))
        done = subprocess.run([sys.executable, "-m", "trpl_ros.cli.artifacts", "video", str(frames), task.name,
                               json.dumps(skill["task_overrides"]), str(run_dir / "episode.gif")],
                              env=_gl_env(), capture_output=True, text=True, timeout=300)
        frames.unlink()
        lines = (done.stdout.strip() or done.stderr.strip() or f"exit code {done.returncode}").splitlines()
        gif, why = (run_dir / "episode.gif", "") if done.returncode == 0 else (None, lines[-1])
        if gif is None:
            notes.append(f"Video skipped ({why}).")
        else:
            files["episode video (MuJoCo offscreen)"] = gif.name
    (run_dir / "episodes.json").write_text(json.dumps(figures, indent=1))
    files["per-episode figures"] = "episodes.json"
    summary["_files"] = files
    return summary


def finish_report(run_dir: Path, summary: dict, notes: list[str]) -> Path:
    """``summary.json`` and ``report.md`` of the run."""
    from trpl_ros.cli import artifacts as art

    files = summary.pop("_files")
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    files = {**files, "summary (JSON)": "summary.json", "node logs": "logs/"}
    shown = {k: v for k, v in summary.items() if k != "run_folder"}
    return art.write_report(run_dir / "report.md", shown, files, notes)


def print_summary(summary: dict, namespaces: list[str]) -> None:
    """The demo's closing lines."""
    n = summary["episodes"]
    ok = round(summary["success_rate"] * n)
    stacks = f"{len(namespaces)} stack{'s' if len(namespaces) > 1 else ''}"
    lines = [
        f"trpl_ros demo: {summary['method']} on {summary['task']}, {n} evaluation episodes through sim_node + controller_node + "
        f"planner_node{' + goal_switch_node' if summary.get('goal_switch', '').startswith('task/goal') else ''} "
        f"(lockstep, {stacks})",
        f"  success rate      {summary['success_rate']:.2f} ({ok}/{n})",
        f"  mean final error  {summary['mean_final_error_m'] * 1e3:.1f} mm",
        f"  mean energy       {summary['mean_energy']:.1f} N^2 m^2 (sum over steps of |tau - g(q)|^2)",
        f"  mean return       {summary['mean_return']:.3f}",
        f"  training          {summary['training_iterations']} iterations by {summary['trained_by']}, "
        f"{summary['training_s']:.0f} s",
        f"  evaluation        {summary['evaluation_s']:.1f} s through the nodes",
        f"  wall time         {summary['wall_time_s']:.0f} s",
        f"  artifacts         {summary['run_folder']}/ (report.md)",
    ]
    if "goal_switch" in summary:
        lines.insert(2, f"  goal switch       {summary['goal_switch']}; drawn switch seen in "
                        f"{summary['episodes_with_the_drawn_switch']} episodes")
    print("\n".join(lines), flush=True)


# ----------------------------------------------------------------------------------- main

def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="reach", choices=TASKS, help="demo config config/demo/<task>.yaml")
    ap.add_argument("--config", type=Path, help="a demo YAML instead of --task's")
    ap.add_argument("--episodes", type=int, help="evaluation episodes through the nodes (default: the config's)")
    ap.add_argument("--stacks", type=int, default=1, help="namespaced sim+controller+planner stacks (/env0, ...)")
    ap.add_argument("--iterations", type=int, help="training iterations (default: the config's)")
    ap.add_argument("--out", type=Path, help="run folder (default runs/demo-<timestamp>)")
    ap.add_argument("--train-via", choices=("learner", "inprocess"), default="learner",
                    help="learner: learner_node process (default); inprocess: MP3Trainer in this process")
    ap.add_argument("--train-rollouts", choices=("local", "topic"), default="local",
                    help="learner_node episodes: local (in-process rollouts, fast; default) or topic (from the "
                         "--stacks sim+controller+planner stacks over /learner/episodes; slow, lockstep)")
    ap.add_argument("--checkpoint", type=Path, help="skip training and evaluate this MP3 checkpoint")
    ap.add_argument("--goal-from-topic", action=argparse.BooleanOptionalAction, default=None,
                    help="goal-switching skills: the sims run the base task (box_pushing_dense) and "
                         "goal_switch_node, a separate process, publishes the switch on task/goal for step 20 "
                         "(the built-in switch's draw); --no-goal-from-topic leaves the switch inside the sim. "
                         "Default: on for a box_pushing_goal_switch skill")
    ap.add_argument("--no-video", action="store_true", help="skip the MuJoCo offscreen GIF")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override an experiment value, e.g. --set algorithm.lr=1e-4 (repeatable)")
    return ap


def _reexec_in_sandbox(argv: list[str]) -> int:
    """Run this command again inside scripts/ros_sandbox.sh (loopback-only DDS)."""
    cmd = [str(REPO_ROOT / "scripts" / "ros_sandbox.sh"), sys.executable, "-m", "trpl_ros.cli.demo", *argv]
    return subprocess.call(cmd)


def _gl_env() -> dict:
    """Environment for headless offscreen rendering: MuJoCo's default (GLFW) needs a display;
    prefer EGL, then OSMesa, when their libraries exist."""
    import ctypes.util

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    if "MUJOCO_GL" in env or env.get("DISPLAY"):
        return env
    for backend, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(lib):
            env["MUJOCO_GL"] = backend
            env.setdefault("PYOPENGL_PLATFORM", backend)
            break
    return env


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = _parser().parse_args(argv)
    if os.environ.get("TRPL_IN_SANDBOX") != "1":
        return _reexec_in_sandbox(argv)
    t_start = time.perf_counter()
    try:
        demo = load_demo_config(args.config or DEMO_CONFIG_DIR / f"{args.task}.yaml")
        namespaces = stack_namespaces(args.stacks)
        episodes = split_episodes(args.episodes or demo.episodes, args.stacks)
    except ValueError as err:
        print(f"demo: error: {err}", file=sys.stderr)
        return 2
    run_dir = (args.out or REPO_ROOT / "runs" / f"demo-{time.strftime('%Y%m%d-%H%M%S')}").resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    print(f"demo: run folder {run_dir}", flush=True)
    notes: list[str] = []

    from trpl_ros.learning.config import ConfigError
    from trpl_ros.learning.checkpoint import CheckpointError

    import rclpy

    rclpy.init(args=[])
    try:
        rows: list[dict] = []
        train_s, trained_by = 0.0, "given checkpoint"
        if args.checkpoint is None:
            t0 = time.perf_counter()
            overrides = experiment_overrides(demo, args.iterations, run_dir / "train", args.overrides)
            experiment = REPO_ROOT / demo.experiment
            if args.train_via == "learner":
                train_dir, rows = train_with_learner(experiment, overrides, run_dir, demo.train_timeout_s,
                                                     args.train_rollouts, namespaces, demo.eval_seed + 100)
                trained_by = (f"learner_node ({args.train_rollouts} rollouts"
                              f"{f', {len(namespaces)} stacks' if args.train_rollouts == 'topic' else ''})")
            else:
                train_dir, rows = train_in_process(experiment, overrides)
                trained_by = "MP3Trainer in-process (--train-via inprocess)"
            train_s = time.perf_counter() - t0
            source = train_dir / "checkpoints" / f"{demo.checkpoint}.safetensors"
            if not source.is_file():
                source = train_dir / "checkpoints" / "latest.safetensors"
        else:
            source = args.checkpoint
        checkpoint = run_dir / "checkpoint.safetensors"
        if source.resolve() != checkpoint:
            shutil.copyfile(source, checkpoint)
        from trpl_ros.learning.checkpoint import read_meta

        skill_task = read_meta(checkpoint)["skill"]["task"]
        goal_from_topic = goal_from_topic_default(skill_task) if args.goal_from_topic is None else args.goal_from_topic
        traces, eval_s = evaluate_through_nodes(checkpoint, namespaces, episodes, demo.eval_seed, run_dir,
                                                demo.eval_timeout_s, goal_from_topic=goal_from_topic)
        summary = write_artifacts(run_dir, checkpoint, traces, rows, demo.eval_seed, namespaces,
                                  video=not args.no_video, notes=notes, goal_from_topic=goal_from_topic)
    except (ConfigError, CheckpointError, ValueError, RuntimeError) as err:
        print(f"demo: error: {err}", file=sys.stderr)
        return 2
    finally:
        rclpy.try_shutdown()
    summary.update({"trained_by": trained_by, "training_iterations": rows[-1]["iteration"] if rows else 0,
                    "training_s": round(train_s, 1), "evaluation_s": round(eval_s, 1),
                    "wall_time_s": round(time.perf_counter() - t_start, 1), "run_folder": str(run_dir)})
    finish_report(run_dir, summary, notes)
    print_summary(summary, namespaces)
    return 0


if __name__ == "__main__":
    sys.exit(main())
