#!/usr/bin/env python
"""Training throughput: stock Tianshou SAC versus the harness's variants.

    python benchmarks/throughput.py                          # Hopper-v4, stock vs beta_omt etc.
    python benchmarks/throughput.py --variants stock beta_omt:reference beta_omt beta_omt:fused
    python benchmarks/throughput.py --variants stock beta_omt:rescan beta_omt --sweep 2
    python benchmarks/throughput.py --variants stock beta_omt beta_omt:group5 beta_omt:group5-bf16
    python benchmarks/throughput.py --quick                  # smoke test, well under a minute

What is timed: after a uniform-random warm-up of ``--warmup`` transitions (collected once and
copied into every measurement's fresh replay buffer) and ``--burn-in`` untimed training
steps, ``--steps`` training steps of Tianshou's ``OffPolicyTrainer`` (one environment step
and one gradient update each, batch 256, 256x256 networks, EnvPool, ``LazyLogger``).
Evaluation (``--eval-episodes`` deterministic episodes with the test collector) is timed
separately and never counted in training steps/s.

Variants (``--variants``):

* ``stock`` -- Tianshou's own ``SAC`` + ``SACPolicy`` + ``ContinuousActorProbabilistic``
  (tanh-Gaussian, state-dependent sigma, as in Tianshou's MuJoCo example) with the same
  critics, optimisers, collector, buffer and plain ``OffPolicyTrainer``;
* ``DIST[+ABLATION...][:MODE]`` -- the harness's algorithm for that family, built by
  ``harness.run.build_algorithm`` from a ``harness.config.Config``, with the gradient checks
  ``Run`` installs and the harness's ``HarnessTrainer`` (once-per-transition NaN check,
  ``IncrementalNullCheckMixin``). MODE ``default`` (no suffix): the CLI's default update,
  :class:`harness.fast_sac.FastSAC` with single-tensor Adam (bitwise Tianshou's);
  ``fused``: ``--fused-adam``; ``reference``: ``--reference-update`` (Tianshou's
  ``SAC.update``); ``rescan``: Tianshou's ``SAC.update`` *and* Tianshou's whole-buffer NaN
  rescan after every step (Tianshou's trainer as it ships).

* ``DIST:groupK[-bf16][-shared]`` -- ``mujoco_sac.py --seeds 0 .. K-1`` (``GroupRun``, fp32
  or ``--precision bf16``, per-member noise or ``--group-noise shared``): each timed step is
  one environment step of every member and one grouped update; "steps/s per run" is per
  member, "in all" is K times that. The summary adds the K = 5 goals these variants allow and
  each variant's fraction of the matrix-product bound (282 M multiply-adds per run-step at the
  measured 256^3 rate).

Measurements are interleaved: every repetition runs every variant once, in an order rotated by
one per repetition, so a change in machine load hits all variants alike; each row records
``os.getloadavg()`` before and after. The summary gives medians and each variant's ratio to
the median of ``stock``.

``--sweep N`` measures N concurrent single-thread training processes against one alone (each
a ``--worker`` subprocess of this script; the timed phases start together on a signal), i.e.
what a sweep of independent runs gains from more jobs on this machine.

Results: ``--out PREFIX`` writes ``PREFIX.csv`` (one row per measurement) and ``PREFIX.md``
(summary tables); default ``benchmarks/results/throughput_<time>`` (git-ignored).
"""

from __future__ import annotations

import argparse
import cProfile
import csv
import json
import math
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import harness  # noqa: E402,F401  (first: keeps TensorFlow out of TensorBoard's import)

RESULT_TAG = "THROUGHPUT_RESULT "
READY_TAG = "THROUGHPUT_READY"


MODES = {
    "default": ("default", True),
    "fused": ("fused", True),
    "reference": ("reference", True),
    "rescan": ("reference", False),
}
"""Variant suffix -> (update: ``default``/``fused``/``reference``, incremental NaN check?).

``default``, ``fused`` and ``reference`` are the CLI's default, ``--fused-adam`` and
``--reference-update``; ``rescan`` adds Tianshou's whole-buffer NaN rescan after every step
(with the harness's no-autograd collector, as every harness variant)."""


@dataclass(frozen=True)
class Variant:
    """One thing to measure: stock Tianshou SAC, or a harness family with one update mode."""

    label: str
    stock: bool = False
    dist: str = ""
    ablation: tuple[str, ...] = ()
    update: str = "default"
    fast_trainer: bool = True
    ad_backend: str = "tfp"
    group: int = 0
    precision: str = "fp32"
    noise: str = "per_member"

    @property
    def members(self) -> int:
        """Runs trained by one measurement (1 unless grouped)."""
        return max(1, self.group)


GROUP_MODE = re.compile(r"group(\d+)(?:-(fp32|bf16))?(-shared)?$")
"""``:groupK[-bf16][-shared]``: ``mujoco_sac.py --seeds`` with K members (``GroupRun``), in
bf16, with ``--group-noise shared``."""


def parse_variant(spec: str) -> Variant:
    """``stock`` or ``DIST[@AD_BACKEND][+ABLATION...][:default|:fused|:reference|:rescan|
    :groupK|:groupK-bf16]``."""
    if spec == "stock":
        return Variant("stock", stock=True)
    base, _, mode = spec.partition(":")
    mode = mode or "default"
    grouped = GROUP_MODE.match(mode)
    if grouped and int(grouped.group(1)) < 1:
        raise SystemExit(f"throughput.py: bad variant {spec!r} (a group needs K >= 1)")
    if not grouped and mode not in MODES:
        raise SystemExit(f"throughput.py: bad variant {spec!r} (suffixes: {', '.join(MODES)})")
    dist, *ablation = base.split("+")
    dist, _, backend = dist.partition("@")
    from distributions.beta import AD_BACKENDS
    from distributions.registry import FAMILIES

    if backend and backend not in AD_BACKENDS:
        raise SystemExit(f"throughput.py: unknown AD backend {backend!r}; choose {AD_BACKENDS}")

    if dist not in FAMILIES:
        raise SystemExit(f"throughput.py: unknown dist {dist!r}; choose from {sorted(FAMILIES)}")
    update, fast_trainer = MODES["default" if grouped else mode]
    return Variant(
        f"{base}:{mode}",
        dist=dist,
        ablation=tuple(sorted(ablation)),
        update=update,
        fast_trainer=fast_trainer,
        ad_backend=backend or "tfp",
        group=int(grouped.group(1)) if grouped else 0,
        precision=(grouped.group(2) or "fp32") if grouped else "fp32",
        noise="shared" if grouped and grouped.group(3) else "per_member",
    )


@dataclass
class Settings:
    """Everything a measurement needs besides the variant."""

    task: str = "Hopper-v4"
    steps: int = 2000
    warmup: int = 10_000
    burn_in: int = 100
    eval_episodes: int = 10
    threads: int = 1
    seed: int = 0
    batch_size: int = 256
    buffer_size: int = 1_000_000
    buffer_fill: int = 0
    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])


# ----------------------------------------------------------------------------- building


def build_stock(s: Settings, envs: Any, device: Any) -> Any:
    """Tianshou's own SAC: ``SACPolicy`` with ``ContinuousActorProbabilistic``."""
    from tianshou.algorithm import SAC
    from tianshou.algorithm.modelfree.sac import SACPolicy
    from tianshou.utils.net.common import Net
    from tianshou.utils.net.continuous import ContinuousActorProbabilistic

    from harness.config import Config
    from harness.run import make_sac

    cfg = Config(hidden_sizes=list(s.hidden_sizes))
    obs_dim = int(math.prod(envs.observation_space.shape))
    act_dim = int(math.prod(envs.action_space.shape))
    net = Net(state_shape=obs_dim, hidden_sizes=s.hidden_sizes)
    actor = ContinuousActorProbabilistic(
        preprocess_net=net, action_shape=act_dim, unbounded=True, conditioned_sigma=True
    ).to(device)
    policy = SACPolicy(
        actor=actor,
        action_space=envs.action_space,
        observation_space=envs.observation_space,
    )
    return make_sac(SAC, policy, cfg, obs_dim, act_dim, device, cfg.alpha)


def config_for(v: Variant, s: Settings) -> Any:
    """The harness ``Config`` of a variant (paper defaults, the benchmark's sizes)."""
    from harness.config import Config

    return Config(
        task=s.task,
        dist=v.dist,
        ablation=list(v.ablation),
        seed=s.seed,
        hidden_sizes=list(s.hidden_sizes),
        batch_size=s.batch_size,
        buffer_size=s.buffer_size,
        start_steps=s.warmup,
        threads=s.threads,
        device="cpu",
        ad_backend=v.ad_backend,
        reference_update=v.update == "reference",
        fused_adam=v.update == "fused",
        precision=v.precision,
    )


def build_variant(v: Variant, s: Settings, envs: Any) -> tuple[Any, type]:
    """The algorithm and the trainer class of a variant."""
    import torch
    from tianshou.trainer import OffPolicyTrainer

    from harness.run import build_algorithm, install_gradient_checks

    device = torch.device("cpu")
    if v.stock:
        return build_stock(s, envs, device), OffPolicyTrainer
    cfg = config_for(v, s)
    algo = build_algorithm(cfg, envs, device)
    if cfg.check_finite:
        install_gradient_checks(algo)
    return algo, harness_trainer(incremental_null_check=v.fast_trainer)


def harness_trainer(incremental_null_check: bool) -> type:
    """``HarnessTrainer`` with or without the once-per-transition NaN check of new data."""
    from tianshou.trainer import OnlineTrainer

    from harness.fast_sac import IncrementalNullCheckMixin
    from harness.run import HarnessTrainer

    has_it = issubclass(HarnessTrainer, IncrementalNullCheckMixin)
    if incremental_null_check:
        if has_it:
            return HarnessTrainer
        return type("FastCheckHarnessTrainer", (IncrementalNullCheckMixin, HarnessTrainer), {})
    if not has_it:
        return HarnessTrainer
    # Tianshou's own collection step: ``buffer.hasnull()`` over the whole buffer every step
    rescan = {"_collect_training_data": OnlineTrainer._collect_training_data}
    return type("RescanHarnessTrainer", (HarnessTrainer,), rescan)


def warm_buffer(s: Settings) -> Any:
    """``--warmup`` uniform-random transitions (the paper's warm-up), collected once."""
    import torch
    from tianshou.data import Collector, ReplayBuffer

    from harness.envs import make_envs
    from harness.seeding import seed_everything

    seed_everything(s.seed)
    envs = make_envs(s.task, s.seed, 1, True)
    buffer = ReplayBuffer(max(s.warmup, 1))
    algo = build_stock(s, envs, torch.device("cpu"))
    collector = Collector(algo, envs.train, buffer)
    collector.reset()
    collector.collect(n_step=s.warmup, random=True)
    return buffer


def fill_buffer(buffer: Any, target: int) -> None:
    """Repeat the stored transitions until ``target`` are stored (throughput at a later stage
    of a run: Tianshou's per-step NaN check scans the whole buffer)."""
    n = len(buffer)
    target = min(target, buffer.maxsize)
    if n == 0 or target <= n:
        return
    meta = buffer._meta

    def tile(value: Any) -> None:
        from tianshou.data import Batch

        if isinstance(value, Batch):
            for sub in value.values():
                tile(sub)
            return
        pos = n
        while pos < target:
            k = min(n, target - pos)
            value[pos : pos + k] = value[:k]
            pos += k

    tile(meta)
    buffer._size = target
    buffer._insertion_idx = target % buffer.maxsize


# ----------------------------------------------------------------------------- measuring


def _start(trainer: Any, env_step: int) -> None:
    """The counters ``HarnessTrainer.start`` sets, for any ``OffPolicyTrainer``."""
    trainer._env_step, trainer._epoch, trainer._start_epoch = env_step, 0, 0
    trainer._current_update_step = 0
    trainer._start_time = time.time()
    trainer._stop_fn_flag = False
    trainer._env_episode = 0


def timed(phase: Any, profile_to: Path | None = None) -> dict[str, Any]:
    """Run the timed phase ``phase()`` (under cProfile with ``profile_to``, stats written
    there): its wall and CPU seconds and the load average before and after."""
    profiler = cProfile.Profile() if profile_to is not None else None
    load_before = os.getloadavg()
    cpu0, t0 = time.process_time(), time.perf_counter()
    if profiler is not None:
        profiler.enable()
    phase()
    if profiler is not None:
        profiler.disable()
    train_s, cpu_s = time.perf_counter() - t0, time.process_time() - cpu0
    load_after = os.getloadavg()
    if profiler is not None and profile_to is not None:
        profile_to.parent.mkdir(parents=True, exist_ok=True)
        profiler.dump_stats(str(profile_to))
    return {"train_s": train_s, "cpu_s": cpu_s, "before": load_before, "after": load_after}


def timing_columns(timing: dict[str, Any]) -> dict[str, float]:
    """The result columns of :func:`timed`."""
    before, after = timing["before"], timing["after"]
    return {
        "train_s": round(timing["train_s"], 4),
        "cpu_share": round(timing["cpu_s"] / timing["train_s"], 3),
        "load1_before": round(before[0], 2),
        "load1_after": round(after[0], 2),
        "load5_after": round(after[1], 2),
        "load15_after": round(after[2], 2),
    }


def measure(
    v: Variant,
    s: Settings,
    warm: Any,
    before_timing: Any = None,
    profile_to: Path | None = None,
) -> dict[str, Any]:
    """Build a fresh run of ``v``, train ``s.steps`` steps (timed), then evaluate (timed).

    :param before_timing: called right before the timed phase (the sweep's start signal).
    :param profile_to: run the timed phase under cProfile and write the stats there.
    """
    import torch
    from tianshou.data import Collector, ReplayBuffer
    from tianshou.trainer import OffPolicyTrainerParams
    from tianshou.utils.torch_utils import policy_within_training_step

    from harness.envs import make_envs
    from harness.run import NoGradCollector
    from harness.seeding import seed_everything

    torch.set_num_threads(s.threads)
    torch.distributions.Distribution.set_default_validate_args(False)
    seed_everything(s.seed)
    envs = make_envs(s.task, s.seed, max(1, min(s.eval_episodes, 10)), True)
    algo, trainer_cls = build_variant(v, s, envs)
    buffer = ReplayBuffer(s.buffer_size)
    buffer.update(warm)
    fill_buffer(buffer, s.buffer_fill)
    collector_cls = Collector if v.stock else NoGradCollector  # the harness's own collector
    train_collector = collector_cls(algo, envs.train, buffer)
    train_collector.reset(reset_buffer=False)
    test_collector = collector_cls(algo, envs.test)
    params = OffPolicyTrainerParams(
        training_collector=train_collector,
        test_collector=None,
        max_epochs=1,
        epoch_num_steps=s.steps,
        collection_step_num_env_steps=1,
        test_step_num_episodes=max(1, s.eval_episodes),
        batch_size=s.batch_size,
        update_step_num_gradient_steps_per_sample=1.0,
        show_progress=False,
        verbose=False,
    )
    trainer = trainer_cls(algo, params)
    _start(trainer, s.warmup)
    for _ in range(s.burn_in):
        trainer._training_step()
    trainer._policy_update_time = 0.0
    if before_timing is not None:
        before_timing()
    timing = timed(trainer.execute_epoch, profile_to)
    train_s = timing["train_s"]
    eval_s, eval_steps = float("nan"), 0
    if s.eval_episodes > 0:
        test_collector.reset(reset_stats=False)
        with policy_within_training_step(algo.policy, enabled=False):
            t1 = time.perf_counter()
            stats = test_collector.collect(n_episode=s.eval_episodes)
            eval_s = time.perf_counter() - t1
        eval_steps = stats.n_collected_steps
    return {
        "variant": v.label,
        "steps": s.steps,
        "steps_per_s": round(s.steps / train_s, 3),
        "update_ms": round(1e3 * trainer._policy_update_time / s.steps, 3),
        "other_ms": round(1e3 * (train_s - trainer._policy_update_time) / s.steps, 3),
        "buffer_len": len(buffer),
        "eval_episodes": s.eval_episodes,
        "eval_s": round(eval_s, 4),
        "eval_env_steps": eval_steps,
        "threads": s.threads,
        **timing_columns(timing),
    }


def measure_group(
    v: Variant, s: Settings, warm: Any, profile_to: Path | None = None
) -> dict[str, Any]:
    """Like :func:`measure` for ``mujoco_sac.py --seeds 0 .. K-1``: a ``GroupRun`` whose
    members' buffers hold the warm-up, ``s.steps`` timed group steps (one env step of every
    member and one ``GroupedSAC.update``). steps/s is per member; evaluation is not timed."""
    import torch

    from harness.group_run import GroupRun

    cfg = config_for(v, s)
    cfg.test_episodes, cfg.checkpoint = 1, False
    with tempfile.TemporaryDirectory(prefix="throughput-group-") as tmp:
        cfg.logdir = tmp
        run = GroupRun(cfg, list(range(v.group)), v.noise)  # type: ignore[arg-type]
        for m in run.members:
            m.buffer.update(warm)
            fill_buffer(m.buffer, s.buffer_fill)
            m.train_collector.reset(reset_buffer=False)
            m.added = len(m.buffer)
        run.env_step = s.warmup
        update_s = [0.0]
        inner = run.group.update

        def timed_update(batch: Any) -> Any:
            t = time.perf_counter()
            out = inner(batch)
            update_s[0] += time.perf_counter() - t
            return out

        run.group.update = timed_update  # type: ignore[method-assign]
        torch.set_num_threads(s.threads)
        for _ in range(s.burn_in):
            run._step()
        update_s[0] = 0.0

        def steps() -> None:
            for _ in range(s.steps):
                run._step()

        timing = timed(steps, profile_to)
        train_s = timing["train_s"]
        if len(run.running()) != v.group:
            raise RuntimeError(f"{v.label}: a member diverged during the measurement")
    return {
        "variant": v.label,
        "members": v.group,
        "precision": v.precision,
        "steps": s.steps,
        "steps_per_s": round(s.steps / train_s, 3),
        "total_steps_per_s": round(v.group * s.steps / train_s, 3),
        "update_ms": round(1e3 * update_s[0] / s.steps, 3),
        "other_ms": round(1e3 * (train_s - update_s[0]) / s.steps, 3),
        "buffer_len": len(run.members[0].buffer),
        "eval_episodes": 0,
        "eval_s": float("nan"),
        "eval_env_steps": 0,
        "threads": s.threads,
        **timing_columns(timing),
    }


def measure_variant(
    v: Variant, s: Settings, warm: Any, before_timing: Any = None, profile_to: Path | None = None
) -> dict[str, Any]:
    """:func:`measure_group` for a grouped variant, else :func:`measure` (K = 1 columns)."""
    if v.group:
        if before_timing is not None:
            before_timing()
        return measure_group(v, s, warm, profile_to=profile_to)
    row = measure(v, s, warm, before_timing=before_timing, profile_to=profile_to)
    return {**row, "members": 1, "total_steps_per_s": row["steps_per_s"]}


def run_interleaved(
    variants: list[Variant],
    s: Settings,
    reps: int,
    log: Any = print,
    profile_prefix: Path | None = None,
) -> list[dict[str, Any]]:
    """Every repetition measures every variant once, order rotated by one per repetition.

    With ``profile_prefix`` the last repetition runs under cProfile (``PREFIX_<variant>.prof``,
    steps/s then includes the profiler's overhead and is marked ``profiled``).
    """
    warm = warm_buffer(s)
    rows = []
    for rep in range(reps):
        k = rep % len(variants)
        for v in variants[k:] + variants[:k]:
            prof = None
            if profile_prefix is not None and rep == reps - 1:
                name = v.label.replace(":", "_").replace("+", "_")
                prof = profile_prefix.with_name(f"{profile_prefix.name}_{name}.prof")
            row = {"kind": "profiled" if prof else "single", "rep": rep}
            row.update(measure_variant(v, s, warm, profile_to=prof))
            rows.append(row)
            tag = " (profiled)" if prof else ""
            log(
                f"rep {rep} {v.label:>24}: {row['total_steps_per_s']:7.1f} steps/s in all, "
                f"{row['steps_per_s']:7.1f} per run{tag} "
                f"(update {row['update_ms']:.2f} ms, rest {row['other_ms']:.2f} ms; "
                f"eval {row['eval_s']:.2f} s) load {row['load1_before']:.2f}"
            )
    return rows


# ----------------------------------------------------------------------------- sweep


def _worker_cmd(variant: str, s: Settings) -> list[str]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--variants", variant]
    cmd += ["--task", s.task, "--steps", str(s.steps), "--warmup", str(s.warmup)]
    cmd += ["--burn-in", str(s.burn_in), "--threads", "1", "--eval-episodes", "0"]
    cmd += ["--buffer-size", str(s.buffer_size), "--buffer-fill", str(s.buffer_fill)]
    cmd += ["--hidden-sizes", *map(str, s.hidden_sizes), "--seed", str(s.seed)]
    return cmd


def run_workers(variant: str, s: Settings, n: int) -> list[dict[str, Any]]:
    """Start ``n`` single-thread workers, release their timed phases together, collect."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    procs = [
        subprocess.Popen(
            _worker_cmd(variant, s),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            env=env,
            cwd=ROOT,
        )
        for _ in range(n)
    ]
    try:
        for p in procs:
            assert p.stdout is not None
            for line in p.stdout:
                if line.startswith(READY_TAG):
                    break
            else:
                raise RuntimeError(f"worker exited with {p.wait()} before it was ready")
        for p in procs:
            assert p.stdin is not None
            p.stdin.write("go\n")
            p.stdin.flush()
        results = []
        for p in procs:
            assert p.stdout is not None
            out, _ = p.communicate(timeout=3600)
            lines = [x for x in out.splitlines() if x.startswith(RESULT_TAG)]
            if p.returncode != 0 or not lines:
                raise RuntimeError(f"worker failed with exit code {p.returncode}")
            results.append(json.loads(lines[-1][len(RESULT_TAG) :]))
        return results
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()


def run_sweep(variant: str, s: Settings, n: int, reps: int, log: Any = print) -> list[dict]:
    """Alternate one worker alone and ``n`` together, ``reps`` times."""
    rows = []
    for rep in range(reps):
        for k in (1, n):
            res = run_workers(variant, s, k)
            total = sum(r["steps_per_s"] for r in res)
            each = ", ".join(f"{r['steps_per_s']:.1f}" for r in res)
            for i, r in enumerate(res):
                rows.append({"kind": f"sweep{k}", "rep": rep, "worker": i, **r})
            log(
                f"sweep rep {rep}: {k} concurrent 1-thread {variant}: {total:7.1f} steps/s in "
                f"all ({each}) "
                f"load {res[0]['load1_before']:.2f}"
            )
    return rows


# ----------------------------------------------------------------------------- reporting


def omt_reference(label: str) -> str:
    """The beta_omt variant a variant is compared with: same mode suffix (``beta_ad@torch:fused``
    -> ``beta_omt:fused``)."""
    mode = label.partition(":")[2]
    return f"beta_omt:{mode}" if mode else "beta_omt"


def paired_ratio(
    single: list[dict[str, Any]], label: str, ref: str, key: str = "steps_per_s"
) -> float | None:
    """Median over repetitions of ``key``(label) / ``key``(ref) within the same repetition.

    Both ran back to back in every repetition, so a load change between repetitions cancels;
    on a shared machine this is steadier than the ratio of the two medians.
    """
    by_rep: dict[Any, dict[str, float]] = {}
    for r in single:
        by_rep.setdefault(r["rep"], {})[r["variant"]] = r[key]
    ratios = [v[label] / v[ref] for v in by_rep.values() if label in v and ref in v]
    return statistics.median(ratios) if ratios else None


#: Multiply-adds of one SAC run-step at the paper's sizes on Hopper-v4 (obs 11, act 3,
#: 256x256, batch 256): target (actor + 2 target critics), critic step (2 critics forward
#: and backward) and actor step (actor and 2 critics forward, backward through both).
RUN_STEP_MACS = 282e6


def gemm_rate(dtype: str, threads: int, n: int = 256, reps: int = 200) -> float:
    """Measured multiply-adds per second of one ``n``^3 matrix product (``torch.mm``)."""
    import torch

    torch.set_num_threads(threads)
    dt = {"fp32": torch.float32, "bf16": torch.bfloat16}[dtype]
    a, b = torch.randn(n, n).to(dt), torch.randn(n, n).to(dt)
    for _ in range(20):
        torch.mm(a, b)
    t = time.perf_counter()
    for _ in range(reps):
        torch.mm(a, b)
    return reps * n**3 / (time.perf_counter() - t)


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def goals(single: list[dict[str, Any]], med: dict[str, float]) -> list[str]:
    """The grouped-run goals (K = 5) that the measured variants allow, paired per repetition."""
    checks = [
        ("beta_omt:group5", "beta_omt:default", "K=5 beta_omt fp32 / single beta_omt", 1.3),
        ("beta_omt:group5-bf16", "beta_omt:default", "K=5 beta_omt bf16 / single beta_omt", 1.8),
        ("beta_omt:group5-bf16", "stock", "K=5 beta_omt bf16 / stock Tianshou SAC", 2.5),
        ("beta_ad:group5", "beta_omt:group5", "K=5 beta_ad / K=5 beta_omt, fp32", 0.9),
        ("beta_ad:group5-bf16", "beta_omt:group5-bf16", "K=5 beta_ad / K=5 beta_omt, bf16", 0.9),
        ("beta_ad:group5-shared", "beta_omt:group5-shared", "the same, fp32, shared noise", 0.9),
    ]
    out = []
    for label, ref, what, goal in checks:
        if label in med and ref in med:
            ratio = paired_ratio(single, label, ref, "total_steps_per_s")
            verdict = "met" if ratio is not None and ratio >= goal else "missed"
            out.append(f"| {what} (total steps/s) | {_fmt(ratio)} | >= {goal} | {verdict} |")
    if out:
        out = ["", "| goal | measured | target | |", "|---|---:|---:|---|", *out]
    return out


def gemm_bound(single: list[dict[str, Any]], med: dict[str, float], rates: dict) -> list[str]:
    """Total run-steps/s of each variant as a fraction of the matrix-product bound
    (``RUN_STEP_MACS`` per run-step at the measured 256^3 rate of its precision)."""
    if not rates:
        return []
    out = [
        "",
        f"GEMM bound: {RUN_STEP_MACS / 1e6:.0f} M multiply-adds per run-step; measured 256^3 "
        + ", ".join(f"{k} {v / 1e9:.1f} G multiply-adds/s" for k, v in rates.items())
        + ". L2 use of one [K, 256, 256] activation: K x 256 KiB in fp32, K x 128 KiB in bf16.",
        "",
        "| variant | total steps/s | bound steps/s | fraction of bound |",
        "|---|---:|---:|---:|",
    ]
    for lab in med:
        mine = [r for r in single if r["variant"] == lab]
        precision = mine[0].get("precision", "fp32")
        if lab == "stock" or precision not in rates:
            continue
        total = statistics.median(r["total_steps_per_s"] for r in mine)
        bound = rates[precision] / RUN_STEP_MACS
        out.append(f"| {lab} | {total:.1f} | {bound:.0f} | {total / bound:.2f} |")
    return out


def summarize(rows: list[dict[str, Any]], sweep_n: int, rates: dict | None = None) -> str:
    """Markdown tables: medians per variant (per run and in all) with ratios to stock and
    single beta_omt, the grouped-run goals, the GEMM bound, and the sweep."""
    single = [r for r in rows if r["kind"] == "single"]
    labels = list(dict.fromkeys(r["variant"] for r in single))
    med = {
        lab: statistics.median(r["total_steps_per_s"] for r in single if r["variant"] == lab)
        for lab in labels
    }
    stock = med.get("stock")
    one = med.get("beta_omt:default")
    out = [
        "| variant | K | steps/s per run | steps/s in all (median) | min-max | x stock "
        "| x single beta_omt | x beta_omt, same mode (paired) | update ms | rest ms "
        "| eval s | load1 | n |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for lab in labels:
        mine = [r for r in single if r["variant"] == lab]
        tot = [r["total_steps_per_s"] for r in mine]
        ref = omt_reference(lab)
        vs_omt = paired_ratio(single, lab, ref) if lab != ref and ref in med else None
        evals = [r["eval_s"] for r in mine if not math.isnan(r["eval_s"])]
        out.append(
            f"| {lab} | {mine[0].get('members', 1)} "
            f"| {statistics.median(r['steps_per_s'] for r in mine):.1f} | {med[lab]:.1f} "
            f"| {min(tot):.1f}-{max(tot):.1f} "
            f"| {_fmt(med[lab] / stock if stock else None)} "
            f"| {_fmt(med[lab] / one if one else None)} | {_fmt(vs_omt)} "
            f"| {statistics.median(r['update_ms'] for r in mine):.2f} "
            f"| {statistics.median(r['other_ms'] for r in mine):.2f} "
            f"| {statistics.median(evals) if evals else float('nan'):.2f} "
            f"| {statistics.median(r['load1_before'] for r in mine):.2f} | {len(mine)} |"
        )
    out += goals(single, med)
    out += gemm_bound(single, med, rates or {})
    alone = [r for r in rows if r["kind"] == "sweep1"]
    together = [r for r in rows if r["kind"] == f"sweep{sweep_n}"]
    if alone and together and sweep_n > 1:
        reps = sorted({r["rep"] for r in together})
        groups = [[r for r in together if r["rep"] == k] for k in reps]
        one = statistics.median(r["steps_per_s"] for r in alone)
        all_n = statistics.median(sum(r["steps_per_s"] for r in g) for g in groups)
        # steps per CPU-second: what N runs would give if each had its own core
        one_cpu = statistics.median(r["steps_per_s"] / r["cpu_share"] for r in alone)
        all_cpu = statistics.median(
            sum(r["steps_per_s"] / r["cpu_share"] for r in g) for g in groups
        )
        share1 = statistics.median(r["cpu_share"] for r in alone)
        share_n = statistics.median(r["cpu_share"] for r in together)
        out += [
            "",
            f"| sweep ({alone[0]['variant']}, 1 thread each) | steps/s in all (median) "
            "| x one run | CPU share per run | x one run per CPU-second | load1 (median) |",
            "|---|---:|---:|---:|---:|---:|",
            f"| 1 run | {one:.1f} | 1.00 | {share1:.2f} | 1.00 | "
            f"{statistics.median(r['load1_before'] for r in alone):.2f} |",
            f"| {sweep_n} concurrent runs | {all_n:.1f} | {all_n / one:.2f} | {share_n:.2f} "
            f"| {all_cpu / one_cpu:.2f} | "
            f"{statistics.median(r['load1_before'] for r in together):.2f} |",
        ]
    return "\n".join(out)


def write_results(prefix: Path, rows: list[dict[str, Any]], summary: str, header: str) -> None:
    """``prefix.csv`` with every row and ``prefix.md`` with the summary."""
    prefix.parent.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(prefix.with_suffix(".csv"), "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    prefix.with_suffix(".md").write_text(f"{header}\n\n{summary}\n")


# ----------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="throughput.py",
        description="Training steps/s of stock Tianshou SAC and the harness variants.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    a = p.add_argument
    a("--task", default="Hopper-v4")
    a("--variants", nargs="+", default=["stock", "beta_omt", "tanh_normal"])
    a("--steps", type=int, default=2000, help="timed training steps per measurement")
    a("--warmup", type=int, default=10_000, help="random warm-up transitions (untimed)")
    a("--burn-in", type=int, default=100, help="untimed training steps before timing")
    a("--reps", type=int, default=3, help="repetitions (interleaved)")
    a("--threads", type=int, default=1, help="torch threads of the in-process measurements")
    a("--eval-episodes", type=int, default=10, help="evaluation episodes (timed apart)")
    a("--buffer-size", type=int, default=1_000_000)
    a("--buffer-fill", type=int, default=0, help="pad the buffer to N transitions first")
    a("--hidden-sizes", type=int, nargs="+", default=[256, 256])
    a("--seed", type=int, default=0)
    a("--sweep", type=int, default=2, help="N concurrent 1-thread runs vs one (0: skip)")
    a("--sweep-variant", default=None, help="variant of the sweep (default: first non-stock)")
    a("--sweep-reps", type=int, default=None, help="sweep repetitions (default: --reps)")
    a("--out", default=None, help="output prefix (default benchmarks/results/throughput_<t>)")
    a("--quick", action="store_true", help="smoke test: tiny steps, one repetition")
    a("--profile", action="store_true", help="one extra repetition under cProfile (.prof)")
    a("--worker", action="store_true", help=argparse.SUPPRESS)
    return p


def settings_from(ns: argparse.Namespace) -> Settings:
    return Settings(
        task=ns.task,
        steps=ns.steps,
        warmup=ns.warmup,
        burn_in=ns.burn_in,
        eval_episodes=ns.eval_episodes,
        threads=ns.threads,
        seed=ns.seed,
        buffer_size=ns.buffer_size,
        buffer_fill=ns.buffer_fill,
        hidden_sizes=list(ns.hidden_sizes),
    )


def apply_quick(ns: argparse.Namespace) -> None:
    """Tiny sizes for a smoke test."""
    ns.steps, ns.warmup, ns.burn_in, ns.reps = 40, 300, 5, 1
    ns.eval_episodes, ns.buffer_size = 1, 5000
    ns.sweep = min(ns.sweep, 2)
    ns.sweep_reps = 1


def worker_main(ns: argparse.Namespace) -> int:
    """One measurement in a subprocess: set up, report ready, wait for 'go', time, report."""
    s = settings_from(ns)
    v = parse_variant(ns.variants[0])
    warm = warm_buffer(s)

    def wait_for_go() -> None:
        print(READY_TAG, flush=True)
        sys.stdin.readline()

    row = measure_variant(v, s, warm, before_timing=wait_for_go)
    print(RESULT_TAG + json.dumps(row), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    if ns.worker:
        return worker_main(ns)
    if ns.quick:
        apply_quick(ns)
    variants = [parse_variant(x) for x in ns.variants]
    s = settings_from(ns)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    prefix = Path(ns.out) if ns.out else ROOT / "benchmarks" / "results" / f"throughput_{stamp}"
    header = (
        f"# Throughput {stamp}: {s.task}, {s.steps} timed steps after {s.warmup} warm-up "
        f"(+{s.burn_in} burn-in), {ns.reps} reps, {s.threads} torch thread(s), batch "
        f"{s.batch_size}, hidden {s.hidden_sizes}, buffer {s.buffer_size}"
        + (f" padded to {s.buffer_fill}" if s.buffer_fill else "")
        + f"; cores {len(os.sched_getaffinity(0))}; command: {' '.join(sys.argv)}"
    )
    print(header, flush=True)
    rows = run_interleaved(
        variants,
        s,
        ns.reps + (1 if ns.profile else 0),
        log=lambda m: print(m, flush=True),
        profile_prefix=prefix if ns.profile else None,
    )
    if ns.sweep > 1:
        spec = ns.sweep_variant or next((x for x in ns.variants if x != "stock"), "beta_omt")
        spec = spec if ":" in spec or spec == "stock" else f"{spec}:default"
        rows += run_sweep(
            spec, s, ns.sweep, ns.sweep_reps or ns.reps, log=lambda m: print(m, flush=True)
        )
    precisions = {v.precision for v in variants if not v.stock}
    rates = {p: gemm_rate(p, s.threads) for p in ("fp32", "bf16") if p in precisions}
    summary = summarize(rows, ns.sweep, rates)
    print(summary, flush=True)
    write_results(prefix, rows, summary, header)
    print(f"wrote {prefix.with_suffix('.csv')} and {prefix.with_suffix('.md')}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
