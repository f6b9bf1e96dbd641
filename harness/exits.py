"""Exit codes of the command-line entry points, in one place.

Imports nothing (no torch, Tianshou or TensorFlow), so every CLI can use it before parsing.

=========================  ==================================================================
``EXIT_OK`` (0)            Success. ``mujoco_sac.py``: every run (every seed of a group)
                           finished. ``evaluate.py``: the evaluation ran (and its report was
                           written). ``sweep.py`` / ``run_all.sh``: every run of the grid
                           finished or diverged (a divergence is a result, not a failure), or
                           ``--dry-run`` listed the commands. ``plot.py``: the figures and
                           tables were written (problems with the data are warnings).
``EXIT_USAGE`` (2)         Bad input, with one line ``prog: error: ...`` on stderr and
                           nothing started: unknown or invalid flags (``OneLineParser``).
                           ``mujoco_sac.py``: also an unusable checkpoint for ``--resume``,
                           out of memory, a run another process holds, ``--logger wandb``
                           without wandb or (online) an API key; a W&B run that fails to
                           start exits 2 after the run's files are written (continue with
                           ``--resume``). ``evaluate.py``: not a run directory, a missing or
                           unreadable checkpoint, weights giving NaN/inf distribution
                           parameters, ``--wandb`` without wandb or a W&B run.
                           ``sweep.py``: also ``--ray`` without the ``ray`` package.
                           ``plot.py``: also a ``--root`` that is not a directory.
``EXIT_DIVERGED`` (3)      ``mujoco_sac.py`` only: a run (any member of a group) diverged --
                           a NaN or inf loss, gradient or parameter; its ``result.json`` has
                           status ``diverged`` and says where. The sweep records such a run
                           as diverged, not failed.
``EXIT_INTERRUPTED`` (130) Interrupted by Ctrl-C (SIGINT; 128 + 2, the shell's convention):
                           ``mujoco_sac.py`` (continue with ``--resume``), ``evaluate.py``,
                           ``sweep.py`` (after writing the summary of the runs so far).
=========================  ==================================================================

Not named here: ``sweep.py`` exits 1 when a run of the sweep failed (after all others ended),
which is also Python's status for an uncaught exception (a crash of any entry point).
"""

from __future__ import annotations

EXIT_OK = 0
"""Success (see the module docstring for what each entry point means by it)."""

EXIT_USAGE = 2
"""Bad input: one line ``prog: error: message`` on stderr, nothing run."""

EXIT_DIVERGED = 3
"""A training run diverged (NaN/inf); its ``result.json`` says where."""

EXIT_INTERRUPTED = 130
"""Interrupted by SIGINT (Ctrl-C): 128 + signal number 2."""


class UsageError(ValueError):
    """Bad input (flags, a run on disk, a lock, the machine's limits); reported as one line
    with exit code 2 (``EXIT_USAGE``)."""


class TianshouVersionError(ImportError):
    """The installed Tianshou is not the release :mod:`harness.tianshou_compat` was written
    against (exit code 2, one line)."""


__all__ = [
    "EXIT_DIVERGED",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_USAGE",
    "TianshouVersionError",
    "UsageError",
]
