"""Cubic Hermite interpolation of a desired joint trajectory given as (time, q, qd) knots.

Between knots i and i+1 (h = t[i+1] - t[i], s = (t - t[i]) / h) the position is the cubic

    q(s) = h00(s) q_i + h10(s) h qd_i + h01(s) q_{i+1} + h11(s) h qd_{i+1},
    h00 = 2s^3 - 3s^2 + 1, h10 = s^3 - 2s^2 + s, h01 = -2s^3 + 3s^2, h11 = s^3 - s^2,

which matches position and velocity at both knots: exact at the knots (the last one included)
and C1 across them. Strictly before the first knot the trajectory holds the first position,
strictly after the last it holds the last position, both with zero velocity (a held point does
not move, so a non-zero end velocity is a velocity step there, which the caller chose).
"""

from __future__ import annotations

import bisect

import numpy as np


def _check_knots(times, positions, velocities):
    """(times [n], positions [*batch, n, dof], velocities) as float arrays, else ValueError."""
    times = np.asarray(times, dtype=float)
    positions = np.asarray(positions, dtype=float)
    velocities = np.asarray(velocities, dtype=float)
    if times.ndim != 1 or times.size < 1:
        raise ValueError(f"times: expected shape [n_knots] with n_knots >= 1, got shape "
                         f"{list(times.shape)}")
    n = times.size
    if positions.ndim < 2 or positions.shape[-2] != n or positions.shape[-1] < 1:
        raise ValueError(f"positions: expected shape [n_knots={n}, dof], got shape "
                         f"{list(positions.shape)}")
    if velocities.shape != positions.shape:
        raise ValueError(f"velocities: expected shape {list(positions.shape)} (that of "
                         f"positions), got shape {list(velocities.shape)}")
    for name, array in (("times", times), ("positions", positions), ("velocities", velocities)):
        if not np.isfinite(array).all():
            raise ValueError(f"{name}: expected finite values, got NaN or inf")
    if n > 1 and not (np.diff(times) > 0).all():
        raise ValueError("times: expected strictly increasing knot times, s")
    return times, positions, velocities


def _coefficients(times, positions, velocities):
    """Power-basis coefficients (c0, c1, c2, c3), each [*batch, n_knots - 1, dof], of the
    segments: q = c0 + c1 u + c2 u^2 + c3 u^3 with u = t - t_i in s (Horner evaluation is
    cheaper than the Hermite basis per sample)."""
    h = np.diff(times)[:, None]
    q0, q1 = positions[..., :-1, :], positions[..., 1:, :]
    v0, v1 = velocities[..., :-1, :], velocities[..., 1:, :]
    dq = q1 - q0
    return q0, v0, (3 * dq / h - 2 * v0 - v1) / h, (-2 * dq / h + v0 + v1) / h**2


def _check_sample_times(ts) -> np.ndarray:
    ts = np.asarray(ts, dtype=float)
    if ts.ndim != 1:
        raise ValueError(f"ts: expected shape [n], got shape {list(ts.shape)}")
    if not np.isfinite(ts).all():
        raise ValueError("ts: expected finite times in s, got NaN or inf")
    return ts


def _evaluate_many(times, positions, velocities, coefficients, ts):
    """Positions and velocities [*batch, n, dof] at ``ts`` [n]: ``sample``'s formula, elementwise."""
    batch_dof = positions.shape[:-2], positions.shape[-1]
    q = np.empty(batch_dof[0] + (ts.size, batch_dof[1]))
    qd = np.zeros_like(q)
    before = ts < times[0]
    after = ts > times[-1]
    at_end = ts == times[-1]
    inside = ~(before | after | at_end)
    q[..., before, :] = positions[..., :1, :]
    q[..., after, :] = positions[..., -1:, :]
    q[..., at_end, :] = positions[..., -1:, :]
    qd[..., at_end, :] = velocities[..., -1:, :]
    if inside.any():
        t_in = ts[inside]
        i = np.searchsorted(times, t_in, side="right") - 1
        u = (t_in - times[i])[:, None]
        c0, c1, c2, c3 = (c[..., i, :] for c in coefficients)
        q[..., inside, :] = c0 + u * (c1 + u * (c2 + u * c3))
        qd[..., inside, :] = c1 + u * (2 * c2 + 3 * u * c3)
    return q, qd


def sample_many_batched(times, positions, velocities, ts) -> tuple[np.ndarray, np.ndarray]:
    """``TrajectorySampler(times, positions[b], velocities[b]).sample_many(ts)`` for every b at once.

    The same elementwise floats as the per-trajectory sampler, in one vectorized pass (the
    rollout workers sample all episodes of a segment with it).

    Parameters
    ----------
    times : array, shape [n_knots]
        Knot times, s, strictly increasing, shared by the batch.
    positions, velocities : array, shape [*batch, n_knots, dof]
        Knot positions (rad) and velocities (rad/s).
    ts : array, shape [n]
        Sample times, s.

    Returns
    -------
    q, qd : array, shape [*batch, n, dof]
    """
    times, positions, velocities = _check_knots(times, positions, velocities)
    ts = _check_sample_times(ts)
    return _evaluate_many(times, positions, velocities, _coefficients(times, positions, velocities), ts)


class TrajectorySampler:
    """Desired positions and velocities at any time from (times, positions, velocities) knots.

    Parameters
    ----------
    times : array, shape [n_knots]
        Knot times, s, strictly increasing, n_knots >= 1.
    positions : array, shape [n_knots, dof]
        Knot positions, rad.
    velocities : array, shape [n_knots, dof]
        Knot velocities, rad/s.
    """

    def __init__(self, times, positions, velocities):
        positions = np.asarray(positions, dtype=float)
        if positions.ndim != 2:
            raise ValueError(f"positions: expected shape [n_knots, dof], got shape {list(positions.shape)}")
        times, positions, velocities = _check_knots(times, positions, velocities)
        self.times = times.copy()
        self.dof = positions.shape[1]
        self._positions = positions.copy()
        self._velocities = velocities.copy()
        self._first = self._positions[0]
        self._last = self._positions[-1]
        self._last_velocity = self._velocities[-1]
        self._times_list = times.tolist()
        self._coefficients = _coefficients(self.times, self._positions, self._velocities)
        self._c0, self._c1, self._c2, self._c3 = self._coefficients

    @property
    def duration_s(self) -> float:
        """Time from the first to the last knot, s."""
        return self.times[-1] - self.times[0]

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Desired position [dof] rad and velocity [dof] rad/s at time ``t`` s."""
        t = float(t)
        if not np.isfinite(t):
            raise ValueError(f"t: expected a finite time in s, got {t}")
        times = self._times_list
        if t < times[0]:
            return self._first.copy(), np.zeros(self.dof)
        if t >= times[-1]:
            if t == times[-1]:
                return self._last.copy(), self._last_velocity.copy()
            return self._last.copy(), np.zeros(self.dof)
        i = bisect.bisect_right(times, t) - 1
        u = t - times[i]
        c1, c2, c3 = self._c1[i], self._c2[i], self._c3[i]
        q = self._c0[i] + u * (c1 + u * (c2 + u * c3))
        qd = c1 + u * (2 * c2 + 3 * u * c3)
        return q, qd

    def sample_many(self, ts) -> tuple[np.ndarray, np.ndarray]:
        """Positions [n, dof] rad and velocities [n, dof] rad/s at the times ``ts`` [n] s."""
        return _evaluate_many(self.times, self._positions, self._velocities, self._coefficients,
                              _check_sample_times(ts))
