"""bringup: start the node suite as separate processes from one YAML file.

    bringup [config/nodes/bringup.yaml] [--dry-run]

The file names the stacks (namespaces), the nodes each stack runs, the nodes started once
(the learner), and a ``ros__parameters`` file for all of them::

    stacks: ["/env0", "/env1"]        # "" or "/" is the root namespace
    stack_nodes: [sim_node, controller_node, planner_node]
    shared_nodes: [learner_node]
    params_file: config/nodes/suite.yaml   # relative paths: to this file's folder
    node_args: {planner_node: ["-p", "episodes:=3"],   # extra --ros-args per node, optional;
                "env1/planner_node": ["-p", "seed:=1"]}  # a "ns/node" key adds to that child only

Every child's output is printed line by line, prefixed with ``[namespace/node]``. Ctrl-C (or
SIGTERM) stops all children with SIGINT, then SIGKILL after ``stop_timeout_s``; when one child
exits, the others are stopped the same way and bringup returns that child's exit code.

``learner/policy`` is signed (``policy_auth``): children inherit ``$TRPL_POLICY_KEY_FILE`` when
it is set, else bringup makes a random key for the run and passes its file to all of them.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from trpl_ros.nodes import policy_auth

NODES = ("sim_node", "controller_node", "planner_node", "learner_node")
DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "config" / "nodes" / "bringup.yaml"


@dataclass(frozen=True)
class Child:
    """One process to start: its label (``ns/node``) and command line."""

    label: str
    argv: tuple[str, ...]


def _namespace(ns: str) -> str:
    ns = (ns or "").strip()
    if ns in ("", "/"):
        return "/"
    if not ns.startswith("/") or any(not part.replace("_", "").isalnum() for part in ns[1:].split("/")):
        raise ValueError(f"stacks: expected namespaces like '/env0', got {ns!r}")
    return ns


def plan_children(config: dict, config_dir: Path, python: str = sys.executable) -> list[Child]:
    """The processes a bringup config asks for (pure: nothing is started)."""
    unknown = set(config) - {"stacks", "stack_nodes", "shared_nodes", "params_file", "node_args", "stop_timeout_s"}
    if unknown:
        raise ValueError(f"bringup config: unknown keys {sorted(unknown)}")
    stacks = [_namespace(ns) for ns in config.get("stacks", ["/"])]
    if len(set(stacks)) != len(stacks):
        raise ValueError(f"stacks: namespaces must be distinct, got {stacks}")
    stack_nodes = list(config.get("stack_nodes", ["sim_node", "controller_node", "planner_node"]))
    shared_nodes = list(config.get("shared_nodes", ["learner_node"]))
    for node in stack_nodes + shared_nodes:
        if node not in NODES:
            raise ValueError(f"stack_nodes/shared_nodes: expected names from {NODES}, got {node!r}")
    params = config.get("params_file")
    params_path = None
    if params:
        params_path = Path(params) if Path(params).is_absolute() else (config_dir / params)
        if not params_path.is_file():
            raise ValueError(f"params_file: no such file {params_path}")
    extra = config.get("node_args", {}) or {}
    children = []
    for ns, node in [(ns, n) for ns in stacks for n in stack_nodes] + [("/", n) for n in shared_nodes]:
        argv = [python, "-m", f"trpl_ros.nodes.{node}", "--ros-args", "-r", f"__ns:={ns}"]
        if params_path is not None:
            argv += ["--params-file", str(params_path)]
        label = node if ns == "/" else f"{ns.strip('/')}/{node}"
        argv += [str(a) for a in extra.get(node, [])]
        if label != node:
            argv += [str(a) for a in extra.get(label, [])]
        children.append(Child(label, tuple(argv)))
    unused = set(extra) - {c.label for c in children} - set(stack_nodes) - set(shared_nodes)
    if unused:
        raise ValueError(f"node_args: keys {sorted(unused)} name no node or 'ns/node' child of this config")
    return children


class Supervisor:
    """Runs children, prefixes their output, stops all of them when one ends or on a signal."""

    def __init__(self, children: list[Child], stop_timeout_s: float = 5.0, out=sys.stdout):
        self.children = children
        self.stop_timeout_s = stop_timeout_s
        self.out = out
        self.procs: list[tuple[Child, subprocess.Popen]] = []
        self.pumps: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()

    def _print(self, text: str) -> None:
        with self._lock:
            self.out.write(text + "\n")
            self.out.flush()

    def _pump(self, child: Child, proc: subprocess.Popen) -> None:
        for raw in proc.stdout:
            self._print(f"[{child.label}] {raw.decode(errors='replace').rstrip()}")

    def request_stop(self, *_args) -> None:
        self._stop.set()

    def run(self) -> int:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        for child in self.children:
            proc = subprocess.Popen(child.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                                    start_new_session=True)
            self.procs.append((child, proc))
            pump = threading.Thread(target=self._pump, args=(child, proc), daemon=True)
            pump.start()
            self.pumps.append(pump)
            self._print(f"[bringup] started {child.label} (pid {proc.pid})")
        rc = 0
        while not self._stop.is_set():
            ended = [(c, p) for c, p in self.procs if p.poll() is not None]
            if ended:
                child, proc = ended[0]
                rc = proc.returncode
                self._print(f"[bringup] {child.label} exited with code {rc}; stopping the others")
                break
            self._stop.wait(0.1)
        else:
            self._print("[bringup] stop requested; stopping all nodes")
        self.stop_all()
        return rc

    def stop_all(self) -> None:
        for _child, proc in self.procs:
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + self.stop_timeout_s
        for child, proc in self.procs:
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self._print(f"[bringup] {child.label} ignored SIGINT for {self.stop_timeout_s} s; killing it")
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait()
        for pump in self.pumps:  # a child's last lines (its shutdown report) come after its exit
            pump.join(timeout=2.0)
        self._print("[bringup] all nodes stopped")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="bringup", description=__doc__.split("\n\n")[0])
    parser.add_argument("config", nargs="?", default=str(DEFAULT_CONFIG), help="bringup YAML")
    parser.add_argument("--dry-run", action="store_true", help="print the command lines and exit")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    path = Path(args.config)
    try:
        config = yaml.safe_load(path.read_text()) or {}
        children = plan_children(config, path.resolve().parent)
    except (OSError, ValueError, yaml.YAMLError) as err:
        print(f"bringup: {err}", file=sys.stderr)
        return 2
    if args.dry_run:
        for child in children:
            print(f"{child.label}: {' '.join(child.argv)}")
        return 0
    try:
        # learner/policy is signed: the children inherit $TRPL_POLICY_KEY_FILE, a configured key
        # or a random one for this run (private temporary folder, removed at exit).
        _, created = policy_auth.ensure_key_env()
    except ValueError as err:
        print(f"bringup: {err}", file=sys.stderr)
        return 2
    sup = Supervisor(children, float(config.get("stop_timeout_s", 5.0)))
    which = "a random per-run key" if created else "the key in $TRPL_POLICY_KEY_FILE"
    sup._print(f"[bringup] learner/policy signed with {which}")
    signal.signal(signal.SIGINT, sup.request_stop)
    signal.signal(signal.SIGTERM, sup.request_stop)
    return sup.run()


if __name__ == "__main__":
    raise SystemExit(main())
