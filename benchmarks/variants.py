"""What the benchmarks measure, shared by ``throughput.py`` and ``profile_update.py``: the
variants (:func:`parse_variant`; their syntax is in ``throughput.py``'s docstring), the
settings of a measurement, a variant's harness ``Config``, and the machine line a report
starts with."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

import harness  # noqa: F401  (before Tianshou: keeps TensorFlow out of TensorBoard)
from harness.config import Config

GROUP = re.compile(r"group(\d+)((?:-(?:bf16|shared|foreach))*)$")
PEERS = ("sb3", "plain")
"""The single-run peers a user would pick instead of the harness."""


@dataclass(frozen=True)
class Variant:
    """One thing to measure (see the module docstring)."""

    label: str
    kind: str  # "stock", "sb3", "plain", "reference" or "engine"
    base: str = ""  # DIST[@AD_BACKEND][+ABLATION...]: its K = 1 engine run is labelled so
    dist: str = ""
    ablation: tuple[str, ...] = ()
    ad_backend: str = "tfp"
    members: int = 1
    precision: str = "fp32"
    noise: str = "per_member"
    foreach: bool = False  # Adam's foreach form (--no-fused-adam), not the fused default


def parse_variant(spec: str) -> Variant:
    """``stock``, ``BASE:reference``, ``BASE``, ``BASE:foreach`` or
    ``BASE:groupK[-bf16][-shared][-foreach]`` with ``BASE = DIST[@AD_BACKEND][+ABLATION...]``."""
    if spec in PEERS or spec == "stock":
        return Variant(spec, spec)
    base, _, mode = spec.partition(":")
    name, *ablation = base.split("+")
    dist, _, backend = name.partition("@")
    common: dict[str, Any] = {
        "base": base,
        "dist": dist,
        "ablation": tuple(sorted(ablation)),
        "ad_backend": backend or "tfp",
    }
    if mode == "reference":
        return Variant(spec, "reference", **common)
    if mode in ("", "foreach"):
        return Variant(spec, "engine", foreach=mode == "foreach", **common)
    group = GROUP.match(mode)
    if not group or int(group.group(1)) < 1:
        raise SystemExit(
            f"throughput.py: bad variant {spec!r} (modes: reference, foreach, "
            "groupK[-bf16][-shared][-foreach] with K >= 1)"
        )
    flags = group.group(2).split("-")
    return Variant(
        spec,
        "engine",
        members=int(group.group(1)),
        precision="bf16" if "bf16" in flags else "fp32",
        noise="shared" if "shared" in flags else "per_member",
        foreach="foreach" in flags,
        **common,
    )


@dataclass
class Settings:
    """Everything a measurement needs besides its variant."""

    task: str = "Hopper-v4"
    steps: int = 1000
    warmup: int = 2000
    burn_in: int = 100
    repeats: int = 3
    threads: int = 1
    seed: int = 0
    batch_size: int = 256
    buffer_size: int = 1_000_000
    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])
    device: str = "cpu"


def config_for(v: Variant, s: Settings, logdir: str) -> Config:
    """The harness ``Config`` of a reference or engine variant: paper defaults, the
    benchmark's sizes, one evaluation episode, no checkpoints."""
    return Config(
        task=s.task,
        dist=v.dist,
        seed=s.seed,
        ablation=list(v.ablation),
        ad_backend=v.ad_backend,
        hidden_sizes=list(s.hidden_sizes),
        batch_size=s.batch_size,
        buffer_size=s.buffer_size,
        start_steps=s.warmup,
        total_steps=s.warmup + s.burn_in + s.steps,
        epoch_steps=s.steps,
        test_episodes=1,
        device=s.device,
        threads=s.threads,
        logdir=logdir,
        checkpoint=False,
        reference_update=v.kind == "reference",
        fused_adam=v.kind != "reference" and not v.foreach,
        precision=v.precision,
        group_noise=v.noise,
    )


def machine_line(facts: dict[str, Any]) -> str:
    """Where it ran: CPU, torch's CPU capability, threads, torch / MKL / oneDNN versions."""
    from harness.machine import describe_cpu

    return (
        f"Machine: {describe_cpu(facts)}; torch CPU capability {facts['cpu_capability']}; "
        f"{facts['torch_threads']} torch thread(s) of {facts['logical_cores']} logical cores; "
        f"torch {facts['torch_version']}, MKL {facts['mkl_version'] or '-'}, "
        f"oneDNN {facts['mkldnn_version'] or '-'}, NumPy {facts['numpy_version']}"
    )
