"""Input checks shared by the control law's public functions (ValueError naming the argument)."""

from __future__ import annotations

import numpy as np


def finite_array(name: str, value, shape: tuple, shape_text: str) -> np.ndarray:
    """``value`` as a finite float array of exactly ``shape``, else ValueError naming ``name``.

    ``shape_text`` is the expected shape as the error message prints it, e.g. ``"[7]"``.
    """
    array = np.asarray(value, dtype=float)
    if array.shape != shape:
        raise ValueError(f"{name}: expected shape {shape_text}, got shape {list(array.shape)}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: expected finite values of shape {shape_text}, got NaN or inf")
    return array


def positive_vector(name: str, value, size: int) -> np.ndarray:
    """``value`` as a finite, strictly positive float array [size], else ValueError."""
    array = finite_array(name, value, (size,), f"[{size}]")
    if np.any(array <= 0):
        raise ValueError(f"{name}: expected {size} values > 0, got {array.tolist()}")
    return array


def positive_scalar(name: str, value) -> float:
    """``value`` as a finite float > 0, else ValueError."""
    number = float(value)
    if not np.isfinite(number) or number <= 0:
        raise ValueError(f"{name}: expected a finite number > 0, got {value!r}")
    return number
