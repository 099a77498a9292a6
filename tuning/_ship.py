"""``python -m tuning ship``: make a result a named scenario of the package.

A result is a parameter file (docs/params.md) a tuning command wrote. Shipping copies it into
the package's data (``jaxbrach/data/scenarios/NAME.json``), under its new name, with a summary
and the result it is known for, and keeps its provenance (the command that made it, its seeds,
its date) with the commit that made it added. ``jaxbrach list`` then shows it and every command
that takes a scenario name (``run``, ``montecarlo --scenario``, ``robustness --scenario``) takes it.
"""

from __future__ import annotations

import argparse
import os
import re

import jaxbrach as jb
from jaxbrach import InputError

NAME = re.compile(r"[a-z0-9][a-z0-9.\-]*\Z")


def ship(
    path: str,
    name: str,
    summary: str,
    result: str,
    *,
    commit: str | None = None,
    command: str | None = None,
    folder: str | os.PathLike | None = None,
) -> str:
    """Write the parameter file ``path`` as the shipped scenario ``name`` (into ``folder``, default
    the package's own data folder); returns the path written.

    ``summary``: one line on what it is; ``result``: what it achieves, as measured (shown by
    ``jaxbrach list``). ``commit``: the commit of the code that produced the file; default the
    file's own ``provenance.commit``, else the current source tree's. ``command``: the public
    command that regenerates the file from nothing, where the file's own ``provenance.command``
    is one step of a chain (e.g. ``python -m tuning steep`` for a tracked plan); the file's own
    command is kept as ``provenance.step``.
    """
    if not NAME.match(name):
        raise InputError(f"--name {name!r}: use lower-case letters, digits, '.' and '-' (e.g. climb-robust-0.3)")
    if name in jb.SCENARIOS:
        raise InputError(f"--name {name!r} is one of the seed's experiments; choose another name")
    for option, text in (("--summary", summary), ("--result", result)):
        if not text.strip() or "\n" in text:
            raise InputError(f"{option} must be one non-empty line")
    sc = jb.load_params(path)
    provenance = dict(sc.provenance or {})
    provenance["commit"] = commit or provenance.get("commit") or jb.provenance_now("").get("commit")
    provenance["shipped_from"] = os.path.basename(path)
    if command:
        if not command.strip() or "\n" in command:
            raise InputError("--command must be one non-empty line")
        provenance["step"], provenance["command"] = provenance.get("command"), command
    folder = os.fspath(folder) if folder is not None else os.fspath(jb.SHIPPED_FOLDER)
    os.makedirs(folder, exist_ok=True)
    out = os.path.join(folder, f"{name}.json")
    jb.save_params(out, sc.replace(name=name, summary=summary, seed_result=result), provenance=provenance)
    return out


def add_parser(sub) -> None:
    p = sub.add_parser(
        "ship",
        help="make a tuned parameter file a named scenario of the package",
        description="Copy a parameter file that a tuning command wrote into the package's shipped scenarios "
        "(jaxbrach/data/scenarios/NAME.json), with a summary, the result it is known for and its provenance.",
        epilog="examples:\n"
        "  python -m tuning ship out/tuning/params/robust-slope-0.30.json --name climb-robust-0.3 \\\n"
        "      --summary 'robust FL climb of a 0.3 rad member' --result 'held out 98.8 % (n = 1000)'\n"
        "  jaxbrach run climb-robust-0.3",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("params", metavar="FILE", help="the parameter file to ship (JSON, docs/params.md)")
    p.add_argument("--name", required=True, help="the scenario's name (lower case, digits, '.', '-')")
    p.add_argument("--summary", required=True, help="one line: what the scenario is")
    p.add_argument("--result", required=True, help="one line: what it achieves, as measured")
    p.add_argument("--commit", help="commit of the code that produced FILE (default: FILE's provenance, else HEAD)")
    p.add_argument(
        "--command",
        help="the public command that regenerates FILE from nothing, where FILE's own is one step of a chain "
        "(default: FILE's provenance command)",
    )
    p.add_argument("--into", metavar="DIR", help="folder to write into (default: the package's shipped scenarios)")
    p.set_defaults(func=_ship_command)


def _ship_command(args) -> int:
    print(
        ship(
            args.params,
            args.name,
            args.summary,
            args.result,
            commit=args.commit,
            command=args.command,
            folder=args.into,
        )
    )
    return 0
