"""Cubic Hermite trajectory sampler: knots, C1 continuity, holds, agreement with SciPy."""

import numpy as np
import pytest
from scipy.interpolate import CubicHermiteSpline

from trpl_ros.control import TrajectorySampler
from trpl_ros.control.trajectory_sampler import sample_many_batched


@pytest.fixture
def knots():
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(0.05, 0.3, size=12))
    return times, rng.normal(size=(12, 7)), rng.normal(size=(12, 7))


def test_exact_at_knots(knots):
    times, positions, velocities = knots
    sampler = TrajectorySampler(times, positions, velocities)
    for t, q, qd in zip(times, positions, velocities):
        q_s, qd_s = sampler.sample(t)
        np.testing.assert_allclose(q_s, q, rtol=0, atol=1e-12)
        np.testing.assert_allclose(qd_s, qd, rtol=0, atol=1e-12)
    q_many, qd_many = sampler.sample_many(times)
    np.testing.assert_allclose(q_many, positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(qd_many, velocities, rtol=0, atol=1e-12)


def test_c1_across_knots(knots):
    times, positions, velocities = knots
    sampler = TrajectorySampler(times, positions, velocities)
    eps = 1e-7
    for t in times[1:-1]:
        (q_a, qd_a), (q_b, qd_b) = sampler.sample(t - eps), sampler.sample(t + eps)
        # Position moves by about 2 eps |qd|, velocity by about 2 eps |qdd| (qdd is O(100) here).
        assert np.abs(q_b - q_a).max() < 2e-5
        assert np.abs(qd_b - qd_a).max() < 1e-3


def test_agrees_with_scipy_and_velocity_is_the_derivative(knots):
    times, positions, velocities = knots
    sampler = TrajectorySampler(times, positions, velocities)
    spline = CubicHermiteSpline(times, positions, velocities, axis=0)
    ts = np.linspace(times[0], times[-1], 1001)[1:-1]
    q, qd = sampler.sample_many(ts)
    np.testing.assert_allclose(q, spline(ts), rtol=0, atol=1e-10)
    np.testing.assert_allclose(qd, spline(ts, 1), rtol=0, atol=1e-9)
    for t, q_t, qd_t in zip(ts[::50], q[::50], qd[::50]):
        q_one, qd_one = sampler.sample(t)
        np.testing.assert_allclose(q_one, q_t, rtol=0, atol=1e-13)
        np.testing.assert_allclose(qd_one, qd_t, rtol=0, atol=1e-12)


def test_holds_first_and_last_point_at_rest(knots):
    times, positions, velocities = knots
    sampler = TrajectorySampler(times, positions, velocities)
    q, qd = sampler.sample_many([times[0] - 5.0, times[-1] + 0.1, times[-1] + 100.0])
    np.testing.assert_array_equal(q, [positions[0], positions[-1], positions[-1]])
    np.testing.assert_array_equal(qd, np.zeros((3, 7)))
    single = TrajectorySampler([1.0], positions[:1], velocities[:1])
    np.testing.assert_array_equal(single.sample(3.0)[0], positions[0])
    np.testing.assert_array_equal(single.sample(0.0)[1], np.zeros(7))
    np.testing.assert_array_equal(single.sample(1.0)[1], velocities[0])


def test_bad_input_raises_value_error_naming_the_argument(knots):
    times, positions, velocities = knots
    with pytest.raises(ValueError, match="^times: expected strictly increasing"):
        TrajectorySampler(times[::-1], positions, velocities)
    repeated = times.copy()
    repeated[3] = repeated[2]
    with pytest.raises(ValueError, match="^times: expected strictly increasing"):
        TrajectorySampler(repeated, positions, velocities)
    with pytest.raises(ValueError, match=r"^times: expected shape \[n_knots\]"):
        TrajectorySampler(times[:, None], positions, velocities)
    with pytest.raises(ValueError, match=r"^positions: expected shape \[n_knots=12, dof\]"):
        TrajectorySampler(times, positions[:-1], velocities)
    with pytest.raises(ValueError, match=r"^velocities: expected shape \[12, 7\]"):
        TrajectorySampler(times, positions, velocities[:, :6])
    for name, index in (("times", 0), ("positions", 1), ("velocities", 2)):
        args = [times.copy(), positions.copy(), velocities.copy()]
        args[index].flat[1] = np.nan
        with pytest.raises(ValueError, match=f"^{name}: expected finite"):
            TrajectorySampler(*args)
    sampler = TrajectorySampler(times, positions, velocities)
    with pytest.raises(ValueError, match="^t: expected a finite time"):
        sampler.sample(np.inf)
    with pytest.raises(ValueError, match="^ts: expected finite"):
        sampler.sample_many([0.1, np.nan])
    with pytest.raises(ValueError, match=r"^ts: expected shape \[n\]"):
        sampler.sample_many(np.zeros((2, 2)))


def test_batched_sampling_gives_each_samplers_bytes(knots):
    """The rollout workers sample all episodes of a segment at once; the nodes use one sampler."""
    times, _, _ = knots
    rng = np.random.default_rng(5)
    positions, velocities = rng.normal(size=(2, 3, 12, 7))
    # Before, inside, exactly at knots (as the control grid is), at and after the end.
    ts = np.concatenate([[times[0] - 1.0], times, rng.uniform(times[0], times[-1], 20), [times[-1] + 1.0]])
    q, qd = sample_many_batched(times, positions, velocities, ts)
    assert q.shape == qd.shape == (3, ts.size, 7)
    for b in range(3):
        sampler = TrajectorySampler(times, positions[b], velocities[b])
        q_b, qd_b = sampler.sample_many(ts)
        assert q[b].tobytes() == q_b.tobytes() and qd[b].tobytes() == qd_b.tobytes()
        for j, t in enumerate(ts):
            q_t, qd_t = sampler.sample(t)
            assert q_t.tobytes() == q_b[j].tobytes() and qd_t.tobytes() == qd_b[j].tobytes()
    with pytest.raises(ValueError, match=r"^velocities: expected shape \[3, 12, 7\]"):
        sample_many_batched(times, positions, velocities[:2], ts)
    bad = positions.copy()
    bad[1, 4, 2] = np.inf
    with pytest.raises(ValueError, match="^positions: expected finite"):
        sample_many_batched(times, bad, velocities, ts)
    with pytest.raises(ValueError, match=r"^positions: expected shape \[n_knots, dof\]"):
        TrajectorySampler(times, positions, velocities)  # one trajectory per sampler
