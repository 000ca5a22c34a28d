"""The demo's training step: ``learner_node`` in a separate process (its ``learner/metrics``
drive a progress bar) or ``MP3Trainer`` in this process (step 1 of ``trpl_ros.cli.demo``).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import yaml

from trpl_ros.cli.demo_nodes import Children, _node_argv, _node_name
from trpl_ros.cli.demo_report import Progress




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
                       rollouts: str = "local", namespaces: list[str] = ("/",), seed: int = 0,
                       control: str = "topics") -> tuple[Path, list[dict]]:
    """Train through ``learner_node`` (a separate process); returns (run folder, metric rows).

    ``rollouts="local"``: the learner's in-process rollouts. ``"topic"``: one sim + controller +
    planner stack per namespace feeds the learner its episodes over ``/learner/episodes`` (stack
    s draws contexts with seed ``seed + s``). ``control="composed"``: each stack's sim_node runs the
    control law in its own loop (no controller_node; two fewer messages per control step).
    """
    if control not in ("topics", "composed"):
        raise ValueError(f"control: expected 'topics' or 'composed', got {control!r}")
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
            tracker = {"gains": "task", "require_trajectory": True, "publish_diagnostics": False}
            params[_node_name(ns, "sim_node")] = {"ros__parameters": {
                "task": task, "task_overrides": task_overrides, "mode": "lockstep", "auto_start": False, "seed": seed + s,
                "log_episodes": False, "executor": "events",
                **({"control": "composed", "planner_feed": "segment", **tracker} if control == "composed" else {})}}
            if control == "topics":
                params[_node_name(ns, "controller_node")] = {"ros__parameters": {
                    "task": task, "task_overrides": task_overrides, **tracker}}
            params[_node_name(ns, "planner_node")] = {"ros__parameters": {
                "policy_checkpoint": "", "episodes": 0, "seed": seed + s, "deterministic": False,
                "executor": "events", "log_episodes": False}}
    params_file = run_dir / "train_nodes.yaml"
    params_file.write_text(yaml.safe_dump(params, sort_keys=False))
    children = Children(run_dir / "logs")
    node = rclpy.create_node("demo_training_monitor")
    ep = endpoint("learner/metrics")
    latest: dict = {}
    node.create_subscription(String, "/learner/metrics", lambda msg: latest.update(json.loads(msg.data)),
                             ep.qos.profile())
    bar = Progress(cfg.trainer.iterations, f"training ({'learner_node, ' + rollouts + ' rollouts'}"
                   f"{', ' + str(len(namespaces)) + ' ' + control + ' stacks' if rollouts == 'topic' else ''})")
    try:
        learner = children.start("learner_node", _node_argv("/", "learner_node", params_file))
        if rollouts == "topic":
            for ns in namespaces:
                for name in ("sim_node", "controller_node", "planner_node"):
                    if name == "controller_node" and control == "composed":
                        continue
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
