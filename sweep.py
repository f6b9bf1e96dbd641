#!/usr/bin/env python3
"""Run the paper's experiment grid with ``mujoco_sac.py`` (driver of ``run_all.sh``).

Grids (see ``paper_results.py``):

* default -- Fig. 1 / Table 2 of the paper: Ant-v4, HalfCheetah-v4, Hopper-v4,
  Walker2d-v4 x beta_ad, beta_omt, normal, tanh_normal x seeds 0-4 (80 runs);
* ``--ablation`` -- Fig. 2 of the paper: SAC-Beta-OMT on Ant-v4 without
  ablation and with ``--ablation no_clip``, ``non_concave``, ``softplus`` x
  seeds 0-4 (20 runs).

The seeds of one (task, variant) are trained in one process,
``mujoco_sac.py --seeds 0 1 2 3 4`` (``--group-size K``: K seeds a process;
``1``: one ``--seed`` process per run). ``--jobs`` counts processes.

Every run writes ``{logdir}/{task}/{variant}/seed_{n}/`` (``progress.csv``,
``config.json`` and, once it has ended, ``result.json``); a process's console
output goes to ``{logdir}/logs/{task}_{variant}_seed{n}.log`` (a group's:
``…_seeds0-1-2-3-4.log``). The sweep is idempotent: a run with a
``result.json`` is skipped, an unfinished one (a ``config.json`` but no
``result.json``) is relaunched with ``--resume``, a group member with the
seeds its ``config.json`` records. Each process runs in its own working
directory, ``{logdir}/logs/{its log's name}/`` (removed once it ends empty),
so that parallel processes never share MuJoCo's ``MUJOCO_LOG.TXT``.

Exit codes of a training process: 0 finished, 2 bad input, 3 some run
diverged (recorded as ``diverged``, not a failure of the sweep), anything else
a crash. Each run's status is read from its ``result.json``; a run without one
failed. The sweep itself exits 1 if any run failed (after all the others have
ended), 2 on bad arguments, 130 when interrupted, 0 otherwise.

The trainer command is ``python mujoco_sac.py`` (the interpreter running this
script); ``--train-cmd`` or the ``SAC_TRAIN_CMD`` environment variable replace
it (a shell-like string, e.g. a stub trainer for tests).

The logic lives in :mod:`harness.sweep` (one module per concern).
"""

from __future__ import annotations

import sys

from harness.exits import EXIT_OK
from harness.sweep.command import main

__all__ = ["main"]

if __name__ == "__main__":
    try:
        sys.exit(main())
    except BrokenPipeError:  # e.g. `--dry-run | head`
        sys.stdout = None  # type: ignore[assignment]
        sys.exit(EXIT_OK)
