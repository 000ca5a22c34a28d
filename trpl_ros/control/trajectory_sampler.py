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
        times = np.asarray(times, dtype=float)
        positions = np.asarray(positions, dtype=float)
        velocities = np.asarray(velocities, dtype=float)
        if times.ndim != 1 or times.size < 1:
            raise ValueError(f"times: expected shape [n_knots] with n_knots >= 1, got shape "
                             f"{list(times.shape)}")
        n = times.size
        if positions.ndim != 2 or positions.shape[0] != n or positions.shape[1] < 1:
            raise ValueError(f"positions: expected shape [n_knots={n}, dof], got shape "
                             f"{list(positions.shape)}")
        if velocities.shape != positions.shape:
            raise ValueError(f"velocities: expected shape {list(positions.shape)} (that of "
                             f"positions), got shape {list(velocities.shape)}")
        for name, array in (("times", times), ("positions", positions),
                            ("velocities", velocities)):
            if not np.all(np.isfinite(array)):
                raise ValueError(f"{name}: expected finite values, got NaN or inf")
        if n > 1 and not np.all(np.diff(times) > 0):
            raise ValueError("times: expected strictly increasing knot times, s")
        self.times = times.copy()
        self.dof = positions.shape[1]
        self._first = positions[0].copy()
        self._last = positions[-1].copy()
        self._last_velocity = velocities[-1].copy()
        self._times_list = times.tolist()
        # Power-basis coefficients per segment, q = c0 + c1 u + c2 u^2 + c3 u^3 with
        # u = t - t_i in s: Horner evaluation is cheaper than the Hermite basis per sample.
        h = np.diff(times)[:, None]
        q0, q1, v0, v1 = positions[:-1], positions[1:], velocities[:-1], velocities[1:]
        dq = q1 - q0
        self._c0 = q0
        self._c1 = v0
        self._c2 = (3 * dq / h - 2 * v0 - v1) / h
        self._c3 = (-2 * dq / h + v0 + v1) / h**2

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
        ts = np.asarray(ts, dtype=float)
        if ts.ndim != 1:
            raise ValueError(f"ts: expected shape [n], got shape {list(ts.shape)}")
        if not np.all(np.isfinite(ts)):
            raise ValueError("ts: expected finite times in s, got NaN or inf")
        q = np.empty((ts.size, self.dof))
        qd = np.zeros((ts.size, self.dof))
        before = ts < self.times[0]
        after = ts > self.times[-1]
        at_end = ts == self.times[-1]
        inside = ~(before | after | at_end)
        q[before] = self._first
        q[after] = self._last
        q[at_end] = self._last
        qd[at_end] = self._last_velocity
        if np.any(inside):
            t_in = ts[inside]
            i = np.searchsorted(self.times, t_in, side="right") - 1
            u = (t_in - self.times[i])[:, None]
            c1, c2, c3 = self._c1[i], self._c2[i], self._c3[i]
            q[inside] = self._c0[i] + u * (c1 + u * (c2 + u * c3))
            qd[inside] = c1 + u * (2 * c2 + 3 * u * c3)
        return q, qd
