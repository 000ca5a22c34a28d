"""controller_node: PD + gravity control that answers every joint state with one torque command.

Per joint state (q, qd) at t_k of episode n it computes (``control.tracker.SegmentTracker``, the
code sim_node runs inside its loop with ``control: composed``), exactly as the in-process rollout
does, ``q_des, qd_des = sampler.sample(t_k)`` and ``tau = controller.torque(q, qd, q_des, qd_des)``,
where the sampler is the latest ``planner/joint_trajectory`` segment of episode n that starts
at or before t_k. Without a segment it holds the pose it saw first in the episode; after the
last segment's end, that segment's last knot. So with sim_node's default (``mode: driver``) the
pair holds the arm before, between and after episodes.

With ``require_trajectory`` (lockstep with a planner) it answers t_k only once it holds a segment
with start <= t_k < end, so at a replanning instant it waits for the planner's new segment and
the episode is deterministic. Subscribes: joint_states, planner/joint_trajectory. Publishes:
joint_commands, controller/desired_state, controller/tracking_error.
"""

from __future__ import annotations

import json

from rclpy.node import Node

from trpl_ros.nodes import cdr, common, convert, tracking
from trpl_ros.nodes.contract import joint_names

DEFAULTS = {
    "task": "reach_dense",
    "task_overrides": "{}",      # JSON object, as the sim node's
    **tracking.DEFAULTS,
    "executor": "events",       # or single (twice the CPU per lockstep round trip: docs/nodes.md)
}


class ControllerNode(Node):
    def __init__(self):
        super().__init__("controller_node")
        self.p = common.params(self, DEFAULTS)
        self.executor_kind = self.p["executor"]
        self.names = joint_names()
        self.tracker = tracking.make_tracker(self.p)
        self.warn = convert.ThrottledLog(self.get_logger().warning)

        self.pending: convert.JointSample | None = None  # a state waiting for its segment
        self.state_order = convert.StampOrder()
        self.answered = 0
        self.refused = common.Refusals()

        self.pub_cmd = common.publisher(self, "joint_commands")
        self.cmd_out = convert.JointStateOut(self.names)
        self.diagnostics = tracking.TrackingDiagnostics(self, self.names)
        common.subscription(self, "joint_states", self.on_state)
        common.subscription(self, "planner/joint_trajectory", self.on_trajectory, raw=True)
        common.stats_service(self, self.snapshot, rate_of="answered")

    def close(self) -> None:
        print(f"controller_node stats: {json.dumps({'answered': self.answered, 'refused': self.refused})}",
              flush=True)

    def snapshot(self) -> dict:
        t = self.tracker
        return {"answered": self.answered, "refused": self.refused, "state": {
            "episode": t.episode, "last_state": self.state_order.last,
            "pending": None if self.pending is None else self.pending.stamp_ns,
            "segment": None if t.span_ns is None else [t.episode, *t.span_ns],
            "future": len(t.future)}}

    # ---- inputs --------------------------------------------------------------------------

    def on_state(self, msg) -> None:
        try:
            s = convert.read_joint_state(msg, "joint_states", self.names, action="state not answered")
            # A repeated stamp is the sim resending a state whose answer may have been lost; the
            # answer is a pure function of (state, segment), so answering again is safe.
            self.state_order.check(s.episode, s.stamp_ns, "joint_states", "state not answered",
                                   allow_equal=True)
        except convert.Rejected as err:
            self.refused.add("joint_states")
            self.warn(str(err))
            return
        if s.episode != self.tracker.episode:
            self.pending = None
            self.tracker.start_episode(s.episode, s.position, s.velocity)
        if self.p["require_trajectory"] and not self.tracker.covers(s.stamp_ns):
            self.pending = s
            return
        self._answer(s)

    def on_trajectory(self, msg) -> None:
        try:
            seg = cdr.read_trajectory_bytes(msg, "planner/joint_trajectory", self.names)
        except convert.Rejected as err:
            self.refused.add("planner/joint_trajectory")
            self.warn(str(err))
            return
        if not tracking.offer_segment(self, self.tracker, seg):
            return
        if self.pending is not None and self.tracker.covers(self.pending.stamp_ns):
            s, self.pending = self.pending, None
            self._answer(s)

    # ---- logic ---------------------------------------------------------------------------

    def _answer(self, s: convert.JointSample) -> None:
        tau, q_des, qd_des = self.tracker.command(s.stamp_ns, s.position, s.velocity)
        self.pub_cmd.publish(self.cmd_out.fill(s.stamp_ns, s.episode, effort=tau))
        self.answered += 1
        if self.p["publish_diagnostics"]:
            self.diagnostics.publish(s.stamp_ns, s.episode, s.position, s.velocity, q_des, qd_des)


def main(args=None) -> int:
    return common.run(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
