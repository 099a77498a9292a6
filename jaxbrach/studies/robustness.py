"""A brachiation robustness scorecard after the RealAIGym ``double_pendulum`` robustness_v2 protocol.

Six criteria (:data:`CRITERIA`), each a set of levels; a rollout succeeds when it makes the
scenario's strides within its horizon without a strike (see docs/robustness.md for where this
differs from the acrobot protocol):

    ``model``            one plant parameter at a time, the controller keeping the nominal model;
                         one rollout per level. ``leaderboard`` levels (the default): their ten
                         parameters (:data:`LEADERBOARD_MODEL`) at their grids: rotor inertia
                         0 .. 1e-4 kg m^2, COMs, inertias and the swinging link's mass at
                         factors 0.75 .. 1.25 (the nominal among them), viscous friction
                         shifted by -0.1 .. 0.1 N m s/rad and Coulomb by -0.2 .. 0.2 N m
                         (a tailed robot's: the nine without the rotor, which is modelled on
                         the two-link robot only).
                         ``relative``: factors 0.75 .. 1.25 of each link's mass, inertia and
                         COM and of the four friction coefficients, and friction 0.
    ``velocity_noise``   Gaussian noise on the measured joint velocities, std 0 .. 0.5 rad/s.
    ``torque_noise``     Gaussian noise on the applied torque, std 0 .. 1.1 N m (``relative``:
                         times the motor limit over their 6 N m).
    ``torque_response``  first-order actuator, gain k 0.1 .. 2.0 per control step.
    ``delay``            measurement delay 0 .. 0.04 s.
    ``perturbation``     ``perturbation_runs`` rollouts, each with three Gaussian elbow-torque
                         pulses (amplitude 0.5 .. 5 N m, random sign, width 0.05 .. 0.1 s;
                         ``relative``: times the motor limit over 6 N m).

Opt-in (:data:`OPTIONAL`, not in the default card nor its ``total`` unless asked for):

    ``slope``            the member's slope off its nominal by up to +- 0 .. 0.05 rad (uniform,
                         the controller not told), ``repeats`` rollouts per level.

Noise (and slope) levels run ``repeats`` rollouts each and count when more than half succeed. A criterion's
score is its fraction of successful levels (``perturbation``: of successful runs); ``total`` is
the mean over the criteria. Every rollout uses the sampled-data controller at the leaderboard's
2 ms step over its 10 s horizon (torque held per step).

All levels of all criteria are the points of one grid :class:`~jaxbrach.Study` (its ``counts``:
one rollout per level, ``repeats`` per noise level), so each controller compiles once and the
Monte-Carlo runner shards and chunks it; rollout ``i`` draws from ``fold_in(PRNGKey(seed), i)``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..core.errors import InputError, check_integer
from ..io.scenarios import Scenario
from ..io.scenarios import scenario as named
from .montecarlo import FRICTION_AXES, LINK_AXES, Study, run_study, validate_study, wilson
from .realaigym import DT, T_FINAL, TORQUE_LIMIT, _par_list

CRITERIA = ("model", "velocity_noise", "torque_noise", "torque_response", "delay", "perturbation")
OPTIONAL = ("slope",)  # criteria beyond the acrobot protocol's six, run only when named
FORMS = ("leaderboard", "relative")  # the level grids: double_pendulum's own, or scaled to the robot
LEVELS = 21
MODEL_ERROR = 0.25  # relative, largest model error
PULSE_AMPLITUDE = 5.0  # N m, largest pulse amplitude (the smallest is a tenth of it)
# double_pendulum's model parameters (mpar_vars) and the study axis each sets on the brachiator:
# their shoulder link is link 0 (holding at the start; r1 from the handhold), their elbow link
# link 1 (r2 from the elbow); "m r" varies r, as their benchmarker does
LEADERBOARD_MODEL = (
    ("Ir", "rotor"),
    ("m1r1", "com0"),
    ("I1", "inertia0"),
    ("b1", "wrist_viscous_shift"),
    ("cf1", "wrist_coulomb_shift"),
    ("m2r2", "com1"),
    ("m2", "mass1"),
    ("I2", "inertia1"),
    ("b2", "elbow_viscous_shift"),
    ("cf2", "elbow_coulomb_shift"),
)
ROTOR_LEVELS, VISCOUS_LEVELS, COULOMB_LEVELS = 1e-4, 0.1, 0.2  # kg m^2 (0 ..), N m s/rad (+-), N m (+-)
# criterion -> (study axis, (first, last) level, unit); the model criterion has one axis per parameter
_SWEEPS = {
    "velocity_noise": ("dq_noise", (0.0, 0.5), "rad/s"),
    "torque_noise": ("torque_noise", (0.0, 1.1), "N m"),
    "torque_response": ("response", (0.1, 2.0), "actuator gain k"),
    "delay": ("delay", (0.0, 0.04), "s"),
    "slope": ("slope", (0.0, 0.05), "rad, largest slope error"),
}
_NOISE = ("velocity_noise", "torque_noise", "slope")  # random levels: repeated, counted by majority
UNITS = {
    "model": "per parameter: factor on the nominal value; added kg m^2 (rotor), N m s/rad or N m (friction shifts)",
    "perturbation": "N m, largest pulse amplitude",
    **{c: unit for c, (_, _, unit) in _SWEEPS.items()},
}


@dataclasses.dataclass(frozen=True)
class _Level:
    criterion: str
    axis: str
    size: float  # the study axis' size
    value: float  # the level as reported (factor, std, gain, delay, amplitude)
    runs: int
    parameter: str | None = None
    step: int | None = None  # model levels: the index in the parameter's sweep


def torque_scale(sc: Scenario, form: str) -> float:
    """The factor on the torque levels (noise, pulses): 1 as on the leaderboard; ``relative``: the
    scenario's motor limit over the leaderboard acrobot's 6 N m."""
    if form == "leaderboard":
        return 1.0
    if not np.isfinite(sc.u_max):
        raise InputError(f"levels=relative scales the torque levels by the motor limit; {sc.name} has none")
    return float(sc.u_max) / TORQUE_LIMIT


def _model_levels(robot, levels: int, form: str) -> list[_Level]:
    """The model criterion's levels: their ``get_par_list`` factors 0.75 .. 1.25 (``levels`` made
    odd, the nominal among them), their absolute rotor and signed friction levels (``leaderboard``);
    or factors on every link parameter and friction coefficient, friction also 0 (``relative``).
    COM levels off the link are left out (the COM must lie on its link)."""
    factors = _par_list(1.0, 1 - MODEL_ERROR, 1 + MODEL_ERROR, levels)
    out = []
    if form == "leaderboard":
        sweeps = [(par, axis) for par, axis in LEADERBOARD_MODEL]
    else:
        sweeps = [(axis, axis) for axis in LINK_AXES + FRICTION_AXES]
    for par, axis in sweeps:
        if axis == "rotor" and robot.tail is not None:
            continue  # a rotor is modelled on the two-link robot only: a tailed robot's card leaves it out
        if axis == "rotor":
            values = sizes = np.linspace(0.0, ROTOR_LEVELS, levels)
        elif axis.endswith("_shift"):
            top = VISCOUS_LEVELS if "viscous" in axis else COULOMB_LEVELS
            values = sizes = np.linspace(-top, top, levels)
        else:
            values = factors if axis not in FRICTION_AXES else np.append(factors, 0.0)  # 0: no friction
            sizes = values - 1
            if axis.startswith("com"):
                link = robot.links[int(axis[-1])]
                length, com = float(link.length), float(link.com)
                if form == "leaderboard" and axis == "com1":  # their r2 is from the elbow
                    sizes = (length - values * (length - com)) / com - 1
                keep = ((1 + sizes) * com <= length + 1e-12) & (1 + sizes > 0)
                values, sizes = values[keep], sizes[keep]
        out += [_Level("model", axis, float(z), float(v), 1, par, k) for k, (z, v) in enumerate(zip(sizes, values))]
    return out


def _levels(sc: Scenario, criteria, levels: int, repeats: int, runs: int, form: str) -> list[_Level]:
    """Every level of the chosen criteria, in the study's point order."""
    scale = torque_scale(sc, form)
    out = []
    for criterion in criteria:
        if criterion == "model":
            out += _model_levels(sc.robot, levels, form)
        elif criterion == "perturbation":
            out.append(_Level(criterion, "pulses", PULSE_AMPLITUDE * scale, PULSE_AMPLITUDE * scale, runs))
        else:
            axis, (first, last), _ = _SWEEPS[criterion]
            n = repeats if criterion in _NOISE else 1
            for v in np.linspace(first, last, levels) * (scale if criterion == "torque_noise" else 1.0):
                out.append(_Level(criterion, axis, float(v - 1 if axis == "response" else v), float(v), n))
    return out


def robustness_study(
    scenario: str | Scenario = "climb-fl",
    *,
    controllers=None,
    seed: int = 0,
    repeats: int = 10,
    perturbation_runs: int = 50,
    criteria=CRITERIA,
    levels: int = LEVELS,
    form: str = "leaderboard",
    dt=DT,
    duration=T_FINAL,
    target_strides=None,
) -> tuple[Study, list]:
    """The scorecard's :class:`~jaxbrach.Study` and its levels (validated, nothing compiled).

    ``levels`` (>= 2) sets the levels per swept criterion (21 in the protocol; fewer for quick
    checks); ``form`` the level grids (:data:`FORMS`: ``leaderboard``, double_pendulum's own;
    ``relative``, model levels as factors of the robot's own values and torque levels scaled
    by its motor limit); ``dt`` and ``duration`` (s, default the leaderboard's 2 ms and 10 s;
    ``None``: the scenario's) and ``target_strides`` (default the scenario's) set the step,
    horizon and strides. Raises :class:`~jaxbrach.InputError` naming the first bad value.
    """
    if isinstance(criteria, str) or not all(isinstance(c, str) for c in criteria):
        raise InputError(f"criteria={criteria!r} must be a sequence of names from: {', '.join(CRITERIA)}")
    criteria = tuple(criteria)
    bad = [c for c in criteria if c not in CRITERIA + OPTIONAL]
    if bad or not criteria or len(set(criteria)) != len(criteria):
        raise InputError(
            f"criteria={','.join(criteria) or '(none)'}: give distinct names from: {', '.join(CRITERIA + OPTIONAL)}"
        )
    check_integer("repeats", repeats, 1)
    check_integer("perturbation_runs", perturbation_runs, 1)
    check_integer("levels", levels, 2)
    if form not in FORMS:
        raise InputError(f"levels={form!r}: choose one of {', '.join(FORMS)}")
    if controllers is not None:
        controllers = tuple(controllers)
    sc = scenario if isinstance(scenario, Scenario) else named(scenario)  # an unknown name raises
    chosen = _levels(sc, criteria, levels, repeats, perturbation_runs, form)
    # every disturbance axis is in the study whatever the criteria, so every rollout runs the same
    # sampled-data controller (and actuator, delay buffer, pulses) and a level's result does not
    # depend on which other criteria run; points of criteria not chosen get no rollouts
    # (an optional criterion's axis only when it is chosen: the default card's draws stay as they were)
    every = _levels(sc, CRITERIA + tuple(c for c in OPTIONAL if c in criteria), levels, 1, 1, form)
    sizes: dict = {}
    for lv in every:
        sizes.setdefault(lv.axis, [])
        if lv.size not in sizes[lv.axis]:
            sizes[lv.axis].append(lv.size)
    axes = tuple((a, tuple(v)) for a, v in sizes.items())
    index = {(lv.axis, lv.size): lv for lv in chosen}
    points = [(a, s) for a, v in axes for s in v]
    counts = (0,) + tuple(index[p].runs if p in index else 0 for p in points)  # point 0, the nominal study: none
    study = Study(
        scenario=scenario,
        n=1,
        seed=seed,
        design="grid",
        axes=axes,
        controllers=controllers,
        counts=counts,
        dt=dt,
        duration=duration,
        target_strides=target_strides,
    )
    validate_study(study)
    return study, [index.get(p) for p in points]


def scores(result, levels: list) -> dict:
    """``{controller: {"total", "criteria": {name: {"score", "ci_low", "ci_high", "levels"}}}}``.

    ``levels``: :func:`robustness_study`'s list, one per grid point after the nominal one
    (``None`` where the criterion is not run).
    """
    out = {}
    for kind, tallies in result.tallies.items():
        by_criterion: dict = {}
        for lv, tally in zip(levels, tallies[1:]):
            if lv is None:
                continue
            entry = {"value": lv.value, "successes": tally.successes, "runs": tally.n}
            if lv.parameter is not None:
                entry["parameter"], entry["step"] = lv.parameter, lv.step
            by_criterion.setdefault(lv.criterion, []).append(entry)
        out[kind] = card(by_criterion)
    return out


def card(by_criterion: dict) -> dict:
    """``{"total", "criteria"}`` from each criterion's levels ``[{"value", "successes", "runs"}]``:
    the leaderboard's scores (``benchmark_scores.py``): a level counts when more than half its
    runs succeed (one run: when it does), a criterion scores its fraction of counted levels
    pooled over its parameters (``perturbation``: its fraction of successful runs), ``total``
    the mean of the criteria."""
    criteria = {}
    for name, entries in by_criterion.items():
        wins = sum(e["successes"] for e in entries)
        runs = sum(e["runs"] for e in entries)
        if name == "perturbation":  # the runs are the levels
            good, count = wins, runs
        else:
            good, count = sum(2 * e["successes"] > e["runs"] for e in entries), len(entries)
        low, high = wilson(wins, runs) if name in _NOISE else wilson(good, count)
        criteria[name] = {
            "score": good / count,
            "ci_low": low,
            "ci_high": high,
            "unit": UNITS[name],
            "levels": entries,
        }
    return {"total": float(np.mean([c["score"] for c in criteria.values()])), "criteria": criteria}


def robustness(
    scenario: str | Scenario = "climb-fl",
    *,
    controllers=None,
    seed: int = 0,
    repeats: int = 10,
    perturbation_runs: int = 50,
    criteria=CRITERIA,
    levels: int = LEVELS,
    form: str = "leaderboard",
    dt=DT,
    duration=T_FINAL,
    target_strides=None,
    devices=None,
    chunk: int = 4096,
    lanes: int = 256,
    progress=False,
) -> dict:
    """Run the scorecard; return its JSON-ready document ``{"scores": ..., "run": ...}``.

    Args:
        scenario: a scenario name (``controllers`` default ``fl, smc, td``) or a
            :class:`~jaxbrach.Scenario` (e.g. :func:`~jaxbrach.load_params`), whose own
            controller is then scored.
        repeats: rollouts per noise level (>= 1); perturbation_runs: rollouts of the
            ``perturbation`` criterion (>= 1); criteria: a subset of :data:`CRITERIA`;
            levels: levels per swept criterion (default 21); form: the level grids
            (:func:`robustness_study`); dt, duration (s; default 2 ms and 10 s, the
            leaderboard's; ``None``: the scenario's), target_strides: the step, horizon and
            strides of a success (default the scenario's).
        devices, chunk, lanes, progress: as :func:`~jaxbrach.run_study` (chunk is capped at the
            study's size).

    Everything is validated before anything compiles (:class:`~jaxbrach.InputError`).
    """
    study, lv = robustness_study(
        scenario,
        controllers=controllers,
        seed=seed,
        repeats=repeats,
        perturbation_runs=perturbation_runs,
        criteria=criteria,
        levels=levels,
        form=form,
        dt=dt,
        duration=duration,
        target_strides=target_strides,
    )
    check_integer("chunk", chunk, 1)
    result = run_study(study, chunk=min(chunk, study.total), lanes=lanes, devices=devices, progress=progress)
    doc = {"scores": scores(result, lv)}
    doc["run"] = dict(
        result.run,
        scenario=study.base.name,
        controllers=list(study.controllers),
        seed=seed,
        repeats=repeats,
        perturbation_runs=perturbation_runs,
        levels=levels,
        form=form,
        criteria=list(criteria),
        rollouts=study.total,
        duration_s=study.config.duration,
        dt_s=study.config.dt,
        target_strides=study.config.target_strides,
        success=f"{study.config.target_strides} strides within {study.config.duration:g} s, no strike",
    )
    return doc


def leaderboard(doc: dict) -> str:
    """A Markdown table: controllers (best total first) x criteria, and the total."""
    kinds = sorted(doc["scores"], key=lambda k: -doc["scores"][k]["total"])
    names = [c for c in CRITERIA + OPTIONAL if c in doc["scores"][kinds[0]]["criteria"]]
    lines = ["| controller | " + " | ".join(names) + " | total |", "|---" * (len(names) + 2) + "|"]
    for k in kinds:
        crit = doc["scores"][k]["criteria"]
        lines.append(
            f"| {k} | " + " | ".join(f"{crit[n]['score']:.3f}" for n in names) + f" | {doc['scores'][k]['total']:.3f} |"
        )
    for k, published in doc.get("published", {}).items():  # a leaderboard's own numbers, where known
        cells = [f"{published[n]:.3f}" if n in published else "" for n in [*names, "total"]]
        lines.append(f"| {k} (published) | " + " | ".join(cells) + " |")
    return "\n".join(lines)
