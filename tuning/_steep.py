"""``python -m tuning steep``: the steep climbs from nothing, as one resumable chain.

1. **climb**: the two-link robot tuned nominally at ``slope`` (the frontier's search, two-link
   only, at ``beam`` x ``fan``), written as a parameter file;
2. **bound**: the law-free walk up the slope from that climb (:func:`tuning.bound`), with each
   tail of ``tails`` hung from the two-link plan, grown to its mass and walked up too; every plan
   re-solved at ``refine`` times the steps (``refined.npz``);
3. **track**: each re-solved plan the finer step confirms (the two-link robot's and every tail's) turned into a
   :class:`jaxbrach.PlanTracking` law by hybrid TVLQR (:func:`tuning.track`), written as a
   parameter file and replayed at 0.5, 1 and 2 ms.

Every stage keeps its own checkpoints under ``out``, so the same command resumes where it
stopped. The report (``out/steep.json``) names each stage's files and results.
"""

from __future__ import annotations

import os

import jaxbrach as jb

from ._frontier import frontier
from .plan import bound, track
from .plan.problem import FEASIBLE
from .plan.tvlqr import SAMPLES

U_MAX = 5.0  # N m, both motors' limit in the chain's climb, walks and tracking


def steep(
    slope: float = 0.75,
    tails=((1.0, 0.5),),
    *,
    strides: int = 5,
    beam: int = 64,
    fan: int = 256,
    seed: int = 0,
    samples: int = SAMPLES,
    out: str = "out/steep",
    progress: bool = True,
    **bound_options,
) -> dict:
    """Run the chain (module text); the JSON-ready report, also written to ``out/steep.json``.

    ``tails``: ``[(mass, length)]`` (kg, m); ``bound_options``: keywords for :func:`tuning.bound`
    (``step``, ``stop``, ``iters``, ``steps``, ``refine``, ``descend``, ``margin``, ...); ``samples``: the
    tracking law's samples per stride (:func:`tuning.track`). Needs float64
    (``jax_enable_x64``) for the bound and the tracking.
    """
    climb = frontier(
        [slope],
        [],
        u_max=U_MAX,
        strides=strides,
        beam=beam,
        fan=fan,
        seed=seed,
        out=os.path.join(out, "climb"),
        progress=progress,
    )
    (row,) = climb["robots"][0]["results"]
    if not row["success"]:
        raise jb.InputError(
            f"the climb search found no climb at {slope:g} rad ({row['strides']} strides, {row['failure']}); "
            "give it a larger --beam/--fan or another --seed"
        )
    file = row["params_file"]
    bounds = bound(file, tails=tuple(tails), out=os.path.join(out, "bound"), progress=progress, **bound_options)
    plans = [("two-link", os.path.join(out, "bound", "refined.npz"))]
    plans += [
        (f"tail-{m:g}x{length:g}", os.path.join(out, "bound", f"tail-{m:g}x{length:g}", "refined.npz"))
        for m, length in tails
    ]
    walks = [bounds] + list(bounds.get("tails", []))
    tracked = []
    for (label, plan), walk in zip(plans, walks):
        if walk.get("steepest") is None:  # a tail the bound could not carry to its mass has no plan
            tracked.append({"robot": label, "plan": None, "confirmed": False})
            continue
        if walk["refined"]["residual_after"] >= FEASIBLE:  # not confirmed at the finer step: nothing to track
            tracked.append({"robot": label, "plan": plan, "confirmed": False})
            continue
        folder = os.path.join(out, "track", label)
        r = track(file, plan, out=folder, samples=samples, progress=progress)
        tracked.append({**r, "robot": label, "confirmed": True})  # the label names the tail too
    report = {
        "slope": slope,
        "tails": [list(t) for t in tails],
        "climb": {"params_file": file, **row},
        "bound": bounds,
        "tracked": tracked,
    }
    jb.write_json(os.path.join(out, "steep.json"), report)
    return report


def table(report: dict) -> str:
    """The report as Markdown: per robot the law-free slope, the one the finer step confirms and the tracked replays."""
    bounds = report["bound"]
    walks = {"two-link": bounds}
    walks.update({f"tail-{t['tail']['mass']:g}x{t['tail']['length']:g}": t for t in bounds.get("tails", [])})
    lines = [
        f"climb at {report['slope']:g} rad: {report['climb']['strides']} strides ({report['climb']['params_file']})",
        "",
        "| robot | law-free steepest (rad) | confirmed at the finer step (rad) | tracked: strides at each dt |",
        "|---|---|---|---|",
    ]
    for entry in report["tracked"]:
        walk = walks.get(entry["robot"], {})
        refined = walk.get("refined") or {}
        confirmed = f"{refined['slope']:g}" if refined.get("residual_after", 1.0) < FEASIBLE else "none"
        replays = ", ".join(str(r["strides"]) for r in entry.get("replays", []) if r["law"] == "plan-tracking") or "-"
        lines.append(f"| {entry['robot']} | {walk.get('steepest')} | {confirmed} | {replays} |")
    return "\n".join(lines)
