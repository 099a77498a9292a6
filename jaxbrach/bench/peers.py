"""The benchmark's problem (climb-fl, batched starts) and the peers jaxbrach is measured against:
a bare RK4 of the plant, diffrax, and a NumPy / SciPy implementation written for the benchmark
and checked against jaxbrach (:func:`check_peer`). diffrax and SciPy are imported on use (the
``bench`` extra)."""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar  # module level: dataclasses must see it

import jax
import jax.numpy as jnp
import numpy as np

import jaxbrach as jb

SCENARIO = "climb-fl"
DT = 1e-3


def problem(dtype):
    """climb-fl's config, params (cast to dtype) and its starting configuration."""
    sc = jb.scenario(SCENARIO)
    return sc, jb.cast(sc.params(), dtype)


def starts(batch: int, dtype, seed: int = 0) -> np.ndarray:
    """Starting configurations: climb-fl's q0 plus up to +-0.05 rad per joint (rollout 0 exact)."""
    q0 = np.array(jb.scenario(SCENARIO).q0, dtype=float)
    noise = np.random.default_rng(seed).uniform(-0.05, 0.05, (batch, 2))
    noise[0] = 0.0
    return (q0 + noise).astype(np.dtype(dtype))


def rk4_step(f, y, h):
    """One classical RK4 step of ``y' = f(y)`` over pytrees (the peer's own, not jaxbrach's)."""

    def ahead(k, c):
        return jax.tree.map(lambda x, d: x + c * h * d, y, k)

    k1 = f(y)
    k2 = f(ahead(k1, 0.5))
    k3 = f(ahead(k2, 0.5))
    k4 = f(ahead(k3, 1.0))
    return jax.tree.map(lambda x, a, b, c, d: x + (h / 6) * (a + 2 * b + 2 * c + d), y, k1, k2, k3, k4)


def make_bare(dtype, batch, steps):
    """RK4 of the uncontrolled plant: jaxbrach's model terms and acceleration, zero torque."""
    sc, params = problem(dtype)
    c = jb.chain(params.robot, 0)

    def field(y):
        q, dq = y
        return dq, jb.acceleration(jb.model_terms(c, q, dq), jnp.zeros((), q.dtype))

    def one(q0):
        def body(y, _):
            return rk4_step(field, y, jnp.asarray(DT, q0.dtype)), None

        (q, dq), _ = jax.lax.scan(body, (q0, jnp.zeros_like(q0)), None, length=steps)
        return q, dq

    return jax.vmap(one), (jnp.asarray(starts(batch, dtype)),), (0,)


def _diffrax_rk4():
    """Classical RK4 as a diffrax explicit Runge-Kutta solver (diffrax ships none by that name)."""
    import diffrax

    class RK4(diffrax.AbstractERK):
        tableau: ClassVar[diffrax.ButcherTableau] = diffrax.ButcherTableau(
            a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
            b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
            b_error=np.zeros(4),
            c=np.array([0.5, 0.5, 1.0]),
        )
        interpolation_cls: ClassVar = staticmethod(  # RK4 is not FSAL: linear dense output
            lambda *, t0, t1, y0, y1, k: diffrax.LocalLinearInterpolation(t0=t0, t1=t1, y0=y0, y1=y1)
        )

        def order(self, terms):
            return 4

    return RK4()


def make_diffrax(dtype, batch, steps):
    import diffrax

    sc, params = problem(dtype)
    c = jb.chain(params.robot, 0)
    world = params.world
    handhold = jnp.zeros(2, dtype)

    def vector_field(t, y, args):
        q, dq = y[:2], y[2:]
        terms = jb.model_terms(c, q, dq)
        alpha, dalpha, ddalpha = params.oscillator.at(0, t)
        tau = jb.limit_torque(params.controller.torque(terms, q, dq, alpha, dalpha, ddalpha), params.u_max)
        return jnp.concatenate([dq, jb.acceleration(terms, tau)])

    def grasped(t, y, args, **kwargs):
        value, valid = world.guard(jb.points(c, y[:2]).gripper, handhold, 0)
        return (value >= 0) & valid

    term = diffrax.ODETerm(vector_field)
    solver = _diffrax_rk4()
    t1 = steps * DT

    def one(q0):
        y0 = jnp.concatenate([q0, jnp.zeros_like(q0)])
        sol = diffrax.diffeqsolve(
            term,
            solver,
            t0=0.0,
            t1=t1,
            dt0=DT,
            y0=y0,
            stepsize_controller=diffrax.ConstantStepSize(),
            event=diffrax.Event(grasped),
            saveat=diffrax.SaveAt(t1=True),
            max_steps=steps + 8,
        )
        return sol.ts[-1], sol.ys[-1], sol.stats["num_steps"]

    return jax.vmap(one), (jnp.asarray(starts(batch, dtype)),), (0,)


# ---------------------------------------------------------------------- the NumPy / SciPy peer


class NumpyPeer:
    """climb-fl in NumPy: FL controller, torque limit, oscillator, plastic grasps with role swap.

    A peer implementation written for this benchmark (the equations of jaxbrach/physics/dynamics.py and
    control/controllers.py in NumPy), checked against jaxbrach by :func:`check_peer`. Link parameters
    come from :func:`jaxbrach.chain`. State arrays have shape (B,).
    """

    def __init__(self, dtype):
        sc, params = problem(dtype)
        self.dtype = np.dtype(dtype)
        self.chains = [  # the paper's robot has no rotor: its fields are None
            {k: float(v) for k, v in jb.chain(params.robot, s)._asdict().items() if v is not None} for s in (0, 1)
        ]
        self.lam1, self.lam2 = float(params.controller.lam1), float(params.controller.lam2)
        osc = params.oscillator
        self.alpha0, self.nu0, self.omega = (float(np.asarray(x)[0]) for x in (osc.alpha0, osc.nu0, osc.omega))
        self.u_max = float(params.u_max)
        w = params.world
        self.slope, self.tol, self.min_stride = float(w.slope), float(w.capture_tol), float(w.min_stride)
        self.target = sc.config.target_strides

    def _c(self, support):
        """Chain parameters per rollout (support: (B,) int) as arrays of shape (B,)."""
        a, b = self.chains
        return {k: np.where(support == 1, b[k], a[k]).astype(self.dtype) for k in a}

    def terms(self, c, q1, q2, d1, d2):
        s1, c1, s2, c2 = np.sin(q1), np.cos(q1), np.sin(q2), np.cos(q2)
        s12, c12 = s1 * c2 + c1 * s2, c1 * c2 - s1 * s2
        k = c["m2"] * c["l1"] * c["lc2"]
        m22 = c["i2"] + c["m2"] * c["lc2"] ** 2
        m12 = m22 + k * c2
        m11 = c["i1"] + c["m1"] * c["lc1"] ** 2 + c["m2"] * c["l1"] ** 2 + m22 + 2 * k * c2
        det = m11 * m22 - m12 * m12
        h = k * s2
        g2 = c["m2"] * c["gravity"] * c["lc2"] * s12
        g1 = (c["m1"] * c["lc1"] + c["m2"] * c["l1"]) * c["gravity"] * s1 + g2
        n1 = -h * (2 * d1 * d2 + d2 * d2) + g1 + c["b1"] * d1 + c["c1"] * np.tanh(d1 / c["v_scale"])
        n2 = h * d1 * d1 + g2 + c["b2"] * d2 + c["c2"] * np.tanh(d2 / c["v_scale"])
        return m22 / det, -m12 / det, m11 / det, n1, n2, (s1, c1, s12, c12)

    def field(self, c, clock, q1, q2, d1, d2):
        i11, i12, i22, n1, n2, _ = self.terms(c, q1, q2, d1, d2)
        wt = self.omega * clock
        alpha = self.alpha0 * np.cos(wt) + self.nu0 / self.omega * np.sin(wt)
        dalpha = self.nu0 * np.cos(wt) - self.alpha0 * self.omega * np.sin(wt)
        de = d1 + 0.5 * d2 - dalpha
        x = de + self.lam1 * (q1 + 0.5 * q2 - alpha)
        tau = n2 + ((i11 + 0.5 * i12) * n1 - self.omega**2 * alpha - self.lam1 * de - self.lam2 * x) / (i12 + 0.5 * i22)
        tau = np.clip(tau, -self.u_max, self.u_max)
        r2 = tau - n2
        return d1, d2, -i11 * n1 + i12 * r2, -i12 * n1 + i22 * r2

    def gripper(self, c, q1, q2):
        q12 = q1 + q2
        return c["l1"] * np.sin(q1) + c["l2"] * np.sin(q12), -c["l1"] * np.cos(q1) - c["l2"] * np.cos(q12)

    def guard(self, c, q1, q2, hx, hy):
        """Gripper height above the member + tolerance (global), and its distance ahead along it."""
        gx, gy = self.gripper(c, q1, q2)
        cs, sn = math.cos(self.slope), math.sin(self.slope)
        return -sn * (hx + gx) + cs * (hy + gy) + self.tol, cs * gx + sn * gy

    def impact(self, c_old, c_new, q1, q2, d1, d2):
        """Plastic grasp: relabel, then conserve the joint momenta about the new handhold."""
        q12 = q1 + q2
        vx = c_old["l1"] * d1 * np.cos(q1) + c_old["l2"] * (d1 + d2) * np.cos(q12)
        vy = c_old["l1"] * d1 * np.sin(q1) + c_old["l2"] * (d1 + d2) * np.sin(q12)
        n1 = np.pi - np.mod(np.pi - (q12 - np.pi), 2 * np.pi)
        n2, e1, e2 = -q2, d1 + d2, -d2
        i11, i12, i22, _, _, (s1, c1, s12, c12) = self.terms(c_new, n1, n2, 0 * d1, 0 * d2)
        lever1 = c_new["m1"] * c_new["lc1"] + c_new["m2"] * c_new["l1"]
        lever2 = c_new["m2"] * c_new["lc2"]
        p2 = lever2 * (c12 * vx + s12 * vy)
        p1 = lever1 * (c1 * vx + s1 * vy) + p2
        return n1, n2, e1 + i11 * p1 + i12 * p2, e2 + i12 * p1 + i22 * p2

    def run(self, q0: np.ndarray, steps: int):
        """Masked-reset RK4 over the batch; returns (strides, first grasp time) per rollout."""
        b = q0.shape[0]
        q1, q2 = q0[:, 0].astype(self.dtype), q0[:, 1].astype(self.dtype)
        d1, d2 = np.zeros_like(q1), np.zeros_like(q2)
        support = np.zeros(b, int)
        strides = np.zeros(b, int)
        t0 = np.zeros(b, self.dtype)  # oscillator clock origin
        first = np.full(b, np.nan)
        hx, hy = np.zeros(b, self.dtype), np.zeros(b, self.dtype)
        h = self.dtype.type(DT)
        c = self._c(support)
        g_old, _ = self.guard(c, q1, q2, hx, hy)
        for n in range(steps):  # the peer's time loop (NumPy has no compiled scan)
            t = self.dtype.type(n * DT)
            clock = t - t0
            y = (q1, q2, d1, d2)
            k1 = self.field(c, clock, *y)
            k2 = self.field(c, clock + h / 2, *(a + h / 2 * k for a, k in zip(y, k1)))
            k3 = self.field(c, clock + h / 2, *(a + h / 2 * k for a, k in zip(y, k2)))
            k4 = self.field(c, clock + h, *(a + h * k for a, k in zip(y, k3)))
            q1, q2, d1, d2 = (a + h / 6 * (p + 2 * r + 2 * s + u) for a, p, r, s, u in zip(y, k1, k2, k3, k4))
            g_new, ahead = self.guard(c, q1, q2, hx, hy)
            grasp = (g_old < 0) & (g_new >= 0) & (ahead >= self.min_stride) & (strides < self.target)
            if grasp.any():
                new_support = 1 - support
                gx, gy = self.gripper(c, q1, q2)
                post = self.impact(c, self._c(new_support), q1, q2, d1, d2)
                q1, q2, d1, d2 = (np.where(grasp, p, a) for p, a in zip(post, (q1, q2, d1, d2)))
                hx, hy = np.where(grasp, hx + gx, hx), np.where(grasp, hy + gy, hy)
                first = np.where(grasp & np.isnan(first), t + h, first)
                strides = strides + grasp
                support = np.where(grasp, new_support, support)
                t0 = np.where(grasp, t + h, t0)
                c = self._c(support)
                g_new, _ = self.guard(c, q1, q2, hx, hy)
            g_old = g_new
        return strides, first

    # --- scipy: one rollout at a time, one solve per stride ---
    def solve_ivp_rollout(self, q0: np.ndarray, duration: float):
        from scipy.integrate import solve_ivp

        one = lambda a: np.asarray([a], self.dtype)  # noqa: E731
        y = np.array([q0[0], q0[1], 0.0, 0.0], float)
        t, support, strides, hx, hy, first = 0.0, 0, 0, 0.0, 0.0, math.nan
        while t < duration and strides < self.target:
            c = self._c(np.array([support]))
            t_start = t

            def fun(tt, yy):
                return np.concatenate(self.field(c, tt - t_start, *(one(v) for v in yy))).astype(float)

            def event(tt, yy, hx=hx, hy=hy):
                g, ahead = self.guard(c, one(yy[0]), one(yy[1]), hx, hy)
                return float(g[0]) if ahead[0] >= self.min_stride else -1.0

            event.terminal, event.direction = True, 1.0
            sol = solve_ivp(fun, (t, duration), y, method="RK45", rtol=1e-6, atol=1e-9, events=event)
            t = float(sol.t[-1])
            if sol.status != 1:
                break
            q1, q2, d1, d2 = (one(v) for v in sol.y_events[0][0])
            gx, gy = self.gripper(c, q1, q2)
            post = self.impact(c, self._c(np.array([1 - support])), q1, q2, d1, d2)
            y = np.array([float(p[0]) for p in post])
            hx, hy = hx + float(gx[0]), hy + float(gy[0])
            first = t if strides == 0 else first
            strides, support = strides + 1, 1 - support
        return strides, first, t


def check_peer(dtype=jnp.float64, steps: int = 3000) -> dict:
    """First grasp time of rollout 0 (climb-fl's own start) from jaxbrach, NumPy and solve_ivp."""
    sc, params = problem(dtype)
    config = dataclasses.replace(sc.config, duration=steps * DT)
    q0 = starts(1, dtype)
    ref = float(jb.simulate(config, params, jnp.asarray(q0[0])).grasp_times[0])
    peer = NumpyPeer(dtype)
    _, first = peer.run(q0, steps)
    _, first_ivp, _ = peer.solve_ivp_rollout(q0[0], steps * DT)
    return {"jaxbrach_s": ref, "numpy_s": float(first[0]), "scipy_s": float(first_ivp)}
