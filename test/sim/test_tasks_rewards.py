"""Task rewards, success and context sampling on hand-built states (no physics)."""

import math

import numpy as np
import pytest

from trpl_ros.robot import Q_MAX, Q_MIN, QD_MAX, ROD_DOWN_ROT
from trpl_ros.sim.tasks import TASK_NAMES, GoalSchedule, Goal, Readings, make_task, rewards
from trpl_ros.sim.tasks import box_pushing, reach


def _rot_x(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _box_readings(tip=(0.4, 0.3, 0.03), rod_rot=ROD_DOWN_ROT, box_quat=(1.0, 0.0, 0.0, 0.0)):
    q = 0.5 * (Q_MIN + Q_MAX)
    q[0] = Q_MAX[0] + 0.1  # 0.1 rad over the upper limit
    q[3] = Q_MIN[3] - 0.05  # 0.05 rad under the lower limit
    qd = np.zeros(7)
    qd[1] = QD_MAX[1] + 0.2
    qd[2] = -(QD_MAX[2] + 0.3)
    qd[4] = 1.0  # within the limit
    return Readings(
        q=q, qd=qd, tau_policy=np.array([1.0, 2.0, 0, 0, 0, 0, 0]), rod_tip_pos=np.array(tip),
        rod_rot=np.asarray(rod_rot), box_pos=np.array([0.4, 0.3, 0.0]), box_quat=np.array(box_quat),
    )


def _batch(readings):
    """A Readings with a leading time axis of one."""
    return Readings(*(None if v is None else np.asarray(v)[None] for v in (
        readings.q, readings.qd, readings.tau_policy, readings.rod_tip_pos, readings.rod_rot,
        readings.box_pos, readings.box_quat)))


GOAL = Goal(np.array([0.4, 0.0, 0.0]), rewards.yaw_quaternion(math.pi / 2))
J = -(0.1 + 0.05 + 0.2 + 0.3)
SPEED = math.sqrt((QD_MAX[1] + 0.2) ** 2 + (QD_MAX[2] + 0.3) ** 2 + 1.0)


def _reward(task, readings, goal, step):
    r, terms = task.step_rewards(_batch(readings), goal.pos[None], goal.quat[None], np.array([step]))
    assert math.isclose(float(r[0]), sum(float(v[0]) for v in terms.values()), abs_tol=1e-12)
    return float(r[0]), {k: float(v[0]) for k, v in terms.items()}


def test_joint_limit_violation_sums_position_and_velocity_excess():
    r = _box_readings()
    assert math.isclose(float(rewards.joint_limit_violation(r.q, r.qd)), -J, abs_tol=1e-12)
    assert float(rewards.joint_limit_violation(0.5 * (Q_MIN + Q_MAX), QD_MAX)) == 0.0


def test_box_pushing_dense_reward_on_a_hand_built_state():
    task = make_task("box_pushing_dense")
    # rod tip 3 cm above the box: the rod term is clipped at 0.05 m; rotation error pi/2.
    value, terms = _reward(task, _box_readings(), GOAL, 10)
    expected = J - 2 * 0.05 - 3.5 * 0.3 - (math.pi / 2) / math.pi - 5e-4 * 5.0
    assert math.isclose(value, expected, abs_tol=1e-12)
    assert terms["tilt"] == 0.0
    # tip 0.25 m above the box, rod tilted 60 degrees from straight down.
    value, terms = _reward(task, _box_readings(tip=(0.4, 0.3, 0.25), rod_rot=_rot_x(2 * math.pi / 3)), GOAL, 10)
    assert math.isclose(terms["rod"], -0.5, abs_tol=1e-12)
    assert math.isclose(terms["tilt"], -1.0 / 3.0, abs_tol=1e-12)
    # a 30 degree tilt is below the pi/4 threshold: no tilt term.
    _, terms = _reward(task, _box_readings(rod_rot=_rot_x(5 * math.pi / 6)), GOAL, 10)
    assert terms["tilt"] == 0.0


def test_box_pushing_temporal_sparse_scores_the_goal_only_at_the_last_step():
    task = make_task("box_pushing_temporal_sparse")
    readings = _box_readings(rod_rot=_rot_x(2 * math.pi / 3))
    value, _ = _reward(task, readings, GOAL, 50)
    assert math.isclose(value, J - 0.1 - 0.02 * 5.0 - 1.0 / 3.0, abs_tol=1e-12)
    value, _ = _reward(task, readings, GOAL, task.horizon - 1)
    expected = J - 0.1 - 0.02 * 5.0 - 1.0 / 3.0 - 350 * 0.3 - 100 * 0.5 - 50 * SPEED
    assert math.isclose(value, expected, abs_tol=1e-10)


def test_vectorized_rewards_equal_single_step_rewards_bit_for_bit():
    task = make_task("box_pushing_temporal_sparse")
    rng = np.random.default_rng(0)
    rows = [_box_readings(tip=rng.uniform(-1, 1, 3), box_quat=rewards.yaw_quaternion(rng.uniform(0, 6)))
            for _ in range(5)]
    steps = np.array([0, 1, 50, 98, 99])
    batch = Readings(*(np.stack([getattr(r, f) for r in rows]) for f in Readings.__dataclass_fields__))
    together, _ = task.step_rewards(batch, np.tile(GOAL.pos, (5, 1)), np.tile(GOAL.quat, (5, 1)), steps)
    alone = [_reward(task, r, GOAL, int(k))[0] for r, k in zip(rows, steps)]
    assert together.tolist() == alone


def test_rotation_distance_is_the_rotation_angle():
    for yaw in (0.0, 0.3, math.pi / 2, math.pi, 1.5 * math.pi, 2 * math.pi - 0.1):
        distance = float(rewards.rotation_distance(rewards.yaw_quaternion(0.0), rewards.yaw_quaternion(yaw)))
        expected = min(yaw, 2 * math.pi - yaw)  # the shorter way round
        assert math.isclose(distance, expected, abs_tol=1e-7)
    q = rewards.yaw_quaternion(0.7)
    assert float(rewards.rotation_distance(q, -q)) == 0.0  # q and -q are the same rotation


def test_box_pushing_success_thresholds():
    task = make_task("box_pushing_dense")
    box = np.array([0.4, 0.3, 0.0])

    def readings(pos_err, rot_err):
        base = _box_readings()
        return Readings(base.q, base.qd, base.tau_policy, base.rod_tip_pos, base.rod_rot,
                        box + np.array([pos_err, 0.0, 0.0]), rewards.yaw_quaternion(rot_err))

    goal = Goal(box.copy(), rewards.yaw_quaternion(0.0))
    assert task.success(readings(0.049, 0.49), goal)
    assert not task.success(readings(0.051, 0.0), goal)
    assert not task.success(readings(0.0, 0.51), goal)
    pos_err, rot_err = task.final_errors(readings(0.03, 0.2), goal)
    assert math.isclose(pos_err, 0.03, abs_tol=1e-12) and math.isclose(rot_err, 0.2, abs_tol=1e-7)


def test_reach_rewards_and_success():
    goal = Goal(np.array([0.5, 0.03, 0.34]), np.array([1.0, 0, 0, 0]))
    qd = np.array([0.1, -0.2, 0, 0, 0, 0, 0.3])
    r = Readings(np.zeros(7), qd, np.array([0, 0, 2.0, 0, 0, 1.0, 0]), np.array([0.5, 0.0, 0.3]), ROD_DOWN_ROT)
    dense, sparse = make_task("reach_dense"), make_task("reach_sparse")
    assert math.isclose(_reward(dense, r, goal, 3)[0], -0.05 - 2e-4 * 5.0, abs_tol=1e-12)
    assert math.isclose(_reward(sparse, r, goal, 3)[0], -2e-4 * 5.0, abs_tol=1e-12)
    last = _reward(sparse, r, goal, sparse.horizon - 1)[0]
    assert math.isclose(last, -2e-4 * 5.0 - 200 * 0.05 - 10 * 0.14, abs_tol=1e-12)
    assert not dense.success(r, goal)
    near = Readings(r.q, r.qd, r.tau_policy, goal.pos + np.array([0.0, 0.0, 0.0199]), r.rod_rot)
    assert dense.success(near, goal)


def test_box_pushing_contexts_lie_in_the_thesis_ranges():
    task = make_task("box_pushing_dense")
    rng = np.random.default_rng(1)
    contexts = np.array([task.sample_context(rng) for _ in range(2000)])
    assert np.all((contexts[:, 0] >= 0.3) & (contexts[:, 0] <= 0.6))
    assert np.all((contexts[:, 1] >= -0.45) & (contexts[:, 1] <= 0.45))
    assert np.all((contexts[:, 2] >= 0.0) & (contexts[:, 2] < 2 * math.pi))
    assert np.all(np.linalg.norm(contexts[:, :2] - box_pushing.BOX_START_POS[:2], axis=1) >= 0.3)


def test_reach_contexts_fill_the_goal_box():
    task = make_task("reach_sparse")
    contexts = np.array([task.sample_context(np.random.default_rng(i)) for i in range(500)])
    assert np.all(contexts >= reach.GOAL_LOW_M) and np.all(contexts <= reach.GOAL_HIGH_M)


def test_goal_switch_schedule_moves_the_goal_at_step_20_within_the_table():
    task = make_task("box_pushing_goal_switch")
    assert task.switch_step == 20
    rng = np.random.default_rng(3)
    for _ in range(200):
        context = task.sample_context(rng)
        schedule = task.goal_schedule(context, rng)
        first, second = schedule.goals
        assert schedule.at(19) is first and schedule.at(20) is second and schedule.at(99) is second
        delta = second.pos[:2] - first.pos[:2]
        assert np.all(delta >= -0.25 - 1e-12) and np.all(delta <= 0.2 + 1e-12)
        assert 0.3 <= second.pos[0] <= 0.6 and -0.45 <= second.pos[1] <= 0.45
        pos, _ = schedule.arrays(np.array([0, 19, 20, 99]))
        assert np.array_equal(pos, np.stack([first.pos, first.pos, second.pos, second.pos]))


def test_make_task_names_and_bad_input():
    assert set(TASK_NAMES) == {"reach_dense", "reach_sparse", "box_pushing_dense",
                               "box_pushing_temporal_sparse", "box_pushing_goal_switch"}
    for name in TASK_NAMES:
        assert make_task(name).name == name
    with pytest.raises(ValueError, match="name"):
        make_task("push")
    with pytest.raises(ValueError, match="physics"):
        make_task("reach_dense", physics_dt_s=0.003)
    with pytest.raises(ValueError, match="context"):
        make_task("reach_dense").goal_schedule([0.1, 0.2], np.random.default_rng(0))
    with pytest.raises(ValueError, match="switch_steps"):
        GoalSchedule((GOAL, GOAL), (0, 0))
