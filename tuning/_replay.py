"""Tuned results as ``jaxbrach run`` commands, and their evaluation *through* that command.

Every reported number of a tuned result comes from :func:`replay`, which parses the result's
``jaxbrach run ...`` command with the CLI's own parser and simulates it exactly as the CLI does
(float32, hard torque limit, one rollout), so the command reproduces the report.
"""

from __future__ import annotations

import shlex

import jax
import jax.numpy as jnp
import numpy as np

import jaxbrach as jb
from jaxbrach import cli
from jaxbrach._cli_run import build_run

from ._objective import Task, progress, score
from ._space import CONTROLLERS, SCHEDULE, Space


def _fmt(x) -> str:
    """Shortest text that reads back as the same float32."""
    return np.format_float_positional(np.float32(x), unique=True, trim="-")


def rounded(space: Space, z) -> dict[str, list[float]]:
    """Parameter values at ``z`` as plain floats (schedule entries as lists), float32-exact."""
    values = space.values(jnp.asarray(z, jnp.float32))
    out = {}
    for name in space.gains + SCHEDULE:
        arr = np.atleast_1d(np.asarray(values[name], np.float32))
        out[name] = [float(_fmt(v)) for v in arr] if name in SCHEDULE else float(_fmt(arr[0]))
    return out


def plain(space: Space, values: dict) -> dict[str, list[float]]:
    """``values`` (e.g. :func:`seed_values`) in the record format: floats, schedules as lists."""
    return {name: [float(v) for v in np.atleast_1d(values[name])] if name in SCHEDULE else float(values[name])
            for name in space.gains + SCHEDULE}


def command(task: Task, values: dict, slope: float) -> str:
    """The ``jaxbrach run`` command that simulates ``values`` on ``slope`` (rad) for ``task``."""
    name = CONTROLLERS[task.space.controller][0]
    parts = ["jaxbrach", "run", name, f"--slope={_fmt(slope)}", f"--umax={_fmt(task.u_max)}",
             f"--strides={task.strides}", f"--duration={_fmt(task.duration)}", f"--dt={_fmt(task.dt)}",
             "--q0=0,0"]
    if task.max_swings is not None:
        parts.append(f"--max-swings={task.max_swings}")
    for gain in task.space.gains:
        parts.append(f"--{gain}={_fmt(values[gain])}")
    for key in SCHEDULE:
        parts.append(f"--{key}=" + ",".join(_fmt(v) for v in values[key]))
    return " ".join(parts)


def replay(cmd: str) -> jb.Summary:
    """Simulate a ``jaxbrach run`` command the way the CLI does; returns its :class:`Summary`."""
    sc = build_run(cli.build_parser().parse_args(shlex.split(cmd)[1:]))
    return jb.simulate(sc.config, jb.cast(sc.params(), jnp.float32), jnp.asarray(sc.q0, jnp.float32))


def record(task: Task, values: dict, slope: float) -> dict:
    """The replayed result of ``values`` on ``slope``: strides, lengths, rates, torque, ``J``."""
    cmd = command(task, values, slope)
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
        "max_abs_torque": float(s.max_abs_torque),
        "objective": value,
        "replay": cmd,
    }
