"""Input validation shared by the Python API and the CLI.

Every check runs eagerly on concrete values, before anything is traced or compiled, and raises
:class:`InputError` with a one-line message that names the bad value and what is allowed.
"""

from __future__ import annotations

import os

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


def check_interval(
    name: str, value, low: float, high: float, *, text: str, closed_low: bool = False, closed_high: bool = False
) -> np.ndarray:
    """Open interval (low, high), closed at ``low`` with ``closed_low`` and at ``high`` with
    ``closed_high``; ``text`` spells it for the message, e.g. ``"inside (-pi/2, pi/2)"``."""
    below = np.less if closed_low else np.less_equal
    above = np.greater if closed_high else np.greater_equal
    return _check(name, value, lambda a: ~np.isfinite(a) | below(a, low) | above(a, high), text)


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


MAX_STEPS = 2**31 - 1  # a rollout counts its steps (and a study its rollouts) in int32


def check_steps(name: str, duration: float, dt: float, *, dt_name: str = "dt", spelled: str | None = None) -> int:
    """The step count ``round(duration / dt)`` of a horizon, if a rollout can hold it (at most
    :data:`MAX_STEPS`); else :class:`InputError` naming ``name`` (the horizon; ``spelled``: the
    message's words for it, default ``name=duration s``) and ``dt_name``."""
    steps = round(float(duration) / float(dt))
    if steps > MAX_STEPS:
        horizon = spelled or f"{name}={float(duration):g} s"
        raise InputError(
            f"{horizon} is {steps:.3g} steps of {dt_name}={float(dt):g} s; a rollout "
            f"holds at most {MAX_STEPS:,} steps: shorten the horizon or take a larger step"
        )
    return int(steps)


def memory_bytes() -> int:
    """This machine's physical memory in bytes (64 GiB where the system does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, OSError, ValueError):
        return 64 * 2**30


def check_memory(name: str, nbytes: float, what: str) -> None:
    """Refuse a size whose arrays (``nbytes``, an estimate) would take more than half this
    machine's memory: :class:`InputError` naming ``name`` and ``what`` needs it."""
    have = memory_bytes()
    if nbytes > have / 2:
        raise InputError(
            f"{name}: {what} would need about {nbytes / 2**30:,.3g} GiB of memory, more than half of "
            f"this machine's {have / 2**30:,.3g} GiB; choose a smaller size"
        )


LANE_BYTES, LANE_STRIDE_BYTES = 4096, 1024  # about: bytes of a simulated rollout's state, and per stride slot


def lanes_bytes(lanes: int, strides: int) -> int:
    """About the memory, in bytes, of ``lanes`` rollouts of ``strides`` strides simulated at once."""
    return lanes * (LANE_BYTES + LANE_STRIDE_BYTES * strides)
