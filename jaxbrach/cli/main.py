"""The ``jaxbrach`` command. Each subcommand lives in its own module and registers itself.

Errors in user input print one line (``jaxbrach: error: ...``) and exit with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import textwrap

from ..core.errors import InputError

# subcommand modules, each with ``add_parser(subparsers)`` setting ``func`` on its parser
_SUBCOMMANDS = ("jaxbrach.cli.run", "jaxbrach.cli.demo")
_OPTIONAL = (
    "jaxbrach.cli.sensitivity",
    "jaxbrach.cli.montecarlo",
    "jaxbrach.cli.robustness",
    "jaxbrach.cli.frontier",
    "jaxbrach.cli.bench",
    "jaxbrach.cli.identify",
    "jaxbrach.cli.closed_loop",
)


DESCRIPTION = "Simulate, study and benchmark a two-link brachiating robot climbing a sloped member."
EPILOG = """examples:
  jaxbrach list                                  # the scenarios, one line each
  jaxbrach run climb-fl --plot out/climb.png     # simulate one and draw it
  jaxbrach montecarlo --n 1000 --random q0=1,mass=0.25 --json out/mc.json

`jaxbrach COMMAND --help` explains each command; docs/cli.md has the reference."""


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Help text as a terminal shows it: prose paragraphs wrapped to its width; a paragraph with
    indented lines or a heading line (``examples:``) kept as written."""

    def _fill_text(self, text, width, indent):
        paragraphs = []
        for paragraph in text.split("\n\n"):
            lines = paragraph.splitlines()
            if lines and (lines[0].endswith(":") or any(line.startswith(" ") for line in lines)):
                paragraphs.append("\n".join(indent + line for line in lines))
            else:
                paragraphs.append(
                    textwrap.fill(" ".join(lines), width, initial_indent=indent, subsequent_indent=indent)
                )
        return "\n\n".join(paragraphs)


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line, ``NAME: error: ...`` with exit status 2 (no
    usage dump), and whose help is laid out by :class:`HelpFormatter`."""

    name = "jaxbrach"

    def __init__(self, *args, formatter_class=HelpFormatter, **kwargs):
        super().__init__(*args, formatter_class=formatter_class, **kwargs)

    def error(self, message):
        self.exit(2, f"{self.name}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="jaxbrach", description=DESCRIPTION, epilog=EPILOG)
    parser.set_defaults(argv=None)  # main() records the command line here
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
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


def dispatch(prog: str, args: argparse.Namespace, interrupted: str = "interrupted", unwritten: str = "") -> int:
    """Run ``args.func(args)``: bad input is one line and exit 2, a failed read or write one line
    (followed by ``unwritten``, e.g. where the work is kept) and exit 1, Ctrl-C exit 130, no traceback."""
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
        kept = f"; {unwritten}" if unwritten else ""
        print(f"{prog}: error: {where}{err.strerror or err}{kept}", file=sys.stderr)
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
