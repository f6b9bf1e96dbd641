"""The training engine: K >= 1 runs of one configuration (seeds differ) in one process.

``--seed N`` is a group of one; ``--seeds N1 N2 ...`` a group of K. The K networks live in one
:class:`harness.update.GroupedSAC` and every gradient step of all members is one batched
update; everything else is per member (paper protocol, Sec. 4.2 and Table 3):

* **environments**: ``make_envs(task, seed_k, ...)`` per member (train env and its action
  space seeded ``seed_k``, test envs ``seed_k + 1``), built after ``seed_everything(seed_k)``
  together with the member's Tianshou ``SAC`` (:func:`harness.policy.build_algorithm`), so
  member k starts from the weights of seed k;
* **collection**: each member steps its own env into its own
  ``ReplayBuffer(random_seed=derive_seed(seed_k, "buffer"))`` with a
  :class:`harness.collect.StepCollector`, which stores what Tianshou's ``Collector`` stores
  (same arrays, ``terminated``/``truncated``, resets and ``obs_next``; tested against it)
  without its per-step ``Batch`` work. The 10^4-step warm-up draws uniform actions from the
  member's seeded action space, as ``Collector.collect(random=True)``. After it, each env
  step draws one stochastic action per member from the group (``GroupedSAC.sample``);
* **updates**: ``updates_per_step`` per env step; each running member draws its own indices
  (``buffer.sample_indices``, its own generator) and the K mini-batches go through one
  ``GroupedSAC.update``;
* **evaluation** every ``epoch_steps`` env steps, per member: the member's weights go into its
  own harness policy and its test collector runs ``test_episodes`` episodes with the
  distribution mean (``reset(reset_stats=False)``, ``collect(n_episode=...)``, as Tianshou's
  trainer);
* **outputs**: each member writes its own run directory through :mod:`harness.outputs`.

Noise (``--group-noise``): ``per_member`` (default) gives member k its own
``torch.Generator``, started in the state torch's global generator has right after member k
is built, so a member draws the stream its group of one draws. ``shared``: one draw from the
global generator for all members.

Divergence: a member whose actor gives non-finite distribution parameters or whose Beta-AD
sampler fails while collecting, whose new transition holds NaN, whose update fails a check,
whose evaluation fails or whose parameters are non-finite at an epoch's end is frozen in the
group, stops collecting and evaluating, and gets ``result.json`` with status ``diverged``, the
env step and the reason; the others go on. Exit code 0 when every member finished, 3 when
any diverged.

Checkpoints (each epoch): each member's new buffer chunk, then one ``checkpoint.pt`` in the
first member's directory with the stacked weights, the Adam states, counters, every RNG state
and each member's bookkeeping. When every member finished (and not ``--keep-buffer``) the
checkpoint and the chunks are deleted; after a divergence they are kept.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import torch
from tianshou.algorithm import SAC
from tianshou.data import Batch, ReplayBuffer
from tianshou.data.stats import InfoStats, TimingStats

from harness import checkpoint as ckpt
from harness import outputs
from harness.batches import gather_batch
from harness.collect import StepCollector
from harness.config import Config, resolve_device, resolve_threads
from harness.envs import EnvBundle, action_spaces, make_envs
from harness.exits import EXIT_DIVERGED, EXIT_OK
from harness.outputs import RunRecord
from harness.policy import (
    NoGradCollector,
    NonFiniteParameterError,
    build_algorithm,
    evaluation_collector,
)
from harness.seeding import derive_seed, seed_everything, set_rng_state
from harness.streams import DEFAULT_NOISE, Noise, stream_after_build
from harness.update import GroupedSAC, GroupedStats

ENGINE = "grouped"
"""The ``engine`` a checkpoint of this module records (:func:`outputs.prepare` checks it)."""


@dataclass
class Member:
    """One run of the group: its record (files, bookkeeping) and Tianshou objects."""

    index: int
    record: RunRecord
    envs: EnvBundle
    algo: SAC
    buffer: ReplayBuffer
    train_collector: StepCollector
    test_collector: NoGradCollector

    @property
    def running(self) -> bool:
        return self.record.running

    @property
    def spaces(self) -> list[Any]:
        """The train env's action space(s) the warm-up samples from."""
        return action_spaces(self.envs.train)


def build_member(index: int, cfg: Config, seeds: list[int], device: torch.device) -> Member:
    """Member ``index``: seeded, then its envs, algorithm and buffer (this order fixes every
    stream of seed ``cfg.seed``)."""
    seed_everything(cfg.seed)
    envs = make_envs(cfg.task, cfg.seed, min(cfg.test_episodes, 10), cfg.envpool)
    algo = build_algorithm(cfg, envs, device)
    buffer = ReplayBuffer(cfg.buffer_size, random_seed=derive_seed(cfg.seed, "buffer"))
    return Member(
        index=index,
        record=RunRecord(cfg, seeds),
        envs=envs,
        algo=algo,
        buffer=buffer,
        train_collector=StepCollector(algo.policy, envs.train, buffer),
        test_collector=evaluation_collector(algo, envs.test),
    )


def _stats_of(stats: GroupedStats, k: int) -> dict[str, float | None]:
    alpha_loss = None if stats.alpha_loss is None else float(stats.alpha_loss[k])
    return {
        "actor_loss": float(stats.actor_loss[k]),
        "critic1_loss": float(stats.critic1_loss[k]),
        "critic2_loss": float(stats.critic2_loss[k]),
        "alpha": float(stats.alpha[k]),
        "alpha_loss": alpha_loss,
    }


def any_null(value: Any, idx: np.ndarray | slice) -> bool:
    """``Batch.hasnull`` (``pandas.isnull``) of the stored arrays at the positions ``idx``."""
    if isinstance(value, Batch):
        return any(any_null(v, idx) for v in value.values())
    if isinstance(value, np.ndarray):
        if value.size == 0:
            return False
        part = value[idx]
        return part.dtype.kind not in "biu" and bool(np.any(pd.isnull(part)))
    return bool(np.any(pd.isnull(value)))


class Engine:
    """K runs of ``cfg`` with ``seeds`` trained together (see the module docstring)."""

    def __init__(self, cfg: Config, seeds: Sequence[int], noise: Noise = DEFAULT_NOISE) -> None:
        self.seeds = list(seeds)
        self.cfgs = outputs.member_configs(cfg, self.seeds)
        self.cfg = self.cfgs[0]
        self.device = resolve_device(cfg.device)
        self.threads = resolve_threads(cfg.threads)
        torch.set_num_threads(self.threads)
        torch.distributions.Distribution.set_default_validate_args(False)
        for c in self.cfgs:
            os.makedirs(c.run_dir, exist_ok=True)
        self.members, generators = [], []
        for i, c in enumerate(self.cfgs):
            self.members.append(build_member(i, c, self.seeds, self.device))
            generators.append(stream_after_build(self.device))
        self.noise = noise
        self.group = GroupedSAC(
            [m.algo for m in self.members],
            noise=noise,
            generators=generators if noise == "per_member" else None,
            precision=cfg.precision,
            fused_adam=cfg.fused_adam,
        )
        self.env_step = self.epoch = self.update_step = 0
        self.wall_offset = 0.0
        self.t0 = time.time()
        self.where = (str(self.device), self.threads, self.members[0].envs.backend)

    def running(self) -> list[Member]:
        return [m for m in self.members if m.running]

    def wall(self) -> float:
        return self.wall_offset + time.time() - self.t0

    def write_configs(self) -> None:
        """Each member's ``config.json``."""
        for m in self.members:
            where = outputs.placement(self.device, self.threads, m.envs)
            outputs.write_config(m.record.cfg, self.seeds, where)

    # -- main loop ---------------------------------------------------------------------
    def train(self, resume_state: dict[str, Any] | None) -> int:
        """Train (or resume) every unfinished member; the exit code."""
        self.t0 = time.time()
        purge = None if resume_state is None else resume_state["counters"]["env_step"] + 1
        try:
            if resume_state is None:
                self._open_loggers(purge)
                self.start()
            else:
                self._resume(resume_state)
                self._open_loggers(purge)
            while self.env_step < self.cfg.total_steps and self.running():
                self._epoch()
            for m in self.running():
                self._save_weights(m, "policy_final.pt")
                m.record.finish(self.env_step, self.wall(), self.where)
        finally:
            for m in self.members:
                m.record.close_logger()
        diverged = any(m.record.status == "diverged" for m in self.members)
        if not diverged and not self.cfg.keep_buffer:
            for m in self.members:  # the checkpoint first: no reference to deleted chunks
                ckpt.remove_resume_state(m.record.dir)
        return EXIT_DIVERGED if diverged else EXIT_OK

    def _open_loggers(self, purge_step: int | None) -> None:
        for m in self.running():
            m.record.open_logger(purge_step)

    def start(self) -> None:
        """Fresh start: every member's uniform-random warm-up, initial evaluation and first
        checkpoint."""
        cfg = self.cfg
        for m in self.members:
            m.record.progress.rewrite([])
            m.train_collector.reset()
            m.train_collector.collect_random(cfg.start_steps)
            m.record.added = cfg.start_steps
        self.env_step = cfg.start_steps
        for m in self.members:
            self._evaluate(m, initial=True)
        self.save_checkpoint()

    def _epoch(self) -> None:
        """One epoch of every running member (the last one shorter, so that training stops
        at ``--total-steps``)."""
        steps = self.cfg.epoch_length(self.env_step)
        bar = self._progress_bar(steps)
        for _ in range(steps):
            t, members = time.time(), self.running()
            self.step()
            dt = time.time() - t
            for m in members:
                m.record.train_time += dt
            if bar is not None:
                bar.update(1)
            if not self.running():
                break
        if bar is not None:
            bar.close()
        self.epoch += 1
        for m in self.running():
            self._check_parameters(m)
        for m in self.running():
            self._evaluate(m)
        self.save_checkpoint()

    def _progress_bar(self, steps: int) -> Any:
        """``--progress-bar``: a tqdm bar over the epoch's env steps (on stderr)."""
        if not self.cfg.progress_bar:
            return None
        from tqdm import tqdm

        return tqdm(total=steps, desc=f"Epoch #{self.epoch + 1}", unit="step", dynamic_ncols=True)

    def step(self) -> None:
        """One env step of every running member, then ``updates_per_step`` group updates."""
        acts, ok, failures = self._actions()
        for m in self.running():
            if not ok[m.index]:
                default = "non-finite distribution parameters while collecting"
                self._diverge(m, failures[m.index] or default)
                continue
            self._collect(m, acts[m.index])
        for _ in range(int(self.cfg.updates_per_step)):
            if not self.running():
                return
            self._update()
        if self.running():
            self.env_step += 1
            self.update_step += 1

    @torch.no_grad()
    def _actions(self) -> tuple[np.ndarray, list[bool], list[str | None]]:
        """A stochastic action ``[K, 1, A]`` for every member's last observation, the
        per-member flags of finite parameters and a working sampler, and the sampler errors."""
        obs = np.stack([self._last_obs(m) for m in self.members])
        obs_t = torch.as_tensor(obs, device=self.device, dtype=torch.float32)
        raw1, raw2 = self.group.actor_raw(obs_t)
        sample = self.group.sample(raw1, raw2, self.group.check_finite)
        return sample.act.cpu().numpy(), sample.ok.cpu().tolist(), sample.failures

    @staticmethod
    def _last_obs(m: Member) -> np.ndarray:
        """The observation member ``m`` acts on next (zeros for a stopped member)."""
        obs = m.train_collector.obs
        if m.running and obs is not None:
            return obs
        return np.zeros((1, *m.envs.observation_space.shape))

    def _collect(self, m: Member, act: np.ndarray) -> None:
        """Step member ``m``'s env with ``act`` into its buffer; check the transition."""
        start = m.buffer._insertion_idx
        m.train_collector.step(act)
        m.record.added += 1
        m.record.log_training(m.train_collector.stats, self.env_step + 1)
        if self._new_data_has_null(m, start):
            self._diverge(m, f"Encountered NaNs in buffer after {self.env_step} steps")

    @staticmethod
    def _new_data_has_null(m: Member, start: int) -> bool:
        """Tianshou's ``buffer.hasnull()`` check, each transition once: the whole buffer at
        the first step, then only the new transition."""
        if not m.record.null_checked:
            m.record.null_checked = True
            return any_null(m.buffer._meta, slice(0, len(m.buffer)))
        return any_null(m.buffer._meta, np.array([start % m.buffer.maxsize]))

    def _update(self) -> None:
        """One ``GroupedSAC.update`` on every running member's own mini-batch (a stopped
        member's slot gets a zero mini-batch; its values are discarded)."""
        size = self.cfg.batch_size
        stand_in = self.running()[0].buffer
        buffers = [m.buffer if m.running else stand_in for m in self.members]
        indices = [
            m.buffer.sample_indices(size) if m.running else np.zeros(size, dtype=int)
            for m in self.members
        ]
        batch = gather_batch(buffers, indices, self.device)
        stopped = [m.index for m in self.members if not m.running]
        if stopped:
            for tensor in (batch.obs, batch.act, batch.rew, batch.obs_next):
                tensor[stopped] = 0
            batch.terminated[stopped] = False
        stats = self.group.update(batch)
        for m in self.running():
            values = _stats_of(stats, m.index)
            if bool(stats.finite[m.index]):
                m.record.log_update(values, self.env_step)
                continue
            losses = ", ".join(f"{k} {v}" for k, v in values.items() if k != "alpha")
            default = f"non-finite loss, gradient or distribution parameter ({losses})"
            self._diverge(m, stats.failures[m.index] or default)

    def _check_parameters(self, m: Member) -> None:
        if not self.cfg.check_finite:
            return
        for name, p in self.group.member_state_dict(m.index).items():
            if not bool(torch.isfinite(p).all()):
                self._diverge(m, f"non-finite parameter {name}")
                return

    def _diverge(self, m: Member, reason: str) -> None:
        """Stop member ``m``: freeze it, write its ``result.json`` (status diverged)."""
        self.group.freeze([m.index])
        m.record.diverge(reason, self.env_step, self.wall(), self.where)

    # -- evaluation --------------------------------------------------------------------
    def _evaluate(self, m: Member, initial: bool = False) -> None:
        """Member ``m``'s evaluation with the distribution mean, its row and best weights."""
        t = time.time()
        m.algo.policy.load_state_dict(self.group.member_policy_state_dict(m.index))
        try:
            m.test_collector.reset(reset_stats=False)
            test = m.test_collector.collect(n_episode=self.cfg.test_episodes)
        except NonFiniteParameterError as exc:
            self._diverge(m, str(exc))
            return
        finally:
            m.record.test_time += time.time() - t
        if m.record.improve_best(test, self.epoch, force=initial):
            self._save_weights(m, "policy_best.pt")
        counters = (self.env_step, self.update_step, self.epoch)
        m.record.record(counters, self.wall(), test, m.algo.alpha.value, log=True)
        if not initial:
            self._log_info(m)

    def _log_info(self, m: Member) -> None:
        """The ``info/`` scalars Tianshou's trainer writes at the end of an epoch."""
        if m.record.logger is None:
            return
        r, train, test = m.record, m.train_collector, m.test_collector
        timing = TimingStats(
            total_time=self.wall(),
            train_time=r.train_time,
            train_time_collect=train.collect_time,
            train_time_update=max(0.0, r.train_time - train.collect_time),
            test_time=r.test_time,
            update_speed=train.collect_step / max(r.train_time, 1e-9),
        )
        info = InfoStats(
            update_step=self.update_step,
            best_score=r.best["score"],
            best_reward=r.best["reward"],
            best_reward_std=r.best["reward_std"],
            train_step=train.collect_step,
            train_episode=train.collect_episode,
            test_step=test.collect_step,
            test_episode=test.collect_episode,
            timing=timing,
        )
        r.logger.log_info_data(dataclasses.asdict(info), self.epoch)

    def _save_weights(self, m: Member, name: str) -> None:
        m.record.save_weights(self.group.member_policy_state_dict(m.index), name)

    # -- checkpoints -------------------------------------------------------------------
    def _optimizers(self) -> dict[str, torch.optim.Optimizer | None]:
        g = self.group
        return {"actor": g.actor_optim, "critic": g.critic_optim, "alpha": g.alpha_optim}

    def save_checkpoint(self) -> None:
        """Each running member's new buffer chunk, then the one checkpoint (atomic)."""
        if not self.cfg.checkpoint:
            return
        model = {
            "group": self.group.state_dict(),
            "optim": {
                k: None if o is None else o.state_dict() for k, o in self._optimizers().items()
            },
            "noise": self.noise,
            "generators": [g.get_state() for g in self.group.generators or []],
        }
        members = [m.record.state(m.buffer, m.spaces) for m in self.members]
        counters = (self.env_step, self.epoch, self.update_step)
        state = outputs.checkpoint_state(
            ENGINE, self.cfg, self.seeds, counters, self.wall(), members, model
        )
        ckpt.save(outputs.checkpoint_path(self.cfg, self.seeds), state)

    def _resume(self, state: dict[str, Any]) -> None:
        model = state["model"]
        check_noise(state, self.noise)
        self.group.load_state_dict(model["group"])
        for name, optim in self._optimizers().items():
            if optim is not None:
                optim.load_state_dict(model["optim"][name])
        c = state["counters"]
        self.env_step, self.epoch, self.update_step = c["env_step"], c["epoch"], c["update_step"]
        self.wall_offset = state["wall"]
        refill = []
        for m, saved in zip(self.members, state["members"], strict=True):
            m.record.restore(saved, self.env_step, m.spaces)
            if not m.running:
                self.group.freeze([m.index])
                continue
            if m.record.restore_buffer(saved, m.buffer):
                refill.append(m)
            m.train_collector.reset(reset_buffer=False)
        set_rng_state(state["rng"])
        for generator, saved_state in zip(self.group.generators or [], model["generators"]):
            generator.set_state(saved_state)
        if refill:
            self._refill(refill)
        print(f"resumed {self.cfg.run_dir} at env step {self.env_step} (epoch {self.epoch})")

    def _refill(self, members: list[Member]) -> None:
        """Refill the listed members' buffers with draws from their current policies (not
        counted in ``env_step``)."""
        n = outputs.announce_refill(self.cfg)
        for _ in range(n):
            acts, _, _ = self._actions()
            for m in members:
                m.train_collector.step(acts[m.index])
                m.record.added += 1
        for m in members:
            m.record.refill_steps += n


def check_noise(state: dict[str, Any], noise: str) -> None:
    """A checkpoint resumes only with the noise mode it was trained with."""
    saved = state["model"]["noise"]
    if saved != noise:
        raise ckpt.CheckpointError(
            f"checkpoint mismatch: group noise is {saved!r} in the checkpoint, {noise!r} now"
        )


def execute(cfg: Config, seeds: Sequence[int], noise: Noise = DEFAULT_NOISE) -> int:
    """Run (or resume) the runs of ``seeds``; the exit code (0 all finished, 3 any
    diverged). Bad input raises :class:`harness.config.UsageError`."""
    seeds = list(seeds)
    state = outputs.prepare(cfg, seeds, ENGINE)
    if state is False:
        print(f"runs of --seeds {seeds} already finished; nothing to resume", flush=True)
        return EXIT_OK
    if isinstance(state, dict):
        check_noise(state, noise)
    outputs.reset_dirs(cfg, seeds, state if isinstance(state, dict) else None)
    engine = Engine(cfg, seeds, noise)
    engine.write_configs()
    return engine.train(state if isinstance(state, dict) else None)
