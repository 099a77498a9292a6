"""The Monte-Carlo runner against ``jaxbrach bench``'s rollout path, side by side in one process.

Same scenario (climb-fl, feedback linearization), float32, 1 ms steps, the same horizon and the
same number of rollouts, on one device (no forced host devices: set ``--devices`` to split both
over forced CPU devices instead, ``shard_map`` as bench and the runner do). Systems:

``bench``            ``jit(rollout_batch)`` with shared params, climb-fl's q0 +- 0.05 rad
                     (``jaxbrach.bench.throughput``'s ``jaxbrach`` system, unsharded).
``bench-batched``    the same with ``params_batched=True``: every rollout's own SimParams, those of
                     the Monte-Carlo draws of the ``mass`` study (a perturbed plant per rollout,
                     the controller on the nominal model), q0 from the draws.
``mc-q0``            ``run_study`` of ``--random q0=0.016`` (+- 0.05 rad around q0, from rest, the
                     plant nominal): like-with-like with ``bench``.
``mc-mass``          ``run_study`` of ``--random q0=0.016,mass=0.25``: like-with-like with
                     ``bench-batched``.

Rollout-steps/s: bench counts batch x horizon steps; the runner counts the steps its rollouts
actually ran (``run["per_controller"]["fl"]["rollout_steps"]``): a rollout that ends early
counts fewer, while bench's masked steps after a rollout's end count. Hence also the ratio of
rollouts/s (time for the same rollouts). Each system is compiled and run once, then timed
``--repeats`` times in rounds (bench, bench-batched, mc-q0, mc-mass, then again), best wall and
best CPU time (process time, all threads) each; the ratios are the runner's over bench's. CPU
time is the steadier on a shared machine. To compare two versions of the runner, run this script
in each version's environment in one sitting.

Usage: ``python benchmarks/mc_vs_bench.py [--n 8192] [--duration 3] [--repeats 3] [--lanes L ...]``
"""

from __future__ import annotations

import argparse
import os
import sys

_ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
_ap.add_argument("--n", type=int, default=8192, help="rollouts per system")
_ap.add_argument("--duration", type=float, default=3.0, help="horizon, s")
_ap.add_argument("--repeats", type=int, default=3)
_ap.add_argument("--lanes", type=int, nargs="*", default=[], help="runner lane widths to time (default: run_study's)")
_ap.add_argument("--block", type=int, default=None, help="runner refill block (default: run_study's)")
_ap.add_argument("--devices", type=int, default=1)
_ap.add_argument("--skip-bench", action="store_true")
_ap.add_argument("--studies", default="q0,mass", help="which runner studies (and bench systems) to time: q0, mass")
ARGS = _ap.parse_args()
if ARGS.devices > 1:
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={ARGS.devices}"
    ).strip()

import dataclasses  # noqa: E402
import inspect  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxbrach as jb  # noqa: E402
from jaxbrach.studies import montecarlo as mc  # noqa: E402 (draws and sim_params: the runner's own inputs)

SCENARIO = "climb-fl"


def log(msg):
    print(msg, file=sys.stderr, flush=True)


def timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def bench_system(n, duration, batched):
    sc = jb.scenario(SCENARIO)
    config = dataclasses.replace(sc.config, duration=duration, output="summary")
    steps = config.n_steps
    if batched:
        study = mc.Study(
            scenario=SCENARIO,
            n=n,
            design="random",
            axes=(("q0", (0.016,)), ("mass", (0.25,))),
            controllers=("fl",),
            duration=duration,
        )
        d = mc.draws(study, np.arange(n))
        params = jax.vmap(lambda dd: mc.sim_params(study, "fl", dd))(d)
        params = jb.cast(params, jnp.float32)
        q0 = jnp.asarray(d.q0, jnp.float32)
    else:
        params = jb.cast(sc.params(), jnp.float32)
        q0 = np.array(sc.q0, float) + np.random.default_rng(0).uniform(-0.05, 0.05, (n, 2))
        q0[0] = 0.0 + np.array(sc.q0)
        q0 = jnp.asarray(q0, jnp.float32)
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("batch",))
    spec = jax.sharding.PartitionSpec
    p_spec = spec("batch") if batched else spec()

    def fn(p, q):
        return jb.rollout_batch(config, p, q, params_batched=batched)

    if len(jax.devices()) > 1:
        fn = jax.shard_map(fn, mesh=mesh, in_specs=(p_spec, spec("batch")), out_specs=spec("batch"), check_vma=False)
    compiled = jax.jit(fn).lower(params, q0).compile()

    def run():
        jax.block_until_ready(compiled(params, q0))
        return n * steps

    return run


def mc_system(n, duration, axes, lanes, block):
    study = mc.Study(scenario=SCENARIO, n=n, design="random", axes=axes, controllers=("fl",), duration=duration)
    kw = {} if block is None else dict(block=block)
    if lanes is not None:
        kw["lanes"] = lanes

    def run():
        r = mc.run_study(study, chunk=n, progress=False, **kw)
        return r.run["per_controller"]["fl"]["rollout_steps"], r

    return run


def main():
    assert jnp.zeros(()).dtype == jnp.float32, "x64 must be off (float32, as bench measures)"
    n, dur = ARGS.n, ARGS.duration
    default_lanes = inspect.signature(mc.run_study).parameters["lanes"].default
    systems = {}
    which = ARGS.studies.split(",")
    if not ARGS.skip_bench:
        if "q0" in which:
            systems["bench"] = bench_system(n, dur, False)
        if "mass" in which:
            systems["bench-batched"] = bench_system(n, dur, True)
    for lanes in ARGS.lanes or [None]:
        tag = "" if lanes is None else f" lanes={lanes}"
        if "q0" in which:
            systems["mc-q0" + tag] = mc_system(n, dur, (("q0", (0.016,)),), lanes, ARGS.block)
        if "mass" in which:
            systems["mc-mass" + tag] = mc_system(n, dur, (("q0", (0.016,)), ("mass", (0.25,))), lanes, ARGS.block)
    best = {}
    counts = {}
    for name, run in systems.items():  # compile and warm up
        out, wall, cpu = timed(run)
        log(f"warm-up {name:22s} {wall:7.2f} s wall {cpu:7.2f} s CPU")
    for rep in range(ARGS.repeats):
        for name, run in systems.items():
            out, wall, cpu = timed(run)
            steps = out if isinstance(out, int) else out[0]
            if not isinstance(out, int):
                res = out[1].results()["fl"]["random"]
                c = (res["successes"], tuple(sorted(res["failures"].items())))
                assert counts.setdefault(name, c) == c, f"{name}: counts changed between runs"
            b = best.setdefault(name, [steps, wall, cpu])
            b[1], b[2] = min(b[1], wall), min(b[2], cpu)
            log(f"round {rep} {name:22s} {steps / wall:10.3g} rollout-steps/s wall, {steps / cpu:10.3g} per CPU s")
    print(
        f"\nclimb-fl, float32, {n} rollouts, {dur:g} s horizon, {len(jax.devices())} device(s), "
        f"runner lanes default {default_lanes}, best of {ARGS.repeats}"
    )
    print(
        f"{'system':24s} {'rollout-steps':>14s} {'wall s':>8s} {'CPU s':>8s} {'steps/s wall':>13s} {'steps/CPU s':>12s}"
    )
    for name, (steps, wall, cpu) in best.items():
        print(f"{name:24s} {steps:14d} {wall:8.2f} {cpu:8.2f} {steps / wall:13.3g} {steps / cpu:12.3g}")
    ref = {"mc-q0": "bench", "mc-mass": "bench-batched"}
    for name, (steps, wall, cpu) in best.items():
        base = ref.get(name.split(" ")[0])
        if base in best:
            bs, bw, bc = best[base]
            print(
                f"ratio {name} / {base}: rollout-steps/s wall {steps / wall / (bs / bw):.2f}, CPU "
                f"{steps / cpu / (bs / bc):.2f}; rollouts/s (same {n} rollouts) wall {bw / wall:.2f}, CPU {bc / cpu:.2f}"
            )
    for name, c in counts.items():
        print(f"counts {name}: successes {c[0]}, failures {dict(c[1])}")


if __name__ == "__main__":
    main()
