"""Windows of a log replayed through the model: the logged torque, held between the log's time
stamps, drives the robot from the logged state, and the angles are compared at the logged times.

A window starts at a logged sample and runs ``horizon`` s, inside one stride (one hook holding).
Each interval between consecutive time stamps is integrated with ``substeps`` RK4 steps
(:func:`jaxbrach.rk4_stages`) under that interval's torque, so the model's angles land on the
log's own time stamps. Windows of one batch are padded to one length with zero-length intervals
(which leave the state as it is) and a mask. Sensor offsets: the hardware reads
``angle + offset`` (shoulder, elbow; rad, in the hardware's frame, so the elbow's flips sign with
the stride, :meth:`~jaxbrach.acromonk.logs.Segment.sign`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..core.numerics import wrap_angle
from ..physics.body import TwoLink
from ..physics.integrate import dense_state, rk4_stages
from ..physics.robot import Robot
from .logs import Log, Segment

SUBSTEPS = 4  # RK4 steps per logged interval (<= 5.3 ms on the slowest log; tests/test_acromonk.py bounds the error)


class Windows(NamedTuple):
    """A batch of W windows of up to N intervals (model frame; see the module's docstring).

    ``q0, dq0`` (W, 2): the logged state at each window's start; ``dt``, ``tau`` (W, N): each
    interval's length (s, 0 for padding) and held torque (N m); ``q`` (W, N, 2): the logged angles
    at each interval's end; ``mask`` (W, N): 1 where a logged sample is compared; ``sign`` (W,):
    the elbow's sign in the model's frame; ``support`` (W,): the link holding.
    """

    q0: jax.Array
    dq0: jax.Array
    dt: jax.Array
    tau: jax.Array
    q: jax.Array
    mask: jax.Array
    sign: jax.Array
    support: jax.Array


def window_slices(log: Log, seg: Segment, horizon: float, every: float) -> list[tuple[int, int]]:
    """``(first, last)`` rows of the windows of ``seg``: one starting at the first sample at or
    after every ``every`` s from the stride's start, ``horizon`` s long, the ones that end inside the stride."""
    t = log.time[seg.start : seg.stop] - log.time[seg.start]
    out = []
    for start in np.arange(0.0, t[-1] - horizon + 1e-12, every):
        first = int(np.searchsorted(t, start - 1e-12))
        last = int(np.searchsorted(t, t[first] + horizon + 1e-12)) - 1
        if t[first] + horizon <= t[-1] + 1e-12 and last > first:
            out.append((seg.start + first, seg.start + last))
    return out


def make_windows(pieces, horizon: float, every: float, length: int | None = None) -> Windows:
    """The windows of ``pieces`` (``(log, segment)`` pairs), padded to ``length`` intervals (default
    the longest)."""
    rows = []
    for log, seg in pieces:
        t, q, dq, tau = log.model_frame(seg)
        for first, last in window_slices(log, seg, horizon, every):
            a, b = first - seg.start, last - seg.start
            rows.append((q[a], dq[a], np.diff(t[a : b + 1]), tau[a:b], q[a + 1 : b + 1], seg.sign, seg.support))
    n = length or max(len(r[2]) for r in rows)

    def pad(x, width):
        return np.concatenate([x, np.zeros((width - len(x),) + x.shape[1:])])

    return Windows(
        q0=jnp.asarray(np.stack([r[0] for r in rows])),
        dq0=jnp.asarray(np.stack([r[1] for r in rows])),
        dt=jnp.asarray(np.stack([pad(r[2], n) for r in rows])),
        tau=jnp.asarray(np.stack([pad(r[3], n) for r in rows])),
        q=jnp.asarray(np.stack([pad(r[4], n) for r in rows])),
        mask=jnp.asarray(np.stack([pad(np.ones(len(r[2])), n) for r in rows])),
        sign=jnp.asarray(np.array([r[5] for r in rows])),
        support=jnp.asarray(np.array([r[6] for r in rows], dtype=np.int32)),
    )


def replay(robot: Robot, support, q0, dq0, dt, tau, substeps: int = SUBSTEPS):
    """Angles (rad, shape (N, 2)) at the ends of the N intervals ``dt`` (s) under the held torques
    ``tau`` (N m), from ``q0, dq0``, with physical link ``support`` holding (no grasp, no strike)."""
    c = TwoLink.chain(robot, support)

    def interval(y, step):
        h, torque = step[0] / substeps, step[1]

        def f(state, _):
            q, dq = state
            return (dq, TwoLink.acceleration(TwoLink.terms(c, q, dq), torque)), None

        def rk4(state, _):
            ks, _ = rk4_stages(f, state, h)
            return dense_state(state, ks, h, 1.0), None

        y, _ = jax.lax.scan(rk4, y, None, length=substeps)
        return y, y[0]

    _, q = jax.lax.scan(interval, (q0, dq0), (dt, tau))
    return q


def predict(robot: Robot, w: Windows, offsets=(0.0, 0.0), substeps: int = SUBSTEPS):
    """The angles the hardware would read (W, N, 2) in every window of ``w``, with sensor ``offsets``."""
    offsets = jnp.asarray(offsets)

    def one(q0, dq0, dt, tau, sign, support):
        shift = jnp.stack([offsets[0], sign * offsets[1]])
        return replay(robot, support, q0 - shift, dq0, dt, tau, substeps) + shift

    return jax.vmap(one)(w.q0, w.dq0, w.dt, w.tau, w.sign, w.support)


def errors(predicted, w: Windows):
    """The angle errors (rad, (W, N, 2)), wrapped and zero where masked."""
    return wrap_angle(predicted - w.q) * w.mask[..., None]


def window_rms(predicted, w: Windows):
    """Each window's RMS angle error (rad, (W, 2): shoulder, elbow) over its compared samples."""
    e = errors(predicted, w)
    return jnp.sqrt(jnp.sum(e**2, axis=1) / jnp.sum(w.mask, axis=1)[:, None])
