"""One SAC run: build everything from a :class:`Config`, train, evaluate, write the outputs.

Protocol (paper, Sec. 4.2, Table 3): 10^4 uniform-random warm-up steps, then one gradient
update per environment step, an evaluation of ``test_episodes`` episodes with the
distribution mean every ``epoch_steps`` env steps. ``env_step`` counts every environment step,
the warm-up included, so ``--total-steps 1000000`` is the paper's 10^6 time steps and the
evaluations fall on 10000, 15000, ..., 1000000.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import time
from dataclasses import asdict
from importlib import metadata
from typing import Any

import torch
from tianshou.algorithm import SAC
from tianshou.algorithm.modelfree.sac import AutoAlpha
from tianshou.algorithm.optim import AdamOptimizerFactory
from tianshou.data import Collector, ReplayBuffer
from tianshou.data.buffer.buffer_base import MalformedBufferError
from tianshou.trainer import OffPolicyTrainer, OffPolicyTrainerParams
from tianshou.utils import TensorboardLogger
from tianshou.utils.net.common import Net
from tianshou.utils.net.continuous import ContinuousCritic
from tianshou.utils.torch_utils import policy_within_training_step
from torch.utils.tensorboard import SummaryWriter

from distributions.beta import NonFiniteGradientError
from distributions.registry import DistOptions, get_family
from harness import checkpoint as ckpt
from harness.config import Config, UsageError
from harness.envs import EnvBundle, make_envs
from harness.fast_sac import FastSAC, IncrementalNullCheckMixin
from harness.io import ProgressCSV, check_writable, read_json, write_json
from harness.policy import DistributionActor, FamilySACPolicy, NonFiniteParameterError
from harness.seeding import derive_seed, rng_state, seed_everything, set_rng_state

EXIT_OK, EXIT_USAGE, EXIT_DIVERGED = 0, 2, 3
PACKAGES = ("torch", "tianshou", "gymnasium", "mujoco", "envpool", "numpy", "tensorflow")
PACKAGES += ("tensorflow-probability",)


class DivergenceError(FloatingPointError):
    """A loss, a gradient or a distribution parameter became NaN or infinite."""


DIVERGENCE = (
    DivergenceError,
    NonFiniteParameterError,
    NonFiniteGradientError,
    MalformedBufferError,
)


def resolve_device(device: str) -> torch.device:
    """``auto`` picks CUDA when available, else the CPU."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def resolve_threads(threads: int) -> int:
    """0 means every core this process may use."""
    return threads or len(os.sched_getaffinity(0))


def provenance() -> dict[str, Any]:
    """Package versions, git commit and machine facts for ``config.json``."""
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
        "command": sys.argv,
    }


# ----------------------------------------------------------------------------- building


def _critic(obs_dim: int, act_dim: int, hidden: list[int], device: torch.device) -> Any:
    net = Net(state_shape=obs_dim, action_shape=act_dim, hidden_sizes=hidden, concat=True)
    return ContinuousCritic(preprocess_net=net).to(device)


def build_algorithm(cfg: Config, envs: EnvBundle, device: torch.device) -> SAC:
    """SAC with the chosen family (Table 3 values).

    The update is :class:`FastSAC`, bitwise Tianshou's ``SAC.update`` (``--fused-adam``: the
    fused Adam kernel, equal to ~1e-7 per step); ``--reference-update`` runs Tianshou's own.
    """
    family = get_family(cfg.dist)
    obs_dim = int(math.prod(envs.observation_space.shape))
    act_dim = int(math.prod(envs.action_space.shape))
    actor = DistributionActor(obs_dim, act_dim, cfg.hidden_sizes).to(device)
    policy = FamilySACPolicy(
        actor=actor,
        family=family,
        options=DistOptions(tuple(sorted(cfg.ablation)), cfg.ad_backend),
        action_space=envs.action_space,
        observation_space=envs.observation_space,
        log_prob_jacobian=cfg.log_prob_jacobian,
        check_finite=cfg.check_finite,
    )
    alpha: float | AutoAlpha = cfg.alpha
    if cfg.auto_alpha:
        target = -float(act_dim) if cfg.target_entropy is None else cfg.target_entropy
        alpha = AutoAlpha(target, math.log(cfg.alpha), AdamOptimizerFactory(lr=cfg.alpha_lr))
        alpha.to(device)
    if cfg.reference_update:
        return make_sac(SAC, policy, cfg, obs_dim, act_dim, device, alpha)
    return make_sac(
        FastSAC, policy, cfg, obs_dim, act_dim, device, alpha, fused_adam=cfg.fused_adam
    )


def make_sac(
    algorithm_cls: type[SAC],
    policy: Any,
    cfg: Config,
    obs_dim: int,
    act_dim: int,
    device: torch.device,
    alpha: float | AutoAlpha,
    **extra: Any,
) -> SAC:
    """Tianshou SAC around ``policy``: twin critics, Adam, tau, gamma, 1-step TD (Table 3);
    ``extra`` goes to ``algorithm_cls`` (``fused_adam`` of :class:`FastSAC`)."""
    return algorithm_cls(
        policy=policy,
        policy_optim=AdamOptimizerFactory(lr=cfg.actor_lr),
        critic=_critic(obs_dim, act_dim, cfg.hidden_sizes, device),
        critic_optim=AdamOptimizerFactory(lr=cfg.critic_lr),
        critic2=_critic(obs_dim, act_dim, cfg.hidden_sizes, device),
        critic2_optim=AdamOptimizerFactory(lr=cfg.critic_lr),
        tau=cfg.tau,
        gamma=cfg.gamma,
        alpha=alpha,
        n_step_return_horizon=1,
        **extra,
    )


def _grad_check_hook(name: str) -> Any:
    def hook(optimizer: torch.optim.Optimizer, args: Any, kwargs: Any) -> None:
        params = [p for group in optimizer.param_groups for p in group["params"]]
        grads = [p.grad.sum() for p in params if p.grad is not None]
        if grads and not bool(torch.isfinite(torch.stack(grads)).all()):
            raise DivergenceError(f"non-finite gradient of the {name}")

    return hook


def install_gradient_checks(algo: SAC) -> None:
    """Raise :class:`DivergenceError` before any optimiser applies a NaN/inf gradient."""
    names = ["actor", "critic1", "critic2"]
    for name, opt in zip(names, [algo.policy_optim, algo.critic_optim, algo.critic2_optim]):
        opt._optim.register_step_pre_hook(_grad_check_hook(name))


class NoGradCollector(Collector):
    """Tianshou's ``Collector`` run under ``torch.no_grad()``.

    Tianshou collects with autograd on, so every environment step (training, evaluation, the
    refill after a resume) built an actor graph nobody differentiates, and Beta-AD computed
    dz/dalpha, dz/dbeta for nothing. The actions go to NumPy; samples and results are unchanged.
    """

    def collect(self, *args: Any, **kwargs: Any) -> Any:
        with torch.no_grad():
            return super().collect(*args, **kwargs)


class HarnessTrainer(IncrementalNullCheckMixin, OffPolicyTrainer):
    """Tianshou's off-policy trainer with counters we can set (warm-up offset, resume).

    Training, collection, testing and logging are Tianshou's; this subclass only (1) starts at
    given counters instead of zero, (2) checks every update's losses for NaN/inf, (3) logs
    update statistics against ``env_step`` so TensorBoard has one x-axis, (4) times the
    evaluations and (5) checks each new transition for NaN once instead of rescanning the whole
    buffer after every step (Tianshou's ``buffer.hasnull()`` makes a 10^6-step run quadratic:
    ~175 ms per step with a full buffer on a 2-core CPU).
    """

    def start(self, env_step: int, epoch: int, update_step: int, best: dict | None) -> None:
        self._env_step, self._epoch, self._start_epoch = env_step, epoch, epoch
        self._current_update_step = update_step
        self._start_time = time.time()
        self._stop_fn_flag = False
        self._env_episode = 0
        if best:
            self._best_score, self._best_reward = best["score"], best["reward"]
            self._best_reward_std, self._best_epoch = best["reward_std"], best["epoch"]

    def best(self) -> dict[str, float]:
        return {
            "score": self._best_score,
            "reward": self._best_reward,
            "reward_std": self._best_reward_std,
            "epoch": self._best_epoch,
        }

    eval_time = 0.0
    """Seconds spent in evaluations (Tianshou's sync Collector does not time them)."""

    def _test_step(self, *args: Any, **kwargs: Any) -> Any:
        t = time.time()
        try:
            return super()._test_step(*args, **kwargs)
        finally:
            self.eval_time += time.time() - t

    def initial_test(self) -> Any:
        return self._test_step(force_update_best=True, log_msg_prefix="Initial test step")[0]

    def _update_moving_avg_stats_and_log_update_data(self, update_stat: Any) -> None:
        losses = update_stat.get_loss_stats_dict()
        for key, value in losses.items():
            if value is not None and not math.isfinite(value):
                raise DivergenceError(f"non-finite {key} ({value}) at env step {self._env_step}")
        update_stat.smoothed_loss = self._update_moving_avg_stats_and_get_averaged_data(losses)
        self._logger.log_update_data(asdict(update_stat), self._env_step)


# ----------------------------------------------------------------------------- rows and results

LOSS_COLUMNS = ("actor_loss", "critic1_loss", "critic2_loss", "alpha", "alpha_loss")


def evaluation_row(
    counters: tuple[int, int, int],
    wall: float,
    test: Any,
    losses: dict[str, Any] | None,
    alpha: float,
) -> dict[str, Any]:
    """One ``progress.csv`` row: (env step, update step, epoch), wall time, the evaluation's
    return and length, and the last update's losses (``alpha`` alone before any update)."""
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
    if losses is not None:
        row.update(losses)
    else:
        row["alpha"] = alpha
    return row


def last_test_of(row: dict[str, Any]) -> dict[str, Any]:
    """The evaluation a ``result.json`` reports as final."""
    return {
        "mean": row["test_return_mean"],
        "std": row["test_return_std"],
        "env_step": row["env_step"],
    }


def print_evaluation(
    row: dict[str, Any], trained: int, train_time: float, prefix: str = ""
) -> None:
    """The console line of one evaluation."""
    speed = f"{trained / train_time:6.1f} steps/s" if train_time else "warm-up done"
    print(
        f"{prefix}env_step {row['env_step']:>8d} | test return {row['test_return_mean']:9.2f} "
        f"+- {row['test_return_std']:7.2f} | length {row['test_length_mean']:6.1f} | {speed}",
        flush=True,
    )


def result_record(
    cfg: Config,
    status: str,
    reason: str | None,
    *,
    last_test: dict[str, Any],
    best_reward: float,
    rows: list[dict[str, str]],
    last_step: int,
    times: tuple[float, float, float],
    refill_steps: int,
    where: tuple[str, int, str],
) -> dict[str, Any]:
    """``result.json`` of a run: status, final and best return, speed, times (train, test,
    wall) and where it ran (device, threads, env backend)."""
    train_time, test_time, wall = times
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
        "final_return_mean": last_test.get("mean"),
        "final_return_std": last_test.get("std"),
        "final_env_step": last_test.get("env_step"),
        "best_return_mean": best_reward,
        "best_env_step": int(best_row["env_step"]) if best_row else None,
        "last_step": last_step,
        "steps_per_s": trained / train_time if train_time > 0 else None,
        "train_time_s": round(train_time, 3),
        "test_time_s": round(test_time, 3),
        "wall_time_s": round(wall, 3),
        "refill_steps": refill_steps,
        "device": where[0],
        "threads": where[1],
        "env_backend": where[2],
    }


class Run:
    """Everything one run owns: config, envs, algorithm, buffer, collectors, trainer, files."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.dir = cfg.run_dir
        self.device = resolve_device(cfg.device)
        self.threads = resolve_threads(cfg.threads)
        torch.set_num_threads(self.threads)
        torch.distributions.Distribution.set_default_validate_args(False)
        seed_everything(cfg.seed)
        self.envs = make_envs(cfg.task, cfg.seed, min(cfg.test_episodes, 10), cfg.envpool)
        self.algo = build_algorithm(cfg, self.envs, self.device)
        if cfg.check_finite:
            install_gradient_checks(self.algo)
        # Tianshou's buffer samples minibatch indices from its own generator (seed 42 unless
        # told): seed it from the run's seed, so different seeds draw different minibatches.
        self.buffer = ReplayBuffer(cfg.buffer_size, random_seed=derive_seed(cfg.seed, "buffer"))
        self.train_collector = NoGradCollector(self.algo, self.envs.train, self.buffer)
        self.test_collector = NoGradCollector(self.algo, self.envs.test)
        self.chunks = ckpt.BufferChunks(self.dir)
        self.progress = ProgressCSV(os.path.join(self.dir, "progress.csv"))
        self.train_time = self.test_time = self.wall_offset = 0.0
        self.refill_steps = 0
        self.last_test: dict[str, float] = {}

    # -- trainer & logger ------------------------------------------------------------------
    def make_trainer(self, purge_step: int | None) -> HarnessTrainer:
        writer = SummaryWriter(self.dir, purge_step=purge_step)
        self.logger = TensorboardLogger(writer, training_interval=1000, update_interval=1000)
        params = OffPolicyTrainerParams(
            training_collector=self.train_collector,
            test_collector=self.test_collector,
            max_epochs=self.cfg.n_epochs,
            epoch_num_steps=self.cfg.epoch_steps,
            collection_step_num_env_steps=1,
            test_step_num_episodes=self.cfg.test_episodes,
            batch_size=self.cfg.batch_size,
            update_step_num_gradient_steps_per_sample=self.cfg.updates_per_step,
            logger=self.logger,
            save_best_fn=lambda algo: self.save_weights("policy_best.pt"),
            show_progress=self.cfg.progress_bar,
            verbose=False,
        )
        return HarnessTrainer(self.algo, params)

    # -- files -------------------------------------------------------------------------------
    def save_weights(self, name: str) -> None:
        state = {"policy": self.algo.policy.state_dict(), "config": self.cfg.to_dict()}
        ckpt._torch_save_atomic(os.path.join(self.dir, name), state)

    def save_checkpoint(self, trainer: HarnessTrainer) -> None:
        if not self.cfg.checkpoint:
            return
        if self.cfg.checkpoint_buffer:
            self.chunks.save_new(self.buffer, trainer._env_step)
        state = {
            "config": self.cfg.to_dict(),
            "algorithm": self.algo.state_dict(),
            "alpha_optim": self._alpha_optim_state(),
            "rng": {**rng_state(), "buffer": self.buffer._random_state.get_state()},
            "counters": {
                "env_step": trainer._env_step,
                "epoch": trainer._epoch,
                "update_step": trainer._current_update_step,
            },
            "best": trainer.best(),
            "times": {
                "train": self.train_time,
                "test": self.test_time,
                "wall": self.wall_offset + time.time() - self.t0,
            },
            "buffer": {
                "chunks": self.chunks.state(self.buffer) if self.cfg.checkpoint_buffer else None
            },
            "last_test": self.last_test,
            "refill_steps": self.refill_steps,
        }
        ckpt.save_checkpoint(self.dir, state)

    def _alpha_optim_state(self) -> Any:
        alpha = self.algo.alpha
        return alpha._optim.state_dict() if isinstance(alpha, AutoAlpha) else None

    def restore(self, state: dict[str, Any]) -> None:
        self.algo.load_state_dict(state["algorithm"])
        if state["alpha_optim"] is not None:
            self.algo.alpha._optim.load_state_dict(state["alpha_optim"])
        times = state["times"]
        self.train_time, self.test_time, self.wall_offset = (
            times["train"],
            times["test"],
            times["wall"],
        )
        self.last_test = state["last_test"]
        self.refill_steps = state["refill_steps"]
        chunks = state["buffer"]["chunks"]
        if chunks is not None and self.cfg.checkpoint_buffer:
            self.chunks.restore(chunks, self.buffer)
            self._close_buffer_episode()
        set_rng_state(state["rng"])
        self.buffer._random_state.set_state(state["rng"]["buffer"])

    def _close_buffer_episode(self) -> None:
        """The episode in flight at the kill is cut: mark its last transition truncated."""
        if len(self.buffer) == 0:
            return
        last = (self.buffer._insertion_idx - 1) % self.buffer.maxsize
        self.buffer.truncated[last] = True
        self.buffer.done[last] = True
        self.buffer._ep_return, self.buffer._ep_len = 0.0, 0
        self.buffer._ep_start_idx = self.buffer._insertion_idx

    # -- rows --------------------------------------------------------------------------------
    def record(self, trainer: HarnessTrainer, test: Any, training: Any) -> None:
        losses = None
        if training is not None:
            losses = {k: getattr(training, k) for k in LOSS_COLUMNS}
        counters = (trainer._env_step, trainer._current_update_step, trainer._epoch)
        wall = self.wall_offset + time.time() - self.t0
        row = evaluation_row(counters, wall, test, losses, self.algo.alpha.value)
        self.last_test = last_test_of(row)
        self.progress.append(row)
        print_evaluation(row, trainer._env_step - self.cfg.start_steps, self.train_time)

    def result(self, trainer: HarnessTrainer, status: str, reason: str | None = None) -> dict:
        return result_record(
            self.cfg,
            status,
            reason,
            last_test=self.last_test,
            best_reward=trainer.best()["reward"],
            rows=self.progress.rows(),
            last_step=trainer._env_step,
            times=(self.train_time, self.test_time, self.wall_offset + time.time() - self.t0),
            refill_steps=self.refill_steps,
            where=(str(self.device), self.threads, self.envs.backend),
        )

    # -- main loop ---------------------------------------------------------------------------
    def train(self, resume_state: dict[str, Any] | None) -> int:
        self.t0 = time.time()
        cfg = self.cfg
        if resume_state is None:
            trainer = self._fresh_start()
        else:
            trainer = self._resume(resume_state)
        try:
            while trainer._env_step < cfg.total_steps:
                self._epoch(trainer)
        except DIVERGENCE as exc:
            return self._diverged(trainer, exc)
        self.save_weights("policy_final.pt")
        result = self.result(trainer, "finished")
        result["buffer_kept"] = cfg.keep_buffer and cfg.checkpoint
        write_json(os.path.join(self.dir, "result.json"), result)
        self.logger.finalize()
        if not cfg.keep_buffer:
            ckpt.remove_resume_state(self.dir)
        print(
            f"finished {cfg.task} {cfg.variant} seed {cfg.seed}: final return "
            f"{result['final_return_mean']:.1f} at step {result['final_env_step']}, "
            f"{result['steps_per_s']:.1f} steps/s -> {self.dir}",
            flush=True,
        )
        return EXIT_OK

    def _fresh_start(self) -> HarnessTrainer:
        cfg = self.cfg
        self.progress.rewrite([])
        trainer = self.make_trainer(purge_step=None)
        self.train_collector.reset()
        if cfg.start_steps > 0:  # Tianshou refuses n_step=0
            self.train_collector.collect(n_step=cfg.start_steps, random=True)
        trainer.start(cfg.start_steps, 0, 0, None)
        test = trainer.initial_test()
        self.test_time += trainer.eval_time
        self.record(trainer, test, None)
        self.save_checkpoint(trainer)
        return trainer

    def _resume(self, state: dict[str, Any]) -> HarnessTrainer:
        self.restore(state)
        c = state["counters"]
        self.progress.truncate_after(c["env_step"])
        trainer = self.make_trainer(purge_step=c["env_step"] + 1)
        self.train_collector.reset(reset_buffer=False)
        if not (self.cfg.checkpoint_buffer and state["buffer"]["chunks"] is not None):
            n = min(self.cfg.start_steps or self.cfg.batch_size, self.cfg.buffer_size)
            print(
                f"resume: replay buffer not checkpointed; refilling {n} steps with the current "
                "policy (not counted in env_step)",
                flush=True,
            )
            self.refill(n)
        trainer.start(c["env_step"], c["epoch"], c["update_step"], state["best"])
        print(f"resumed {self.dir} at env step {c['env_step']} (epoch {c['epoch']})", flush=True)
        return trainer

    def refill(self, n: int) -> None:
        """Refill the buffer with ``n`` steps drawn from pi (as training collects, not the mean:
        the policy acts deterministically outside a training step)."""
        with policy_within_training_step(self.algo.policy):
            self.train_collector.collect(n_step=n)
        self.refill_steps += n

    def _epoch(self, trainer: HarnessTrainer) -> None:
        """One epoch (a shorter last one so that training stops at ``--total-steps``)."""
        trainer.params.epoch_num_steps = self.cfg.epoch_length(trainer._env_step)
        t, test_before = time.time(), trainer.eval_time
        stats = trainer.execute_epoch()
        test_dt = trainer.eval_time - test_before
        self.test_time += test_dt
        self.train_time += time.time() - t - test_dt
        self._check_parameters()
        self.record(trainer, stats.test_collect_stat, stats.training_stat)
        self.save_checkpoint(trainer)

    def _check_parameters(self) -> None:
        if not self.cfg.check_finite:
            return
        for name, p in self.algo.named_parameters():
            if not bool(torch.isfinite(p).all()):
                raise DivergenceError(f"non-finite parameter {name}")

    def _diverged(self, trainer: HarnessTrainer, exc: BaseException) -> int:
        msg = f"diverged at env step {trainer._env_step}: {exc}"
        result = self.result(trainer, "diverged", reason=str(exc))
        write_json(os.path.join(self.dir, "result.json"), result)
        self.logger.finalize()
        print(f"mujoco_sac.py: {msg} (last good checkpoint kept)", file=sys.stderr, flush=True)
        return EXIT_DIVERGED


# ----------------------------------------------------------------------------- run directory


def prepare_run_dir(cfg: Config) -> dict[str, Any] | None | bool:
    """Decide fresh start, resume or refusal before anything is written.

    :return: the checkpoint to resume from, ``None`` for a fresh start, or ``False`` when
        ``--resume`` finds the run already finished (nothing to do).
    """
    try:
        check_writable(cfg.logdir)
    except OSError as exc:
        raise UsageError(f"cannot write to --logdir {cfg.logdir!r}: {exc.strerror}") from None
    d = cfg.run_dir
    finished = os.path.exists(os.path.join(d, "result.json"))
    started = os.path.exists(os.path.join(d, "config.json"))
    if cfg.overwrite:
        return None
    if finished and not cfg.resume:
        raise UsageError(f"run {d} is already finished; pass --overwrite to start it again")
    if finished:
        return _continuation(cfg)
    if started and not cfg.resume:
        raise UsageError(f"unfinished run in {d}; pass --resume to continue or --overwrite")
    if not cfg.resume or not os.path.exists(os.path.join(d, ckpt.CHECKPOINT)):
        return None
    state = ckpt.load_checkpoint(d)
    ckpt.check_matches(state["config"], cfg.to_dict())
    return state


def _continuation(cfg: Config) -> dict[str, Any] | bool:
    """``--resume`` of a finished run: its checkpoint when ``--total-steps`` asks for more steps
    than it trained (it needs the state kept by ``--keep-buffer``), else ``False``."""
    d = cfg.run_dir
    result = read_json(os.path.join(d, "result.json"))
    last = result.get("last_step")
    if result.get("status") != "finished" or not isinstance(last, int) or cfg.total_steps <= last:
        return False
    if not os.path.exists(os.path.join(d, ckpt.CHECKPOINT)):
        raise UsageError(
            f"run {d} finished at env step {last} and its replay buffer and checkpoint were "
            f"deleted; to continue a run to more steps, train it with --keep-buffer"
        )
    state = ckpt.load_checkpoint(d)
    ckpt.check_matches(state["config"], cfg.to_dict())
    if state["counters"]["env_step"] != last:
        raise UsageError(f"checkpoint of {d} is not at the run's last step {last}")
    return state


def remove_stale_outputs(run_dir: str) -> None:
    """A fresh start in an existing directory (``--resume`` before any checkpoint)."""
    for name in os.listdir(run_dir):
        path = os.path.join(run_dir, name)
        if name == ckpt.BUFFER_DIR:
            shutil.rmtree(path)
        elif name == ckpt.CHECKPOINT or name.startswith("events.out.tfevents"):
            os.unlink(path)


def write_config(cfg: Config, run: Run) -> None:
    path = os.path.join(cfg.run_dir, "config.json")
    history = read_json(path).get("launches", []) if os.path.exists(path) else []
    info = provenance()
    history.append({"command": info.pop("command"), "time": time.strftime("%Y-%m-%dT%H:%M:%S")})
    data = {
        **cfg.to_dict(),
        "variant": cfg.variant,
        "n_epochs": cfg.n_epochs,
        "resolved_device": str(run.device),
        "resolved_threads": run.threads,
        "env_backend": run.envs.backend,
        "observation_dim": int(math.prod(run.envs.observation_space.shape)),
        "action_dim": int(math.prod(run.envs.action_space.shape)),
        **info,
        "launches": history,
    }
    write_json(path, data)


def execute(cfg: Config) -> int:
    """Run (or resume) one configuration; returns the process exit code."""
    state = prepare_run_dir(cfg)
    if state is False:
        print(f"run {cfg.run_dir} already finished; nothing to resume", flush=True)
        return EXIT_OK
    if cfg.overwrite and os.path.isdir(cfg.run_dir):
        shutil.rmtree(cfg.run_dir)
    os.makedirs(cfg.run_dir, exist_ok=True)
    ckpt.remove_partial_writes(cfg.run_dir)
    if state is None:
        remove_stale_outputs(cfg.run_dir)
    elif os.path.exists(os.path.join(cfg.run_dir, "result.json")):
        os.unlink(os.path.join(cfg.run_dir, "result.json"))  # continued: unfinished again
    run = Run(cfg)
    write_config(cfg, run)
    return run.train(state if isinstance(state, dict) else None)
