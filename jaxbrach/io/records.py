"""JSON-ready records of rollouts (what ``jaxbrach run --json`` prints and ``make demo`` writes)."""

from __future__ import annotations

import jax
import numpy as np

from ..sim.config import FAILURES, elbow_peak


def torque_fields(s) -> dict:
    """``max_abs_torque`` (N m, the elbow's) and, with a tail, ``max_abs_tail_torque`` of a numpy summary."""
    peaks = np.asarray(s.max_abs_torque)
    return {
        "max_abs_torque": float(elbow_peak(peaks)),
        **({"max_abs_tail_torque": float(peaks[1])} if peaks.ndim else {}),
    }


def summary_record(name: str, summary) -> dict:
    """The JSON-ready record of one rollout's :class:`Summary` (s, m, N m; ``None`` for none)."""
    s = jax.tree.map(np.asarray, summary)
    k = int(s.strides)
    failure = FAILURES[int(s.failure)]
    times = [float(t) for t in s.grasp_times[:k]]
    return {
        "scenario": name,
        "strides": k,
        "grasp_times": times,
        "grasp_points": [[float(x), float(y)] for x, y in s.grasp_points[:k]],
        "stride_lengths": [float(v) for v in s.stride_lengths[:k]],
        "swings": [int(v) for v in s.swings[:k]],
        "first_grasp_time": times[0] if times else None,
        **torque_fields(s),
        "success": bool(s.success),
        "failure": None if failure == "none" else failure,
        "end_time": float(s.end_time),
        "climb": float(s.climb),
    }
