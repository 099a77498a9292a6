"""``python -m tuning sweep|frontier|bound|track|harden|stride|steep|ship``: gradient-based tuning from the command line.

Every value and the output folder are checked before anything compiles; errors in user input
print one line (``tuning: error: ...``) and exit with status 2.
"""

from __future__ import annotations

import json
import sys

import jaxbrach as jb
from jaxbrach import InputError
from jaxbrach.cli import dispatch
from jaxbrach.io.atomic import check_output_path

from . import _frontier, _parser, _ship, _steep
from ._checks import (
    _check_batch,
    _check_climb_search,
    _check_counts,
    _check_horizon,
    _check_out,
    _check_plan,
    _check_positive,
    _check_retime,
    _check_sweep,
    _check_tracking,
    _check_walk,
    parse_slopes,
)
from ._frontier import frontier, parse_tails, tail_of
from ._parser import RESUMABLE, RESUME, _bound_settings
from ._space import tail_robot
from ._steep import U_MAX as STEEP_U_MAX
from ._steep import steep
from ._stride import BUDGET_PER_STRIDE as STRIDE_BUDGET
from ._stride import check_tuned, stride_control, stride_table
from ._sweep import sweep
from ._sweep_report import table


def _print(report: dict, text: str, as_json: bool) -> None:
    print(json.dumps(report) if as_json else text)


def _swings(value: int | None, default: int) -> int | None:
    """``--max-swings`` (checked >= 0): ``None`` (no limit) for 0, the command's default when not given."""
    value = default if value is None else value
    return value or None


def _devices(count: int | None):
    """The first ``count`` local devices (``None``: all)."""
    if count is None:
        return None
    import jax  # noqa: PLC0415 (after argument checks)

    if count < 1 or count > jax.local_device_count():
        raise InputError(f"--devices={count} must be in [1, {jax.local_device_count()}] (local devices)")
    return jax.local_devices()[:count]


def _sweep(args) -> int:
    slopes = parse_slopes(args.slopes)
    _check_sweep(args, slopes)
    init = None
    if args.init is not None:
        try:
            with open(args.init) as fh:
                init = json.load(fh)
        except (OSError, ValueError) as err:
            raise InputError(f"--init={args.init!r}: cannot read a sweep report ({err})") from None
    robust = jb.parse_axes(args.robust)  # checked before anything compiles
    tail = _tail(args)
    report = sweep(
        slopes,
        controller=args.controller,
        u_max=args.umax,
        strides=args.strides,
        duration=args.duration,
        dt=args.dt,
        stages=args.stages,
        restarts=args.restarts,
        iterations=args.iterations,
        lr=args.lr,
        robust=robust,
        samples=args.samples,
        cvar=args.cvar,
        generations=args.generations,
        population=args.population,
        feedback=args.feedback,
        compare=not args.no_compare,
        holdout=args.holdout,
        holdout_seed=args.holdout_seed,
        file_dt=args.file_dt,
        seed=args.seed,
        out=args.out,
        init=init,
        max_swings=_swings(args.max_swings, 1),
        search=args.search,
        beam=args.beam,
        fan=args.fan,
        devices=_devices(args.devices),
        progress=not args.quiet,
        tail=tail,
        equal_mass=args.equal_mass,
        tail_law=args.tail_law,
    )
    _print(report, table(report), args.json)
    return 0


def _tail(args):
    """``(mass, inertia, length, com)`` of ``--robot tail`` (validated), or ``None``."""
    if args.robot == "two-link":
        if args.equal_mass:
            raise InputError("--equal-mass needs --robot tail")
        if args.tail_law != "phase-locked":
            raise InputError(f"--tail-law={args.tail_law} needs --robot tail")
        return None
    _check_positive(args, "tail_mass", "tail_length")
    mass, inertia, length, com = tail_of(args.tail_mass, args.tail_length)
    tail = (
        mass,
        inertia if args.tail_inertia is None else args.tail_inertia,
        length,
        com if args.tail_com is None else args.tail_com,
    )
    jb.validate_robot(tail_robot(tail, args.equal_mass), "tail robot")
    return tail


def _frontier_command(args) -> int:
    slopes = parse_slopes(args.slopes)
    _check_climb_search(args, len(slopes))
    _check_positive(args, "umax")
    _check_out(args)
    tails = parse_tails(args.tails)
    equal = (
        tails
        if args.equal_mass is None
        else []
        if args.equal_mass == "none"
        else parse_tails(args.equal_mass, "--equal-mass")
    )
    free = [] if args.frictionless == "none" else parse_tails(args.frictionless, "--frictionless")
    for robot in [(t, False) for t in tails + free] + [(t, True) for t in equal]:  # checked before anything compiles
        (mass, length), taken = robot
        jb.validate_robot(tail_robot(tail_of(mass, length), taken), f"tail {mass:g}x{length:g}")
    report = frontier(
        slopes,
        tails,
        equal_mass=equal,
        frictionless=free,
        strides=args.strides,
        u_max=args.umax,
        beam=args.beam,
        fan=args.fan,
        seed=args.seed,
        out=args.out,
        progress=not args.quiet,
        joint_friction=not args.no_friction,
        tail_law=args.tail_law,
    )
    _print(report, _frontier.table(report) + "\n" + _frontier.energy_table(report), args.json)
    return 0


def _bound_command(args) -> int:
    tails = [] if args.tails == "none" else parse_tails(args.tails)
    sc = jb.load_params(args.params)  # a missing, junk or NaN-holding file: refused naming the field
    limits = [sc.u_max]  # the motors the walk's plans drive: the elbow's, and a tail's
    if sc.robot.tail is not None:
        limits.append(sc.tail_u_max)
    elif tails:
        limits.append(args.tail_umax or sc.u_max)
    _check_walk(args, min(limits))
    _check_plan(args, sc.config.target_strides, sc.robot.tail is not None or bool(tails))
    _check_positive(args, "tail_umax")
    if args.tails_only and not tails:
        raise InputError("--tails-only walks the tails alone: give them with --tails MASSxLENGTH")
    _check_out(args)
    import jax  # noqa: PLC0415 (after argument checks)

    jax.config.update("jax_enable_x64", True)
    from . import plan  # noqa: PLC0415

    report = plan.bound(
        args.params,
        **_bound_settings(args),
        tails=tails,
        tail_u_max=args.tail_umax,
        walk_two_link=not args.tails_only,
        out=args.out,
        progress=not args.quiet,
    )
    _print(report, plan.bound_table(report), args.json)
    return 0


def _track_command(args) -> int:
    _check_counts(args, samples=2)
    _check_positive(args, "angle", "rate", "torque", "terminal")
    _check_retime(args)
    _check_out(args)
    import jax  # noqa: PLC0415 (after argument checks)

    jax.config.update("jax_enable_x64", True)
    from . import plan  # noqa: PLC0415

    report = plan.track(
        args.params,
        args.plan,
        out=args.out,
        samples=args.samples,
        angle=args.angle,
        rate=args.rate,
        torque=args.torque,
        terminal=args.terminal,
        retime=args.retime,
        progress=not args.quiet,
    )
    _print(report, plan.track_table(report), args.json)
    return 0


def _stride(args) -> int:
    slope = parse_slopes(repr(args.slope), "--slope")[0]
    _check_counts(args, strides=1, restarts=1, iterations=1, max_swings=0)
    _check_positive(args, "target", "tol", "umax", "dt", "duration")
    _check_horizon(args, STRIDE_BUDGET, {"--dt": args.dt})
    tuned = check_tuned(tuple(name.strip() for name in args.tune.split(",")), "--tune")
    _check_batch("--restarts/--strides", args.restarts * len(tuned), args.strides)  # one tangent per tuned name
    _check_out(args)
    report = stride_control(
        slope,
        args.target,
        strides=args.strides,
        tol=args.tol,
        controller=args.controller,
        u_max=args.umax,
        duration=args.duration,
        dt=args.dt,
        restarts=args.restarts,
        iterations=args.iterations,
        tuned=tuned,
        out=args.out,
        max_swings=_swings(args.max_swings, 0),
        progress=not args.quiet,
    )
    _print(report, stride_table(report), args.json)
    return 0


def _steep_command(args) -> int:
    slope = parse_slopes(repr(args.slope), "--slope")[0]
    tails = [] if args.tails == "none" else parse_tails(args.tails)
    _check_climb_search(args, 1)
    _check_walk(args, STEEP_U_MAX)  # the bound and the tracking run after hours of climb search: checked now
    _check_plan(args, args.strides, bool(tails))
    _check_tracking("--samples", args.samples, args.steps * args.refine)
    _check_out(args)
    import jax  # noqa: PLC0415 (after argument checks)

    jax.config.update("jax_enable_x64", True)
    report = steep(
        slope,
        tails,
        strides=args.strides,
        beam=args.beam,
        fan=args.fan,
        seed=args.seed,
        samples=args.samples,
        out=args.out,
        progress=not args.quiet,
        **_bound_settings(args),
    )
    _print(report, _steep.table(report), args.json)
    return 0


def _ship_command(args) -> int:
    check_output_path("--into", args.into, folder=True)  # the output rule of every command
    return _ship._ship_command(args)


def build_parser():
    return _parser.build_parser(
        {
            "sweep": _sweep,
            "frontier": _frontier_command,
            "bound": _bound_command,
            "track": _track_command,
            "stride": _stride,
            "steep": _steep_command,
            "ship": _ship_command,
        }
    )


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    resumable = args.command in RESUMABLE
    return dispatch(
        "tuning",
        args,
        interrupted=f"interrupted ({RESUME})" if resumable else "interrupted",
        unwritten=f"the work so far is kept: {RESUME}" if resumable else "",
    )


if __name__ == "__main__":
    sys.exit(main())
