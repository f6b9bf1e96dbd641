"""``benchmarks/throughput.py``: the quick run's files and the matrix-product bound's formula.

Timings are only checked for presence (the machine is shared); the multiply-add count is
checked against torch's FLOP counter on the engine's update.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "benchmarks" / "throughput.py"


def _load_benchmark() -> Any:
    return _load(SCRIPT)


def _load(script: Path) -> Any:
    """A benchmark script as a module."""
    spec = importlib.util.spec_from_file_location(f"bench_{script.stem}", script)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_quick_benchmark(tmp_path: Path) -> None:
    """``--quick`` with the plain single-file peer, stock, the reference path, the K=1 engine,
    a group and a bf16 group (refused by a faked slow-bf16 probe): CSV, Markdown and JSON,
    each naming the machine; the ratio to the fastest peer is the plain peer's here (SB3 is
    an optional benchmark dependency: run when installed, else skipped with a line)."""
    import importlib.util

    has_sb3 = importlib.util.find_spec("stable_baselines3") is not None
    from harness.machine import describe_cpu, machine_facts

    prefix = tmp_path / "x"
    variants = ["plain", "stock", "beta_omt:reference", "beta_omt", "beta_omt:group2"]
    variants += ["sb3", "beta_omt:group2-bf16"]
    ran = variants[:5] + (["sb3"] if has_sb3 else [])
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--variants", *variants, "--out", str(prefix)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3", "SACBETA_FAKE_BF16": "slow"},
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    cpu = describe_cpu(machine_facts("cpu", 1))

    with open(f"{prefix}.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["variant"] for r in rows] == ran  # one repetition, in the given order
    for r in rows:
        assert float(r["steps_per_s"]) > 0 and r["cpu"] == cpu and r["torch"]
    group = next(r for r in rows if r["variant"] == "beta_omt:group2")
    assert group["members"] == "2"
    assert float(group["total_steps_per_s"]) == pytest.approx(
        2 * float(group["steps_per_s"]), rel=1e-3
    )

    md = Path(f"{prefix}.md").read_text()
    machine = next(line for line in md.splitlines() if line.startswith("Machine: "))
    assert cpu in machine and "torch CPU capability" in machine and "MKL" in machine
    assert md.index("Machine: ") < md.index("| variant |")
    for label, k in [("stock", 1), ("beta_omt:reference", 1), ("beta_omt", 1)]:
        assert f"| {label} | {k} |" in md
    assert "| beta_omt:group2 | 2 |" in md and "fraction of bound" in md
    peer = float(next(r for r in rows if r["variant"] == "plain")["total_steps_per_s"])
    if has_sb3:
        peer = max(peer, float(next(r for r in rows if r["variant"] == "sb3")["total_steps_per_s"]))
    else:
        assert "Skipped sb3: stable-baselines3 is not installed" in md
    stock = float(next(r for r in rows if r["variant"] == "stock")["total_steps_per_s"])
    stock_row = next(line for line in md.splitlines() if line.startswith("| stock | 1 |"))
    assert stock_row.split("|")[7].strip() == f"{stock / peer:.2f}"  # x fastest peer
    assert "Skipped beta_omt:group2-bf16: --precision bf16" in md and "faked" in md
    assert "Load average" in md
    lines = proc.stdout.splitlines()  # the console summary starts with the machine too
    table = next(i for i, line in enumerate(lines) if line.startswith("| variant |"))
    assert lines[table - 2] == machine

    meta = json.loads(Path(f"{prefix}.json").read_text())
    assert meta["machine"]["cpu_capability"] and "beta_omt:group2-bf16" in meta["skipped"]
    assert meta["gemm_macs_per_s"]["used"]["fp32"] > 0


def test_run_step_macs_hopper() -> None:
    """282.2 M multiply-adds per run-step: Hopper-v4, 256x256, batch 256."""
    bench = _load_benchmark()
    assert bench.run_step_macs(11, 3, [256, 256], 256) == 282_202_368
    products = bench.update_products(11, 3, [256, 256])  # what shape_rate times, per layer
    per_update = sum((f + w + x) * 256 * i * o for i, o, f, w, x in products)
    assert per_update == 282_202_368 - bench.run_step_macs(11, 3, [256, 256], 0)


def test_run_step_macs_matches_flop_counter() -> None:
    """The formula equals torch's count of the engine's matrix products, per member: one
    ``GroupedSAC.update`` and one collection forward, uneven widths, auto alpha, K = 1 and
    K = 2. In the K = 2 group the last width (64) sends the heads and the critics' one-wide
    outputs through ``harness.stacked_ops.StackedLinear``, which computes the outputs' input
    gradients (critic and actor step, both critics: 4 x batch x h_n per member) as
    element-wise products; the counter does not count those as matrix work."""
    import gymnasium as gym
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from harness.batches import gather_batch
    from harness.config import Config
    from harness.envs import EnvBundle
    from harness.policy import build_algorithm
    from harness.update import GroupedSAC

    bench = _load_benchmark()
    obs_dim, act_dim, hidden, batch = 7, 2, [48, 24, 64], 32
    torch.manual_seed(0)
    torch.distributions.Distribution.set_default_validate_args(False)
    obs = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float64)
    act = gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32)
    cfg = Config(dist="tanh_normal", hidden_sizes=hidden, auto_alpha=True)
    spaces = EnvBundle(None, None, obs, act, "none")
    rng = np.random.default_rng(0)
    buffer = _load(ROOT / "benchmarks" / "grouped_update.py").random_buffer(
        100, 0, obs_dim, act_dim
    )
    macs = bench.run_step_macs(obs_dim, act_dim, hidden, batch)
    for k, elementwise in ((1, 0), (2, 4 * batch * hidden[-1])):
        algos = [build_algorithm(cfg, spaces, torch.device("cpu")) for _ in range(k)]
        group = GroupedSAC(algos, noise="shared")
        indices = [rng.integers(0, 100, batch) for _ in range(k)]
        minibatch = gather_batch([buffer] * k, indices, torch.device("cpu"))
        with FlopCounterMode(display=False) as counter:
            group.update(minibatch)
            group.actor_raw(torch.zeros(k, 1, obs_dim))
        assert counter.get_total_flops() == 2 * k * (macs - elementwise), f"K = {k}"


def _profile(fn: str, *args: Any, **kwargs: Any) -> Any:
    """``benchmarks/profile_update.py``'s ``fn(*args, **kwargs)``, torch's thread count
    restored afterwards (the script's engines set one thread)."""
    import torch

    threads = torch.get_num_threads()
    try:
        return getattr(_load(ROOT / "benchmarks" / "profile_update.py"), fn)(*args, **kwargs)
    finally:
        torch.set_num_threads(threads)


def test_dispatch_timer_finds_the_products() -> None:
    """``profile_update.py --timer dispatch``: the products are keyed by their operand shapes
    (the 256x256 layer's ``bmm`` among them) and counted in the products' share."""
    import re

    table = _profile("dispatch_table", 1, "beta_omt", updates=2, warmup=300, rows=40)
    assert "`aten::bmm [1, 256, 256] x [1, 256, 256]`" in table
    share = re.search(r"matrix products [\d.]+ ms \((\d+)%\)", table)
    assert share is not None and 20 <= int(share.group(1)) <= 95, table.splitlines()[0]


def test_profile_update_bf16_refused_where_it_does_not_pay(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``profile_update.py --precision bf16`` refuses as ``mujoco_sac.py`` does: one line on
    stderr and exit 2 where the bf16 probe finds bf16 slower (faked here)."""
    monkeypatch.setenv("SACBETA_FAKE_BF16", "slow")
    main = _load(ROOT / "benchmarks" / "profile_update.py").main
    assert main(["--precision", "bf16", "--ks", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("profile_update.py: --precision bf16"), err


def test_profile_update_bf16_table_names_its_precision(monkeypatch: pytest.MonkeyPatch) -> None:
    """A bf16 profile (the probe faked to pay) profiles the bf16 engine and says so."""
    monkeypatch.setenv("SACBETA_FAKE_BF16", "native")
    group, _, logdir = _profile("_group_and_batch", 2, "beta_omt", 300, "bf16")
    logdir.cleanup()
    table = _profile("profile_table", 1, "beta_omt", 2, 300, 5, precision="bf16")
    assert group.precision == "bf16"
    assert table.startswith("K = 1, beta_omt, bf16:"), table.splitlines()[0]


def test_step_timer_accounts_for_the_step() -> None:
    """``profile_update.py --timer step``: the four timed parts of ``Engine.step`` are each
    seen (positive) and leave little of the step's wall time unaccounted."""
    import re

    table = _profile("step_table", 2, "beta_omt", updates=20, warmup=300, rows=0)
    wall = float(re.search(r"([\d.]+) ms per env step", table).group(1))
    parts = [float(v) for v in re.findall(r"^\| [^|]+ \| (-?[\d.]+) \|", table, re.M)]
    assert len(parts) == 5, table
    assert all(v > 0 for v in parts[:4]), table
    assert abs(parts[4]) < 0.2 * wall, table


def test_grouped_update_bf16_refused_where_it_does_not_pay() -> None:
    """``grouped_update.py --precision bf16`` exits 2 with the probe's one line where bf16 is
    slower (faked here), before it builds anything."""
    env = {**os.environ, "SACBETA_FAKE_BF16": "slow", "TF_CPP_MIN_LOG_LEVEL": "3"}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "grouped_update.py"), "--quick"]
        + ["--precision", "bf16"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = [line for line in proc.stderr.splitlines() if line.startswith("grouped_update.py:")]
    assert len(lines) == 1 and "--precision bf16 would be slower" in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
