"""The parameter file's format (docs/params.md): its fields and their readers, each checking
structure and type and naming the field in its :class:`InputError`."""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import math

import jax.numpy as jnp
import numpy as np

from ..control.controllers import CONTROLLER_TYPES
from ..control.feedback import StrideFeedback
from ..control.oscillator import Oscillator
from ..control.tail_laws import TAIL_LAWS
from ..core.errors import InputError
from ..physics.robot import Link, Robot, Rotor
from ..physics.world import WORLDS
from ..sim.config import SimConfig

SCHEMA = "jaxbrach.params"
VERSION = 5  # a reader refuses files of a newer version; fields are only ever added with a new version
TAIL_VERSION = 2  # the tail's fields (robot.tail, tail_controller, tail_u_max) came with version 2
ROTOR_VERSION = 3  # the elbow motor's rotor (robot.rotor) came with version 3
SETTLE_VERSION = 4  # the settling grasp (sim.impact "settle") came with version 4
RETIME_VERSION = 5  # the plan law's re-timing (controller.retime of kind "plan") came with version 5
# fields a kind gained after its first version: (section, kind, field) -> that version. Absent, a
# reader takes the field's default; at its default, a writer leaves it out (older readers read the file)
ADDED_FIELDS = {("controller", "plan", "retime"): RETIME_VERSION}
ROTOR = ("inertia", "gear_ratio")
SCHEDULE = ("alpha0", "nu0", "omega")
LINK = ("mass", "inertia", "length", "com")
FRICTION = ("wrist_viscous", "wrist_coulomb", "elbow_viscous", "elbow_coulomb", "coulomb_scale", "gravity")
TAIL_FRICTION = ("tail_viscous", "tail_coulomb")
TAIL_FIELDS = ("tail_controller", "tail_u_max")  # top-level fields of version 2
SIM = ("dt", "duration", "target_strides", "max_strides", "max_swings", "impact", "swap", "event", "smooth_limit")
_RUN_TIME = ("output", "decimate", "checkpoint", "max_delay_steps")  # SimConfig fields a file does not keep


# Each reader takes (value, path) and returns the Python value or raises InputError naming path.


def _infinite_default(field: dataclasses.Field) -> bool:
    """Whether a field defaults to an infinity, which a file writes as ``null``."""
    return isinstance(field.default, float) and not math.isfinite(field.default)


def package_version() -> str | None:
    """The installed jaxbrach version (``None`` when run from a source tree that is not installed)."""
    try:
        return importlib.metadata.version("jaxbrach")
    except importlib.metadata.PackageNotFoundError:
        return None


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


def added_field(section: str, kind: str, field: str) -> bool:
    """Whether ``field`` of kind ``kind`` in ``section`` came after the kind's first version (:data:`ADDED_FIELDS`)."""
    return (section, kind, field) in ADDED_FIELDS


def _added_held(doc: dict) -> list[tuple[str, int]]:
    """``(section.field, version)`` of each of the :data:`ADDED_FIELDS` that ``doc`` holds."""
    return [
        (f"{section}.{field}", version)
        for (section, kind, field), version in ADDED_FIELDS.items()
        if isinstance(doc.get(section), dict) and doc[section].get("kind") == kind and field in doc[section]
    ]


def added_version(doc: dict) -> int:
    """The newest version among the :data:`ADDED_FIELDS` that ``doc`` holds (1 if none)."""
    return max((version for _, version in _added_held(doc)), default=1)


def _kinded_reader(table: dict, section: str, every_field: bool = False):
    """Reader of a :func:`_kinded` record of one of ``table``'s classes in ``section``: fields
    without a default (or, with ``every_field``, all but :data:`ADDED_FIELDS`) required, ``null``
    for a field whose default is infinite."""

    def read(value, where):
        kind = _kind(value, where, tuple(table))
        cls = table[kind]
        depth = getattr(cls, "array_fields", {})
        fields = {"kind": _required(_string)}
        for f in dataclasses.fields(cls):
            reader = _nested(depth[f.name]) if depth.get(f.name) else _number
            if _infinite_default(f):
                reader = _nullable(reader, f.default)
            every = every_field and not added_field(section, kind, f.name)
            fields[f.name] = (reader, every or f.default is dataclasses.MISSING)
        out = _object(fields)(value, where)
        del out["kind"]
        return cls(**out)

    return read


_controller = _kinded_reader(CONTROLLER_TYPES, "controller", every_field=True)  # a file states every gain
_world_of = _kinded_reader(WORLDS, "world")
_tail_law = _kinded_reader(TAIL_LAWS, "tail_controller", every_field=True)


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
        "rotor": _optional(_object({f: _required(_number) for f in ROTOR}, Rotor)),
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
    sim = doc.get("sim")
    if doc["version"] < SETTLE_VERSION and isinstance(sim, dict) and sim.get("impact") == "settle":
        raise InputError(
            f"sim.impact: 'settle' came with version {SETTLE_VERSION}; a version-{doc['version']} file "
            f'cannot ask for it (write "version": {SETTLE_VERSION})'
        )
    for field, version in _added_held(doc):
        if doc["version"] < version:
            raise InputError(
                f'{field}: a field of version {version} in a version-{doc["version"]} file (write "version": {version})'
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
