"""Each trainer process of a sweep in a working directory of its own.

MuJoCo appends its warnings to ``MUJOCO_LOG.TXT`` in the working directory, and the trainer
moves what it appended there during its run into ``{run_dir}/mujoco_log.txt``
(:func:`harness.envs.mujoco_log_into`). Processes that share a working directory would share
that file, and each would move, or truncate away, the others' lines; so every process of the
sweep gets its own directory, ``{logdir}/logs/{its log's name}/``, made before it starts and
removed once it has ended with nothing left in it. What a process killed before it could move
its lines leaves in its ``MUJOCO_LOG.TXT`` goes to its run directory as the trainer would have
done.

This module imports only :mod:`os`: the Ray runner ships its functions to the workers by
value (:mod:`harness.sweep.ray_tasks`).
"""

from __future__ import annotations

import os

MUJOCO_LOG = "MUJOCO_LOG.TXT"
"""The file MuJoCo appends its warnings to in the working directory (``harness.envs``)."""

RUN_LOG = "mujoco_log.txt"
"""The run directory's copy of MuJoCo's warnings (``harness.envs.mujoco_log_into``)."""


def enter(workdir: str) -> str:
    """Make the process's working directory (with its parents); returns it."""
    os.makedirs(workdir, exist_ok=True)
    return workdir


def _keep_leftover(workdir: str, run_dir: str) -> None:
    """Append what is left in ``workdir``'s ``MUJOCO_LOG.TXT`` to ``run_dir``'s
    ``mujoco_log.txt`` and delete it (where the run directory exists)."""
    left = os.path.join(workdir, MUJOCO_LOG)
    if not (os.path.isfile(left) and os.path.isdir(run_dir)):
        return
    with open(left, "rb") as src, open(os.path.join(run_dir, RUN_LOG), "ab") as out:
        out.write(src.read())
    os.unlink(left)


def leave(workdir: str, run_dir: str) -> None:
    """After the process ended: keep MuJoCo's leftover lines in ``run_dir`` (the directory
    the trainer keeps them in: its first seed's) and remove ``workdir`` if it is empty."""
    try:
        _keep_leftover(workdir, run_dir)
        os.rmdir(workdir)
    except OSError:
        pass  # not empty (the trainer wrote something else there): kept for a look
