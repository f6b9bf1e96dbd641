"""Shared helpers for the CLI tests: run ``mujoco_sac.py`` in a subprocess with tiny settings."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TINY = [
    "--task", "Hopper-v4",
    "--total-steps", "600",
    "--start-steps", "200",
    "--epoch-steps", "200",
    "--test-episodes", "2",
    "--batch-size", "32",
    "--buffer-size", "5000",
    "--hidden-sizes", "16", "16",
    "--threads", "1",
]  # fmt: skip


def run_cli(
    *args: str, timeout: float = 300, env: dict | None = None
) -> subprocess.CompletedProcess:
    """Run the CLI from the repository root; returns the completed process (text output)."""
    full_env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3", **(env or {})}
    return subprocess.run(
        [sys.executable, str(ROOT / "mujoco_sac.py"), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=full_env,
    )


def read_progress(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def without_time(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]
