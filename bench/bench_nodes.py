"""The node suite's timing figures (separate processes, real DDS). One JSON line each:

- ``lockstep_rtf_{1000,100}hz``, ``mode`` ``topics`` or ``composed``: real-time factor (sim time /
  wall time) of a held reach episode in lockstep, through sim_node + controller_node over topics,
  or through sim_node alone with ``control: composed`` (the control law in its loop); same-run
  baseline the identical loop in one process (PandaSim.step + PDGravityController.torque, no
  DDS); ``ratio`` = nodes / in-process. ``executor``: the nodes' rclpy executor (each mode is
  run with both ``single`` and ``events``, the default of sim_node and controller_node).
- ``realtime_1000hz``, ``mode: topics``: sim_node in realtime mode at 1 kHz with controller_node
  for ``REALTIME_S`` wall seconds: wall age of each applied command (since the state it answers
  was published) p50 / p99, missed cycles (ticks whose command answers an older state), late
  timer ticks; ``ratio`` = p99 / control period (the baseline: one period is the least age
  possible).
- ``realtime_1000hz``, ``mode: composed`` (once with ``rt_priority`` 0, once with 50): sim_node in
  driver mode at 1 kHz with ``control: composed`` for ``COMPOSED_S`` wall seconds, tracking one
  planner-style segment (a slow joint-space cosine) that covers the whole run: missed cycles
  (grid slots that passed without a cycle), ``ticks`` (cycles run), ``cycle_jitter_ms_p99`` (a
  cycle's start after its deadline), busy time per cycle, steps inside the segment and the
  largest |q_des - q| over them; ``ratio`` = missed / (ticks + missed).
- ``topic_training_throughput``, ``control`` ``composed`` or ``topics``: learner_node training MP3
  on box pushing (dense, k = 25) from ``TRAIN_STACKS`` lockstep stacks in topic mode: env steps
  per second of training between the ends of iterations 1 and n - 1 (the learner's log lines:
  start-up, the stacks' discovery and the shutdown are left out) and per CPU second of all the
  run's node processes over the same window (/proc, sampled every 0.1 s); same-run baseline
  learner_node with local rollouts on one worker (``task.num_workers=0``). ``ratio_per_core`` =
  topic / local env steps per CPU second, goal 0.5; ``ratio_wall_per_stack`` = (topic env
  steps/s / stacks) / local env steps/s; ``topic_cpu_s_by_node``: the window's CPU seconds of
  each node module (its processes summed), where the cost lies.
- ``planner_replanning``: planner_node's latency per replanning step (observation -> policy ->
  ProDMP segment -> published) p50 / p99 over box-pushing MP3 episodes; same-run baseline the
  same two calls (SegmentSampler + plan_segment) in one process; ``ratio`` = node / in-process.

Run inside the sandbox: scripts/ros_sandbox.sh python bench/bench_nodes.py
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

STEPS = 2000
REALTIME_S = 8.0
COMPOSED_S = float(os.environ.get("BENCH_COMPOSED_S", 60.0))
PLANNER_EPISODES = 6
TRAIN_ITERATIONS = int(os.environ.get("BENCH_TRAIN_ITERATIONS", 6))
TRAIN_STACKS = int(os.environ.get("BENCH_TRAIN_STACKS", 1))
HOLD_KD_1KHZ = "[30.0,30.0,30.0,30.0,10.0,10.0,5.0]"  # GAINS_1KHZ's damping (no safe-hold preset at 1 ms)


def inprocess_steps_per_s(overrides: dict, gains: str) -> float:
    from trpl_ros.control import PDGravityController
    from trpl_ros.control.gains import GAIN_PRESETS
    from trpl_ros.sim.simulator import PandaSim
    from trpl_ros.sim.tasks import make_task

    task = make_task("reach_dense", **overrides)
    sim = PandaSim(task, seed=0)
    ctrl = PDGravityController(sim.pin_model, *GAIN_PRESETS[gains])
    sim.reset()
    q0 = sim.state()[0]
    t0 = time.perf_counter()
    for _ in range(STEPS):
        q, qd = sim.state()
        sim.step(ctrl.torque(q, qd, q0, np.zeros(7)))
    return STEPS / (time.perf_counter() - t0)


def node_rate(overrides: dict, gains: str, mode: str, executor: str = "single") -> tuple[float, int]:
    import rclpy
    from std_srvs.srv import Trigger

    from trpl_ros.nodes import convert
    from trpl_ros.nodes.contract import endpoint

    ov = json.dumps(overrides)
    sim_args = ["-p", "task:=reach_dense", "-p", f"task_overrides:={json.dumps(ov)}", "-p", "mode:=lockstep",
                "-p", "auto_start:=false", "-p", f"hold_kd:={HOLD_KD_1KHZ}", "-p", f"executor:={executor}"]
    ctrl_args = ["-p", f"gains:={gains}", "-p", "publish_diagnostics:=false", "-p", f"executor:={executor}"]
    if mode == "composed":
        nodes = [("sim_node", sim_args + ["-p", "control:=composed"] + ctrl_args[:-2])]
    else:
        nodes = [("sim_node", sim_args), ("controller_node", ctrl_args)]
    procs = [_start(n, a, None) for n, a in nodes]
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
        try:
            node.destroy_node()
            rclpy.try_shutdown()
        finally:
            _stop(procs)


STARTED: list[subprocess.Popen] = []  # every node this bench started (stopped at exit, whatever happened)


def _die_with_parent() -> None:
    """In the child before exec: SIGKILL when the bench dies, even by SIGKILL (no finally runs then)."""
    import ctypes

    ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _start(node: str, args: list[str], log: Path | None) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
    out = open(log, "wb") if log is not None else subprocess.DEVNULL
    proc = subprocess.Popen([sys.executable, "-m", f"trpl_ros.nodes.{node}", "--ros-args", *args], env=env,
                            stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
                            preexec_fn=_die_with_parent)
    STARTED.append(proc)
    return proc


def _stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def _stats_line(log: Path, node: str = "sim_node") -> dict:
    line = next(l for l in log.read_text().splitlines() if l.startswith(f"{node} stats:"))
    return json.loads(line.split(":", 1)[1])


def _wait_for(log: Path, text: str, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        out = log.read_text(errors="replace") if log.exists() else ""
        if text in out:
            return out
        time.sleep(0.1)
    raise RuntimeError(f"{log.name}: no {text!r} within {timeout_s} s:\n{log.read_text(errors='replace')[-2000:]}")


def realtime_figure(tmp: Path) -> dict:
    ov = json.dumps({"horizon": 20_000, "control_dt_s": 0.001, "physics_dt_s": 0.001})
    sim = _start("sim_node", ["-p", "task:=reach_dense", "-p", f"task_overrides:={json.dumps(ov)}", "-p", "mode:=realtime",
                              "-p", "watchdog_s:=0.05", "-p", "hold_kd:=[30.0,30.0,30.0,30.0,10.0,10.0,5.0]"],
                 tmp / "rt_sim.log")
    ctrl = _start("controller_node", ["-p", "gains:=1khz", "-p", "publish_diagnostics:=false"], tmp / "rt_ctrl.log")
    try:
        _wait_for(tmp / "rt_sim.log", "sim_node ready", 60)
        _wait_for(tmp / "rt_ctrl.log", "controller_node ready", 60)
        time.sleep(REALTIME_S)
    finally:
        _stop([ctrl, sim])  # the controller first: its last answers are still counted
    st = _stats_line(tmp / "rt_sim.log")
    return {"figure": "realtime_1000hz", "mode": "topics", "command_age_ms_p50": st["command_age_ms_p50"],
            "command_age_ms_p99": st["command_age_ms_p99"], "missed_cycles": st["missed_cycles"],
            "late_ticks": st["late_ticks"], "ticks": st["ticks"], "ratio": st["command_age_ms_p99"] / 1.0,
            "baseline": "control period 1 ms", "goal_p99_ms": 2.0}


def cosine_segment(q0: np.ndarray, start_ns: int, duration_s: float) -> tuple:
    """Knots every 20 ms of q0 + A (1 - cos(2 pi t / 4 s)): starts at rest at q0, moves every joint."""
    amp = np.array([0.2, 0.15, 0.2, 0.15, 0.3, 0.2, 0.3])
    t = np.arange(0.0, duration_s, 0.02)
    w = 2 * np.pi / 4.0
    pos = q0 + amp * (1 - np.cos(w * t))[:, None]
    vel = amp * (w * np.sin(w * t))[:, None]
    return start_ns + np.round(t * 1e9).astype(np.int64), pos, vel


def composed_realtime_figure(tmp: Path, rt_priority: int) -> dict:
    import rclpy
    from std_srvs.srv import Trigger

    from trpl_ros.nodes import convert
    from trpl_ros.nodes.contract import endpoint, joint_names

    ov = json.dumps({"horizon": 20_000, "control_dt_s": 0.001, "physics_dt_s": 0.001})
    log = tmp / f"crt{rt_priority}_sim.log"
    sim = _start("sim_node", ["-p", "task:=reach_dense", "-p", f"task_overrides:={json.dumps(ov)}", "-p", "mode:=driver",
                              "-p", "control:=composed", "-p", "gains:=1khz", "-p", f"hold_kd:={HOLD_KD_1KHZ}",
                              "-p", f"rt_priority:={rt_priority}"], log)
    rclpy.init()
    node = rclpy.create_node("bench_probe")
    try:
        _wait_for(log, "sim_node ready", 60)
        cli = node.create_client(Trigger, "sim_node/stats")
        assert cli.wait_for_service(timeout_sec=30)
        ep = endpoint("planner/joint_trajectory")
        pub = node.create_publisher(ep.msg_class(), ep.name, ep.qos.profile())
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        fut = cli.call_async(Trigger.Request())
        while not fut.done():
            rclpy.spin_once(node, timeout_sec=0.01)
        state = json.loads(fut.result().message)["state"]
        start_ns = (state["step"] + 500) * 1_000_000  # 0.5 s ahead: the segment is in before it starts
        times, pos, vel = cosine_segment(np.asarray(state["q"]), start_ns, COMPOSED_S + 5.0)
        pub.publish(convert.make_trajectory(times, pos, vel, state["episode"], joint_names()))
        time.sleep(0.5 + COMPOSED_S)
    finally:
        try:
            node.destroy_node()
            rclpy.try_shutdown()
        finally:
            _stop([sim])
    st = _stats_line(log)
    slots = st["ticks"] + st["missed_cycles"]
    return {"figure": "realtime_1000hz", "mode": "composed", "rt_priority": rt_priority, "wall_s": COMPOSED_S,
            "missed_cycles": st["missed_cycles"], "ticks": st["ticks"], "missed_fraction": st["missed_cycles"] / slots,
            "cycle_jitter_ms_p50": st["cycle_jitter_ms_p50"], "cycle_jitter_ms_p99": st["cycle_jitter_ms_p99"],
            "cycle_jitter_ms_max": st["cycle_jitter_ms_max"], "cycle_busy_ms_p50": st["cycle_busy_ms_p50"],
            "cycle_busy_ms_p99": st["cycle_busy_ms_p99"], "tracked_steps": st["tracked_steps"],
            "tracking_error_rad_max": st["tracking_error_rad_max"], "ratio": st["missed_cycles"] / slots,
            "baseline": "grid slots of the run", "goal_missed_fraction": 0.001, "goal_p99_ms": 0.5,
            "load_1min": os.getloadavg()[0]}


def planner_figure(tmp: Path) -> dict:
    import torch

    from trpl_ros.sim.mp3_wiring import rollout_config
    from trpl_ros.learning.algorithms.mp3 import SegmentSampler
    from trpl_ros.learning.mp3_config import load_mp3_config
    from trpl_ros.learning.mp3_skill import load_skill
    from trpl_ros.learning.trainers.mp3 import MP3Trainer
    from trpl_ros.sim.planning import plan_segment, segment_length
    from trpl_ros.sim.rollout import RolloutPool
    from trpl_ros.sim.tasks import make_task

    ckpt = tmp / "policy.safetensors"
    cfg = load_mp3_config(REPO / "config/experiments/mp3_box_pushing_dense.yaml", [
        "task.num_workers=0", "trainer.tensorboard=false", "trainer.progress_bar=false", f"trainer.out_dir={tmp}"])
    trainer = MP3Trainer(cfg, lambda c: RolloutPool(rollout_config(c), num_workers=0), default_callbacks=False)
    trainer.save(ckpt)
    trainer.close()
    task_args = ["-p", "task:=box_pushing_dense"]
    procs = [_start("sim_node", task_args + ["-p", "mode:=lockstep", "-p", "auto_start:=false"], tmp / "pl_sim.log"),
             _start("controller_node", task_args + ["-p", "require_trajectory:=true"], tmp / "pl_ctrl.log")]
    try:
        _wait_for(tmp / "pl_sim.log", "sim_node ready", 60)
        _wait_for(tmp / "pl_ctrl.log", "controller_node ready", 60)
        planner = _start("planner_node", ["-p", f"policy_checkpoint:={ckpt}", "-p", f"episodes:={PLANNER_EPISODES}"],
                         tmp / "pl_planner.log")
        procs.append(planner)
        planner.wait(timeout=300)
    finally:
        _stop(procs)
    line = next(l for l in (tmp / "pl_planner.log").read_text().splitlines() if "replanning latency ms" in l)
    words = line.split()
    p50, p99, n = float(words[words.index("p50") + 1]), float(words[words.index("p99") + 1]), int(words[-1])

    # Same-run baseline: the planner's two calls in one process, on the same kind of inputs.
    skill, task = load_skill(ckpt), make_task("box_pushing_dense")
    from trpl_ros.sim.simulator import PandaSim
    sim = PandaSim(task, seed=0)
    obs = sim.reset(rng=np.random.default_rng(0))
    q, qd = sim.state()
    lat = []
    m = skill.meta
    per_episode = -(-m["horizon"] // m["replan_every"])
    for e in range(-(-n // per_episode)):
        sampler = SegmentSampler(skill.policy, m["horizon"], m["replan_every"], m["append_phase"],
                                 torch.Generator().manual_seed(e))
        for s in range(per_episode):  # the call index sets the phase t_k / T, as in the node
            k = s * m["replan_every"]
            t0 = time.perf_counter()
            weights = sampler(obs[None])
            plan_segment(skill.mp, weights, k, q[None], qd[None], task, segment_length(k, m["replan_every"], m["horizon"]))
            lat.append(time.perf_counter() - t0)
    base = np.array(lat) * 1e3
    return {"figure": "planner_replanning", "latency_ms_p50": p50, "latency_ms_p99": p99, "replans": n,
            "inprocess_ms_p50": float(np.percentile(base, 50)), "inprocess_ms_p99": float(np.percentile(base, 99)),
            "ratio": p50 / float(np.percentile(base, 50)), "goal_p99_ms": 5.0}


class CpuWatch:
    """Samples the summed user + system CPU time of every process whose command line names
    ``marker`` (the run's params file: its node processes) every ``period_s``, in a thread."""

    def __init__(self, marker: str, period_s: float = 0.1):
        import threading

        self.marker, self.period_s = marker.encode(), period_s
        self.samples: list[tuple[float, float, int]] = []  # (unix time, CPU s, processes)
        self.by_node: list[tuple[float, dict[str, float]]] = []  # (unix time, {node module: CPU s})
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        tick = os.sysconf("SC_CLK_TCK")
        while not self._stop.is_set():
            total, n, nodes = 0.0, 0, {}
            for pid in filter(str.isdigit, os.listdir("/proc")):
                try:
                    cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
                    if self.marker not in cmdline:
                        continue
                    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
                except OSError:
                    continue
                cpu = (int(fields[11]) + int(fields[12])) / tick  # utime, stime
                total += cpu
                n += 1
                node = next((a.rsplit(b".", 1)[-1].decode() for a in cmdline.split(b"\0")
                             if a.startswith(b"trpl_ros.nodes.")), "other")
                nodes[node] = nodes.get(node, 0.0) + cpu
            now = time.time()
            self.samples.append((now, total, n))
            self.by_node.append((now, nodes))
            self._stop.wait(self.period_s)

    def nodes_between(self, t0: float, t1: float) -> dict[str, float]:
        """CPU s of each node module (summed over its processes) between unix times ``t0`` and ``t1``."""
        def last(t):
            before = [s for s in self.by_node if s[0] <= t]
            if not before:
                raise RuntimeError(f"no CPU sample before {t}")
            return before[-1][1]

        a, b = last(t0), last(t1)
        return {node: round(b[node] - a.get(node, 0.0), 3) for node in sorted(b)}

    def at(self, t: float) -> tuple[float, int]:
        """(CPU s, processes) of the last sample at or before unix time ``t``."""
        before = [s for s in self.samples if s[0] <= t]
        if not before:
            raise RuntimeError(f"no CPU sample before {t}")
        return before[-1][1], before[-1][2]


def training_sps(tmp: Path, rollouts: str, control: str = "topics") -> dict:
    """learner_node trains MP3 box pushing for TRAIN_ITERATIONS: env steps per wall second and
    per CPU second of all its node processes, between the ends of iteration 1 and n - 1."""
    from trpl_ros.cli.demo_nodes import stack_namespaces
    from trpl_ros.cli.demo_train import train_with_learner

    run_dir = tmp / f"train_{rollouts}_{control}"
    run_dir.mkdir(parents=True, exist_ok=True)
    overrides = [f"trainer.iterations={TRAIN_ITERATIONS}", f"trainer.out_dir={run_dir / 'train'}",
                 "trainer.eval_every=100000", "trainer.tensorboard=false", "trainer.progress_bar=false",
                 "task.num_workers=0", "seed=0"]
    t0 = time.perf_counter()
    with CpuWatch(str(run_dir / "train_nodes.yaml")) as cpu:
        _, rows = train_with_learner(REPO / "config/experiments/mp3_box_pushing_dense.yaml", overrides, run_dir,
                                     900.0, rollouts, stack_namespaces(TRAIN_STACKS) if rollouts == "topic" else ["/"],
                                     0, control)
    wall = time.perf_counter() - t0
    # "[INFO] [<unix time>] [learner_node]: iteration i/n, env steps N, ...": the wall clock of
    # each update's end (topic mode has no collect time of its own: it waits for the stacks).
    # The window ends at iteration n - 1: after the last one the processes start to exit.
    marks = [(float(m.group(1)), int(m.group(2))) for m in re.finditer(
        r"\[(\d+\.\d+)\] \[learner_node\]: iteration \d+/\d+, env steps (\d+)",
        (run_dir / "logs" / "learner_node.log").read_text())]
    if len(marks) != TRAIN_ITERATIONS or len(rows) != TRAIN_ITERATIONS or TRAIN_ITERATIONS < 3:
        raise RuntimeError(f"{rollouts}/{control}: {len(marks)} iteration lines, {len(rows)} progress rows "
                           f"(needs >= 3 iterations)")
    (t1, s1), (tn, sn) = marks[0], marks[-2]
    (c1, n1), (cn, nn) = cpu.at(t1), cpu.at(tn)
    return {"sps": (sn - s1) / (tn - t1), "steps_per_cpu_s": (sn - s1) / (cn - c1), "env_steps": sn - s1,
            "train_s": tn - t1, "cpu_s": cn - c1, "processes": nn, "wall_s": wall,
            "cpu_s_by_node": cpu.nodes_between(t1, tn)}


def training_figures(tmp: Path) -> list[dict]:
    import rclpy

    rclpy.init(args=[])
    try:
        local = training_sps(tmp, "local")
        out = []
        for control in ("composed", "topics"):
            got = training_sps(tmp, "topic", control)
            out.append({"figure": "topic_training_throughput", "control": control, "stacks": TRAIN_STACKS,
                        "topic_env_steps_per_s": got["sps"], "local_env_steps_per_s": local["sps"],
                        "topic_env_steps_per_cpu_s": got["steps_per_cpu_s"],
                        "local_env_steps_per_cpu_s": local["steps_per_cpu_s"],
                        "ratio_per_core": got["steps_per_cpu_s"] / local["steps_per_cpu_s"],
                        "ratio_wall_per_stack": got["sps"] / TRAIN_STACKS / local["sps"], "goal_ratio_per_core": 0.5,
                        "topic_cpu_s": got["cpu_s"], "local_cpu_s": local["cpu_s"],
                        "topic_cpu_s_by_node": got["cpu_s_by_node"],
                        "topic_processes": got["processes"], "local_processes": local["processes"],
                        "timed_s": got["train_s"], "iterations": TRAIN_ITERATIONS, "env_steps_timed": got["env_steps"],
                        "cpus": os.cpu_count(), "load_1min": os.getloadavg()[0]})
        return out
    finally:
        rclpy.try_shutdown()


def main() -> None:
    import tempfile

    # SIGTERM (a test or CI stopping the bench) runs the finally blocks like Ctrl-C; SIGKILL
    # leaves that to the children's PR_SET_PDEATHSIG.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    tmp = Path(tempfile.mkdtemp(prefix="bench_nodes_"))
    try:
        only = set(sys.argv[1:])  # figure names to run (default all)
        for hz, dt, gains in ((1000, 0.001, "1khz"), (100, 0.01, "100hz")):
            if only and f"lockstep_rtf_{hz}hz" not in only:
                continue
            overrides = {"horizon": STEPS, "control_dt_s": dt, **({"physics_dt_s": dt} if hz == 1000 else {})}
            base = inprocess_steps_per_s(overrides, gains)
            for mode, executor in (("topics", "single"), ("topics", "events"), ("composed", "single"),
                                   ("composed", "events")):
                rate, _ = node_rate(overrides, gains, mode, executor)
                print(json.dumps({"figure": f"lockstep_rtf_{hz}hz", "mode": mode, "executor": executor, "rtf": rate * dt,
                                  "node_steps_per_s": rate, "inprocess_steps_per_s": base, "ratio": rate / base,
                                  "steps": STEPS, "goal_rtf": 1.0, "load_1min": os.getloadavg()[0]}), flush=True)
        if not only or "realtime_1000hz" in only:
            print(json.dumps(realtime_figure(tmp)), flush=True)
            for prio in (0, 50):
                print(json.dumps(composed_realtime_figure(tmp, prio)), flush=True)
        if not only or "planner_replanning" in only:
            print(json.dumps(planner_figure(tmp)), flush=True)
        if not only or "topic_training_throughput" in only:
            for line in training_figures(tmp):
                print(json.dumps(line), flush=True)
    finally:
        _stop(STARTED)


if __name__ == "__main__":
    main()
