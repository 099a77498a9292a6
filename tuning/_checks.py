"""The command line's checks of ``python -m tuning``: every value, size and output path, before
anything compiles; each failure is one :class:`jaxbrach.InputError`."""

from __future__ import annotations

from jaxbrach import InputError
from jaxbrach.control.plan import check_retime
from jaxbrach.core.errors import (
    MAX_STEPS,
    check_integer,
    check_interval,
    check_memory,
    check_positive,
    check_steps,
    lanes_bytes,
)
from jaxbrach.io.atomic import check_output_path

from ._sweep import BUDGET_PER_STRIDE, DT, FILE_DT
from .plan.problem import Margins
from .plan.walk import MAX_MARGIN

# the plan's margins (tuning.plan.Margins) by field: option, what it keeps
MARGIN_OPTIONS = {
    "clearance": ("--clearance", "what the elbow (and a tail's tip) keeps below the member"),
    "along": ("--along-margin", "how far the grasp lies beyond the member's least stride"),
    "rise": ("--rise", "the gripper's least rate up through the member at the grasp"),
    "rate": ("--rate-margin", "how far theta's rate keeps inside the single-swing rule"),
    "headroom": ("--headroom", "what the planned torques leave of each motor's limit to the feedback"),
}


def margins_of(args) -> Margins:
    """The plan's margins the command line asks for."""
    return Margins(
        **{field: getattr(args, option[2:].replace("-", "_")) for field, (option, _) in MARGIN_OPTIONS.items()}
    )


def _float(text: str, name: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise InputError(f"{name}={text!r} is not a number") from None


SLOPE_LIMIT = 1.5  # rad: slopes are inside (-SLOPE_LIMIT, SLOPE_LIMIT)
SLOPE_DECIMALS = 6  # slopes are kept to 1e-6 rad


def _check_slope(option: str, value: float) -> None:
    if not -SLOPE_LIMIT < value < SLOPE_LIMIT:
        raise InputError(f"{option}: slope {value:g} rad must be inside (-{SLOPE_LIMIT:g}, {SLOPE_LIMIT:g})")


def parse_slopes(text: str, option: str = "--slopes") -> list[float]:
    """``A:B:STEP`` (inclusive of B, within rounding) or ``A,B,C`` (rad)."""
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise InputError(f"{option}={text!r} must be START:STOP:STEP or comma-separated values")
        a, b, step = (_float(p, option) for p in parts)
        if not (step > 0 and b >= a):
            raise InputError(f"{option}={text!r} needs STEP > 0 and STOP >= START")
        _check_slope(option, a)
        _check_slope(option, b)
        if step < 10.0**-SLOPE_DECIMALS:  # finer steps would repeat slopes (and list millions)
            raise InputError(f"{option}={text!r}: STEP must be >= 1e-{SLOPE_DECIMALS} rad, the slopes' precision")
        n = int(round((b - a) / step)) + 1
        values = [a + i * step for i in range(n) if a + i * step <= b + 1e-9]
    else:
        values = [_float(p, option) for p in text.split(",")]
    for v in values:
        _check_slope(option, v)
    return [round(v, SLOPE_DECIMALS) for v in values]


# ----------------------------------------------------------------------------- checks before any work


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def _check_counts(args, **lowest: int) -> None:
    """Each option given (``dest=lowest``) an integer from ``lowest`` to ``MAX_STEPS`` (counts
    index int32 arrays)."""
    for dest, low in lowest.items():
        value = getattr(args, dest)
        if value is not None:
            check_integer(_flag(dest), value, low, MAX_STEPS + 1)


def _check_positive(args, *dests: str) -> None:
    """Each option given a positive finite number."""
    for dest in dests:
        value = getattr(args, dest)
        if value is not None:
            check_positive(_flag(dest), value)


def _check_seeds(args, *dests: str) -> None:
    for dest in dests:
        value = getattr(args, dest)
        if value is not None:
            check_integer(_flag(dest), value, 0, 2**32)


def _check_horizon(args, per_stride: float, steps: dict[str, float]) -> None:
    """The horizon, ``--duration`` (where the command has it and it is given) or ``per_stride`` s
    per stride, in steps of each step size (its name -> s) must fit a rollout."""
    duration, spelled = getattr(args, "duration", None), None
    if duration is None:
        duration = per_stride * args.strides
        which = "the default --duration" if hasattr(args, "duration") else "the horizon"
        spelled = f"{which} ({per_stride:g} s x --strides={args.strides} = {duration:g} s)"
    for dt_name, dt in steps.items():
        check_steps("--duration", duration, dt, dt_name=dt_name, spelled=spelled)


def _check_batch(option: str, lanes: int, strides: int) -> None:
    """``lanes`` rollouts of ``strides`` strides simulated at once must fit in memory."""
    check_memory(option, lanes_bytes(lanes, strides), f"{lanes:,} rollouts of {strides:,} strides at once")


def _check_out(args) -> None:
    check_output_path("--out", args.out, folder=True)


def _check_walk(args, u_max: float) -> None:
    """The law-free walk's settings, named by their options (:func:`tuning.bound` checks them too,
    by its parameters' names); ``u_max`` (N m): the smallest motor limit of the walk's robots."""
    _check_counts(args, iters=1, refine=1, descend=0, refine_iters=1)
    _check_positive(args, "step", "min_step")
    if not 0.0 <= args.margin < MAX_MARGIN:  # NaN fails too
        raise InputError(f"--margin={args.margin} rad must be in [0, {MAX_MARGIN:g})")
    margins_of(args).validate(u_max, lambda field: MARGIN_OPTIONS[field][0])


def _check_plan(args, strides: int, tail: bool) -> None:
    """The law-free walk's sizes (``bound``, ``steep``): ``--steps`` a multiple of
    ``--segments``, the re-solve's steps in a rollout, and the Levenberg-Marquardt system (about
    three square matrices of the plan's unknowns) with a stride's forward-mode path in memory."""
    _check_counts(args, knots=2, segments=1, steps=1)
    check_interval(
        "--stop",
        args.stop,
        -SLOPE_LIMIT,
        SLOPE_LIMIT,
        text=f"inside (-{SLOPE_LIMIT:g}, {SLOPE_LIMIT:g}] rad",
        closed_high=True,
    )
    if args.steps % args.segments:
        raise InputError(f"--steps={args.steps} must be a multiple of --segments={args.segments}")
    fine = args.steps * args.refine
    if fine > MAX_STEPS:
        raise InputError(f"--steps x --refine = {fine:,} steps per stride; a rollout holds at most {MAX_STEPS:,}")
    coordinates, motors = (3, 2) if tail else (2, 1)
    unknowns = strides * (args.knots * motors + 1) + (strides * args.segments - 1) * 2 * coordinates
    columns = args.knots * motors + 1 + 2 * args.segments * 2 * coordinates  # a stride's block
    nbytes = 8 * (3 * unknowns**2 + fine * 2 * coordinates * columns)
    check_memory(
        "--knots/--segments/--steps/--refine",
        nbytes,
        f"a plan of {unknowns:,} unknowns re-solved at {fine:,} steps per stride",
    )


def _check_tracking(option: str, samples: int, steps: int) -> None:
    """Tracking samples: ``samples - 1`` divides the plan's ``steps`` per stride."""
    check_integer(option, samples, 2, MAX_STEPS + 1)
    if steps % (samples - 1):
        raise InputError(f"{option}={samples}: samples - 1 must divide the re-solved plan's {steps:,} steps per stride")


def _check_retime(args) -> None:
    """``--retime``, the tracking law's re-timing by the state: a number in [0, 1]."""
    check_retime("--retime", args.retime)


HOLDOUT_CHUNK = 8192  # rollouts per device call of the held-out Monte Carlo (jaxbrach.run_study's default)


def _check_sweep(args, slopes: list[float]) -> None:
    _check_counts(
        args,
        strides=1,
        stages=1,
        beam=1,
        fan=1,
        samples=0,
        generations=0,
        population=1,
        restarts=1,
        iterations=1,
        max_swings=0,
    )
    check_integer("--holdout", args.holdout, 0, MAX_STEPS - HOLDOUT_CHUNK)
    _check_seeds(args, "seed", "holdout_seed")
    _check_positive(args, "umax", "dt", "duration", "lr", "file_dt")
    check_interval("--cvar", args.cvar, 0.0, 1.0, text="in (0, 1] (1: the mean over the batch)", closed_high=True)
    _check_horizon(args, BUDGET_PER_STRIDE[args.search], {"--dt": args.dt, "--file-dt": args.file_dt})
    widest = max(args.beam * args.fan, max(args.population, args.beam, args.restarts) * max(args.samples, 1))
    _check_batch("--beam/--fan/--samples/--population/--restarts", len(slopes) * widest, args.strides)
    _check_out(args)


def _check_climb_search(args, slopes: int) -> None:
    """The nominal curriculum of ``frontier`` and ``steep``: its counts, seed and sizes (at the
    sweep's default steps and time budget)."""
    _check_counts(args, strides=1, beam=1, fan=1)
    _check_seeds(args, "seed")
    _check_horizon(args, BUDGET_PER_STRIDE["curriculum"], {"the tuning rollouts' dt": DT, "the files' dt": FILE_DT})
    _check_batch("--beam/--fan", slopes * args.beam * args.fan, args.strides)
