#!/usr/bin/env python
"""Per-run gradient-update time of grouped runs against Tianshou's single ``SAC.update``.

    python benchmarks/grouped_update.py                 # K = 1, 2, 5, 10; beta_omt; 256x256
    python benchmarks/grouped_update.py --ks 1 5 --reps 3 --updates 10
    python benchmarks/grouped_update.py --quick         # smoke test (tiny networks)
    python benchmarks/grouped_update.py --ks 1 5 --modes per_member compiled --precision bf16

What is timed: ``--updates`` consecutive gradient updates (mini-batch gathering included) of
Tianshou's ``SAC.update`` on one harness algorithm (:func:`harness.policy.build_algorithm`, the
``--reference-update`` path's update) and of a :class:`harness.update.GroupedSAC` of K members
(``gather_batch`` + ``update``, the engine's update), Hopper's dimensions (obs 11, action 3),
batch 256, the paper's 256x256 networks, fp32, one thread, from a replay buffer of random
transitions. Grouped modes: ``shared`` (one noise draw for all members), ``per_member`` (the
engine's default: a generator per member, per-member draws) and ``foreach``
(``per_member`` with Adam's foreach form, ``--no-fused-adam``; the others use the engine's
default fused kernel); ``compiled`` (not run by default) is ``per_member`` with the group's
forward passes (``actor_raw``, ``q_values``: products, ReLUs and their backward) through
``torch.compile`` -- the trial of the pure-tensor parts (``docs/throughput.md``). Only the
update is timed: whole training steps, environment included, are
``benchmarks/throughput.py``'s.

Measurements are interleaved: every repetition times every configuration once, in an order
rotated by one per repetition, so load changes hit all alike; the table gives the median over
``--reps`` repetitions of the time per update and per run (update time / K) and the per-run
speed-up over ``SAC.update``. The machine's load average (``os.getloadavg()``) is printed
before and after: on a shared machine the absolute numbers move, the ratios less.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import harness  # noqa: E402,F401  (first: keeps TensorFlow out of TensorBoard's import)

# isort: split
import gymnasium as gym  # noqa: E402
import torch  # noqa: E402
from tianshou.data import Batch, ReplayBuffer  # noqa: E402
from tianshou.utils.torch_utils import policy_within_training_step  # noqa: E402

from harness.batches import gather_batch  # noqa: E402
from harness.config import Config  # noqa: E402
from harness.envs import EnvBundle  # noqa: E402
from harness.machine import (  # noqa: E402
    PrecisionError,
    describe_cpu,
    machine_facts,
    resolve_precision,
)
from harness.policy import build_algorithm  # noqa: E402
from harness.seeding import seed_everything  # noqa: E402
from harness.update import GroupedSAC  # noqa: E402

OBS_DIM, ACT_DIM = 11, 3
"""Hopper-v4's observation and action dimensions."""
MODES = ("shared", "per_member", "foreach", "compiled")
"""The grouped configurations (module docstring); the first three run by default."""

CPU = torch.device("cpu")
SINGLE = "SAC.update"
"""The baseline: Tianshou's update of one run."""


def spaces_only() -> EnvBundle:
    """An ``EnvBundle`` with Hopper's spaces and no environments (``build_algorithm`` reads
    only the spaces)."""
    obs = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float64)
    act = gym.spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32)
    return EnvBundle(None, None, obs, act, "none")


def random_buffer(
    n: int, seed: int = 0, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM
) -> ReplayBuffer:
    """``n`` random transitions (Gaussian observations and rewards, uniform actions, 1 % ends)."""
    rng = np.random.default_rng(seed)
    buffer = ReplayBuffer(n)
    for _ in range(n):
        end = bool(rng.random() < 0.01)
        batch = Batch(
            obs=rng.normal(size=obs_dim),
            act=rng.uniform(-1, 1, act_dim),
            rew=float(rng.normal()),
            terminated=end,
            truncated=False,
            obs_next=rng.normal(size=obs_dim),
        )
        buffer.add(batch)
    return buffer


def single_step(cfg: Config, envs: EnvBundle, buffer: ReplayBuffer, batch: int) -> Callable:
    """One Tianshou ``SAC.update`` per call."""
    seed_everything(0)
    algo = build_algorithm(cfg, envs, CPU)

    def step() -> None:
        with policy_within_training_step(algo.policy):
            algo.update(buffer, batch)

    return step


def group_step(
    cfg: Config,
    envs: EnvBundle,
    buffer: ReplayBuffer,
    batch: int,
    k: int,
    mode: str,
    precision: str = "fp32",
) -> Callable:
    """One grouped update of ``k`` members per call (each member its own indices), its
    hidden layers in ``precision`` (``--precision``)."""
    algos = []
    for seed in range(k):
        seed_everything(seed)
        algos.append(build_algorithm(cfg, envs, CPU))
    fused = mode != "foreach"
    noise = "shared" if mode == "shared" else "per_member"
    gens = [torch.Generator().manual_seed(s) for s in range(k)] if noise == "per_member" else None
    group = GroupedSAC(algos, noise=noise, generators=gens, fused_adam=fused, precision=precision)
    if mode == "compiled":  # the instance's methods: the class stays as it is
        group.actor_raw = torch.compile(group.actor_raw, dynamic=False)
        group.q_values = torch.compile(group.q_values, dynamic=False)
    rng = np.random.default_rng(1)

    def step() -> None:
        idx = [rng.integers(0, len(buffer), batch) for _ in range(k)]
        group.update(gather_batch([buffer] * k, idx, CPU))

    return step


def time_updates(step: Callable, n: int) -> float:
    """Seconds per update over ``n`` consecutive updates."""
    t = time.perf_counter()
    for _ in range(n):
        step()
    return (time.perf_counter() - t) / n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ks", type=int, nargs="+", default=[1, 2, 5, 10])
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES[:3]))
    parser.add_argument("--dist", default="beta_omt")
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--updates", type=int, default=20, help="timed updates per measurement")
    parser.add_argument("--warmup", type=int, default=3, help="untimed updates per config")
    parser.add_argument("--quick", action="store_true", help="tiny settings (smoke test)")
    parser.add_argument("--out", help="also write the markdown table to this file")
    parser.add_argument(
        "--precision",
        choices=("fp32", "bf16"),
        default="fp32",
        help="the groups' hidden layers (Tianshou's SAC.update stays fp32); bf16 only where "
        "mujoco_sac.py allows it",
    )
    args = parser.parse_args()
    if args.quick:
        args.ks, args.hidden, args.reps, args.updates, args.warmup = [1, 2], [32, 32], 2, 3, 1
    torch.set_num_threads(1)
    if args.precision == "bf16":
        try:
            resolve_precision("bf16", CPU, 1)
        except PrecisionError as exc:
            print(f"grouped_update.py: {exc}", file=sys.stderr)
            sys.exit(2)
    torch.distributions.Distribution.set_default_validate_args(False)
    load_before = os.getloadavg()
    envs = spaces_only()
    cfg = Config(dist=args.dist, hidden_sizes=args.hidden, ad_backend="torch")
    buffer = random_buffer(2000 if args.quick else 10000)
    configs: dict[tuple[str, int], Callable] = {
        (SINGLE, 1): single_step(cfg, envs, buffer, args.batch)
    }
    for mode in args.modes:
        for k in args.ks:
            configs[(mode, k)] = group_step(cfg, envs, buffer, args.batch, k, mode, args.precision)
    for step in configs.values():
        time_updates(step, args.warmup)
    times: dict[tuple[str, int], list[float]] = {key: [] for key in configs}
    keys = list(configs)
    for rep in range(args.reps):
        order = keys[rep % len(keys) :] + keys[: rep % len(keys)]
        for key in order:
            times[key].append(time_updates(configs[key], args.updates))
    load_after = os.getloadavg()
    print(report(args, times, load_before, load_after))
    if args.out:
        Path(args.out).write_text(report(args, times, load_before, load_after) + "\n")


def report(
    args: argparse.Namespace,
    times: dict[tuple[str, int], list[float]],
    load_before: tuple[float, float, float],
    load_after: tuple[float, float, float],
) -> str:
    """The markdown table (medians over repetitions)."""
    base = statistics.median(times[(SINGLE, 1)])
    facts = machine_facts("cpu", torch.get_num_threads())
    lines = [
        f"Machine: {describe_cpu(facts)}; torch CPU capability {facts['cpu_capability']}; "
        f"{facts['torch_threads']} torch thread(s); torch {facts['torch_version']}, "
        f"MKL {facts['mkl_version'] or '-'}",
        "",
        f"Grouped update, {args.dist}, hidden {args.hidden}, batch {args.batch}, obs {OBS_DIM}, "
        f"act {ACT_DIM}, groups {args.precision}, SAC.update fp32 (median of {args.reps} x "
        f"{args.updates} updates)",
        f"load average before {fmt_load(load_before)}, after {fmt_load(load_after)} "
        f"({os.cpu_count()} CPUs)",
        "",
        "| update | K | ms per update | ms per run | per-run speed-up vs SAC.update |",
        "|---|---:|---:|---:|---:|",
    ]
    for (mode, k), values in times.items():
        t = statistics.median(values)
        lines.append(
            f"| {mode} | {k} | {1e3 * t:.2f} | {1e3 * t / k:.2f} | {base / (t / k):.2f}x |"
        )
    return "\n".join(lines)


def fmt_load(load: tuple[float, float, float]) -> str:
    return "/".join(f"{x:.2f}" for x in load)


if __name__ == "__main__":
    main()
