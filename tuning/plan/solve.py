"""Solving a plan: its residuals driven to zero by Levenberg-Marquardt."""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .problem import FEASIBLE, Problem, linearise, residual

compiled_residual = jax.jit(residual)
compiled_linearise = jax.jit(linearise)


class Solve(NamedTuple):
    z: np.ndarray
    cost: float
    worst: float  # the largest |residual|
    iterations: int
    seconds: float


def levenberg_marquardt(problem: Problem, z, slope, iters=800, mu=1e-3, tol=FEASIBLE) -> Solve:
    """Drive the residuals of plan ``z`` at ``slope`` (rad) to zero: damped Gauss-Newton steps,
    ``mu`` scaled by the diagonal of ``J^T J`` (Marquardt), raised on a rejected step, lowered on
    an accepted one; stops when the largest residual is below ``tol`` or no step helps."""
    start = time.perf_counter()
    z = jnp.asarray(z)
    args = (jnp.asarray(slope, z.dtype), problem)
    r, j = compiled_linearise(z, *args)
    cost = float(r @ r)
    it = 0
    for it in range(1, iters + 1):  # noqa: B007 (the count is reported after the loop)
        if float(jnp.max(jnp.abs(r))) < tol:
            break
        jtj = j.T @ j
        g = j.T @ r
        d = jnp.diag(jtj) + 1e-12
        accepted = False
        for _ in range(12):
            step = -jnp.linalg.solve(jtj + mu * jnp.diag(d), g)
            r_new = compiled_residual(z + step, *args)
            cost_new = float(r_new @ r_new)
            if np.isfinite(cost_new) and cost_new < cost:
                z, cost, accepted = z + step, cost_new, True
                mu = max(mu / 3.0, 1e-9)
                break
            mu *= 4.0
        if not accepted:
            break
        r, j = compiled_linearise(z, *args)
    worst = float(jnp.max(jnp.abs(r)))
    return Solve(np.asarray(z), cost, worst, it, time.perf_counter() - start)
