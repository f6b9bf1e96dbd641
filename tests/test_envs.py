"""MuJoCo's warnings file goes to the run's directory, not the user's working directory."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from harness.envs import MUJOCO_LOG, mujoco_log_into


def test_mujoco_log_moves_into_the_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    monkeypatch.chdir(tmp_path)
    with mujoco_log_into(str(run_dir)):
        Path(MUJOCO_LOG).write_text("WARNING: settotalmass\n")
    assert not (tmp_path / MUJOCO_LOG).exists()
    assert (run_dir / "mujoco_log.txt").read_text() == "WARNING: settotalmass\n"


def test_a_users_own_mujoco_log_keeps_its_lines(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    monkeypatch.chdir(tmp_path)
    Path(MUJOCO_LOG).write_text("older\n")
    with mujoco_log_into(str(run_dir)):
        with open(MUJOCO_LOG, "a") as fh:
            fh.write("new\n")
    assert Path(MUJOCO_LOG).read_text() == "older\n"
    assert (run_dir / "mujoco_log.txt").read_text() == "new\n"
    with mujoco_log_into(str(run_dir)):
        pass  # nothing written: nothing moved
    assert os.path.getsize(run_dir / "mujoco_log.txt") == 4
