"""Scores of a study: Wilson intervals, order-independent tallies and the JSON result."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ...io.params_file import document
from ...io.scenarios import Scenario
from ...sim.config import FAILURES
from .study import Z95, Study, _field_record, study_controllers


def wilson(successes, n, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (default 95 %); ``(0, 1)`` for ``n = 0``."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # rounding can put a bound a few ulps past p at 0 or n successes: the interval holds p
    return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))


_FIXED = 1_000_000  # sums are kept as integers of 1e-6 units, so they do not depend on order
Q0_BINS = 24


@dataclasses.dataclass
class Tally:
    """Exact running statistics of one (controller, point): integer counts and fixed-point sums.

    Histograms: first-grasp time over [0, duration] s, stride length over [0, 1] m, peak torque
    over [0, 2 u_max] (or [0, 20]) N m, 40 bins each (values beyond go to the last bin); the map
    of starts over theta1 in [phi - pi/2, phi + pi/2], theta2 in [-pi, pi] rad.
    """

    strides_target: int
    duration: float
    torque_top: float
    slope: float
    n: int = 0
    successes: int = 0
    failures: np.ndarray = None
    strides: np.ndarray = None
    grasp_hist: np.ndarray = None
    length_hist: np.ndarray = None
    torque_hist: np.ndarray = None
    q0_tries: np.ndarray = None
    q0_wins: np.ndarray = None
    sums: dict = None
    counts: dict = None
    peak_max: float = 0.0

    BINS = 40

    def __post_init__(self):
        z = np.zeros
        self.failures = z(len(FAILURES), np.int64)
        self.strides = z(self.strides_target + 1, np.int64)
        self.grasp_hist, self.length_hist, self.torque_hist = (z(self.BINS, np.int64) for _ in range(3))
        self.q0_tries, self.q0_wins = z((Q0_BINS, Q0_BINS), np.int64), z((Q0_BINS, Q0_BINS), np.int64)
        self.sums = {"first_grasp": 0, "stride_length": 0, "peak_torque": 0}
        self.counts = {"first_grasp": 0, "stride_length": 0, "peak_torque": 0}

    def edges(self, what: str) -> np.ndarray:
        top = {"first_grasp": self.duration, "stride_length": 1.0, "peak_torque": self.torque_top}[what]
        return np.linspace(0.0, top, self.BINS + 1)

    def q0_edges(self):
        return (
            np.linspace(self.slope - np.pi / 2, self.slope + np.pi / 2, Q0_BINS + 1),
            np.linspace(-np.pi, np.pi, Q0_BINS + 1),
        )

    def _hist(self, what, values):
        values = values[np.isfinite(values)]
        edges = self.edges(what)
        idx = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, self.BINS - 1)
        self.sums[what] += int(np.sum(np.rint(values.astype(np.float64) * _FIXED).astype(np.int64)))
        self.counts[what] += int(values.size)
        return np.bincount(idx, minlength=self.BINS)

    def add(self, r: dict) -> None:
        """Add a batch of records (numpy arrays, leading axis the rollouts)."""
        success = r["success"].astype(bool)
        self.n += int(success.size)
        self.successes += int(success.sum())
        self.failures += np.bincount(r["failure"], minlength=len(FAILURES))
        self.strides += np.bincount(np.minimum(r["strides"], self.strides_target), minlength=self.strides_target + 1)
        self.grasp_hist += self._hist("first_grasp", r["first_grasp"])
        self.length_hist += self._hist("stride_length", r["stride_lengths"].ravel())
        self.torque_hist += self._hist("peak_torque", r["peak_torque"])
        if success.size:
            self.peak_max = max(self.peak_max, float(np.max(r["peak_torque"])))
        e1, e2 = self.q0_edges()
        i = np.clip(np.searchsorted(e1, r["q0"][:, 0], side="right") - 1, 0, Q0_BINS - 1)
        j = np.clip(np.searchsorted(e2, r["q0"][:, 1], side="right") - 1, 0, Q0_BINS - 1)
        np.add.at(self.q0_tries, (i, j), 1)
        np.add.at(self.q0_wins, (i, j), success.astype(np.int64))

    def mean(self, what):
        c = self.counts[what]
        return self.sums[what] / _FIXED / c if c else None

    def stats(self, *, q0_map: bool = False) -> dict:
        low, high = wilson(self.successes, self.n)
        out = {
            "n": self.n,
            "successes": self.successes,
            "rate": self.successes / self.n if self.n else None,
            "ci_low": low,
            "ci_high": high,
            "failures": {name: int(c) for name, c in zip(FAILURES, self.failures) if name != "none"},
            "strides_made": [int(c) for c in self.strides],
            "first_grasp_s": self._dist("first_grasp", self.grasp_hist),
            "stride_length_m": self._dist("stride_length", self.length_hist),
            "peak_torque_Nm": dict(self._dist("peak_torque", self.torque_hist), max=self.peak_max),
        }
        if q0_map:
            e1, e2 = self.q0_edges()
            out["q0_map"] = {
                "theta1_edges": e1.tolist(),
                "theta2_edges": e2.tolist(),
                "tries": self.q0_tries.tolist(),
                "successes": self.q0_wins.tolist(),
            }
        return out

    def _dist(self, what, hist):
        return {
            "count": self.counts[what],
            "mean": self.mean(what),
            "edges": self.edges(what).tolist(),
            "hist": [int(c) for c in hist],
        }


@dataclasses.dataclass
class StudyResult:
    """Statistics per controller and point, and how the run went (``run``: varies between runs).

    ``results()["paired"][point]`` counts the draws by the set of controllers that succeeded on
    them (``"fl,smc"``: FL and SMC succeeded, TD failed; ``"none"``: all failed). ``study`` is
    the study that ran: a nominal one asked for with ``n`` rollouts ran with ``n = 1``, and
    ``n_requested`` holds the ``n`` asked for (JSON: ``study.n_requested``); else ``None``.
    """

    study: Study
    tallies: dict  # kind -> list[Tally], one per point
    paired: list  # per point: {"fl,smc": count, ...}, which controllers succeeded on each draw
    run: dict
    n_requested: int | None = None

    def results(self) -> dict:
        q0_map = "q0" in self.study.active
        out = {
            kind: {
                label: dict(axis=axis, size=size, **t.stats(q0_map=q0_map))
                for (label, axis, size), t in zip(self.study.points, tallies)
            }
            for kind, tallies in self.tallies.items()
        }
        out["paired"] = {label: dict(sorted(c.items())) for (label, _, _), c in zip(self.study.points, self.paired)}
        return out

    def to_json(self) -> dict:
        """The JSON document; ``study.params`` is the scenario's parameter document when it was given as an object."""
        s = self.study
        ctrls = study_controllers(s.scenario)
        study = {
            "scenario": s.base.name,
            "n": s.n,
            "seed": s.seed,
            "design": s.design,
            "axes": {a: list(sizes) for a, sizes in s.axes},
            "controllers": list(s.controllers),
            **({"counts": list(s.counts)} if s.counts is not None else {}),
            "duration_s": s.config.duration,
            "dt_s": s.config.dt,
            "target_strides": s.config.target_strides,
            "controller_params": {
                k: {
                    "type": type(ctrls[k][0]).__name__,
                    **{f.name: _field_record(getattr(ctrls[k][0], f.name)) for f in dataclasses.fields(ctrls[k][0])},
                    "alpha0": np.asarray(ctrls[k][1].alpha0).tolist(),
                    "nu0": np.asarray(ctrls[k][1].nu0).tolist(),
                    "omega": np.asarray(ctrls[k][1].omega).tolist(),
                }
                for k in s.controllers
            },
        }
        if self.n_requested is not None:
            study["n_requested"] = self.n_requested
        if isinstance(s.scenario, Scenario):
            study["params"] = document(s.scenario)
        return {"study": study, "results": self.results(), "run": self.run}
