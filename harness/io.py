"""Crash-safe outputs: atomic file writes and the append-only ``progress.csv``.

Every file is written to a temporary sibling, flushed, fsynced and renamed over the target, so
a crash leaves either the old or the new file, never a torn one.
"""

from __future__ import annotations

import csv
import json
import os
import tempfile
from collections.abc import Callable, Iterable
from typing import Any, BinaryIO

#: The checkpoint of a command (its runs, a ``--seed`` run too), in its first run's directory.
CHECKPOINT = "checkpoint.pt"

PROGRESS_COLUMNS = (
    "env_step",
    "update_step",
    "epoch",
    "wall_time_s",
    "test_return_mean",
    "test_return_std",
    "test_length_mean",
    "actor_loss",
    "critic1_loss",
    "critic2_loss",
    "alpha",
    "alpha_loss",
)


def atomic_write(path: str, write: Callable[[BinaryIO], None]) -> None:
    """Write ``path`` atomically: ``write(fh)`` into a temp file, fsync, rename."""
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=os.path.basename(path))
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: str, data: Any) -> None:
    """Atomically write pretty JSON."""
    text = json.dumps(data, indent=2, sort_keys=True, default=str) + "\n"
    atomic_write(path, lambda fh: fh.write(text.encode()))


def read_json(path: str) -> Any:
    with open(path) as fh:
        return json.load(fh)


def json_object(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The JSON object in ``path``; ``None`` where it is missing, unreadable or not an object
    (the readers of run directories that may be half-written or another tool's)."""
    try:
        with open(path) as fh:
            data = json.load(fh)
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _fmt(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


class ProgressCSV:
    """``progress.csv``: one row per evaluation, appended and fsynced."""

    def __init__(self, path: str) -> None:
        self.path = path
        if not os.path.exists(path):
            self.rewrite([])

    def rows(self) -> list[dict[str, str]]:
        with open(self.path, newline="") as fh:
            return list(csv.DictReader(fh))

    def rewrite(self, rows: Iterable[dict[str, Any]]) -> None:
        """Atomically replace the file with ``rows`` (used when resuming)."""
        lines = [",".join(PROGRESS_COLUMNS)]
        lines += [",".join(_fmt(r.get(c)) for c in PROGRESS_COLUMNS) for r in rows]
        text = "\n".join(lines) + "\n"
        atomic_write(self.path, lambda fh: fh.write(text.encode()))

    def truncate_after(self, env_step: int) -> None:
        """Keep only rows with ``env_step <= env_step`` (each evaluation exactly once)."""
        self.rewrite([r for r in self.rows() if int(r["env_step"]) <= env_step])

    def append(self, row: dict[str, Any]) -> None:
        with open(self.path, "a", newline="") as fh:
            fh.write(",".join(_fmt(row.get(c)) for c in PROGRESS_COLUMNS) + "\n")
            fh.flush()
            os.fsync(fh.fileno())


def check_writable(directory: str) -> None:
    """Create ``directory`` and prove a file can be written there (raises ``OSError``)."""
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".probe-")
    os.close(fd)
    os.unlink(tmp)
