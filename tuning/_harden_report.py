"""The report of ``python -m tuning harden``: its table, its figure and its command line."""

from __future__ import annotations

from jaxbrach.io.atomic import save_figure

from ._harden import LABELS, METHODS, Hardening


def table(report: dict) -> str:
    """Each method's result as Markdown: training J and success, held out, compute."""
    s = report["settings"]
    lines = [
        f"{report['params']}: {report['strides']} strides on {report['slope']:g} rad; {s['budget']} training "
        f"rollouts per method over {s['samples']} draws ({s['robust']}, seed {s['seed']}); the file's own law "
        f"holds {100 * report['start']['heldout']['rate']:.1f} % of {s['holdout']} held-out draws "
        f"(seed {s['holdout_seed']})",
        "",
        "| method | rollouts | tuning (s) | training J | training success | held out (n) | 95 % interval | file |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for method, r in report["methods"].items():
        h = r["heldout"]
        lines.append(
            f"| {method} | {r['rollouts']} | {r['tuning_seconds']:.0f} | {r['train_j']:.3f} | "
            f"{100 * r['train_success']:.1f} % | {100 * h['rate']:.1f} % ({h['n']}) | "
            f"[{100 * h['low']:.1f}, {100 * h['high']:.1f}] | {r['params_file']} |"
        )
    return "\n".join(lines)


def figure(report: dict, path: str) -> str:
    """Held-out success of each method's best-so-far law against training rollouts (left) and
    against tuning seconds (right). Footer: provenance."""
    from jaxbrach.plot.studies import _pyplot  # noqa: PLC0415 (matplotlib only here)

    plt = _pyplot()
    s = report["settings"]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8), sharey=True)
    for i, (method, r) in enumerate(report["methods"].items()):
        heldout = [100 * p["heldout"] for p in r["curve"]]
        h = r["heldout"]
        for ax, key in zip(axes, ("rollouts", "seconds")):
            x = [p[key] for p in r["curve"]]
            ax.plot(x, heldout, marker="o", color=f"C{i}", label=LABELS[method])
            ax.errorbar(  # the result on the larger held-out set, with its Wilson interval
                [x[-1]],
                [100 * h["rate"]],
                yerr=[[100 * (h["rate"] - h["low"])], [100 * (h["high"] - h["rate"])]],
                marker="D",
                color=f"C{i}",
                capsize=4,
                label=f"on {h['n']} draws, Wilson 95 %" if key == "rollouts" and i == 0 else None,
            )
    start = report["start"]["heldout"]
    for ax in axes:  # the file it started from, on the larger set
        ax.errorbar(
            [0],
            [100 * start["rate"]],
            yerr=[[100 * (start["rate"] - start["low"])], [100 * (start["high"] - start["rate"])]],
            marker="D",
            color="gray",
            capsize=4,
        )
    axes[0].set_xlabel("training rollouts")
    axes[1].set_xlabel("tuning time (s; held-out evaluations left out)")
    axes[0].set_ylabel(f"held-out success (%, {s['curve']} draws of seed {s['holdout_seed']})")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f"{report['strides']} strides on {report['slope']:g} rad: {s['samples']} training draws ({s['robust']})",
        fontsize=9,
    )
    prov = report.get("provenance", {})
    fig.text(
        0.01,
        0.005,
        f"{prov.get('command', '')} {report['params']}  |  {prov.get('created', '')}  |  "
        f"commit {str(prov.get('commit', ''))[:12]}",
        fontsize=6,
    )
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    save_figure(fig, path)
    return path


EXAMPLES = """examples:
  python -m tuning harden out/track/plan-tracking.json
  python -m tuning harden out/track/plan-tracking.json --method es --budget 8192 --out out/harden-es
  python -m tuning harden out/track/plan-tracking.json --budget 512 --samples 16 --holdout 200 --json"""


def add_parser(sub, outputs, rule: str) -> None:
    """``harden``'s options; ``outputs(p, folder, quiet, what)`` adds ``--out``, ``--json``, ``--quiet``,
    ``rule`` (the output folder's rule) ends the epilog."""
    d = Hardening()
    p = sub.add_parser(
        "harden",
        help="tune a plan-tracking law for robustness by gradient and by an evolution strategy, same budget",
        description="Tune a plan-tracking law's feed-forward torques and per-stride gain scales over perturbed "
        "robots: by Adam on the reverse-mode gradient through the closed loop, and by the elitist evolution "
        "strategy, each on the same number of training rollouts; each result held out on draws no method "
        "trains on, and written as a parameter file.",
        epilog=EXAMPLES + rule,
    )
    p.add_argument(
        "params", metavar="FILE", help="a parameter file whose law is a plan, from `python -m tuning track` (required)"
    )
    p.add_argument("--method", default="gradient,es", help="gradient, es or both (default %(default)s)")
    p.add_argument("--budget", type=int, default=d.budget, help="training rollouts per method (default %(default)s)")
    p.add_argument("--samples", type=int, default=d.samples, help="training draws (default %(default)s)")
    p.add_argument("--robust", default=d.robust, help="training and held-out perturbations (default %(default)s)")
    p.add_argument("--lr", type=float, default=d.lr, help="Adam's step, N m (default %(default)s)")
    p.add_argument("--population", type=int, default=d.population, help="ES children (default %(default)s)")
    p.add_argument("--keep", type=int, default=d.keep, help="ES elite (default %(default)s)")
    p.add_argument("--sigma0", type=float, default=d.sigma0, help="ES first step, N m (default %(default)s)")
    p.add_argument("--sigma1", type=float, default=d.sigma1, help="ES last step, N m (default %(default)s)")
    p.add_argument("--points", type=int, default=d.points, help="held-out points per method (default %(default)s)")
    p.add_argument("--curve", type=int, default=d.curve, help="held-out draws per point (default %(default)s)")
    p.add_argument("--holdout", type=int, default=d.holdout, help="held-out draws per result (default %(default)s)")
    p.add_argument("--seed", type=int, default=d.seed, help="training draws' seed (default %(default)s)")
    p.add_argument(
        "--holdout-seed", type=int, default=d.holdout_seed, help="held-out draws' seed (default %(default)s)"
    )
    outputs(p, "harden", "no progress bar", "harden.json, harden.png and METHOD.json (each result)")
    p.set_defaults(func=command)


def command(args) -> int:
    """Check every option before anything compiles, then tune and print the report."""
    import json  # noqa: PLC0415

    from jaxbrach import InputError, parse_axes  # noqa: PLC0415
    from jaxbrach.core.errors import check_integer  # noqa: PLC0415

    from ._checks import _check_counts, _check_out, _check_positive, _check_seeds  # noqa: PLC0415
    from ._harden import harden, plan_scenario  # noqa: PLC0415

    methods = tuple(m.strip() for m in args.method.split(","))
    if any(m not in METHODS for m in methods) or len(set(methods)) < len(methods):
        raise InputError(f"--method={args.method!r}: give gradient, es or gradient,es")
    _check_counts(args, samples=1, population=1, keep=1, points=1, curve=1, holdout=1)
    check_integer("--budget", args.budget, args.samples * args.population)  # one ES generation
    _check_positive(args, "lr", "sigma0", "sigma1")
    if args.sigma1 > args.sigma0:
        raise InputError(f"--sigma1={args.sigma1:g} must be <= --sigma0={args.sigma0:g}")
    _check_seeds(args, "seed", "holdout_seed")
    if args.seed == args.holdout_seed:
        raise InputError(f"--holdout-seed={args.holdout_seed} must differ from --seed: it draws the held-out robots")
    parse_axes(args.robust)
    plan_scenario(args.params)
    _check_out(args)
    names = ("budget", "samples", "robust", "lr", "population", "keep", "sigma0", "sigma1", "points", "curve")
    settings = Hardening(**{n: getattr(args, n) for n in names + ("holdout", "seed", "holdout_seed")})
    report = harden(args.params, settings, out=args.out, methods=methods, progress=not args.quiet)
    print(json.dumps(report, indent=1) if args.json else table(report))
    return 0
