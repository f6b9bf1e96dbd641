"""``results/grid100k/summarize.py``: a finished, a running and a missing group's rows."""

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


def _run_dir(root: Path, task: str, variant: str, seed: int, steps: list[int]) -> Path:
    d = root / task / variant / f"seed_{seed}"
    d.mkdir(parents=True)
    machine = {"cpu_model": "AMD EPYC", "cpu_capability": "AVX2"}
    (d / "config.json").write_text(json.dumps({"git_commit": "abcdef0123", "machine": machine}))
    rows = ["env_step,update_step"] + [f"{s},{max(s - 10000, 0)}" for s in steps]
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
    assert "2/2 diverged/finished" in done and "100.0, 101.0" in done
    assert "seed 1: non-finite loss at 20000" in done
    running = rows[("Ant-v4", "beta_ad")]
    assert "0/2 running" in running and "15000 so far" in running and "None" not in running
    assert "not started" in rows[("Walker2d-v4", "tanh_normal")]
