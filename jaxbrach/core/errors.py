"""Input validation shared by the Python API and the CLI.

Every check runs eagerly on concrete values, before anything is traced or compiled, and raises
:class:`InputError` with a one-line message that names the bad value and what is allowed.
"""

from __future__ import annotations

import numpy as np


class InputError(ValueError):
    """A user-supplied value is outside its allowed range."""


def is_concrete(x) -> bool:
    """True when ``x`` holds values (not a tracer), so it can be checked eagerly."""
    try:
        np.asarray(x)
    except Exception:  # jax tracers refuse conversion
        return False
    return True


def _check(name: str, value, bad_of, allowed: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    bad = bad_of(arr)
    if np.any(bad):
        first = float(arr[bad].ravel()[0]) if arr.ndim else float(arr)
        where = f" (in an array of shape {arr.shape})" if arr.ndim else ""
        raise InputError(f"{name}={first:g}{where} must be {allowed}")
    return arr


def check_finite(name: str, value) -> np.ndarray:
    return _check(name, value, lambda a: ~np.isfinite(a), "finite (no NaN or infinity)")


def check_positive(name: str, value, *, allow_inf: bool = False) -> np.ndarray:
    if allow_inf:
        return _check(name, value, lambda a: np.isnan(a) | (a <= 0), "a positive number")
    return _check(name, value, lambda a: ~np.isfinite(a) | (a <= 0), "a positive finite number")


def check_nonnegative(name: str, value) -> np.ndarray:
    return _check(name, value, lambda a: ~np.isfinite(a) | (a < 0), "a finite number >= 0")


def check_interval(name: str, value, low: float, high: float, *, text: str, closed_high: bool = False) -> np.ndarray:
    """Open interval (low, high), or (low, high] with ``closed_high``; ``text`` spells it for the
    message, e.g. ``"inside (-pi/2, pi/2)"``."""
    above = np.greater if closed_high else np.greater_equal
    return _check(name, value, lambda a: ~np.isfinite(a) | (a <= low) | above(a, high), text)


def check_choice(name: str, value: str, choices) -> str:
    if value not in choices:
        raise InputError(f"{name}={value!r} is not one of: {', '.join(choices)}")
    return value


def check_integer(name, value, low, high=None):
    """``value`` as an int, if it is an integer (not a bool) in ``[low, high)``; else :class:`InputError`."""
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    if not ok or value < low or (high is not None and value >= high):
        span = f"in [{low}, {high})" if high is not None else f">= {low}"
        raise InputError(f"{name}={value!r} must be an integer {span}")
    return int(value)
