"""The command-line parser every entry point uses (``mujoco_sac.py``, ``evaluate.py``,
``run_all.sh``/``sweep.py``, ``plot.py``): bad input is one line on stderr and exit 2."""

from __future__ import annotations

import argparse

from harness.exits import EXIT_USAGE  # re-exported: ``harness.cli.EXIT_USAGE``

__all__ = ["EXIT_USAGE", "OneLineParser"]


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are ``prog: error: message`` and exit 2, without
    the usage dump (``--help`` still prints it)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")
