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

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxbrach as jb  # noqa: E402

from .peers import DT, SCENARIO, NumpyPeer, check_peer, make_bare, make_diffrax, problem, starts  # noqa: E402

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
