"""The topic contract: ``msg_schemas/*.yaml`` read into small dataclasses.

Nodes take names, message types and QoS from here, so a node and the schema cannot disagree;
the integration tests read the same files. Topic names are relative ("joint_states"), which
makes every stack namespaceable (``/env0/joint_states``).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import yaml

SCHEMA_DIR = Path(__file__).resolve().parents[2] / "msg_schemas"

_QOS_KEYS = {"reliability", "durability", "history", "depth"}


@dataclass(frozen=True)
class QosSpec:
    """QoS of one topic, as written in its schema."""

    reliability: str = "reliable"
    durability: str = "volatile"
    history: str = "keep_last"
    depth: int = 10

    def profile(self):
        """The rclpy ``QoSProfile`` (imported lazily: the contract itself needs no ROS)."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        return QoSProfile(
            reliability={"reliable": ReliabilityPolicy.RELIABLE,
                         "best_effort": ReliabilityPolicy.BEST_EFFORT}[self.reliability],
            durability={"volatile": DurabilityPolicy.VOLATILE,
                         "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}[self.durability],
            history={"keep_last": HistoryPolicy.KEEP_LAST,
                     "keep_all": HistoryPolicy.KEEP_ALL}[self.history],
            depth=self.depth,
        )


@dataclass(frozen=True)
class Endpoint:
    """One topic or service of the contract."""

    name: str
    kind: str
    type: str
    qos: QosSpec
    joint_names: tuple[str, ...] = ()
    fields: dict = field(default_factory=dict, compare=False, hash=False)
    rate: str = ""
    source: str = ""
    publishers: tuple[str, ...] = ()
    """Nodes that publish the topic (servers of a service)."""
    subscribers: tuple[str, ...] = ()
    """Nodes that subscribe (clients of a service)."""
    summary: str = field(default="", compare=False)
    """The schema file's leading comment, one paragraph."""
    layout: tuple = field(default=(), compare=False, hash=False)
    """For an array-packed topic, its values in order: one mapping per field
    (``trpl_ros.nodes.task_codec`` packs and unpacks by it)."""

    def msg_class(self):
        """The Python message (or service) class named by ``type`` ("pkg/msg/Name")."""
        pkg, sub, cls = self.type.split("/")
        return getattr(importlib.import_module(f"{pkg}.{sub}"), cls)


def _leading_comment(text: str) -> str:
    lines = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        lines.append(line.lstrip("#").strip())
    return " ".join(lines)


def _parse(path: Path) -> Endpoint:
    text = path.read_text()
    raw = yaml.safe_load(text)
    for key in ("name", "kind", "type"):
        if key not in raw:
            raise ValueError(f"{path.name}: missing key '{key}'")
    if raw["kind"] not in ("topic", "service"):
        raise ValueError(f"{path.name}: kind must be 'topic' or 'service', got {raw['kind']!r}")
    if len(raw["type"].split("/")) != 3:
        raise ValueError(f"{path.name}: type must read 'package/msg/Name', got {raw['type']!r}")
    qos_raw = raw.get("qos", {}) or {}
    unknown = set(qos_raw) - _QOS_KEYS
    if unknown:
        raise ValueError(f"{path.name}: unknown qos keys {sorted(unknown)}")
    qos = QosSpec(**qos_raw)
    if qos.reliability not in ("reliable", "best_effort") or qos.durability not in (
            "volatile", "transient_local") or qos.history not in ("keep_last", "keep_all") or qos.depth < 1:
        raise ValueError(f"{path.name}: invalid qos {qos_raw}")
    return Endpoint(
        name=raw["name"], kind=raw["kind"], type=raw["type"], qos=qos,
        joint_names=tuple(raw.get("joint_names", ())), fields=raw.get("fields", {}) or {},
        rate=str(raw.get("rate", "")), source=path.name,
        publishers=tuple(raw.get("publishers", raw.get("servers", ())) or ()),
        subscribers=tuple(raw.get("subscribers", raw.get("clients", ())) or ()),
        summary=_leading_comment(text),
        layout=tuple(dict(entry) for entry in raw.get("layout", ()) or ()),
    )


@lru_cache(maxsize=4)
def load_contract(schema_dir: str | None = None) -> dict[str, Endpoint]:
    """Every endpoint of the contract, keyed by its relative name ("joint_states", "sim/reset").

    Parameters
    ----------
    schema_dir : folder of the ``*.yaml`` schemas; default the repository's ``msg_schemas/``
        (or the installed ``share/trpl_ros/msg_schemas`` when the source tree is absent).
    """
    folder = Path(schema_dir) if schema_dir else _default_dir()
    endpoints = {}
    for path in sorted(folder.glob("*.yaml")):
        ep = _parse(path)
        if ep.name in endpoints:
            raise ValueError(f"{path.name}: endpoint {ep.name!r} also defined in {endpoints[ep.name].source}")
        endpoints[ep.name] = ep
    if not endpoints:
        raise ValueError(f"schema_dir: no *.yaml schemas in {folder}")
    return endpoints


def _default_dir() -> Path:
    if SCHEMA_DIR.is_dir():
        return SCHEMA_DIR
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("trpl_ros")) / "msg_schemas"


def endpoint(name: str) -> Endpoint:
    """One endpoint by relative name; raises ValueError naming the known ones."""
    contract = load_contract()
    if name not in contract:
        raise ValueError(f"name: no endpoint {name!r} in msg_schemas (known: {sorted(contract)})")
    return contract[name]


def joint_names() -> tuple[str, ...]:
    """The Panda's joints in contract order (panda_joint1..7)."""
    return endpoint("joint_states").joint_names
