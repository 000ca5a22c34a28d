"""Lockstep loop rate of sim_node + controller_node (separate processes, real DDS).

Prints one JSON line per control rate (1 kHz, 500 Hz): the real-time factor (sim time / wall
time) of a held reach episode through the nodes, and as the same-run baseline the rate of the
identical loop in one process (PandaSim.step + PDGravityController.torque, no DDS); ``ratio`` is
nodes / in-process. Run inside the sandbox: scripts/ros_sandbox.sh python bench/bench_nodes.py
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

STEPS = 2000


def inprocess_steps_per_s(overrides: dict) -> float:
    from trpl_ros.control import GAINS_1KHZ, PDGravityController
    from trpl_ros.sim.simulator import PandaSim
    from trpl_ros.sim.tasks import make_task

    task = make_task("reach_dense", **overrides)
    sim = PandaSim(task, seed=0)
    ctrl = PDGravityController(sim.pin_model, *GAINS_1KHZ)
    sim.reset()
    q0 = sim.state()[0]
    t0 = time.perf_counter()
    for _ in range(STEPS):
        q, qd = sim.state()
        sim.step(ctrl.torque(q, qd, q0, np.zeros(7)))
    return STEPS / (time.perf_counter() - t0)


def node_rate(overrides: dict) -> tuple[float, int]:
    import rclpy
    from std_srvs.srv import Trigger

    from trpl_ros.nodes import convert
    from trpl_ros.nodes.contract import endpoint

    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
    ov = json.dumps(overrides)
    procs = [subprocess.Popen([sys.executable, "-m", f"trpl_ros.nodes.{n}", "--ros-args", *a], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
             for n, a in (("sim_node", ["-p", "task:=reach_dense", "-p", f"task_overrides:={json.dumps(ov)}",
                                        "-p", "auto_start:=false", "-p", "hold_kd:=[30.0,30.0,30.0,30.0,10.0,10.0,5.0]"]),
                          ("controller_node", ["-p", "gains:=1khz", "-p", "publish_diagnostics:=false"]))]
    rclpy.init()
    node = rclpy.create_node("bench_probe")
    try:
        ep = endpoint("task/reward")
        rewards = []
        node.create_subscription(ep.msg_class(), ep.name, rewards.append, 100_000)
        cli = node.create_client(Trigger, "sim/reset")
        assert cli.wait_for_service(timeout_sec=30)
        # Warm-up episode: discovery and first-call costs stay out of the timing.
        for _ in range(2):
            rewards.clear()
            fut = cli.call_async(Trigger.Request())
            t0 = time.perf_counter()
            while not fut.done():
                rclpy.spin_once(node, timeout_sec=0.01)
            episode = convert.parse_episode(fut.result().message, "sim/reset", "")

            def last():
                return any(convert.read_tagged_array(m, "task/reward", "")[1] == STEPS - 1 for m in rewards[-3:])
            while not (rewards and last()):
                rclpy.spin_once(node, timeout_sec=0.01)
            wall = time.perf_counter() - t0
        return STEPS / wall, episode
    finally:
        node.destroy_node()
        rclpy.shutdown()
        for p in procs:
            os.killpg(p.pid, signal.SIGINT)
            p.wait(timeout=10)


def main() -> None:
    for hz, dt in ((1000, 0.001), (500, 0.002)):
        overrides = {"horizon": STEPS, "control_dt_s": dt, "physics_dt_s": dt}
        base = inprocess_steps_per_s(overrides)
        rate, _ = node_rate(overrides)
        print(json.dumps({"figure": f"lockstep_rtf_{hz}hz", "rtf": rate * dt, "node_steps_per_s": rate,
                          "inprocess_steps_per_s": base, "ratio": rate / base, "steps": STEPS,
                          "goal_rtf": 1.0}), flush=True)


if __name__ == "__main__":
    main()
