"""Parameter files: one JSON document with everything a rollout needs (format: docs/params.md).

:func:`save_params` writes a :class:`~jaxbrach.Scenario` atomically; :func:`load_params` reads
one back. A file is checked in two passes before anything is traced: its structure (unknown or
missing fields, wrong types, a newer schema version), then its values with the simulator's own
validators; either way the :class:`InputError` names the file and the field. JSON has no
infinity, so ``null`` stands for "no limit" (``u_max``, ``sim.max_swings``), for a member that
runs both ways (``world.start``) and for "none" (``feedback``, ``provenance``,
``sim.max_strides``: the stride target).
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import subprocess

import numpy as np

from ..control.controllers import CONTROLLER_TYPES
from ..control.tail_laws import TAIL_LAWS
from ..core.errors import InputError
from ..core.registry import kind_of
from ..physics.robot import Robot, paper_robot
from ..physics.world import WORLDS
from ..sim.config import SimConfig
from .atomic import atomic_output
from .params_schema import (
    _DOCUMENT,
    _RUN_TIME,
    FRICTION,
    LINK,
    ROTOR,
    ROTOR_VERSION,
    SCHEDULE,
    SCHEMA,
    SETTLE_VERSION,
    SIM,
    TAIL_FRICTION,
    TAIL_VERSION,
    _bad_constant,
    _check_version,
    _free,
    _infinite_default,
    _refuse_non_finite,
    added_field,
    added_version,
    package_version,
)
from .scenarios import Scenario

# ----------------------------------------------------------------------------- writing


def _decimal(x) -> np.ndarray:
    """``x`` in float64; float32 values as the shortest decimals that read back as the same float32
    (a file says 3.1, not 3.0999999046325684)."""
    a = np.asarray(x)
    if a.dtype == np.float32:
        return np.array([float(str(v)) for v in a.ravel()]).reshape(a.shape)
    return a.astype(float)


def _list(x) -> list:
    return _decimal(x).tolist()


def _scalar(where: str, x) -> float:
    if np.ndim(x) != 0:
        raise InputError(f"{where} has shape {np.shape(x)}; a parameter file holds one rollout (scalars)")
    return float(_decimal(x))


def _or_null(value: float, null: float) -> float | None:
    return None if value == null else value


def _robot(robot: Robot) -> dict:
    out = {
        "links": [
            {f: _scalar(f"robot.links[{k}].{f}", getattr(link, f)) for f in LINK} for k, link in enumerate(robot.links)
        ],
        **{f: _scalar(f"robot.{f}", getattr(robot, f)) for f in FRICTION},
    }
    if robot.tail is not None:  # a two-link robot's file stays a version-1 file
        out["tail"] = {f: _scalar(f"robot.tail.{f}", getattr(robot.tail, f)) for f in LINK}
        out.update({f: _scalar(f"robot.{f}", getattr(robot, f)) for f in TAIL_FRICTION})
    if robot.rotor is not None:
        out["rotor"] = {f: _scalar(f"robot.rotor.{f}", getattr(robot.rotor, f)) for f in ROTOR}
    return out


def _kinded(table: dict, obj, where: str) -> dict:
    """A registered controller, tail law or world as ``{"kind": ..., field: value, ...}``: each
    dataclass field a number, or nested lists for its ``array_fields``; a field at an infinite
    default is ``null``; a field added later (``ADDED_FIELDS``) at its default is left out."""
    depth = getattr(type(obj), "array_fields", {})
    out = {"kind": kind_of(table, obj, where)}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if added_field(where, out["kind"], f.name) and _scalar(f"{where}.{f.name}", value) == f.default:
            continue
        if depth.get(f.name):
            out[f.name] = _list(value)
        else:
            out[f.name] = _scalar(f"{where}.{f.name}", value)
            if _infinite_default(f):
                out[f.name] = _or_null(out[f.name], f.default)
    return out


def _sim(config: SimConfig) -> dict:
    default = SimConfig()
    for field in _RUN_TIME:
        if getattr(config, field) != getattr(default, field):
            raise InputError(
                f"config.{field}={getattr(config, field)!r} is a run-time setting a parameter file "
                f"does not keep; save the scenario with the default ({getattr(default, field)!r})"
            )
    return {f: getattr(config, f) for f in SIM}


def _oldest_version(sc: Scenario) -> int:
    """The oldest file version that holds ``sc``, so older readers keep reading what they can."""
    if sc.config.impact == "settle":
        return SETTLE_VERSION
    if sc.robot.rotor is not None:
        return ROTOR_VERSION
    return TAIL_VERSION if sc.robot.tail is not None else 1


def document(sc: Scenario) -> dict:
    """The JSON-ready parameter document of ``sc`` (see docs/params.md; not validated here)."""
    ctrl = sc.controller
    tailed = sc.robot.tail is not None
    doc = {
        "schema": SCHEMA,
        "version": _oldest_version(sc),
        "name": sc.name,
        "summary": sc.summary,
        "seed_result": sc.seed_result,
        "notes": sc.notes,
        "controller": _kinded(CONTROLLER_TYPES, ctrl, "controller"),
        "oscillator": {k: _list(getattr(sc.oscillator, k)) for k in SCHEDULE},
        "feedback": None
        if sc.feedback is None
        else {"gain": _list(sc.feedback.gain), "reference": _list(sc.feedback.reference)},
        "world": _kinded(WORLDS, sc.world, "world"),
        "u_max": _or_null(_scalar("u_max", sc.u_max), math.inf),
        "sim": _sim(sc.config),
        "q0": _list(sc.q0),
        "provenance": sc.provenance,
    }
    robot = _robot(sc.robot)
    if robot != _robot(paper_robot()):  # absent: the paper's robot
        doc["robot"] = robot
    if tailed:
        law = sc.tail_controller
        doc["tail_controller"] = None if law is None else _kinded(TAIL_LAWS, law, "tail_controller")
        doc["tail_u_max"] = _or_null(_scalar("tail_u_max", sc.tail_u_max), math.inf)
    doc["version"] = max(doc["version"], added_version(doc))
    return doc


def canonical(sc: Scenario) -> str:
    """``sc`` as one canonical JSON string without its provenance: equal for equal rollouts' inputs."""
    return json.dumps(dict(document(sc), provenance=None), sort_keys=True, allow_nan=False)


def source_commit() -> str | None:
    """The git commit of the source tree jaxbrach runs from (``None`` outside a git checkout);
    ``+dirty`` is appended when the tree has uncommitted changes."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    try:
        head = subprocess.run(["git", "-C", root, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return None
        status = subprocess.run(
            ["git", "-C", root, "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+dirty" if status.stdout.strip() else "")


def provenance_now(command: str, **extra) -> dict:
    """A provenance record: ``command``, ``package_version``, ``commit`` (of the source tree, where
    known), ``created`` (UTC, ISO 8601), ``extra``."""
    created = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    return {
        "command": command,
        "package_version": package_version(),
        "commit": source_commit(),
        "created": created,
        **extra,
    }


def _dumps(value, indent: str = "") -> str:
    """JSON with one object field per line and every list on one line (schedules, gains)."""
    if isinstance(value, dict) and value:
        inner = indent + "  "
        items = [f"{inner}{json.dumps(key)}: {_dumps(v, inner)}" for key, v in value.items()]
        return "{\n" + ",\n".join(items) + "\n" + indent + "}"
    return json.dumps(value, allow_nan=False)


def save_params(path, scenario: Scenario, provenance: dict | None = None) -> None:
    """Write ``scenario`` as a parameter file at ``path`` (JSON, atomically: temporary file, rename).

    ``provenance`` (a JSON-ready dict) replaces the scenario's own; ``None`` keeps the scenario's.
    Every value is validated first; :class:`InputError` names the bad one and nothing is written.
    """
    if provenance is not None:
        scenario = scenario.replace(provenance=provenance)
    doc = document(scenario.validate())
    try:
        text = _dumps(doc)
    except (TypeError, ValueError) as err:
        raise InputError(f"provenance must hold JSON values only (no NaN or infinity): {err}") from None
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise InputError(f"{path}: folder {folder!r} does not exist")
    with atomic_output(os.fspath(path)) as tmp, open(tmp, "w") as fh:
        fh.write(text + "\n")


# ----------------------------------------------------------------------------- reading


def scenario_of(doc) -> Scenario:
    """The validated :class:`Scenario` of a parsed parameter document (no file name in errors)."""
    _check_version(_free(doc, "(top level)"))
    fields = _DOCUMENT(doc, "")
    try:
        fields["sim"].validate()
    except InputError as err:
        raise InputError(f"sim: {err}") from None
    sc = Scenario(
        name=fields["name"],
        summary=fields.get("summary", ""),
        seed_result=fields.get("seed_result", ""),
        notes=fields.get("notes", ""),
        controller=fields["controller"],
        oscillator=fields["oscillator"],
        config=fields["sim"],
        q0=fields["q0"],
        world=fields["world"],
        u_max=fields["u_max"],
        robot=fields["robot"] if "robot" in fields else paper_robot(),
        feedback=fields.get("feedback"),
        provenance=fields.get("provenance"),
        tail_controller=fields.get("tail_controller"),
        tail_u_max=fields.get("tail_u_max", math.inf),
    )
    return sc.validate()


def load_params(path) -> Scenario:
    """The :class:`~jaxbrach.Scenario` in the parameter file at ``path`` (see docs/params.md).

    Schedules, feedback and rungs are JAX arrays, the rest Python floats; nothing is traced or
    compiled (the validators evaluate a few scalar expressions eagerly). Raises
    :class:`InputError` ``"<path>: <field>: <what is wrong>"`` for a missing or unreadable file,
    invalid JSON, an unknown, missing or mistyped field, a newer version or a value out of range.
    """
    try:
        with open(path) as fh:
            doc = json.load(fh, parse_constant=_bad_constant)
    except OSError as err:
        raise InputError(f"{path}: cannot read: {err.strerror}") from None
    except json.JSONDecodeError as err:
        raise InputError(f"{path}: not valid JSON: {err.msg} (line {err.lineno}, column {err.colno})") from None
    except InputError as err:
        raise InputError(f"{path}: {err}") from None
    try:
        _refuse_non_finite(doc)
        return scenario_of(doc)
    except InputError as err:
        raise InputError(f"{path}: {err}") from None
