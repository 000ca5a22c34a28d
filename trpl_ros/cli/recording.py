"""Evaluation episodes as arrays (``EpisodeTrace``) and as a rosbag2 MCAP file.

The demo listens to one stack's topics while the planner runs its evaluation episodes and
keeps, per control step k of an episode, what was on the wire: the joint state at t_k
(``joint_states``), the torque answering it (``joint_commands``), the controller's desired state
(``controller/desired_state``), the observation (``task/observation``), the reward of step k
(``task/reward``) and the planned segments (``planner/joint_trajectory``). ``assemble_trace``
turns those per-step dictionaries into one ``EpisodeTrace`` (and says which steps are missing).

``write_bag`` writes traces as a rosbag2 bag (storage MCAP, rosbag2 format 9) with the
``rosbags`` library's Writer and its ROS 2 Jazzy type store, so Foxglove Studio, PlotJuggler and
``ros2 bag play`` read it. The messages are the topics' standard types with their wire stamps
(t_k inside the episode); the bag's log time lays the episodes end to end (episode e starts at
the end of episode e - 1 plus one control period), so a replay shows them one after another.
Two extra topics per stack help the 3-D views: ``demo/rod_tip`` and ``demo/goal``
(geometry_msgs/PointStamped, m, base frame).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from trpl_ros.nodes.task_codec import OBSERVATION, REWARD, StepReward, TaskObservation
from trpl_ros.robot import JOINT_NAMES

BAG_STORAGE = "mcap"
"""Storage plugin of the bags written here (``rosbags.rosbag2.StoragePlugin.MCAP``)."""


@dataclasses.dataclass(frozen=True)
class EpisodeTrace:
    """One evaluation episode of T executed control steps, as seen on one stack's topics.

    Attributes
    ----------
    source : str
        Namespace of the stack ("/" or "/env0").
    index : int
        The planner's episode index i (its reset seed is [seed, i]).
    control_dt_ns : int
        Control period, ns; t_k = k * control_dt_ns.
    q, qd : array, shape [T, 7]
        Measured joint positions (rad) and velocities (rad/s) at t_0 .. t_{T-1}.
    tau : array, shape [T, 7]
        Total torque (N m, gravity compensation included) commanded for step k.
    q_des, qd_des : array, shape [T, 7]
        Desired state the controller tracked at t_k (rad, rad/s).
    rewards : array, shape [T]
        Reward of step k (t_k -> t_{k+1}).
    observations : array, shape [T, obs_dim]
        Task observation at t_k.
    context : array, shape [context_obs_dim]
        Context observation of the episode (what MP3-BB's policy sees).
    segments : tuple of (times_ns [n], positions [n, 7], velocities [n, 7])
        The planned segments in order; knot times in episode ns.
    success, diverged : bool
        Flags of the last task/reward message.
    episode_return : float
        Sum of ``rewards`` as the planner reported it.
    final_q : array, shape [7], or None
        Joint positions at t_T (the sim publishes no state after the last step; see
        ``trpl_ros.cli.artifacts.replay_final_state``).
    final_position_error_m, final_rotation_error_rad : float
        Errors of the final state against the goal (nan while unknown).
    """

    source: str
    index: int
    control_dt_ns: int
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    q_des: np.ndarray
    qd_des: np.ndarray
    rewards: np.ndarray
    observations: np.ndarray
    context: np.ndarray
    segments: tuple
    success: bool
    diverged: bool
    episode_return: float
    final_q: np.ndarray | None = None
    final_position_error_m: float = float("nan")
    final_rotation_error_rad: float = float("nan")

    @property
    def steps(self) -> int:
        """T, the number of executed control steps."""
        return int(self.q.shape[0])

    @property
    def times_ns(self) -> np.ndarray:
        """t_k of the recorded states, [T] int64 ns."""
        return np.arange(self.steps, dtype=np.int64) * int(self.control_dt_ns)


def _rows(table: dict, steps: int, what: str) -> list:
    missing = [k for k in range(steps) if k not in table]
    if missing:
        raise ValueError(f"{what}: steps {missing[:5]}{' ...' if len(missing) > 5 else ''} of {steps} missing")
    return [table[k] for k in range(steps)]


def assemble_trace(source: str, index: int, control_dt_ns: int, states: dict, commands: dict, desired: dict,
                   rewards: dict, observations: dict, segments: list, episode_return: float,
                   steps: int) -> EpisodeTrace:
    """Build an ``EpisodeTrace`` from per-step dictionaries keyed by the control step k.

    Parameters
    ----------
    states : {k: (q [7], qd [7])}
    commands : {k: tau [7]}
    desired : {k: (q_des [7], qd_des [7])}
    rewards : {k: trpl_ros.nodes.task_codec.StepReward}, the decoded task/reward of step k.
    observations : {k: (full [obs_dim], context [context_obs_dim])}
    segments : list of (times_ns [n], positions [n, 7], velocities [n, 7]), in order.
    steps : int
        Length T of the episode (the planner's record says it): every table must hold
        k = 0 .. T - 1, and the reward of step T - 1 must end the episode.

    Raises ValueError naming the first missing steps of any table.
    """
    steps = int(steps)
    if steps < 1:
        raise ValueError(f"steps: expected the episode's length (>= 1 control step), got {steps}")
    st = _rows(states, steps, "joint_states")
    de = _rows(desired, steps, "controller/desired_state")
    ob = _rows(observations, steps, "task/observation")
    rw = _rows(rewards, steps, "task/reward")
    last = rw[-1]
    if not last.ends_episode:
        raise ValueError(f"task/reward: step {steps - 1} does not end the episode ({last})")
    return EpisodeTrace(
        source=source, index=int(index), control_dt_ns=int(control_dt_ns),
        q=np.array([s[0] for s in st]), qd=np.array([s[1] for s in st]),
        tau=np.array(_rows(commands, steps, "joint_commands"), dtype=float),
        q_des=np.array([d[0] for d in de]), qd_des=np.array([d[1] for d in de]),
        rewards=np.array([r.reward for r in rw], dtype=float),
        observations=np.array([o[0] for o in ob]), context=np.asarray(ob[0][1], dtype=float),
        segments=tuple(segments), success=bool(last.success), diverged=bool(last.diverged),
        episode_return=float(episode_return),
    )


def _stamp(types, t_ns: int):
    return types["builtin_interfaces/msg/Time"](sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def _header(types, t_ns: int, frame_id: str):
    return types["std_msgs/msg/Header"](stamp=_stamp(types, t_ns), frame_id=frame_id)


def _joint_state(types, t_ns, frame, position, velocity=None, effort=None):
    empty = np.zeros(0)
    return types["sensor_msgs/msg/JointState"](
        header=_header(types, t_ns, frame), name=list(JOINT_NAMES),
        position=np.asarray(position, dtype=np.float64),
        velocity=empty if velocity is None else np.asarray(velocity, dtype=np.float64),
        effort=empty if effort is None else np.asarray(effort, dtype=np.float64))


def _tagged(types, label: str, data):
    data = np.asarray(data, dtype=np.float64)
    dim = types["std_msgs/msg/MultiArrayDimension"](label=label, size=int(data.size), stride=int(data.size))
    layout = types["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=0)
    return types["std_msgs/msg/Float64MultiArray"](layout=layout, data=data)


def _trajectory(types, times_ns, positions, velocities, frame):
    start = int(times_ns[0])
    points = []
    for t, p, v in zip(times_ns, positions, velocities):
        d = int(t) - start
        points.append(types["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=np.asarray(p, dtype=np.float64), velocities=np.asarray(v, dtype=np.float64),
            accelerations=np.zeros(0), effort=np.zeros(0),
            time_from_start=types["builtin_interfaces/msg/Duration"](sec=d // 1_000_000_000, nanosec=d % 1_000_000_000)))
    return types["trajectory_msgs/msg/JointTrajectory"](header=_header(types, start, frame),
                                                        joint_names=list(JOINT_NAMES), points=points)


def _point(types, t_ns, frame, xyz):
    x, y, z = (float(v) for v in xyz)
    return types["geometry_msgs/msg/PointStamped"](header=_header(types, t_ns, frame),
                                                   point=types["geometry_msgs/msg/Point"](x=x, y=y, z=z))


def _topic(source: str, name: str) -> str:
    return f"/{name}" if source in ("", "/") else f"{source.rstrip('/')}/{name}"


def trace_messages(trace: EpisodeTrace, sim_episode: int, rod_tip=None, goal=None):
    """The messages of one trace as (relative topic, type, episode time ns, message) in time order.

    ``rod_tip`` [T (+1), 3] and ``goal`` [T, 3] (m), when given, become ``demo/rod_tip`` and
    ``demo/goal``. ``sim_episode`` is the sim's episode id written in ``frame_id``.
    """
    from rosbags.typesys import Stores, get_typestore

    types = get_typestore(Stores.ROS2_JAZZY).types
    dt, frame, out = int(trace.control_dt_ns), f"episode:{int(sim_episode)}", []
    seg_by_start = {int(s[0][0]): s for s in trace.segments}
    for k in range(trace.steps):
        t = k * dt
        label = f"{frame}/step:{k}"
        prev_tau = trace.tau[k - 1] if k else np.zeros(7)
        obs = OBSERVATION.pack(TaskObservation(k, trace.observations[k], trace.context))
        out.append(("task/observation", "std_msgs/msg/Float64MultiArray", t, _tagged(types, label, obs)))
        out.append(("joint_states", "sensor_msgs/msg/JointState", t,
                    _joint_state(types, t, frame, trace.q[k], trace.qd[k], prev_tau)))
        if t in seg_by_start:
            times_ns, pos, vel = seg_by_start[t]
            out.append(("planner/joint_trajectory", "trajectory_msgs/msg/JointTrajectory", t,
                        _trajectory(types, times_ns, pos, vel, frame)))
        out.append(("controller/desired_state", "sensor_msgs/msg/JointState", t,
                    _joint_state(types, t, frame, trace.q_des[k], trace.qd_des[k])))
        out.append(("joint_commands", "sensor_msgs/msg/JointState", t,
                    _joint_state(types, t, frame, np.zeros(0), None, trace.tau[k])))
        if rod_tip is not None:
            out.append(("demo/rod_tip", "geometry_msgs/msg/PointStamped", t, _point(types, t, "world", rod_tip[k])))
        if goal is not None:
            out.append(("demo/goal", "geometry_msgs/msg/PointStamped", t, _point(types, t, "world", goal[k])))
        last = k == trace.steps - 1
        flags = REWARD.pack(StepReward(k, trace.rewards[k], last and not trace.diverged, False,
                                       last and trace.success, last and trace.diverged))
        out.append(("task/reward", "std_msgs/msg/Float64MultiArray", t + dt,
                    _tagged(types, label, flags)))
    if rod_tip is not None and len(rod_tip) > trace.steps:
        t = trace.steps * dt
        out.append(("demo/rod_tip", "geometry_msgs/msg/PointStamped", t, _point(types, t, "world", rod_tip[trace.steps])))
    return out


def _latched_qos():
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    never = QosTime(sec=0, nsec=0)
    return [Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, never, never,
                QosLiveliness.AUTOMATIC, never, False)]


def write_bag(path: str | Path, traces: list[EpisodeTrace], sim_episodes: list[int] | None = None,
              rod_tips: list | None = None, goals: list | None = None, goal_quats: list | None = None,
              boxes: list | None = None, scene: bool = True) -> Path:
    """Write ``traces`` as a rosbag2 bag (MCAP storage) in the new folder ``path``.

    ``sim_episodes`` [E] are the sim's episode ids (default 0..E-1); ``rod_tips`` / ``goals``
    [E] of per-trace arrays as in ``trace_messages``; ``goal_quats`` [E] of [T, 4] and ``boxes``
    [E] of [T (+1), 7] poses for the markers. ``scene`` adds the robot for viewers
    (``bag_scene``: robot_description, tf_static, tf, demo/markers). Returns the ``.mcap`` file
    written. Raises ValueError when ``path`` exists (rosbags never overwrites a bag).
    """
    from trpl_ros.cli.bag_scene import TRANSIENT_LOCAL_TOPICS, scene_messages

    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.errors import WriterError
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    path = Path(path)
    n = len(traces)
    sim_episodes = list(range(n)) if sim_episodes is None else list(sim_episodes)
    rod_tips = rod_tips or [None] * n
    goals = goals or [None] * n
    goal_quats = goal_quats or [None] * n
    boxes = boxes or [None] * n
    if not (len(sim_episodes) == len(rod_tips) == len(goals) == len(goal_quats) == len(boxes) == n):
        raise ValueError(f"sim_episodes, rod_tips, goals, goal_quats, boxes: expected {n} entries each (one per trace)")
    types = store.types
    try:
        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    except WriterError as err:
        raise ValueError(f"path: {err}") from None
    connections: dict[str, object] = {}
    offsets: dict[str, int] = {}
    with writer:
        for trace, ep, tip, goal, gq, box in zip(traces, sim_episodes, rod_tips, goals, goal_quats, boxes):
            first = trace.source not in offsets
            offset = offsets.get(trace.source, 0)
            messages = trace_messages(trace, ep, tip, goal)
            if scene:
                messages += scene_messages(types, _header, trace.q, trace.steps, int(trace.control_dt_ns), tip, goal,
                                           gq, box, first=first)
                messages.sort(key=lambda m: m[2])  # stable: each topic keeps its order
            for name, msgtype, t_ns, msg in messages:
                topic = _topic(trace.source, name)
                if topic not in connections:
                    qos = _latched_qos() if name in TRANSIENT_LOCAL_TOPICS else ()
                    connections[topic] = writer.add_connection(topic, msgtype, typestore=store,
                                                               offered_qos_profiles=qos)
                writer.write(connections[topic], offset + t_ns, store.serialize_cdr(msg, msgtype))
            offsets[trace.source] = offset + (trace.steps + 1) * int(trace.control_dt_ns)
    files = sorted(path.glob("*.mcap"))
    if len(files) != 1:
        raise RuntimeError(f"write_bag: expected one .mcap file in {path}, found {[f.name for f in files]}")
    return files[0]
