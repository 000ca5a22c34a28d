"""Messages <-> arrays, with the validation every subscriber needs.

A reader raises :class:`Rejected` (a ValueError) whose text is the one log line the node prints:
what arrived on which topic, what was expected, and what the node does about it, e.g.
``joint_commands: expected 7 efforts for panda_joint1..7, got 6; command ignored``. Joint vectors
are reordered by name into the contract order, so a publisher may list the joints in any order.
Times are integer nanoseconds (``builtin_interfaces/Time`` sec + nanosec) end to end.
"""

from __future__ import annotations

import array

import math
import time
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from trpl_ros.robot.panda import BOX_HALF_M

NS_PER_S = 1_000_000_000


class Rejected(ValueError):
    """Bad input on a topic or service; ``str(err)`` is the complete log line."""


def stamp_to_ns(stamp) -> int:
    """``builtin_interfaces/Time`` (or Duration) -> integer ns."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def ns_to_stamp(t_ns: int) -> Time:
    """Integer ns (>= 0) -> ``builtin_interfaces/Time``."""
    t_ns = int(t_ns)
    if t_ns < 0:
        raise ValueError(f"t_ns: expected a time >= 0 ns, got {t_ns}")
    return Time(sec=t_ns // NS_PER_S, nanosec=t_ns % NS_PER_S)


def ns_to_duration(d_ns: int) -> Duration:
    d_ns = int(d_ns)
    if d_ns < 0:
        raise ValueError(f"d_ns: expected a duration >= 0 ns, got {d_ns}")
    return Duration(sec=d_ns // NS_PER_S, nanosec=d_ns % NS_PER_S)


def episode_tag(episode: int) -> str:
    """The ``header.frame_id`` / label of an episode: ``episode:<n>``."""
    return f"episode:{int(episode)}"


def _is_number(text: str) -> bool:
    """ASCII decimal digits only: ``str.isdigit`` also accepts e.g. '²', which ``int`` refuses."""
    return text.isascii() and text.isdigit()


def parse_episode(tag: str, topic: str, action: str) -> int:
    """``episode:<n>`` (optionally followed by ``/...``) -> n; Rejected otherwise."""
    head = tag.split("/", 1)[0]
    if head.startswith("episode:") and _is_number(head[8:]):
        return int(head[8:])
    raise Rejected(f"{topic}: expected header.frame_id 'episode:<n>', got {tag!r}; {action}")


def _joint_range(names) -> str:
    names = list(names)
    prefix = names[0].rstrip("0123456789")
    if all(n == f"{prefix}{i + 1}" for i, n in enumerate(names)):
        return f"{prefix}1..{len(names)}"
    return ",".join(names)


def reorder_index(got_names, expected_names, topic: str, action: str) -> np.ndarray | None:
    """Index ``idx`` with ``values[idx]`` in contract order, or None when the names are in contract
    order already (what every node of the suite sends); Rejected on unknown/missing/duplicate names.

    An empty name list means "contract order" (Float64MultiArray-like senders).
    """
    got = list(got_names)
    expected = list(expected_names)
    if got == expected:
        return None
    if not got:
        return np.arange(len(expected))
    if len(set(got)) != len(got):
        dup = sorted({n for n in got if got.count(n) > 1})
        raise Rejected(f"{topic}: duplicate joint names {dup}; {action}")
    unknown = [n for n in got if n not in expected]
    missing = [n for n in expected if n not in got]
    if unknown or missing:
        raise Rejected(
            f"{topic}: expected joints {_joint_range(expected)}, got unknown {unknown} and missing "
            f"{missing}; {action}")
    return np.array([got.index(n) for n in expected])


def joint_vector(values, order: np.ndarray | None, what: str, topic: str, expected_names,
                 action: str) -> np.ndarray:
    """One field of a joint message as a float64 [dof] array in contract order (finite, right size),
    a copy (the message's buffer is not shared); ``order`` from ``reorder_index`` (None: as sent)."""
    arr = np.array(values, dtype=np.float64) if order is None else np.asarray(values, dtype=np.float64)
    n = len(expected_names)
    if arr.shape != (n,):
        raise Rejected(
            f"{topic}: expected {n} {what} for {_joint_range(expected_names)}, got {arr.size}; {action}")
    if order is not None:
        arr = arr[order]
    if not np.all(np.isfinite(arr)):
        bad = [expected_names[i] for i in np.flatnonzero(~np.isfinite(arr))]
        raise Rejected(f"{topic}: non-finite {what} (NaN/inf) for {bad}; {action}")
    return arr


@dataclass(frozen=True)
class JointSample:
    """A parsed JointState: stamp (ns), episode, and the requested fields in contract order [dof]."""

    stamp_ns: int
    episode: int
    position: np.ndarray | None = None
    velocity: np.ndarray | None = None
    effort: np.ndarray | None = None


def read_joint_state(msg: JointState, topic: str, expected_names, fields=("position", "velocity"),
                     action: str = "message ignored", need_episode: bool = True) -> JointSample:
    """Validate a JointState and return the requested fields as float64 [dof] arrays."""
    order = reorder_index(msg.name, expected_names, topic, action)
    episode = parse_episode(msg.header.frame_id, topic, action) if need_episode else -1
    stamp = msg.header.stamp
    if stamp.sec < 0 or stamp.nanosec >= NS_PER_S:
        # Sim time starts at 0; an answer stamped before it cannot be published back (ns_to_stamp).
        raise Rejected(f"{topic}: header.stamp sec {stamp.sec}, nanosec {stamp.nanosec}: expected sec >= 0 and "
                       f"nanosec < 1e9; {action}")
    plural = {"position": "positions", "velocity": "velocities", "effort": "efforts"}
    out = {f: joint_vector(getattr(msg, f), order, plural[f], topic, expected_names, action) for f in fields}
    return JointSample(stamp_to_ns(stamp), episode, **out)


def _doubles(values) -> array.array:
    """A float64 sequence field value: array('d') from the contiguous float64 bytes (no per-element
    Python floats and type checks, the message path's largest cost after DDS)."""
    return array.array("d", np.ascontiguousarray(values, dtype=np.float64).tobytes())


def make_joint_state(stamp_ns: int, episode: int, names, position=None, velocity=None, effort=None) -> JointState:
    """A JointState in contract order; absent fields stay empty. Arrays are [dof] in rad, rad/s, N m."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = episode_tag(episode)
    msg.name = list(names)
    if position is not None:
        msg.position = _doubles(position)
    if velocity is not None:
        msg.velocity = _doubles(velocity)
    if effort is not None:
        msg.effort = _doubles(effort)
    return msg


class JointStateOut:
    """One JointState for a publisher at the control rate, refilled per message: the same contents
    as ``make_joint_state`` without building a JointState, Header, Time and name list each time
    (about a fifth of a node's own time per lockstep step). Safe because ``publish`` serializes
    the message before it returns; a caller must not keep the returned message.
    """

    def __init__(self, names):
        self.msg = JointState()
        self.msg.name = list(names)
        self._episode: int | None = None

    def fill(self, stamp_ns: int, episode: int, position=None, velocity=None, effort=None) -> JointState:
        """The message at ``stamp_ns`` (>= 0) of ``episode``; arrays [dof] in rad, rad/s, N m, absent = empty."""
        t_ns = int(stamp_ns)
        if t_ns < 0:
            raise ValueError(f"t_ns: expected a time >= 0 ns, got {t_ns}")
        msg = self.msg
        stamp = msg.header.stamp
        stamp.sec, stamp.nanosec = divmod(t_ns, NS_PER_S)
        if episode != self._episode:
            msg.header.frame_id = episode_tag(episode)
            self._episode = episode
        msg.position = _doubles(position) if position is not None else _EMPTY
        msg.velocity = _doubles(velocity) if velocity is not None else _EMPTY
        msg.effort = _doubles(effort) if effort is not None else _EMPTY
        return msg


_EMPTY = array.array("d")


def read_effort_array(msg: Float64MultiArray, topic: str, expected_names, action: str) -> np.ndarray:
    """Float64MultiArray of torques (N m) in contract order -> [dof]."""
    return joint_vector(msg.data, np.arange(len(expected_names)), "efforts", topic, expected_names, action)


@dataclass(frozen=True)
class Segment:
    """A parsed trajectory: knot times (integer ns, absolute), positions [knots, dof] rad, velocities rad/s."""

    episode: int
    times_ns: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray

    @property
    def start_ns(self) -> int:
        return int(self.times_ns[0])

    @property
    def end_ns(self) -> int:
        return int(self.times_ns[-1])


def make_trajectory(times_ns, positions, velocities, episode: int, names) -> JointTrajectory:
    """JointTrajectory with header.stamp = first knot; ``times_ns`` [knots] int, arrays [knots, dof]."""
    times_ns = np.asarray(times_ns, dtype=np.int64)
    positions = np.asarray(positions, dtype=np.float64)
    velocities = np.asarray(velocities, dtype=np.float64)
    if times_ns.ndim != 1 or positions.shape != (times_ns.size, len(names)) or velocities.shape != positions.shape:
        raise ValueError(
            f"positions/velocities: expected [{times_ns.size}, {len(names)}] for times_ns [{times_ns.size}], "
            f"got {positions.shape} and {velocities.shape}")
    msg = JointTrajectory()
    msg.header.stamp = ns_to_stamp(int(times_ns[0]))
    msg.header.frame_id = episode_tag(episode)
    msg.joint_names = list(names)
    points = []
    for offset, p, v in zip((times_ns - times_ns[0]).tolist(), positions, velocities):
        point = JointTrajectoryPoint()
        # array('d') from the float64 bytes: the same values without a per-element type check.
        point.positions = _doubles(p)
        point.velocities = _doubles(v)
        point.time_from_start = ns_to_duration(offset)
        points.append(point)
    msg.points = points
    return msg


def read_trajectory(msg: JointTrajectory, topic: str, expected_names,
                    action: str = "trajectory ignored") -> Segment:
    """Validate a JointTrajectory (names, sizes, finiteness, strictly increasing knots)."""
    order = reorder_index(msg.joint_names, expected_names, topic, action)
    episode = parse_episode(msg.header.frame_id, topic, action)
    if len(msg.points) < 2:
        raise Rejected(f"{topic}: expected at least 2 trajectory points, got {len(msg.points)}; {action}")
    start = stamp_to_ns(msg.header.stamp)
    offsets = np.array([stamp_to_ns(p.time_from_start) for p in msg.points], dtype=np.int64)
    if offsets[0] != 0 or np.any(np.diff(offsets) <= 0):
        raise Rejected(
            f"{topic}: time_from_start must start at 0 and increase strictly, got "
            f"{offsets[:4].tolist()}... ns; {action}")
    pos = _knot_matrix(msg.points, "positions", order, topic, expected_names, action)
    vel = _knot_matrix(msg.points, "velocities", order, topic, expected_names, action)
    return Segment(episode, start + offsets, pos, vel)


def _knot_matrix(points, field: str, order, topic: str, expected_names, action: str) -> np.ndarray:
    """``field`` of every trajectory point as float64 [knots, dof] in contract order.

    A received message holds each point's values as array('d'): one buffer join and one
    finiteness check cover all points (the sim reads a trajectory per segment, and the
    per-point checks were its largest cost after the physics). Anything else, or a bad value,
    goes through ``joint_vector`` point by point, whose messages name the point."""
    rows = [getattr(p, field) for p in points]
    n = len(expected_names)
    if all(isinstance(r, array.array) and r.typecode == "d" and len(r) == n for r in rows):
        arr = np.frombuffer(b"".join(rows), dtype=np.float64).reshape(len(rows), n)
        arr = np.ascontiguousarray(arr[:, order]) if order is not None else arr.copy()
        if np.isfinite(arr).all():
            return arr
    return np.stack([joint_vector(r, order, f"{field} at point {i}", topic, expected_names, action)
                     for i, r in enumerate(rows)])


def make_tagged_array(label: str, data) -> Float64MultiArray:
    """Float64MultiArray with one dim labelled ``label`` (e.g. ``episode:3/step:12``)."""
    data = _doubles(np.asarray(data, dtype=np.float64).ravel())
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=len(data), stride=len(data))]
    msg.data = data
    return msg


def parse_step_label(label: str, topic: str, action: str) -> tuple[int, int]:
    """``episode:<n>/step:<k>`` -> (n, k)."""
    parts = label.split("/")
    if len(parts) == 2 and parts[1].startswith("step:") and _is_number(parts[1][5:]):
        return parse_episode(parts[0], topic, action), int(parts[1][5:])
    raise Rejected(f"{topic}: expected layout label 'episode:<n>/step:<k>', got {label!r}; {action}")


def read_tagged_array(msg: Float64MultiArray, topic: str, action: str, size: int | None = None,
                      min_size: int = 0) -> tuple[int, int, np.ndarray]:
    """A tagged Float64MultiArray -> (episode, step, data [size]); checks label, size and finiteness."""
    if len(msg.layout.dim) != 1:
        raise Rejected(f"{topic}: expected one layout dim labelled 'episode:<n>/step:<k>', "
                       f"got {len(msg.layout.dim)}; {action}")
    episode, step = parse_step_label(msg.layout.dim[0].label, topic, action)
    data = np.asarray(msg.data, dtype=np.float64)
    if (size is not None and data.size != size) or data.size < min_size:
        want = size if size is not None else f">= {min_size}"
        raise Rejected(f"{topic}: expected {want} values, got {data.size}; {action}")
    if not np.all(np.isfinite(data)):
        raise Rejected(f"{topic}: non-finite values (NaN/inf) at {np.flatnonzero(~np.isfinite(data)).tolist()}; {action}")
    return episode, step, data


def read_observation(msg: Float64MultiArray, topic: str, action: str) -> tuple[int, int, np.ndarray, np.ndarray]:
    """A ``task/observation`` -> (episode, step, obs [obs_dim], context [rest]). The layout is
    [k, obs_dim, obs..., context...]: k must equal the label's step and obs_dim be a whole number
    0 <= obs_dim <= size - 2 (a negative or fractional one would slice some other vector)."""
    episode, k, data = read_tagged_array(msg, topic, action, min_size=2)
    n = data[1]
    if data[0] != k or n != math.floor(n) or not 0 <= n <= data.size - 2:
        raise Rejected(f"{topic}: layout [k, obs_dim, obs..., context...] broken (size {data.size}, k {data[0]:g} "
                       f"for step {k}, obs_dim {n:g}); {action}")
    n = int(n)
    return episode, k, data[2:2 + n].copy(), data[2 + n:].copy()


@dataclass(frozen=True)
class GoalPose:
    """A parsed ``task/goal``: stamp (ns), position [3] m and quaternion (w, x, y, z) [4]."""

    stamp_ns: int
    position: np.ndarray
    quaternion: np.ndarray


def make_goal_pose(position, quaternion, frame_id: str, stamp_ns: int = 0) -> PoseStamped:
    """PoseStamped of a goal: ``position`` [3] m, ``quaternion`` (w, x, y, z) [4] (ROS orders x, y, z, w)."""
    (px, py, pz), (qw, qx, qy, qz) = (np.asarray(position, dtype=float).tolist(),
                                      np.asarray(quaternion, dtype=float).tolist())
    msg = PoseStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = px, py, pz
    o = msg.pose.orientation
    o.w, o.x, o.y, o.z = qw, qx, qy, qz
    return msg


def make_scene_markers(stamp_ns: int, frame_id: str, goal_pos, goal_quat=None, box_pos=None, box_quat=None,
                       rod_tip=None):
    """visualization_msgs/MarkerArray of the task scene (msg_schemas/sim_markers.yaml): the goal
    (a translucent box with ``goal_quat`` (w, x, y, z) for box pushing, else a sphere), the box and
    the rod tip, positions in m in ``frame_id``."""
    from visualization_msgs.msg import Marker, MarkerArray

    def marker(ns, kind, pos, quat, scale, rgba):
        m = Marker()
        m.header.stamp = ns_to_stamp(stamp_ns)
        m.header.frame_id = frame_id
        m.ns, m.id, m.type, m.action = ns, 0, kind, Marker.ADD
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in pos)
        o = m.pose.orientation
        o.w, o.x, o.y, o.z = (float(v) for v in quat)
        m.scale.x, m.scale.y, m.scale.z = (float(v) for v in scale)
        m.color.r, m.color.g, m.color.b, m.color.a = rgba
        return m

    box_size = [2 * h for h in BOX_HALF_M]
    out = MarkerArray()
    if goal_quat is not None:
        out.markers.append(marker("goal", Marker.CUBE, goal_pos, goal_quat, box_size, (0.0, 0.8, 0.0, 0.4)))
    else:
        out.markers.append(marker("goal", Marker.SPHERE, goal_pos, (1, 0, 0, 0), (0.04,) * 3, (0.0, 0.8, 0.0, 0.6)))
    if box_pos is not None:
        out.markers.append(marker("box", Marker.CUBE, box_pos, box_quat, box_size, (0.8, 0.1, 0.1, 1.0)))
    if rod_tip is not None:
        out.markers.append(marker("rod_tip", Marker.SPHERE, rod_tip, (1, 0, 0, 0), (0.02,) * 3, (1.0, 0.2, 0.2, 1.0)))
    return out


def read_goal_pose(msg: PoseStamped, topic: str, frame_id: str, action: str) -> GoalPose:
    """Validate a goal pose: ``header.frame_id`` must be ``frame_id``, every value finite."""
    if msg.header.frame_id != frame_id:
        raise Rejected(f"{topic}: expected header.frame_id {frame_id!r} (the sim's world frame), got "
                       f"{msg.header.frame_id!r}; {action}")
    p, o = msg.pose.position, msg.pose.orientation
    values = {"position.x": p.x, "position.y": p.y, "position.z": p.z,
              "orientation.x": o.x, "orientation.y": o.y, "orientation.z": o.z, "orientation.w": o.w}
    bad = [name for name, value in values.items() if not math.isfinite(value)]
    if bad:
        raise Rejected(f"{topic}: non-finite pose values (NaN/inf) in {bad}; {action}")
    return GoalPose(stamp_to_ns(msg.header.stamp), np.array([p.x, p.y, p.z]), np.array([o.w, o.x, o.y, o.z]))


class StampOrder:
    """Accepts (episode, stamp) pairs that move forward: a newer episode, or a later stamp in the same one."""

    def __init__(self):
        self.last: tuple[int, int] | None = None

    def check(self, episode: int, stamp_ns: int, topic: str, action: str, allow_equal: bool = False) -> None:
        if self.last is not None:
            last_ep, last_ns = self.last
            behind = episode < last_ep or (episode == last_ep and (
                stamp_ns < last_ns or (stamp_ns == last_ns and not allow_equal)))
            if behind:
                raise Rejected(
                    f"{topic}: stamp out of order (episode {episode}, t = {stamp_ns} ns after episode "
                    f"{last_ep}, t = {last_ns} ns); {action}")
        self.last = (episode, stamp_ns)

    def reset(self) -> None:
        self.last = None


class ThrottledLog:
    """At most one line per key every ``period_s`` (wall clock); counts what it held back."""

    def __init__(self, log_fn, period_s: float = 1.0):
        self.log_fn = log_fn
        self.period_s = float(period_s)
        self._last: dict[str, float] = {}
        self.suppressed: dict[str, int] = {}
        self.total = 0

    def __call__(self, key: str, text: str | None = None) -> bool:
        """Log ``text`` unless ``key`` was logged less than ``period_s`` ago; returns whether it logged.

        Without ``text`` the key is the line itself: repeats of the same problem are held back,
        a different problem on the same topic is not.
        """
        text = key if text is None else text
        self.total += 1
        now = time.monotonic()
        last = self._last.get(key, -math.inf)
        if now - last < self.period_s:
            self.suppressed[key] = self.suppressed.get(key, 0) + 1
            return False
        held = self.suppressed.pop(key, 0)
        self._last[key] = now
        self._emit(text + (f" ({held} similar messages suppressed)" if held else ""))
        return True

    def _emit(self, line: str) -> None:
        # rclpy binds each call site (file, function, line) to the first severity logged there
        # and raises ValueError on another one: an info and a warning ThrottledLog of the same
        # node logger must not share this line, so each severity gets its own.
        name = getattr(self.log_fn, "__name__", "")
        if name == "info":
            self.log_fn(line)
        elif name == "warning" or name == "warn":
            self.log_fn(line)
        elif name == "error":
            self.log_fn(line)
        elif name == "debug":
            self.log_fn(line)
        else:
            self.log_fn(line)
