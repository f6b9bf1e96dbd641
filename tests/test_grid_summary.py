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
    steps = [10000, 15000, 20000, 25000, 30000]
    walls = [100.0, 600.0, 1000.0, 1500.0, 1900.0]  # 0.1 s/step, then 0.08, 0.1, 0.08
    d = _run_dir(tmp_path, "Hopper-v4", "beta_omt", 0, steps, walls)
    assert summarize.projected_hours(d) == pytest.approx((100.0 + 0.08 * 990_000) / 3600)
    one = _run_dir(tmp_path, "Ant-v4", "normal", 0, [10000, 15000], [10.0, 510.0])
    assert summarize.projected_hours(one) == pytest.approx((10.0 + 0.1 * 990_000) / 3600)
    bare = _run_dir(tmp_path, "Ant-v4", "beta_ad", 0, [10000])
    assert summarize.projected_hours(bare) is None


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
    assert "1 ended group, 2.0 h" in text and "(of the grid's 16 groups)" in text
    readme.write_text("no markers\n")
    with pytest.raises(SystemExit, match="lacks the markers"):
        summarize.write(readme)
    assert summarize.main(["--bogus"]) == 2
