"""Weights & Biases beside TensorBoard (``--logger wandb``): one W&B run per member.

A command of K seeds opens K W&B runs in its one process (``wandb.init(reinit="create_new")``;
Tianshou's ``WandbLogger`` keeps one global run a process and routes TensorBoard into it, which
a group cannot use, so this module calls ``wandb`` itself). Each run

* is named ``{task}-{variant}-seed_{seed}`` and grouped ``{task}-{variant}`` (``--wandb-group``
  replaces the group), so W&B's grouping draws the mean and spread over the seeds;
* holds the run's ``config.json`` as its config: every setting, the group, the commit, the
  machine, the launches;
* logs each evaluation's ``progress.csv`` row at W&B step ``env_step`` (an empty cell, e.g.
  ``alpha_loss`` without ``--auto-alpha``, is left out); the finer ``train/`` and ``update/``
  scalars stay in the TensorBoard events, which every run writes;
* ends with its ``result.json`` in the summary: finished (exit code 0), or diverged (exit code
  3: W&B shows it failed; the reason is in the summary and the run's notes); a launch stopped
  by an exception or Ctrl-C finishes it with status ``interrupted`` (exit code 130 or 1), and
  ``--resume`` reopens it;
* keeps its id in the checkpoint (:mod:`harness.driver`), so ``--resume`` continues the same
  W&B run (``resume="allow"``), never a second one. W&B writes its records through a buffer
  that a killed process loses (its last seconds; a short run's whole file), so a reopened run
  first logs again the ``progress.csv`` rows from its next step on: online, what the server
  lacks; offline (``run.step`` 0), every row, which makes each offline file whole. (A run
  resumed with ``--logger wandb`` after launches without it gets every row the same way.)

``evaluate.py --wandb`` reopens a run's W&B run afterwards (:func:`log_evaluation`) to add
the evaluation's numbers, video and filmstrip; its status stays the training's.

Files go to ``{run_dir}/wandb/``; ``WANDB_MODE=offline`` writes the run there alone (one
``offline-run-*`` directory per launch, the same id in each), for a later ``wandb sync``.
Nothing here draws from, or leaves changed, the RNGs a run uses (:func:`rng_untouched`).
"""

from __future__ import annotations

import contextlib
import os
import random
import sys
from collections.abc import Iterator, Sequence
from typing import Any

from harness.config import Config
from harness.exits import EXIT_DIVERGED, EXIT_INTERRUPTED, UsageError

PIN = "wandb==0.32.0"
INSTALL = 'pip install -e ".[wandb]"'
DEFAULT_PROJECT = "sac-beta"
LOCAL_MODES = ("offline", "dryrun", "disabled")
"""``WANDB_MODE`` values that need no account."""
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def check_wandb(flag: str = "--logger wandb") -> None:
    """``flag`` (``--logger wandb``, ``evaluate.py --wandb``) before anything is written: wandb
    installed and, unless ``WANDB_MODE`` is local, an API key configured (no network; W&B's
    own login prompts where there is a terminal). Else :class:`UsageError`, one line."""
    try:
        import wandb
    except ImportError:
        raise UsageError(f"{flag} needs wandb: {INSTALL} (or pip install {PIN})") from None
    if os.environ.get("WANDB_MODE", "").lower() in LOCAL_MODES:
        return
    try:
        wandb.login(verify=False)
    except wandb.errors.Error as exc:
        raise UsageError(
            f"{flag}: {exc} (or set WANDB_MODE=offline and `wandb sync` the runs later)"
        ) from None


@contextlib.contextmanager
def rng_untouched() -> Iterator[None]:
    """Restore Python's, NumPy's and torch's global generators (CUDA's where initialised)
    after the block: W&B must not change what a run draws."""
    np = sys.modules.get("numpy")
    torch = sys.modules.get("torch")
    py_state = random.getstate()
    np_state = np.random.get_state() if np is not None else None
    torch_state = torch.get_rng_state() if torch is not None else None
    cuda = torch is not None and torch.cuda.is_available() and torch.cuda.is_initialized()
    cuda_state = torch.cuda.get_rng_state_all() if cuda else None
    try:
        yield
    finally:
        random.setstate(py_state)
        if np_state is not None:
            np.random.set_state(np_state)
        if torch_state is not None:
            torch.set_rng_state(torch_state)
        if cuda_state is not None:
            torch.cuda.set_rng_state_all(cuda_state)


def identity(cfg: Config) -> dict[str, Any]:
    """The ``wandb.init`` arguments that name and group run ``cfg``."""
    tag = f"{cfg.task}-{cfg.variant}"
    return {
        "project": cfg.wandb_project or os.environ.get("WANDB_PROJECT") or DEFAULT_PROJECT,
        "entity": cfg.wandb_entity,
        "group": cfg.wandb_group or tag,
        "name": f"{tag}-seed_{cfg.seed}",
        "tags": list(cfg.wandb_tags),
        "job_type": "train",
    }


def _settings(wandb: Any) -> Any:
    """No console capture (K runs share one stdout), quiet, git read from this checkout."""
    in_git = os.path.exists(os.path.join(ROOT, ".git"))  # a worktree's .git is a file
    git = {"git_root": ROOT} if in_git else {"disable_git": True}
    return wandb.Settings(console="off", quiet=True, **git)


def parse_row(row: dict[str, str]) -> dict[str, Any]:
    """A ``progress.csv`` row read back as the numbers it was written from (``repr`` of a
    float reads back exactly; an empty cell is ``None``)."""
    counts = ("env_step", "update_step", "epoch")
    return {k: None if v == "" else int(v) if k in counts else float(v) for k, v in row.items()}


def _plain(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` without its empty values (W&B would log them as nulls)."""
    return {k: v for k, v in data.items() if v is not None}


class WandbRun:
    """The W&B run of one member (see the module docstring)."""

    def __init__(self, run: Any) -> None:
        self.run = run
        self.open = True

    @property
    def id(self) -> str:
        return str(self.run.id)

    @classmethod
    def start(
        cls,
        cfg: Config,
        config: dict[str, Any],
        run_id: str | None,
        rows: Sequence[dict[str, str]] = (),
    ) -> WandbRun:
        """Open (``run_id`` ``None``) or reopen the W&B run of ``cfg`` in ``cfg.run_dir``
        with ``config`` (its ``config.json``) as its config, then log the ``progress.csv``
        ``rows`` of a resumed launch that the W&B run may lack (from its next step on). W&B's
        failure to start is a :class:`UsageError`."""
        import wandb

        with rng_untouched():
            try:
                run = wandb.init(
                    dir=os.path.abspath(cfg.run_dir),
                    id=run_id,
                    resume="allow" if run_id else None,
                    reinit="create_new",
                    settings=_settings(wandb),
                    **identity(cfg),
                )
            except (wandb.errors.Error, OSError, TimeoutError) as exc:
                raise UsageError(
                    f"cannot start the W&B run of {cfg.run_dir}: {exc} (continue with "
                    "--resume; WANDB_MODE=offline needs no network)"
                ) from None
            run.config.update(config, allow_val_change=True)
            run.summary.update({"status": "running", "reason": None})
        tracker = cls(run)
        if rows:
            with rng_untouched():
                next_step = int(run.step)  # online: the server's; offline: 0
            for row in rows:
                if int(row["env_step"]) >= next_step:
                    tracker.evaluation(parse_row(row))
        return tracker

    def evaluation(self, row: dict[str, Any]) -> None:
        """Log an evaluation's ``progress.csv`` row at step ``env_step``."""
        with rng_untouched():
            self.run.log(_plain(row), step=int(row["env_step"]), commit=True)

    def finished(self, result: dict[str, Any]) -> None:
        """The run finished: ``result.json`` in the summary, W&B state finished."""
        self._end(result, exit_code=0)

    def diverged(self, result: dict[str, Any]) -> None:
        """The run diverged: ``result.json`` (status, reason, step) in the summary and the
        reason in the notes; W&B state failed (exit code 3)."""
        with rng_untouched():
            self.run.notes = f"diverged at env step {result['last_step']}: {result['reason']}"
        self._end(result, exit_code=EXIT_DIVERGED)

    def close(self, error: BaseException | None = None) -> None:
        """End a run the launch leaves unfinished (``error``: what stopped it)."""
        if not self.open:
            return
        ctrl_c = isinstance(error, KeyboardInterrupt)
        why = None if error is None or ctrl_c else f"{type(error).__name__}: {error}"
        with rng_untouched():
            self.run.mark_preempting()
        state = {"status": "interrupted", "reason": why or "interrupted; continue with --resume"}
        self._end(state, exit_code=EXIT_INTERRUPTED if ctrl_c or error is None else 1)

    def _end(self, summary: dict[str, Any], exit_code: int) -> None:
        if not self.open:
            return
        self.open = False
        with rng_untouched():
            self.run.summary.update(summary)
            self.run.finish(exit_code=exit_code)


def log_evaluation(
    cfg: Config,
    run_dir: str,
    run_id: str,
    tag: str,
    numbers: dict[str, float],
    media: dict[str, str],
    diverged: bool = False,
) -> None:
    """``evaluate.py --wandb``: reopen the W&B run ``run_id`` of ``cfg`` (in ``run_dir``) and
    log ``numbers`` as ``eval/{tag}/{name}`` and ``media`` (``video``: an .mp4 or .gif,
    ``filmstrip``: a .png) as ``eval/{tag}/{kind}``, at the run's next step; then finish it
    as training left it (exit code 0, or 3 for a ``diverged`` run: W&B keeps it failed). The
    summary's ``status`` stays the training's. W&B's failure to start is a
    :class:`UsageError`."""
    import wandb

    with rng_untouched():
        try:
            run = wandb.init(
                dir=os.path.abspath(run_dir),
                id=run_id,
                resume="allow",
                reinit="create_new",
                settings=_settings(wandb),
                **identity(cfg),
            )
        except (wandb.errors.Error, OSError, TimeoutError) as exc:
            raise UsageError(f"cannot reopen the W&B run {run_id} of {run_dir}: {exc}") from None
        data: dict[str, Any] = {f"eval/{tag}/{k}": v for k, v in numbers.items()}
        data.update({f"eval/{tag}/{k}": _medium(wandb, k, path) for k, path in media.items()})
        run.log(data)
        run.finish(exit_code=EXIT_DIVERGED if diverged else 0)


def _medium(wandb: Any, kind: str, path: str) -> Any:
    """A rendered file as W&B media: the video as ``wandb.Video``, the filmstrip as
    ``wandb.Image``."""
    return wandb.Video(path) if kind == "video" else wandb.Image(path)
