"""Layer 7: the ``jaxbrach`` command line and ``make demo``."""

from .main import build_parser, dispatch, main, run_scenario

__all__ = ["build_parser", "dispatch", "main", "run_scenario"]
