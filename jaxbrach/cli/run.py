"""``jaxbrach list`` and ``jaxbrach run NAME | --params FILE``: the seed's experiments from the command line.

``run`` takes the named scenario (or the one in a parameter file), applies the overrides, validates every value before anything
is compiled (one-line :class:`InputError`, exit status 2), simulates one rollout and reports it
as text or as one JSON object; ``--plot`` and ``--animate`` draw it, ``--save-params`` writes the
scenario that ran as a parameter file.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import shlex
import sys

import jax
import jax.numpy as jnp
import numpy as np

from ..control.oscillator import oscillator
from ..core.errors import (
    MAX_STEPS,
    InputError,
    check_choice,
    check_finite,
    check_integer,
    check_interval,
    check_memory,
    check_positive,
    check_steps,
)
from ..io.atomic import check_output_path, make_parent
from ..io.params_file import load_params, provenance_now, save_params
from ..io.records import summary_record
from ..io.scenarios import SCENARIOS, Scenario, scenario, scenario_names
from ..sim.config import IMPACTS, cast
from ..sim.rollout import simulate

# gain options and the controller fields they set (each controller has only some of them)
GAINS = ("lam1", "lam2", "k0", "c2", "eps")
SCHEDULE = ("alpha0", "nu0", "omega")  # comma-separated: entry k for stride k, the last repeats
PLOT_STEP = 0.01  # s between trace samples for figures and animations
OVERRIDES = (
    ("--slope", "rad, member slope, inside (-pi/2, pi/2)"),
    ("--umax", "N m, elbow torque limit (positive, finite)"),
    ("--duration", "s, horizon"),
    ("--dt", "s, RK4 step"),
    ("--lam1", "1/s, sync gain (every controller)"),
    ("--lam2", "1/s, feedback-linearization / target-dynamics gain"),
    ("--k0", "N m, sliding mode eps0 + c1"),
    ("--c2", "N m s^2, sliding mode velocity gain"),
    ("--eps", "rad/s, sliding mode boundary layer"),
    ("--alpha0", "rad, oscillator alpha(0); A or A0,A1,... per stride (the last repeats)"),
    ("--nu0", "rad/s, oscillator alpha'(0); per-stride list allowed"),
    ("--omega", "rad/s, oscillator frequency; per-stride list allowed"),
    ("--q0", "rad, initial configuration"),
    ("--impact", "impact model: plastic | arrest | settle"),
    ("--swap", "role swap at a grasp: physical | relabel"),
    ("--strides", "grasps that count as success, an integer >= 1"),
    ("--max-swings", "forward swings allowed per stride (1: single-swing strides; the seed's scenarios: no limit)"),
)
STRIDE_BYTES = 1024  # about: bytes per stride slot of a rollout (grasp times, points, lengths, starts, copies)
SAMPLE_BYTES = 1024  # about: bytes per trace sample drawn (the trace, its NumPy copies, the figure's lines)
FRAME_BYTES = 4 * 600 * 280  # an RGBA frame of the GIF (at most 8.5 x 4 in at 70 dpi); the writer keeps them all
GIF_FPS = 20  # frames per second of simulated time (plot.figures.animate_rollout's default)
RUN_EXAMPLES = """examples:
  jaxbrach run climb-fl
  jaxbrach run climb-fl --omega 3.25 --strides 10 --duration 15 --plot out/climb.png
  jaxbrach run --params out/climb.json --umax 4 --json"""


def add_source(p, verb: str) -> None:
    """The scenario source of ``run`` and ``grad``: a positional NAME or ``--params FILE`` (one of them)."""
    p.add_argument("name", nargs="?", help="scenario name (see `jaxbrach list`); required unless --params is given")
    p.add_argument(
        "--params",
        metavar="FILE.json",
        help=f"{verb} the scenario in this parameter file instead of NAME (docs/params.md; default: none)",
    )


def add_overrides(p) -> None:
    g = p.add_argument_group("overrides (default: the scenario's or the file's value)")
    for option, text in OVERRIDES:
        g.add_argument(
            option,
            metavar="TH1,TH2" if option == "--q0" else None,
            help=f"{text} (default: the scenario's or the file's)",
        )


def add_parser(subparsers) -> None:
    """Register ``list`` and ``run`` on the ``jaxbrach`` command."""
    p = subparsers.add_parser(
        "list",
        help="the scenarios, one line each",
        description="List the scenarios that `jaxbrach run NAME` takes, one line each, with the result "
        "their source reports.",
        epilog="examples:\n  jaxbrach list\n  jaxbrach list | grep climb",
    )
    p.set_defaults(func=_list)

    p = subparsers.add_parser(
        "run",
        help="simulate one scenario (with overrides) and report it",
        description="Simulate one named scenario, or the one in a parameter file (--params), with the "
        "options below overriding its values, and report the rollout. Values that start with '-' "
        "(q0, schedules) may be written --q0=-0.6,-1.2 or --q0 -0.6,-1.2. Output files: a missing "
        "folder is created; a path under a file or in a folder that cannot be written is refused.",
        epilog=RUN_EXAMPLES,
    )
    # let "-0.6,-1.2" be a value rather than an unknown option
    p._negative_number_matcher = re.compile(r"^-\.?\d")
    add_source(p, "simulate")
    p.add_argument("--json", action="store_true", help="print one JSON object (default: a text report)")
    p.add_argument(
        "--plot",
        metavar="FILE.png",
        help="write the panel figure and, next to it, FILE-configurations.png (default: no figure)",
    )
    p.add_argument("--animate", metavar="FILE.gif", help="write a GIF animation (default: none)")
    p.add_argument(
        "--save-params",
        metavar="FILE.json",
        help="write the scenario that ran (with the overrides) as a parameter file (default: none)",
    )
    p.add_argument("--x64", action="store_true", help="simulate in float64 (default: float32)")
    add_overrides(p)
    p.set_defaults(func=_run)


def _list(args) -> int:
    from ..studies.realaigym import SUMMARIES as REALAIGYM  # noqa: PLC0415 (the CLI starts fast)

    names = scenario_names()
    width = max(len(n) for n in [*names, *REALAIGYM])
    for name in names:
        sc = scenario(name)
        origin = "seed" if name in SCENARIOS else "result"
        print(f"{name:<{width}}  {sc.summary}  [{origin}: {sc.seed_result}]")
    for name, (summary, published) in REALAIGYM.items():  # their acrobot: a robustness task, not a climb
        print(f"{name:<{width}}  {summary}  [realaigym: {published}]")
    return 0


# ----------------------------------------------------------------------------- parsing


def _number(option: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise InputError(f"{option}={text!r} is not a number") from None


def _numbers(option: str, text: str) -> list[float]:
    parts = [s.strip() for s in text.split(",")]
    if not all(parts):
        raise InputError(f"{option}={text!r} must be comma-separated numbers, e.g. 1.57,-1.8")
    return [_number(option, s) for s in parts]


def _count(option: str, text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise InputError(f"{option}={text!r} must be an integer >= 1")
    return n


def _pad(values: list[float], length: int) -> list[float]:
    """Repeat the last entry up to ``length`` (a schedule's last entry holds from then on)."""
    return values + [values[-1]] * (length - len(values))


def check_size(args: argparse.Namespace, config) -> None:
    """The sizes of what ``args`` asks for, before anything compiles: the horizon's step count
    (what a rollout holds), the strides (a rollout makes at most one grasp per step; its stride
    slots must fit in memory) and, when drawing, the trace and the GIF's frames (in memory)."""
    origin = f"{args.params}: sim." if args.params is not None else ""  # a file's field, or the scenario's value
    horizon = "--duration" if args.duration is not None else f"{origin}duration"
    step = "--dt" if args.dt is not None else f"{origin}dt"
    steps = check_steps(horizon, config.duration, config.dt, dt_name=step)
    strides = "--strides" if args.strides is not None else f"{origin}target_strides"
    if config.target_strides > steps:
        raise InputError(f"{strides}={config.target_strides} is more grasps than the horizon's {steps} steps can make")
    check_memory(strides, config.target_strides * STRIDE_BYTES, f"a rollout of {config.target_strides} strides")
    samples = math.ceil(config.duration / PLOT_STEP)
    if getattr(args, "plot", None) is not None:
        check_memory("--plot", samples * SAMPLE_BYTES, f"a figure of {samples:,} samples ({config.duration:g} s)")
    if getattr(args, "animate", None) is not None:
        frames = math.ceil(config.duration * GIF_FPS)
        check_memory("--animate", frames * FRAME_BYTES, f"a GIF of {frames:,} frames ({config.duration:g} s)")


def source(args: argparse.Namespace) -> Scenario:
    """The scenario ``args`` name: ``args.name`` or the file ``args.params``, exactly one of them."""
    if (args.name is None) == (args.params is None):
        raise InputError("give a scenario NAME or --params FILE.json" + (", not both" if args.name else ""))
    return scenario(args.name) if args.params is None else load_params(args.params)


def build_run(args: argparse.Namespace) -> Scenario:
    """The scenario (by name or from ``--params``) with the overrides in ``args`` applied; every value is checked here."""
    sc = source(args)
    controller = sc.controller
    fields = [f.name for f in dataclasses.fields(controller)]
    gains = {}
    for gain in GAINS:
        text = getattr(args, gain)
        if text is None:
            continue
        if gain not in fields:
            allowed = ", ".join(f"--{f}" for f in fields)
            raise InputError(f"--{gain} does not apply to {sc.name} ({type(controller).__name__} takes {allowed})")
        gains[gain] = float(check_positive(f"--{gain}", _number(f"--{gain}", text)))
    controller = dataclasses.replace(controller, **gains)

    schedule = {k: list(np.asarray(getattr(sc.oscillator, k), dtype=float)) for k in SCHEDULE}
    for key in SCHEDULE:
        text = getattr(args, key)
        if text is None:
            continue
        values = _numbers(f"--{key}", text)
        check = check_positive if key == "omega" else check_finite
        check(f"--{key}", np.asarray(values))
        schedule[key] = values
    length = max(len(v) for v in schedule.values())
    osc = oscillator(*(_pad(schedule[k], length) for k in SCHEDULE))

    changes = {}
    for option in ("dt", "duration"):
        text = getattr(args, option)
        if text is not None:
            changes[option] = float(check_positive(f"--{option}", _number(f"--{option}", text)))
    for option, field in (("strides", "target_strides"), ("max_swings", "max_swings")):
        text = getattr(args, option)
        if text is not None:
            name = f"--{option.replace('_', '-')}"
            changes[field] = check_integer(name, _count(name, text), 1, MAX_STEPS + 1)
    for option in ("impact", "swap"):
        text = getattr(args, option)
        if text is not None:
            choices = IMPACTS if option == "impact" else ("physical", "relabel")
            changes[option] = check_choice(f"--{option}", text, choices)
    config = dataclasses.replace(sc.config, **changes)

    world = sc.world
    if args.slope is not None:
        if "slope" not in {f.name for f in dataclasses.fields(world)}:
            raise InputError(f"--slope does not apply to {sc.name} (its world is a {type(world).__name__})")
        slope = float(
            check_interval(
                "--slope", _number("--slope", args.slope), -math.pi / 2, math.pi / 2, text="inside (-pi/2, pi/2) rad"
            )
        )
        world = dataclasses.replace(world, slope=slope)
    u_max = sc.u_max
    if args.umax is not None:
        u_max = float(check_positive("--umax", _number("--umax", args.umax)))
    q0 = sc.q0
    if args.q0 is not None:
        values = _numbers("--q0", args.q0)
        if len(values) != len(sc.q0):
            spelled = "two numbers TH1,TH2" if len(sc.q0) == 2 else "three numbers TH1,TH2,TH3 (the robot has a tail)"
            raise InputError(f"--q0={args.q0!r} must be {spelled} (rad)")
        q0 = tuple(float(v) for v in check_finite("--q0", np.asarray(values)))

    config.validate()  # the remaining rules (dt not too coarse, duration >= dt)
    check_size(args, config)
    check_output_path("--plot", args.plot, suffixes=(".png",))
    check_output_path("--animate", args.animate, suffixes=(".gif",))
    check_output_path("--save-params", args.save_params, suffixes=(".json",))
    return sc.replace(controller=controller, oscillator=osc, config=config, world=world, u_max=u_max, q0=q0)


def _report(sc: Scenario, rec: dict) -> str:
    limit = "none" if math.isinf(sc.u_max) else f"+-{sc.u_max:g} N m"
    outcome = "success" if rec["success"] else f"FAILED ({rec['failure']} at {rec['end_time']:.3f} s)"
    lines = [
        f"{sc.name}: {rec['strides']} of {sc.config.target_strides} strides, {outcome}",
        f"  peak |tau| {rec['max_abs_torque']:.2f} N m (limit {limit}); climbed {rec['climb']:.3f} m",
    ]
    if sc.seed_result:  # a named scenario's reported result (a parameter file usually has none)
        source = "seed reports" if sc.name in SCENARIOS else "result, as measured"
        lines.insert(1, f"  {source}: {sc.seed_result}")
    if "max_abs_tail_torque" in rec:
        tail_limit = "none" if math.isinf(sc.tail_u_max) else f"+-{sc.tail_u_max:g} N m"
        lines.append(f"  tail: peak |tau| {rec['max_abs_tail_torque']:.2f} N m (limit {tail_limit})")
    if rec["strides"]:
        lines.append("  stride  grasp t [s]  grasp point x, y [m]  length [m]  swings")
        for k, (t, (x, y), d, n) in enumerate(
            zip(rec["grasp_times"], rec["grasp_points"], rec["stride_lengths"], rec["swings"])
        ):
            lines.append(f"  {k + 1:>6}  {t:>11.3f}  {x:>9.3f}, {y:>7.3f}  {d:>10.3f}  {n:>6}")
    return "\n".join(lines)


def _run(args) -> int:
    if args.x64:
        jax.config.update("jax_enable_x64", True)  # before any of this run's arrays exist
    sc = build_run(args)
    dtype = jnp.float64 if args.x64 else jnp.float32
    params = cast(sc.params(), dtype)
    q0 = jnp.asarray(sc.q0, dtype)
    drawing = args.plot is not None or args.animate is not None
    config = sc.config
    if drawing:
        config = dataclasses.replace(config, output="trace", decimate=max(1, round(PLOT_STEP / config.dt)))
    result = simulate(config, params, q0)
    summary, trace = result if drawing else (result, None)
    rec = summary_record(sc.name, summary)
    if args.save_params:
        command = shlex.join(["jaxbrach", *args.argv]) if args.argv is not None else None
        save_params(make_parent(args.save_params), sc, provenance_now(command, source=args.params or args.name))
    if drawing:
        from ..plot import figures as _plot

        title = f"{sc.name}: {sc.summary}"
        if args.plot:
            _plot.plot_panels(summary, trace, params, title=title, path=args.plot)
            sticks = args.plot[: -len(".png")] + "-configurations.png"
            _plot.plot_configurations(summary, trace, params, config, title=title, path=sticks)
        if args.animate:
            _plot.animate_rollout(summary, trace, params, config, args.animate, title=sc.name)
    if args.json:
        print(json.dumps(rec))
    else:
        print(_report(sc, rec))
        for path in filter(None, (args.plot, args.animate, args.save_params)):
            print(f"  wrote {path}", file=sys.stderr)
    return 0
