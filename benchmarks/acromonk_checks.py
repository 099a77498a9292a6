"""Checks of AcroMonk's identification behind docs/acromonk.md ("What limits it", "Torque-response lag").

    python benchmarks/acromonk_checks.py torque-lag          # measured against commanded torque, per log
    python benchmarks/acromonk_checks.py lag-replay DIR      # a lag on the replayed torque, identified robot of DIR
    python benchmarks/acromonk_checks.py fit VARIANT         # the fit with one change (VARIANTS), held-out errors
    python benchmarks/acromonk_checks.py oracle              # the model fitted to the held-out logs themselves
    python benchmarks/acromonk_checks.py rest-offsets DIR    # the single manoeuvres' shoulder reading at rest

DIR is ``jaxbrach identify --out DIR``'s folder (its report.json holds the identified parameters).
Runs in float64 on the CPU; a fit takes 1-3 minutes on 2 shared cores.
"""

import argparse
import json

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxbrach.acromonk import identify as idf  # noqa: E402
from jaxbrach.acromonk import replay as rp  # noqa: E402
from jaxbrach.acromonk.logs import LOG_NAMES, acromonk_log  # noqa: E402

VARIANTS = {
    "rotor-range": "the rotor's inertia on a scale of 1e-3 kg m^2 (the fit's is 1e-5, which its prior holds near 0)",
    "urdf-inertia": "as rotor-range, with both links' inertias held at the URDF's",
}


def torque_lag():
    """Per log's first stride: the measured torque against the command of the same and of the previous
    row, and a first-order lag ``dm/dt = (c - m) / T`` fitted by least squares (one step ahead)."""
    for name in LOG_NAMES:
        log = acromonk_log(name)
        seg = log.segments[0]
        rows = slice(seg.start, seg.stop)
        t, m, c = log.time[rows], log.torque[rows], log.desired_torque[rows]
        ok = np.isfinite(c)
        t, m, c = t[ok], m[ok], c[ok]
        if len(t) < 50 or not np.any(c):
            print(f"{name:12s} no commanded torque logged (the motor's own position loop, or no command column)")
            continue
        dt = np.diff(t)
        x, y = dt * (c[:-1] - m[:-1]), np.diff(m)
        rate = float(np.dot(x, y) / np.dot(x, x))  # 1 / T
        lag_rms = np.sqrt(np.mean((m[:-1] + rate * x - m[1:]) ** 2))
        print(
            f"{name:12s} dt {np.median(dt) * 1e3:5.1f} ms  rms(measured - command) same row {np.sqrt(np.mean((c - m) ** 2)):.3f}, "
            f"previous row {np.sqrt(np.mean((c[:-1] - m[1:]) ** 2)):.3f} N m; lag T {1e3 / rate:6.1f} ms, "
            f"its one-step rms {lag_rms:.3f} N m; rms command {np.sqrt(np.mean(c**2)):.3f} N m"
        )


def _z_of(parameters):
    """The fit's unconstrained vector of a report's ``parameters``."""
    base, z = idf.urdf_values(), []
    for name, (kind, scale) in idf.PARAMETERS.items():
        v = parameters[name]
        if kind == "log":
            z.append(np.log(v / base[name]))
        elif kind == "soft":
            z.append(np.log(np.expm1(v / scale)) - idf.SOFT_START)
        else:
            z.append((v - base[name]) / scale)
    return jnp.asarray(z)


def _lagged(w, lag):
    """Windows whose torque is the logged one through a first-order lag of ``lag`` s (discrete, exact
    for a held input), started at each window's first torque."""
    if lag == 0:
        return w

    def step(state, interval):
        dt, tau = interval
        state = state + (1.0 - jnp.exp(-dt / lag)) * (tau - state)
        return state, state

    _, tau = jax.lax.scan(step, w.tau[:, 0], (w.dt.T, w.tau.T))
    return w._replace(tau=tau.T)


def lag_replay(folder):
    """Median window RMS at 0.5 s of the identified robot with the replayed torque lagged by T."""
    with open(f"{folder}/report.json") as fh:
        p = idf.physical(_z_of(json.load(fh)["parameters"]))
    predict = jax.jit(rp.predict)
    for label, split in (("train", idf.TRAIN), ("held_out", idf.HELD_OUT)):
        w = rp.make_windows(idf.pieces(split), 0.5, idf.REPORT_EVERY)
        for lag in (0.0, 0.002, 0.005, 0.01, 0.02, 0.04):
            wl = _lagged(w, lag)
            rms = np.asarray(rp.window_rms(predict(p.robot, wl, p.offsets), wl))
            print(
                f"{label:8s} T {lag * 1e3:4.0f} ms  median elbow {np.median(rms[:, 1]):.4f}  shoulder {np.median(rms[:, 0]):.4f} rad"
            )


def fit_variant(variant):
    import optimistix as optx

    idf.PARAMETERS["rotor_inertia"] = ("soft", 1e-3)
    names = list(idf.PARAMETERS)
    held = [names.index("inertia0"), names.index("inertia1")] if variant == "urdf-inertia" else []

    def residuals(z, w):
        z = z.at[jnp.asarray(held, dtype=int)].set(0.0) if held else z
        p = idf.physical(z)
        e = rp.errors(rp.predict(p.robot, w, p.offsets), w)
        per_window = e / jnp.sqrt(jnp.sum(w.mask, axis=1) * w.q0.shape[0])[:, None, None]
        return jnp.concatenate([per_window.ravel(), idf.PRIOR * z / np.sqrt(len(z))])

    w = idf.fit_windows()
    solver = optx.LevenbergMarquardt(rtol=1e-6, atol=1e-8)
    sol = optx.least_squares(lambda z, _: residuals(z, w), solver, jnp.zeros(len(names)), max_steps=40, throw=False)
    z = sol.value.at[jnp.asarray(held, dtype=int)].set(0.0) if held else sol.value
    loss = 0.5 * float(jnp.sum(residuals(z, w) ** 2))
    p = idf.physical(z)
    print(f"{variant}: {int(sol.stats['num_steps'])} steps, loss {loss:.5f}")
    print(json.dumps({k: float(f"{float(v):.4g}") for k, v in idf.values(p).items()}))
    print("determined:", json.dumps({k: float(f"{float(v):.4g}") for k, v in idf.determined(p).items()}))
    for log, d in idf.horizon_errors(p.robot, p.offsets, idf.HELD_OUT).items():
        print(
            f"{log:12s} " + "  ".join(f"{h} s {d[h]['elbow_rms']:.3f}/{d[h]['shoulder_rms']:.3f}" for h in idf.HORIZONS)
        )


SINGLE = ("ZF_pd_1x", "ZB_tvlqr_1x", "ZB_pd_1x", "ZF_tvlqr_1x")  # the logs that start hanging at rest, elbow at 0


def rest_offsets(folder):
    """Each single manoeuvre's first row (the robot hanging at rest from hook 1, elbow at 0), and
    the identified robot's errors at 0.5 s on the held-out ones with the shoulder offset taken
    from that row instead of the fitted one (the model's rest pose there is theta1 = 0)."""
    with open(f"{folder}/report.json") as fh:
        p = idf.physical(_z_of(json.load(fh)["parameters"]))
    fitted = np.asarray(p.offsets)
    for name in SINGLE:
        log = acromonk_log(name)
        rest = float(log.shoulder[0])
        print(
            f"{name:12s} first row: shoulder {rest:+.4f} rad, elbow {log.elbow[0]:+.4f} rad, "
            f"rates {log.shoulder_rate[0]:+.3f}, {log.elbow_rate[0]:+.3f} rad/s"
        )
        if name not in idf.HELD_OUT:
            continue
        for label, offsets in (("fitted offsets", fitted), ("shoulder offset at rest", np.array([rest, fitted[1]]))):
            d = idf.horizon_errors(p.robot, offsets, {name: idf.HELD_OUT[name]})[name]["0.5"]
            print(
                f"    {label:24s} {offsets[0]:+.4f}: 0.5 s elbow / shoulder {d['elbow_rms']:.3f} / {d['shoulder_rms']:.3f}"
            )


def oracle():
    """The model fitted to the logs it is then scored on: every training and held-out stride at once
    (with the fit's prior, then without), and each held-out log alone without the prior. The
    held-out errors at 0.5 s say what one parameter vector of this model can reach on these logs
    at best, and the per-log vectors how far the logs disagree."""
    everything = {
        log: tuple(sorted({*idf.TRAIN.get(log, ()), *idf.HELD_OUT.get(log, ())}))
        for log in {**idf.TRAIN, **idf.HELD_OUT}
    }
    runs = [
        ("all strides, the fit's prior", everything, idf.PRIOR, 100),
        ("all strides, no prior", everything, 0.0, 200),
    ]
    runs += [(f"{log} alone, no prior", {log: strides}, 0.0, 200) for log, strides in idf.HELD_OUT.items()]
    shown = ("mass0", "mass1", "inertia0", "inertia1", "elbow_coulomb", "shoulder_offset", "elbow_offset")
    for label, split, prior, steps in runs:
        f = idf.fit(train=split, max_steps=steps, prior=prior)
        values = idf.values(f.physical)
        print(
            f"{label}: {f.steps} steps, loss {f.loss_end:.5f}, {f.seconds:.0f} s; "
            + ", ".join(f"{k} {float(values[k]):.4g}" for k in shown)
        )
        scored = idf.HELD_OUT if len(split) > 1 else split
        for log, d in idf.horizon_errors(f.physical.robot, f.physical.offsets, scored).items():
            print(f"    {log:12s} 0.5 s elbow / shoulder {d['0.5']['elbow_rms']:.3f} / {d['0.5']['shoulder_rms']:.3f}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="check", required=True)
    sub.add_parser("torque-lag")
    sub.add_parser("lag-replay").add_argument("folder")
    sub.add_parser("fit").add_argument("variant", choices=sorted(VARIANTS))
    sub.add_parser("oracle")
    sub.add_parser("rest-offsets").add_argument("folder")
    args = parser.parse_args()
    if args.check == "torque-lag":
        torque_lag()
    elif args.check == "lag-replay":
        lag_replay(args.folder)
    elif args.check == "oracle":
        oracle()
    elif args.check == "rest-offsets":
        rest_offsets(args.folder)
    else:
        fit_variant(args.variant)
