"""``trajectory_msgs/JointTrajectory`` as serialized bytes, without message objects.

The planner sends one JointTrajectory per segment (26 knots for k = 25) and the simulation (or the
controller) reads it back. Through rclpy's message classes that costs about 1 ms on each side
on a 2-core machine: one ``JointTrajectoryPoint`` and one ``Duration`` per knot, each built and
type-checked in Python, then converted to C. Here the same message is written and read as the
bytes DDS carries (the rmw's CDR: little-endian, a 4-byte encapsulation header, then every
primitive aligned to its size counted from the end of that header; a sequence is its uint32
length followed by its elements, a string its uint32 length including the terminating NUL).
Publishers take the bytes (``Publisher.publish(bytes)``) and subscriptions created with
``raw=True`` hand them over, so other readers (``ros2 topic echo``, rosbag, RViz) see an
ordinary JointTrajectory. Padding bytes are written as zeros.

:func:`read_trajectory_bytes` takes the fast path only for the layout the suite sends (joint
names in contract order, positions and velocities of every point, no accelerations or efforts,
finite values); anything else is deserialized by rclpy and checked by ``convert.read_trajectory``,
so every refusal keeps its one-line message.
"""

from __future__ import annotations

import functools
import struct
from dataclasses import dataclass

import numpy as np

from trpl_ros.nodes import convert

ENCAPSULATION_LE = b"\x00\x01\x00\x00"
"""CDR, little-endian (what Fast DDS and Cyclone DDS write for a plain ROS message)."""

_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")  # builtin_interfaces Time / Duration: int32 sec, uint32 nanosec
_HEADER = len(ENCAPSULATION_LE)


def _pad(offset: int, size: int) -> int:
    """Bytes of padding before a primitive of ``size`` bytes at payload ``offset``."""
    return -offset % size


def _string(text: str) -> bytes:
    """A CDR string without its alignment: uint32 length (with the NUL), the UTF-8 bytes, NUL."""
    raw = text.encode("utf-8") + b"\x00"
    return _U32.pack(len(raw)) + raw


@functools.lru_cache(maxsize=8)
def _names_spans(names: tuple[str, ...]) -> tuple[int, tuple[tuple[int, bytes], ...]]:
    """``joint_names`` serialized from a 4-aligned offset (count, then each string 4-aligned):
    its length and its (offset, bytes) pieces other than padding (which a writer may leave as
    anything)."""
    spans, at = [(0, _U32.pack(len(names)))], 4
    for name in names:
        at += _pad(at, 4)
        spans.append((at, _string(name)))
        at += len(spans[-1][1])
    return at, tuple(spans)


def _names_block(names: tuple[str, ...]) -> bytes:
    """The ``joint_names`` bytes of :func:`_names_spans`, padding as zeros."""
    size, spans = _names_spans(names)
    out = bytearray(size)
    for at, piece in spans:
        out[at:at + len(piece)] = piece
    return bytes(out)


@dataclass(frozen=True)
class _PointsLayout:
    """Where the fields of ``knots`` JointTrajectoryPoints (``dof`` positions and velocities, no
    accelerations or efforts) lie when the first starts at a payload offset ``shift`` (mod 8) past
    a multiple of 8, the base: uint32 word indices from the base of the four sequence lengths
    ``counts`` [knots, 4], of ``sec`` and ``nanosec`` [knots], float64 indices of ``pos`` and
    ``vel`` [knots, dof], and ``end``, the bytes from the base to the end of the last point."""

    counts: np.ndarray
    sec: np.ndarray
    nanosec: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    end: int


@functools.lru_cache(maxsize=64)
def _points_layout(dof: int, knots: int, shift: int) -> _PointsLayout:
    at = shift
    counts, sec, nanosec, pos, vel = [], [], [], [], []

    def word() -> int:
        nonlocal at
        at += _pad(at, 4)
        at += 4
        return at // 4 - 1

    for _ in range(knots):
        row = []
        for doubles in (pos, vel):
            row.append(word())
            at += _pad(at, 8)
            doubles.append(np.arange(dof) + at // 8)
            at += 8 * dof
        row += [word(), word()]  # accelerations, effort: empty
        counts.append(row)
        sec.append(word())
        nanosec.append(word())
    return _PointsLayout(np.array(counts), np.array(sec), np.array(nanosec), np.array(pos), np.array(vel), at)


def trajectory_bytes(times_ns, positions, velocities, episode: int, names) -> bytes:
    """The serialized ``convert.make_trajectory(times_ns, positions, velocities, episode, names)``:
    ``deserialize_message`` of it equals that message. ``times_ns`` [knots] int (>= 0, first knot =
    header.stamp), ``positions`` / ``velocities`` [knots, dof] in rad and rad/s."""
    times_ns = np.asarray(times_ns, dtype=np.int64)
    positions = np.asarray(positions, dtype=np.float64)
    velocities = np.asarray(velocities, dtype=np.float64)
    names = list(names)
    dof = len(names)
    if dof == 0:
        raise ValueError("names: expected at least one joint")
    if (times_ns.ndim != 1 or times_ns.size == 0 or positions.shape != (times_ns.size, dof)
            or velocities.shape != positions.shape):
        raise ValueError(
            f"positions/velocities: expected [{times_ns.size}, {dof}] for times_ns [{times_ns.size}], "
            f"got {positions.shape} and {velocities.shape}")
    start = int(times_ns[0])
    if start < 0:
        raise ValueError(f"t_ns: expected a time >= 0 ns, got {start}")
    offsets = times_ns - times_ns[0]
    if offsets.min() < 0:
        raise ValueError(f"d_ns: expected a duration >= 0 ns, got {int(offsets.min())}")
    head = bytearray(_TIME.pack(start // convert.NS_PER_S, start % convert.NS_PER_S))
    head += _string(convert.episode_tag(episode))
    head += bytes(_pad(len(head), 4)) + _names_block(tuple(names))
    head += bytes(_pad(len(head), 4)) + _U32.pack(times_ns.size)
    shift = len(head) % 8
    lay = _points_layout(dof, times_ns.size, shift)
    region = np.zeros(-(-lay.end // 8), dtype=np.float64)
    words = region.view(np.uint32)
    words[lay.counts] = [dof, dof, 0, 0]
    sec, nanosec = np.divmod(offsets, convert.NS_PER_S)
    words.view(np.int32)[lay.sec] = sec
    words[lay.nanosec] = nanosec
    region[lay.pos] = positions
    region[lay.vel] = velocities
    return ENCAPSULATION_LE + bytes(head) + region.tobytes()[shift:lay.end]


class _Unusual(Exception):
    """The bytes are not the plain layout of the fast path (not necessarily wrong)."""


class _Reader:
    """Reads CDR primitives from a payload (after the encapsulation header)."""

    def __init__(self, data: bytes):
        self.buf = memoryview(data)[_HEADER:]
        self.at = 0

    def u32(self) -> int:
        self.at += _pad(self.at, 4)
        if self.at + 4 > len(self.buf):
            raise _Unusual("truncated")
        (value,) = _U32.unpack_from(self.buf, self.at)
        self.at += 4
        return value

    def time(self) -> tuple[int, int]:
        self.at += _pad(self.at, 4)
        if self.at + 8 > len(self.buf):
            raise _Unusual("truncated")
        value = _TIME.unpack_from(self.buf, self.at)
        self.at += 8
        return value

    def string(self) -> str:
        n = self.u32()
        if n == 0 or self.at + n > len(self.buf) or self.buf[self.at + n - 1] != 0:
            raise _Unusual("string")
        raw = bytes(self.buf[self.at:self.at + n - 1])
        if b"\x00" in raw:  # rclpy reads up to the first NUL: leave such strings to it
            raise _Unusual("string with a NUL")
        text = raw.decode("utf-8")
        self.at += n
        return text


def _fast_segment(data: bytes, expected_names, topic: str, action: str) -> convert.Segment:
    r = _Reader(data)
    if bytes(data[:_HEADER]) != ENCAPSULATION_LE:
        raise _Unusual("encapsulation")
    sec, nanosec = r.time()
    frame_id = r.string()
    r.at += _pad(r.at, 4)
    size, spans = _names_spans(tuple(expected_names))
    for at, piece in spans:
        if r.buf[r.at + at:r.at + at + len(piece)] != piece:
            raise _Unusual("joint names not the contract's, in its order")
    r.at += size
    episode = convert.parse_episode(frame_id, topic, action)
    dof = len(expected_names)
    knots = r.u32()
    # 24 + 16 dof bytes is the smallest point (four lengths, the values, the Duration): a count
    # the bytes cannot hold is refused before its layout is built (rclpy refuses it too).
    if knots < 2 or dof == 0 or knots > (len(r.buf) - r.at) // (24 + 16 * dof):
        raise _Unusual("knots")
    shift = r.at % 8
    lay = _points_layout(dof, knots, shift)
    base = r.at - shift
    if base + lay.end > len(r.buf):
        raise _Unusual("truncated")
    region = np.zeros(-(-lay.end // 8), dtype=np.float64)  # a copy, whole float64 words
    region.view(np.uint8)[:lay.end] = np.frombuffer(r.buf, dtype=np.uint8, count=lay.end, offset=base)
    words = region.view(np.uint32)
    if not np.array_equal(words[lay.counts], np.broadcast_to([dof, dof, 0, 0], lay.counts.shape)):
        raise _Unusual("not positions + velocities only")
    offsets = words.view(np.int32)[lay.sec].astype(np.int64) * convert.NS_PER_S + words[lay.nanosec]
    if offsets[0] != 0 or not (np.diff(offsets) > 0).all():
        raise _Unusual("knot times")
    pos, vel = region[lay.pos], region[lay.vel]
    if not (np.isfinite(pos).all() and np.isfinite(vel).all()):
        raise _Unusual("non-finite")
    return convert.Segment(episode, int(sec) * convert.NS_PER_S + int(nanosec) + offsets, pos, vel)


def read_trajectory_bytes(data: bytes, topic: str, expected_names,
                          action: str = "trajectory ignored") -> convert.Segment:
    """A serialized JointTrajectory (a ``raw=True`` subscription's message) -> the ``Segment`` that
    ``convert.read_trajectory`` gives for the deserialized message, with the same refusals."""
    try:
        return _fast_segment(data, expected_names, topic, action)
    except (_Unusual, UnicodeDecodeError):
        pass
    from rclpy.serialization import deserialize_message

    try:
        msg = deserialize_message(bytes(data), convert.JointTrajectory)
    except Exception as err:  # the rmw's own error type for bytes it cannot parse
        raise convert.Rejected(f"{topic}: {len(data)} bytes that are not a JointTrajectory "
                               f"({str(err).splitlines()[0] if str(err) else type(err).__name__}); {action}") from None
    return convert.read_trajectory(msg, topic, expected_names, action)
