"""A run's outputs: its directory, ``config.json``, ``progress.csv``, ``result.json``, policy
weights, TensorBoard events, and what a checkpoint keeps of it.

The engine (:mod:`harness.engine`, a group of K >= 1 runs) and the reference path
(:mod:`harness.reference`, Tianshou's own stack) write through these, so a ``--seed`` run, a
member of a ``--seeds`` group and a ``--reference-update`` run have one format. Directory
rules (:func:`prepare`), for every run of the command:

* a finished run (``result.json``) is refused without ``--overwrite``; ``--resume`` of a
  finished run does nothing, unless every run of the command finished below a larger
  ``--total-steps`` with ``--keep-buffer`` (then it continues from the kept checkpoint);
* a started run (``config.json``) is refused without ``--resume`` or ``--overwrite``;
* ``--resume`` continues from ``checkpoint.pt`` in the *first* run's directory, which must be
  of the same seeds, in the same order, of the same task, variant and network.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

from harness import checkpoint as ckpt
from harness.config import Config, UsageError
from harness.io import CHECKPOINT, ProgressCSV, check_writable, read_json, write_json

PACKAGES = ("torch", "tianshou", "gymnasium", "mujoco", "envpool", "numpy", "tensorflow")
PACKAGES += ("tensorflow-probability",)
LOSS_COLUMNS = ("actor_loss", "critic1_loss", "critic2_loss", "alpha", "alpha_loss")
LOG_INTERVAL = 1000
"""Env steps between the ``train/`` and ``update/`` scalars of TensorBoard (Tianshou's)."""


def member_configs(cfg: Config, seeds: Sequence[int]) -> list[Config]:
    """One config per seed, identical otherwise."""
    return [dataclasses.replace(cfg, seed=s, ablation=list(cfg.ablation)) for s in seeds]


# ----------------------------------------------------------------------------- provenance


def provenance(device: Any, threads: int) -> dict[str, Any]:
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


def write_config(cfg: Config, seeds: Sequence[int], where: dict[str, Any]) -> None:
    """``config.json`` of run ``cfg`` (its launches appended): every setting, the group
    (``seeds``), where it runs (``where``: resolved device, threads, env backend and
    dimensions) and :func:`provenance`."""
    path = os.path.join(cfg.run_dir, "config.json")
    history = read_json(path).get("launches", []) if os.path.exists(path) else []
    info = provenance(where["resolved_device"], where["resolved_threads"])
    history.append({"command": info.pop("command"), "time": time.strftime("%Y-%m-%dT%H:%M:%S")})
    data = {
        **cfg.to_dict(),
        "variant": cfg.variant,
        "n_epochs": cfg.n_epochs,
        **where,
        **info,
        "group": list(seeds),
        "launches": history,
    }
    write_json(path, data)


def placement(device: Any, threads: int, envs: Any) -> dict[str, Any]:
    """The ``where`` of :func:`write_config`: device, threads, env backend, dimensions."""
    return {
        "resolved_device": str(device),
        "resolved_threads": threads,
        "env_backend": envs.backend,
        "observation_dim": int(math.prod(envs.observation_space.shape)),
        "action_dim": int(math.prod(envs.action_space.shape)),
    }


# ----------------------------------------------------------------------------- one run's record


def _fresh_best() -> dict[str, Any]:
    return {"score": 0.0, "reward": 0.0, "reward_std": 0.0, "epoch": 0}


@dataclass
class RunRecord:
    """One run's files and bookkeeping: ``progress.csv``, events, weights, ``result.json``,
    its buffer chunks, status, times, best and last evaluation."""

    cfg: Config
    group: list[int]
    progress: ProgressCSV = field(init=False)
    chunks: ckpt.BufferChunks = field(init=False)
    status: str = "running"
    reason: str | None = None
    stop_step: int | None = None
    added: int = 0
    null_checked: bool = False
    train_time: float = 0.0
    test_time: float = 0.0
    refill_steps: int = 0
    last_test: dict[str, Any] = field(default_factory=dict)
    last_stats: dict[str, float | None] | None = None
    best: dict[str, Any] = field(default_factory=_fresh_best)
    logger: Any = None

    def __post_init__(self) -> None:
        self.progress = ProgressCSV(os.path.join(self.dir, "progress.csv"))
        self.chunks = ckpt.BufferChunks(self.dir)

    @property
    def dir(self) -> str:
        return self.cfg.run_dir

    @property
    def running(self) -> bool:
        return self.status == "running"

    # -- TensorBoard and progress.csv -------------------------------------------------------
    def open_logger(self, purge_step: int | None) -> Any:
        """Tianshou's ``TensorboardLogger`` on this run's directory (events past
        ``purge_step`` of an interrupted launch are dropped)."""
        from tianshou.utils import TensorboardLogger
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(self.dir, purge_step=purge_step)
        self.logger = TensorboardLogger(
            writer, training_interval=LOG_INTERVAL, update_interval=LOG_INTERVAL
        )
        return self.logger

    def close_logger(self) -> None:
        if self.logger is not None:
            self.logger.finalize()

    def improve_best(self, test: Any, epoch: int, force: bool = False) -> bool:
        """Keep ``test`` as the best evaluation if its mean return is higher (Tianshou's
        rule: the initial evaluation always counts); whether it did."""
        reward = float(test.returns_stat.mean)
        if not (force or reward > self.best["score"]):
            return False
        std = float(test.returns_stat.std)
        self.best = {"score": reward, "reward": reward, "reward_std": std, "epoch": epoch}
        return True

    def record(
        self, counters: tuple[int, int, int], wall: float, test: Any, alpha: float, log: bool
    ) -> dict[str, Any]:
        """Append the ``progress.csv`` row of evaluation ``test`` at ``counters`` (env step,
        update step, epoch) with the last update's losses (``alpha`` alone before any), write
        its ``test/`` scalars (``log``) and print the console line."""
        env_step, update_step, epoch = counters
        row: dict[str, Any] = {
            "env_step": env_step,
            "update_step": update_step,
            "epoch": epoch,
            "wall_time_s": round(wall, 3),
            "test_return_mean": float(test.returns_stat.mean),
            "test_return_std": float(test.returns_stat.std),
            "test_length_mean": float(test.lens_stat.mean),
        }
        if self.last_stats is not None and epoch > 0:
            row.update(self.last_stats)
        else:
            row["alpha"] = alpha
        self.last_test = {
            "mean": row["test_return_mean"],
            "std": row["test_return_std"],
            "env_step": env_step,
        }
        self.progress.append(row)
        if log and self.logger is not None:
            self.logger.log_test_data(dataclasses.asdict(test), env_step)
        trained = env_step - self.cfg.start_steps
        speed = f"{trained / self.train_time:6.1f} steps/s" if self.train_time else "warm-up done"
        prefix = f"seed {self.cfg.seed} " if len(self.group) > 1 else ""
        print(
            f"{prefix}env_step {env_step:>8d} | test return {row['test_return_mean']:9.2f} "
            f"+- {row['test_return_std']:7.2f} | length {row['test_length_mean']:6.1f} | {speed}",
            flush=True,
        )
        return row

    # -- weights and result.json ----------------------------------------------------------
    def save_weights(self, policy_state: dict[str, Any], name: str) -> None:
        """``policy_best.pt`` / ``policy_final.pt``: the policy's state dict and the config."""
        state = {"policy": policy_state, "config": self.cfg.to_dict()}
        ckpt.torch_save_atomic(os.path.join(self.dir, name), state)

    def result(
        self, status: str, reason: str | None, last_step: int, wall: float, where: tuple
    ) -> dict[str, Any]:
        """``result.json``: status, final and best return, speed, times (train, test, wall),
        where it ran (device, threads, env backend) and the group."""
        cfg = self.cfg
        rows = self.progress.rows()
        best_row = max(rows, key=lambda r: float(r["test_return_mean"]), default=None)
        trained = last_step - cfg.start_steps
        return {
            "status": status,
            "reason": reason,
            "task": cfg.task,
            "dist": cfg.dist,
            "ablation": sorted(cfg.ablation),
            "variant": cfg.variant,
            "seed": cfg.seed,
            "final_return_mean": self.last_test.get("mean"),
            "final_return_std": self.last_test.get("std"),
            "final_env_step": self.last_test.get("env_step"),
            "best_return_mean": self.best["reward"],
            "best_env_step": int(best_row["env_step"]) if best_row else None,
            "last_step": last_step,
            "steps_per_s": trained / self.train_time if self.train_time > 0 else None,
            "train_time_s": round(self.train_time, 3),
            "test_time_s": round(self.test_time, 3),
            "wall_time_s": round(wall, 3),
            "refill_steps": self.refill_steps,
            "device": where[0],
            "threads": where[1],
            "env_backend": where[2],
            "group": self.group,
        }

    def finish(self, last_step: int, wall: float, where: tuple) -> dict[str, Any]:
        """Status finished: ``result.json`` (``buffer_kept``: ``--keep-buffer`` with
        checkpoints on, so a later ``--resume --total-steps N`` can continue) and the line."""
        self.status = "finished"
        result = self.result("finished", None, last_step, wall, where)
        result["buffer_kept"] = self.cfg.keep_buffer and self.cfg.checkpoint
        write_json(os.path.join(self.dir, "result.json"), result)
        speed = result["steps_per_s"]
        print(
            f"finished {self.cfg.task} {self.cfg.variant} seed {self.cfg.seed}: final return "
            f"{result['final_return_mean']:.1f} at step {result['final_env_step']}"
            + (f", {speed:.1f} steps/s" if speed else "")
            + f" -> {self.dir}",
            flush=True,
        )
        return result

    def diverge(self, reason: str, step: int, wall: float, where: tuple) -> None:
        """Status diverged at env step ``step``: ``result.json`` and one line on stderr (the
        last good checkpoint is kept)."""
        self.status, self.reason, self.stop_step = "diverged", reason, step
        write_json(
            os.path.join(self.dir, "result.json"),
            self.result("diverged", reason, step, wall, where),
        )
        others = " (the group goes on)" if len(self.group) > 1 else " (last good checkpoint kept)"
        print(
            f"mujoco_sac.py: seed {self.cfg.seed} diverged at env step {step}: {reason}{others}",
            file=sys.stderr,
            flush=True,
        )

    # -- checkpoints ----------------------------------------------------------------------
    def state(self, buffer: Any, spaces: Sequence[Any]) -> dict[str, Any]:
        """What a checkpoint keeps of this run (with its buffer's and action spaces' RNG);
        writes the buffer's new chunk first (when the checkpoint keeps the buffer)."""
        keep_buffer = self.cfg.checkpoint_buffer
        if keep_buffer and self.running:  # a stopped run's buffer is not needed again
            self.chunks.save_new(buffer, self.added)
        return {
            "seed": self.cfg.seed,
            "status": self.status,
            "reason": self.reason,
            "stop_step": self.stop_step,
            "added": self.added,
            "null_checked": self.null_checked,
            "times": {"train": self.train_time, "test": self.test_time},
            "refill_steps": self.refill_steps,
            "last_test": self.last_test,
            "last_stats": self.last_stats,
            "best": self.best,
            "buffer_rng": buffer._random_state.get_state(),
            "action_space_rng": [s.np_random.bit_generator.state for s in spaces],
            "chunks": self.chunks.state(buffer) if keep_buffer else None,
        }

    def restore(self, saved: dict[str, Any], env_step: int, spaces: Sequence[Any]) -> None:
        """The bookkeeping of :meth:`state`. A run whose ``result.json`` says diverged stays
        diverged (also when the checkpoint predates the divergence); a running one becomes
        unfinished again (``result.json`` removed, rows after ``env_step`` dropped)."""
        self.status, self.reason = saved["status"], saved["reason"]
        self.stop_step = saved["stop_step"]
        self.added, self.null_checked = saved["added"], saved["null_checked"]
        self.train_time, self.test_time = saved["times"]["train"], saved["times"]["test"]
        self.refill_steps, self.last_test = saved["refill_steps"], saved["last_test"]
        self.last_stats, self.best = saved["last_stats"], saved["best"]
        for space, rng in zip(spaces, saved["action_space_rng"], strict=True):
            space.np_random.bit_generator.state = rng
        result = os.path.join(self.dir, "result.json")
        if self.running and os.path.exists(result):
            done = read_json(result)
            if done.get("status") == "diverged":
                self.status, self.reason = "diverged", done.get("reason")
                self.stop_step = done["last_step"]
        if self.running:
            if os.path.exists(result):
                os.unlink(result)
            self.progress.truncate_after(env_step)

    def restore_buffer(self, saved: dict[str, Any], buffer: Any) -> bool:
        """Rebuild ``buffer`` from the chunks and its sampler's state; whether it must be
        refilled instead (the checkpoint kept no buffer)."""
        refill = saved["chunks"] is None or not self.cfg.checkpoint_buffer
        if not refill:
            self.chunks.restore(saved["chunks"], buffer)
            ckpt.close_buffer_episode(buffer)
        buffer._random_state.set_state(saved["buffer_rng"])
        return refill

    def log_training(self, stats: Callable[[], Any], env_step: int) -> None:
        """A collection's ``train/`` scalars: ``stats()`` (its ``CollectStats``) is built and
        converted only when the logger's interval is due (it would drop them otherwise)."""
        logger = self.logger
        if logger is not None and env_step - logger.last_log_training_step >= LOG_INTERVAL:
            logger.log_training_data(dataclasses.asdict(stats()), env_step)

    def log_update(self, stats: dict[str, float | None], env_step: int) -> None:
        self.last_stats = stats
        if self.logger is not None:
            self.logger.log_update_data(stats, env_step)


def checkpoint_state(
    engine: str,
    cfg: Config,
    seeds: Sequence[int],
    counters: tuple[int, int, int],
    wall: float,
    members: list[dict[str, Any]],
    model: dict[str, Any],
) -> dict[str, Any]:
    """The checkpoint of a command: which path wrote it (``engine``), the seeds in order, the
    config, counters (env step, epoch, update step), wall time, every RNG state of the
    process, each run's :meth:`RunRecord.state` and the path's ``model`` (weights, optimisers,
    its own generators)."""
    from harness.seeding import rng_state

    env_step, epoch, update_step = counters
    return {
        "engine": engine,
        "seeds": list(seeds),
        "config": cfg.to_dict(),
        "counters": {"env_step": env_step, "epoch": epoch, "update_step": update_step},
        "wall": wall,
        "rng": rng_state(),
        "members": members,
        "model": model,
    }


def announce_refill(cfg: Config) -> int:
    """Steps drawn from pi to refill a buffer the checkpoint did not keep (not counted in
    ``env_step``): the warm-up's size, or one mini-batch without a warm-up; says so."""
    n = min(cfg.start_steps or cfg.batch_size, cfg.buffer_size)
    print(
        f"resume: replay buffer not checkpointed; refilling {n} steps with the current "
        "policy (not counted in env_step)",
        flush=True,
    )
    return n


# ----------------------------------------------------------------------------- directories


def checkpoint_path(cfg: Config, seeds: Sequence[int]) -> str:
    """The one checkpoint of a command: in its first run's directory."""
    return os.path.join(member_configs(cfg, seeds[:1])[0].run_dir, CHECKPOINT)


def prepare(cfg: Config, seeds: Sequence[int], engine: str) -> dict[str, Any] | None | bool:
    """Decide fresh start, resume or refusal for the runs of ``seeds`` before anything is
    written (rules in the module docstring); the checkpoint to resume, ``None`` (fresh start)
    or ``False`` (every run already done). Refusals raise :class:`UsageError`."""
    try:
        check_writable(cfg.logdir)
    except OSError as exc:
        raise UsageError(f"cannot write to --logdir {cfg.logdir!r}: {exc.strerror}") from None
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


def _load_matching(path: str, seeds: Sequence[int], cfg: Config, engine: str) -> dict[str, Any]:
    """The checkpoint at ``path``, refused unless it is of ``seeds``, ``cfg`` and ``engine``."""
    state = ckpt.load(path)
    if state["seeds"] != list(seeds):
        raise UsageError(f"the checkpoint {path} is of --seeds {state['seeds']}, not {seeds}")
    if state["engine"] != engine:
        raise ckpt.CheckpointError(
            f"checkpoint mismatch: {path} was written by the {state['engine']} path, not the "
            f"{engine} path (--reference-update)"
        )
    ckpt.check_matches(state["config"], cfg.to_dict())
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
            shutil.rmtree(d)
        os.makedirs(d, exist_ok=True)
        ckpt.remove_partial_writes(d)
        if state is None:
            _remove_stale_outputs(d)


def _remove_stale_outputs(run_dir: str) -> None:
    """A fresh start in an existing directory (``--resume`` before any checkpoint)."""
    for name in os.listdir(run_dir):
        path = os.path.join(run_dir, name)
        if name == ckpt.BUFFER_DIR:
            shutil.rmtree(path)
        elif name in (CHECKPOINT, "result.json") or name.startswith("events.out.tfevents"):
            os.unlink(path)
