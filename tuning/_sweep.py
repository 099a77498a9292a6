"""Tune per slope, all slopes and restarts at once, and measure what the gradients buy.

Two searches, each against a random-search baseline at the same number of rollouts per slope:

* ``"curriculum"`` (default; :mod:`._curriculum`): a per-stride oscillator schedule tuned
  stride by stride, a beam search whose levels are refined by Adam (gradient search) or by as
  many extra random draws (random search), finalists rerun from perturbed starts;
  ``K (B F + R N + 4 B)`` rollouts per slope and search. Nominal, shared by every arm; the
  robust arms then polish both searches' final beams on the robust objective
  (:mod:`._polish`, ``(B + G P) R`` more rollouts per slope and search).
* ``"global"``: all parameters at once with a short schedule (swing-up, climbing); ``2 R N``
  rollouts per slope: ``R N`` random points around the seed's hand-tuned parameters
  (exploration), then Adam from the best ``R`` of them for ``N`` iterations (gradient search),
  or ``R N`` more random points (random search).

Per arm and slope, each search's final candidates are scored at the file's step (nominal and
validation ``J``); the better search's pick is the arm's result (``search`` in its record),
written as a parameter file and replayed through ``jaxbrach run --params`` (:mod:`._replay`).
The searches are compared on their own picks (``gradient_objective``, ``random_objective``).
"""

from __future__ import annotations

import os
import shlex
import sys
import time

import numpy as np

import jaxbrach as jb
from jaxbrach import InputError

from ._arms import _select, _spec, _tune
from ._objective import Task
from ._optimize import Settings
from ._polish import Polish
from ._replay import plain, record, rounded
from ._space import space
from ._sweep_report import write

DEFAULT_ROBUST = "mass=0.05,inertia=0.05,com=0.05,q0=0.016"  # +-5 % of each link's values, +-0.05 rad start
HOLDOUT_OFFSET = 1_000_003  # the held-out seed's distance from the tuner's (which uses seed and seed + 1)
BUDGET_PER_STRIDE = {"curriculum": 2.0, "global": 1.5}  # s, the default time budget per stride of each search
DT = 4e-3  # s, the default RK4 step of the tuning rollouts
FILE_DT = 1e-3  # s, the default step of the parameter files (the simulator's own)


def _arms(robust: tuple, feedback: bool, compare: bool) -> tuple[str, ...]:
    """The tuned arms, the main one (the sweep's result) first: ``nominal`` (no perturbation),
    ``robust`` (the robust objective) and ``feedback`` (robust, with stride feedback)."""
    main = "nominal" if not robust else "feedback" if feedback else "robust"
    others = ("nominal", "robust", "feedback") if compare else ()
    return (main,) + tuple(a for a in others if a != main)


def sweep(
    slopes,
    *,
    controller="fl",
    u_max=5.0,
    strides=5,
    duration=None,
    dt=DT,
    stages=None,
    restarts=4,
    iterations=25,
    lr=0.03,
    sigma=1.0,
    robust=DEFAULT_ROBUST,
    samples=64,
    cvar=1.0,
    generations=16,
    population=32,
    feedback=False,
    compare=True,
    holdout=1000,
    holdout_seed=None,
    file_dt=FILE_DT,
    seed=0,
    out="out/tuning",
    init=None,
    max_swings=1,
    search="curriculum",
    beam=32,
    fan=128,
    devices=None,
    progress=True,
    tail=None,
    equal_mass=False,
    tail_friction=None,
    joint_friction=True,
    tail_law="phase-locked",
) -> dict:
    """Tune ``controller`` on every slope (rad) of ``slopes``; returns the JSON-ready report.

    ``duration`` (s) is the time budget for the ``strides`` strides (default
    :data:`BUDGET_PER_STRIDE`: 1.5 s per stride, 2 s with the curriculum); ``max_swings`` forward swings are allowed per stride (1: single-swing strides,
    ``None``: any number). ``search`` is ``"curriculum"`` (a per-stride schedule tuned stride by
    stride: :mod:`._curriculum`, with ``beam`` members x ``fan`` draws per level and Adam from
    ``restarts`` of them for ``iterations``) or ``"global"`` (all parameters at once, with
    ``stages`` schedule entries, default 2: swing-up and climbing; ``init``: a previous sweep
    report (dict) to continue from, see :func:`centers`).

    Robustness: ``robust`` (Monte-Carlo axes, ``jaxbrach.parse_axes`` syntax or its output;
    ``"none"``/``()``: nominal tuning) perturbs ``samples`` training rollouts per evaluation,
    scored by their mean ``J`` (``cvar`` < 1: the mean of that worst fraction); ``feedback``
    makes the main arm the one that tunes a stride feedback too (curriculum only; by default it
    is the robust arm without, which held out better in the default sweep, docs/tuning.md). With the curriculum, the robust arms start
    from the nominal curriculum's final beams (one search shared by every arm) and polish them
    on the robust objective for ``generations`` of ``population`` children per slope
    (:mod:`._polish`); the global search scores every evaluation on the robust objective. The
    main arm is the sweep's result, against a random-search baseline at equal rollouts; with ``compare`` the other arms (``nominal``,
    ``robust``, ``feedback``) are tuned too, for the comparison. Every arm's result per slope is
    written as a parameter file ``OUT/params/ARM-slope-X.json`` at ``file_dt`` (s), replayed
    through ``jaxbrach run --params``, and (``holdout`` > 0) run through the Monte-Carlo runner
    on ``holdout`` fresh draws of the same protocol (seed ``holdout_seed``, default
    ``seed + HOLDOUT_OFFSET``: never used by the tuner), as are the seed's parameters at 0.1 rad.
    The optimiser state is checkpointed in ``out`` (default ``out/tuning``) and an
    interrupted sweep resumes; results are written as ``sweep.json``, ``.csv``, ``.md``, ``.png``.

    ``tail`` ``(mass, inertia, length, com)`` (kg, kg m^2, m, m from its pivot): tune the robot
    with that tail, its law (``tail_law``: ``"phase-locked"``, :class:`jaxbrach.PhaseLockedTail`,
    per-stride amplitude, phase, offset and the PD gains; ``"energy-pumping"``,
    :class:`jaxbrach.EnergyPumpingTail`, per-stride pump, target energy, offset, and the band and PD
    gains) jointly with the rest, both motors limited to
    ``u_max``; ``equal_mass`` takes the tail's mass from the links (see
    :func:`~tuning._space.tail_robot`), ``tail_friction`` ``(viscous, coulomb)`` sets the tail
    joint's friction (default: the elbow's). Stride feedback is not available with a tail.
    ``joint_friction=False`` tunes the robot without friction in any joint (a what-if).
    """
    if search not in ("curriculum", "global"):
        raise InputError(f"search={search!r} is not one of: curriculum, global")
    robust = jb.parse_axes(robust) if isinstance(robust, str) else tuple(robust)
    if search == "global" and robust and feedback:
        raise InputError("stride feedback needs --search curriculum (drop --feedback with --search global)")
    if int(holdout) != holdout or holdout < 0:
        raise InputError(f"holdout={holdout} must be an integer >= 0 (0: no held-out evaluation)")
    slopes = np.asarray(slopes, np.float32)
    duration = float(BUDGET_PER_STRIDE[search] * strides if duration is None else duration)
    stages = strides if search == "curriculum" else (2 if stages is None else stages)
    protocol = robust or jb.parse_axes(DEFAULT_ROBUST)  # what the held-out evaluation perturbs
    holdout_seed = seed + HOLDOUT_OFFSET if holdout_seed is None else int(holdout_seed)
    if holdout_seed in (seed, seed + 1):
        raise InputError(f"holdout_seed={holdout_seed} is a seed the tuner uses (seed and seed + 1); choose another")
    # the protocol's sizes checked on the task's scenario at every slope, before anything compiles
    if tail is not None and feedback:
        raise InputError("stride feedback is not supported for a robot with a tail yet (drop --feedback)")
    probe = Task(
        space=space(
            controller,
            stages,
            tail=tail,
            equal_mass=equal_mass,
            tail_friction=tail_friction,
            joint_friction=joint_friction,
            tail_law=tail_law,
        ),
        strides=strides,
        duration=duration,
        u_max=u_max,
        dt=dt,
        max_swings=max_swings,
    ).validate()
    for slope in slopes:
        jb.Study(scenario=probe.scenario(float(slope)), n=1, design="random", axes=protocol).validate()
    settings = Settings(iterations=iterations, lr=lr)
    sizes = Polish(generations=generations, population=population).validate()
    os.makedirs(os.path.join(out, "params"), exist_ok=True)
    arms = _arms(robust, feedback and search == "curriculum", compare and search == "curriculum")
    if tail is not None:
        arms = tuple(a for a in arms if a != "feedback")
    t_start = time.perf_counter()
    tuned, wall, budget = {}, {}, {}
    for arm in arms:
        arm_axes = () if arm == "nominal" else protocol
        task = Task(
            space=space(
                controller,
                stages,
                feedback=arm == "feedback",
                tail=tail,
                equal_mass=equal_mass,
                tail_friction=tail_friction,
                joint_friction=joint_friction,
                tail_law=tail_law,
            ),
            strides=strides,
            duration=duration,
            u_max=u_max,
            dt=dt,
            robust=arm_axes,
            samples=samples if arm_axes else 0,
            cvar=cvar if arm_axes else 1.0,
            max_swings=max_swings,
        ).validate()
        folder = os.path.join(out, arm)
        os.makedirs(folder, exist_ok=True)
        # the curriculum's searches are shared by every arm, so each arm polishes and picks from both
        searches = ("gradient", "random") if arm == arms[0] or search == "curriculum" else ("gradient",)
        tuned[arm] = _tune(
            task,
            slopes,
            settings,
            search=search,
            searches=searches,
            beam=beam,
            fan=fan,
            restarts=restarts,
            iterations=iterations,
            sigma=sigma,
            seed=seed,
            init=init,
            folder=folder,
            shared=os.path.join(out, "curriculum"),
            polish_sizes=sizes,
            progress=progress,
            label=arm,
        )
        wall[arm], budget[arm] = tuned[arm]["wall"], tuned[arm]["budget"]

    def file_of(arm, slope):
        return os.path.join(out, "params", f"{arm}-slope-{float(slope):.2f}.json")

    command = (
        "python -m tuning " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        if sys.argv[0].endswith(("tuning", "__main__.py"))
        else "tuning.sweep(...)"
    )
    provenance = jb.provenance_now(command, seed=seed)
    results, baseline, arm_results = [], [], {a: [] for a in arms}
    picks = {a: [] for a in arms}
    for arm in arms:
        t = tuned[arm]
        for i, slope in enumerate(slopes):
            # each search's pick at the file's step; the arm's result is the better one (gradient on ties)
            pick = {
                name: _select(t["task"], t[name][i], float(slope), t["check"], file_dt, i)
                for name in ("gradient", "random")
                if name in t
            }
            found = max(pick, key=lambda name: pick[name][1])
            rec = record(
                t["task"],
                rounded(t["task"].space, pick[found][0]),
                float(slope),
                file_of(arm, slope),
                file_dt=file_dt,
                provenance={**provenance, "arm": arm, "search": found, "objective_tuned": float(t["value"][found][i])},
            )
            arm_results[arm].append(rec | {"search": found})
            picks[arm].append(pick)
    main = arms[0]
    t = tuned[main]
    for i, slope in enumerate(slopes):
        rec = dict(arm_results[main][i])
        # the searches compared on their own picks, each replayed from its own file
        own = {
            name: rec
            if rec["search"] == name
            else record(
                t["task"],
                rounded(t["task"].space, picks[main][i][name][0]),
                float(slope),
                file_of(name, slope),
                file_dt=file_dt,
                provenance={**provenance, "arm": f"{main} ({name} search)"},
            )
            for name in ("gradient", "random")
        }
        ref = record(
            t["task"],
            plain(t["task"].space, t["task"].space.seed()),
            float(slope),
            file_of("seed-values", slope),
            file_dt=file_dt,
            provenance={**provenance, "arm": "seed values"},
        )
        rec["gradient_objective"] = own["gradient"]["objective"]
        rec["random_objective"] = own["random"]["objective"]
        rec["seed_objective"] = ref["objective"]
        rnd = own["random"]
        baseline.append({k: rnd[k] for k in ("slope", "strides", "objective", "params", "replay", "params_file")})
        results.append(rec)
    heldout = {}
    if holdout:
        heldout = _holdout(arm_results, slopes, protocol, holdout, holdout_seed, devices, progress)
        for arm in arms:
            for rec, h in zip(arm_results[arm], heldout["arms"][arm]):
                rec["heldout"] = h
        for rec, h in zip(results, heldout["arms"][main]):
            rec["heldout"] = h
            rec["success_rate"] = h["success_rate"]
    reached = [r["slope"] for r in results if r["success"]]
    wins = sum(r["gradient_objective"] > r["random_objective"] for r in results)
    ties = sum(r["gradient_objective"] == r["random_objective"] for r in results)
    report = {
        "results": results,
        "random_search": baseline,
        "arms": {
            arm: [
                {k: r[k] for k in ("slope", "strides", "success", "objective", "params_file", "replay")}
                | ({"heldout": r["heldout"]} if "heldout" in r else {})
                for r in arm_results[arm]
            ]
            for arm in arms
        },
        "seed_heldout": heldout.get("seed"),
        "highest_slope": max(reached) if reached else None,
        "gradient_beats_random": {"wins": int(wins), "ties": int(ties), "slopes": len(slopes)},
        "budget": budget[main] | {"arms": budget},
        "wall_s": {"tuning": wall, "total": time.perf_counter() - t_start},
        "task": {
            "controller": controller,
            "u_max": u_max,
            "strides": strides,
            "duration": duration,
            "dt": dt,
            "file_dt": file_dt,
            "stages": stages,
            "max_swings": max_swings,
            "search": search,
            "main_arm": main,
            "robust": _spec(robust),
            "samples": samples,
            "cvar": cvar,
            "generations": generations,
            "population": population,
            "holdout": holdout,
            "holdout_protocol": _spec(protocol),
            "holdout_seed": holdout_seed,
            "tail": None if tail is None else dict(zip(("mass", "inertia", "length", "com"), map(float, tail))),
            "equal_mass": bool(equal_mass),
            "tail_friction": None if tail_friction is None else [float(x) for x in tail_friction],
            "joint_friction": bool(joint_friction),
            "tail_law": tail_law if tail is not None else None,
            "objective": "climb: J = K + 1 + progress/s on success, else n + w exp(margin/0.05)",
        },
        "out": out,
    }
    write(report, out)
    return report


def held_out(path: str, protocol: tuple, n: int, seed: int, devices=None, progress=False):
    """``(successes, n, low, high)``: the parameter file at ``path`` on ``n`` Monte-Carlo draws of
    ``protocol`` at ``seed`` (``jaxbrach montecarlo --params PATH --random ... --seed ...``), with
    the Wilson 95 % interval; files of one shape share one compile."""
    sc = jb.load_params(path)
    kind = jb.controller_kind(sc.controller)
    result = jb.run_study(
        jb.Study(scenario=sc, n=n, seed=seed, design="random", axes=protocol, controllers=(kind,)),
        devices=devices,
        progress=progress,
        share_compile=True,
    )
    (tally,) = result.tallies[kind]
    return (int(tally.successes), tally.n, *jb.wilson(tally.successes, tally.n))


def _holdout(arm_results: dict, slopes, protocol: tuple, n: int, seed: int, devices, progress) -> dict:
    """Held-out success (Wilson 95 % interval) of every arm's file on ``n`` fresh Monte-Carlo draws."""

    def study_of(path):
        wins, count, low, high = held_out(path, protocol, n, seed, devices, progress)  # one compile per arm
        return {
            "success_rate": wins / count,
            "ci_low": low,
            "ci_high": high,
            "n": count,
            "successes": wins,
            "params_file": path,
            "seed": seed,
            "protocol": _spec(protocol),
        }

    out = {"arms": {arm: [study_of(r["params_file"]) for r in recs] for arm, recs in arm_results.items()}}
    if any(abs(float(s) - 0.1) < 1e-6 for s in slopes):
        folder = os.path.dirname(arm_results[next(iter(arm_results))][0]["params_file"])
        path = os.path.join(folder, "seed-climb-fl.json")
        jb.save_params(path, jb.scenario("climb-fl"))
        out["seed"] = study_of(path) | {"note": "the seed's climb-fl as the seed runs it (6 strides, no swing limit)"}
    return out
