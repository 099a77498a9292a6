"""Throughput and memory of hybrid rollouts: jaxbrach against its peers, in one process.

Task: the ``climb-fl`` scenario (feedback linearization climbing a 0.1 rad member, +-5 N m torque
limit, plastic grasps with role swap), 1 ms steps, batches of rollouts from perturbed starting
configurations, float32 and float64. Systems:

``jaxbrach``         ``jit(rollout_batch)`` (what ``simulate`` runs: ``vmap(rollout)`` over blocks
                     of at most 2048 rollouts, one block after another), summary output (memory
                     independent of the horizon).
``jaxbrach-trace``   the same with ``output="trace"`` (one sample per 10 steps).
``jaxbrach-jacfwd``  ``jax.jacfwd`` of the summary's stride lengths and grasp times over five
                     parameters (lam1, lam2, alpha0, nu0, omega), vmapped over the batch.
``bare-rk4``         classical RK4 of the same plant ODE (jaxbrach's ``model_terms`` and
                     ``acceleration``, zero torque), no controller, no guard, no resets: the
                     practical limit of a batched RK4 of these equations on this machine.
``diffrax``          ``diffrax.diffeqsolve`` vmapped: fixed-step RK4 (same dt) of the same
                     closed-loop vector field (jaxbrach's model, controller, torque limit and
                     oscillator), terminated by a boolean event at the first valid grasp. One
                     stride only: diffrax has no reset map, so a multi-stride peer would be a
                     Python loop of solves.
``numpy``            a NumPy peer implementation (written here, checked against jaxbrach at the
                     start of each run): RK4 vectorised over the batch, grasp detected at the end
                     of the step, masked resets with the plastic impact and role swap.
``scipy``            ``scipy.integrate.solve_ivp`` (RK45, rtol 1e-6, atol 1e-9) with a terminal
                     grasp event, one rollout at a time in a Python loop and one solve per stride
                     (what a typical script does), on the NumPy peer's vector field. A few
                     rollouts are timed; larger batches are extrapolated (``extrapolated``).

Rollout-steps per second counts rollouts x 1 ms steps of simulated time (for scipy, simulated
time / 1 ms). Every jaxbrach step evaluates the guard, the grasp test and the failure checks;
the grasp reset (event location, impact, role swap, new oscillator setting) runs, for a device's
whole slice of the batch, only in the steps where one of its rollouts grasps. So the horizon
must contain grasps: the default one is 3 s at every batch size, which holds climb-fl's first
grasp (2.59-2.64 s for these starts; about half the rollouts make it by 3 s).

Compile time: ``jit(...).lower(...).compile()``. Peak memory: for compiled JAX programs XLA's
``memory_analysis()`` of the compiled function (arguments + outputs + temporaries - aliased),
for NumPy/SciPy the ``tracemalloc`` peak of the run. Timings are the best of ``--repeats`` runs
after one warm-up. On CPU the batch is also split over forced host devices (one per core,
``--xla_force_host_platform_device_count`` set below, before JAX is imported; ``shard_map``, each
device running its slice on its own) and the faster of the two layouts is the system's number;
both are in the JSON (``sharded``).

Usage: ``jaxbrach bench [--json] [--quick] [--plot FILE]`` (or ``python -m jaxbrach.bench.throughput``,
with ``XLA_FLAGS`` set as ``jaxbrach bench`` sets it).
"""

from __future__ import annotations

import os
import sys

_CORES = os.cpu_count() or 1

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from typing import ClassVar  # noqa: E402  (module level: dataclasses must see it)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxbrach as jb  # noqa: E402

SCENARIO = "climb-fl"
DT = 1e-3
WRT = ("lam1", "lam2", "alpha0", "nu0", "omega")
DTYPES = {"float32": jnp.float32, "float64": jnp.float64}


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------- the plan


@dataclasses.dataclass(frozen=True)
class Plan:
    """Which systems run at which (dtype, batch), and how long the horizons are."""

    jaxbrach: dict  # dtype -> batches
    trace: dict
    jacfwd: dict
    bare: dict
    diffrax: dict
    numpy: dict
    scipy_rollouts: int  # rollouts actually timed for scipy (then extrapolated)
    work: float  # target rollout-steps per timed run
    min_steps: int
    max_steps: int
    repeats: int
    shard_min_batch: int  # also try the sharded layout from this batch up


FULL = Plan(
    jaxbrach={"float32": (1, 64, 1024, 4096, 16384, 65536), "float64": (1, 4096, 65536)},
    trace={"float32": (1, 4096), "float64": ()},
    jacfwd={"float32": (1, 1024), "float64": ()},
    bare={"float32": (1, 64, 1024, 4096, 65536), "float64": (4096,)},
    diffrax={"float32": (1, 64, 1024, 4096), "float64": (4096,)},
    numpy={"float32": (1, 1024, 4096, 65536), "float64": (4096,)},
    scipy_rollouts=2,
    work=2e6,
    min_steps=3000,  # 3 s: every horizon holds grasps (see the module docstring)
    max_steps=3000,
    repeats=2,
    shard_min_batch=4096,
)
QUICK = Plan(
    jaxbrach={"float32": (1, 1024), "float64": ()},
    trace={"float32": (), "float64": ()},
    jacfwd={"float32": (), "float64": ()},
    bare={"float32": (1024,), "float64": ()},
    diffrax={"float32": (1024,), "float64": ()},
    numpy={"float32": (1024,), "float64": ()},
    scipy_rollouts=1,
    work=2e5,
    min_steps=3000,  # 3 s: the horizon holds grasps
    max_steps=3000,
    repeats=1,
    shard_min_batch=1024,
)
TINY = Plan(  # for the test suite's smoke run only (trace and jacfwd compile too long for it)
    jaxbrach={"float32": (2,), "float64": ()},
    trace={"float32": (), "float64": ()},
    jacfwd={"float32": (), "float64": ()},
    bare={"float32": (2,), "float64": ()},
    diffrax={"float32": (2,), "float64": ()},
    numpy={"float32": (2,), "float64": ()},
    scipy_rollouts=1,
    work=40,
    min_steps=20,
    max_steps=20,
    repeats=1,
    shard_min_batch=2**62,
)


def horizon_steps(plan: Plan, batch: int) -> int:
    return int(min(plan.max_steps, max(plan.min_steps, plan.work // batch)))


# ------------------------------------------------------------------------------- the problem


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


def memory_mb(compiled) -> float:
    m = compiled.memory_analysis()
    if m is None:
        return float("nan")
    total = m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes - m.alias_size_in_bytes
    return total / 1e6


def time_compiled(compiled, args, repeats: int) -> tuple[float, float]:
    """Best wall time and best process CPU time (s, all threads) of a first run and ``repeats``
    more; a first run over 2 s is the only one (the program is compiled ahead of time). CPU time
    is the steadier of the two on a shared machine."""
    t0, c0 = time.perf_counter(), time.process_time()
    jax.block_until_ready(compiled(*args))
    best, best_cpu = time.perf_counter() - t0, time.process_time() - c0
    if best > 2.0:
        return best, best_cpu
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(compiled(*args))
        best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
    return best, best_cpu


def batch_sharding():
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("batch",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))


def run_jax(fn, args, batch_args: tuple[int, ...], batch: int, steps: int, repeats: int, shard: bool):
    """Compile ``fn`` for ``args`` (optionally split over the devices), time it.

    Sharded, every device runs ``fn`` on its slice of the batch with no collective
    (``shard_map``, as the Monte-Carlo runner does): a batch-level condition such as jaxbrach's
    skipped grasp branch is then decided per device, not by an all-reduce every step."""
    if shard:
        s = batch_sharding()
        args = tuple(jax.device_put(a, s) if i in batch_args else a for i, a in enumerate(args))
        spec = jax.sharding.PartitionSpec
        fn = jax.shard_map(
            fn,
            mesh=s.mesh,
            in_specs=tuple(spec("batch") if i in batch_args else spec() for i in range(len(args))),
            out_specs=spec("batch"),
            check_vma=False,
        )
    jitted = jax.jit(fn)
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    seconds, cpu_seconds = time_compiled(compiled, args, repeats)
    return dict(
        rollout_steps_per_s=batch * steps / seconds,
        compile_s=compile_s,
        peak_mem_mb=memory_mb(compiled),
        seconds=seconds,
        cpu_seconds=cpu_seconds,
    )


def measure_jax(system, dtype_name, batch, steps, plan, make):
    """Run one JAX system unsharded and (when worthwhile) sharded; return the faster record(s)."""
    fn, args, batch_args = make()
    layouts = [False]
    n = jax.device_count()
    if n > 1 and batch >= plan.shard_min_batch and batch % n == 0:
        layouts.append(True)
    records = []
    for shard in layouts:
        r = run_jax(fn, args, batch_args, batch, steps, plan.repeats, shard)
        records.append(
            dict(
                system=system, dtype=dtype_name, batch=batch, steps=steps, sharded=shard, devices=n if shard else 1, **r
            )
        )
        log(
            f"  {system:16s} {dtype_name} B={batch:6d} {'sharded' if shard else 'single ':8s}"
            f" {r['rollout_steps_per_s']:10.3g} rollout-steps/s  compile {r['compile_s']:5.1f} s"
            f"  mem {r['peak_mem_mb']:8.2f} MB"
        )
    return records


# ------------------------------------------------------------------------------- JAX systems


def make_jaxbrach(dtype, batch, steps, output="summary"):
    sc, params = problem(dtype)
    config = dataclasses.replace(sc.config, duration=steps * DT, dt=DT, output=output)
    q0 = jnp.asarray(starts(batch, dtype))
    fn = lambda q: jb.rollout_batch(config, params, q)  # noqa: E731  (what jb.simulate runs)
    return fn, (q0,), (0,)


def with_theta(params, theta):
    """params with (lam1, lam2, alpha0, nu0, omega) = theta (oscillator entries broadcast)."""
    osc = params.oscillator
    shape = jnp.shape(osc.alpha0)
    return dataclasses.replace(
        params,
        controller=dataclasses.replace(params.controller, lam1=theta[0], lam2=theta[1]),
        oscillator=jb.Oscillator(*(jnp.broadcast_to(theta[i], shape) for i in (2, 3, 4))),
    )


def make_jacfwd(dtype, batch, steps):
    sc, params = problem(dtype)
    config = dataclasses.replace(sc.config, duration=steps * DT, dt=DT)
    theta = jnp.array(
        [
            params.controller.lam1,
            params.controller.lam2,
            params.oscillator.alpha0[0],
            params.oscillator.nu0[0],
            params.oscillator.omega[0],
        ],
        dtype,
    )

    def quantities(th, q):
        s = jb.rollout(config, with_theta(params, th), q)
        return s.stride_lengths, s.grasp_times

    # one jacfwd of the batch, as jaxbrach.jacobian does: the same Jacobian as a vmap of per-rollout
    # jacfwds, and the grasp reset runs only in steps where some rollout grasps
    fn = jax.jacfwd(jax.vmap(quantities, in_axes=(None, 0)))
    return fn, (theta, jnp.asarray(starts(batch, dtype))), (1,)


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

    A peer implementation written for this benchmark (the equations of jaxbrach/_dynamics.py and
    _controllers.py in NumPy), checked against jaxbrach by :func:`check_peer`. Link parameters
    come from :func:`jaxbrach.chain`. State arrays have shape (B,).
    """

    def __init__(self, dtype):
        sc, params = problem(dtype)
        self.dtype = np.dtype(dtype)
        self.chains = [{k: float(v) for k, v in jb.chain(params.robot, s)._asdict().items()} for s in (0, 1)]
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


def measure_numpy(dtype_name, batch, steps, plan):
    peer = NumpyPeer(DTYPES[dtype_name])
    q0 = starts(batch, DTYPES[dtype_name])
    best, peak = math.inf, 0
    for _ in range(plan.repeats):
        tracemalloc.start()
        t0 = time.perf_counter()
        peer.run(q0, steps)
        best = min(best, time.perf_counter() - t0)
        peak = max(peak, tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    r = dict(
        system="numpy",
        dtype=dtype_name,
        batch=batch,
        steps=steps,
        sharded=False,
        devices=1,
        rollout_steps_per_s=batch * steps / best,
        compile_s=0.0,
        peak_mem_mb=peak / 1e6,
        seconds=best,
    )
    log(f"  {'numpy':16s} {dtype_name} B={batch:6d} {'':8s} {r['rollout_steps_per_s']:10.3g} rollout-steps/s")
    return [r]


def measure_scipy(dtype_name, batches, plan):
    peer = NumpyPeer(DTYPES[dtype_name])
    steps = plan.max_steps
    q0 = starts(plan.scipy_rollouts, DTYPES[dtype_name])
    peer.solve_ivp_rollout(q0[0], 10 * DT)  # warm-up (imports)
    tracemalloc.start()
    t0 = time.perf_counter()
    simulated = sum(peer.solve_ivp_rollout(q, steps * DT)[2] for q in q0)
    seconds = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    rate = (simulated / DT) / seconds  # rollout-steps per second, one rollout at a time
    log(
        f"  {'scipy':16s} {dtype_name} {plan.scipy_rollouts} rollouts, {simulated:.2f} s simulated:"
        f" {rate:10.3g} rollout-steps/s (a loop: the same at every batch)"
    )
    return [
        dict(
            system="scipy",
            dtype=dtype_name,
            batch=b,
            steps=steps,
            sharded=False,
            devices=1,
            rollout_steps_per_s=rate,
            compile_s=0.0,
            peak_mem_mb=peak / 1e6,
            seconds=seconds * b / plan.scipy_rollouts,
            extrapolated=b != plan.scipy_rollouts,
        )
        for b in batches
    ]


# ------------------------------------------------------------------------------ the whole run


def best_of(results, system, dtype, batch):
    rs = [r for r in results if (r["system"], r["dtype"], r["batch"]) == (system, dtype, batch)]
    return max((r["rollout_steps_per_s"] for r in rs), default=None)


def ratios(results) -> dict:
    """jaxbrach (summary) over each other system, per dtype and batch both measured."""
    out = {}
    for r in results:
        if r["system"] == "jaxbrach":
            continue
        ours = best_of(results, "jaxbrach", r["dtype"], r["batch"])
        theirs = best_of(results, r["system"], r["dtype"], r["batch"])
        if ours and theirs:
            out[f"jaxbrach/{r['system']} {r['dtype']} B={r['batch']}"] = ours / theirs
        ours32 = best_of(results, "jaxbrach", "float32", r["batch"])
        if r["system"] == "scipy" and ours32 and theirs:  # scipy runs float64 only, as scripts do
            out[f"jaxbrach float32/scipy float64 B={r['batch']}"] = ours32 / theirs
    # the forward-mode Jacobian's cost in units of the rollout, as benchmarks/gradients.py states it
    # (time of the Jacobian / time of the rollout, CPU and wall); the single-device layout of both
    for r in results:
        if r["system"] == "jaxbrach-jacfwd" and not r.get("sharded"):
            base = [
                b
                for b in results
                if (b["system"], b["dtype"], b["batch"], b.get("sharded"))
                == ("jaxbrach", r["dtype"], r["batch"], False)
                and b["steps"] == r["steps"]
            ]
            if base:
                for kind, key in (("cpu", "cpu_seconds"), ("wall", "seconds")):
                    out[f"jaxbrach-jacfwd/jaxbrach cost ({kind}) {r['dtype']} B={r['batch']}"] = r[key] / base[0][key]
    return out


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cores": _CORES,
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "load_average_at_start": os.getloadavg() if hasattr(os, "getloadavg") else None,
    }


def run(plan: Plan) -> dict:
    results = []
    log(f"jaxbrach bench: {SCENARIO}, dt = {DT * 1e3:g} ms, {jax.device_count()} {jax.default_backend()} device(s)")
    check = check_peer(steps=plan.max_steps) if plan is not TINY else None
    if check:
        log(f"  peer check, first grasp of rollout 0 (float64): {check}")
    jax_systems = (
        ("jaxbrach", plan.jaxbrach, lambda d, b, n: make_jaxbrach(d, b, n)),
        ("jaxbrach-trace", plan.trace, lambda d, b, n: make_jaxbrach(d, b, n, output="trace")),
        ("jaxbrach-jacfwd", plan.jacfwd, make_jacfwd),
        ("bare-rk4", plan.bare, make_bare),
        ("diffrax", plan.diffrax, make_diffrax),
    )
    for system, table, make in jax_systems:
        for dtype_name, batches in table.items():
            for batch in batches:
                steps = horizon_steps(plan, batch)
                results += measure_jax(
                    system, dtype_name, batch, steps, plan, lambda: make(DTYPES[dtype_name], batch, steps)
                )
    for dtype_name, batches in plan.numpy.items():
        for batch in batches:
            results += measure_numpy(dtype_name, batch, horizon_steps(plan, batch), plan)
    all_batches = sorted({r["batch"] for r in results if r["system"] == "jaxbrach" and r["dtype"] == "float32"})
    results += measure_scipy("float64", all_batches, plan)  # a script would use float64
    return {
        "machine": machine(),
        "scenario": SCENARIO,
        "dt_s": DT,
        "peer_check": check,
        "results": results,
        "ratios": ratios(results),
    }


def plot(report: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.set_prop_cycle(color=plt.cm.tab20.colors)
    keys = sorted({(r["system"], r["dtype"]) for r in report["results"]})
    for system, dtype in keys:
        batches = sorted({r["batch"] for r in report["results"] if (r["system"], r["dtype"]) == (system, dtype)})
        ys = [best_of(report["results"], system, dtype, b) for b in batches]
        ax.plot(batches, ys, marker="o", ls="-" if dtype == "float32" else "--", label=f"{system} ({dtype})")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("batch (rollouts)")
    ax.set_ylabel("rollout-steps per second")
    ax.set_title(f"{SCENARIO}, 1 ms steps, {report['machine']['cores']} cores ({report['machine']['backend']})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    directory = os.path.dirname(os.path.abspath(path))
    with tempfile.NamedTemporaryFile(dir=directory, suffix=os.path.splitext(path)[1], delete=False) as tmp:
        fig.savefig(tmp.name, dpi=120)
    os.replace(tmp.name, path)
    plt.close(fig)


def table(report: dict) -> str:
    lines = [
        f"{'system':16s} {'dtype':8s} {'batch':>6s} {'layout':8s} {'rollout-steps/s':>16s}"
        f" {'compile s':>9s} {'peak MB':>9s}"
    ]
    for r in report["results"]:
        layout = "sharded" if r.get("sharded") else ("extrap." if r.get("extrapolated") else "single")
        lines.append(
            f"{r['system']:16s} {r['dtype']:8s} {r['batch']:6d} {layout:8s}"
            f" {r['rollout_steps_per_s']:16.4g} {r['compile_s']:9.2f} {r['peak_mem_mb']:9.2f}"
        )
    lines.append("ratios (jaxbrach summary / other, best layout of each; 'cost': time / the rollout's time):")
    lines += [f"  {k}: {v:.3g}" for k, v in report["ratios"].items()]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="jaxbrach bench", description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print the report as one JSON object")
    parser.add_argument("--quick", action="store_true", help="a small run (under a minute)")
    parser.add_argument("--plot", metavar="FILE", help="write throughput against batch size (PNG/PDF/SVG)")
    parser.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)  # test-suite smoke run
    args = parser.parse_args(argv)
    plan = TINY if args.tiny else QUICK if args.quick else FULL
    t0 = time.perf_counter()
    report = run(plan)
    report["wall_s"] = time.perf_counter() - t0
    if args.plot:
        plot(report, args.plot)
    print(json.dumps(report, indent=1, default=float) if args.json else table(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
