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
import importlib.metadata
import json
import math
import os
import subprocess

import jax.numpy as jnp
import numpy as np

from ..control.controllers import CONTROLLER_TYPES
from ..control.feedback import StrideFeedback
from ..control.oscillator import Oscillator
from ..control.tail_laws import TAIL_LAWS
from ..core.errors import InputError
from ..core.registry import kind_of
from ..physics.robot import Link, Robot, Rotor, paper_robot
from ..physics.world import WORLDS
from ..sim.config import SimConfig
from .atomic import atomic_output
from .scenarios import Scenario

SCHEMA = "jaxbrach.params"
VERSION = 3  # a reader refuses files of a newer version; fields are only ever added with a new version
TAIL_VERSION = 2  # the tail's fields (robot.tail, tail_controller, tail_u_max) came with version 2
ROTOR_VERSION = 3  # the elbow motor's rotor (robot.rotor) came with version 3
ROTOR = ("inertia", "gear_ratio")
SCHEDULE = ("alpha0", "nu0", "omega")
LINK = ("mass", "inertia", "length", "com")
FRICTION = ("wrist_viscous", "wrist_coulomb", "elbow_viscous", "elbow_coulomb", "coulomb_scale", "gravity")
TAIL_FRICTION = ("tail_viscous", "tail_coulomb")
TAIL_FIELDS = ("tail_controller", "tail_u_max")  # top-level fields of version 2
SIM = ("dt", "duration", "target_strides", "max_strides", "max_swings", "impact", "swap", "event", "smooth_limit")
_RUN_TIME = ("output", "decimate", "checkpoint", "max_delay_steps")  # SimConfig fields a file does not keep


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


def _infinite_default(field: dataclasses.Field) -> bool:
    """Whether a field defaults to an infinity, which a file writes as ``null``."""
    return isinstance(field.default, float) and not math.isfinite(field.default)


def _kinded(table: dict, obj, where: str) -> dict:
    """A registered controller, tail law or world as ``{"kind": ..., field: value, ...}``: each
    dataclass field a number, or nested lists for its ``array_fields``; a field at an infinite
    default is ``null``."""
    depth = getattr(type(obj), "array_fields", {})
    out = {"kind": kind_of(table, obj, where)}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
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


def document(sc: Scenario) -> dict:
    """The JSON-ready parameter document of ``sc`` (see docs/params.md; not validated here)."""
    ctrl = sc.controller
    tailed = sc.robot.tail is not None
    doc = {
        "schema": SCHEMA,
        "version": ROTOR_VERSION if sc.robot.rotor is not None else TAIL_VERSION if tailed else 1,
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
    return doc


def canonical(sc: Scenario) -> str:
    """``sc`` as one canonical JSON string without its provenance: equal for equal rollouts' inputs."""
    return json.dumps(dict(document(sc), provenance=None), sort_keys=True, allow_nan=False)


def package_version() -> str | None:
    """The installed jaxbrach version (``None`` when run from a source tree that is not installed)."""
    try:
        return importlib.metadata.version("jaxbrach")
    except importlib.metadata.PackageNotFoundError:
        return None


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
# Each reader takes (value, path) and returns the Python value or raises InputError naming path.


def _got(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _number(value, where):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: expected a number, got {_got(value)}")
    return float(value)


def _integer(value, where):
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"{where}: expected an integer, got {_got(value)}")
    return value


def _string(value, where):
    if not isinstance(value, str):
        raise InputError(f"{where}: expected a string, got {_got(value)}")
    return value


def _boolean(value, where):
    if not isinstance(value, bool):
        raise InputError(f"{where}: expected true or false, got {_got(value)}")
    return value


def _nested(depth: int):
    """Reader of ``depth``-deep nested lists of numbers (rectangular), as a JAX array of the
    default float dtype (as :func:`~jaxbrach.oscillator` builds them; a transfer, no compile)."""

    def read(value, where, level=depth):
        if level == 0:
            return _number(value, where)
        if not isinstance(value, list):
            raise InputError(f"{where}: expected a list of {'lists of ' * (level - 1)}numbers, got {_got(value)}")
        return [read(v, f"{where}[{i}]", level - 1) for i, v in enumerate(value)]

    def array(value, where):
        rows = read(value, where)
        try:
            return jnp.asarray(np.asarray(rows, dtype=float))
        except ValueError:
            raise InputError(f"{where}: rows of different lengths") from None

    return array


def _nullable(read, null=None):
    return lambda value, where: null if value is None else read(value, where)


def _free(value, where):
    if not isinstance(value, dict):
        raise InputError(f"{where}: expected an object, got {_got(value)}")
    return value


def _object(fields: dict, build=dict):
    """Reader of an object with ``fields`` ``{name: (reader, required)}``; absent optional fields
    are left out, so ``build`` (a dataclass) supplies its own default."""

    def read(value, where):
        _free(value, where)
        prefix = f"{where}." if where else ""
        for key in value:
            if key not in fields:
                raise InputError(f"{prefix}{key}: unknown field (allowed: {', '.join(fields)})")
        out = {}
        for key, (reader, required) in fields.items():
            if key in value:
                out[key] = reader(value[key], prefix + key)
            elif required:
                raise InputError(f"{prefix}{key}: missing (required)")
        return build(**out)

    return read


def _required(read):
    return read, True


def _optional(read):
    return read, False


def _kind(value, where, kinds) -> str:
    if "kind" not in _free(value, where):
        raise InputError(f"{where}.kind: missing (required)")
    if value["kind"] not in kinds:
        raise InputError(
            f"{where}.kind: expected one of {', '.join(map(json.dumps, kinds))}; got {_got(value['kind'])}"
        )
    return value["kind"]


def _angles(value, where):
    q = _nested(1)(value, where)
    if q.shape not in ((2,), (3,)):
        raise InputError(f"{where}: expected two numbers (theta1, theta2), or three with a tail (theta3), got {q.size}")
    return tuple(float(v) for v in value)


def _kinded_reader(table: dict, every_field: bool = False):
    """Reader of a :func:`_kinded` record of one of ``table``'s classes: fields without a default
    (or, with ``every_field``, all) required, ``null`` for a field whose default is infinite."""

    def read(value, where):
        cls = table[_kind(value, where, tuple(table))]
        depth = getattr(cls, "array_fields", {})
        fields = {"kind": _required(_string)}
        for f in dataclasses.fields(cls):
            reader = _nested(depth[f.name]) if depth.get(f.name) else _number
            if _infinite_default(f):
                reader = _nullable(reader, f.default)
            fields[f.name] = (reader, every_field or f.default is dataclasses.MISSING)
        out = _object(fields)(value, where)
        del out["kind"]
        return cls(**out)

    return read


_controller = _kinded_reader(CONTROLLER_TYPES, every_field=True)  # a file states every gain
_world_of = _kinded_reader(WORLDS)
_tail_law = _kinded_reader(TAIL_LAWS, every_field=True)


def _links(value, where):
    if not isinstance(value, list) or len(value) != 2:
        raise InputError(f"{where}: expected a list of two link objects, got {_got(value)}")
    read = _object({f: _required(_number) for f in LINK}, Link)
    return tuple(read(v, f"{where}[{k}]") for k, v in enumerate(value))


_ROBOT = _object(
    {
        "links": _required(_links),
        **{f: _optional(_number) for f in FRICTION},
        "tail": _optional(_object({f: _required(_number) for f in LINK}, Link)),
        **{f: _optional(_number) for f in TAIL_FRICTION},
        "rotor": _optional(_object({"inertia": _required(_number), "gear_ratio": _required(_number)}, Rotor)),
    },
    Robot,
)


_SIM = _object(
    {
        "dt": _required(_number),
        "duration": _required(_number),
        "target_strides": _required(_integer),
        "max_strides": _optional(_nullable(_integer)),
        "max_swings": _optional(_nullable(_integer)),
        "impact": _optional(_string),
        "swap": _optional(_string),
        "event": _optional(_string),
        "smooth_limit": _optional(_boolean),
    },
    SimConfig,
)
_FEEDBACK = _nullable(_object({"gain": _required(_nested(3)), "reference": _required(_nested(2))}, StrideFeedback))
_DOCUMENT = _object(
    {
        "schema": _required(_string),
        "version": _required(_integer),
        "name": _required(_string),
        "summary": _optional(_string),
        "seed_result": _optional(_string),
        "notes": _optional(_string),
        "controller": _required(_controller),
        "oscillator": _required(_object({k: _required(_nested(1)) for k in SCHEDULE}, Oscillator)),
        "feedback": _optional(_FEEDBACK),
        "world": _required(_world_of),
        "u_max": _required(_nullable(_number, math.inf)),
        "robot": _optional(_ROBOT),
        "sim": _required(_SIM),
        "q0": _required(_angles),
        "provenance": _optional(_nullable(_free)),
        "tail_controller": _optional(_nullable(_tail_law)),
        "tail_u_max": _optional(_nullable(_number, math.inf)),
    }
)


def _check_version(doc) -> None:
    """Schema and version first: a newer file is refused as newer, not for its new fields."""
    for key, read in (("schema", _string), ("version", _integer)):
        if key not in doc:
            raise InputError(f"{key}: missing (required)")
        read(doc[key], key)
    if doc["schema"] != SCHEMA:
        raise InputError(f"schema: expected {json.dumps(SCHEMA)}, got {_got(doc['schema'])}")
    if doc["version"] > VERSION:
        raise InputError(
            f"version: {doc['version']} is newer than this jaxbrach reads ({VERSION}); "
            f"upgrade jaxbrach (installed {package_version()})"
        )
    if doc["version"] < 1:
        raise InputError(f"version: {doc['version']} must be an integer in [1, {VERSION}]")
    if doc["version"] < TAIL_VERSION:
        robot = doc.get("robot")
        tail = [f"robot.{f}" for f in ("tail",) + TAIL_FRICTION if isinstance(robot, dict) and f in robot]
        for field in tail + [f for f in TAIL_FIELDS if f in doc]:
            raise InputError(
                f"{field}: a field of version {TAIL_VERSION} in a version-{doc['version']} file "
                f'(write "version": {TAIL_VERSION})'
            )
    robot = doc.get("robot")
    if doc["version"] < ROTOR_VERSION and isinstance(robot, dict) and "rotor" in robot:
        raise InputError(
            f"robot.rotor: a field of version {ROTOR_VERSION} in a version-{doc['version']} file "
            f'(write "version": {ROTOR_VERSION})'
        )


class _NonFinite(float):
    """A ``NaN`` or ``Infinity`` as the file spells it (``spelled``), kept while parsing so that the
    refusal can name its field (:func:`_non_finite`)."""


def _bad_constant(name):
    value = _NonFinite(name)  # float() reads "NaN", "Infinity" and "-Infinity"
    value.spelled = name
    return value


def _non_finite(value, where=""):
    """``(field path, spelling)`` of the first NaN or infinity in a parsed document, or ``None``."""
    if isinstance(value, _NonFinite):
        return where, value.spelled
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        found = _non_finite(item, f"{where}[{key}]" if isinstance(key, int) else f"{where}.{key}" if where else key)
        if found:
            return found
    return None


# what null means in the fields where it means something (others take a finite number only)
_NULL_MEANS = {
    "u_max": "no limit",
    "tail_u_max": "no limit",
    "sim.max_swings": "no limit",
    "sim.max_strides": "none (the stride target)",
    "world.start": "a member that runs both ways",
}
_KINDED = {"controller": CONTROLLER_TYPES, "world": WORLDS, "tail_controller": TAIL_LAWS}


def _non_finite_hint(doc, where: str) -> str:
    """What to write instead of a NaN or infinity at ``where``: the null hint only where null means something."""
    meaning = _NULL_MEANS.get(where)
    section, _, name = where.partition(".")
    record = doc.get(section) if isinstance(doc, dict) else None
    if meaning is None and section in _KINDED and isinstance(record, dict):  # a field whose default is infinite
        cls = _KINDED[section].get(record.get("kind"))
        for f in dataclasses.fields(cls) if cls is not None else ():
            if f.name == name and _infinite_default(f):
                meaning = "its default, no bound"
    integer = where in ("sim.max_swings", "sim.max_strides")
    number = "an integer" if integer else "a finite number"
    return f"write {number}, or null for {meaning}" if meaning else f"write {number}"


def _refuse_non_finite(doc) -> None:
    found = _non_finite(doc)
    if found:
        where, spelled = found
        raise InputError(
            f"{where or '(top level)'}: {spelled} is not JSON (it allows finite numbers only); "
            f"{_non_finite_hint(doc, where)} (see docs/params.md)"
        )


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
