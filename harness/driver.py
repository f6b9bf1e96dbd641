"""The driver skeleton both training paths share: launch, train loop, finish, divergence,
checkpoints and resume.

A command trains the runs of its seeds (a ``--seed`` run is a group of one). :func:`launch`
decides fresh start, resume or refusal (:func:`harness.runfiles.prepare`), makes the run
directories, builds the path's :class:`Driver`, writes each ``config.json`` and trains.
:meth:`Driver.train` is the one loop:

    open the logs -> start (warm-up, initial evaluation) or resume -> epochs until
    ``--total-steps`` or no run is left -> finish the rest -> close the logs

Each path supplies only how it starts, trains an epoch and refills a buffer, and what its
model state is (:class:`harness.engine.Engine`: K runs in one batched update;
:class:`harness.reference.ReferenceRun`: Tianshou's own stack). The driver owns every run's
:class:`harness.runstate.RunState`; a divergence, however it is detected, reaches
:meth:`Driver.diverge` as a reason string and is reported once: ``result.json`` with status
``diverged``, the env step and the reason, and one line on stderr.

Checkpoints (each epoch): each running run's new buffer chunk, then one ``checkpoint.pt`` in
the first run's directory with the path's model state, the counters, every RNG state and each
run's state (with its W&B run's id, ``--logger wandb``: :mod:`harness.tracking`). When every
run finished (and not ``--keep-buffer``) the checkpoint and the chunks are deleted; after a
divergence they are kept.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

from harness import checkpoint as ckpt
from harness import runfiles, runlock, runlog, snapshot
from harness import tianshou_compat as compat
from harness.config import Config
from harness.envs import action_spaces, mujoco_log_into
from harness.exits import EXIT_DIVERGED, EXIT_OK, UsageError
from harness.io import read_json
from harness.resources import resolve_device, resolve_threads
from harness.runfiles import RunFiles
from harness.runlog import RunLog
from harness.runstate import Counters, Placement, RunState, best_of, test_summary
from harness.seeding import rng_state, set_rng_state


@dataclass
class Run:
    """One run of the command: its config, files, log, buffer (and chunks), the action
    spaces its warm-up samples, and its state (changed only by the driver)."""

    index: int
    cfg: Config
    files: RunFiles
    log: RunLog
    buffer: Any
    spaces: list[Any]
    placement: Placement
    chunks: ckpt.BufferChunks = field(init=False)
    state: RunState = field(default_factory=RunState)

    def __post_init__(self) -> None:
        self.chunks = ckpt.BufferChunks(self.files.dir)

    @property
    def running(self) -> bool:
        return self.state.running


class Driver:
    """The loop of :func:`launch` over the path's runs (see the module docstring).

    A path fills :attr:`runs` (:meth:`make_run`) and implements :meth:`start`,
    :meth:`train_epoch`, :meth:`counters`, :meth:`set_counters`, :meth:`model_state`,
    :meth:`load_model_state`, :meth:`refill`, :meth:`policy_state`, and the hooks it needs.
    """

    ENGINE = ""
    """Which path a checkpoint was written by (a resume must be of the same path)."""

    def __init__(self, cfg: Config, seeds: Sequence[int]) -> None:
        self.cfg = cfg
        self.seeds = list(seeds)
        self.device = resolve_device(cfg.device)
        self.threads = resolve_threads(cfg.threads)
        torch.set_num_threads(self.threads)
        torch.distributions.Distribution.set_default_validate_args(False)
        self.runs: list[Run] = []
        self.wall_offset = 0.0
        self.snapshot_step = 0  # env step of the last snapshot (--snapshot-every)
        self.pace = runlog.Pace(cfg.total_steps)  # the ETA of the console lines and the bar
        self.t0 = time.time()

    def make_run(self, index: int, cfg: Config, buffer: Any, envs: Any) -> Run:
        """Run ``index`` of the command, for a path's constructor."""
        group = len(self.seeds) > 1
        os.makedirs(cfg.run_dir, exist_ok=True)
        return Run(
            index=index,
            cfg=cfg,
            files=RunFiles(cfg, tuple(self.seeds)),
            log=RunLog(cfg.run_dir, cfg.seed, cfg.start_steps, group=group),
            buffer=buffer,
            spaces=action_spaces(envs.train),
            placement=Placement.of(self.device, self.threads, envs),
        )

    # -- what a path supplies (see the class docstring) ---------------------------------
    def start(self) -> None:  # warm-up and initial evaluation of every run
        raise NotImplementedError

    def train_epoch(self) -> None:  # one epoch of every running run, evaluations included
        raise NotImplementedError

    def counters(self) -> Counters:
        raise NotImplementedError

    def set_counters(self, counters: Counters) -> None:
        raise NotImplementedError

    def model_state(self) -> dict[str, Any]:
        raise NotImplementedError

    def load_model_state(self, model: dict[str, Any]) -> None:
        raise NotImplementedError

    def refill(self, runs: list[Run], n: int) -> None:  # n draws of pi into each buffer
        raise NotImplementedError

    def policy_state(self, run: Run) -> dict[str, Any]:  # what policy_*.pt stores
        raise NotImplementedError

    def stopped(self, run: Run) -> None:
        """Run ``run`` diverged: the path stops training it."""

    def restored(self, run: Run) -> None:
        """Run ``run`` goes on from a checkpoint: its buffer is back (before any refill), its
        episode in flight still open; the path puts its envs where they stood, or cuts that
        episode (``compat.cut_episode``) and starts new ones."""

    def resumed(self) -> None:
        """Every run is restored and its log open: training goes on."""

    # -- the loop -------------------------------------------------------------------------
    @staticmethod
    def describe(cfg: Config, seeds: Sequence[int]) -> str:
        """The command's runs, as its console lines name them."""
        return f"runs of --seeds {list(seeds)}"

    def running(self) -> list[Run]:
        return [r for r in self.runs if r.running]

    def wall(self) -> float:
        return self.wall_offset + time.time() - self.t0

    def write_configs(self) -> None:
        for run in self.runs:
            run.files.write_config(run.placement)

    def train(self, resume_state: dict[str, Any] | None) -> int:
        """Train (or resume) every unfinished run; the exit code."""
        self.t0 = time.time()
        error: BaseException | None = None
        try:
            if resume_state is None:
                self._open_logs(None)
                self.start()
                self.save_checkpoint()
            else:
                self.resume(resume_state)
                self._open_logs(self.counters().env_step + 1)
                self.resumed()
            while self.counters().env_step < self.cfg.total_steps and self.running():
                self.pace.mark(self.counters().env_step)
                self.train_epoch()
                self.save_checkpoint()
            for run in self.running():
                self.finish(run)
        except BaseException as exc:
            error = exc
            raise
        finally:
            for run in self.runs:
                run.log.close(error)
        diverged = any(r.state.status == "diverged" for r in self.runs)
        if not diverged and not self.cfg.keep_buffer:
            for run in self.runs:  # the checkpoint first: no reference to deleted chunks
                ckpt.remove_resume_state(run.files.dir)
        return EXIT_DIVERGED if diverged else EXIT_OK

    def _open_logs(self, purge_step: int | None) -> None:
        """TensorBoard for every running run; with ``--logger wandb`` its W&B run too (the
        one its checkpoint names, if any), which gets its ``config.json``."""
        for run in self.running():
            run.log.open(purge_step)
        if self.cfg.logger != "wandb":
            return
        from harness.tracking import WandbRun

        for run in self.running():
            config = read_json(run.files.path("config.json"))
            resumed = purge_step is not None  # its W&B run may lack rows (harness.tracking)
            rows = run.log.progress.rows() if resumed else []
            run.log.track(WandbRun.start(run.cfg, config, run.log.tracker_id, rows))

    def evaluated(self, run: Run, test: Any, alpha: float, tensorboard: bool) -> None:
        """Run ``run``'s evaluation ``test`` at the current counters: its row and line."""
        step = self.counters().env_step
        run.state.last_test = test_summary(test, step)
        eta = self.pace.eta(step)
        run.log.evaluation(self.counters(), self.wall(), test, run.state, alpha, tensorboard, eta)

    def improve_best(self, run: Run, test: Any, force: bool) -> None:
        """Keep ``test`` as the best evaluation if its mean return is higher (Tianshou's
        rule: the initial evaluation always counts), with ``policy_best.pt``."""
        if force or float(test.returns_stat.mean) > run.state.best["score"]:
            run.state.best = best_of(test, self.counters().epoch)
            run.files.save_weights("policy_best.pt", self.policy_state(run))

    def check_weights(self, run: Run, named: Iterable[tuple[str, torch.Tensor]]) -> bool:
        """``--check-finite``: diverge ``run`` at its first non-finite parameter; whether all
        were finite."""
        if not self.cfg.check_finite:
            return True
        for name, p in named:
            if not bool(torch.isfinite(p).all()):
                self.diverge(run, f"non-finite parameter {name}")
                return False
        return True

    def finish(self, run: Run) -> None:
        run.files.save_weights("policy_final.pt", self.policy_state(run))
        run.state.status = "finished"
        rows = run.log.progress.rows()
        step = self.counters().env_step
        result = run.files.write_result(
            run.state, rows, step, self.wall(), run.placement, run.log.tracker_id
        )
        run.log.finished(result)

    def diverge(self, run: Run, reason: str) -> None:
        """Stop ``run`` at the current env step: ``result.json`` with status diverged and the
        reason, one line on stderr; the last good checkpoint is kept."""
        step = self.counters().env_step
        run.state.status, run.state.reason, run.state.stop_step = "diverged", reason, step
        rows = run.log.progress.rows()
        result = run.files.write_result(
            run.state, rows, step, self.wall(), run.placement, run.log.tracker_id
        )
        run.log.diverged(reason, step, group=len(self.runs) > 1, result=result)
        self.stopped(run)

    # -- checkpoints ----------------------------------------------------------------------
    def save_checkpoint(self) -> None:
        """Each running run's new buffer chunk, then the one checkpoint (atomic); at each
        ``--snapshot-every`` multiple of env steps passed, the snapshot too."""
        step = self.counters().env_step
        snap_due = self.cfg.snapshot_every > 0 and (
            step // self.cfg.snapshot_every > self.snapshot_step // self.cfg.snapshot_every
        )
        if not (self.cfg.checkpoint or snap_due):
            return
        state = {
            "engine": self.ENGINE,
            "seeds": self.seeds,
            "config": self.cfg.to_dict(),
            "counters": self.counters().to_dict(),
            "wall": self.wall(),
            "rng": rng_state(),
            "members": [run_checkpoint(r, self.cfg.checkpoint_buffer) for r in self.runs],
            "model": self.model_state(),
        }
        if self.cfg.checkpoint:
            ckpt.save(runfiles.checkpoint_path(self.cfg, self.seeds), state)
        if snap_due:
            path = runfiles.snapshot_path(self.cfg, self.seeds)
            size = snapshot.save(path, snapshot.from_checkpoint(state, self.cfg.snapshot_precision))
            self.snapshot_step = step
            runlog.snapshot_written(path, step, size)

    def resume(self, state: dict[str, Any]) -> None:
        """Everything :meth:`save_checkpoint` kept; buffers the checkpoint did not keep are
        refilled from the current policy (not counted in ``env_step``)."""
        self.load_model_state(state["model"])
        counters = Counters.from_dict(state["counters"])
        self.set_counters(counters)
        self.wall_offset = state["wall"]
        refill = []
        for run, saved in zip(self.runs, state["members"], strict=True):
            restore_run(run, saved, counters.env_step)
            if not run.running:
                self.stopped(run)
                continue
            if restore_buffer(run, saved, self.cfg.checkpoint_buffer):
                refill.append(run)
            self.restored(run)
        set_rng_state(state["rng"])
        self.snapshot_step = counters.env_step
        if refill:
            n = min(self.cfg.start_steps or self.cfg.batch_size, self.cfg.buffer_size)
            runlog.refilling(n)
            self.refill(refill, n)
            for run in refill:
                run.state.refill_steps += n
        if "snapshot" in state:  # checkpoint.pt was gone: resumed from the snapshot
            precision = state["snapshot"]["precision"]
            for run in refill:
                entry = {"env_step": counters.env_step, "buffer_size": len(run.buffer)}
                run.state.snapshot_resumes.append({**entry, "precision": precision})
        runlog.resumed(self.runs[0].files.dir, counters, "snapshot" in state)


def run_checkpoint(run: Run, keep_buffer: bool) -> dict[str, Any]:
    """What the checkpoint keeps of ``run``; first its buffer's new chunk (``keep_buffer``)."""
    if keep_buffer and run.running:  # a stopped run's buffer is not needed again
        run.chunks.save_new(run.buffer, run.state.added)
    return {
        "seed": run.cfg.seed,
        **run.state.to_checkpoint(),
        "buffer_rng": compat.sampler_state(run.buffer),
        "action_space_rng": [s.np_random.bit_generator.state for s in run.spaces],
        "chunks": run.chunks.state(run.buffer) if keep_buffer else None,
        "wandb_id": run.log.tracker_id,
    }


def restore_run(run: Run, saved: dict[str, Any], env_step: int) -> None:
    """A run whose ``result.json`` says diverged stays diverged (also when the checkpoint
    predates the divergence); a running one becomes unfinished again (``result.json``
    removed, rows after ``env_step`` dropped)."""
    run.state = RunState.from_checkpoint(saved)
    run.log.tracker_id = saved.get("wandb_id")  # --logger wandb continues this W&B run
    for space, rng in zip(run.spaces, saved["action_space_rng"], strict=True):
        space.np_random.bit_generator.state = rng
    done = run.files.recorded_result() if run.running else None
    if done is not None and done.get("status") == "diverged":
        run.state.status, run.state.reason = "diverged", done.get("reason")
        run.state.stop_step = done["last_step"]
    if run.running:
        run.files.remove_result()
        run.log.progress.truncate_after(env_step)


def restore_buffer(run: Run, saved: dict[str, Any], keep_buffer: bool) -> bool:
    """Rebuild the buffer from the chunks and its sampler's state; whether it must be
    refilled instead (the checkpoint kept no buffer)."""
    refill = saved["chunks"] is None or not keep_buffer
    if not refill:
        run.chunks.restore(saved["chunks"], run.buffer)
    compat.set_sampler_state(run.buffer, saved["buffer_rng"])
    return refill


def launch(path: type[Driver], cfg: Config, seeds: Sequence[int]) -> int:
    """Run (or resume) the runs of ``seeds`` on ``path`` (a :class:`Driver` class), holding
    every run's lock (:mod:`harness.runlock`) throughout; the exit code (0 all finished, 3 any
    diverged). Bad input, and a run another process holds, raise
    :class:`harness.exits.UsageError`."""
    seeds = list(seeds)
    if cfg.logger == "wandb":  # before anything is written
        from harness.tracking import check_wandb

        check_wandb()
    runfiles.check_logdir(cfg)
    dirs = [c.run_dir for c in runfiles.member_configs(cfg, seeds)]
    try:
        held = runlock.acquire(dirs)
    except runlock.RunLocked as exc:
        raise UsageError(str(exc)) from None
    try:
        return _launch_locked(path, cfg, seeds)
    finally:
        runlock.release(held)


def _launch_locked(path: type[Driver], cfg: Config, seeds: list[int]) -> int:
    state = runfiles.prepare(cfg, seeds, path.ENGINE)
    if state is False:
        note = runfiles.finished_note(cfg, seeds)
        print(f"{path.describe(cfg, seeds)} already finished{note}; nothing to resume", flush=True)
        return EXIT_OK
    resume_state = state if isinstance(state, dict) else None
    runfiles.reset_dirs(cfg, seeds, resume_state)
    with mujoco_log_into(runfiles.member_configs(cfg, seeds[:1])[0].run_dir):
        driver = path(cfg, seeds)
        driver.write_configs()
        return driver.train(resume_state)
