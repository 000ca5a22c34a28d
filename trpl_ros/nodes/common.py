"""What every node shares: publishers/subscriptions from the contract, parameters, the main loop."""

from __future__ import annotations

import faulthandler
import json
import os
import sys
import threading
import time

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from std_srvs.srv import Trigger

from trpl_ros.nodes.contract import endpoint


def ros_args(**params) -> list[str]:
    """``--ros-args -p k:=v ...`` for a node command line (lists, dicts and strings as YAML/JSON,
    booleans as ``true``/``false``; ``__ns`` becomes the namespace remap)."""
    out = ["--ros-args"]
    for key, value in params.items():
        if key == "__ns":
            out += ["-r", f"__ns:={value}"]
            continue
        text = json.dumps(value) if isinstance(value, (list, dict, str)) else (
            str(value).lower() if isinstance(value, bool) else str(value))
        out += ["-p", f"{key}:={text}"]
    return out


def publisher(node: Node, name: str, topic: str | None = None):
    """A publisher for contract endpoint ``name`` (relative, so the node's namespace applies);
    ``topic`` overrides the name (e.g. absolute), keeping the contract's type and QoS."""
    ep = endpoint(name)
    return node.create_publisher(ep.msg_class(), topic or ep.name, ep.qos.profile())


def has_readers(pub) -> bool:
    """Whether a volatile topic's publisher has a matched reader now. DDS hands a volatile message
    only to the readers matched when it is written, so with none a per-step message (built,
    serialized, written: 10-60 us each) reaches nobody and can be left out unseen by anyone."""
    return pub.get_subscription_count() > 0


def subscription(node: Node, name: str, callback, topic: str | None = None, depth: int | None = None,
                 raw: bool = False):
    """A subscription for contract endpoint ``name`` with the contract's QoS; ``depth`` deepens the
    reader's history for a node that must see every message even when its executor lags (with
    keep_last, a full reader history overwrites its oldest unread message); ``raw`` hands the
    callback the serialized bytes instead of a message (see ``nodes.cdr``)."""
    ep = endpoint(name)
    qos = ep.qos.profile()
    if depth is not None:
        qos.depth = max(int(depth), qos.depth)
    return node.create_subscription(ep.msg_class(), topic or ep.name, callback, qos, raw=raw)


def learner_topic(learner_ns: str, name: str) -> str:
    """The absolute name of learner endpoint ``name`` when the learner runs in ``learner_ns``:
    every stack (``/env0``, ``/env1``, ...) talks to the one learner there."""
    ns = (learner_ns or "/").strip()
    if not ns.startswith("/"):
        raise ValueError(f"learner_ns: expected an absolute namespace like '/' or '/lab', got {learner_ns!r}")
    return f"{ns.rstrip('/')}/{name}"


def service(node: Node, name: str, callback):
    ep = endpoint(name)
    return node.create_service(ep.msg_class(), ep.name, callback)


def client(node: Node, name: str):
    ep = endpoint(name)
    return node.create_client(ep.msg_class(), ep.name)


class Refusals(dict):
    """Messages refused per endpoint ({topic or service name: count}), in every node's stats."""

    def add(self, name: str) -> None:
        self[name] = self.get(name, 0) + 1


def stats_service(node: Node, snapshot, rate_of: str | None = None, health=None) -> None:
    """``~/stats`` (std_srvs/Trigger, private to the node): ``response.message`` is
    ``json.dumps(snapshot())``, the node's counters (refusals per endpoint) and the state that a
    refused message must leave as it was. Read-only; the fuzz test and the soak bench poll it.

    The same snapshot goes to ``/diagnostics`` at 1 Hz (``Diagnostics``): ``rate_of`` names the
    counter whose rate is reported (a dotted key of the snapshot), ``health() -> text`` or None
    adds a node-specific warning (a sim in safe hold)."""

    def _answer(request, response):
        # A diagnostics read must never stop the node it reads: an error is the answer.
        try:
            response.message = json.dumps(snapshot())
            response.success = True
        except Exception as err:  # noqa: BLE001
            response.success = False
            response.message = f"~/stats failed: {type(err).__name__}: {err}"
        return response

    node.create_service(Trigger, "~/stats", _answer)
    node._trpl_diagnostics = Diagnostics(node, snapshot, rate_of, health)


def _flatten(prefix: str, value, out: dict) -> None:
    if isinstance(value, dict):
        for key in sorted(value, key=str):
            _flatten(f"{prefix}.{key}" if prefix else str(key), value[key], out)
    elif isinstance(value, (list, tuple)):
        if len(value) <= 16 and all(isinstance(v, (int, float, bool, str)) or v is None for v in value):
            out[prefix] = json.dumps(list(value))
    elif isinstance(value, float):
        out[prefix] = repr(value)
    else:
        out[prefix] = str(value)


class Diagnostics:
    """``/diagnostics`` (diagnostic_msgs/msg/DiagnosticArray, the ROS convention) once a second:
    one DiagnosticStatus named after the node, its snapshot flattened into key/values (arrays
    longer than 16 left out), ``rate_hz`` of the ``rate_of`` counter, and a level: WARN while
    messages are being refused (the endpoints and counts of the last second in the message) or
    when ``health`` says so, else OK."""

    PERIOD_S = 1.0

    def __init__(self, node: Node, snapshot, rate_of: str | None, health):
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        self._types = (DiagnosticArray, DiagnosticStatus, KeyValue)
        self.node, self.snapshot, self.rate_of, self.health = node, snapshot, rate_of, health
        self.pub = publisher(node, "diagnostics", "/diagnostics")
        self.last_refused: dict = {}
        self.last_count: float | None = None
        self.last_t = time.monotonic()
        node.create_timer(self.PERIOD_S, self.publish)

    def status(self):
        DiagnosticArray, DiagnosticStatus, KeyValue = self._types
        snap = self.snapshot()
        values: dict[str, str] = {}
        _flatten("", snap, values)
        now = time.monotonic()
        if self.rate_of is not None:
            count = snap
            for key in self.rate_of.split("."):
                count = count[key]
            if self.last_count is not None and now > self.last_t:
                values["rate_hz"] = f"{(float(count) - self.last_count) / (now - self.last_t):.3f}"
            self.last_count = float(count)
        self.last_t = now
        refused = dict(snap.get("refused", {}))
        new = {k: v - self.last_refused.get(k, 0) for k, v in refused.items() if v > self.last_refused.get(k, 0)}
        self.last_refused = refused
        level, text = DiagnosticStatus.OK, "ok"
        said = self.health() if self.health is not None else None
        if said:
            level, text = DiagnosticStatus.WARN, said
        if new:
            level = max(level, DiagnosticStatus.WARN)
            text = (f"refused in the last {self.PERIOD_S:g} s: {json.dumps(new)}" if text == "ok"
                    else f"{text}; refused {json.dumps(new)}")
        return DiagnosticStatus(level=level, name=self.node.get_fully_qualified_name(), message=text,
                                hardware_id="trpl_ros",
                                values=[KeyValue(key=k, value=v) for k, v in sorted(values.items())])

    def publish(self) -> None:
        DiagnosticArray = self._types[0]
        msg = DiagnosticArray(status=[self.status()])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(msg)


def params(node: Node, defaults: dict) -> dict:
    """Declare every parameter of ``defaults`` (overridable from YAML / --ros-args) and read it back."""
    out = {}
    for key, value in defaults.items():
        if isinstance(value, list) and not value:
            # An empty list has no element type; such parameters are typed by what is set.
            desc = ParameterDescriptor(dynamic_typing=True)
            value = node.declare_parameter(key, None, desc).value
            out[key] = list(value) if value is not None else []
        else:
            out[key] = node.declare_parameter(key, value).value
    return out


def list_param(node: Node, key: str) -> list:
    """The current value of a list parameter declared by ``params`` ([] while unset)."""
    value = node.get_parameter(key).value
    return list(value) if value is not None else []


def make_executor(kind: str):
    """``events`` (rclpy.experimental.EventsExecutor: fewer Python hops per message) or ``single``."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    if kind == "single":
        return rclpy.executors.SingleThreadedExecutor()
    raise ValueError(f"executor: expected 'events' or 'single', got {kind!r}")


EVENTS_POLL_S = 0.1


def spin(executor, kind: str) -> None:
    """Spin until the context shuts down (Ctrl-C / SIGTERM, rclpy's signal handlers).

    The EventsExecutor of rclpy 7.1.6 is driven by ``spin_once`` in a loop: its own ``spin()``
    kept about 75 % of a core busy with nothing due and never returned after SIGINT (measured on
    a bare node with one 1 s timer), while ``spin_once(0.1 s)`` sleeps in its event queue (0 %
    of a core idle) and raises ExternalShutdownException within 0.3 s of SIGINT. The timeout
    bounds how long a stop waits for the next event."""
    if kind != "events":
        executor.spin()
        return
    while executor.context.ok():
        executor.spin_once(timeout_sec=EVENTS_POLL_S)


def run(node_class, args=None) -> int:
    """Init rclpy, build the node, spin until Ctrl-C / shutdown, clean up; returns the exit code."""
    rclpy.init(args=sys.argv if args is None else args)
    node = None
    code = 0
    try:
        node = node_class()
        executor = make_executor(node.executor_kind)
        executor.add_node(node)
        node.get_logger().info(f"{node.get_name()} ready")
        spin(executor, node.executor_kind)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    except ValueError as err:  # a bad parameter: one line, not a traceback
        print(f"[{node_class.__name__}] error: {err}", file=sys.stderr, flush=True)
        code = 2
    except Exception:
        # Ctrl-C shuts the context down under a running callback or wait set: that is a clean
        # stop, not an error. Anything else is a bug and keeps its traceback.
        if rclpy.ok():
            raise
    finally:
        name = node_class.__name__ if node is None else node.get_name()
        if node is not None:
            node.close()
        exit_if_teardown_hangs(name, code)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


TEARDOWN_GRACE_S = 3.0


def exit_if_teardown_hangs(name: str, code: int, grace_s: float = TEARDOWN_GRACE_S) -> None:
    """Bound what follows ``close()``: DDS teardown (destroy_node, rclpy shutdown, interpreter exit).

    A node's counts and files are out once ``close()`` returns; what is left only releases DDS
    entities. In one of ~630 CI tests controller_node printed its stats after Ctrl-C and was still
    alive 10 s later (bringup killed it). If teardown outlives ``grace_s``, a watchdog thread says
    so in one line and ends the process with the run's exit code; if it cannot get the GIL (stuck
    in C++), faulthandler dumps every thread's stack and exits 1 half a grace later (both
    before bringup's default 5 s stop timeout)."""
    def watchdog():
        time.sleep(grace_s)
        print(f"[{name}] DDS teardown did not finish within {grace_s:g} s after close(); exiting without it",
              file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(code)

    threading.Thread(target=watchdog, name="teardown watchdog", daemon=True).start()
    faulthandler.dump_traceback_later(1.5 * grace_s, exit=True)
