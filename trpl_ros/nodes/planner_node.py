"""planner_node: runs MP3 episodes through the sim and controller nodes.

Per episode i: sets the sim's ``reset_seed`` to [seed, i] (exactly as ``RolloutPool.run`` seeds
episode i) and calls ``sim/reset``. At every replanning step k (k = 0, k + replan_every, ...;
only k = 0 for MP3-BB) it takes the observation at t_k (context observation for MP3-BB),
draws weights with the learning core's ``SegmentSampler`` (mean weights when
``deterministic``), plans with ``plan_segment`` from the last desired state (or the measured
one) and publishes the segment on ``planner/joint_trajectory``. Rewards are summed per segment
by the function the rollout workers use (``sim.returns.segment_returns``); at the episode's end
one record goes to ``learner/episodes`` (safetensors bytes, msg_schemas/learner_episodes.yaml).
A segment the controller could not execute (non-finite knots, e.g. from overflowing weights) is
not published: the episode ends there, diverged, and the segment returns the task's
``diverged_reward``, exactly as an aborted segment in the workers.

The policy comes from ``policy_checkpoint`` (a checkpoint path, or the name of a shipped skill:
``trpl_ros.skills``, e.g. ``box_pushing_mp3``) or, when that is empty, from ``learner/policy``; a new policy is swapped in between episodes, never during one. With a policy
key (``policy_key_file`` or ``$TRPL_POLICY_KEY_FILE``, see ``policy_auth``) only payloads signed
with that key are installed; unsigned or wrongly signed ones are refused (one throttled line,
counted, the counts printed at exit). The learner
topics live in ``learner_ns`` (default the root), not in the stack's namespace, so the stacks
/env0, /env1, ... all feed one learner; records carry the stack's namespace as ``source``.

Rewards come per step on task/reward or, from a sim with ``planner_feed: segment``, several
steps at a time on task/rewards; both feed the same episode.

Faults: when a new reader matches planner/joint_trajectory mid-episode (a restarted
controller) the running episode's last segment is published again, so the new controller can
answer the state the sim keeps resending and the episode resumes unchanged. An episode with no
task/reward for ``episode_timeout_s`` after its first one (the sim ended it as stalled) is
dropped without a record; the next episode starts.
"""

from __future__ import annotations

import json
import time

import numpy as np
import torch
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.duration import Duration
from rclpy.node import Node
from std_msgs.msg import UInt8MultiArray
from std_srvs.srv import Trigger

from trpl_ros.learning.algorithms.mp3 import SegmentSampler
from trpl_ros.learning.checkpoint import CheckpointError, read_meta
from trpl_ros.learning.mp3_skill import load_skill
from trpl_ros.nodes import cdr, common, convert, policy_auth
from trpl_ros.nodes.contract import joint_names
from trpl_ros.nodes.episode_record import encode_episode
from trpl_ros.nodes.task_codec import OBSERVATION, REWARD, REWARDS
from trpl_ros.sim.planning import observation_with_desired, plan_segment, segment_length
from trpl_ros.sim.returns import segment_returns
from trpl_ros.sim.tasks import make_task
from trpl_ros.skills import resolve as resolve_skill

MAX_AHEAD_OF_POLICY = 50
"""Records published since the last accepted learner/policy up to which the next episode starts
at once (not at the start timer's tick): half the records' writer history of 100, so a learner
that died leaves room for 10 s of paced records (5 per s) before a restarted one must be back."""
REWARD_DEPTH = 10_000
"""Reader history of task/reward: every step's reward must arrive or the episode is dropped. A
black-box policy sends its one segment at step 0 and the lockstep sim + controller then run the
whole episode without waiting for the planner, so its rewards can pile up behind the planner's
executor (with the events executor the sim ran a 150-step reach episode faster than the planner
read it and the contract's depth of 100 overwrote steps 35 on: the demo waited for that episode
forever). 10,000 steps cover a 10 s episode at 1 kHz."""

DEFAULTS = {
    "policy_checkpoint": "",   # checkpoint path or shipped skill name; empty = wait for learner/policy
    "policy_key_file": "",     # HMAC key of learner/policy; empty = $TRPL_POLICY_KEY_FILE; neither = unsigned accepted
    "episodes": 1,             # episodes to run, then exit (0 = run until stopped)
    "seed": 0,                 # episode i resets with default_rng([seed, i]); weights from torch seed
    "deterministic": False,    # mean weights (evaluation) instead of samples
    "sim_node": "sim_node",    # name of the sim node in this namespace (for its set_parameters)
    "source": "",              # label of this stack in episode records; default the namespace
    "learner_ns": "/",         # namespace of the learner: learner/episodes and learner/policy are
                               # <learner_ns>/learner/..., shared by all stacks (/env0, /env1, ...)
    "linger_s": 3.0,           # after the last episode: wait at most this long for its record to be acknowledged
    "torch_threads": 1,        # intra-op threads of the policy; >1 only adds sync cost for these small nets
    "executor": "single",
    "log_episodes": True,       # one info line per recorded episode (~2 ms each: rclpy inspects the
                                # caller; training stacks turn it off)
    "episode_timeout_s": 30.0,  # drop a started episode (no record) after this long without a task/reward; 0 = never
    "min_trajectory_subscribers": 1,  # episodes wait until planner/joint_trajectory has this many
                                      # readers (the controller; +1 for a recorder that must see every segment)
}


class PlannerNode(Node):
    def __init__(self):
        super().__init__("planner_node")
        self.p = common.params(self, DEFAULTS)
        self.executor_kind = self.p["executor"]
        torch.set_num_threads(int(self.p["torch_threads"]))
        self.names = joint_names()
        self.source = self.p["source"] or self.get_namespace()
        self.warn = convert.ThrottledLog(self.get_logger().warning)
        self.info = convert.ThrottledLog(self.get_logger().info, period_s=5.0)
        self.generator = torch.Generator().manual_seed(int(self.p["seed"]))
        self.skill = None
        self.version = -1
        self.pending_policy: tuple | None = None  # (skill, task, version) checked, waiting for the episode's end
        self.policy_key = policy_auth.load_key(self.p["policy_key_file"])
        self.policy_counts = {"accepted": 0, "older": 0, policy_auth.UNSIGNED: 0, policy_auth.BAD_SIGNATURE: 0,
                              "invalid": 0}
        self.refused = common.Refusals()
        self.index = 0                # episodes started by this planner
        self.sequence = 0             # records published
        self.episode = None           # the sim's episode id of the running episode
        self.busy = False
        self.done_at: float | None = None
        self.latency_s: list[float] = []
        self.outcomes: list[tuple[bool, float]] = []  # (success, return) of each recorded episode
        self.last_traj = None         # the running episode's last segment (republished to a new reader)
        self.traj_readers = 0
        self.since_policy = 0         # records published since the last accepted learner/policy
        self.progress_at = 0.0        # wall time of the running episode's reset or last task/reward

        self.pub_traj = common.publisher(self, "planner/joint_trajectory")
        self.pub_rec = common.publisher(self, "learner/episodes",
                                        common.learner_topic(self.p["learner_ns"], "learner/episodes"))
        common.subscription(self, "task/observation", self.on_obs)
        common.subscription(self, "task/reward", self.on_reward, depth=REWARD_DEPTH)
        common.subscription(self, "task/rewards", self.on_rewards)  # a sim with planner_feed: segment
        common.subscription(self, "joint_states", self.on_state)
        common.subscription(self, "learner/policy", self.on_policy,
                            common.learner_topic(self.p["learner_ns"], "learner/policy"))
        self.cli_reset = common.client(self, "sim/reset")
        self.cli_params = self.create_client(SetParameters, f"{self.p['sim_node']}/set_parameters")

        if self.p["policy_checkpoint"]:
            try:
                path = resolve_skill(self.p["policy_checkpoint"])
                skill = load_skill(path)
                _warm_up(skill, _skill_task(skill), self.names)
                self._install(skill, _skill_task(skill), "checkpoint", int(read_meta(path).get("iteration", 0)))
            except CheckpointError as err:
                raise ValueError(f"policy_checkpoint: {err}") from None
        self.create_timer(0.2, self._maybe_start)
        common.stats_service(self, self.snapshot, rate_of="state.index")

    def snapshot(self) -> dict:
        return {"policy_counts": self.policy_counts, "refused": self.refused, "state": {
            "version": self.version, "busy": self.busy, "index": self.index, "sequence": self.sequence,
            "episode": self.episode, "pending_policy": self.pending_policy is not None}}

    def close(self) -> None:
        print(f"planner_node stats: {json.dumps(self.snapshot())}", flush=True)
        if not self.p["policy_checkpoint"]:
            print(f"planner_node policy counts: {json.dumps(self.policy_counts)}", flush=True)
        if self.latency_s:
            lat = np.array(self.latency_s) * 1e3
            print(f"planner_node replanning latency ms: p50 {np.percentile(lat, 50):.3f} "
                  f"p99 {np.percentile(lat, 99):.3f} over {lat.size}", flush=True)

    # ---- policy --------------------------------------------------------------------------

    def _install(self, skill, task, where: str, version: int) -> None:
        self.skill, self.task = skill, task
        self.version = int(version)
        m = skill.meta
        self.get_logger().info(f"policy version {self.version} loaded from {where} (task {m['task']}, "
                               f"replan_every {m['replan_every']})")

    def on_policy(self, msg: UInt8MultiArray) -> None:
        if self.p["policy_checkpoint"]:
            return
        data, refused = policy_auth.verify(bytes(msg.data), self.policy_key)
        if refused is not None:
            self.policy_counts[refused] += 1
            self.refused.add("learner/policy")
            why = "no signature" if refused == policy_auth.UNSIGNED else "signature does not match the stack's key"
            self.warn(f"policy_refused:{refused}", f"learner/policy: {why}; policy refused, keeping version "
                      f"{self.version} ({self.policy_counts[refused]} {refused} so far)")
            return
        try:
            # Everything an install does, here: a payload that passes load_skill can still name
            # an unknown task, carry a non-integer iteration or fail its first replanning pass.
            skill, task, version = prepare_policy(data, self.names)
        except POLICY_ERRORS as err:
            self.policy_counts["invalid"] += 1
            self.refused.add("learner/policy")
            self.warn(f"learner/policy: {type(err).__name__}: {str(err)[:200]}; policy ignored, keeping "
                      f"version {self.version}")
            return
        newest = self.pending_policy[2] if self.pending_policy is not None else self.version
        if version < newest:
            # A learner only goes forward (a resumed one publishes its checkpoint's version, which
            # is at least what it had published). An older version is a late delivery of a dead
            # learner's history (seen after a kill -9 and resume), never an update.
            self.policy_counts["older"] += 1
            self.refused.add("learner/policy")
            self.warn("policy_older", f"learner/policy: version {version} is older than version {newest} held; "
                      "policy refused (a learner started from an older checkpoint needs its planners restarted)")
            return
        self.policy_counts["accepted"] += 1
        self.since_policy = 0
        if self.busy:
            self.pending_policy = (skill, task, version)  # hot reload between episodes, never mid-episode
            return
        # Installed now, between episodes: one held for the episode's end is older, so it goes.
        self.pending_policy = None
        self._install(skill, task, "learner/policy", version)

    # ---- episodes ------------------------------------------------------------------------

    def _watch_episode(self) -> None:
        readers = self.pub_traj.get_subscription_count()
        if readers > self.traj_readers and self.last_traj is not None:
            self.pub_traj.publish(self.last_traj)
            self.get_logger().info(f"planner/joint_trajectory: new reader mid-episode {self.episode}; "
                                   "last segment published again so it can resume the episode")
        self.traj_readers = readers
        timeout = float(self.p["episode_timeout_s"])
        if timeout > 0 and self.ep["rewards"] and time.monotonic() - self.progress_at > timeout:
            self.get_logger().error(
                f"episode {self.ep['index']} (sim episode {self.episode}): no task/reward for {timeout:g} s "
                "(sim ended it as stalled? controller gone?); episode dropped, no record; next episode starts")
            self.ep["done"] = True
            self.busy = False
            self.episode = self.last_traj = None

    def _maybe_start(self) -> None:
        if self.busy and self.episode is not None:
            self._watch_episode()
        if self.busy or self.skill is None:
            return
        if self.p["episodes"] and self.index >= self.p["episodes"]:
            # Exiting right after the last publish can lose the record (a reader that matched
            # late, or acks in flight): linger until it is acknowledged, at most linger_s.
            if self.done_at is None:
                self.done_at = time.monotonic()
                self.get_logger().info(f"all {self.index} episodes done{self._outcome_summary()}")
            delivered = (self.pub_rec.get_subscription_count() > 0
                         and self.pub_rec.wait_for_all_acked(Duration(seconds=0)))
            if delivered or time.monotonic() - self.done_at > self.p["linger_s"]:
                raise SystemExit(0)
            return
        if not (self.cli_reset.service_is_ready() and self.cli_params.service_is_ready()):
            return
        if self.pub_traj.get_subscription_count() < int(self.p["min_trajectory_subscribers"]):
            # A segment published before the controller's subscription matched would be lost
            # (volatile), and in lockstep the controller waits for it forever.
            self.info("no_controller", f"planner/joint_trajectory: fewer than {self.p['min_trajectory_subscribers']} "
                      "subscribers (controller, recorders) yet; episode waits")
            return
        if self.pending_policy is not None:
            (skill, task, version), self.pending_policy = self.pending_policy, None
            self._install(skill, task, "learner/policy", version)
        self.busy = True
        m = self.skill.meta
        self.ep = {
            "index": self.index, "version": self.version, "obs": {}, "states": {}, "rewards": {},
            "next_plan": 0, "last_des": None, "starts": [], "done": False, "aborted_at": None,
            "sampler": SegmentSampler(self.skill.policy, m["horizon"], m["replan_every"], m["append_phase"],
                                      None if self.p["deterministic"] else self.generator,
                                      bool(self.p["deterministic"])),
        }
        self.index += 1
        seed = Parameter(name="reset_seed", value=ParameterValue(
            type=ParameterType.PARAMETER_INTEGER_ARRAY, integer_array_value=[int(self.p["seed"]), self.ep["index"]]))
        self.cli_params.call_async(SetParameters.Request(parameters=[seed])).add_done_callback(self._after_params)

    def _after_params(self, future) -> None:
        self.cli_reset.call_async(Trigger.Request()).add_done_callback(self._after_reset)

    def _after_reset(self, future) -> None:
        reply = future.result()
        if not reply.success:
            self.get_logger().error(f"sim/reset refused: {reply.message}; retrying")
            self.busy = False
            self.index -= 1
            return
        self.episode = convert.parse_episode(reply.message, "sim/reset", "")
        self.progress_at = time.monotonic()
        self.traj_readers = self.pub_traj.get_subscription_count()
        for k in sorted(set(self.ep["obs"]) & set(self.ep["states"])):
            self._try_plan(k)

    def on_obs(self, msg) -> None:
        try:
            episode, obs = OBSERVATION.decode(msg, "observation ignored")
        except convert.Rejected as err:
            self.refused.add("task/observation")
            self.warn(str(err))
            return
        if not self.busy or (self.episode is not None and episode != self.episode):
            return
        self.ep["obs"][obs.step] = (episode, obs.observation, obs.context)
        self._try_plan(obs.step)

    def on_state(self, msg) -> None:
        try:
            s = convert.read_joint_state(msg, "joint_states", self.names, action="state ignored")
        except convert.Rejected as err:
            self.refused.add("joint_states")
            self.warn(str(err))
            return
        if not self.busy or (self.episode is not None and s.episode != self.episode):
            return
        self.ep["states"][s.stamp_ns // self.task.control_dt_ns] = (s.episode, s.position, s.velocity)
        self._try_plan(s.stamp_ns // self.task.control_dt_ns)

    def _try_plan(self, k: int) -> None:
        ep = self.ep
        if self.episode is None or ep["done"] or k != ep["next_plan"] or k not in ep["obs"] or k not in ep["states"]:
            return
        if ep["obs"][k][0] != self.episode or ep["states"][k][0] != self.episode:
            return
        t0 = time.perf_counter()
        m = self.skill.meta
        _, full, context = ep["obs"][k]
        _, q, qd = ep["states"][k]
        if m["condition_on_desired"] and ep["last_des"] is not None:
            q_b, qd_b = ep["last_des"]
        else:
            q_b, qd_b = q, qd
        x = (context if m["use_context"] else
             observation_with_desired(full, q_b, qd_b, bool(m.get("observe_desired", False))))[None]
        weights = ep["sampler"](x)
        steps = segment_length(k, m["replan_every"], m["horizon"])
        seg = plan_segment(self.skill.mp, weights, k, q_b[None], qd_b[None], self.task, steps)
        ep["starts"].append(k)
        try:
            seg.sampler(0)  # the knots the controller will sample: the workers' check of a segment
        except (ValueError, FloatingPointError) as error:
            self.get_logger().error(f"episode {ep['index']} (sim episode {self.episode}): the segment planned at "
                                    f"step {k} cannot be executed ({error}); not published, the episode ends "
                                    f"diverged with the task's diverged_reward")
            ep["aborted_at"] = k
            self._finish_aborted()
            return
        self.last_traj = cdr.trajectory_bytes(seg.times_ns, seg.positions[0], seg.velocities[0],
                                              self.episode, self.names)
        self.pub_traj.publish(self.last_traj)
        self.latency_s.append(time.perf_counter() - t0)
        ep["last_des"] = (seg.positions[0, -1].copy(), seg.velocities[0, -1].copy())
        ep["next_plan"] = k + steps

    def on_reward(self, msg) -> None:
        try:
            episode, reward = REWARD.decode(msg, "reward ignored")
        except convert.Rejected as err:
            self.refused.add("task/reward")
            self.warn(str(err))
            return
        self._take_reward(episode, reward)

    def on_rewards(self, msg) -> None:
        try:
            episode, rewards = REWARDS.decode(msg, "rewards ignored")
        except convert.Rejected as err:
            self.refused.add("task/rewards")
            self.warn(str(err))
            return
        self._take_rewards(episode, rewards)

    def _take_reward(self, episode: int, reward) -> None:
        if not self.busy or episode != self.episode or self.ep["done"]:
            return
        self.ep["rewards"][reward.step] = reward
        self.progress_at = time.monotonic()
        if reward.ends_episode:
            self._finish(reward.step)
        elif self.ep["aborted_at"] is not None:
            self._finish_aborted()

    def _take_rewards(self, episode: int, rewards) -> None:
        """A segment's rewards in step order: what ``_take_reward`` of each does, in one pass."""
        if not self.busy or episode != self.episode or self.ep["done"]:
            return
        if self.ep["aborted_at"] is not None:  # rare: the abort ends the episode at its own step
            for reward in rewards:
                self._take_reward(episode, reward)
            return
        store = self.ep["rewards"]
        for reward in rewards:
            store[reward.step] = reward
            if reward.ends_episode:
                self.progress_at = time.monotonic()
                self._finish(reward.step)
                return  # the episode is over: later rewards are not its own
        self.progress_at = time.monotonic()

    def _finish_aborted(self) -> None:
        """End an aborted episode once the rewards of the steps before the abort are all in (the
        sim publishes the reward of step k - 1 after the state of step k)."""
        k = self.ep["aborted_at"]
        if all(j in self.ep["rewards"] for j in range(k)):
            self._finish(k - 1, aborted=True)

    def _finish(self, last_k: int, aborted: bool = False) -> None:
        ep = self.ep
        missing = [k for k in range(last_k + 1) if k not in ep["rewards"]]
        if missing:
            self.get_logger().error(f"episode {self.episode}: rewards of steps {missing[:5]} missing; episode dropped")
        else:
            rewards = np.array([ep["rewards"][k].reward for k in range(last_k + 1)], dtype=float)
            seg_returns = segment_returns(rewards, ep["starts"], aborted, self.task.diverged_reward)
            total = 0.0  # segments added in order, as the workers add them
            for r in seg_returns:
                total += r
            final = None if aborted else ep["rewards"][last_k]
            meta = {"source": self.source, "sequence": self.sequence, "policy_version": ep["version"],
                    "episode_index": ep["index"], "episode_return": total, "steps": last_k + 1,
                    "success": bool(final is not None and final.success),
                    "diverged": bool(final is None or final.diverged),
                    "deterministic": bool(self.p["deterministic"]),
                    "final_position_error_m": None if final is None else final.final_position_error_m,
                    "final_rotation_error_rad": None if final is None else final.final_rotation_error_rad}
            self.pub_rec.publish(UInt8MultiArray(data=encode_episode(ep["sampler"].records, ep["starts"],
                                                                     seg_returns, meta)))
            self.sequence += 1
            self.since_policy += 1
            self.outcomes.append((meta["success"], float(total)))
            if self.p["log_episodes"]:
                self.get_logger().info(f"episode {ep['index']} (sim episode {self.episode}) done: return "
                                       f"{float(total)!r}, policy version {ep['version']}, sequence {meta['sequence']}")
        ep["done"] = True
        self.busy = False
        self.episode = self.last_traj = None
        # While the learner answers with new policies, the next episode starts now, not at the
        # next 0.2 s tick of the start timer: a 100-step box-pushing episode runs in ~0.1 s
        # through a composed stack, and waiting for the tick left the stack idle about half the
        # time (topic training, bench_nodes.py). With no reader of the records, or more than
        # MAX_AHEAD_OF_POLICY records since the last policy (a killed learner stays matched until
        # its lease ends), the tick paces the stack as before, so the records waiting for a
        # restarted learner in the writer's history (depth 100) are not overwritten before it is
        # back (test_node_faults: 121 lost when every start was at once). (After the last
        # episode the timer lingers for the record's acks and exits, outside any callback.)
        if (self.pub_rec.get_subscription_count() > 0 and self.since_policy < MAX_AHEAD_OF_POLICY
                and not (self.p["episodes"] and self.index >= self.p["episodes"])):
            self._maybe_start()

    def _outcome_summary(self) -> str:
        if not self.outcomes:
            return ""
        wins = sum(ok for ok, _ in self.outcomes)
        n = len(self.outcomes)
        mean = float(np.mean([r for _, r in self.outcomes]))
        return f": success {wins}/{n} ({wins / n:.2f}), mean return {mean:.6g}"


POLICY_ERRORS = (CheckpointError, ValueError, KeyError, TypeError, AttributeError, IndexError, RuntimeError)
"""What a well-signed but malformed policy payload raises on its way to an install."""


def payload_version(data: bytes) -> int:
    """The policy version (trainer iteration) in a payload that ``load_skill`` already accepted;
    ValueError when it is not an integer."""
    n = int.from_bytes(data[:8], "little")
    version = json.loads(json.loads(data[8:8 + n])["__metadata__"]["trpl_ros"]).get("iteration", 0)
    if not isinstance(version, int) or isinstance(version, bool):
        raise ValueError(f"policy metadata: iteration {version!r} is not an integer")
    return version


def prepare_policy(data: bytes, names) -> tuple:
    """(skill, task, version) of a verified ``learner/policy`` payload, after one dry replanning
    pass; raises one of ``POLICY_ERRORS`` when anything about it is unusable."""
    skill = load_skill(data)
    version = payload_version(data)
    task = _skill_task(skill)
    _warm_up(skill, task, names)
    return skill, task, version


def _skill_task(skill):
    m = skill.meta
    return make_task(m["task"], **m["task_overrides"])


def _warm_up(skill, task, names) -> None:
    """One replanning pass on dummy inputs with the mean weights (no random numbers drawn, so
    episodes are unchanged): first-call costs of torch and the primitive stay out of episodes,
    and a policy that cannot plan is found before it is installed."""
    m = skill.meta
    obs = np.zeros((1, skill.policy.obs_dim - int(m["append_phase"])))
    weights = skill.act(obs, 0)
    seg = plan_segment(skill.mp, weights, 0, np.zeros((1, 7)), np.zeros((1, 7)), task,
                       segment_length(0, m["replan_every"], m["horizon"]))
    cdr.trajectory_bytes(seg.times_ns, seg.positions[0], seg.velocities[0], 0, names)


def main(args=None) -> int:
    try:
        return common.run(PlannerNode, args)
    except SystemExit as done:
        return int(done.code or 0)


if __name__ == "__main__":
    raise SystemExit(main())
