"""The chunked, sharded runner: rollouts in device-sized pools, tallied on the fly."""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from typing import NamedTuple

import jax
import jax.extend.core
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import PartitionSpec

from ...core.errors import InputError, check_integer
from ...sim.config import RUNNING, elbow_peak
from ...sim.stages import at_fixed_point, initial_state, step, summarize
from .draws import _point_of, draw, rollout_key, sim_params
from .scores import StudyResult, Tally
from .study import Study, study_controllers, validate_study, world_slope


class Record(NamedTuple):
    """Per-rollout outcome returned by the device (batched)."""

    success: jax.Array
    failure: jax.Array
    strides: jax.Array
    end_time: jax.Array  # s
    first_grasp: jax.Array  # s, nan without a grasp
    peak_torque: jax.Array  # N m, the elbow's
    stride_lengths: jax.Array  # (K,) m
    q0: jax.Array  # (n,) rad
    steps: jax.Array  # steps simulated (fewer than end_time / dt for a rollout ended at a fixed point)
    settled: jax.Array  # bool, ended early at an exact fixed point (see jaxbrach.sim.stages.at_fixed_point)


def _record(config, params, s, q0, settled) -> Record:
    sm = summarize(config, params, s)
    return Record(
        sm.success,
        sm.failure,
        sm.strides,
        sm.end_time,
        sm.grasp_times[0],
        elbow_peak(sm.max_abs_torque),
        sm.stride_lengths,
        q0,
        s.step,
        settled,
    )


def _select(mask, a, b):
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y), a, b)


def _rollout_dependent(study: Study, table) -> list[bool]:
    """Per leaf of :func:`draw`'s result: whether it depends on the rollout's key or sizes."""
    closed = jax.make_jaxpr(lambda k, z: draw(study, k, z))(rollout_key(study.seed, 0), table[0])
    jaxpr = closed.jaxpr
    dependent = set(jaxpr.invars)
    for eqn in jaxpr.eqns:
        if any(not isinstance(x, jax.extend.core.Literal) and x in dependent for x in eqn.invars):
            dependent.update(eqn.outvars)
    return [not isinstance(x, jax.extend.core.Literal) and x in dependent for x in jaxpr.outvars]


def _pool(study: Study, kind: str, table, base, local: int, lanes: int, block: int):
    """Run global rollouts ``base + [0, local)`` through ``lanes`` vmapped lanes.

    A lane whose rollout has ended (success, failure or horizon) is refilled with the next
    rollout after each block of ``block`` steps, so lanes stay busy whatever the spread of
    rollout lengths; the scan stops when every rollout has ended. A rollout whose last step of a
    block reached an exact fixed point (:func:`~jaxbrach.sim.stages.at_fixed_point`, only without
    a disturbance) has ended too: its record is the one the horizon would give.
    """
    config = study.config
    # leaves of a draw that depend on the rollout (its key or point) are carried per lane; the
    # others (axes the study does not perturb) are shared constants, as bench's params are, so
    # the step does not recompute per lane what is the same for all (e.g. the plant's model
    # terms' constant parts when no model axis is active)
    first = draw(study, rollout_key(study.seed, 0), table[0])
    shared, treedef = jax.tree.flatten(first)
    varies = _rollout_dependent(study, table)

    def merge(v):  # per-lane leaves (in a vmap: one lane's) + shared ones -> a Draw
        it = iter(v)
        return jax.tree.unflatten(treedef, [next(it) if var else c for c, var in zip(shared, varies)])

    def params_of(v):
        return sim_params(study, kind, merge(v))

    def start(pos):
        index = base + pos

        def one(i, p):
            d = draw(study, rollout_key(study.seed, i), table[p])
            v = [x for x, var in zip(jax.tree.leaves(d), varies) if var]
            return v, initial_state(config, params_of(v), d.q0, jnp.zeros_like(d.q0))

        return jax.vmap(one)(index, _point_of(study, index))

    def records(v, state, settled):
        return jax.vmap(lambda vv, s, f: _record(config, params_of(vv), s, merge(vv).q0, f))(v, state, settled)

    def ended(s):
        return (s.status != RUNNING) | (s.step >= config.n_steps)

    def advance(d, s):
        return jax.vmap(lambda dd, x: step(config, params_of(dd), x))(d, s)

    # without a disturbance the step is autonomous wherever the oscillator is zero: a rollout at
    # an exact fixed point there ends now with the summary it would have at the horizon
    autonomous = first.disturbance is None

    d, state = start(jnp.arange(lanes, dtype=jnp.int32))
    no = jnp.zeros(lanes, bool)
    out = jax.tree.map(lambda x: jnp.zeros((local,) + x.shape[1:], x.dtype), records(d, state, no))
    carry = (d, state, jnp.arange(lanes, dtype=jnp.int32), jnp.int32(lanes), out)

    def cond(c):
        return jnp.any(c[2] >= 0)

    def body(c):
        d, state, pos, next_pos, out = c

        def inner(s, _):
            return advance(d, s), None

        state, _ = jax.lax.scan(inner, state, None, length=block - 1)
        before, state = state, advance(d, state)
        settled = jax.vmap(at_fixed_point)(before, state) if autonomous else no
        done = (pos >= 0) & (jax.vmap(ended)(state) | settled)
        where = jnp.where(done, pos, local)
        out = jax.tree.map(lambda o, r: o.at[where].set(r, mode="drop"), out, records(d, state, settled))
        new_pos = next_pos + jnp.cumsum(done, dtype=jnp.int32) - 1
        take = done & (new_pos < local)
        fresh = jax.lax.cond(jnp.any(take), lambda: start(jnp.where(take, new_pos, 0)), lambda: (d, state))
        d, state = _select(take, fresh, (d, state))
        pos = jnp.where(done, jnp.where(take, new_pos, -1), pos)
        next_pos = jnp.minimum(next_pos + jnp.sum(done, dtype=jnp.int32), local)
        return d, state, pos, next_pos, out

    return jax.lax.while_loop(cond, body, carry)[4]


_RUNNERS: dict = {}
_TRACED = ("robot", "world", "u_max", "q0")  # the scenario's numbers a rollout reads, besides the controller's


def _inputs(study: Study, kind: str) -> dict:
    """The numbers of ``study``'s scenario that controller ``kind``'s rollouts read, as a pytree.

    The runner takes them as arguments, not constants, so studies that differ only in numbers
    (the parameter files of a tuning sweep: gains, schedules, slopes) share one compile."""
    controller, oscillator, feedback = study_controllers(study.scenario)[kind]
    numbers = {name: getattr(study.base, name) for name in _TRACED}
    return jax.tree.map(
        np.asarray, numbers | {"controller": controller, "oscillator": oscillator, "feedback": feedback}
    )


def _with_inputs(study: Study, inputs: dict) -> Study:
    """``study`` on a scenario object carrying ``inputs`` (tracers inside the runner)."""
    return dataclasses.replace(study, scenario=study.base.replace(**inputs))


def _runner(study: Study, kind: str, devices: tuple, local: int, lanes: int, block: int, shared: bool = False):
    """``run(table, start) -> Record`` of ``lanes`` x ``block`` pools of ``local`` rollouts per
    device. Compiled once per study, the scenario's numbers constants; with ``shared``, once per
    study *structure*, the numbers arguments (one compile for many same-shaped files, at about
    15 % more time per rollout-step: measured on climb-fl, 20 000 rollouts, ±25 % mass)."""
    inputs = _inputs(study, kind)
    leaves, tree = jax.tree.flatten(inputs)
    if shared:
        others = tuple(getattr(study, f.name) for f in dataclasses.fields(study) if f.name != "scenario")
        key = (others, study.config, tree, tuple((x.shape, x.dtype.str) for x in leaves))
    else:
        key = (study,)
    key += (kind, devices, local, lanes, block)
    if key not in _RUNNERS:
        mesh = jax.sharding.Mesh(np.asarray(devices), ("batch",))

        def per_device(table, start, numbers):
            base = start + jax.lax.axis_index("batch").astype(jnp.int32) * local
            return _pool(_with_inputs(study, numbers) if shared else study, kind, table, base, local, lanes, block)

        # no collective inside: each device runs its slice to the end on its own
        fn = jax.jit(
            jax.shard_map(
                per_device,
                mesh=mesh,
                in_specs=(PartitionSpec(), PartitionSpec(), PartitionSpec()),
                out_specs=PartitionSpec("batch"),
                check_vma=False,
            )
        )

        def gathered(table, start, numbers):
            out = fn(table, start, numbers)
            if jax.process_count() > 1:  # the other hosts' slices
                out = multihost_utils.process_allgather(out, tiled=True)
            return jax.device_get(out)

        _RUNNERS[key] = gathered
    compiled = _RUNNERS[key]
    return lambda table, start: compiled(table, start, inputs)


def _progress(label: str, done: int, total: int, t0: float, stream) -> None:
    if stream is None:
        return
    frac = done / total
    rate = done / max(time.perf_counter() - t0, 1e-9)
    eta = (total - done) / rate if rate > 0 else float("inf")
    bar = "#" * int(30 * frac)
    stream.write(f"\r{label:>4} [{bar:<30}] {done}/{total} rollouts, {rate:,.0f}/s, ETA {eta:,.0f} s ")
    if done >= total:
        stream.write("\n")
    stream.flush()


def run_study(
    study: Study,
    *,
    chunk: int = 8192,
    lanes: int = 512,
    block: int = 100,
    devices=None,
    progress=True,
    share_compile: bool = False,
) -> StudyResult:
    """Run every controller of ``study`` on the same draws; return the exact statistics.

    A study without a perturbation (no axis of size > 0) runs its nominal rollout once per
    controller, since all ``n`` would be the same: the result reports ``n = 1`` (and its Wilson
    interval), with the ``n`` asked for in :attr:`StudyResult.n_requested`.

    Args:
        chunk: rollouts per device call (rounded up to a multiple of the device count); memory
            is O(chunk), independent of ``study.n``. The last chunk is padded and masked; a
            study of fewer rollouts than ``chunk`` runs in one call of its own size.
        lanes: rollouts simulated at once per device (vmap width); finished lanes are refilled.
        block: steps between refills.
        devices: JAX devices to shard over (default all, on every host after
            ``jax.distributed.initialize``).
        progress: a progress bar on stderr (or a text stream, or False).
        share_compile: compile the runner once per study *structure* (the scenario's numbers
            passed as arguments), so that studies of many same-shaped parameter files (a
            tuning sweep's) share one compile; each rollout-step then costs about 15 % more,
            and results can differ from the default's in the last bits (constants folded
            differently). Default: one compile per study, its numbers constants.
    """
    validate_study(study)
    for name, value in (("chunk", chunk), ("lanes", lanes), ("block", block)):
        check_integer(name, value, 1)
    n_requested = None
    if study.nominal_only and study.n > 1:
        n_requested, study = study.n, dataclasses.replace(study, n=1)
    devices = tuple(jax.devices() if devices is None else devices)
    if not devices:
        raise InputError("devices must name at least one JAX device")
    ndev = len(devices)
    total = study.total
    local = -(-min(chunk, total) // ndev)  # a study smaller than a chunk simulates no padding lanes
    width = min(lanes, local)
    chunk = local * ndev
    stream = (sys.stderr if progress is True else progress) or None
    table = jnp.asarray(study.sizes_table())
    config = study.config
    u_max = float(study.base.u_max)
    torque_top = 2 * u_max if math.isfinite(u_max) else 20.0
    tallies = {
        k: [
            Tally(config.target_strides, config.duration, torque_top, world_slope(study.base.world))
            for _ in study.points
        ]
        for k in study.controllers
    }
    paired = [dict() for _ in study.points]
    fns = {k: _runner(study, k, devices, local, width, block, share_compile) for k in study.controllers}
    timing = {k: {"wall_s": 0.0, "first_call_s": None, "rollout_steps": 0, "settled": 0} for k in study.controllers}
    t_all = time.perf_counter()
    for start in range(0, total, chunk):
        m = min(chunk, total - start)
        point = np.asarray(_point_of(study, np.arange(start, start + m)))
        wins = []
        for kind in study.controllers:
            t0 = time.perf_counter()
            rec = fns[kind](table, jnp.int32(start))
            rec = {k: np.asarray(v)[:m] for k, v in rec._asdict().items()}
            lap = time.perf_counter() - t0
            info = timing[kind]
            info["wall_s"] += lap
            info["first_call_s"] = info["first_call_s"] or lap
            info["rollout_steps"] += int(np.sum(rec["steps"], dtype=np.int64))
            info["settled"] += int(np.sum(rec["settled"]))
            for p in np.unique(point):
                sel = point == p
                tallies[kind][p].add({k: v[sel] for k, v in rec.items()})
            wins.append(rec["success"].astype(bool))
        for p, pattern in zip(point, zip(*wins)):  # which controllers succeed on the same draw
            key = ",".join(k for k, w in zip(study.controllers, pattern) if w) or "none"
            paired[p][key] = paired[p].get(key, 0) + 1
        _progress(",".join(study.controllers), start + m, total, t_all, stream)
    for info in timing.values():
        info["rollouts_per_s"] = total / info["wall_s"]
        info["rollout_steps_per_s"] = info["rollout_steps"] / info["wall_s"]
    run = {
        "wall_s": time.perf_counter() - t_all,
        "devices": ndev,
        "processes": jax.process_count(),
        "platform": devices[0].platform,
        "chunk": chunk,
        "lanes": width,
        "block": block,
        "per_controller": timing,
        "jax": jax.__version__,
    }
    return StudyResult(study, tallies, paired, run, n_requested)
