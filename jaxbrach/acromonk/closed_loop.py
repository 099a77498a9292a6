"""AcroMonk's TVLQR stride in closed loop: the simulator flies the repository's trajectory and gains
(:func:`~jaxbrach.acromonk.robot.tvlqr_plan`) from each hardware ``BF_tvlqr`` stride's logged
release state, on a given robot, and the result is set against the log: stride time, release and
grasp states, and the angles over the swing (a figure).

The hardware's swing ends where its log's swing rows end (the state machine's grasp); the
simulated one where the free hook enters the ladder's capture radius of the next bar. Only the odd
strides (hook 1 holding) are flown: in the even ones the hardware's feedback acts on the other
hook's angles (docs/acromonk.md). Angles are reported as the hardware reads them: the simulated
ones plus the robot's sensor offsets.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..sim.rollout import rollout, validate
from .logs import acromonk_log
from .robot import URDF_OFFSETS, acromonk_scenario

STRIDES = {"BF_tvlqr_1x": (1,), "BF_tvlqr_5x": (1, 3, 5)}  # the hardware's BF TVLQR strides with hook 1 holding
HORIZON = 2.5  # s, the simulated stride's limit (the plan lasts 1.94 s)


def hardware_strides():
    """Per hardware stride ``(label, t, q, dq)``: time from the swing's start (s) and the hardware's
    angles and rates (rad, rad/s; hook 1 holds, so the elbow's sign is the model's)."""
    out = []
    for name, strides in STRIDES.items():
        log = acromonk_log(name)
        for k in strides:
            t, q, dq, _ = log.model_frame(log.stride(k))
            out.append((f"{name} stride {k}", t, q, dq))
    return out


def fly(robot, offsets=URDF_OFFSETS, dt: float = 1e-3):
    """The TVLQR stride on ``robot`` (sensor ``offsets``: shoulder, elbow, rad) from every hardware
    stride's logged release state: a list of dicts with the hardware's and the simulation's stride
    time (s), release and grasp state ``(theta1, theta2, dtheta1, dtheta2)`` (model frame), the
    simulation's trace, whether it grasped and the RMS (rad; shoulder, elbow) of the simulated
    angles against the logged ones over the swing (at the log's time stamps, up to the earlier end)."""
    sc = acromonk_scenario(robot, offsets=offsets)
    config = dataclasses.replace(sc.config, dt=dt, duration=HORIZON, output="trace", decimate=1)
    params = sc.params()
    shift = np.asarray(offsets, dtype=float)
    out = []
    for label, t, q_hw, dq in hardware_strides():
        q = q_hw - shift  # model = hardware - offset
        validate(config, params, jnp.asarray(q[0]), jnp.asarray(dq[0]))
        summary, trace = _rollout(config, params, jnp.asarray(q[0]), jnp.asarray(dq[0]))
        sim_t = np.asarray(trace.t)
        sim_q, sim_dq = np.asarray(trace.q) + shift, np.asarray(trace.dq)
        grasped = int(summary.strides) >= 1
        end = int(np.argmax(np.asarray(trace.stride) >= 1)) - 1 if grasped else len(sim_t) - 1
        both = t <= sim_t[end]
        at_log = np.stack([np.interp(t[both], sim_t[: end + 1], sim_q[: end + 1, j]) for j in range(2)], axis=-1)
        out.append(
            {
                "stride": label,
                "hardware_time": float(t[-1]),
                "sim_time": float(summary.grasp_times[0]) if grasped else None,
                "grasped": grasped,
                "release": np.concatenate([q_hw[0], dq[0]]).tolist(),
                "hardware_grasp": np.concatenate([q_hw[-1], dq[-1]]).tolist(),
                "sim_grasp": np.concatenate([sim_q[end], sim_dq[end]]).tolist(),
                "peak_torque": float(summary.max_abs_torque),
                "swing_rms": np.sqrt(np.mean((at_log - q_hw[both]) ** 2, axis=0)).tolist(),
                "hardware": (t, q_hw, dq),
                "sim": (sim_t[: end + 1], sim_q[: end + 1], sim_dq[: end + 1]),
            }
        )
    return out


_compiled = {}


def _rollout(config, params, q0, dq0):
    import jax

    if config not in _compiled:
        _compiled[config] = jax.jit(lambda p, q, dq: rollout(config, p, q, dq))
    return _compiled[config](params, q0, dq0)


def numbers(flights: dict) -> dict:
    """``{robot: [per stride: stride, hardware_time, sim_time, grasped, release, hardware_grasp,
    sim_grasp, peak_torque, swing_rms]}``, JSON-ready (the traces left out)."""
    return {
        label: [{k: v for k, v in row.items() if k not in ("hardware", "sim")} for row in rows]
        for label, rows in flights.items()
    }


def figure(flights: dict, path: str | None = None, caption: str = ""):
    """Shoulder and elbow angles over the swing: every hardware stride (grey) and each robot's
    simulated strides from the same release states; written atomically to ``path`` (PNG)."""
    from ..plot.figures import _figure, _save

    fig = _figure(10.0, 6.0)
    axes = fig.subplots(2, 1, sharex=True)
    colors = ("#1d4f91", "#e3842b", "#2a7f62")
    first = next(iter(flights.values()))
    for k, row in enumerate(first):
        t, q, _ = row["hardware"]
        for j, ax in enumerate(axes):
            ax.plot(t, q[:, j], color="0.55", lw=2.5, alpha=0.6, label="hardware (logged)" if k == 0 else None)
    for c, (label, rows) in enumerate(flights.items()):
        for k, row in enumerate(rows):
            t, q, _ = row["sim"]
            for j, ax in enumerate(axes):
                ax.plot(t, q[:, j], color=colors[c % 3], lw=1.0, label=f"simulated, {label} robot" if k == 0 else None)
                if row["grasped"]:
                    ax.plot(t[-1], q[-1, j], "o", color=colors[c % 3], ms=4)
    axes[0].set_ylabel("shoulder angle (rad)")
    axes[1].set_ylabel("elbow angle (rad)")
    axes[1].set_xlabel("time from release (s); dots: simulated grasps")
    axes[0].legend(loc="best", fontsize=8)
    fig.suptitle(
        "AcroMonk BF TVLQR stride from the logged release states" + (f"\n{caption}" if caption else ""), fontsize=10
    )
    return _save(fig, path)
