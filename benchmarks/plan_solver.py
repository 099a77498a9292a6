"""The plan solver: the bound's hand-written Levenberg-Marquardt against optimistix's, on one plan.

The problem is ``python -m tuning bound``'s first solve on the tailed climb's first stride
(``climb-tail-fl`` with one target stride, the plan fitted to its 1 ms trace, 0.6 rad, float64):
the same residual function for both solvers, from the same start. The hand-written solver builds
the Jacobian stride by stride (``tuning.plan.problem.linearise``); optimistix differentiates the
whole residual (forward mode, through lineax's QR). Reported per solver: the largest residual
reached (the bound accepts a plan below ``FEASIBLE`` = 1e-7), steps, and wall time with and
without compiling (the second run of each is timed).

Usage: ``python benchmarks/plan_solver.py [--strides 1] [--steps 300] [--json]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import optimistix as optx  # noqa: E402

import jaxbrach as jb  # noqa: E402
from tuning.plan import problem, solve, walk  # noqa: E402 (the solver and its problem: internals, compared)


def start(strides: int, steps: int):
    sc = jb.scenario("climb-tail-fl")
    sc = dataclasses.replace(sc, config=dataclasses.replace(sc.config, target_strides=strides))
    pb = walk.problem_of(sc, steps=steps)
    params = jb.cast(sc.params(), jnp.float64)
    config = dataclasses.replace(sc.config, output="trace", decimate=1, dt=1e-3)
    _, trace = jb.simulate(config, params, jnp.asarray(sc.q0, jnp.float64))
    return pb, jnp.asarray(walk.from_trace(pb, trace)), float(sc.world.slope)


def hand(pb, z0, slope, iters):
    s = solve.levenberg_marquardt(pb, z0, slope, iters=iters)
    return s.worst, s.iterations


def library(solver):
    compiled = {}  # one residual function per problem, so that the second run reuses the compiled solve

    def run(pb, z0, slope, iters):
        fn = compiled.setdefault(id(pb), jax.jit(lambda z, args: problem.residual(z, args, pb)))
        sol = optx.least_squares(fn, solver, z0, args=jnp.asarray(slope), max_steps=iters, throw=False)
        worst = float(jnp.max(jnp.abs(fn(sol.value, jnp.asarray(slope)))))
        return worst, int(sol.stats["num_steps"])

    return run


TOL = dict(rtol=1e-12, atol=1e-12, norm=optx.max_norm)  # stop on the residual, as the bound does


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--strides", type=int, default=1)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--iters", type=int, default=800)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    pb, z0, slope = start(args.strides, args.steps)
    size = int(z0.shape[0])
    rows = []
    solvers = (
        ("hand-written LM (Marquardt scaling)", hand),
        ("optimistix LevenbergMarquardt", library(optx.LevenbergMarquardt(**TOL))),
        ("optimistix Dogleg", library(optx.Dogleg(**TOL))),
        ("optimistix GaussNewton", library(optx.GaussNewton(**TOL))),
    )
    for name, fn in solvers:
        t0 = time.perf_counter()
        fn(pb, z0, slope, args.iters)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        worst, iterations = fn(pb, z0, slope, args.iters)
        rows.append(
            dict(
                solver=name,
                largest_residual=worst,
                steps=iterations,
                first_s=round(first, 2),
                second_s=round(time.perf_counter() - t0, 2),
                feasible=worst < problem.FEASIBLE,
            )
        )
    doc = dict(strides=args.strides, steps=args.steps, variables=size, slope=slope, results=rows)
    if args.json:
        print(json.dumps(doc, indent=1))
        return
    print(f"plan: {args.strides} stride(s), {args.steps} RK4 steps each, {size} variables, slope {slope} rad")
    print("| solver | largest residual | steps | first run (s, with compile) | second run (s) |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['solver']} | {r['largest_residual']:.2e} | {r['steps']} | {r['first_s']} | {r['second_s']} |")


if __name__ == "__main__":
    main()
