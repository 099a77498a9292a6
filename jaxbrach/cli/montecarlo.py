"""``jaxbrach montecarlo``: robustness studies from the command line (table, JSON, plots).

Examples::

    jaxbrach montecarlo --scenario climb-fl --n 1000 --grid mass=0.1/0.25,noise=0.02
    jaxbrach montecarlo --scenario climb-fl --n 5000 --random q0=1,mass=0.25 --json out.json
    jaxbrach montecarlo --scenario climb-fl --n 100000 --controllers fl --duration 10
    jaxbrach montecarlo --params tuned.json --n 1000 --random mass=0.05,q0=0.016

``--grid`` takes ``axis=size[/size...]`` items (each axis alone at each size, plus the nominal
point); ``--random`` takes ``axis=size`` items sampled jointly. Axes and their units are listed
in :mod:`jaxbrach.studies.montecarlo`. ``--params FILE`` studies the scenario of a parameter file
(docs/params.md) instead of a named one, with the file's controller only. ``--devices`` defaults
to every local core (CPU: ``os.cpu_count()`` host devices) or every accelerator; a study
without a perturbation runs one rollout per controller (:func:`~jaxbrach.run_study`).
"""

from __future__ import annotations

import json
import os
import sys

from ..core.errors import (
    MAX_STEPS,
    InputError,
    check_integer,
    check_memory,
    check_positive,
    check_steps,
    lanes_bytes,
)
from ..io.atomic import atomic_output, check_output_path, write_fallback
from ..io.params_file import load_params
from ..plot.studies import study_plots
from ..studies.montecarlo import AXES, CONTROLLERS, Study, parse_axes, run_study, validate_study

_REEXEC = "JAXBRACH_MONTECARLO_DEVICES"
DEFAULT_SCENARIO = "climb-fl"
DESCRIPTION = (
    "Run a Monte-Carlo robustness study of one scenario: success rates with 95 % intervals, failure "
    "modes and grasp statistics per perturbation and controller, as a table, JSON or plots."
)
EXAMPLES = """examples:
  jaxbrach montecarlo --n 1000 --grid mass=0.1/0.25,noise=0.02
  jaxbrach montecarlo --scenario climb-fl --n 5000 --random q0=1,mass=0.25 --json out/mc.json
  jaxbrach montecarlo --params out/climb.json --n 1000 --random mass=0.05,q0=0.016 --plot out/mc

Output files: a missing folder is created; a path under a file or in a folder that cannot be
written is refused before the study runs. If the final write fails anyway, the result is saved
to a file in the current folder (or the system's temporary folder) that the message names."""
RECORD_BYTES, RECORD_STRIDE_BYTES = 256, 16  # about: bytes of a rollout's record in a chunk, and per stride


def check_output_options(args) -> None:
    """``--json PATH`` (not ``-``: stdout) and ``--plot DIR``, before the study runs."""
    if args.json != "-":
        check_output_path("--json", args.json)
    check_output_path("--plot", args.plot, folder=True)


def check_study_size(study: Study, *, option: str, chunk: int = 1, lanes: int = 1) -> None:
    """What a study of this size holds, before it compiles: the horizon's step count, the rollout
    count (indexed in int32) and the memory of a chunk's records and of the simulated lanes."""
    config = study.config
    steps = check_steps("--duration", config.duration, config.dt)
    if config.target_strides > steps:
        raise InputError(f"--strides={config.target_strides} is more grasps than the horizon's {steps} steps can make")
    if study.total > MAX_STEPS - chunk:
        with_chunk = f" (with --chunk {chunk})" if chunk > 1 else ""  # robustness has no --chunk
        raise InputError(
            f"{option}: {study.total:,} rollouts per controller; a study holds at most {MAX_STEPS - chunk:,}{with_chunk}"
        )
    strides = config.target_strides
    records = min(chunk, study.total) * (RECORD_BYTES + RECORD_STRIDE_BYTES * strides)
    state = lanes_bytes(min(lanes, study.total), strides)
    check_memory(
        "--chunk/--lanes", records + state, f"a chunk of {min(chunk, study.total):,} rollouts of {strides} strides"
    )


def study_from_args(args) -> Study:
    if args.grid is not None and args.random is not None:
        raise InputError("give either --grid or --random, not both")
    if args.scenario is not None and args.params is not None:
        raise InputError("give either --scenario NAME or --params FILE.json, not both")
    check_integer("--n", args.n, 1)
    check_integer("--seed", args.seed, 0, 2**32)
    if args.duration is not None:
        check_positive("--duration", args.duration)
    if args.strides is not None:
        check_integer("--strides", args.strides, 1, MAX_STEPS + 1)
    design = "random" if args.random is not None else "grid"
    spec = args.random if design == "random" else args.grid
    controllers = None  # the default: fl,smc,td for a name, the file's own controller for --params
    if args.controllers is not None:
        controllers = tuple(c.strip() for c in args.controllers.split(",") if c.strip())
    study = Study(
        scenario=load_params(args.params) if args.params is not None else args.scenario or DEFAULT_SCENARIO,
        n=args.n,
        seed=args.seed,
        design=design,
        axes=parse_axes(spec, design) if spec is not None else (),
        controllers=controllers,
        duration=args.duration,
        target_strides=args.strides,
    )
    validate_study(study)
    return study


def _argv(args) -> list[str]:
    """The options of ``args`` as a command line (for the re-exec that sets the device count)."""
    out = [
        "montecarlo",
        "--n",
        str(args.n),
        "--seed",
        str(args.seed),
        "--chunk",
        str(args.chunk),
        "--lanes",
        str(args.lanes),
    ]
    for flag in ("scenario", "params", "controllers", "grid", "random", "duration", "strides", "devices", "plot"):
        if getattr(args, flag) is not None:
            out += [f"--{flag}", str(getattr(args, flag))]
    if args.json is not None:
        out += ["--json", args.json]
    if args.quiet:
        out.append("--quiet")
    return out


def _devices(n):
    """The first ``n`` JAX devices (default: every local core on CPU, every accelerator else);
    the count ``n`` itself where the CPU has too few, for the caller to re-run this command with
    ``n`` host devices forced.

    ``--xla_force_host_platform_device_count`` only acts before JAX starts its backend, and
    importing jaxbrach starts it, so the command re-executes itself once with ``XLA_FLAGS`` set.
    """
    import jax

    have = jax.devices()
    if n is None:
        if have[0].platform != "cpu":
            return have
        n = os.cpu_count() or 1
    if n < 1:
        raise InputError(f"--devices={n} must be >= 1")
    if n <= len(have):
        return have[:n]
    if have[0].platform != "cpu" or os.environ.get(_REEXEC) == str(n):
        raise InputError(f"--devices={n}: only {len(have)} {have[0].platform} device(s) available")
    return n  # caller re-executes


def _reexec(args, n: int, argv=None):
    """Re-run the command (``argv``, default this montecarlo command's) with ``n`` host devices forced."""
    args.devices = n
    env = dict(os.environ)
    flags = [f for f in env.get("XLA_FLAGS", "").split() if "xla_force_host_platform_device_count" not in f]
    env["XLA_FLAGS"] = " ".join(flags + [f"--xla_force_host_platform_device_count={args.devices}"])
    env[_REEXEC] = str(args.devices)
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, [sys.executable, "-m", "jaxbrach", *(_argv(args) if argv is None else argv)], env)


def table(doc: dict) -> str:
    """A text table of the study's results (one row per point and controller)."""
    head = (
        f"{'point':<16} {'ctrl':<8} {'n':>7} {'succ':>7} {'rate':>6} {'95% CI':>15} "
        f"{'g-strk':>7} {'e-strk':>7} {'nonfin':>6} {'timeout':>7} {'t_grasp':>8} {'stride':>7} {'peak':>6}"
    )
    lines = [head, "-" * len(head)]
    results = doc["results"]
    kinds = doc["study"]["controllers"]
    labels = list(results[kinds[0]])

    def fmt(x, spec):
        return "-" if x is None else format(x, spec)

    for label in labels:
        for kind in kinds:
            r = results[kind][label]
            f = r["failures"]
            lines.append(
                f"{label:<16} {kind:<8} {r['n']:>7} {r['successes']:>7} {r['rate']:>6.3f} "
                f"{'[' + format(r['ci_low'], '.3f') + ', ' + format(r['ci_high'], '.3f') + ']':>15} "
                f"{f['gripper_strike']:>7} {f['elbow_strike']:>7} {f['non_finite']:>6} {f['timeout']:>7} "
                f"{fmt(r['first_grasp_s']['mean'], '8.3f'):>8} {fmt(r['stride_length_m']['mean'], '7.3f'):>7} "
                f"{fmt(r['peak_torque_Nm']['mean'], '6.2f'):>6}"
            )
    lines.append(
        "t_grasp: mean time to the first grasp (s); stride: mean stride length (m); peak: mean peak |tau| (N m)"
    )
    if len(kinds) > 1:
        lines.append("same draws, by the controllers that succeeded on them:")
        for label, counts in results["paired"].items():
            lines.append(f"  {label:<16} " + "  ".join(f"{k}: {c}" for k, c in counts.items()))
    return "\n".join(lines)


def write_json(doc: dict, path: str) -> None:
    """Write the study's JSON atomically (temporary file, then rename; a missing folder is created)."""
    with atomic_output(path) as tmp, open(tmp, "w") as fh:
        json.dump(doc, fh, indent=1)
        fh.write("\n")


def save_unwritten(doc: dict, path: str, err: OSError) -> str:
    """The result ``doc`` that could not be written to ``path``: saved to a fallback file
    (:func:`~jaxbrach.io.atomic.write_fallback`), with one line on stderr naming it; returns its path."""
    fallback = write_fallback(path, json.dumps(doc, indent=1) + "\n")
    print(
        f"jaxbrach: cannot write {path} ({err.strerror or err}); the result is saved in {fallback}",
        file=sys.stderr,
    )
    return fallback


def write_plots(doc: dict, folder: str, draw, json_path: str | None) -> int:
    """Draw the study's figures into ``folder`` with ``draw(doc, folder)`` (paths written) and
    list them; if that fails with an :class:`OSError` the JSON, unless ``--json`` already wrote it
    (``json_path`` not ``None``: stdout, the file or its fallback), is saved to a fallback
    (:func:`save_unwritten`). Returns the exit status (0, or 1 on failure)."""
    try:
        written = draw(doc, folder)
    except OSError as err:
        if json_path is None or json_path == "-":
            save_unwritten(doc, os.path.join(folder, "study.json"), err)
        else:
            print(f"jaxbrach: cannot write the plots in {folder} ({err.strerror or err})", file=sys.stderr)
        return 1
    for path in written:
        print(f"wrote {path}", file=sys.stderr if json_path == "-" else sys.stdout)
    return 0


def run(args) -> int:
    study = study_from_args(args)  # every check before jax compiles anything
    for name in ("chunk", "lanes"):
        check_integer(f"--{name}", getattr(args, name), 1, MAX_STEPS)
    check_study_size(study, option=f"--n={args.n}", chunk=args.chunk, lanes=args.lanes)
    check_output_options(args)
    devices = _devices(args.devices)
    if isinstance(devices, int):
        _reexec(args, devices)
    if study.nominal_only:
        print(
            f"nominal study (no perturbation axis of size > 0): all {study.n} rollouts would be the same, "
            f"so each controller runs it once (reported as n = 1)",
            file=sys.stderr,
        )
    result = run_study(study, chunk=args.chunk, lanes=args.lanes, devices=devices, progress=not args.quiet)
    doc = result.to_json()
    if args.params is not None:
        doc["study"]["params_file"] = os.path.abspath(args.params)
    run_info = doc["run"]
    status = report(
        doc,
        args.json,
        table(doc),
        f"{result.study.total} rollouts x {len(study.controllers)} controllers in {run_info['wall_s']:.1f} s "
        f"on {run_info['devices']} {run_info['platform']} device(s), chunk {run_info['chunk']}",
    )
    if args.plot is not None:
        status = max(status, write_plots(doc, args.plot, study_plots, args.json))
    return status


def report(doc: dict, json_path: str | None, text: str, summary: str) -> int:
    """``json_path`` ``"-"``: the JSON on stdout; else ``text``, the JSON written to ``json_path`` (if any), ``summary``.

    If writing ``json_path`` fails (disk full, permissions changed during the run), the JSON goes
    to a fallback file named on stderr (:func:`save_unwritten`) and the exit status is 1, else 0.
    """
    if json_path == "-":
        json.dump(doc, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    print(text)
    status = 0
    if json_path is not None:
        try:
            write_json(doc, json_path)
        except OSError as err:
            save_unwritten(doc, json_path, err)
            status = 1
        else:
            print(f"wrote {json_path}")
    print(summary)
    return status


def add_parser(subparsers) -> None:
    axes = ", ".join(AXES)
    p = subparsers.add_parser(
        "montecarlo",
        help="Monte-Carlo robustness study (success rates, CIs, plots)",
        description=DESCRIPTION,
        epilog=EXAMPLES,
    )
    p.add_argument("--scenario", help=f"scenario name, see `jaxbrach list` (default {DEFAULT_SCENARIO})")
    p.add_argument(
        "--params",
        metavar="FILE.json",
        help="study the scenario of this parameter file instead, its controller only (docs/params.md; default: none)",
    )
    p.add_argument(
        "--n",
        type=int,
        default=1000,
        help="rollouts per grid point, or in all with --random (default %(default)s)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="random seed of the perturbation draws, an integer in [0, 2^32) (default %(default)s)",
    )
    p.add_argument(
        "--grid",
        metavar="SPEC",
        help=f"one-at-a-time grid axis=size[/size...], e.g. mass=0.1/0.25,noise=0.02; axes: {axes} "
        "(units: docs/montecarlo.md; default: no perturbation)",
    )
    p.add_argument(
        "--random",
        metavar="SPEC",
        help=f"joint random sampling axis=size, e.g. q0=1,mass=0.25; axes: {axes} (default: no perturbation)",
    )
    p.add_argument(
        "--controllers",
        help=f"subset of fl,smc,td (and fl_exact: FL with the exact plant model); default "
        f"{','.join(CONTROLLERS)}, with --params the file's controller",
    )
    p.add_argument("--duration", type=float, help="s, horizon (default: the scenario's)")
    p.add_argument("--strides", type=int, help="grasps that make a success (default: the scenario's)")
    p.add_argument(
        "--devices",
        type=int,
        help="JAX devices to shard over (default: every local core on CPU, "
        "forcing that many host devices, or every accelerator); --devices 1: one device",
    )
    p.add_argument(
        "--chunk", type=int, default=8192, help="rollouts per device call, bounds memory (default %(default)s)"
    )
    p.add_argument("--lanes", type=int, default=512, help="rollouts simulated at once per device (default %(default)s)")
    p.add_argument(
        "--json",
        nargs="?",
        const="-",
        metavar="PATH",
        help="write the result as JSON to PATH, or to stdout without PATH (default: a table only)",
    )
    p.add_argument("--plot", metavar="DIR", help="write PNG plots into the folder DIR (default: none)")
    p.add_argument("--quiet", action="store_true", help="no progress bar (default: a bar on stderr)")
    p.set_defaults(func=run)
