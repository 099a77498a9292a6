"""The ``jaxbrach`` command. Each subcommand lives in its own module and registers itself.

Errors in user input print one line (``jaxbrach: error: ...``) and exit with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from ..core.errors import InputError

# subcommand modules, each with ``add_parser(subparsers)`` setting ``func`` on its parser
_SUBCOMMANDS = ("jaxbrach.cli.run", "jaxbrach.cli.demo")
_OPTIONAL = ("jaxbrach.cli.sensitivity", "jaxbrach.cli.montecarlo", "jaxbrach.cli.robustness", "jaxbrach.cli.bench")


DESCRIPTION = "Simulate, study and benchmark a two-link brachiating robot climbing a sloped member."
EPILOG = """examples:
  jaxbrach list                                  # the scenarios, one line each
  jaxbrach run climb-fl --plot out/climb.png     # simulate one and draw it
  jaxbrach montecarlo --n 1000 --random q0=1,mass=0.25 --json out/mc.json

`jaxbrach COMMAND --help` explains each command; docs/cli.md has the reference."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        self.exit(2, f"jaxbrach: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="jaxbrach",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.set_defaults(argv=None)  # main() records the command line here
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in _SUBCOMMANDS:
        importlib.import_module(name).add_parser(sub)
    for name in _OPTIONAL:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as err:
            if err.name != name:
                raise
            continue
        module.add_parser(sub)
    return parser


def dispatch(prog: str, args: argparse.Namespace, interrupted: str = "interrupted") -> int:
    """Run ``args.func(args)``: bad input is one line and exit 2, a failed read or write one line
    and exit 1, Ctrl-C exit 130, no traceback."""
    try:
        return int(args.func(args) or 0)
    except InputError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: {interrupted}", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `jaxbrach list | head`: stop quietly, as other tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as err:  # a write that failed mid-run (disk full, permissions changed): one line
        where = f"{err.filename}: " if err.filename else ""
        print(f"{prog}: error: {where}{err.strerror or err}", file=sys.stderr)
        return 1


def run_scenario(argv) -> Scenario:  # noqa: F821 (imported on call: the CLI starts fast)
    """The validated :class:`~jaxbrach.Scenario` that ``jaxbrach run ARGV...`` simulates, built
    by the command's own parser (``argv`` without the leading ``run``), e.g.
    ``run_scenario(["--params", "tuned.json"])``; bad input raises :class:`InputError`."""
    from .run import build_run  # noqa: PLC0415

    return build_run(build_parser().parse_args(["run", *argv]))


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv  # the command line as given, for the provenance of files a command writes
    return dispatch("jaxbrach", args)


if __name__ == "__main__":
    sys.exit(main())
