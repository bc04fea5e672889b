"""Input checks shared by every configuration object and block.

Each check raises :class:`ValueError` whose message names the parameter, shows the value and says
what was expected, so that bad input fails at construction time instead of producing a NaN
trajectory later.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np


def _short(value: object) -> str:
    text = np.array2string(np.asarray(value), precision=6, threshold=12) if not isinstance(value, str) else repr(value)
    return text if len(text) < 200 else text[:197] + "..."


def as_float_array(name: str, value: object) -> np.ndarray:
    """Convert ``value`` to a float array, raising a named error when it is not numeric."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise TypeError(f"{name} must be numeric, got {_short(value)}") from error
    return array


def require_finite(name: str, value: object) -> np.ndarray:
    array = as_float_array(name, value)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {_short(array)}")
    return array


def require_shape(name: str, value: object, shape: Sequence[int]) -> np.ndarray:
    """Return ``value`` as a finite float array of exactly ``shape`` (scalars accepted for shape ())."""
    array = require_finite(name, value)
    if array.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got shape {array.shape}")
    return array


def require_positive(name: str, value: object) -> np.ndarray:
    array = require_finite(name, value)
    if not np.all(array > 0):
        raise ValueError(f"{name} must be > 0, got {_short(array)}")
    return array


def require_nonnegative(name: str, value: object) -> np.ndarray:
    array = require_finite(name, value)
    if not np.all(array >= 0):
        raise ValueError(f"{name} must be >= 0, got {_short(array)}")
    return array


def require_in_interval(
    name: str, value: object, low: float, high: float, *, low_open: bool = True, high_open: bool = True
) -> float:
    """Return ``value`` as a float inside the interval, e.g. gamma in (0, 1), alpha in (0, 1]."""
    array = require_finite(name, value)
    if array.shape != ():
        raise ValueError(f"{name} must be a scalar, got shape {array.shape}")
    x = float(array)
    ok_low = x > low if low_open else x >= low
    ok_high = x < high if high_open else x <= high
    if not (ok_low and ok_high):
        interval = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        raise ValueError(f"{name} must be in {interval}, got {x:g}")
    return x


def require_int(name: str, value: object, minimum: int) -> int:
    """``value`` as an int >= ``minimum``; booleans and floats are refused (TypeError)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def require_choice(name: str, value: object, choices: Sequence[str]) -> str:
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")
    return str(value)


def require_square(name: str, value: object, size: int | None = None) -> np.ndarray:
    array = require_finite(name, value)
    if array.ndim != 2 or array.shape[0] != array.shape[1] or (size is not None and array.shape[0] != size):
        expected = f"({size}, {size})" if size is not None else "a square matrix"
        raise ValueError(f"{name} must have shape {expected}, got shape {array.shape}")
    return array


def as_tuple(value: object) -> tuple:
    """Nested tuples of floats (hashable, picklable, JSON-friendly) from an array-like."""
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        return float(array)  # type: ignore[return-value]
    return tuple(as_tuple(row) for row in array) if array.ndim > 1 else tuple(float(v) for v in array)
