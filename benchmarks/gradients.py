"""Cost, memory and accuracy of gradients through jaxbrach rollouts.

Studies (each prints one line per measurement to stderr and a JSON record to stdout, or to
``--out FILE.json``, written atomically):

``cost``       climb-fl over a 10 s horizon from random starting configurations, float32:
               the forward rollout, the forward-mode Jacobian of every quantity over five
               parameters (lam1, lam2, alpha0, nu0, omega), and reverse-mode per-rollout gradients
               of a scalar (the sum of the stride lengths made) without and with
               ``SimConfig(checkpoint=True)``; wall time (best of ``--repeats`` after a warm-up)
               and XLA's memory figure of the compiled program (``memory_analysis``, see
               :func:`memory_bytes`). Cases
               whose compiled peak exceeds ``--max-gb`` are compiled but not run. Also counts the
               rollouts whose derivatives (for the strides made) are not all finite.
``event``      cost per step of the located grasp (``event="locate"``) against the plain masked
               step-end reset (``event="step_end"``), forward rollouts, interleaved repeats.
``nonsmooth``  float64 examples of what the non-smooth parts do to gradients: the smoothed
               Coulomb friction (finite-difference convergence for two velocity scales), the hard
               torque limit (zero gradient while saturated) against ``smooth_limit=True``, and the
               sliding-mode saturation.

Run: ``.venv/bin/python benchmarks/gradients.py cost --batch 1 1024``, ``... event``,
``... nonsmooth``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

WRT = ("lam1", "lam2", "alpha0", "nu0", "omega")


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def random_q0(batch: int, seed: int = 0) -> np.ndarray:
    """Starting configurations: theta1 in (-1, 1) rad, theta2 in (-1.5, 1.5) rad."""
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(-1.0, 1.0, batch), rng.uniform(-1.5, 1.5, batch)], axis=-1)


def timed(compiled, args, repeats: int) -> tuple[float, float]:
    """Best wall time and best process CPU time (s, all threads) over ``repeats`` runs after a
    warm-up; on a shared machine the CPU time is the steadier of the two."""
    jax.block_until_ready(compiled(*args))  # warm-up
    wall = cpu = float("inf")
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(compiled(*args))
        wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, time.process_time() - c0)
    return wall, cpu


def memory_bytes(compiled) -> int:
    """XLA's buffer assignment for the compiled program: arguments + outputs + temporaries (the
    temporaries hold everything reverse mode stores for the backward pass). The backends'
    ``peak_memory_in_bytes`` is not used: on CPU it omits the temporaries."""
    m = compiled.memory_analysis()
    return m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes - m.alias_size_in_bytes


def shifted(jb, config, params, dtype):
    """``q(delta, q0) -> Quantities`` with each of WRT shifted by ``delta[j]`` on every stride."""
    base = jb.get_parameters(params, WRT)

    def q(delta, q0):
        theta = {n: base[n] + delta[j] for j, n in enumerate(WRT)}
        return jb.quantities(config, jb.with_parameters(params, theta), q0)

    return q, jnp.zeros(len(WRT), dtype)


def made_sum(quantities):
    """Sum of the stride lengths made (nan slots excluded without touching their gradient)."""
    lengths = quantities.stride_lengths
    made = jnp.isfinite(lengths)
    return jnp.sum(jnp.where(made, lengths, 0.0))


def cost(args) -> dict:
    import jaxbrach as jb

    sc = jb.scenario("climb-fl")
    dtype = jnp.float32
    params = jb.cast(sc.params(), dtype)
    base = dataclasses.replace(sc.config, duration=args.duration, decimate=args.decimate)
    records = []
    for batch in args.batch:
        q0 = jnp.asarray(random_q0(batch), dtype)
        cases = {}
        for name, config in (
            ("rollout", base),
            ("jacfwd", base),
            ("grad", base),
            ("grad_checkpoint", dataclasses.replace(base, checkpoint=True)),
        ):
            q, zero = shifted(jb, config, params, dtype)
            fn = {
                "rollout": lambda q0, q=q, zero=zero: jax.vmap(lambda x: q(zero, x))(q0),
                # one jacfwd of the batch, as jaxbrach.jacobian does (the same Jacobian as a vmap of
                # per-rollout jacfwds; the grasp reset then runs only where a rollout grasps)
                "jacfwd": lambda q0, q=q, zero=zero: jax.jacfwd(lambda d: jax.vmap(lambda x: q(d, x))(q0))(zero),
                "grad": lambda q0, q=q, zero=zero: jax.vmap(lambda x: jax.grad(lambda d: made_sum(q(d, x)))(zero))(q0),
            }[name if name != "grad_checkpoint" else "grad"]
            t0 = time.perf_counter()
            compiled = jax.jit(fn).lower(q0).compile()
            compile_s = time.perf_counter() - t0
            peak = memory_bytes(compiled)
            rec = {
                "case": name,
                "batch": batch,
                "duration_s": args.duration,
                "steps": config.n_steps,
                "checkpoint": config.checkpoint,
                "decimate": config.decimate,
                "compile_s": round(compile_s, 2),
                "peak_memory_mb": round(peak / 2**20, 2),
            }
            if peak > args.max_gb * 2**30:
                rec["time_s"] = rec["cpu_s"] = None
                rec["note"] = f"not run: compiled peak {peak / 2**30:.1f} GB > --max-gb {args.max_gb}"
            else:
                wall, cpu = timed(compiled, (q0,), args.repeats)
                rec["time_s"], rec["cpu_s"] = round(wall, 4), round(cpu, 4)
                if name != "rollout":
                    rec.update(finiteness(jax.tree.map(np.asarray, compiled(q0)), name))
            cases[name] = rec
            records.append(rec)
            log(json.dumps(rec))
        if cases["rollout"]["time_s"] and cases["jacfwd"]["time_s"]:
            ratio = {k: round(cases["jacfwd"][k] / cases["rollout"][k], 2) for k in ("time_s", "cpu_s")}
            records.append(
                {
                    "case": "jacfwd_over_rollout",
                    "batch": batch,
                    "ratio_wall": ratio["time_s"],
                    "ratio_cpu": ratio["cpu_s"],
                }
            )
            log(f"batch {batch}: forward-mode Jacobian over {len(WRT)} parameters = {ratio} x the rollout")
    return {
        "study": "cost",
        "scenario": "climb-fl",
        "dtype": "float32",
        "device": str(jax.devices()[0]),
        "records": records,
    }


def finiteness(out, name: str) -> dict:
    """How many rollouts have a non-finite derivative where the value is defined."""
    if name == "jacfwd":
        rows = np.isfinite(out.stride_lengths)  # (B, K, P): nan only beyond the strides made
        made = np.any(rows, axis=-1)
        bad = np.any(made[..., None] & ~rows, axis=(1, 2)) | ~np.all(np.isfinite(out.climb), axis=-1)
        return {"non_finite_rollouts": int(bad.sum()), "strides_made": int(made.sum())}
    return {"non_finite_rollouts": int((~np.all(np.isfinite(out), axis=-1)).sum())}


def event(args) -> dict:
    import jaxbrach as jb

    sc = jb.scenario("climb-fl")
    dtype = jnp.float32
    params = jb.cast(sc.params(), dtype)
    q0 = jnp.asarray(random_q0(args.batch[0]), dtype)
    compiled = {}
    for ev in ("locate", "step_end"):
        config = dataclasses.replace(sc.config, duration=args.duration, event=ev)
        compiled[ev] = (config, jax.jit(jax.vmap(lambda q, c=config: jb.rollout(c, params, q))).lower(q0).compile())
        jax.block_until_ready(compiled[ev][1](q0))
    wall = {ev: float("inf") for ev in compiled}
    cpu = dict(wall)
    for _ in range(args.repeats):  # interleaved, so both see the same machine load
        for ev, (_config, fn) in compiled.items():
            t0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(fn(q0))
            wall[ev] = min(wall[ev], time.perf_counter() - t0)
            cpu[ev] = min(cpu[ev], time.process_time() - c0)
    steps = compiled["locate"][0].n_steps * args.batch[0]
    rec = {
        "study": "event",
        "scenario": "climb-fl",
        "batch": args.batch[0],
        "duration_s": args.duration,
        "device": str(jax.devices()[0]),
        "wall_ns_per_rollout_step": {ev: round(1e9 * t / steps, 2) for ev, t in wall.items()},
        "cpu_ns_per_rollout_step": {ev: round(1e9 * t / steps, 2) for ev, t in cpu.items()},
        "ratio_wall": round(wall["locate"] / wall["step_end"], 3),
        "ratio_cpu": round(cpu["locate"] / cpu["step_end"], 3),
    }
    log(json.dumps(rec))
    return rec


def nonsmooth(args) -> dict:
    jax.config.update("jax_enable_x64", True)
    import jaxbrach as jb

    out = {"study": "nonsmooth", "dtype": "float64"}

    def fd_table(config, params, q0, name, pick, steps=(1e-4, 1e-5, 1e-6)):
        """AD derivative of pick(Quantities) w.r.t. ``name`` and central differences."""
        p0 = float(np.ravel(jb.get_parameters(params, [name])[name])[0])
        f = jax.jit(lambda v: pick(jb.quantities(config, jb.with_parameters(params, {name: v}), q0)))
        ad = float(
            jax.jit(jax.jacfwd(lambda v: pick(jb.quantities(config, jb.with_parameters(params, {name: v}), q0))))(p0)
        )
        fd = {}
        for rel in steps:
            h = rel * max(abs(p0), 1.0)
            fd[f"{rel:g}"] = float((f(p0 + h) - f(p0 - h)) / (2 * h))
        return {"wrt": name, "value": float(f(p0)), "ad": ad, "fd": fd}

    # 1. Coulomb friction c tanh(v / scale): smooth, but sharply curved at the default scale
    sc = jb.scenario("climb-fl")
    config = dataclasses.replace(sc.config, duration=3.0, target_strides=1)
    q0 = jnp.asarray(sc.q0, jnp.float64)
    rows = {}
    for scale in (0.01, 0.1):
        params = sc.params()
        params = dataclasses.replace(params, robot=dataclasses.replace(params.robot, coulomb_scale=scale))
        rows[f"coulomb_scale={scale:g}"] = fd_table(config, params, q0, "omega", lambda s: s.grasp_times[0])
    out["coulomb"] = {"scenario": "climb-fl stride 1 grasp time", **rows}
    log(json.dumps(out["coulomb"]))

    # 2. Hard torque limit vs smooth limit: saturated stretches carry no gradient to the gains
    sc = jb.scenario("swing-up-fl-limited")
    q0 = jnp.zeros(2)
    limit = {}
    for smooth in (False, True):
        config = dataclasses.replace(sc.config, duration=8.0, smooth_limit=smooth)  # smooth: one more swing
        trace_cfg = dataclasses.replace(config, output="trace", decimate=1)
        _, trace = jb.simulate(trace_cfg, sc.params(), q0)
        tau = np.asarray(trace.tau)[np.asarray(trace.stride) == 0]
        saturated = float(np.mean(np.abs(tau) >= 0.999 * sc.u_max))
        key = "smooth_limit" if smooth else "hard_limit"
        limit[key] = {
            "fraction_of_swing_within_0.1%_of_limit": round(saturated, 3),
            "grasp_time": fd_table(config, sc.params(), q0, "lam1", lambda s: s.grasp_times[0]),
            "peak_torque": fd_table(config, sc.params(), q0, "lam1", lambda s: s.max_abs_torque),
        }
    out["torque_limit"] = {"scenario": "swing-up-fl-limited (|tau| <= 4 N m), d/dlam1", **limit}
    log(json.dumps(out["torque_limit"]))

    # 3. Sliding-mode saturation sat(x / eps): the gains act only through the boundary layer
    sc = jb.scenario("swing-up-smc")
    config = dataclasses.replace(sc.config, duration=2.0)
    trace_cfg = dataclasses.replace(config, output="trace", decimate=1)
    _, trace = jb.simulate(trace_cfg, sc.params(), jnp.zeros(2))
    tau = np.asarray(trace.tau)[np.asarray(trace.stride) == 0]
    smc = {"fraction_of_swing_at_motor_limit": round(float(np.mean(np.abs(tau) >= 0.999 * sc.u_max)), 3)}
    for name in ("lam1", "k0", "c2", "eps"):
        smc[name] = fd_table(config, sc.params(), jnp.zeros(2), name, lambda s: s.grasp_times[0])
    out["sliding_mode"] = {"scenario": "swing-up-smc grasp time", **smc}
    log(json.dumps(out["sliding_mode"]))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", choices=("cost", "event", "nonsmooth"))
    parser.add_argument("--batch", type=int, nargs="+", default=None, help="batch sizes (cost: 1 1024; event: 1024)")
    parser.add_argument("--duration", type=float, default=None, help="s, horizon (cost: 10; event: 2)")
    parser.add_argument("--decimate", type=int, default=10, help="steps per checkpointed chunk (cost)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--max-gb", type=float, default=6.0, help="do not run cases whose compiled peak exceeds this")
    parser.add_argument("--out", help="write the JSON record here (atomically)")
    args = parser.parse_args(argv)
    if args.batch is None:
        args.batch = [1, 1024] if args.study == "cost" else [1024]
    if args.duration is None:
        args.duration = 10.0 if args.study == "cost" else 2.0
    record = {"cost": cost, "event": event, "nonsmooth": nonsmooth}[args.study](args)
    text = json.dumps(record, indent=1)
    if args.out:
        tmp = args.out + ".tmp"
        with open(tmp, "w") as fh:
            fh.write(text + "\n")
        os.replace(tmp, args.out)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
