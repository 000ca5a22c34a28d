"""What every node shares: publishers/subscriptions from the contract, parameters, the main loop."""

from __future__ import annotations

import json
import sys

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from std_srvs.srv import Trigger

from trpl_ros.nodes.contract import endpoint


def publisher(node: Node, name: str, topic: str | None = None):
    """A publisher for contract endpoint ``name`` (relative, so the node's namespace applies);
    ``topic`` overrides the name (e.g. absolute), keeping the contract's type and QoS."""
    ep = endpoint(name)
    return node.create_publisher(ep.msg_class(), topic or ep.name, ep.qos.profile())


def subscription(node: Node, name: str, callback, topic: str | None = None):
    ep = endpoint(name)
    return node.create_subscription(ep.msg_class(), topic or ep.name, callback, ep.qos.profile())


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


def stats_service(node: Node, snapshot) -> None:
    """``~/stats`` (std_srvs/Trigger, private to the node): ``response.message`` is
    ``json.dumps(snapshot())``, the node's counters (refusals per endpoint) and the state that a
    refused message must leave as it was. Read-only; the fuzz test and the soak bench poll it."""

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
        executor.spin()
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
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
