"""Ruckig limiter and move planner: every sample within v, a, j limits; targets reached."""

import numpy as np
import pytest

from trpl_ros.control import RuckigFilter, plan_move
from trpl_ros.robot import HOME_Q, JERK_MAX, Q_MAX, Q_MIN, QD_MAX, QDD_MAX

DT = 0.01
# Ruckig's profiles meet the limits to within its numerical tolerance (~1e-12 relative);
# the jerk here is the finite difference of sampled accelerations, exact for a piecewise-constant jerk
# up to rounding of a / dt.
REL_TOL = 1e-9


def _assert_within_limits(qd, qdd, dt):
    assert np.all(np.abs(qd) <= QD_MAX * (1 + REL_TOL))
    assert np.all(np.abs(qdd) <= QDD_MAX * (1 + REL_TOL))
    jerk = np.diff(qdd, axis=0) / dt
    assert np.all(np.abs(jerk) <= JERK_MAX * (1 + 1e-6))


def test_filter_respects_limits_and_reaches_200_random_targets():
    rng = np.random.default_rng(0)
    limiter = RuckigFilter(DT)
    limiter.reset(HOME_Q)
    state = (HOME_Q, np.zeros(7), np.zeros(7))
    for _ in range(200):
        q_target = rng.uniform(Q_MIN, Q_MAX)
        qd, qdd = [state[1]], [state[2]]
        for _step in range(1000):
            state = limiter.step(q_target)
            qd.append(state[1])
            qdd.append(state[2])
            if limiter.finished:
                break
        assert limiter.finished
        _assert_within_limits(np.array(qd), np.array(qdd), DT)
        # Ruckig lands on the target to its position precision (1e-8).
        np.testing.assert_allclose(state[0], q_target, rtol=0, atol=1e-8)
        np.testing.assert_allclose(state[1], 0.0, atol=1e-8)


def test_filter_follows_a_moving_target_with_velocity():
    limiter = RuckigFilter(DT)
    limiter.reset(HOME_Q, qd=np.full(7, 0.1))
    qd, qdd = [np.full(7, 0.1)], [np.zeros(7)]
    for k in range(300):  # a stream that jumps twice and moves: the limiter smooths it
        t = k * DT
        q_target = HOME_Q + (0.5 if t > 1.0 else -0.3) + 0.1 * np.sin(3 * t)
        _, v, a = limiter.step(q_target, np.full(7, 0.3 * np.cos(3 * t)))
        qd.append(v)
        qdd.append(a)
    _assert_within_limits(np.array(qd), np.array(qdd), DT)


def test_plan_move_is_limited_and_ends_at_rest_on_the_goal():
    rng = np.random.default_rng(1)
    for _ in range(200):
        q_start, q_goal = rng.uniform(Q_MIN, Q_MAX, size=(2, 7))
        times, q, qd, qdd = plan_move(q_start, q_goal, DT)
        assert times[0] == 0 and np.all(np.diff(times) > 0) and np.all(np.diff(times) <= DT + 1e-12)
        _assert_within_limits(qd, qdd[:-1], DT)  # last sample: shorter step
        np.testing.assert_array_equal(q[0], q_start)
        np.testing.assert_allclose(q[-1], q_goal, rtol=0, atol=1e-9)
        np.testing.assert_allclose(qd[-1], 0.0, atol=1e-9)
        # No joint can cover its distance faster than at full speed all the way.
        assert times[-1] >= np.max(np.abs(q_goal - q_start) / QD_MAX)


def test_plan_move_is_time_optimal_for_one_long_joint_move():
    # Rest to rest, reaching v_max and a_max: T = d / v + v / a + a / j.
    q_goal = HOME_Q.copy()
    q_goal[0] += 2.0
    times, *_ = plan_move(HOME_Q, q_goal, 0.001)
    v, a, j = QD_MAX[0], QDD_MAX[0], JERK_MAX[0]
    assert times[-1] == pytest.approx(2.0 / v + v / a + a / j, rel=1e-9)


def test_targets_outside_the_limits_are_clamped_with_a_warning():
    q_goal = Q_MAX + 0.5
    with pytest.warns(UserWarning, match="q_target: joints .* clamped"):
        times, q, _, _ = plan_move(HOME_Q, q_goal, DT)
    np.testing.assert_allclose(q[-1], Q_MAX, atol=1e-9)
    limiter = RuckigFilter(DT)
    limiter.reset(HOME_Q)
    with pytest.warns(UserWarning, match="q_target"):
        limiter.step(Q_MIN - 1.0)


def test_bad_input_raises_value_error_naming_the_argument():
    limiter = RuckigFilter(DT)
    with pytest.raises(RuntimeError, match="reset"):
        limiter.step(HOME_Q)
    with pytest.raises(ValueError, match=r"^q: expected shape \[7\]"):
        limiter.reset(np.zeros(6))
    with pytest.raises(ValueError, match="^qd: expected finite"):
        limiter.reset(HOME_Q, qd=np.full(7, np.nan))
    limiter.reset(HOME_Q)
    with pytest.raises(ValueError, match="^q_target: expected finite"):
        limiter.step(np.full(7, np.inf))
    with pytest.raises(ValueError, match=r"^qd_target: expected shape \[7\]"):
        limiter.step(HOME_Q, np.zeros(8))
    with pytest.raises(ValueError, match="^dt: expected a finite number > 0"):
        RuckigFilter(0.0)
    with pytest.raises(ValueError, match="^v_max: expected 7 values > 0"):
        RuckigFilter(DT, v_max=-QD_MAX)
    with pytest.raises(ValueError, match=r"^j_max: expected shape \[7\]"):
        RuckigFilter(DT, j_max=JERK_MAX[:3])
    with pytest.raises(ValueError, match=r"^q_start: expected shape \[7\]"):
        plan_move(np.zeros(3), HOME_Q, DT)
    with pytest.raises(ValueError, match="^q_goal: expected finite"):
        plan_move(HOME_Q, np.full(7, np.nan), DT)
    with pytest.raises(ValueError, match="^dt"):
        plan_move(HOME_Q, HOME_Q, float("nan"))
