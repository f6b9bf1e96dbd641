"""A run's files: where they are, how they are written, and the directory rules of a launch.

Every file is written atomically (:mod:`harness.io`). A run directory
``{logdir}/{task}/{variant}/seed_{n}/`` holds ``config.json`` (settings, group, placement,
provenance, launches), ``progress.csv`` and the events (:mod:`harness.runlog`),
``policy_best.pt`` / ``policy_final.pt``, ``result.json`` and, while the run is unfinished,
the command's ``checkpoint.pt`` (in its first run's directory) and its buffer chunks
(:mod:`harness.checkpoint`).

Directory rules (:func:`prepare`), for every run of the command:

* a finished run (``result.json``) is refused without ``--overwrite``; ``--resume`` of a
  finished run does nothing, unless every run of the command finished below a larger
  ``--total-steps`` with ``--keep-buffer`` (then it continues from the kept checkpoint);
* a started run (``config.json``) is refused without ``--resume`` or ``--overwrite``;
* ``--resume`` continues from ``checkpoint.pt`` in the *first* run's directory, which must be
  of the same seeds, in the same order, of the same task, variant and network; where it is
  gone, from ``snapshot.pt.xz`` there (:mod:`harness.snapshot`), refilling the buffers.
"""

from __future__ import annotations

import dataclasses
import glob
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from harness import checkpoint as ckpt
from harness import settings, snapshot
from harness.config import Config
from harness.exits import UsageError
from harness.io import CHECKPOINT, check_writable, read_json, write_json
from harness.runlock import LOCK
from harness.runstate import Placement, RunState

PACKAGES = ("torch", "tianshou", "gymnasium", "mujoco", "envpool", "numpy", "tensorflow")
PACKAGES += ("tensorflow-probability",)


HINTS = {"fused_adam": " (resume with --fused-adam or --no-fused-adam, as the run began)"}


def check_matches(saved: dict[str, Any], current: dict[str, Any], can_grow: bool = True) -> None:
    """Refuse to resume a checkpoint made with other settings (the rule of
    :mod:`harness.settings`: a run never changes its arithmetic partway; ``--total-steps`` may
    only grow): one line naming the first setting and both values."""
    for key, old, new in settings.differences(saved, current, can_grow):
        hint = HINTS.get(key, "")
        raise ckpt.CheckpointError(
            f"checkpoint mismatch: {key} is {old!r} in the checkpoint, {new!r} now{hint}; "
            "a run's settings are fixed once it starts (start another run with another "
            "--logdir, or --overwrite this one)"
        )


def remove_partial_writes(run_dir: str) -> None:
    """Delete temporary files of writes killed mid-way (run directory and buffer chunks)."""
    for pattern in (".tmp-*", os.path.join(ckpt.BUFFER_DIR, ".tmp-*")):
        for path in glob.glob(os.path.join(run_dir, pattern)):
            os.unlink(path)


def member_configs(cfg: Config, seeds: Sequence[int]) -> list[Config]:
    """One config per seed, identical otherwise."""
    return [dataclasses.replace(cfg, seed=s, ablation=list(cfg.ablation)) for s in seeds]


def provenance(device: str, threads: int) -> dict[str, Any]:
    """Package versions, git commit, the machine (CPU model and capability, threads, torch and
    MKL versions, GPU) and the command line, for ``config.json``."""
    from harness.machine import machine_facts

    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", *args], cwd=here, capture_output=True, text=True)
        except OSError:
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    status = git("status", "--porcelain", "--untracked-files=no")
    return {
        "versions": versions,
        "python": sys.version.split()[0],
        "git_commit": git("rev-parse", "HEAD"),
        "git_dirty": bool(status) if status is not None else None,
        "cpu_count": os.cpu_count(),
        "machine": machine_facts(device, threads),
        "command": sys.argv,
    }


@dataclass(frozen=True)
class RunFiles:
    """The files of run ``cfg`` (a member of the group ``group``)."""

    cfg: Config
    group: tuple[int, ...]

    @property
    def dir(self) -> str:
        return self.cfg.run_dir

    def path(self, name: str) -> str:
        return os.path.join(self.dir, name)

    def write_config(self, placement: Placement) -> None:
        """``config.json`` (its launches appended): every setting, the group, where the run
        trains and :func:`provenance`. A launch that changes a setting (only those
        :mod:`harness.settings` lets differ reach this point) records it in its entry."""
        path = self.path("config.json")
        before = read_json(path) if os.path.exists(path) else {}
        history = before.get("launches", [])
        info = provenance(placement.device, placement.threads)
        launch = {"command": info.pop("command"), "time": time.strftime("%Y-%m-%dT%H:%M:%S")}
        settings_now = self.cfg.to_dict()
        changed = {
            k: v for k, v in settings_now.items() if before and before.get(k, v) != v
        }  # only what settings.MAY_DIFFER (and a growing --total-steps) lets change
        history.append({**launch, "changed": changed} if changed else launch)
        data = {
            **settings_now,
            "variant": self.cfg.variant,
            "n_epochs": self.cfg.n_epochs,
            **placement.config_fields(),
            **info,
            "group": list(self.group),
            "launches": history,
        }
        write_json(path, data)

    def save_weights(self, name: str, policy_state: dict[str, Any]) -> None:
        """``policy_best.pt`` / ``policy_final.pt``: the policy's state dict and the config."""
        state = {"policy": policy_state, "config": self.cfg.to_dict()}
        ckpt.torch_save_atomic(self.path(name), state)

    def write_result(
        self,
        state: RunState,
        rows: Sequence[dict[str, str]],
        last_step: int,
        wall: float,
        placement: Placement,
        wandb_id: str | None = None,
    ) -> dict[str, Any]:
        """``result.json`` of the run in ``state`` with the ``progress.csv`` ``rows``: status,
        final and best return, speed, times (train, test, wall), where it ran, the group and
        its W&B run's id (``wandb_id``, :mod:`harness.tracking`; ``None`` without one)."""
        cfg = self.cfg
        best_row = max(rows, key=lambda r: float(r["test_return_mean"]), default=None)
        trained = last_step - cfg.start_steps
        result = {
            "status": state.status,
            "reason": state.reason,
            "task": cfg.task,
            "dist": cfg.dist,
            "ablation": sorted(cfg.ablation),
            "variant": cfg.variant,
            "seed": cfg.seed,
            "final_return_mean": state.last_test.get("mean"),
            "final_return_std": state.last_test.get("std"),
            "final_env_step": state.last_test.get("env_step"),
            "best_return_mean": state.best["reward"],
            "best_env_step": int(best_row["env_step"]) if best_row else None,
            "last_step": last_step,
            "steps_per_s": trained / state.train_time if state.train_time > 0 else None,
            "train_time_s": round(state.train_time, 3),
            "test_time_s": round(state.test_time, 3),
            "wall_time_s": round(wall, 3),
            "refill_steps": state.refill_steps,
            "inexact_resumes": state.inexact_resumes,
            "snapshot_resumes": state.snapshot_resumes,
            "device": placement.device,
            "threads": placement.threads,
            "env_backend": placement.env_backend,
            "group": list(self.group),
            "wandb_id": wandb_id,
        }
        if state.status == "finished":  # --keep-buffer with checkpoints: it can continue
            result["buffer_kept"] = cfg.keep_buffer and cfg.checkpoint
        write_json(self.path("result.json"), result)
        return result

    def recorded_result(self) -> dict[str, Any] | None:
        """``result.json`` as an earlier launch left it, if any."""
        path = self.path("result.json")
        return read_json(path) if os.path.exists(path) else None

    def remove_result(self) -> None:
        if os.path.exists(self.path("result.json")):
            os.unlink(self.path("result.json"))


def checkpoint_path(cfg: Config, seeds: Sequence[int]) -> str:
    """The one checkpoint of a command: in its first run's directory."""
    return os.path.join(member_configs(cfg, seeds[:1])[0].run_dir, CHECKPOINT)


def snapshot_path(cfg: Config, seeds: Sequence[int]) -> str:
    """The snapshot of a command (:mod:`harness.snapshot`): beside its checkpoint."""
    return os.path.join(member_configs(cfg, seeds[:1])[0].run_dir, snapshot.SNAPSHOT)


def check_logdir(cfg: Config) -> None:
    """:class:`UsageError` unless ``--logdir`` can be written (made if missing)."""
    try:
        check_writable(cfg.logdir)
    except OSError as exc:
        raise UsageError(f"cannot write to --logdir {cfg.logdir!r}: {exc.strerror}") from None


def finished_note(cfg: Config, seeds: Sequence[int]) -> str:
    """`` (other settings on disk: ...)`` where the finished runs of ``seeds`` were made with
    settings the command does not have, else ``""``."""
    path = os.path.join(member_configs(cfg, seeds[:1])[0].run_dir, "config.json")
    saved = read_json(path) if os.path.exists(path) else {}
    diffs = settings.differences(saved, cfg.to_dict(), can_grow=False)
    return f" (made with other settings: {settings.describe(diffs)})" if diffs else ""


def prepare(cfg: Config, seeds: Sequence[int], engine: str) -> dict[str, Any] | None | bool:
    """Decide fresh start, resume or refusal for the runs of ``seeds`` before anything is
    written (rules in the module docstring); the checkpoint to resume, ``None`` (fresh start)
    or ``False`` (every run already done). Refusals raise :class:`UsageError`."""
    if cfg.overwrite:
        return None
    dirs = [c.run_dir for c in member_configs(cfg, seeds)]
    done = [os.path.exists(os.path.join(d, "result.json")) for d in dirs]
    path = checkpoint_path(cfg, seeds)
    if not cfg.resume:
        for d, finished in zip(dirs, done):
            if finished:
                raise UsageError(f"run {d} is already finished; pass --overwrite to start it again")
            if os.path.exists(os.path.join(d, "config.json")):
                raise UsageError(f"unfinished run in {d}; pass --resume to continue or --overwrite")
        return None
    if all(done):
        return _continuation(cfg, seeds, path, engine)
    if os.path.exists(path):
        return _load_matching(path, seeds, cfg, engine)
    snap = snapshot_path(cfg, seeds)
    if os.path.exists(snap):  # checkpoint.pt is gone (e.g. a new machine): the snapshot
        return _load_matching(snap, seeds, cfg, engine, snapshot.load)
    for d in dirs:  # a run of another group (or of this one in another order)
        other = _recorded_group(d)
        if other and other != list(seeds) and os.path.exists(checkpoint_path(cfg, other)):
            flags = " ".join(map(str, other))
            raise UsageError(f"run {d} belongs to the group --seeds {flags}; resume that group")
    for d, finished in zip(dirs, done):
        if finished:
            raise UsageError(
                f"run {d} is already finished and no checkpoint of this group is left to "
                "resume; leave its seed out or pass --overwrite"
            )
    return None


def _recorded_group(run_dir: str) -> list[int] | None:
    """The seeds ``config.json`` of ``run_dir`` records as its group, if any."""
    path = os.path.join(run_dir, "config.json")
    try:
        group = read_json(path).get("group") if os.path.exists(path) else None
    except (OSError, ValueError, AttributeError):
        return None
    return group if isinstance(group, list) and all(type(s) is int for s in group) else None


def _load_matching(
    path: str,
    seeds: Sequence[int],
    cfg: Config,
    engine: str,
    load: Callable[[str], dict[str, Any]] = ckpt.load,
) -> dict[str, Any]:
    """The checkpoint (or snapshot) at ``path``, read by ``load``, refused unless it is of
    ``seeds``, ``cfg`` and ``engine``."""
    state = load(path)
    saved = dict(state["config"])
    if "group_noise" not in saved and "noise" in state.get("model", {}):
        saved["group_noise"] = state["model"]["noise"]  # a checkpoint kept it there once
    if state["seeds"] != list(seeds):
        raise UsageError(f"the checkpoint {path} is of --seeds {state['seeds']}, not {seeds}")
    if state["engine"] != engine:
        raise ckpt.CheckpointError(
            f"checkpoint mismatch: {path} was written by the {state['engine']} path, not the "
            f"{engine} path (--reference-update)"
        )
    check_matches(saved, cfg.to_dict())
    return state


def _continuation(
    cfg: Config, seeds: Sequence[int], path: str, engine: str
) -> dict[str, Any] | bool:
    """``--resume`` when every run has a ``result.json``: the checkpoint when every run
    finished below ``--total-steps`` (kept by ``--keep-buffer``), else ``False``."""
    dirs = [c.run_dir for c in member_configs(cfg, seeds)]
    results = [read_json(os.path.join(d, "result.json")) for d in dirs]
    last = [r.get("last_step") for r in results]
    finished = all(r.get("status") == "finished" for r in results)
    if not finished or not all(isinstance(n, int) and n < cfg.total_steps for n in last):
        return False
    if not os.path.exists(path):
        raise UsageError(
            f"run {dirs[0]} finished at env step {last[0]} and its replay buffer and "
            "checkpoint were deleted; to continue a run to more steps, train it with "
            "--keep-buffer"
        )
    state = _load_matching(path, seeds, cfg, engine)
    if any(state["counters"]["env_step"] != n for n in last):
        raise UsageError(f"checkpoint {path} is not at the runs' last step {last[0]}")
    return state


def reset_dirs(cfg: Config, seeds: Sequence[int], state: dict[str, Any] | None) -> None:
    """Make the run directories: ``--overwrite`` deletes them first; a fresh start (``state``
    ``None``) removes what an earlier launch left; every start drops half-written files."""
    for c in member_configs(cfg, seeds):
        d = c.run_dir
        if cfg.overwrite and os.path.isdir(d):
            _empty_but_lock(d)
        os.makedirs(d, exist_ok=True)
        remove_partial_writes(d)
        if state is None:
            _remove_stale_outputs(d)


def _empty_but_lock(run_dir: str) -> None:
    """``--overwrite``: everything in ``run_dir`` goes but the lock this process holds."""
    for name in os.listdir(run_dir):
        path = os.path.join(run_dir, name)
        if name == LOCK:
            continue
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path)
        else:
            os.unlink(path)


def _remove_stale_outputs(run_dir: str) -> None:
    """A fresh start in an existing directory (``--resume`` before any checkpoint)."""
    for name in os.listdir(run_dir):
        path = os.path.join(run_dir, name)
        if name == ckpt.BUFFER_DIR:
            shutil.rmtree(path)
        elif name in (CHECKPOINT, "result.json", "mujoco_log.txt"):
            os.unlink(path)
        elif name.startswith("events.out.tfevents"):
            os.unlink(path)
