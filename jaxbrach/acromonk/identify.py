"""Identification of AcroMonk's physical parameters from its hardware logs, by gradient through
the simulator.

The fit is multiple shooting over batched windows: every window (``FIT_HORIZON`` s, one starting
every ``FIT_EVERY`` s of the training strides) is a shooting interval pinned to the logged state
at its start, the logged torque replayed through it (:mod:`jaxbrach.acromonk.replay`); the
residuals are every window's angle errors at the logged time stamps, and Levenberg-Marquardt
(optimistix) minimises their sum of squares with the Jacobian by forward-mode differentiation
through the RK4 steps. A weak prior ties the parameters to the URDF's so that the combinations
the data cannot tell apart stay where the URDF puts them. The split is fixed (:data:`TRAIN`,
:data:`HELD_OUT`); no other log enters the fit.
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..physics.robot import Link, Robot, Rotor
from . import replay as rp
from .logs import Log, acromonk_log
from .robot import GEAR_RATIO, URDF_OFFSETS, acromonk_robot

TRAIN = {"BF_tvlqr_5x": (1, 3), "ZF_pd_1x": (1,), "ZB_tvlqr_1x": (1,), "FB_pd_1x_": (1,)}
HELD_OUT = {"BF_tvlqr_1x": (1,), "BF_tvlqr_5x": (5,), "ZB_pd_1x": (1,), "ZF_tvlqr_1x": (1,), "BF_pd_5x": (1, 3, 5)}
HORIZONS = ("0.25", "0.5", "1.0")  # s, the report's
REPORT_EVERY = 0.25  # s between the report's window starts
FIT_HORIZON = 0.5  # s, the fit's windows
FIT_EVERY = 0.1  # s between the fit's window starts
PRIOR = 0.02  # weight of the prior per parameter (relative to one window's RMS residual in rad)
GOAL_HORIZON = "0.5"  # s: the horizon the replay goals are set at
GOALS = {"elbow_rms": 0.05, "shoulder_rms": 0.04}  # rad: median window RMS, every held-out log
FIT_GOAL = 120.0  # s: the fit's goal on 2 cores
LIMITS = "docs/acromonk.md, 'What limits it' (python benchmarks/acromonk_checks.py oracle)"

# the fitted parameters: name -> (kind, scale). "log": URDF value * exp(z); "soft": scale * softplus(z)
# (non-negative, from ~0); "shift": URDF value + scale * z
PARAMETERS = {
    "mass0": ("log", 1.0),
    "mass1": ("log", 1.0),
    "inertia0": ("log", 1.0),
    "inertia1": ("log", 1.0),
    "com0": ("shift", 0.01),
    "com1": ("shift", 0.01),
    "wrist_viscous": ("soft", 0.01),
    "wrist_coulomb": ("soft", 0.01),
    "elbow_viscous": ("soft", 0.01),
    "elbow_coulomb": ("soft", 0.01),
    "rotor_inertia": ("soft", 1e-5),
    "shoulder_offset": ("shift", 0.01),
    "elbow_offset": ("shift", 0.01),
}
SOFT_START = -4.0  # softplus(-4) = 0.018: the soft parameters start near zero


class Physical(NamedTuple):
    """The robot and the sensor offsets (shoulder, elbow; rad) a parameter vector stands for."""

    robot: Robot
    offsets: jax.Array


def _link_values(robot: Robot) -> dict:
    """Each link's mass, inertia and COM by parameter name."""
    a, b = robot.links
    return dict(mass0=a.mass, mass1=b.mass, inertia0=a.inertia, inertia1=b.inertia, com0=a.com, com1=b.com)


def urdf_values() -> dict[str, float]:
    """The URDF's value of each fitted parameter (friction and rotor 0: the URDF has none)."""
    return {
        **_link_values(acromonk_robot()),
        "shoulder_offset": URDF_OFFSETS[0],
        "elbow_offset": URDF_OFFSETS[1],
    }


def physical(z) -> Physical:
    """The robot and offsets of the unconstrained vector ``z`` (one entry per :data:`PARAMETERS`)."""
    base = urdf_values()
    v = {}
    for k, (name, (kind, scale)) in enumerate(PARAMETERS.items()):
        if kind == "log":
            v[name] = base[name] * jnp.exp(z[k])
        elif kind == "soft":
            v[name] = scale * jax.nn.softplus(z[k] + SOFT_START)
        else:
            v[name] = base[name] + scale * z[k]
    a, b = acromonk_robot().links
    robot = Robot(
        links=(
            Link(mass=v["mass0"], inertia=v["inertia0"], length=a.length, com=v["com0"]),
            Link(mass=v["mass1"], inertia=v["inertia1"], length=b.length, com=v["com1"]),
        ),
        wrist_viscous=v["wrist_viscous"],
        wrist_coulomb=v["wrist_coulomb"],
        elbow_viscous=v["elbow_viscous"],
        elbow_coulomb=v["elbow_coulomb"],
        rotor=Rotor(inertia=v["rotor_inertia"], gear_ratio=GEAR_RATIO),
    )
    return Physical(robot, jnp.stack([v["shoulder_offset"], v["elbow_offset"]]))


def values(p: Physical) -> dict[str, float]:
    """The physical parameters by name (SI units), as the report lists them."""
    r = p.robot
    return {
        **_link_values(r),
        "wrist_viscous": r.wrist_viscous,
        "wrist_coulomb": r.wrist_coulomb,
        "elbow_viscous": r.elbow_viscous,
        "elbow_coulomb": r.elbow_coulomb,
        "rotor_inertia": r.rotor.inertia,
        "gear_ratio": r.rotor.gear_ratio,
        "coulomb_scale": r.coulomb_scale,
        "shoulder_offset": p.offsets[0],
        "elbow_offset": p.offsets[1],
    }


def determined(p: Physical) -> dict[str, float]:
    """The combinations of :func:`values` that the hook-1 strides determine, which fits from other
    starts or priors agree on (docs/acromonk.md): while link 0 holds, its mass and its inertia about
    its COM enter only as its first moment ``m0 c0`` (kg m) and its inertia about its hook
    ``I0 + m0 c0^2``; link 1 swings about the elbow with ``m1``, its first moment about the elbow
    ``m1 (l - c1)`` and its inertia about the elbow ``I1 + m1 (l - c1)^2`` plus the rotor's
    reflected ``N^2 Ir`` (kg m^2)."""
    a, b = p.robot.links
    arm = b.length - b.com
    rotor = p.robot.rotor
    reflected = 0.0 if rotor is None else rotor.gear_ratio**2 * rotor.inertia
    return {
        "first_moment0": a.mass * a.com,
        "hook_inertia0": a.inertia + a.mass * a.com**2,
        "mass1": b.mass,
        "elbow_first_moment1": b.mass * arm,
        "elbow_inertia1": b.inertia + b.mass * arm**2 + reflected,
    }


def pieces(split: dict[str, tuple[int, ...]], logs: dict[str, Log] | None = None):
    """``(log, segment)`` pairs of a split (``{log name: strides}``)."""
    logs = logs or {}
    out = []
    for name, strides in split.items():
        log = logs.get(name) or acromonk_log(name)
        out += [(log, log.stride(k)) for k in strides]
    return out


def residuals(z, w: rp.Windows, prior: float = PRIOR):
    """The fit's residuals: every window's angle errors (rad) over the root of its sample count
    (each window weighs alike), then the prior ``prior * z``."""
    p = physical(z)
    e = rp.errors(rp.predict(p.robot, w, p.offsets), w)
    per_window = e / jnp.sqrt(jnp.sum(w.mask, axis=1) * w.q0.shape[0])[:, None, None]
    return jnp.concatenate([per_window.ravel(), prior * z / np.sqrt(len(z))])


def loss(z, w: rp.Windows, prior: float = PRIOR):
    """Half the sum of squared :func:`residuals` (what Levenberg-Marquardt minimises)."""
    r = residuals(z, w, prior)
    return 0.5 * jnp.sum(r**2)


@dataclasses.dataclass(frozen=True)
class Fit:
    z: np.ndarray
    physical: Physical
    loss_start: float
    loss_end: float
    steps: int
    seconds: float


def fit_windows(train=TRAIN, logs: dict[str, Log] | None = None) -> rp.Windows:
    """The fit's windows: :data:`FIT_HORIZON` s long, one every :data:`FIT_EVERY` s of the training strides."""
    return rp.make_windows(pieces(train, logs), FIT_HORIZON, FIT_EVERY)


def fit(train=TRAIN, max_steps: int = 40, logs: dict[str, Log] | None = None, prior: float = PRIOR) -> Fit:
    """Fit :data:`PARAMETERS` to the training strides by Levenberg-Marquardt (optimistix), with the
    prior's weight ``prior`` (0: none)."""
    import optimistix as optx

    start = time.perf_counter()
    w = fit_windows(train, logs)
    z0 = jnp.zeros(len(PARAMETERS))
    solver = optx.LevenbergMarquardt(rtol=1e-6, atol=1e-8)
    sol = optx.least_squares(lambda z, _: residuals(z, w, prior), solver, z0, max_steps=max_steps, throw=False)
    z = np.asarray(sol.value)
    return Fit(
        z=z,
        physical=physical(z),
        loss_start=float(loss(z0, w, prior)),
        loss_end=float(loss(sol.value, w, prior)),
        steps=int(sol.stats["num_steps"]),
        seconds=time.perf_counter() - start,
    )


def goal_checks(held_out: dict, seconds: float) -> dict:
    """The report's goals against its figures: per held-out log, each angle's error at
    :data:`GOAL_HORIZON` against :data:`GOALS`; whether the identified robot beats the URDF's on
    every log and horizon; whether the fit took at most :data:`FIT_GOAL` s. ``held_out``: the
    report's ``{log: {"urdf": {H: ...}, "identified": {H: ...}}}``."""
    per_log = {
        log: {
            k: {"rms": robots["identified"][GOAL_HORIZON][k], "met": robots["identified"][GOAL_HORIZON][k] <= goal}
            for k, goal in GOALS.items()
        }
        for log, robots in held_out.items()
    }
    better = all(
        robots["identified"][h][k] < robots["urdf"][h][k]
        for robots in held_out.values()
        for h in robots["identified"]
        for k in GOALS
    )
    met = all(c["met"] for checks in per_log.values() for c in checks.values())
    return {
        "horizon": GOAL_HORIZON,
        "goals": dict(GOALS),
        "held_out": per_log,
        "all_met": met,
        "identified_better_everywhere": better,
        "fit_within_goal": seconds <= FIT_GOAL,
        "limits": None if met else LIMITS,
    }


def horizon_errors(robot: Robot, offsets, split, logs: dict[str, Log] | None = None) -> dict:
    """``{log: {H: {"elbow_rms", "shoulder_rms", "windows"}}}``: per log the median over its
    windows (one every :data:`REPORT_EVERY` s) of each window's RMS angle error (rad), for every
    horizon H. One batch (one compile) per horizon holds every log's windows."""
    out = {name: {} for name in split}
    for h in HORIZONS:
        per_log = {name: rp.make_windows(pieces({name: split[name]}, logs), float(h), REPORT_EVERY) for name in split}
        length = max(w.dt.shape[1] for w in per_log.values())
        batch = rp.make_windows(pieces(split, logs), float(h), REPORT_EVERY, length=length)
        rms = np.asarray(rp.window_rms(_predict(robot, batch, jnp.asarray(offsets)), batch))
        first = 0
        for name, w in per_log.items():
            mine = rms[first : first + w.q0.shape[0]]
            first += w.q0.shape[0]
            out[name][h] = {
                "elbow_rms": float(np.median(mine[:, 1])),
                "shoulder_rms": float(np.median(mine[:, 0])),
                "windows": int(mine.shape[0]),
            }
    return out


_predict = jax.jit(rp.predict)


def noise_floor(split, logs: dict[str, Log] | None = None) -> dict:
    """Per log, the angle sensors' white-noise level (rad; shoulder, elbow) over its strides:
    ``RMS(second difference) / sqrt(6)``, which white noise of standard deviation s gives as s and a
    motion sampled this finely hardly raises (an upper bound on the noise)."""
    out = {}
    for name, strides in split.items():
        second = {"shoulder": [], "elbow": []}
        for log, seg in pieces({name: strides}, logs):
            rows = slice(seg.start, seg.stop)
            second["shoulder"].append(np.diff(log.shoulder[rows], 2))
            second["elbow"].append(np.diff(log.elbow[rows], 2))
        out[name] = {f"{k}_noise": float(np.sqrt(np.mean(np.concatenate(v) ** 2) / 6.0)) for k, v in second.items()}
    return out
