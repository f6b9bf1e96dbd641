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
* **outputs**: each member writes its own run directory (:mod:`harness.runfiles`,
  :mod:`harness.runlog`); the loop, checkpoints, resume and divergence are the driver's
  (:mod:`harness.driver`).

Noise (``--group-noise``): ``per_member`` (default) gives member k its own
``torch.Generator``, started in the state torch's global generator has right after member k
is built, so a member draws the stream its group of one draws. ``shared``: one draw from the
global generator for all members.

Divergence: a member whose actor gives non-finite distribution parameters or whose Beta-AD
sampler fails while collecting, whose new transition holds NaN, whose update fails a check,
whose evaluation fails or whose parameters are non-finite at an epoch's end is frozen in the
group and stops (:meth:`harness.driver.Driver.diverge`); the others go on. Exit code 0 when
every member finished, 3 when any diverged.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import torch
from tianshou.data import Batch, ReplayBuffer
from tianshou.data.stats import InfoStats, TimingStats

from harness import runlog, stacking
from harness import tianshou_compat as compat
from harness.batches import gather_batch
from harness.collect import StepCollector
from harness.config import Config
from harness.driver import Driver, Run, launch
from harness.envs import EnvBundle, make_envs, rewind_test_envs, warmup_space
from harness.policy import (
    FamilySACPolicy,
    NoGradCollector,
    NonFiniteParameterError,
    build_algorithm,
    evaluation_collector,
)
from harness.runfiles import member_configs
from harness.runstate import Counters
from harness.seeding import derive_seed, seed_everything
from harness.streams import stream_after_build
from harness.update import GroupedSAC, GroupedStats


@dataclass
class Member:
    """What member ``run.index`` trains with besides the group: its envs, its harness policy
    (the weights of each evaluation are loaded into it), its collectors and the alpha value it
    was built with (the initial row's)."""

    run: Run
    envs: EnvBundle
    policy: FamilySACPolicy
    train_collector: StepCollector
    test_collector: NoGradCollector
    initial_alpha: float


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
        kind = value.dtype.kind
        if kind in "biu":  # bools and integers hold no null
            return False
        part = value[idx]
        if kind in "fc":  # pandas.isnull of a float array is isnan (inf is not null)
            return bool(np.isnan(part).any())
        return bool(np.any(pd.isnull(part)))
    return bool(np.any(pd.isnull(value)))


def build_member(driver: Driver, index: int, cfg: Config) -> tuple[Any, Member]:
    """Member ``index``: seeded, then its envs, algorithm and buffer (this order fixes every
    stream of seed ``cfg.seed``); the algorithm goes into the group."""
    seed_everything(cfg.seed)
    envs = make_envs(cfg.task, cfg.seed, min(cfg.test_episodes, 10), cfg.envpool)
    algo = build_algorithm(cfg, envs, driver.device)
    buffer = ReplayBuffer(cfg.buffer_size, random_seed=derive_seed(cfg.seed, "buffer"))
    member = Member(
        run=driver.make_run(index, cfg, buffer, envs),
        envs=envs,
        policy=algo.policy,
        train_collector=StepCollector(algo.policy, envs.train, buffer),
        test_collector=evaluation_collector(algo.policy, envs.test),
        initial_alpha=algo.alpha.value,
    )
    return algo, member


def last_obs(m: Member) -> np.ndarray:
    """The observation member ``m`` acts on next (zeros for a stopped member)."""
    obs = m.train_collector.obs
    if m.run.running and obs is not None:
        return obs
    return np.zeros((1, *m.envs.observation_space.shape))


def new_data_has_null(run: Run, start: int) -> bool:
    """Tianshou's ``buffer.hasnull()`` check, each transition once: the whole buffer at
    the first step, then only the new transition."""
    stored = compat.stored(run.buffer)
    if not run.state.null_checked:
        run.state.null_checked = True
        return any_null(stored, slice(0, len(run.buffer)))
    return any_null(stored, np.array([start % run.buffer.maxsize]))


def info_stats(m: Member, wall: float, update_step: int) -> InfoStats:
    """The ``info/`` scalars Tianshou's trainer writes at the end of an epoch."""
    state, train, test = m.run.state, m.train_collector, m.test_collector
    timing = TimingStats(
        total_time=wall,
        train_time=state.train_time,
        train_time_collect=train.collect_time,
        train_time_update=max(0.0, state.train_time - train.collect_time),
        test_time=state.test_time,
        update_speed=train.collect_step / max(state.train_time, 1e-9),
    )
    return InfoStats(
        update_step=update_step,
        best_score=state.best["score"],
        best_reward=state.best["reward"],
        best_reward_std=state.best["reward_std"],
        train_step=train.collect_step,
        train_episode=train.collect_episode,
        test_step=test.collect_step,
        test_episode=test.collect_episode,
        timing=timing,
    )


BAR_ETA_EVERY = 100
"""Env steps between updates of the progress bar's ETA."""


def progress_bar(steps: int, epoch: int) -> Any:
    """``--progress-bar``: a tqdm bar over an epoch's env steps (on stderr); its postfix is the
    command's ETA (:func:`bar_eta`)."""
    from tqdm import tqdm

    return tqdm(total=steps, desc=f"Epoch #{epoch}", unit="step", dynamic_ncols=True)


def bar_eta(bar: Any, pace: runlog.Pace, env_step: int) -> None:
    """Show the time left to ``--total-steps`` on ``bar`` (drawn at its next refresh)."""
    bar.set_postfix_str(runlog.eta_text(pace.eta_now(env_step)), refresh=False)


class Engine(Driver):
    """K runs of ``cfg`` with ``seeds`` trained together (see the module docstring)."""

    ENGINE = "grouped"

    def __init__(self, cfg: Config, seeds: Sequence[int]) -> None:
        super().__init__(cfg, seeds)
        self.members: list[Member] = []
        algos, generators = [], []
        for i, c in enumerate(member_configs(cfg, self.seeds)):
            algo, member = build_member(self, i, c)
            self.members.append(member)
            self.runs.append(member.run)
            algos.append(algo)
            generators.append(stream_after_build(self.device))
        per_member = cfg.group_noise == "per_member"
        self.group = GroupedSAC(
            algos,
            noise=cfg.group_noise,
            generators=generators if per_member else None,
            precision=cfg.precision,
            fused_adam=cfg.fused_adam,
        )
        self.env_step = self.epoch = self.update_step = 0

    # -- the path's part of the driver --------------------------------------------------
    def counters(self) -> Counters:
        return Counters(self.env_step, self.epoch, self.update_step)

    def set_counters(self, counters: Counters) -> None:
        self.env_step, self.epoch = counters.env_step, counters.epoch
        self.update_step = counters.update_step

    def policy_state(self, run: Run) -> dict[str, Any]:
        return self.group.member_policy_state_dict(run.index)

    def stopped(self, run: Run) -> None:
        self.group.freeze([run.index])

    def restored(self, run: Run) -> None:
        """Exact resume: member ``run``'s envs re-simulated to the checkpoint (its train env
        through its buffer, its test envs through the evaluations' resets); where the train
        env cannot be, its episode in flight is cut and it starts a new one
        (``docs/checkpoints.md#resume``)."""
        m = self.members[run.index]
        rewound = rewind_test_envs(m.envs.test, self.cfg.test_episodes, self.epoch + 1)
        space = warmup_space(run.spaces[0], run.cfg.seed)
        replayed = m.train_collector.replay(self.cfg.start_steps, space)
        runlog.replayed(run.cfg.seed, len(run.buffer), replayed, rewound)
        if not (replayed and rewound):
            run.state.inexact_resumes += 1
        if not replayed:
            compat.cut_episode(run.buffer)
            m.train_collector.reset(reset_buffer=False)

    def start(self) -> None:
        """Every member's uniform-random warm-up, then its initial evaluation."""
        for m in self.members:
            m.run.log.progress.rewrite([])
            m.train_collector.reset()
            m.train_collector.collect_random(self.cfg.start_steps)
            m.run.state.added = self.cfg.start_steps
        self.env_step = self.cfg.start_steps
        for m in self.members:
            self._evaluate(m, initial=True)

    def train_epoch(self) -> None:
        """One epoch of every running member (the last one shorter, so that training stops
        at ``--total-steps``), the parameter check and the evaluations."""
        steps = self.cfg.epoch_length(self.env_step)
        bar = progress_bar(steps, self.epoch + 1) if self.cfg.progress_bar else None
        if bar is not None:
            bar_eta(bar, self.pace, self.env_step)
        for i in range(steps):
            t, running = time.time(), self.running()
            self.step()
            dt = time.time() - t
            for run in running:
                run.state.train_time += dt
            if bar is not None:
                if (i + 1) % BAR_ETA_EVERY == 0:
                    bar_eta(bar, self.pace, self.env_step)
                bar.update(1)
            if not self.running():
                break
        if bar is not None:
            bar.close()
        self.epoch += 1
        for run in self.running():
            self.check_weights(run, self.group.member_state_dict(run.index).items())
        for m in self.members:
            if m.run.running:
                self._evaluate(m)

    def model_state(self) -> dict[str, Any]:
        g = self.group
        return {
            "group": g.state_dict(),
            "optim": {k: None if o is None else o.state_dict() for k, o in self._optims().items()},
            "noise": self.cfg.group_noise,
            "generators": [gen.get_state() for gen in g.generators or []],
        }

    def load_model_state(self, model: dict[str, Any]) -> None:
        self.group.load_state_dict(model["group"])
        for name, optim in self._optims().items():
            if optim is not None:
                optim.load_state_dict(stacking.one_tensor_state(model["optim"][name]))
        for generator, saved in zip(self.group.generators or [], model["generators"]):
            generator.set_state(saved)

    def _optims(self) -> dict[str, torch.optim.Optimizer | None]:
        g = self.group
        return {"actor": g.actor_optim, "critic": g.critic_optim, "alpha": g.alpha_optim}

    def refill(self, runs: list[Run], n: int) -> None:
        """Step the listed members ``n`` times with their current policies."""
        for _ in range(n):
            acts, _, _ = self._actions()
            for run in runs:
                self.members[run.index].train_collector.step(acts[run.index])
                run.state.added += 1

    # -- one env step -------------------------------------------------------------------
    def step(self) -> None:
        """One env step of every running member, then ``updates_per_step`` group updates."""
        acts, ok, failures = self._actions()
        for m in self.members:
            if not m.run.running:
                continue
            if not ok[m.run.index]:
                default = "non-finite distribution parameters while collecting"
                self.diverge(m.run, failures[m.run.index] or default)
                continue
            self._collect(m, acts[m.run.index])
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
        per-member flags of finite parameters and a working sampler, and each sampler's
        error (``None``: none)."""
        obs = np.stack([last_obs(m) for m in self.members])
        obs_t = torch.as_tensor(obs, device=self.device, dtype=torch.float32)
        raw1, raw2 = self.group.actor_raw(obs_t)
        sample = self.group.sample(raw1, raw2, self.group.check_finite)
        return sample.act.cpu().numpy(), sample.ok.cpu().tolist(), sample.failures

    def _collect(self, m: Member, act: np.ndarray) -> None:
        """Step member ``m``'s env with ``act`` into its buffer; check the transition."""
        run = m.run
        start = compat.insertion_index(run.buffer)
        m.train_collector.step(act)
        run.state.added += 1
        run.log.training(m.train_collector.stats, self.env_step + 1)
        if new_data_has_null(run, start):
            self.diverge(run, f"Encountered NaNs in buffer after {self.env_step} steps")

    def _update(self) -> None:
        """One ``GroupedSAC.update`` on every running member's own mini-batch (a stopped
        member's slot gets a zero mini-batch; its values are discarded)."""
        size = self.cfg.batch_size
        stand_in = self.running()[0].buffer
        buffers = [r.buffer if r.running else stand_in for r in self.runs]
        indices = [
            r.buffer.sample_indices(size) if r.running else np.zeros(size, dtype=int)
            for r in self.runs
        ]
        batch = gather_batch(buffers, indices, self.device)
        stopped = [r.index for r in self.runs if not r.running]
        if stopped:
            for tensor in (batch.obs, batch.act, batch.rew, batch.obs_next):
                tensor[stopped] = 0
            batch.terminated[stopped] = False
        stats = self.group.update(batch)
        for run in self.running():
            values = _stats_of(stats, run.index)
            if bool(stats.finite[run.index]):
                run.state.last_stats = values
                run.log.update(values, self.env_step)
                continue
            losses = ", ".join(f"{k} {v}" for k, v in values.items() if k != "alpha")
            default = f"non-finite loss, gradient or distribution parameter ({losses})"
            self.diverge(run, stats.failures[run.index] or default)

    # -- evaluation ---------------------------------------------------------------------
    def _evaluate(self, m: Member, initial: bool = False) -> None:
        """Member ``m``'s evaluation with the distribution mean, its row and best weights."""
        run, t = m.run, time.time()
        m.policy.load_state_dict(self.group.member_policy_state_dict(run.index))
        try:
            m.test_collector.reset(reset_stats=False)
            test = m.test_collector.collect(n_episode=self.cfg.test_episodes)
        except NonFiniteParameterError as exc:
            self.diverge(run, str(exc))
            return
        finally:
            run.state.test_time += time.time() - t
        self.improve_best(run, test, force=initial)
        self.evaluated(run, test, m.initial_alpha, tensorboard=True)
        if not initial:
            run.log.info(info_stats(m, self.wall(), self.update_step), self.epoch)


def execute(cfg: Config, seeds: Sequence[int]) -> int:
    """Run (or resume) the runs of ``seeds``; the exit code (0 all finished, 3 any
    diverged). Bad input raises :class:`harness.exits.UsageError`."""
    return launch(Engine, cfg, seeds)
