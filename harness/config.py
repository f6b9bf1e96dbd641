"""Command line of ``mujoco_sac.py``: every default is the paper's (Table 3, Sec. 4.2).

Validation turns bad input into :class:`UsageError` (one line, exit code 2, no traceback).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from decimal import Decimal, InvalidOperation
from typing import Any, Literal

import paper_results as paper
from harness.cli import OneLineParser
from harness.exits import UsageError
from harness.resources import check_device, check_memory, require, resolve_device, resolve_threads

PAPER_TASKS, PAPER_DISTS = paper.TASKS, paper.DISTS

Noise = Literal["shared", "per_member"]
NOISE_MODES: tuple[Noise, ...] = ("shared", "per_member")
DEFAULT_NOISE: Noise = "per_member"
"""A group's noise mode unless told otherwise (``--group-noise``; :mod:`harness.streams`)."""


@dataclass
class Config:
    """Every resolved setting of a run (written to ``config.json``)."""

    task: str = "Hopper-v4"
    dist: str = "beta_omt"
    seed: int = 0
    ablation: list[str] = field(default_factory=list)
    ad_backend: str = "tfp"
    log_prob_jacobian: bool = False
    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    batch_size: int = 256
    buffer_size: int = 1_000_000
    gamma: float = 0.99
    tau: float = 0.005
    alpha: float = 0.2
    auto_alpha: bool = False
    alpha_lr: float = 3e-4
    target_entropy: float | None = None
    updates_per_step: float = 1.0
    start_steps: int = 10_000
    total_steps: int = 1_000_000
    epoch_steps: int = 5_000
    test_episodes: int = 10
    device: str = "auto"
    threads: int = 1
    logdir: str = "experiments"
    envpool: bool = True
    resume: bool = False
    overwrite: bool = False
    checkpoint: bool = True
    checkpoint_buffer: bool = True
    progress_bar: bool = False
    check_finite: bool = True
    reference_update: bool = False
    fused_adam: bool = True
    keep_buffer: bool = False
    snapshot_every: int = 0
    snapshot_precision: str = "fp32"
    precision: str = "fp32"
    group_noise: Noise = DEFAULT_NOISE
    logger: str = "tensorboard"
    wandb_project: str | None = None
    wandb_entity: str | None = None
    wandb_group: str | None = None
    wandb_tags: list[str] = field(default_factory=list)

    @property
    def variant(self) -> str:
        """Directory name of the variant: dist plus sorted ablation suffixes, plus ``-bf16``
        with ``--precision bf16`` (so bf16 runs sit beside their fp32 runs)."""
        suffix = [] if self.precision == "fp32" else [self.precision]
        return "-".join([self.dist, *sorted(self.ablation), *suffix])

    @property
    def run_dir(self) -> str:
        return os.path.join(self.logdir, self.task, self.variant, f"seed_{self.seed}")

    @property
    def n_epochs(self) -> int:
        """Epochs after the random warm-up (env steps count the warm-up, see README); the last
        one is shorter when ``total_steps - start_steps`` is not a multiple of ``epoch_steps``."""
        return -(-(self.total_steps - self.start_steps) // self.epoch_steps)

    def epoch_length(self, env_step: int) -> int:
        """Env steps of the epoch that starts at ``env_step``: never past ``total_steps``."""
        return min(self.epoch_steps, self.total_steps - env_step)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


#: ``--precision`` values: the update's hidden layers in float32 or bfloat16; ``auto`` picks
#: bf16 where the hardware probe (:func:`harness.machine.resolve_precision`) says it pays.
PRECISIONS = ("fp32", "bf16", "auto")

#: ``--logger`` values: TensorBoard events only, or TensorBoard events and one Weights & Biases
#: run per member (:mod:`harness.tracking`).
LOGGERS = ("tensorboard", "wandb")

SEED_MAX = 2**31 - 2
"""Largest ``--seed``: EnvPool takes int32 seeds and the test envs get ``seed + 1``."""


def count(text: str) -> int:
    """An integer count that may be written ``1000000``, ``1_000_000`` or ``1e6``.

    Scientific notation must denote an integer (``1.5e3`` is 1500; ``1.5e3.5`` and ``2.5`` are
    refused); argparse turns the ``ValueError`` into a one-line error.
    """
    text = text.strip()
    try:
        return int(text)
    except ValueError:
        pass
    try:
        value = Decimal(text.replace("_", ""))
    except InvalidOperation:
        raise ValueError(text) from None
    if not value.is_finite() or value.adjusted() > 18 or value != value.to_integral_value():
        raise ValueError(text)
    return int(value)


count.__name__ = "integer"  # argparse: "invalid integer value: '1.5e3.5'"


def build_parser() -> argparse.ArgumentParser:
    """The CLI; defaults are Table 3 of the paper."""
    d = Config()
    p = OneLineParser(
        prog="mujoco_sac.py",
        description="SAC with Beta/Normal/TanhNormal policies on MuJoCo (Della Libera, 2023).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    a = p.add_argument
    a("--task", default=d.task, help=f"MuJoCo task (paper: {', '.join(PAPER_TASKS)})")
    a("--dist", default=d.dist, help=f"policy family: {', '.join(PAPER_DISTS)} or a registered one")
    a("--seed", type=int, default=None, help=f"seeds torch, numpy, Python, envs and TF ({d.seed})")
    a(
        "--seeds",
        type=int,
        nargs="+",
        default=None,
        help="train one run per seed in one process (one batched update); not with --seed",
    )
    a(
        "--group-noise",
        choices=NOISE_MODES,
        default=d.group_noise,
        help="--seeds: per_member draws each run's noise from its own seed's stream; "
        "shared: one draw for all runs",
    )
    a("--ablation", nargs="*", default=[], help="Beta ablations: no_clip non_concave softplus")
    a("--ad-backend", default=d.ad_backend, help="Beta-AD gradients: tfp (the paper's), torch")
    a("--log-prob-jacobian", action="store_true", help="add log|da/dz| of a=2z-1 to log pi")
    a("--hidden-sizes", type=int, nargs="+", default=d.hidden_sizes, help="MLP widths")
    a("--actor-lr", type=float, default=d.actor_lr)
    a("--critic-lr", type=float, default=d.critic_lr)
    a("--batch-size", type=count, default=d.batch_size)
    a("--buffer-size", type=count, default=d.buffer_size)
    a("--gamma", type=float, default=d.gamma, help="discount factor")
    a("--tau", type=float, default=d.tau, help="target smoothing, every update")
    a("--alpha", type=float, default=d.alpha, help="temperature (fixed unless --auto-alpha)")
    a("--auto-alpha", action="store_true", help="tune alpha to a target entropy")
    a("--alpha-lr", type=float, default=d.alpha_lr, help="Adam lr of log alpha (--auto-alpha)")
    a("--target-entropy", type=float, default=None, help="default: -action_dim")
    a("--updates-per-step", type=float, default=d.updates_per_step)
    a("--start-steps", type=count, default=d.start_steps, help="uniform-random warm-up steps")
    a("--total-steps", type=count, default=d.total_steps, help="env steps, warm-up included")
    a("--epoch-steps", type=count, default=d.epoch_steps, help="env steps between evaluations")
    a("--test-episodes", type=count, default=d.test_episodes, help="episodes per evaluation")
    a("--device", default=d.device, help="auto, cpu, cuda, cuda:N")
    a(
        "--threads",
        type=int,
        default=d.threads,
        help="torch/TF threads (0: all cores; 1 is robust when runs share cores)",
    )
    a("--logdir", default=d.logdir, help="root of {task}/{variant}/seed_{n}/")
    a("--no-envpool", dest="envpool", action="store_false", help="use gymnasium envs")
    a("--resume", action="store_true", help="continue from the run's last checkpoint")
    a("--overwrite", action="store_true", help="delete an existing run directory first")
    a("--no-checkpoint", dest="checkpoint", action="store_false", help="no per-epoch checkpoint")
    a(
        "--no-checkpoint-buffer",
        dest="checkpoint_buffer",
        action="store_false",
        help="keep the replay buffer out of checkpoints (resume refills it)",
    )
    a("--progress-bar", action="store_true", help="a tqdm bar per epoch, with the run's ETA")
    a("--no-check-finite", dest="check_finite", action="store_false", help="skip NaN checks")
    a(
        "--reference-update",
        action="store_true",
        help="train with Tianshou's own SAC, Collector, ReplayBuffer and OffPolicyTrainer "
        "(the oracle of the engine; one --seed)",
    )
    a(
        "--fused-adam",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="Adam in torch's fused kernel in the engine's update (default; --no-fused-adam: "
        "its foreach form, whose last-bit rounding differs)",
    )
    a(
        "--precision",
        choices=PRECISIONS,
        default=d.precision,
        help="bf16: hidden layers of the update's passes in bfloat16 (fp32 master weights, "
        "output layers, Q, losses, alpha and distributions), refused where the hardware has "
        "no fast bf16; auto: bf16 where it pays, else fp32",
    )
    a(
        "--snapshot-every",
        type=int,
        default=d.snapshot_every,
        metavar="STEPS",
        help="every STEPS env steps, a compressed checkpoint without the buffer in the first "
        "run's snapshot.pt.xz (small enough to commit; --resume continues from it where "
        "checkpoint.pt is gone, refilling the buffers); 0: none",
    )
    a(
        "--snapshot-precision",
        choices=("fp32", "bf16"),
        default=d.snapshot_precision,
        help="fp32: the checkpoint's tensors as they are; bf16: networks, targets (as "
        "differences from their critics) and Adam's second moment in bfloat16, Adam's first "
        "moment dropped (about 4x smaller)",
    )
    _tracking_flags(p)
    a(
        "--keep-buffer",
        action="store_true",
        help="keep the replay buffer of a finished run (to continue it to more --total-steps)",
    )
    return p


def _tracking_flags(p: argparse.ArgumentParser) -> None:
    """``--logger`` and the Weights & Biases flags (:mod:`harness.tracking`)."""
    a = p.add_argument
    a(
        "--logger",
        choices=LOGGERS,
        default=Config.logger,
        help="tensorboard: TensorBoard events; wandb: also one W&B run per seed, grouped by task "
        "and variant (pip install -e '.[wandb]'; WANDB_MODE=offline: local, wandb sync later)",
    )
    a("--wandb-project", default=None, help="W&B project (unset: $WANDB_PROJECT, else sac-beta)")
    a("--wandb-entity", default=None, help="W&B entity, a team or user (unset: W&B's default)")
    a("--wandb-group", default=None, help="W&B group of every run (unset: {task}-{variant})")
    a("--wandb-tags", nargs="*", default=[], metavar="TAG", help="W&B tags of every run")


def _check_tracking(cfg: Config) -> None:
    """The W&B flags go with ``--logger wandb``; W&B takes tags of 1 to 64 characters."""
    given = [f for f in ("project", "entity", "group") if getattr(cfg, f"wandb_{f}") is not None]
    given += ["tags"] if cfg.wandb_tags else []
    require(
        cfg.logger == "wandb" or not given,
        f"--wandb-{given[0] if given else ''} needs --logger wandb",
    )
    for tag in cfg.wandb_tags:
        require(1 <= len(tag) <= 64, f"--wandb-tags: a W&B tag has 1 to 64 characters, not {tag!r}")


def validate(cfg: Config, members: int = 1) -> Config:
    """Check a config for impossible values (``members``: runs in the process, each with its
    own buffer and networks); raises :class:`UsageError`."""
    from distributions.errors import AD_BACKENDS
    from distributions.registry import FAMILIES

    require(cfg.dist in FAMILIES, f"unknown dist {cfg.dist!r}; choose from {sorted(FAMILIES)}")
    _check_tracking(cfg)
    allowed = FAMILIES[cfg.dist].ablations
    for opt in cfg.ablation:
        require(
            opt in allowed,
            f"ablation {opt!r} does not apply to dist {cfg.dist!r}"
            + (f" (valid: {', '.join(allowed)})" if allowed else " (it has none)"),
        )
    require(len(set(cfg.ablation)) == len(cfg.ablation), "ablation options repeat")
    require(cfg.ad_backend in AD_BACKENDS, f"unknown --ad-backend {cfg.ad_backend!r}")
    positive = {
        "--batch-size": cfg.batch_size,
        "--buffer-size": cfg.buffer_size,
        "--total-steps": cfg.total_steps,
        "--epoch-steps": cfg.epoch_steps,
        "--test-episodes": cfg.test_episodes,
        "--actor-lr": cfg.actor_lr,
        "--critic-lr": cfg.critic_lr,
        "--alpha-lr": cfg.alpha_lr,
        "--updates-per-step": cfg.updates_per_step,
    }
    for flag, value in positive.items():
        require(value > 0, f"{flag} must be positive, got {value}")
    finite = {
        "--actor-lr": cfg.actor_lr,
        "--critic-lr": cfg.critic_lr,
        "--alpha-lr": cfg.alpha_lr,
        "--alpha": cfg.alpha,
        "--target-entropy": 0.0 if cfg.target_entropy is None else cfg.target_entropy,
    }
    for flag, value in finite.items():
        require(math.isfinite(value), f"{flag} must be finite, got {value}")
    require(
        cfg.updates_per_step >= 1 and cfg.updates_per_step == round(cfg.updates_per_step),
        f"--updates-per-step must be a whole number >= 1 (one env step is collected at a time), "
        f"got {cfg.updates_per_step}",
    )
    require(all(h > 0 for h in cfg.hidden_sizes), "--hidden-sizes must be positive")
    require(cfg.snapshot_every >= 0, f"--snapshot-every must be >= 0, got {cfg.snapshot_every}")
    require(cfg.start_steps >= 0, f"--start-steps must be >= 0, got {cfg.start_steps}")
    cores = os.cpu_count() or 1
    require(
        0 <= cfg.threads <= cores,
        f"--threads must be in [0, {cores}] (0: all cores), got {cfg.threads}",
    )
    require(0 <= cfg.seed <= SEED_MAX, f"--seed must be in [0, {SEED_MAX}], got {cfg.seed}")
    require(
        cfg.start_steps < cfg.total_steps,
        f"--start-steps ({cfg.start_steps}) must be below --total-steps ({cfg.total_steps})",
    )
    require(0.0 < cfg.gamma <= 1.0, f"--gamma must be in (0, 1], got {cfg.gamma}")
    require(0.0 < cfg.tau <= 1.0, f"--tau must be in (0, 1], got {cfg.tau}")
    require(cfg.alpha >= 0.0, f"--alpha must be >= 0, got {cfg.alpha}")
    require(not (cfg.resume and cfg.overwrite), "--resume and --overwrite exclude each other")
    require(
        cfg.batch_size <= cfg.buffer_size,
        f"--batch-size ({cfg.batch_size}) must not exceed --buffer-size ({cfg.buffer_size})",
    )
    obs_dim, act_dim = _check_task(cfg.task)
    check_memory(cfg.buffer_size, cfg.hidden_sizes, obs_dim, act_dim, members)
    check_device(cfg.device)
    return cfg


def _check_task(task: str) -> tuple[int, int]:
    """The task exists and has a continuous (``Box``) action space; its (obs, action) sizes."""
    import gymnasium as gym

    from harness.envs import probe_spaces

    require(task in gym.registry, f"unknown task {task!r} (paper: {', '.join(PAPER_TASKS)})")
    try:
        obs_space, space = probe_spaces(task)
    except Exception as exc:  # noqa: BLE001 - any failure to build the env is bad input
        raise UsageError(f"cannot make task {task!r}: {type(exc).__name__}: {exc}") from None
    require(
        isinstance(space, gym.spaces.Box),
        f"task {task!r} has a {type(space).__name__} action space; SAC here needs a continuous "
        "(Box) action space",
    )
    obs_dim = math.prod(obs_space.shape) if obs_space.shape else 1
    return int(obs_dim), int(math.prod(space.shape))


@dataclass
class Command:
    """A parsed command line: the first run's config and the seeds of its runs (one for
    ``--seed``)."""

    config: Config
    seeds: list[int] = field(default_factory=lambda: [0])


def parse_settings(argv: Sequence[str]) -> tuple[Config, list[int] | None]:
    """The settings a command line asks for and its ``--seeds`` (``None`` for ``--seed``),
    without validating them or probing the machine (``--precision`` as given); bad flags exit
    2 with one line (:class:`harness.cli.OneLineParser`)."""
    ns = vars(build_parser().parse_args(argv))
    seeds = ns.pop("seeds")
    if seeds is not None:
        require(ns["seed"] is None, "--seed and --seeds exclude each other")
        ns["seed"] = seeds[0]
    elif ns["seed"] is None:
        ns["seed"] = Config().seed
    if ns["fused_adam"] is None:  # the engine's default; Tianshou's own Adam for the oracle
        ns["fused_adam"] = not ns["reference_update"]
    return Config(**ns), seeds


def parse_command(argv: Sequence[str] | None = None) -> Command:
    """Parse and validate the command line (``--seed N`` or ``--seeds N ...``; a ``--seed`` run
    is a group of one) and resolve ``--precision`` on this machine."""
    cfg, group = parse_settings(sys.argv[1:] if argv is None else argv)
    seeds = [cfg.seed] if group is None else group
    if group is not None:
        require(len(set(seeds)) == len(seeds), f"--seeds repeat: {seeds}")
        for seed in seeds:
            require(0 <= seed <= SEED_MAX, f"--seeds must be in [0, {SEED_MAX}], got {seed}")
        require(not cfg.reference_update, "--reference-update trains one --seed, not --seeds")
    require(
        not (cfg.reference_update and cfg.precision != "fp32"),
        "--precision applies to the engine's update, not to --reference-update",
    )
    require(
        not (cfg.reference_update and cfg.fused_adam),
        "--fused-adam applies to the engine's update, not to --reference-update",
    )
    require(
        not (cfg.reference_update and cfg.snapshot_precision != "fp32"),
        "--snapshot-precision bf16 applies to the engine's networks, not to --reference-update",
    )
    cfg = validate(cfg, members=len(seeds))
    cfg.precision = _resolve_precision(cfg)
    return Command(cfg, seeds)


def _resolve_precision(cfg: Config) -> str:
    """``--precision``: fp32 as given; bf16 only where the hardware probe says it pays
    (else :class:`UsageError` naming the CPU and the measured ratio); auto picks."""
    if cfg.precision == "fp32":
        return "fp32"
    from harness.machine import PrecisionError, resolve_precision

    try:
        device = resolve_device(cfg.device)
        precision, _ = resolve_precision(cfg.precision, device, resolve_threads(cfg.threads))
    except PrecisionError as exc:
        raise UsageError(f"{exc}; use --precision fp32 or auto") from None
    return precision
