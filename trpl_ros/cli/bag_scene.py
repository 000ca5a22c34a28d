"""The robot in the bag: ``/robot_description``, ``/tf_static``, ``/tf`` and scene markers.

A bag of joint states alone shows no robot in Foxglove or RViz. ``write_bag`` adds, per stack:

- ``robot_description`` (std_msgs/msg/String, offered transient_local like robot_state_publisher):
  the URDF of ``trpl_ros.robot.urdf``, once at t = 0;
- ``tf_static`` (tf2_msgs/msg/TFMessage, transient_local): the fixed joints (world -> link0,
  link7 -> rod, rod -> rod_tip), once at t = 0;
- ``tf`` (tf2_msgs/msg/TFMessage): parent -> child of every revolute joint at every control
  step, from forward kinematics of the URDF at the recorded joint positions (rosbags' type store
  writes tf2_msgs even though no tf2_msgs wheel exists for rclpy here);
- ``demo/markers`` (visualization_msgs/msg/MarkerArray): the goal (box-pushing goal as a
  translucent box with its yaw, reach goal as a sphere), the box and the rod tip, every step.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from functools import lru_cache

import numpy as np
import pinocchio

from trpl_ros.robot.panda import BOX_HALF_M, WORLD_FRAME
from trpl_ros.robot.urdf import panda_urdf

TRANSIENT_LOCAL_TOPICS = ("robot_description", "tf_static")
"""Topics a late-joining viewer must still get: offered with durability transient_local."""


@lru_cache(maxsize=1)
def _urdf():
    text = panda_urdf()
    model = pinocchio.buildModelFromXML(text)
    joints = [(j.get("type"), j.find("parent").get("link"), j.find("child").get("link"))
              for j in ET.fromstring(text).iter("joint")]
    return text, model, joints


def link_transforms(q: np.ndarray) -> list[tuple[str, str, str, np.ndarray, np.ndarray]]:
    """(joint type, parent, child, translation [3] m, quaternion [4] (x, y, z, w)) of every URDF
    joint at joint positions ``q`` [7] rad: the child link's pose in its parent link's frame."""
    _, model, joints = _urdf()
    data = model.createData()
    pinocchio.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
    out = []
    for kind, parent, child in joints:
        rel = data.oMf[model.getFrameId(parent)].actInv(data.oMf[model.getFrameId(child)])
        out.append((kind, parent, child, rel.translation.copy(), pinocchio.Quaternion(rel.rotation).coeffs().copy()))
    return out


def _transform(types, t_ns, parent, child, xyz, quat_xyzw, header):
    T = types["geometry_msgs/msg/Transform"](
        translation=types["geometry_msgs/msg/Vector3"](x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
        rotation=types["geometry_msgs/msg/Quaternion"](x=float(quat_xyzw[0]), y=float(quat_xyzw[1]),
                                                       z=float(quat_xyzw[2]), w=float(quat_xyzw[3])))
    return types["geometry_msgs/msg/TransformStamped"](header=header(types, t_ns, parent), child_frame_id=child,
                                                       transform=T)


def _marker(types, t_ns, header, ns, kind, pos, quat_wxyz, scale, rgba):
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=float(pos[0]), y=float(pos[1]), z=float(pos[2])),
        orientation=types["geometry_msgs/msg/Quaternion"](w=float(quat_wxyz[0]), x=float(quat_wxyz[1]),
                                                          y=float(quat_wxyz[2]), z=float(quat_wxyz[3])))
    M = types["visualization_msgs/msg/Marker"]
    dur = types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0)
    return M(header=header(types, t_ns, WORLD_FRAME), ns=ns, id=0, type=kind, action=M.ADD, pose=pose,
             scale=types["geometry_msgs/msg/Vector3"](x=float(scale[0]), y=float(scale[1]), z=float(scale[2])),
             color=types["std_msgs/msg/ColorRGBA"](r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
             lifetime=dur, frame_locked=False, points=[], colors=[], texture_resource="",
             texture=types["sensor_msgs/msg/CompressedImage"](header=header(types, 0, ""), format="", data=np.zeros(0, np.uint8)),
             uv_coordinates=[], text="", mesh_resource="",
             mesh_file=types["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
             mesh_use_embedded_materials=False)


def scene_messages(types, header, q: np.ndarray, steps: int, dt_ns: int, rod_tip=None, goal=None,
                   goal_quat=None, box_pose=None, first: bool = True):
    """(relative topic, type, time ns, message) of one episode's scene topics (module docstring).

    ``q`` [T (+1), 7] rad, ``rod_tip`` [T (+1), 3] m, ``goal`` [T, 3] m, ``goal_quat`` [T, 4]
    (w, x, y, z; box pushing), ``box_pose`` [T (+1), 7] (position, (w, x, y, z)); ``first``: also
    the once-per-bag ``robot_description`` and ``tf_static``.
    """
    text, _, _ = _urdf()
    out = []
    if first:
        out.append(("robot_description", "std_msgs/msg/String", 0, types["std_msgs/msg/String"](data=text)))
        static = [_transform(types, 0, p, c, xyz, quat, header)
                  for kind, p, c, xyz, quat in link_transforms(q[0]) if kind == "fixed"]
        out.append(("tf_static", "tf2_msgs/msg/TFMessage", 0, types["tf2_msgs/msg/TFMessage"](transforms=static)))
    M = types["visualization_msgs/msg/Marker"]
    for k in range(min(steps + 1, len(q))):
        t = k * dt_ns
        moving = [_transform(types, t, p, c, xyz, quat, header)
                  for kind, p, c, xyz, quat in link_transforms(q[k]) if kind != "fixed"]
        out.append(("tf", "tf2_msgs/msg/TFMessage", t, types["tf2_msgs/msg/TFMessage"](transforms=moving)))
        markers = []
        if goal is not None:
            g = goal[min(k, len(goal) - 1)]
            if goal_quat is not None:
                gq = goal_quat[min(k, len(goal_quat) - 1)]
                markers.append(_marker(types, t, header, "goal", M.CUBE, g, gq, 2 * np.array(BOX_HALF_M),
                                       (0.0, 0.8, 0.0, 0.4)))
            else:
                markers.append(_marker(types, t, header, "goal", M.SPHERE, g, (1, 0, 0, 0), (0.04,) * 3,
                                       (0.0, 0.8, 0.0, 0.6)))
        if box_pose is not None:
            b = box_pose[min(k, len(box_pose) - 1)]
            markers.append(_marker(types, t, header, "box", M.CUBE, b[:3], b[3:], 2 * np.array(BOX_HALF_M),
                                   (0.8, 0.1, 0.1, 1.0)))
        if rod_tip is not None and k < len(rod_tip):
            markers.append(_marker(types, t, header, "rod_tip", M.SPHERE, rod_tip[k], (1, 0, 0, 0), (0.02,) * 3,
                                   (1.0, 0.2, 0.2, 1.0)))
        if markers:
            out.append(("demo/markers", "visualization_msgs/msg/MarkerArray", t,
                        types["visualization_msgs/msg/MarkerArray"](markers=markers)))
    return out
