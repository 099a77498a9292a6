"""Fixed-step RK4 with its free third-order dense output and event location inside a step.

The dense output (the natural continuous extension of classical RK4) reuses the four stage
derivatives, and the guard is located on the cubic Hermite interpolant of its own values and
rates at both ends of the step, so locating an event costs no extra dynamics evaluation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def rk4_stages(f, y, h):
    """The four stage derivatives of classical RK4 for ``y' = f(y, c)``, ``c`` the stage
    fraction of the step (0, 1/2, 1/2, 1). ``f`` returns ``(dy, aux)``; ``aux`` (e.g. the
    torque) is returned per stage."""
    k1, a1 = f(y, 0.0)
    k2, a2 = f(jax.tree.map(lambda x, k: x + 0.5 * h * k, y, k1), 0.5)
    k3, a3 = f(jax.tree.map(lambda x, k: x + 0.5 * h * k, y, k2), 0.5)
    k4, a4 = f(jax.tree.map(lambda x, k: x + h * k, y, k3), 1.0)
    return (k1, k2, k3, k4), (a1, a2, a3, a4)


def dense_weights(theta):
    """Weights ``b_i(theta)`` of RK4's continuous extension; ``b_i(1)`` are ``1/6, 1/3, 1/3, 1/6``."""
    t2 = theta * theta
    t3 = t2 * theta
    b1 = theta - 1.5 * t2 + (2.0 / 3.0) * t3
    b23 = t2 - (2.0 / 3.0) * t3
    b4 = -0.5 * t2 + (2.0 / 3.0) * t3
    return b1, b23, b23, b4


def dense_state(y, ks, h, theta):
    """State at ``t0 + theta h`` (third order); ``theta = 1`` gives the RK4 step."""
    b = dense_weights(theta)
    return jax.tree.map(lambda x, k1, k2, k3, k4: x + h * (b[0] * k1 + b[1] * k2 + b[2] * k3 + b[3] * k4), y, *ks)


def hermite(g0, g1, dg0, dg1, theta):
    """Cubic Hermite on [0, 1] with values ``g0, g1`` and slopes ``dg0, dg1`` (per unit theta),
    and its derivative in theta."""
    t2 = theta * theta
    t3 = t2 * theta
    h00 = 2 * t3 - 3 * t2 + 1
    h10 = t3 - 2 * t2 + theta
    h01 = -2 * t3 + 3 * t2
    h11 = t3 - t2
    value = h00 * g0 + h10 * dg0 + h01 * g1 + h11 * dg1
    slope = (6 * t2 - 6 * theta) * (g0 - g1) + (3 * t2 - 4 * theta + 1) * dg0 + (3 * t2 - 2 * theta) * dg1
    return value, slope


def hermite_peak(g0, g1, dg0, dg1):
    """Interior maximum of the cubic Hermite on [0, 1] when it rises at 0 and falls at 1.

    Returns ``(theta, value)``: where the maximum is and the interpolant's value there, or
    ``(1, -inf)`` where ``dg0 <= 0`` or ``dg1 >= 0`` (no interior maximum). A guard negative at
    both ends of a step but positive at this peak was crossed twice inside the step.
    """
    rising = (dg0 > 0) & (dg1 < 0)
    # where it does not rise nothing below is used; a benign cubic in its place keeps reverse
    # mode's zero cotangent from meeting an infinite slope (0 * inf = nan) on the unused path
    g0, g1, dg0, dg1 = (jnp.where(rising, v, benign) for v, benign in zip((g0, g1, dg0, dg1), (0.0, 0.0, 1.0, -2.0)))
    gap = g0 - g1
    # the derivative a theta^2 + b theta + c changes sign exactly once in (0, 1) when rising
    a = 6 * gap + 3 * dg0 + 3 * dg1
    b = -6 * gap - 4 * dg0 - 2 * dg1
    c = dg0
    disc = jnp.maximum(b * b - 4 * a * c, 0.0)
    q = -0.5 * (b + jnp.where(b >= 0, 1.0, -1.0) * jnp.sqrt(disc))  # no cancellation
    r1 = c / jnp.where(q == 0, 1.0, q)  # the root of the two whose product is c / a, sum -b / a
    r2 = q / jnp.where(a == 0, 1.0, a)
    # the larger of the cubic at the two roots, each clipped to [0, 1]: the derivative changes sign
    # once inside, and a root that rounding puts on (or just past) an end is clipped there
    t1 = jnp.clip(jnp.where(q != 0, r1, 0.5), 0.0, 1.0)
    t2 = jnp.clip(jnp.where(a != 0, r2, 0.5), 0.0, 1.0)
    v1, _ = hermite(g0, g1, dg0, dg1, t1)
    v2, _ = hermite(g0, g1, dg0, dg1, t2)
    second = v2 > v1
    theta = jnp.where(rising, jnp.where(second, t2, t1), 1.0)
    value = jnp.where(second, v2, v1)
    return theta, jnp.where(rising, value, -jnp.inf)


def locate_crossing(g0, g1, dg0, dg1, found, iterations: int = 3, peak=None):
    """Fraction ``theta`` in [0, 1] where the guard's Hermite interpolant first crosses zero upwards.

    ``peak``: ``(graze, theta_p, value_p)`` from :func:`hermite_peak`; where ``graze`` the guard
    is negative at both ends and crosses twice, and the root is sought in ``[0, theta_p]`` from
    the guess of a parabola through the peak. Otherwise from the secant guess in ``[0, 1]``.
    Newton iterations under ``stop_gradient``, then one differentiable Newton step, so
    gradients equal those of the exact root (implicit function theorem): ``dtheta = -dg / g'``.
    Where ``found`` is false the result is 1 and every division is made safe first, so no NaN
    reaches gradients through the branch not taken.
    """
    safe_gap = jnp.where(found, g0 - g1, 1.0)
    theta = jnp.where(found, g0 / safe_gap, 1.0)
    end = 1.0
    if peak is not None:
        graze, theta_p, value_p = peak
        rise = jnp.where(found & graze, value_p - g0, 1.0)
        guess = theta_p * (1.0 - jnp.sqrt(jnp.clip(jnp.where(found & graze, value_p, 0.0) / rise, 0.0, 1.0)))
        theta = jnp.where(graze, guess, theta)
        end = jnp.where(graze, theta_p, 1.0)
    sg = jax.lax.stop_gradient
    g0s, g1s, d0s, d1s, ends = sg(g0), sg(g1), sg(dg0), sg(dg1), sg(jnp.asarray(end))
    theta = sg(jnp.clip(theta, 0.0, ends))

    def newton(_, theta):
        value, slope = hermite(g0s, g1s, d0s, d1s, theta)
        ok = found & (slope > 0)
        return jnp.clip(theta - jnp.where(ok, value / jnp.where(ok, slope, 1.0), 0.0), 0.0, ends)

    # a loop, not unrolled: XLA's CPU backend then evaluates the guard values once per step
    # instead of again inside each unrolled iteration and each later use of the result
    theta = jax.lax.fori_loop(0, iterations, newton, theta)
    value, slope = hermite(g0, g1, dg0, dg1, theta)
    ok = found & (slope > 0)
    theta = theta - jnp.where(ok, value / jnp.where(ok, slope, 1.0), 0.0)
    return jnp.where(found, jnp.clip(theta, 0.0, 1.0), 1.0)
