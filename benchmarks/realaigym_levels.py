"""RealAIGym's own simulator against jaxbrach, level by level, on the acrobot robustness_v2 card.

Runs a subset of the leaderboard's levels through their code (``double_pendulum``'s
``benchmarker``, the controller module ``con_ilqr_tvlqr.py`` exactly as the leaderboard imports
it) and through ``jaxbrach.studies.realaigym`` on the same levels, and prints both, level by
level, with the wall time of each side on this machine. Their code needs its own environment
(numpy, scipy, sympy, pyyaml, pandas, matplotlib; not jaxbrach's dependencies)::

    git --git-dir=MIRROR archive HEAD src leaderboard/acrobot/robustness_v2 \\
        data/trajectories/design_C.1 | tar -x -C /tmp/dp   # plus model_1.0/model_parameters.yml
    python -m venv /tmp/dpvenv && /tmp/dpvenv/bin/pip install numpy scipy sympy pyyaml pandas matplotlib
    .venv/bin/python benchmarks/realaigym_levels.py --theirs /tmp/dp --python /tmp/dpvenv/bin/python

``--json PATH`` writes the comparison. Noise and pulse levels are random on both sides (their
draws from NumPy's global generator, ours from jaxbrach's keys): compare their success counts
within sampling error, not run by run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

# (criterion, parameter, index into the 21 levels, runs): levels near each criterion's edge
SUBSET = (
    ("model", "Ir", 11, 1),
    ("model", "Ir", 12, 1),
    ("model", "b1", 8, 1),
    ("model", "cf1", 10, 1),
    ("model", "cf1", 11, 1),
    ("model", "I2", 19, 1),
    ("torque_response", None, 20, 1),
    ("delay", None, 3, 1),
    ("delay", None, 4, 1),
    ("velocity_noise", None, 3, 4),
    ("perturbation", None, 0, 4),
)


def _their_side(tree: str, subset) -> dict:
    """Run ``subset`` with their benchmarker (called in their environment)."""
    sys.path.insert(0, os.path.join(tree, "src", "python"))
    os.chdir(os.path.join(tree, "leaderboard", "acrobot", "robustness_v2"))
    sys.path.insert(0, os.getcwd())
    import numpy as np
    from con_ilqr_tvlqr import controller
    from double_pendulum.analysis.benchmark import benchmarker as Benchmarker
    from double_pendulum.analysis.utils import get_par_list
    from sim_parameters import dt, goal, integrator, mpar, t_final, x0

    np.random.seed(0)
    ben = Benchmarker(controller, x0, dt, t_final, goal, [0.35, 0.35, 1.0, 1.0], True, integrator=integrator)
    ben.set_model_parameter(model_pars=mpar)
    n = 21
    sweeps = {
        "Ir": np.linspace(0.0, 1e-4, n),
        "m1r1": get_par_list(mpar.m[0] * mpar.r[0], 0.75, 1.25, n),
        "I1": get_par_list(mpar.I[0], 0.75, 1.25, n),
        "b1": np.linspace(-0.1, 0.1, n),
        "cf1": np.linspace(-0.2, 0.2, n),
        "m2r2": get_par_list(mpar.m[1] * mpar.r[1], 0.75, 1.25, n),
        "m2": get_par_list(mpar.m[1], 0.75, 1.25, n),
        "I2": get_par_list(mpar.I[1], 0.75, 1.25, n),
        "b2": np.linspace(-0.1, 0.1, n),
        "cf2": np.linspace(-0.2, 0.2, n),
    }
    out = []
    t0 = time.perf_counter()
    for criterion, parameter, index, runs in subset:
        if criterion == "model":
            res = ben.check_modelpar_robustness([parameter], {parameter: [sweeps[parameter][index]]})
            wins = int(np.sum(res[parameter]["successes"]))
        elif criterion == "torque_response":
            wins = int(np.sum(ben.check_uresponsiveness_robustness([np.linspace(0.1, 2.0, n)[index]])["successes"]))
        elif criterion == "delay":
            wins = int(np.sum(ben.check_delay_robustness("posvel", [np.linspace(0.0, 0.04, n)[index]])["successes"]))
        elif criterion == "velocity_noise":
            res = ben.check_meas_noise_robustness(runs, "vel", [np.linspace(0.0, 0.5, n)[index]])
            wins = int(np.sum(res["None"]["successes"]))
        else:
            res = ben.check_perturbation_robustness(runs, 3, 1.0, [0.05, 0.1], [0.5, 5.0])
            wins = int(np.sum(res["successes"]))
        out.append(wins)
    return {"successes": out, "wall_s": time.perf_counter() - t0}


def _our_side(subset, seed: int = 0) -> dict:
    from jaxbrach.studies import realaigym as rg

    rows = rg.leaderboard_levels(rg.design_c1())
    chosen = []
    for criterion, parameter, index, runs in subset:
        mine = [r for r in rows if r[0] == criterion and r[1] == parameter]
        r = mine[index]
        chosen.append((r[0], r[1], r[2], runs, r[4], r[5]))
    rg.run_levels("tvlqr", chosen[:1], seed)  # compile and build the controller once, untimed
    t0 = time.perf_counter()
    res = rg.run_levels("tvlqr", chosen, seed)
    return {"successes": [w for _, w in res], "values": [r[2] for r in chosen], "wall_s": time.perf_counter() - t0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--theirs", required=True, help="the exported double_pendulum tree")
    ap.add_argument("--python", required=True, help="the Python of their environment")
    ap.add_argument("--json", help="write the comparison here")
    ap.add_argument("--their-side", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.their_side:
        print(json.dumps(_their_side(args.theirs, SUBSET)))
        return
    cmd = [args.python, os.path.abspath(__file__), "--theirs", args.theirs, "--python", args.python, "--their-side"]
    theirs = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])
    ours = _our_side(SUBSET)
    rows = []
    print("| criterion | parameter | level | runs | theirs | jaxbrach |")
    print("|---|---|---|---|---|---|")
    for (criterion, parameter, _index, runs), value, a, b in zip(
        SUBSET, ours["values"], theirs["successes"], ours["successes"]
    ):
        rows.append(dict(criterion=criterion, parameter=parameter, value=value, runs=runs, theirs=a, ours=b))
        print(f"| {criterion} | {parameter or ''} | {value:.6g} | {runs} | {a} | {b} |")
    runs = sum(r[3] for r in SUBSET)
    print(
        f"\n{runs} rollouts: theirs {theirs['wall_s']:.1f} s, jaxbrach {ours['wall_s']:.2f} s "
        f"(after compiling), ratio {theirs['wall_s'] / ours['wall_s']:.0f}x"
    )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(dict(levels=rows, theirs_wall_s=theirs["wall_s"], ours_wall_s=ours["wall_s"]), fh, indent=1)


if __name__ == "__main__":
    main()
