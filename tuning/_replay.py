"""Tuned results as parameter files, and their evaluation *through* ``jaxbrach run --params``.

Every reported number of a tuned result comes from :func:`replay`, which parses the result's
``jaxbrach run --params FILE`` command with the CLI's own parser and simulates it exactly as the
CLI does (float32, hard torque limit, one rollout), so the file reproduces the report. Files
carry the simulator's own step (``file_dt``, 1 ms by default) whatever step the tuner used; a
stride feedback's references are recomputed at that step (the nominal rollout's stride starts).
"""

from __future__ import annotations

import dataclasses
import shlex

import jax
import jax.numpy as jnp
import numpy as np

import jaxbrach as jb
from jaxbrach import cli

from ._objective import Task, progress, score
from ._space import CONTROLLERS, GAIN, SCHEDULE, Space


def _fmt(x) -> str:
    """Shortest text that reads back as the same float32."""
    return np.format_float_positional(np.float32(x), unique=True, trim="-")


def rounded(space: Space, z) -> dict[str, list]:
    """Parameter values at ``z`` as plain floats (schedule entries as lists, the feedback gain as
    nested ``(S, 3, 4)`` lists), float32-exact."""
    values = space.values(jnp.asarray(z, jnp.float32))
    out = {}
    for name in space.gains + space.schedule:
        arr = np.atleast_1d(np.asarray(values[name], np.float32))
        out[name] = [float(_fmt(v)) for v in arr] if name in space.schedule else float(_fmt(arr[0]))
    if space.feedback:
        out[GAIN] = np.vectorize(lambda v: float(_fmt(v)))(np.asarray(values[GAIN], np.float32)).tolist()
    return out


def plain(space: Space, values: dict) -> dict[str, list[float]]:
    """``values`` (e.g. :func:`seed_values`) in the record format: floats, schedules as lists."""
    return {
        name: [float(v) for v in np.atleast_1d(values[name])] if name in space.schedule else float(values[name])
        for name in space.gains + space.schedule
    }


def result_scenario(
    task: Task, values: dict, slope: float, file_dt: float, provenance: dict | None = None, name: str = "tuned"
) -> jb.Scenario:
    """The scenario of tuned ``values`` on ``slope`` (rad) at step ``file_dt`` (s): the task's
    strides, horizon, motor limit and swing rule, from rest; with a feedback gain, its references
    are the start states of the nominal rollout at ``file_dt`` (float32, as ``jaxbrach run``)."""
    base = jb.scenario(CONTROLLERS[task.space.controller][0])
    gains = {g: float(values[g]) for g in CONTROLLERS[task.space.controller][1]}
    config = dataclasses.replace(
        base.config,
        dt=float(file_dt),
        duration=float(_fmt(task.duration)),
        target_strides=task.strides,
        max_swings=task.max_swings,
    )
    sc = base.replace(
        name=name,
        summary=f"tuned on a {float(_fmt(slope)):g} rad member ({task.strides} strides from rest)",
        seed_result="",
        notes="",
        controller=dataclasses.replace(base.controller, **gains),
        oscillator=jb.oscillator(*(np.asarray(values[k], float) for k in SCHEDULE)),
        config=config,
        world=jb.Member(slope=float(_fmt(slope))),
        u_max=float(task.u_max),
        q0=(0.0,) * task.space.coordinates,
        provenance=provenance,
        robot=task.space.robot(),
    )
    if task.space.tail is not None:
        sp = task.space
        sc = sc.replace(
            tail_controller=sp.tail_controller(
                {
                    k: np.asarray(values[k], float) if k in sp.schedule else float(values[k])
                    for k in sp.law.schedule + sp.law.gains
                }
            ),
            tail_u_max=float(task.u_max),
        )
    if GAIN in values:
        params = jb.cast(sc.params(), jnp.float32)
        fb = jb.nominal_feedback(
            config, params, jnp.zeros(task.space.coordinates, jnp.float32), jnp.asarray(values[GAIN], jnp.float32)
        )
        sc = sc.replace(feedback=jb.StrideFeedback(np.asarray(fb.gain, float), np.asarray(fb.reference, float)))
    return sc


def command(path: str) -> str:
    """The ``jaxbrach run`` command that replays the parameter file at ``path``."""
    return f"jaxbrach run --params {shlex.quote(path)}"


def replay(cmd: str) -> jb.Summary:
    """Simulate a ``jaxbrach run`` command the way the CLI does; returns its :class:`Summary`."""
    words = shlex.split(cmd)
    if words[:2] != ["jaxbrach", "run"]:
        raise jb.InputError(f"{cmd!r} is not a jaxbrach run command")
    sc = cli.run_scenario(words[2:])
    return jb.simulate(sc.config, jb.cast(sc.params(), jnp.float32), jnp.asarray(sc.q0, jnp.float32))


def record(
    task: Task, values: dict, slope: float, path: str, *, file_dt: float = 1e-3, provenance: dict | None = None
) -> dict:
    """Write ``values`` on ``slope`` as a parameter file at ``path`` and replay it: strides,
    lengths, rates, torque and ``J`` of ``jaxbrach run --params path`` (``J`` under ``task``)."""
    jb.save_params(path, result_scenario(task, values, slope, file_dt, provenance))
    cmd = command(path)
    s = replay(cmd)
    value = float(score(task, s, jnp.float32(slope)))
    s = jax.tree.map(np.asarray, s)
    k = int(s.strides)
    lengths = [float(v) for v in s.stride_lengths[:k]]
    end = float(s.end_time)
    return {
        "slope": float(_fmt(slope)),
        "params": values,
        "strides": k,
        "success": bool(s.success),
        "failure": jb.FAILURES[int(s.failure)],
        "stride_lengths": lengths,
        "swings": [int(v) for v in s.swings[:k]],
        "mean_stride": float(np.mean(lengths)) if k else 0.0,
        "end_time": end,
        "climb": float(s.climb),
        "climb_rate": float(s.climb) / end if end > 0 else 0.0,
        "progress_rate": float(progress(jax.tree.map(jnp.asarray, s), slope)) / end if end > 0 else 0.0,
        **jb.torque_fields(s),
        "objective": value,
        "replay": cmd,
        "params_file": path,
        "dt": float(file_dt),
    }
