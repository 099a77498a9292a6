"""Kinds: the short names under which controllers, tail laws and worlds are known.

A new controller, tail law or world is one frozen dataclass with a class attribute ``kind`` and
the methods of its interface, registered once; parameter files, validation and studies look it up
here by ``kind`` instead of testing types.
"""

from __future__ import annotations

import dataclasses

from .errors import InputError


def register(table: dict, cls: type, what: str, members: tuple[str, ...]) -> type:
    """Enter ``cls`` in ``table`` under its own ``kind``; :class:`InputError` if it lacks one of
    ``members``, is not a dataclass, or its kind is another class's."""
    kind = cls.__dict__.get("kind")  # its own, not inherited: a subclass is a kind of its own
    if not isinstance(kind, str) or not kind:
        raise InputError(f"{what} class {cls.__name__} needs a class attribute kind (a non-empty string)")
    missing = [m for m in members if not hasattr(cls, m)]
    if missing or not dataclasses.is_dataclass(cls):
        raise InputError(
            f"{what} class {cls.__name__} must be a dataclass with {', '.join(members)}"
            + (f" (missing: {', '.join(missing)})" if missing else "")
        )
    if table.get(kind, cls) is not cls:
        raise InputError(f"{what} kind {kind!r} is taken by {table[kind].__name__}")
    table[kind] = cls
    return cls


def kind_of(table: dict, obj, what: str) -> str:
    """The registered short name of ``obj``'s exact type in ``table``, or :class:`InputError`."""
    kind = getattr(type(obj), "kind", None)
    if table.get(kind) is not type(obj):
        names = ", ".join(
            f"jaxbrach.{c.__name__}" if c.__module__.startswith("jaxbrach") else c.__name__ for c in table.values()
        )
        raise InputError(f"{what} must be one of {names} (or a registered kind), not {type(obj).__name__}")
    return kind
