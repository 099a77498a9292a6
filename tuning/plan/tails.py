"""Tails hung from a two-link plan, grown to their mass and re-solved (the bound with a tail)."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

import jaxbrach as jb

from .problem import FEASIBLE, Plan, Problem, pack, stride_columns, stride_path, unpack
from .solve import levenberg_marquardt


def with_tail(problem: Problem, tail: jb.Link, u_max: float) -> Problem:
    """The two-link ``problem`` with ``tail`` at the elbow, its motor limited to ``u_max`` (N m),
    resting hanging straight down (``theta3 = 0``); the tail joint's friction is the robot's."""
    robot = jb.cast(dataclasses.replace(problem.robot, tail=tail), problem.q0.dtype)
    return dataclasses.replace(
        problem, robot=robot, q0=jnp.append(problem.q0, 0.0), u_max=jnp.append(problem.u_max, u_max)
    )


def tail_scaled(problem: Problem, share: float) -> Problem:
    """``problem`` with its tail's mass, inertia and joint friction scaled by ``share``: the tail
    joint's stiffness ``coulomb / (coulomb_scale * inertia)`` (1/s, what limits RK4's step near
    zero tail rate) stays the full tail's while the tail is grown."""
    robot = problem.robot
    tail = robot.tail
    lighter = dataclasses.replace(tail, mass=tail.mass * share, inertia=tail.inertia * share)
    return dataclasses.replace(
        problem,
        robot=dataclasses.replace(
            robot, tail=lighter, tail_viscous=robot.tail_viscous * share, tail_coulomb=robot.tail_coulomb * share
        ),
    )


def hang_tail(two: Problem, z, tailed: Problem) -> np.ndarray:
    """Two-link plan ``z`` as a warm start for ``tailed`` (the same problem with a tail): the
    tail held hanging straight down (absolute angle zero, so it never nears the member) along
    the planned swing, the elbow and tail torques the tailed body's inverse dynamics there
    (clipped to the limits), each segment start on the branch of the tail angle its segment
    arrives at. Close to a solution when the tail is light."""
    b2, bt = jb.body_of(two.robot), jb.body_of(tailed.robot)
    plan = unpack(two, jnp.asarray(z))
    frac = np.linspace(0.0, 1.0, two.knots)
    sigma = [float(bt.chain(tailed.robot, k % 2).sigma) for k in range(two.strides)]

    def hanging(v, k, angle):  # the tail's coordinate (or its rate) that keeps it vertical
        return jnp.append(v, -v[0] - sigma[k] * (v[1] + (jnp.pi if angle else 0.0)))

    u = []
    for k in range(two.strides):
        c2, _, path, _ = stride_path(two, k, jnp.asarray(z)[stride_columns(two, k)])
        ct = bt.chain(tailed.robot, k % 2)
        knots = []
        for f, y in zip(frac, path[np.round(frac * two.steps).astype(int)]):
            q, dq = y[:2], y[2:]
            ddq = b2.acceleration(b2.terms(c2, q, dq), jb.knot_torque(plan.u[k], f)[0])
            q3, dq3 = hanging(q, k, True), hanging(dq, k, False)
            knots.append(np.asarray(bt.mass_matrix(ct, q3) @ hanging(ddq, k, False) + bt.terms(ct, q3, dq3).bias)[1:])
        u.append(np.clip(knots, -np.asarray(tailed.u_max), np.asarray(tailed.u_max)))
    x = np.asarray(plan.x)
    # a segment start's stride: segment r + 1 of the plan (the first, stride 0's, is rest)
    s = np.array([sigma[(r + 1) // two.segments] for r in range(len(x))])
    x3 = np.stack([x[:, 0], x[:, 1], -x[:, 0] - s * (x[:, 1] + np.pi), x[:, 2], x[:, 3], -x[:, 2] - s * x[:, 3]], 1)
    x3[:, 2] = np.mod(x3[:, 2] + np.pi, 2 * np.pi) - np.pi
    u = jnp.asarray(np.asarray(u))
    for _ in range(len(x3)):
        z3 = pack(Plan(u, plan.t_raw, jnp.asarray(x3)))
        defects = np.concatenate(
            [
                np.asarray(stride_path(tailed, k, z3[stride_columns(tailed, k)])[3]).reshape(-1, 6)
                for k in range(tailed.strides)
            ]
        )
        off = np.flatnonzero(np.abs(defects[:, 2]) > np.pi)
        if not off.size:
            break
        x3[off[0] :, 2] -= 2 * np.pi * np.round(defects[off[0], 2] / (2 * np.pi))
    return np.asarray(z3)


class Grown(NamedTuple):
    """A tail carried up in mass at a fixed slope: the largest share of its mass (and inertia and
    friction, :func:`tail_scaled`) solved, its plan, every solve as ``(share, largest residual,
    iterations, seconds)``, and the growth factor next."""

    share: float
    z: np.ndarray
    solves: list
    factor: float


def grow_tail(
    tailed: Problem,
    z,
    slope,
    share,
    *,
    factor=2.0,
    min_factor=1.02,
    iters=800,
    solves=(),
    progress=None,
    checkpoint=None,
) -> Grown:
    """Carry plan ``z``, solved at ``slope`` (rad) for ``tailed``'s tail scaled by ``share``, up to
    the whole tail: each trial share ``min(1, share * factor)`` warm-started from the last
    solution, the factor's excess over 1 halved on a miss (and grown by half on a success, up to
    2), stopping at the whole tail or when the factor falls below ``min_factor``.
    ``progress(share, solve, ok)`` and ``checkpoint(grown)`` are called after each solve."""
    solves = list(solves)
    while share < 1.0 and factor >= min_factor:
        trial = min(1.0, share * factor)
        s = levenberg_marquardt(tail_scaled(tailed, trial), z, slope, iters=iters)
        ok = s.worst < FEASIBLE
        solves.append((trial, s.worst, s.iterations, s.seconds))
        if ok:
            share, z, factor = trial, s.z, min(2.0, 1.0 + 1.5 * (factor - 1.0))
        else:
            factor = 1.0 + 0.5 * (factor - 1.0)
        if progress is not None:
            progress(trial, s, ok)
        if checkpoint is not None:
            checkpoint(Grown(share, z, solves, factor))
    return Grown(share, np.asarray(z), solves, factor)
