"""Simulation time: integer nanoseconds on the wire, float seconds computed one way only.

The time of control step k is ``step_time_s(k, control_dt_ns) = ns_to_s(k * control_dt_ns)``:
an exact integer product, then one correctly rounded division. A node that receives the stamp
``k * control_dt_ns`` in a ROS message and calls ``ns_to_s`` gets the very same float64 as the
in-process rollout, bit for bit. (``k * control_dt_s`` would not: for 0.02 s it differs from the
correctly rounded value in the last bit for about 14% of the step indices.)
"""

from __future__ import annotations

import math
import numbers

NS_PER_S = 1_000_000_000


def s_to_ns(time_s: float) -> int:
    """Seconds to the nearest integer nanosecond.

    Parameters
    ----------
    time_s : float
        Finite time in s.

    Returns
    -------
    int
        Time in ns, ``round(time_s * 1e9)``.
    """
    if not isinstance(time_s, numbers.Real) or not math.isfinite(time_s):
        raise ValueError(f"time_s: expected a finite number of seconds, got {time_s!r}")
    return int(round(float(time_s) * NS_PER_S))


def ns_to_s(time_ns: int) -> float:
    """Integer nanoseconds to float64 seconds (one correctly rounded division).

    Parameters
    ----------
    time_ns : int
        Time in ns.
    """
    if not isinstance(time_ns, numbers.Integral):
        raise ValueError(f"time_ns: expected an integer number of nanoseconds, got {time_ns!r}")
    return int(time_ns) / NS_PER_S


def split_ns(time_ns: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of a non-negative time in ns, as in ``builtin_interfaces/Time``."""
    if not isinstance(time_ns, numbers.Integral) or time_ns < 0:
        raise ValueError(f"time_ns: expected a non-negative integer number of ns, got {time_ns!r}")
    return divmod(int(time_ns), NS_PER_S)


def join_ns(sec: int, nanosec: int) -> int:
    """Integer ns of a ``builtin_interfaces/Time`` ``(sec, nanosec)`` pair."""
    if not isinstance(sec, numbers.Integral) or not isinstance(nanosec, numbers.Integral):
        raise ValueError(f"sec, nanosec: expected integers, got {sec!r}, {nanosec!r}")
    if not 0 <= nanosec < NS_PER_S:
        raise ValueError(f"nanosec: expected 0 <= nanosec < 1e9, got {nanosec}")
    return int(sec) * NS_PER_S + int(nanosec)


def step_time_ns(step_index: int, control_dt_ns: int) -> int:
    """Time of control step ``step_index`` in ns: ``step_index * control_dt_ns``."""
    if not isinstance(step_index, numbers.Integral) or step_index < 0:
        raise ValueError(f"step_index: expected an integer >= 0, got {step_index!r}")
    if not isinstance(control_dt_ns, numbers.Integral) or control_dt_ns <= 0:
        raise ValueError(f"control_dt_ns: expected an integer > 0, got {control_dt_ns!r}")
    return int(step_index) * int(control_dt_ns)


def step_time_s(step_index: int, control_dt_ns: int) -> float:
    """Time of control step ``step_index`` in s, ``ns_to_s(step_index * control_dt_ns)``."""
    return ns_to_s(step_time_ns(step_index, control_dt_ns))


def substeps(control_dt_ns: int, physics_dt_ns: int) -> int:
    """Physics steps per control step; the control period must be a whole multiple."""
    if control_dt_ns <= 0 or physics_dt_ns <= 0 or control_dt_ns % physics_dt_ns:
        raise ValueError(
            f"control_dt_ns, physics_dt_ns: expected positive integers with the control period a "
            f"whole multiple of the physics step, got {control_dt_ns} and {physics_dt_ns}"
        )
    return control_dt_ns // physics_dt_ns
