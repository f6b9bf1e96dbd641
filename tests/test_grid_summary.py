"""``results/grid100k/summarize.py``: the groups' rows, the 10⁶ projection, the README block."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from tests.helpers import ROOT

SCRIPT = ROOT / "results" / "grid100k" / "summarize.py"


def _load() -> object:
    spec = importlib.util.spec_from_file_location("grid_summarize", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run_dir(
    root: Path, task: str, variant: str, seed: int, steps: list[int], walls: list[float] = ()
) -> Path:
    d = root / task / variant / f"seed_{seed}"
    d.mkdir(parents=True)
    machine = {"cpu_model": "AMD EPYC", "cpu_capability": "AVX2"}
    (d / "config.json").write_text(json.dumps({"git_commit": "abcdef0123", "machine": machine}))
    walls = list(walls) or [s / 100 for s in steps]
    rows = ["env_step,update_step,wall_time_s"] + [
        f"{s},{max(s - 10000, 0)},{w}" for s, w in zip(steps, walls)
    ]
    (d / "progress.csv").write_text("\n".join(rows) + "\n")
    return d


def _finish(d: Path, seed: int, final: float, reason: str | None = None) -> None:
    result = {
        "seed": seed,
        "status": "diverged" if reason else "finished",
        "reason": reason,
        "last_step": 20000,
        "final_return_mean": final,
        "final_env_step": 20000,
        "wall_time_s": 7200.0 + seed,
    }
    (d / "result.json").write_text(json.dumps(result))


def test_rows(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    summarize = _load()
    monkeypatch.setattr(summarize, "RUNS", tmp_path)
    for seed in range(2):
        d = _run_dir(tmp_path, "Hopper-v4", "beta_omt", seed, [10000, 15000, 20000])
        _finish(d, seed, 100.0 + seed, "non-finite loss" if seed == 1 else None)
        _run_dir(tmp_path, "Ant-v4", "beta_ad", seed, [10000, 15000])
    assert summarize.main() == 0
    rows = {
        tuple(c.strip() for c in line.split("|")[1:3]): line
        for line in capsys.readouterr().out.splitlines()
    }
    done = rows[("Hopper-v4", "beta_omt")]
    assert "abcdef0" in done and "AMD EPYC (AVX2)" in done and "2.00 h" in done
    assert "2/2 diverged/finished" in done and "100.0, 101.0 | 100.5 |" in done
    assert "seed 1: non-finite loss at 20000" in done
    running = rows[("Ant-v4", "beta_ad")]
    assert "0/2 running" in running and "15000 so far" in running and "None" not in running
    assert "not started" in rows[("Walker2d-v4", "tanh_normal")]


def test_projection_median_rate(tmp_path: Path) -> None:
    """The median per-step rate after the first learning epoch, times the steps to 10⁶."""
    summarize = _load()
    steps = [10000, 15000, 20000, 25000, 30000, 35000]
    # per-step rates 0.3 (first learning epoch, left out), then 0.08, 0.2, 0.1, 0.5:
    # median 0.15, unlike their min (0.08) and mean (0.22)
    walls = [100.0, 1600.0, 2000.0, 3000.0, 3500.0, 6000.0]
    d = _run_dir(tmp_path, "Hopper-v4", "beta_omt", 0, steps, walls)
    assert summarize.projected_hours(d) == pytest.approx((100.0 + 0.15 * 990_000) / 3600)
    # a repeated row (no steps between) is skipped, not divided by
    d2 = _run_dir(tmp_path, "Hopper-v4", "beta_ad", 0, steps[:3] + [20000], walls[:3] + [2001.0])
    assert summarize.projected_hours(d2) == pytest.approx((100.0 + 0.08 * 990_000) / 3600)
    # SAC-Normal's two evaluations: no interval after the first learning epoch
    one = _run_dir(tmp_path, "Ant-v4", "normal", 0, [10000, 15000], [10.0, 510.0])
    assert summarize.projected_hours(one) is None
    bare = _run_dir(tmp_path, "Ant-v4", "beta_ad", 0, [10000])
    assert summarize.projected_hours(bare) is None
    (d / "progress.csv").write_text("env_step,update_step\n10000,0\n15000,5000\n20000,10000\n")
    assert summarize.projected_hours(d) is None  # no wall_time_s column


def test_diverged_seed_and_cpu_id(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A seed that diverged early: its own step and a None final return; the CPU's numbers."""
    summarize = _load()
    monkeypatch.setattr(summarize, "RUNS", tmp_path)
    for seed, (final, step) in enumerate([(10.0, 20000), (None, 15000), (30.0, 20000)]):
        d = _run_dir(
            tmp_path, "Hopper-v4", "beta_omt", seed, [10000, 15000, 20000][: step // 5000 - 1]
        )
        machine = {"cpu_model": "AMD EPYC", "cpu_id": "family 23 model 1", "cpu_capability": "AVX2"}
        (d / "config.json").write_text(json.dumps({"git_commit": "abcdef0123", "machine": machine}))
        _finish(d, seed, final, "non-finite loss" if final is None else None)
        result = json.loads((d / "result.json").read_text())
        (d / "result.json").write_text(json.dumps({**result, "final_env_step": step}))
    row = summarize.group_row("Hopper-v4", "beta_omt")
    assert "| AMD EPYC family 23 model 1 (AVX2) |" in row
    assert "| 10.0, none, 30.0 | 20.0 (steps differ) | 15000/20000 |" in row
    assert "seed 1: non-finite loss at 20000" in row


def test_write_replaces_the_block(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    summarize = _load()
    runs = tmp_path / "runs"
    monkeypatch.setattr(summarize, "RUNS", runs)
    d = _run_dir(runs, "Hopper-v4", "beta_omt", 0, [10000, 15000, 20000])
    _finish(d, 0, 42.0)
    readme = tmp_path / "README.md"
    readme.write_text(f"head\n{summarize.BEGIN}\nold table\n{summarize.END}\ntail\n")
    summarize.write(readme)
    text = readme.read_text()
    assert text.startswith(f"head\n{summarize.BEGIN}\n| task |") and text.endswith(
        f"{summarize.END}\ntail\n"
    )
    assert "old table" not in text and "| 42.0 | 42.0 | 20000 |" in text
    assert "1 ended group, 2.0 h" in text and "No group" not in text
    assert "Projected: 1 of the grid's 16 groups, " in text and "not projected" not in text
    readme.write_text("no markers\n")
    with pytest.raises(SystemExit, match="lacks the markers"):
        summarize.write(readme)
    assert summarize.main(["--bogus"]) == 2
