#!/usr/bin/env python
"""Training throughput: stock Tianshou SAC, the reference path and the engine (K >= 1 runs).

    python benchmarks/throughput.py                 # stock, beta_omt:reference, beta_omt, group5
    python benchmarks/throughput.py --variants stock beta_omt beta_omt:group5 --steps 300 \
        --repeats 2
    python benchmarks/throughput.py --variants beta_omt beta_omt:foreach beta_omt:group5-shared
    python benchmarks/throughput.py --variants beta_omt beta_omt:group5-bf16   # bf16 if it pays
    python benchmarks/throughput.py --quick --out /tmp/x   # smoke test, tiny nets, ~30 s

Variants (``--variants``):

* ``sb3``: Stable-Baselines3's ``SAC`` (``pip install -e ".[bench]"``; skipped without it) on
  a gymnasium env, with the same networks, batch, learning rates, tau, gamma, fixed alpha and
  one gradient step per env step; timed over ``learn(--steps, reset_num_timesteps=False)``
  after a ``learn`` of the warm-up and burn-in;
* ``plain``: ``benchmarks/plain_sac.py``, a plain eager single-file SAC (EnvPool, a NumPy ring
  buffer, ``torch.optim.Adam``), timed over its ``step()`` calls;
* ``stock``: Tianshou's own SAC as it ships: ``SACPolicy`` with a tanh-Gaussian
  ``ContinuousActorProbabilistic`` (state-dependent sigma, as Tianshou's MuJoCo example),
  twin ``ContinuousCritic`` s, Adam, the paper's learning rates, tau, gamma and alpha,
  Tianshou's ``Collector``, ``ReplayBuffer``, ``OffPolicyTrainer`` and ``TensorboardLogger``;
* ``DIST[@AD_BACKEND][+ABLATION...]:reference``: :class:`harness.reference.ReferenceRun`
  (``mujoco_sac.py --reference-update``);
* ``DIST[@AD_BACKEND][+ABLATION...]``: :class:`harness.engine.Engine` with one seed
  (``mujoco_sac.py --seed S``); ``DIST:foreach`` adds ``--no-fused-adam`` (Adam's foreach
  form instead of the default fused kernel);
* ``DIST:groupK[-bf16][-shared][-foreach]``: the engine with seeds S .. S+K-1
  (``mujoco_sac.py --seeds``), ``--precision bf16``, ``--group-noise shared``,
  ``--no-fused-adam``. A bf16 variant runs only where :func:`harness.machine.resolve_precision`
  allows bf16; elsewhere it is reported as skipped with the probe's one-line reason.

What is timed. Every measurement builds a fresh run in a temporary log directory: the
uniform-random warm-up of ``--warmup`` env steps per run and the run's initial evaluation
(one episode), then ``--burn-in`` untimed training steps, then ``--steps`` timed training
steps. A training step is one env step of every run plus one gradient update of every run
(batch ``--batch-size``, networks ``--hidden-sizes``, one torch thread by default). The
engine is timed over ``Engine.step()`` calls. The reference run and stock are timed over one
Tianshou ``execute_epoch`` of ``--steps`` env steps: the reference's ``train_epoch()`` (with
``cfg.epoch_steps = --steps``) minus the seconds of its evaluation (``trainer.eval_time``);
stock's trainer has no test collector. Evaluation is never counted. Every variant logs to
TensorBoard as the CLI does (1000-step intervals); checkpoints are off.

Repetitions are interleaved: each one measures every variant once, in an order rotated by one
per repetition, so a change of machine load hits all variants alike; every row records
``os.getloadavg()`` before and after, and the CPU share (process CPU seconds over wall
seconds; below 1 means another process took the core). The summary gives per variant the
medians of steps/s per run and in all (K times per run), the ratios to ``stock`` and to the
K = 1 engine run of the same DIST (median over repetitions of the ratio within a repetition),
and the fraction of the matrix-product bound (:func:`run_step_macs` at the 256^3 GEMM rate
measured in the same invocation).

Output: ``--out PREFIX`` writes ``PREFIX.csv`` (one row per measurement, with the machine
columns), ``PREFIX.md`` (the summary) and ``PREFIX.json`` (machine facts, settings, GEMM rates,
bound, skipped variants); default ``benchmarks/results/throughput_<time>`` (git-ignored).
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import math
import os
import statistics
import sys
import tempfile
import time
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import torch  # noqa: E402

import harness  # noqa: E402,F401  (before Tianshou: keeps TensorFlow out of TensorBoard)
from benchmarks.matmul_bound import gemm_rate, run_step_macs, shape_rate, update_products  # noqa: E402
from benchmarks.measures import run_interleaved  # noqa: E402
from benchmarks.variants import (  # noqa: E402
    PEERS,
    Settings,
    Variant,
    config_for,
    machine_line,
    parse_variant,
)
from harness.config import validate  # noqa: E402
from harness.exits import UsageError  # noqa: E402

__all__ = ["main", "run_step_macs", "update_products"]  # the bound's formulas, for the tests


# ----------------------------------------------------------------------------- reporting


def paired(rows: list[dict[str, Any]], label: str, ref: str) -> float | None:
    """Median over repetitions of total steps/s of ``label`` / ``ref`` in the same repetition
    (both ran back to back, so a load change between repetitions cancels)."""
    by_rep: dict[int, dict[str, float]] = {}
    for r in rows:
        by_rep.setdefault(r["rep"], {})[r["variant"]] = r["total_steps_per_s"]
    ratios = [x[label] / x[ref] for x in by_rep.values() if label in x and ref in x]
    return statistics.median(ratios) if ratios else None


def paired_peer(rows: list[dict[str, Any]], label: str) -> float | None:
    """Median over repetitions of total steps/s of ``label`` / the fastest single-run peer
    (:data:`PEERS`) of the same repetition."""
    by_rep: dict[int, dict[str, float]] = {}
    for r in rows:
        by_rep.setdefault(r["rep"], {})[r["variant"]] = r["total_steps_per_s"]
    ratios = [
        x[label] / max(x[p] for p in PEERS if p in x)
        for x in by_rep.values()
        if label in x and any(p in x for p in PEERS)
    ]
    return statistics.median(ratios) if ratios else None


def _f(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def summarize(
    rows: list[dict[str, Any]],
    variants: list[Variant],
    skipped: dict[str, str],
    macs: int,
    rates: dict[str, float],
    shapes: dict[int, float] | None = None,
) -> str:
    """The Markdown table of medians, ratios and fractions of the bound, then the bound and
    the skipped variants."""
    out = [
        "| variant | K | steps/s per run | steps/s in all | range in all | x stock "
        "| x fastest peer | x K=1 engine | fraction of bound | cpu share | load1 | n |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    labels = {r["variant"] for r in rows}
    for v in variants:
        mine = [r for r in rows if r["variant"] == v.label]
        if not mine:
            continue
        total = [r["total_steps_per_s"] for r in mine]
        engine1 = v.base if v.base in labels and v.label != v.base and v.kind != "stock" else None
        rate = rates.get(v.precision)
        bound = rate / macs if rate else None
        out.append(
            f"| {v.label} | {v.members} "
            f"| {statistics.median(r['steps_per_s'] for r in mine):.1f} "
            f"| {statistics.median(total):.1f} | {min(total):.1f}-{max(total):.1f} "
            f"| {_f(paired(rows, v.label, 'stock') if 'stock' in labels else None)} "
            f"| {_f(paired_peer(rows, v.label))} "
            f"| {_f(paired(rows, v.label, engine1) if engine1 else None)} "
            f"| {_f(statistics.median(total) / bound if bound else None, '.3f')} "
            f"| {statistics.median(r['cpu_share'] for r in mine):.2f} "
            f"| {statistics.median(r['load1_before'] for r in mine):.2f} | {len(mine)} |"
        )
    out += [
        "",
        f"Matrix-product bound: {macs / 1e6:.1f} M multiply-adds per run-step; 256^3 GEMM "
        + ", ".join(
            f"{p} {r / 1e9:.1f} G multiply-adds/s ({r / macs:.0f} run-steps/s)"
            for p, r in rates.items()
        )
        + ". x stock, x fastest peer (the faster of sb3 and plain in each repetition) and x "
        "K=1 engine: median over repetitions of the ratio of total steps/s within a "
        "repetition.",
    ]
    if shapes:
        best = rates["fp32"]
        out.append(
            "The update's own products (fp32, the engine's kernels, each layer's forward and "
            "gradients timed apart): "
            + ", ".join(
                f"K = {k} {r / 1e9:.1f} G multiply-adds/s ({r / best:.2f} of the 256^3 rate)"
                for k, r in shapes.items()
            )
            + "."
        )
    for label, why in skipped.items():
        out.append(f"\nSkipped {label}: {why}")
    return "\n".join(out)


def write_results(prefix: Path, rows: list[dict[str, Any]], md: str, meta: dict[str, Any]) -> None:
    """``PREFIX.csv`` (every row), ``PREFIX.md`` (the summary), ``PREFIX.json`` (``meta``)."""
    prefix.parent.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(f"{prefix}.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    Path(f"{prefix}.md").write_text(md + "\n")
    Path(f"{prefix}.json").write_text(json.dumps(meta, indent=2) + "\n")


# ----------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="throughput.py",
        description="Training steps/s of stock Tianshou SAC, the reference path and the engine.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    d = Settings()
    a = p.add_argument
    a("--task", default=d.task)
    a(
        "--variants",
        nargs="+",
        default=["sb3", "plain", "stock", "beta_omt:reference", "beta_omt", "beta_omt:group5"],
    )
    a("--steps", type=int, default=d.steps, help="timed training steps per measurement")
    a("--warmup", type=int, default=d.warmup, help="uniform-random warm-up steps per run")
    a("--burn-in", type=int, default=d.burn_in, help="untimed training steps before timing")
    a("--repeats", "--reps", type=int, default=d.repeats, help="interleaved repetitions")
    a("--threads", type=int, default=d.threads, help="torch threads")
    a("--seed", type=int, default=d.seed, help="seed of a run; a group has seeds S .. S+K-1")
    a("--batch-size", type=int, default=d.batch_size)
    a("--buffer-size", type=int, default=d.buffer_size)
    a("--hidden-sizes", type=int, nargs="+", default=d.hidden_sizes)
    a("--out", default=None, help="output prefix (default benchmarks/results/throughput_<time>)")
    a("--device", default=d.device, help="cpu or cuda (the runs, the GEMM rates)")
    a("--quick", action="store_true", help="smoke test: 32x32 nets, batch 64, 30 steps, 1 repeat")
    return p


def settings_from(ns: argparse.Namespace) -> Settings:
    """The settings of the parsed command line (``--quick``: tiny ones)."""
    if ns.quick:
        ns.steps, ns.warmup, ns.burn_in, ns.repeats = 30, 300, 5, 1
        ns.batch_size, ns.buffer_size, ns.hidden_sizes = 64, 5000, [32, 32]
    return Settings(**{f.name: getattr(ns, f.name) for f in fields(Settings)})


def check_variants(
    variants: list[Variant], s: Settings, threads: int
) -> tuple[list[Variant], dict[str, str]]:
    """Validate each variant's config (a bad one exits); drop the bf16 variants the
    hardware probe refuses, with the probe's one-line reason."""
    from harness.machine import PrecisionError, resolve_precision

    runnable, skipped, bf16_refusal = [], {}, None
    for v in variants:
        if v.kind == "sb3" and importlib.util.find_spec("stable_baselines3") is None:
            skipped[v.label] = 'stable-baselines3 is not installed (pip install -e ".[bench]")'
            continue
        if v.kind in ("reference", "engine"):
            try:
                validate(config_for(v, s, tempfile.gettempdir()), members=v.members)
            except UsageError as exc:
                raise SystemExit(f"throughput.py: {v.label}: {exc}") from None
        if v.precision == "bf16":
            if bf16_refusal is None:
                try:
                    resolve_precision("bf16", s.device, threads)
                    bf16_refusal = ""
                except PrecisionError as exc:
                    bf16_refusal = str(exc)
            if bf16_refusal:
                skipped[v.label] = bf16_refusal
                continue
        runnable.append(v)
    return runnable, skipped


def main(argv: list[str] | None = None) -> int:
    from harness.envs import probe_spaces
    from harness.machine import describe_cpu, machine_facts

    ns = build_parser().parse_args(argv)
    s = settings_from(ns)
    torch.set_num_threads(s.threads)
    # the harness's setting (Engine and ReferenceRun set it), for every variant alike
    torch.distributions.Distribution.set_default_validate_args(False)
    variants, skipped = check_variants([parse_variant(x) for x in ns.variants], s, s.threads)
    if len({v.label for v in variants}) != len(variants):
        raise SystemExit("throughput.py: a variant is listed twice")
    facts = machine_facts(s.device, s.threads)
    obs_space, act_space = probe_spaces(s.task)
    obs_dim, act_dim = int(math.prod(obs_space.shape)), int(math.prod(act_space.shape))
    macs = run_step_macs(obs_dim, act_dim, s.hidden_sizes, s.batch_size)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    prefix = Path(ns.out) if ns.out else ROOT / "benchmarks" / "results" / f"throughput_{stamp}"
    header = [
        f"# Throughput {stamp}",
        "",
        machine_line(facts),
        "",
        f"{s.task} (obs {obs_dim}, act {act_dim}), hidden {s.hidden_sizes}, batch "
        f"{s.batch_size}, buffer {s.buffer_size}; {s.steps} timed steps after {s.warmup} "
        f"warm-up and {s.burn_in} burn-in steps; {s.repeats} interleaved repetition(s); "
        f"command: {' '.join(sys.argv)}",
    ]
    print("\n".join(header), flush=True)
    load_start = os.getloadavg()
    precisions = ["fp32"] + (["bf16"] if any(v.precision == "bf16" for v in variants) else [])
    before = {p: gemm_rate(p, s.threads, device=s.device) for p in precisions}
    rows = run_interleaved(variants, s, log=lambda m: print(m, flush=True)) if variants else []
    after = {p: gemm_rate(p, s.threads, device=s.device) for p in precisions}
    rates = {p: max(before[p], after[p]) for p in precisions}
    shape_k = sorted({v.members for v in variants if v.kind == "engine"} or {1})
    shapes = {
        k: shape_rate(obs_dim, act_dim, s.hidden_sizes, s.batch_size, k, s.threads, device=s.device)
        for k in shape_k
    }
    load_end = os.getloadavg()
    machine = {
        "cpu": describe_cpu(facts),
        "cpu_capability": facts["cpu_capability"],
        "torch_threads": facts["torch_threads"],
        "torch": facts["torch_version"],
        "mkl": facts["mkl_version"],
    }
    rows = [{**r, **machine} for r in rows]
    loads = (
        f"Load average (1/5/15 min): {'/'.join(f'{x:.2f}' for x in load_start)} at the start, "
        f"{'/'.join(f'{x:.2f}' for x in load_end)} at the end "
        f"({facts['logical_cores']} logical cores). GEMM rate before/after the measurements: "
        + ", ".join(f"{p} {before[p] / 1e9:.1f}/{after[p] / 1e9:.1f} G" for p in precisions)
        + " multiply-adds/s."
    )
    summary = summarize(rows, variants, skipped, macs, rates, shapes)
    print(f"\n{machine_line(facts)}\n\n{summary}\n\n{loads}", flush=True)
    md = "\n".join([*header, "", summary, "", loads])
    meta = {
        "machine": facts,
        "settings": asdict(s),
        "variants": [asdict(v) for v in variants],
        "skipped": skipped,
        "run_step_macs": macs,
        "gemm_macs_per_s": {"before": before, "after": after, "used": rates},
        "update_shape_macs_per_s": shapes,
        "load_start": load_start,
        "load_end": load_end,
        "command": sys.argv,
    }
    write_results(prefix, rows, md, meta)
    print(f"wrote {prefix}.csv, .md and .json", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
