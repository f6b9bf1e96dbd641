"""``python -m campaign status``: the committed grid (every group finished), a live tree (a
group running, with its rate and ETA), and a tree with a diverged member."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from tests.helpers import ROOT, TINY


def _status(root: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "campaign", "status", str(root)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )


def _rows(out: str) -> dict[str, list[str]]:
    lines = out.strip().splitlines()
    assert lines[0].split()[:2] == ["group", "state"]
    return {line.split()[0]: line.split()[1:] for line in lines[1:]}


def test_the_committed_grid_is_finished() -> None:
    proc = _status(ROOT / "results" / "grid100k" / "runs")
    assert proc.returncode == 0, proc.stderr
    rows = _rows(proc.stdout)
    assert len(rows) == 16 and all(r[0] == "finished" for r in rows.values())
    assert rows["Ant-v4/tanh_normal"][1:3] == ["100000/100000", "724.1"]


def test_a_live_group_shows_its_rate_and_eta(tmp_path: Path) -> None:
    root = tmp_path / "runs"
    args = [*TINY, "--dist", "beta_omt", "--seeds", "0", "1", "--epoch-steps", "100"]
    args += ["--total-steps", "3000", "--logdir", str(root)]
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"}
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "mujoco_sac.py"), *args], cwd=ROOT, env=env,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        progress = root / "Hopper-v4" / "beta_omt" / "seed_1" / "progress.csv"
        end = time.time() + 240
        while not (progress.exists() and len(progress.read_text().splitlines()) >= 4):
            assert time.time() < end and proc.poll() is None
            time.sleep(0.2)
        row = _rows(_status(root).stdout)["Hopper-v4/beta_omt"]
        assert row[0] == "running" and row[1].endswith("/3000")
        assert float(row[3]) > 0 and float(row[4]) >= 0 and row[5] in ("h", "d")  # rate, ETA
    finally:
        proc.kill()
        proc.wait()
    row = _rows(_status(root).stdout)["Hopper-v4/beta_omt"]
    assert row[0] == "stopped"  # killed: its lock died with it


def test_a_diverged_member(tmp_path: Path) -> None:
    root = tmp_path / "runs"
    source = ROOT / "results" / "grid100k" / "runs" / "Hopper-v4" / "normal"
    shutil.copytree(source, root / "Hopper-v4" / "normal")
    result = root / "Hopper-v4" / "normal" / "seed_3" / "result.json"
    data = json.loads(result.read_text())
    result.write_text(json.dumps({**data, "status": "diverged", "reason": "nan in actor loss"}))
    rows = _rows(_status(root).stdout)
    assert rows["Hopper-v4/normal"][:2] == ["diverged", "(1/5)"]
