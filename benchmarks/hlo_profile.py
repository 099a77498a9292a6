"""Where a rollout step's time goes: the compiled scan body of ``climb-fl``, counted.

Prints, for ``jit(vmap(rollout))`` at one batch size (float32): the number of XLA fusions in the
step's loop body, the instructions inside them (constants, broadcasts, parameters and tuple
plumbing not counted), the transcendental ops among them, the compile time, and the CPU time
(``time.process_time``, all threads) and wall time per rollout-step, best of 3. With ``--lines``
it also attributes the fused instructions to the source lines that produced them, which shows
what XLA re-evaluates in several fusions. CPU time per rollout-step is the figure to compare
on a shared machine: wall time depends on what else runs.

With ``--devices N`` the batch is split over N forced host devices with ``shard_map`` (as
``jaxbrach bench`` does; CPU time then covers all of them). The rollouts start at climb-fl's
``q0`` and do not grasp within the default horizon, so this measures a step in which no rollout
grasps; ``--always-reset`` runs the grasp reset in every step, as when some rollout of each
device's slice grasps in every step (the worst case of the batch-level condition).

Usage: ``python benchmarks/hlo_profile.py [--batch 4096] [--duration 0.5] [--devices N]
[--always-reset] [--lines]``.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import os
import re
import sys
import time

if "--devices" in sys.argv[:-1] and "jax" not in sys.modules:  # before JAX is imported
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "")
        + " --xla_force_host_platform_device_count="
        + sys.argv[sys.argv.index("--devices") + 1]
    ).strip()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import jaxbrach as jb  # noqa: E402
import jaxbrach.sim.stages as stages_module  # noqa: E402

SKIP = re.compile(r"^\s+(ROOT )?%\S+ = \S+ (constant|broadcast|parameter|bitcast|get-tuple-element)\(")


def computations(text: str) -> dict[str, str]:
    out = {}
    for block in re.split(r"\n(?=%|ENTRY)", text):
        m = re.match(r"(?:ENTRY )?%(\S+)", block)
        if m:
            out[m.group(1)] = block
    return out


def instructions(comps, name):
    """Counted instruction lines of a computation and of everything it calls."""
    lines = [ln for ln in comps[name].split("\n") if re.match(r"^\s+(ROOT )?%\S+ = ", ln) and not SKIP.match(ln)]
    for callee in re.findall(r"calls=%([\w.\-]+)", comps[name]):
        lines += instructions(comps, callee)
    return lines


def source_lines(text: str):
    """Map an HLO ``stack_frame_id`` to its chain of (file, line), innermost first."""
    files = dict(re.findall(r'^(\d+) "([^"]+)"', text.split("FunctionNames")[0], re.M))
    section = text.split("FileLocations")[1].split("StackFrames")[0]
    locations = {
        m[0]: (files.get(m[1], "?").rsplit("/", 1)[-1], int(m[2]))
        for m in re.findall(r"^(\d+) \{file_name_id=(\d+) function_name_id=\d+ line=(\d+)", section, re.M)
    }
    section = text.split("StackFrames")[1].split("\n\n")[0]
    frames = {
        m[0]: (m[1], m[2]) for m in re.findall(r"^(\d+) \{file_location_id=(\d+) parent_frame_id=(\d+)", section, re.M)
    }

    def chain(frame):
        seen, out = set(), []
        while frame in frames and frame not in seen:
            seen.add(frame)
            location, frame = frames[frame]
            out.append(locations.get(location))
        return out

    return chain


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--duration", type=float, default=0.5, help="s of simulated time")
    parser.add_argument("--devices", type=int, default=1, help="split the batch over N host devices")
    parser.add_argument("--always-reset", action="store_true", help="run the grasp reset in every step")
    parser.add_argument("--lines", action="store_true", help="attribute fused instructions to source lines")
    args = parser.parse_args()
    if args.always_reset:  # the reset unconditioned, as before it ran under where_any
        stages_module.where_any = lambda pred, fn, operands: fn(operands)
    sc = jb.scenario("climb-fl")
    config = dataclasses.replace(sc.config, duration=args.duration)
    q0 = jnp.tile(jnp.asarray(sc.q0, jnp.float32), (args.batch, 1))
    fn = jax.vmap(lambda q: jb.rollout(config, sc.params(), q))
    if args.devices > 1:
        mesh = jax.sharding.Mesh(jax.devices()[: args.devices], ("batch",))
        spec = jax.sharding.PartitionSpec("batch")
        q0 = jax.device_put(q0, jax.sharding.NamedSharding(mesh, spec))
        fn = jax.shard_map(fn, mesh=mesh, in_specs=(spec,), out_specs=spec, check_vma=False)
    fn = jax.jit(fn)
    t0 = time.perf_counter()
    compiled = fn.lower(q0).compile()
    compile_s = time.perf_counter() - t0
    text = compiled.as_text()
    comps = computations(text)
    bodies = {b for c in comps.values() for b in re.findall(r"body=%([\w.\-]+)", c)}
    body = max(bodies, key=lambda b: comps[b].count("fusion("))  # the step loop
    fused = re.findall(r"fusion\(.*?calls=%([\w.\-]+)", comps[body])
    lines = [ln for f in fused for ln in instructions(comps, f)]
    # nested loops inside the step (the event location's Newton iterations) count once
    for inner in re.findall(r"body=%([\w.\-]+)", comps[body]):
        lines += [
            ln for f in re.findall(r"fusion\(.*?calls=%([\w.\-]+)", comps[inner]) for ln in instructions(comps, f)
        ]
    ops = collections.Counter(m.group(1) for ln in lines if (m := re.search(r"= \S+ ([a-z\-]+)\(", ln)))
    heavy = {k: ops[k] for k in ("sine", "cosine", "tanh", "divide", "remainder") if ops[k]}
    best_cpu = best_wall = float("inf")
    for _ in range(3):
        c0, w0 = time.process_time(), time.perf_counter()
        jax.block_until_ready(compiled(q0))
        best_cpu, best_wall = min(best_cpu, time.process_time() - c0), min(best_wall, time.perf_counter() - w0)
    n = args.batch * config.n_steps
    print(
        f"batch {args.batch}: {len(fused)} fusions, {len(lines)} fused instructions per step {heavy}; "
        f"compile {compile_s:.1f} s; {best_cpu / n * 1e9:.0f} ns CPU and {best_wall / n * 1e9:.0f} ns wall "
        f"per rollout-step ({n / best_wall:.3g} rollout-steps/s)"
    )
    if args.lines:
        chain = source_lines(text)
        counts = collections.Counter()
        for ln in lines:
            m = re.search(r"stack_frame_id=(\d+)", ln)
            if m:
                counts[next((c for c in chain(m.group(1)) if c and c[0] != "hlo_profile.py"), None)] += 1
        for where, count in counts.most_common(15):
            print(f"  {count:5d}  {where[0]}:{where[1]}" if where else f"  {count:5d}  ?")


if __name__ == "__main__":
    main()
