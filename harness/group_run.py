"""K runs of one configuration (seeds differ) trained in one process (``--seeds``).

:class:`GroupRun` is :class:`harness.run.Run` for a group of seeds: the K networks live in one
:class:`harness.grouped.GroupedSAC` and every gradient step of all members is one batched
update; everything else stays per member and is the single run's:

* **environments**: ``make_envs(task, seed_k, ...)`` per member (train env seeded ``seed_k``,
  its action space too; test envs ``seed_k + 1``), built after ``seed_everything(seed_k)``
  together with the member's harness algorithm, so member k starts from run k's weights;
* **collection**: each member keeps Tianshou's ``Collector`` over its own env and its own
  ``ReplayBuffer(random_seed=derive_seed(seed_k, "buffer"))``. The warm-up is that
  collector's ``collect(random=True)`` (uniform actions from the member's seeded action
  space, exactly the single run's). After it, each env step draws one stochastic action per
  member from the group (:func:`row_actor_raw` + ``GroupedSAC.sample`` on ``[K, 1, obs]``,
  what ``GroupedSAC.act`` does, keeping the finite-parameter mask) and feeds it to the member's
  collector through :class:`FedPolicy`, so storing, ``terminated``/``truncated``, the
  explicit reset of a done env and ``obs_next`` are Tianshou's code, as in the single run;
* **updates**: ``updates_per_step`` times per env step, each running member draws its own
  indices (``buffer.sample_indices``, its own generator) and the K mini-batches go through
  one ``GroupedSAC.update``;
* **evaluation** every ``epoch_steps`` env steps, per member: the member's weights are loaded
  into its own harness policy (``member_policy_state_dict``) and its own test collector runs
  ``test_episodes`` deterministic episodes on its own test envs, as Tianshou's trainer does
  (``reset(reset_stats=False)``, ``collect(n_episode=...)``). For the same weights this *is*
  the single run's evaluation: same code, same policy class, same env seeds and call order;
* **outputs**: every member writes the ordinary run directory ``cfg_k.run_dir``:
  ``config.json`` (plus ``"group": [seeds]``), ``progress.csv`` (``PROGRESS_COLUMNS``),
  ``result.json`` (``Run.result``'s keys plus ``"group"``), ``policy_best.pt`` and
  ``policy_final.pt`` in the single-run format, and TensorBoard events (``train/``, ``update/``
  and ``test/`` scalars through Tianshou's ``TensorboardLogger``, as the single run).

Noise (``noise``): ``"per_member"`` (default) gives member k its own ``torch.Generator``,
started in the state torch's global generator has right after member k is built, i.e. the
stream the single run of seed k draws its policy noise from (collection, target and actor
samples, in the same order; evaluation draws nothing). With GroupedSAC's per-member arithmetic
(``harness.grouped``) every member is then *bitwise the single run of its seed*, whatever the
other members are (``tests/test_group_run.py``: progress rows but the wall time, mini-batch
indices, best and final weights; measured here for K = 2 and 3, Beta-OMT and TanhNormal, tiny
and 256x256 networks). ``"shared"``: one draw from the global generator for all members (its
state is the one left by building the last member, so a group of one is still bitwise the
single run); for K > 1 a member is then statistically, not bitwise, the single run of its
seed and depends on the group it ran in.

Resume: the refusals of ``prepare_run_dir`` per member (finished without ``--resume``, started
without ``--resume``/``--overwrite``), plus: the group checkpoint must be of the same seeds in
the same order; ``--resume`` of a group whose members all have a ``result.json`` does nothing,
unless they all finished below a larger ``--total-steps`` with ``keep_buffer`` (continued).
A member whose ``result.json`` says diverged stays diverged, even when the checkpoint predates
the divergence. Like the single run, a resume resets the envs (the episode in flight is cut).

Command line: ``python mujoco_sac.py --seeds 0 1 2 [any other flag]`` (``--group-noise``).

Divergence: a member whose actor gives non-finite distribution parameters while collecting or
evaluating, whose new transition holds NaN, whose update fails a check (``GroupedStats.finite``)
or whose parameters are non-finite at an epoch's end is frozen in the group, stops collecting
and evaluating and gets ``result.json`` with status ``diverged``, the env step and the reason;
the others go on. Exit code: 0 when every member finished, 3 when any diverged.

Checkpoints: one ``group_checkpoint.pt`` in the *first* member's directory (one atomic file, so
a kill leaves every member at the same, consistent step) with the stacked weights, the group's
Adam states, counters, every RNG state (torch, NumPy, Python, each buffer's generator, each
train action space's) and each member's status, best and chunk bookkeeping. Each member's
replay buffer goes to its own ``buffer/chunk_*.pt`` (``BufferChunks``, written before the
checkpoint). When every member finished (and not ``keep_buffer``) the checkpoint and the chunks
are deleted; after a divergence they are kept, as the single run keeps its last checkpoint.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tianshou.algorithm import SAC
from tianshou.data import Batch, ReplayBuffer
from tianshou.data.stats import InfoStats, TimingStats
from tianshou.utils import TensorboardLogger
from torch import nn
from torch.utils.tensorboard import SummaryWriter

from harness import checkpoint as ckpt
from harness.config import SEED_MAX, Config, UsageError
from harness.envs import EnvBundle, make_envs
from harness.fast_sac import _any_null
from harness.grouped import (
    GroupBatch,
    GroupedSAC,
    GroupedStats,
    Noise,
    default_generator,
    gather_batch,
)
from harness.io import GROUP_CHECKPOINT, ProgressCSV, check_writable, read_json, write_json
from harness.run import (
    DIVERGENCE,
    EXIT_DIVERGED,
    EXIT_OK,
    NoGradCollector,
    build_algorithm,
    evaluation_row,
    last_test_of,
    print_evaluation,
    remove_stale_outputs,
    resolve_device,
    resolve_threads,
    result_record,
    write_config,
)
from harness.seeding import derive_seed, rng_state, seed_everything, set_rng_state

GROUP_FORMAT = 1


# ----------------------------------------------------------------------------- configs


def check_seeds(seeds: Sequence[int]) -> list[int]:
    """At least one seed, each in ``[0, SEED_MAX]``, no repeats; raises :class:`UsageError`."""
    seeds = list(seeds)
    if not seeds:
        raise UsageError("a group needs at least one seed")
    for s in seeds:
        if not isinstance(s, int) or not 0 <= s <= SEED_MAX:
            raise UsageError(f"--seeds must be integers in [0, {SEED_MAX}], got {s!r}")
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise UsageError(
            f"--seeds repeat {', '.join(map(str, repeated))}; a group needs distinct seeds"
        )
    return seeds


def member_configs(cfg: Config, seeds: Sequence[int]) -> list[Config]:
    """One config per seed, identical otherwise (``cfg.seed`` is ignored)."""
    return [dataclasses.replace(cfg, seed=s, ablation=list(cfg.ablation)) for s in seeds]


# ----------------------------------------------------------------------------- members


class FedPolicy(nn.Module):
    """The policy a member's training collector calls: it returns the action the group drew
    for this member (:attr:`action`, ``[1, A]`` in the policy's output space) and maps actions
    with the member's own policy (scaling/bounding; the inverse for the random warm-up)."""

    def __init__(self, policy: Any) -> None:
        super().__init__()
        self.__dict__["member"] = policy  # not a submodule: train() must not reach it
        self.action: np.ndarray | None = None

    def forward(self, batch: Any, state: Any = None, **kwargs: Any) -> Batch:
        if self.action is None:
            raise RuntimeError("FedPolicy called without an action from the group")
        act, self.action = self.action, None
        return Batch(act=act, state=None)

    def map_action(self, act: Any) -> np.ndarray:
        return self.member.map_action(act)

    def map_action_inverse(self, act: Any) -> np.ndarray:
        return self.member.map_action_inverse(act)


@dataclass
class Member:
    """Everything one member owns besides its slice of the group's weights."""

    index: int
    cfg: Config
    envs: EnvBundle
    algo: SAC
    buffer: ReplayBuffer
    feed: FedPolicy
    train_collector: NoGradCollector
    test_collector: NoGradCollector
    chunks: ckpt.BufferChunks
    progress: ProgressCSV
    status: str = "running"
    reason: str | None = None
    stop_step: int | None = None
    added: int = 0
    null_checked: bool = False
    train_time: float = 0.0
    test_time: float = 0.0
    refill_steps: int = 0
    last_test: dict[str, float] = field(default_factory=dict)
    last_stats: dict[str, float | None] | None = None
    logger: TensorboardLogger | None = None
    best: dict[str, Any] = field(
        default_factory=lambda: {"score": 0.0, "reward": 0.0, "reward_std": 0.0, "epoch": 0}
    )

    @property
    def running(self) -> bool:
        return self.status == "running"

    @property
    def dir(self) -> str:
        return self.cfg.run_dir


def build_member(index: int, cfg: Config, device: torch.device) -> Member:
    """Member ``index`` built as ``Run.__init__`` builds a run (same RNG order)."""
    seed_everything(cfg.seed)
    envs = make_envs(cfg.task, cfg.seed, min(cfg.test_episodes, 10), cfg.envpool)
    algo = build_algorithm(cfg, envs, device)
    buffer = ReplayBuffer(cfg.buffer_size, random_seed=derive_seed(cfg.seed, "buffer"))
    feed = FedPolicy(algo.policy)
    return Member(
        index=index,
        cfg=cfg,
        envs=envs,
        algo=algo,
        buffer=buffer,
        feed=feed,
        train_collector=NoGradCollector(feed, envs.train, buffer),
        test_collector=NoGradCollector(algo, envs.test),
        chunks=ckpt.BufferChunks(cfg.run_dir),
        progress=ProgressCSV(os.path.join(cfg.run_dir, "progress.csv")),
    )


def stream_after_build(device: torch.device) -> torch.Generator:
    """A generator in the state torch's global generator of ``device`` has now: right after
    a member is built, the stream its single run draws its policy noise from."""
    generator = torch.Generator(device=device)
    generator.set_state(default_generator(device).get_state())
    return generator


def action_spaces(envs: EnvBundle) -> list[Any]:
    """The train env's action space(s) the warm-up samples from."""
    spaces = envs.train.action_space
    return list(spaces) if isinstance(spaces, list) else [spaces]


def _stats_of(stats: GroupedStats, k: int) -> dict[str, float | None]:
    alpha_loss = None if stats.alpha_loss is None else float(stats.alpha_loss[k])
    return {
        "actor_loss": float(stats.actor_loss[k]),
        "critic1_loss": float(stats.critic1_loss[k]),
        "critic2_loss": float(stats.critic2_loss[k]),
        "alpha": float(stats.alpha[k]),
        "alpha_loss": alpha_loss,
    }


# ----------------------------------------------------------------------------- the group


class GroupRun:
    """K runs of ``cfg`` with ``seeds`` trained together (see the module docstring)."""

    def __init__(self, cfg: Config, seeds: Sequence[int], noise: Noise = "per_member") -> None:
        self.seeds = check_seeds(seeds)
        self.cfgs = member_configs(cfg, self.seeds)
        self.cfg = self.cfgs[0]
        self.device = resolve_device(cfg.device)
        self.threads = resolve_threads(cfg.threads)
        torch.set_num_threads(self.threads)
        torch.distributions.Distribution.set_default_validate_args(False)
        for c in self.cfgs:
            os.makedirs(c.run_dir, exist_ok=True)
        self.members, generators = [], []
        for i, c in enumerate(self.cfgs):
            self.members.append(build_member(i, c, self.device))
            generators.append(stream_after_build(self.device))
        self.noise = noise
        self.group = GroupedSAC(
            [m.algo for m in self.members],
            noise=noise,
            generators=generators if noise == "per_member" else None,
            precision=cfg.precision,
        )
        self.env_step = self.epoch = self.update_step = 0
        self.wall_offset = 0.0
        self.t0 = time.time()

    @property
    def checkpoint_path(self) -> str:
        return os.path.join(self.cfg.run_dir, GROUP_CHECKPOINT)

    def running(self) -> list[Member]:
        return [m for m in self.members if m.running]

    def wall(self) -> float:
        return self.wall_offset + time.time() - self.t0

    # -- main loop ---------------------------------------------------------------------
    def train(self, resume_state: dict[str, Any] | None) -> int:
        """Train (or resume) every unfinished member; the group's exit code."""
        self.t0 = time.time()
        purge = None if resume_state is None else resume_state["counters"]["env_step"] + 1
        self._open_loggers(purge)
        try:
            if resume_state is None:
                self._fresh_start()
            else:
                self._resume(resume_state)
            while self.env_step < self.cfg.total_steps and self.running():
                self._epoch()
            for m in self.running():
                self._finish(m)
        finally:
            for m in self.members:
                if m.logger is not None:
                    m.logger.finalize()
        diverged = [m for m in self.members if m.status == "diverged"]
        if not diverged and not self.cfg.keep_buffer:
            self._remove_resume_state()
        return EXIT_DIVERGED if diverged else EXIT_OK

    def _open_loggers(self, purge_step: int | None) -> None:
        """Each running member's TensorBoard events in its directory, as ``Run.make_trainer``
        writes them (events past ``purge_step`` of an interrupted launch are dropped)."""
        for m in self.running():
            writer = SummaryWriter(m.dir, purge_step=purge_step)
            m.logger = TensorboardLogger(writer, training_interval=1000, update_interval=1000)

    def _fresh_start(self) -> None:
        cfg = self.cfg
        for m in self.members:
            m.progress.rewrite([])
            m.train_collector.reset()
            if cfg.start_steps > 0:
                m.train_collector.collect(n_step=cfg.start_steps, random=True)
            m.added = cfg.start_steps
        self.env_step = cfg.start_steps
        for m in self.members:
            test = self._evaluate(m, force_best=True)
            if test is not None:
                self._record(m, test)
        self.save_checkpoint()

    def _epoch(self) -> None:
        """One epoch of every running member (shorter last one, as ``Run._epoch``)."""
        for _ in range(self.cfg.epoch_length(self.env_step)):
            t, members = time.time(), self.running()
            self._step()
            dt = time.time() - t
            for m in members:
                m.train_time += dt
            if not self.running():
                break
        self.epoch += 1
        for m in self.running():
            self._check_parameters(m)
        for m in self.running():
            test = self._evaluate(m)
            if test is not None:
                self._record(m, test)
                self._log_info(m)
        self.save_checkpoint()

    def _log_info(self, m: Member) -> None:
        """The ``info/`` scalars Tianshou's trainer writes at the end of an epoch, for ``m``."""
        if m.logger is None:
            return
        train, test = m.train_collector, m.test_collector
        timing = TimingStats(
            total_time=self.wall(),
            train_time=m.train_time,
            train_time_collect=train.collect_time,
            train_time_update=max(0.0, m.train_time - train.collect_time),
            test_time=m.test_time,
            update_speed=train.collect_step / max(m.train_time, 1e-9),
        )
        info = InfoStats(
            update_step=self.update_step,
            best_score=m.best["score"],
            best_reward=m.best["reward"],
            best_reward_std=m.best["reward_std"],
            train_step=train.collect_step,
            train_episode=train.collect_episode,
            test_step=test.collect_step,
            test_episode=test.collect_episode,
            timing=timing,
        )
        m.logger.log_info_data(dataclasses.asdict(info), self.epoch)

    def _step(self) -> None:
        """One env step of every running member, then ``updates_per_step`` group updates."""
        acts, ok = self._actions()
        for m in self.running():
            if not ok[m.index]:
                self._diverge(m, "non-finite distribution parameters while collecting")
                continue
            self._collect(m, acts[m.index])
        if not self.running():
            return
        for _ in range(int(self.cfg.updates_per_step)):
            self._update()
            if not self.running():
                return
        self.env_step += 1
        self.update_step += 1

    @torch.no_grad()
    def _actions(self) -> tuple[np.ndarray, list[bool]]:
        """A stochastic action ``[K, 1, A]`` for every member's last observation and the
        per-member finite-parameter flags (``GroupedSAC.act(deterministic=False)``)."""
        obs = np.stack([self._last_obs(m) for m in self.members])
        obs_t = torch.as_tensor(obs, device=self.device, dtype=torch.float32)
        raw1, raw2 = row_actor_raw(self.group, obs_t)
        act, _, ok = self.group.sample(raw1, raw2, self.group.check_finite)
        return act.cpu().numpy(), ok.cpu().tolist()

    @staticmethod
    def _last_obs(m: Member) -> np.ndarray:
        """The observation member ``m`` acts on next (zeros for a stopped member)."""
        obs = m.train_collector._pre_collect_obs_RO
        if m.running and obs is not None:
            return obs
        return np.zeros((1, *m.envs.observation_space.shape))

    def _collect(self, m: Member, act: np.ndarray) -> None:
        """Step member ``m``'s env with ``act`` through its collector; check the transition."""
        start = m.buffer._insertion_idx
        m.feed.action = act
        stats = m.train_collector.collect(n_step=1)
        m.added += 1
        if m.logger is not None:
            m.logger.log_training_data(dataclasses.asdict(stats), self.env_step + 1)
        if self._new_data_has_null(m, start):
            self._diverge(m, f"Encountered NaNs in buffer after {self.env_step} steps")

    def _new_data_has_null(self, m: Member, start: int) -> bool:
        """``IncrementalNullCheckMixin``'s check: whole buffer once, then the new transition."""
        if not m.null_checked:
            m.null_checked = True
            return _any_null(m.buffer._meta, slice(0, len(m.buffer)))
        return _any_null(m.buffer._meta, np.array([start % m.buffer.maxsize]))

    def _update(self) -> None:
        """One ``GroupedSAC.update`` on every member's own mini-batch."""
        size = self.cfg.batch_size
        running = [m.running for m in self.members]
        stand_in = self.running()[0].buffer  # stopped members read (then blank) its row 0
        buffers = [m.buffer if run else stand_in for m, run in zip(self.members, running)]
        indices = [
            m.buffer.sample_indices(size) if run else np.zeros(size, dtype=int)
            for m, run in zip(self.members, running)
        ]
        batch = gather_batch(buffers, indices, self.device)
        _blank(batch, [i for i, run in enumerate(running) if not run])
        stats = self.group.update(batch)
        for m in self.running():
            if bool(stats.finite[m.index]):
                m.last_stats = _stats_of(stats, m.index)
                if m.logger is not None:
                    m.logger.log_update_data(m.last_stats, self.env_step)
                continue
            values = _stats_of(stats, m.index)
            losses = ", ".join(f"{k} {v}" for k, v in values.items() if k != "alpha")
            self._diverge(m, f"non-finite loss, gradient or distribution parameter ({losses})")

    def _check_parameters(self, m: Member) -> None:
        if not self.cfg.check_finite:
            return
        for name, p in self.group.member_state_dict(m.index).items():
            if not bool(torch.isfinite(p).all()):
                self._diverge(m, f"non-finite parameter {name}")
                return

    # -- evaluation, rows, results -----------------------------------------------------
    def _evaluate(self, m: Member, force_best: bool = False) -> Any:
        """The single run's test step for member ``m`` (``None`` if it diverged)."""
        t = time.time()
        m.algo.policy.load_state_dict(self.group.member_policy_state_dict(m.index))
        try:
            m.test_collector.reset(reset_stats=False)
            test = m.test_collector.collect(n_episode=self.cfg.test_episodes)
        except DIVERGENCE as exc:
            self._diverge(m, str(exc))
            return None
        finally:
            m.test_time += time.time() - t
        rew, rew_std = float(test.returns_stat.mean), float(test.returns_stat.std)
        if rew > m.best["score"] or force_best:
            m.best = {"score": rew, "reward": rew, "reward_std": rew_std, "epoch": self.epoch}
            self.save_weights(m, "policy_best.pt")
        return test

    def _record(self, m: Member, test: Any) -> None:
        """``Run.record`` for member ``m``."""
        losses = m.last_stats if m.last_stats is not None and self.epoch > 0 else None
        counters = (self.env_step, self.update_step, self.epoch)
        row = evaluation_row(counters, self.wall(), test, losses, m.algo.alpha.value)
        m.last_test = last_test_of(row)
        m.progress.append(row)
        if m.logger is not None:
            m.logger.log_test_data(dataclasses.asdict(test), self.env_step)
        trained = self.env_step - self.cfg.start_steps
        print_evaluation(row, trained, m.train_time, prefix=f"seed {m.cfg.seed} ")

    def result(self, m: Member, status: str, reason: str | None = None) -> dict[str, Any]:
        """``Run.result`` for member ``m`` (plus ``"group"``)."""
        record = result_record(
            m.cfg,
            status,
            reason,
            last_test=m.last_test,
            best_reward=m.best["reward"],
            rows=m.progress.rows(),
            last_step=self.env_step if m.stop_step is None else m.stop_step,
            times=(m.train_time, m.test_time, self.wall()),
            refill_steps=m.refill_steps,
            where=(str(self.device), self.threads, m.envs.backend),
        )
        return {**record, "group": self.seeds}

    def _diverge(self, m: Member, reason: str) -> None:
        """Stop member ``m``: freeze it, write its ``result.json`` (status diverged)."""
        m.status, m.reason, m.stop_step = "diverged", reason, self.env_step
        self.group.freeze([m.index])
        write_json(os.path.join(m.dir, "result.json"), self.result(m, "diverged", reason))
        print(
            f"mujoco_sac.py: seed {m.cfg.seed} diverged at env step {self.env_step}: {reason} "
            "(the group goes on)",
            file=sys.stderr,
            flush=True,
        )

    def _finish(self, m: Member) -> None:
        m.status = "finished"
        self.save_weights(m, "policy_final.pt")
        result = self.result(m, "finished")
        result["buffer_kept"] = self.cfg.keep_buffer
        write_json(os.path.join(m.dir, "result.json"), result)
        print(
            f"finished {m.cfg.task} {m.cfg.variant} seed {m.cfg.seed}: final return "
            f"{result['final_return_mean']:.1f} at step {result['final_env_step']} -> {m.dir}",
            flush=True,
        )

    # -- files -------------------------------------------------------------------------
    def save_weights(self, m: Member, name: str) -> None:
        """``policy_*.pt`` in the single-run format."""
        state = {"policy": self.group.member_policy_state_dict(m.index), "config": m.cfg.to_dict()}
        ckpt._torch_save_atomic(os.path.join(m.dir, name), state)

    def save_checkpoint(self) -> None:
        """Each member's new buffer chunk, then the one group checkpoint (atomic)."""
        if not self.cfg.checkpoint:
            return
        if self.cfg.checkpoint_buffer:
            for m in self.running():  # a stopped member's buffer is not needed again
                m.chunks.save_new(m.buffer, m.added)
        state = {
            "format_version": GROUP_FORMAT,
            "seeds": self.seeds,
            "config": self.cfg.to_dict(),
            "group": self.group.state_dict(),
            "optim": {
                name: None if optim is None else optim.state_dict()
                for name, optim in self._optimizers().items()
            },
            "rng": rng_state(),
            "noise": self.noise,
            "generators": [g.get_state() for g in self.group.generators or []],
            "counters": {
                "env_step": self.env_step,
                "epoch": self.epoch,
                "update_step": self.update_step,
            },
            "wall": self.wall(),
            "members": [self._member_state(m) for m in self.members],
        }
        ckpt._torch_save_atomic(self.checkpoint_path, state, fault_hook=True)

    def _optimizers(self) -> dict[str, torch.optim.Optimizer | None]:
        g = self.group
        return {"actor": g.actor_optim, "critic": g.critic_optim, "alpha": g.alpha_optim}

    def _member_state(self, m: Member) -> dict[str, Any]:
        return {
            "seed": m.cfg.seed,
            "status": m.status,
            "reason": m.reason,
            "stop_step": m.stop_step,
            "added": m.added,
            "null_checked": m.null_checked,
            "times": {"train": m.train_time, "test": m.test_time},
            "refill_steps": m.refill_steps,
            "last_test": m.last_test,
            "last_stats": m.last_stats,
            "best": m.best,
            "buffer_rng": m.buffer._random_state.get_state(),
            "action_space_rng": [s.np_random.bit_generator.state for s in action_spaces(m.envs)],
            "chunks": m.chunks.state(m.buffer) if self.cfg.checkpoint_buffer else None,
        }

    def _remove_resume_state(self) -> None:
        if os.path.exists(self.checkpoint_path):
            os.unlink(self.checkpoint_path)
        for m in self.members:
            ckpt.remove_resume_state(m.dir)

    # -- resume ------------------------------------------------------------------------
    def _resume(self, state: dict[str, Any]) -> None:
        check_noise(state, self.noise)
        self.group.load_state_dict(state["group"])
        for name, optim in self._optimizers().items():
            if optim is not None:
                optim.load_state_dict(state["optim"][name])
        c = state["counters"]
        self.env_step, self.epoch, self.update_step = c["env_step"], c["epoch"], c["update_step"]
        self.wall_offset = state["wall"]
        refill = []
        for m, saved in zip(self.members, state["members"]):
            if self._restore_member(m, saved):
                refill.append(m)
        set_rng_state(state["rng"])
        for generator, saved_state in zip(self.group.generators or [], state["generators"]):
            generator.set_state(saved_state)
        for m, saved in zip(self.members, state["members"]):
            m.buffer._random_state.set_state(saved["buffer_rng"])
        if refill:
            self._refill(refill)
        print(f"resumed group {self.seeds} at env step {self.env_step} (epoch {self.epoch})")

    def _restore_member(self, m: Member, saved: dict[str, Any]) -> bool:
        """Member ``m`` as checkpointed; whether its buffer must be refilled."""
        m.status, m.reason, m.stop_step = saved["status"], saved["reason"], saved["stop_step"]
        m.added, m.null_checked = saved["added"], saved["null_checked"]
        m.train_time, m.test_time = saved["times"]["train"], saved["times"]["test"]
        m.refill_steps, m.last_test = saved["refill_steps"], saved["last_test"]
        m.last_stats, m.best = saved["last_stats"], saved["best"]
        for space, rng in zip(action_spaces(m.envs), saved["action_space_rng"]):
            space.np_random.bit_generator.state = rng
        result = os.path.join(m.dir, "result.json")
        if m.running and os.path.exists(result) and read_json(result).get("status") == "diverged":
            done = read_json(result)  # diverged after the checkpoint: it stays diverged
            m.status, m.reason, m.stop_step = "diverged", done.get("reason"), done["last_step"]
        if not m.running:
            self.group.freeze([m.index])
            return False
        if os.path.exists(result):
            os.unlink(result)
        m.progress.truncate_after(self.env_step)
        if saved["chunks"] is not None and self.cfg.checkpoint_buffer:
            m.chunks.restore(saved["chunks"], m.buffer)
            _close_buffer_episode(m.buffer)
        m.train_collector.reset(reset_buffer=False)
        return saved["chunks"] is None or not self.cfg.checkpoint_buffer

    def _refill(self, members: list[Member]) -> None:
        """``Run.refill``: refill the listed members' buffers with the current policies (group
        draws; not counted in ``env_step``)."""
        n = min(self.cfg.start_steps or self.cfg.batch_size, self.cfg.buffer_size)
        print(f"resume: replay buffers not checkpointed; refilling {n} steps", flush=True)
        for _ in range(n):
            acts, _ = self._actions()
            for m in members:
                m.feed.action = acts[m.index]
                m.train_collector.collect(n_step=1)
                m.added += 1
        for m in members:
            m.refill_steps += n


def row_actor_raw(group: GroupedSAC, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``GroupedSAC.actor_raw`` for one observation per member (``[K, 1, obs]``), bitwise what
    each member's own ``nn.Linear`` actor computes.

    A one-row product takes another kernel in ``baddbmm`` than in ``F.linear`` (a matrix-vector
    product over the ``[out, in]`` layout; measured: ~1e-7 apart), so the collection forward
    runs per member with ``F.linear`` on ``[out, in]`` copies of the stacked weights. With it a
    group's collection draws what the single run draws (the gradient steps, at ``B > 1``,
    are bitwise anyway, see ``harness.grouped``).
    """
    params = [p.detach() for p in group.actor]
    weights = [params[i].transpose(1, 2).contiguous() for i in range(0, len(params), 2)]
    biases = [params[i][:, 0] for i in range(1, len(params), 2)]
    n = len(group.trunk_relus)
    out1, out2 = [], []
    for k in range(group.k):
        x = obs[k].flatten(1)
        for i, relu in enumerate(group.trunk_relus):
            x = F.linear(x, weights[i][k], biases[i][k])
            if relu:
                x = F.relu(x, inplace=True)
        out1.append(F.linear(x, weights[n][k], biases[n][k]))
        out2.append(F.linear(x, weights[n + 1][k], biases[n + 1][k]))
    return torch.stack(out1), torch.stack(out2)


def _blank(batch: GroupBatch, members: list[int]) -> None:
    """Zero the mini-batch slices of stopped members (their values are discarded anyway)."""
    if not members:
        return
    for tensor in (batch.obs, batch.act, batch.rew, batch.obs_next):
        tensor[members] = 0
    batch.terminated[members] = False


def _close_buffer_episode(buffer: ReplayBuffer) -> None:
    """``Run._close_buffer_episode``: the episode in flight at the kill is cut."""
    if len(buffer) == 0:
        return
    last = (buffer._insertion_idx - 1) % buffer.maxsize
    buffer.truncated[last] = True
    buffer.done[last] = True
    buffer._ep_return, buffer._ep_len = 0.0, 0
    buffer._ep_start_idx = buffer._insertion_idx


# ----------------------------------------------------------------------------- directories


def load_group_checkpoint(path: str) -> dict[str, Any]:
    """Read a group checkpoint; :class:`CheckpointError` when unreadable."""
    try:
        state = torch.load(path, weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means unreadable
        raise ckpt.CheckpointError(f"unreadable checkpoint {path}: {type(exc).__name__}") from None
    if not isinstance(state, dict) or state.get("format_version") != GROUP_FORMAT:
        raise ckpt.CheckpointError(f"checkpoint {path} has an unknown format")
    return state


def prepare_group(cfg: Config, seeds: Sequence[int]) -> dict[str, Any] | None | bool:
    """``prepare_run_dir`` for a group: the checkpoint to resume, ``None`` (fresh start) or
    ``False`` (every member already done); refusals raise :class:`UsageError`."""
    seeds = check_seeds(seeds)
    try:
        check_writable(cfg.logdir)
    except OSError as exc:
        raise UsageError(f"cannot write to --logdir {cfg.logdir!r}: {exc.strerror}") from None
    if cfg.resume and cfg.overwrite:
        raise UsageError("--resume and --overwrite exclude each other")
    cfgs = member_configs(cfg, seeds)
    if cfg.overwrite:
        return None
    dirs = [c.run_dir for c in cfgs]
    done = [os.path.exists(os.path.join(d, "result.json")) for d in dirs]
    path = os.path.join(dirs[0], GROUP_CHECKPOINT)
    if not cfg.resume:
        for d, finished in zip(dirs, done):
            if finished:
                raise UsageError(f"run {d} is already finished; pass --overwrite to start it again")
            if os.path.exists(os.path.join(d, "config.json")):
                raise UsageError(f"unfinished run in {d}; pass --resume to continue or --overwrite")
        return None
    if all(done):
        return _continuation(cfgs, seeds, path)
    if os.path.exists(path):
        return _load_matching(path, seeds, cfgs[0])
    for d in dirs[1:]:  # the checkpoint of a group listed in another order
        if os.path.exists(os.path.join(d, GROUP_CHECKPOINT)):
            other = load_group_checkpoint(os.path.join(d, GROUP_CHECKPOINT))["seeds"]
            raise UsageError(f"{d} holds the checkpoint of the group --seeds {other}; resume that")
    for d, finished in zip(dirs, done):
        if finished:
            raise UsageError(
                f"run {d} is already finished and no group checkpoint is left to resume; "
                "leave its seed out or pass --overwrite"
            )
        if os.path.exists(os.path.join(d, ckpt.CHECKPOINT)):
            raise UsageError(f"run {d} holds a single-run checkpoint; resume it on its own")
    return None


def check_noise(state: dict[str, Any], noise: str) -> None:
    """A group checkpoint resumes only with the noise mode it was trained with."""
    if state["noise"] != noise:
        raise ckpt.CheckpointError(
            f"checkpoint mismatch: group noise is {state['noise']!r} in the checkpoint, "
            f"{noise!r} now"
        )


def _load_matching(path: str, seeds: list[int], cfg: Config) -> dict[str, Any]:
    """The group checkpoint at ``path``, refused unless it is of ``seeds`` and ``cfg``."""
    state = load_group_checkpoint(path)
    if state["seeds"] != seeds:
        raise UsageError(f"the group checkpoint {path} is of --seeds {state['seeds']}, not {seeds}")
    ckpt.check_matches(state["config"], cfg.to_dict())
    return state


def _continuation(cfgs: list[Config], seeds: list[int], path: str) -> dict[str, Any] | bool:
    """``--resume`` of a group whose members all have a ``result.json``: its checkpoint when
    every member finished below ``--total-steps`` (kept by ``--keep-buffer``), else ``False``."""
    cfg, dirs = cfgs[0], [c.run_dir for c in cfgs]
    results = [read_json(os.path.join(d, "result.json")) for d in dirs]
    last = [r.get("last_step") for r in results]
    finished = all(r.get("status") == "finished" for r in results)
    if not finished or not all(isinstance(n, int) and n < cfg.total_steps for n in last):
        return False
    if not os.path.exists(path):
        raise UsageError(
            f"group {dirs[0]} finished at env step {last[0]} and its replay buffers and "
            "checkpoint were deleted; to continue a group, train it with --keep-buffer"
        )
    state = _load_matching(path, seeds, cfg)
    if any(state["counters"]["env_step"] != n for n in last):
        raise UsageError(f"group checkpoint {path} is not at the members' last step {last[0]}")
    return state


def write_group_config(run: GroupRun) -> None:
    """Each member's ``config.json`` (``write_config``) with ``"group": [seeds]``."""
    for m in run.members:
        view = _ConfigView(run.device, run.threads, m.envs)
        write_config(m.cfg, view)  # type: ignore[arg-type]
        path = os.path.join(m.dir, "config.json")
        write_json(path, {**read_json(path), "group": run.seeds})


@dataclass
class _ConfigView:
    """What ``write_config`` reads from a :class:`Run`."""

    device: torch.device
    threads: int
    envs: EnvBundle


def execute_group(cfg: Config, seeds: Sequence[int], noise: Noise = "per_member") -> int:
    """Run (or resume) a group; the exit code (0 all finished, 3 any diverged)."""
    state = prepare_group(cfg, seeds)
    dirs = [c.run_dir for c in member_configs(cfg, check_seeds(seeds))]
    if state is False:
        print(f"group {list(seeds)} already finished; nothing to resume", flush=True)
        return EXIT_OK
    if isinstance(state, dict):
        check_noise(state, noise)
    for d in dirs:
        if cfg.overwrite and os.path.isdir(d):
            shutil.rmtree(d)
        os.makedirs(d, exist_ok=True)
        ckpt.remove_partial_writes(d)
        if state is None:
            remove_stale_outputs(d)
            for name in (GROUP_CHECKPOINT, "result.json"):
                if os.path.exists(os.path.join(d, name)):
                    os.unlink(os.path.join(d, name))
    run = GroupRun(cfg, seeds, noise)
    write_group_config(run)
    return run.train(state if isinstance(state, dict) else None)
