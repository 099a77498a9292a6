"""AcroMonk's hardware logs: read, checked line by line, and cut into strides.

The nine CSV files of ``results/real_system/csvs/`` of the AcroMonk repository
(``dfki-ric-underactuated-lab/acromonk``, BSD-3, commit ea0b53d; the licence is shipped beside them
in ``jaxbrach/data/acromonk/``) are package data. They come in two layouts, both read here: the
state machine's (``meas_time, shoulder_meas_pos, ...``, the 5x files with a
``state_machine_flag``) and the single-manoeuvre script's (``shoulder_des_pos, ..., meas_time,
k0``). Angles are the hardware's: the shoulder from the IMU (rad, from the downward vertical,
counter-clockwise), the elbow from the motor (rad), and ``elbow_meas_tau`` the motor's torque
estimate (N m).

Strides: in a 5x file the rows with ``state_machine_flag == 1`` (the swing), in the other
state-machine files the rows whose desired elbow angle is logged (not NaN), and in the
single-manoeuvre files every row. Stride ``k`` (1, 2, ...) of a multi-stride log holds the bar
with hook 1 (the motor's link, physical link 0) when ``k`` is odd and with hook 2 when it is
even; in the even strides the elbow angle and torque change sign in the model's frame
(:meth:`Segment.model_frame`). A file that does not parse is refused with the file and the line.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math

import numpy as np

from ..core.errors import InputError

LOG_NAMES = (
    "BF_tvlqr_1x",
    "BF_tvlqr_5x",
    "BF_pd_5x",
    "BF_rl_5x",
    "ZF_pd_1x",
    "ZB_pd_1x",
    "ZF_tvlqr_1x",
    "ZB_tvlqr_1x",
    "FB_pd_1x_",
)
MEASURED = ("meas_time", "shoulder_meas_pos", "shoulder_meas_vel", "elbow_meas_pos", "elbow_meas_vel", "elbow_meas_tau")
# by layout: the desired elbow angle (NaN where the controller is not running) and the
# controller's torque (the state machine's command; the single-manoeuvre script's planned torque)
DESIRED = {"elbow_des_pos_store": "elbow_cmd_tau", "elbow_des_pos": "elbow_des_tau"}
FLAG = "state_machine_flag"
SWING_FLAG = 1


@dataclasses.dataclass(frozen=True)
class Segment:
    """One stride of a log: rows ``start:stop``; ``support`` the physical link holding the bar
    (0: hook 1, the motor's link; 1: hook 2)."""

    stride: int
    start: int
    stop: int
    support: int

    @property
    def sign(self) -> float:
        """+1 while hook 1 holds, -1 while hook 2 does: the elbow angle's and torque's sign in the model's frame."""
        return 1.0 if self.support == 0 else -1.0


@dataclasses.dataclass(frozen=True)
class Log:
    """One hardware log (numpy arrays of shape (N,), SI units, the hardware's angles).

    ``torque`` is the motor's measured torque, ``desired_torque`` the controller's (the state
    machine's command, or the single-manoeuvre script's planned torque); ``segments`` the strides in order.
    """

    name: str
    time: np.ndarray
    shoulder: np.ndarray
    shoulder_rate: np.ndarray
    elbow: np.ndarray
    elbow_rate: np.ndarray
    torque: np.ndarray
    desired_torque: np.ndarray
    segments: tuple[Segment, ...]

    def stride(self, k: int) -> Segment:
        """Stride ``k`` (1-based)."""
        for seg in self.segments:
            if seg.stride == k:
                return seg
        raise InputError(f"{self.name}: stride {k} does not exist (strides 1..{len(self.segments)})")

    def model_frame(self, seg: Segment):
        """``(t, q, dq, tau)`` of stride ``seg`` in the model's frame: ``q = (theta1, theta2)`` of
        the holding link's chain (elbow angle and torque times ``seg.sign``), ``t`` from the stride's start."""
        rows = slice(seg.start, seg.stop)
        t = self.time[rows] - self.time[seg.start]
        q = np.stack([self.shoulder[rows], seg.sign * self.elbow[rows]], axis=-1)
        dq = np.stack([self.shoulder_rate[rows], seg.sign * self.elbow_rate[rows]], axis=-1)
        return t, q, dq, seg.sign * self.torque[rows]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` of each run of True in ``mask``."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def parse_log(text: str, name: str) -> Log:
    """The :class:`Log` in CSV ``text``; ``name`` names it in messages (``NAME:LINE: what``).

    Refused: a missing column, a row with another number of fields than the header (a truncated
    file), a field that is not a number, a non-finite measured value, time running backwards, or
    a log without a stride. Nothing is dropped: every row of a stride is kept.
    """
    lines = text.splitlines()
    if not lines:
        raise InputError(f"{name}:1: empty file (expected a CSV header)")
    header = [h.strip() for h in lines[0].split(",")]
    desired = next((d for d in DESIRED if d in header), None)
    missing = [c for c in MEASURED if c not in header] + ([] if desired else ["elbow_des_pos_store or elbow_des_pos"])
    missing += [DESIRED[desired]] if desired and DESIRED[desired] not in header else []
    if missing:
        raise InputError(f"{name}:1: missing column(s) {', '.join(missing)}")
    rows = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            if number == len(lines):
                continue  # a trailing newline
            raise InputError(f"{name}:{number}: empty line inside the data")
        fields = line.split(",")
        if len(fields) != len(header):
            raise InputError(f"{name}:{number}: {len(fields)} fields, the header has {len(header)} (truncated row?)")
        try:
            rows.append([float(f) for f in fields])
        except ValueError:
            bad = next(f for f in fields if not _is_number(f))
            raise InputError(f"{name}:{number}: {bad.strip()!r} is not a number") from None
    if not rows:
        raise InputError(f"{name}:2: no data rows")
    table = np.asarray(rows)
    column = {c: table[:, header.index(c)] for c in header}
    for c in MEASURED:
        bad = ~np.isfinite(column[c])
        if bad.any():
            raise InputError(
                f"{name}:{int(np.argmax(bad)) + 2}: {c} is {column[c][bad][0]} (measured values must be finite)"
            )
    back = np.diff(column["meas_time"]) < 0
    if back.any():
        line = int(np.argmax(back)) + 3
        raise InputError(
            f"{name}:{line}: meas_time runs backwards ({column['meas_time'][line - 3]:.6g} s, then {column['meas_time'][line - 2]:.6g} s)"
        )
    if FLAG in column:
        swing = column[FLAG] == SWING_FLAG
    elif desired == "elbow_des_pos_store":
        swing = ~np.isnan(column[desired])
    else:
        swing = np.ones(len(table), bool)
    runs = _runs(swing)
    if not runs:
        raise InputError(f"{name}: no stride (no row with a {FLAG} of {SWING_FLAG} or a desired elbow angle)")
    segments = tuple(Segment(k + 1, a, b, support=k % 2) for k, (a, b) in enumerate(runs))
    return Log(
        name=name,
        time=column["meas_time"],
        shoulder=column["shoulder_meas_pos"],
        shoulder_rate=column["shoulder_meas_vel"],
        elbow=column["elbow_meas_pos"],
        elbow_rate=column["elbow_meas_vel"],
        torque=column["elbow_meas_tau"],
        desired_torque=column[DESIRED[desired]],
        segments=segments,
    )


def _is_number(field: str) -> bool:
    try:
        float(field)
    except ValueError:
        return False
    return True


def read_log(path) -> Log:
    """The :class:`Log` in the CSV file at ``path`` (refusals name the path and line)."""
    try:
        with open(path) as fh:
            text = fh.read()
    except OSError as err:
        raise InputError(f"{path}: cannot read: {err.strerror}") from None
    return parse_log(text, str(path))


def acromonk_log(name: str) -> Log:
    """The shipped hardware log ``name`` (one of :data:`LOG_NAMES`, e.g. ``"BF_tvlqr_5x"``)."""
    if name not in LOG_NAMES:
        raise InputError(f"AcroMonk log {name!r} is not one of: {', '.join(LOG_NAMES)}")
    resource = importlib.resources.files("jaxbrach") / "data" / "acromonk" / "logs" / f"{name}.csv"
    return parse_log(resource.read_text(), f"{name}.csv")


def acromonk_logs() -> dict[str, Log]:
    """Every shipped hardware log by name."""
    return {name: acromonk_log(name) for name in LOG_NAMES}


def tvlqr_trajectory() -> dict[str, np.ndarray]:
    """AcroMonk's BF TVLQR stride (``data/trajectories/closed_loop/BF_tvlqr.csv``): columns by name
    (``time``, ``shoulder_pos``, ``elbow_pos``, ``shoulder_vel``, ``elbow_vel``, ``elbow_torque``
    (feed-forward), ``K1`` ... ``K4``), sampled every ~1 ms over the stride."""
    resource = importlib.resources.files("jaxbrach") / "data" / "acromonk" / "BF_tvlqr.csv"
    lines = resource.read_text().splitlines()
    header = lines[0].split(",")
    table = np.array([[float(f) for f in line.split(",")] for line in lines[1:] if line.strip()])
    if not np.all(np.isfinite(table)) or not math.isclose(table[0, 0], 0.0):
        raise InputError("BF_tvlqr.csv: expected finite values from time 0")
    return {h: table[:, k] for k, h in enumerate(header)}
