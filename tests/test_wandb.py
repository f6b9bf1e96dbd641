"""``--logger wandb``: the offline W&B runs a command writes, read back from their files.

Every test runs ``mujoco_sac.py`` with ``WANDB_MODE=offline`` (real ``wandb``, no network)
and reads each run's ``run-<id>.wandb`` file: W&B's record log (LevelDB's log format behind a
``:W&B`` header) of ``wandb.proto`` ``Record`` messages, the data ``wandb sync`` uploads.
The last tests reopen a run with ``evaluate.py --wandb`` and read its second file.
"""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import torch
from wandb.proto import wandb_internal_pb2 as pb

from harness import render, runlock
from harness.io import PROGRESS_COLUMNS
from tests.helpers import ROOT, TINY, read_progress, run_cli, without_time
from tests.test_resume import KILL_AT_DRAW, KILLED_AT_DRAW

BLOCK = 32768  # the record log's block size (LevelDB's)
HEADER = 7  # ":W&B", magic 0xBEE1, version; also each chunk's header: crc, length, type
FULL, FIRST, MIDDLE, LAST = 1, 2, 3, 4


def records(path: Path) -> Iterator[pb.Record]:
    """The records of a ``.wandb`` file, in the order W&B wrote them."""
    data = path.read_bytes()
    assert data[:4] == b":W&B", f"{path} is not a W&B record log"
    pos, pending = HEADER, b""
    while pos + HEADER <= len(data):
        if BLOCK - pos % BLOCK < HEADER:  # a block's tail too short for a header is padding
            pos += BLOCK - pos % BLOCK
            continue
        _, length, kind = struct.unpack("<IHB", data[pos : pos + HEADER])
        chunk = data[pos + HEADER : pos + HEADER + length]
        pos += HEADER + length
        if kind in (FULL, FIRST):
            pending = b""
        pending += chunk
        if kind in (FULL, LAST):
            record = pb.Record()
            record.ParseFromString(pending)
            yield record


def _key(item: Any) -> str:
    return item.key or ".".join(item.nested_key)


@dataclass
class OfflineRun:
    """What one launch wrote into one offline run directory."""

    path: Path
    run: Any = None
    config: dict[str, Any] = field(default_factory=dict)
    history: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    exit_code: int | None = None

    @classmethod
    def read(cls, directory: Path) -> OfflineRun:
        (log,) = directory.glob("run-*.wandb")
        out = cls(directory)
        for record in records(log):
            kind = record.WhichOneof("record_type")
            if kind == "run":
                out.run = record.run
                out.config.update(
                    {_key(i): json.loads(i.value_json) for i in record.run.config.update}
                )
            elif kind == "config":
                out.config.update({_key(i): json.loads(i.value_json) for i in record.config.update})
            elif kind == "history":
                out.history.append({_key(i): json.loads(i.value_json) for i in record.history.item})
            elif kind == "summary":
                out.summary.update(
                    {_key(i): json.loads(i.value_json) for i in record.summary.update}
                )
            elif kind == "exit":
                out.exit_code = record.exit.exit_code
        return out


def offline_runs(run_dir: Path) -> list[OfflineRun]:
    """The offline runs of ``run_dir``, oldest launch first."""
    dirs = sorted((run_dir / "wandb").glob("offline-run-*"))
    return [OfflineRun.read(d) for d in dirs]


def wandb_env(tmp_path: Path) -> dict[str, str]:
    """Offline W&B whose own settings, cache and data stay in ``tmp_path``."""
    home = tmp_path / "wandb-home"
    return {
        "WANDB_MODE": "offline",
        "WANDB_CONFIG_DIR": str(home / "config"),
        "WANDB_CACHE_DIR": str(home / "cache"),
        "WANDB_DATA_DIR": str(home / "data"),
    }


def assert_rows_logged(history: list[dict[str, Any]], rows: list[dict[str, str]]) -> None:
    """Each ``progress.csv`` row was logged once, at W&B step ``env_step``, every value equal
    (an empty cell not logged)."""
    assert [h["_step"] for h in history] == [int(r["env_step"]) for r in rows]
    for logged, row in zip(history, rows, strict=True):
        for column in PROGRESS_COLUMNS:
            if row[column] == "":
                assert column not in logged, column
            else:
                assert logged[column] == float(row[column]), (column, logged, row)


def seed_dir(root: Path, seed: int, variant: str = "beta_omt") -> Path:
    return root / "Hopper-v4" / variant / f"seed_{seed}"


def test_group_logs_one_offline_run_per_member(tmp_path: Path) -> None:
    """``--seeds 0 1 --logger wandb``: an offline run per member in its run directory, grouped
    by task and variant, with config.json as its config, every progress.csv row in its history
    and result.json in its summary; the runs compute what a TensorBoard-only command does."""
    before = set(ROOT.iterdir())
    args = [*TINY, "--seeds", "0", "1", "--wandb-tags", "tiny", "smoke"]
    proc = run_cli(
        *args, "--logger", "wandb", "--logdir", str(tmp_path / "w"), env=wandb_env(tmp_path)
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    ids = set()
    for seed in (0, 1):
        d = seed_dir(tmp_path / "w", seed)
        (run,) = offline_runs(d)
        ids.add(run.run.run_id)
        assert run.run.run_group == "Hopper-v4-beta_omt"
        assert run.run.display_name == f"Hopper-v4-beta_omt-seed_{seed}"
        assert run.run.project == "sac-beta" and list(run.run.tags) == ["tiny", "smoke"]
        config = json.loads((d / "config.json").read_text())
        for key in ("seed", "total_steps", "group", "git_commit", "machine", "versions", "logger"):
            assert run.config[key] == config[key], key
        assert_rows_logged(run.history, read_progress(d / "progress.csv"))
        result = json.loads((d / "result.json").read_text())
        assert run.summary["status"] == "finished" and run.exit_code == 0
        assert run.summary["final_return_mean"] == result["final_return_mean"]
        assert run.summary["best_return_mean"] == result["best_return_mean"]
    assert len(ids) == 2
    assert set(ROOT.iterdir()) == before  # nothing of W&B in the repository

    plain = run_cli(*TINY, "--seeds", "0", "1", "--logdir", str(tmp_path / "tb"))  # no W&B flags
    assert plain.returncode == 0, plain.stderr[-3000:]
    for seed in (0, 1):
        assert not (seed_dir(tmp_path / "tb", seed) / "wandb").exists()
        rows = [read_progress(seed_dir(tmp_path / r, seed) / "progress.csv") for r in ("w", "tb")]
        assert without_time(rows[0]) == without_time(rows[1])  # W&B changes nothing computed


LONG = [*TINY, "--total-steps", "1400"]


def test_resume_continues_the_same_wandb_run(tmp_path: Path) -> None:
    """SIGKILL at env step 700 (after the checkpoint at 600), then ``--resume``: the second
    launch reopens the W&B run the checkpoint names (offline: a second file of the same id).
    W&B may not have written the killed launch's last records (its buffer), so the reopened
    run logs the rows again: its file holds every progress.csv row once, the killed one's a
    prefix of them."""
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3", "KILL_AT_DRAW": str(KILL_AT_DRAW)}
    env.update(wandb_env(tmp_path))
    args = [*LONG, "--logger", "wandb", "--logdir", str(tmp_path)]
    cmd = [sys.executable, "-c", KILLED_AT_DRAW, *args]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-3000:]
    d = seed_dir(tmp_path, 0)
    (first,) = offline_runs(d)
    run_id = torch.load(d / "checkpoint.pt", weights_only=False)["members"][0]["wandb_id"]
    assert first.path.name.endswith(f"-{run_id}")
    assert first.exit_code is None  # killed: no exit record (W&B shows it crashed)

    resumed = run_cli(*args, "--resume", env=wandb_env(tmp_path))
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    old, new = offline_runs(d)
    assert old.path == first.path and new.run.run_id == run_id
    rows = read_progress(d / "progress.csv")
    assert_rows_logged(new.history, rows)
    assert_rows_logged(old.history, rows[: len(old.history)])
    assert new.exit_code == 0 and new.summary["status"] == "finished"
    assert new.config["launches"] == json.loads((d / "config.json").read_text())["launches"]


def test_wandb_joins_a_run_trained_without_it(tmp_path: Path) -> None:
    """The logger may change between launches: a run trained to 400 steps with TensorBoard
    only (``--keep-buffer``) and continued to 600 with ``--logger wandb`` gets a W&B run that
    holds every progress.csv row, the earlier launch's too."""
    args = [*TINY, "--keep-buffer", "--logdir", str(tmp_path)]
    first = run_cli(*args, "--total-steps", "400")
    assert first.returncode == 0, first.stderr[-3000:]
    more = run_cli(*args, "--resume", "--logger", "wandb", env=wandb_env(tmp_path))
    assert more.returncode == 0, more.stderr[-3000:]
    d = seed_dir(tmp_path, 0)
    (run,) = offline_runs(d)
    rows = read_progress(d / "progress.csv")
    assert [int(r["env_step"]) for r in rows] == [200, 400, 600]
    assert_rows_logged(run.history, rows)
    assert run.summary["status"] == "finished" and run.summary["final_env_step"] == 600


def test_diverged_members_fail_with_the_reason(tmp_path: Path) -> None:
    """A member that diverges ends its W&B run failed (exit code 3) with result.json's status
    and reason in the summary and the reason in its notes."""
    args = [*TINY, "--seeds", "0", "1", "--ablation", "no_clip", "--logger", "wandb"]
    args += ["--actor-lr", "1e30", "--critic-lr", "1e30", "--logdir", str(tmp_path)]
    proc = run_cli(*args, env=wandb_env(tmp_path))
    assert proc.returncode == 3, proc.stderr[-3000:]
    for seed in (0, 1):
        d = seed_dir(tmp_path, seed, "beta_omt-no_clip")
        result = json.loads((d / "result.json").read_text())
        (run,) = offline_runs(d)
        assert run.exit_code == 3
        assert run.summary["status"] == "diverged" and run.summary["reason"] == result["reason"]
        assert run.summary["last_step"] == result["last_step"]
        assert result["reason"] in run.run.notes
        assert_rows_logged(run.history, read_progress(d / "progress.csv"))


def _refused(tmp_path: Path, code: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    args = [*TINY, "--logger", "wandb", "--logdir", str(tmp_path / "runs")]
    full = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3", **env}
    full.pop("WANDB_API_KEY", None)
    cmd = [sys.executable, "-c", code, *args]
    return subprocess.run(cmd, cwd=ROOT, env=full, capture_output=True, text=True, timeout=120)


def test_without_wandb_exits_2_naming_the_extra(tmp_path: Path) -> None:
    """No wandb importable: exit 2, one line naming the extra, nothing written."""
    code = "import sys; sys.modules['wandb'] = None; import mujoco_sac; sys.exit(mujoco_sac.main())"
    proc = _refused(tmp_path, code, wandb_env(tmp_path))
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert proc.stderr.strip().splitlines() == [
        'mujoco_sac.py: error: --logger wandb needs wandb: pip install -e ".[wandb]" '
        "(or pip install wandb==0.32.0)"
    ]
    assert not (tmp_path / "runs").exists()


def test_online_without_an_api_key_exits_2(tmp_path: Path) -> None:
    """Online mode with no API key and no terminal: exit 2 before anything is written, the
    line pointing to ``wandb login`` and to offline mode."""
    code = "import sys, mujoco_sac; sys.exit(mujoco_sac.main())"
    env = {**wandb_env(tmp_path), "WANDB_MODE": "online", "NETRC": str(tmp_path / "no-netrc")}
    proc = _refused(tmp_path, code, env)
    assert proc.returncode == 2, proc.stderr[-3000:]
    (line,) = proc.stderr.strip().splitlines()
    assert "wandb login" in line and "WANDB_MODE=offline" in line
    assert not (tmp_path / "runs").exists()


def evaluate_cli(*args: str, env: dict[str, str], code: str | None = None) -> Any:
    """``evaluate.py`` in a subprocess with ``env`` (``code``: run it through ``python -c``,
    ``evaluate.main()`` at its end), no API key in the environment."""
    full = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3", **env}
    full.pop("WANDB_API_KEY", None)
    head = ["-c", code] if code else [str(ROOT / "evaluate.py")]
    cmd = [sys.executable, *head, *args]
    return subprocess.run(cmd, cwd=ROOT, env=full, capture_output=True, text=True, timeout=300)


EVAL_NUMBERS = ("return_mean", "return_std", "length_mean", "length_std", "episodes")


def test_evaluate_logs_into_the_training_wandb_run(tmp_path: Path) -> None:
    """``result.json`` keeps the W&B run's id, and ``evaluate.py --wandb --video x.gif``
    reopens that run (offline: a second file of the same id, name and group) to log the eval
    JSON's numbers under ``eval/final/``, the video and the filmstrip as media files, then
    finishes it (exit code 0) without touching its status. Without an OpenGL backend the
    numbers are checked and the media part is skipped."""
    env = wandb_env(tmp_path)
    proc = run_cli(*TINY, "--logger", "wandb", "--logdir", str(tmp_path), env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    d = seed_dir(tmp_path, 0)
    (trained,) = offline_runs(d)
    assert json.loads((d / "result.json").read_text())["wandb_id"] == trained.run.run_id

    _, no_gl = render.pick_gl_backend(os.environ)
    media = ["--video", str(tmp_path / "x.gif"), "--filmstrip", str(tmp_path / "x.png")]
    args = ["--wandb", "--episodes", "2", *([] if no_gl else [*media, "--max-steps", "20"])]
    proc = evaluate_cli(str(d), *args, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    old, new = offline_runs(d)
    assert old.path == trained.path and new.run.run_id == trained.run.run_id
    assert new.run.display_name == trained.run.display_name
    assert new.run.run_group == trained.run.run_group and new.run.project == trained.run.project
    evaluation = json.loads((d / "eval_final_0.json").read_text())
    (row,) = new.history
    for name in (*EVAL_NUMBERS, "trained_env_step"):
        assert row[f"eval/final/{name}"] == evaluation[name], name
    assert evaluation["trained_env_step"] == 600
    assert new.exit_code == 0 and "status" not in new.summary  # the training's status stays
    if no_gl:
        pytest.skip(f"numbers checked; no video: no OpenGL backend renders MuJoCo here: {no_gl}")
    for kind, media_type, path in (
        ("video", "video-file", "x.gif"),
        ("filmstrip", "image-file", "x.png"),
    ):
        assert row[f"eval/final/{kind}._type"] == media_type
        logged = new.path / "files" / row[f"eval/final/{kind}.path"]
        assert logged.read_bytes() == (tmp_path / path).read_bytes()


def test_evaluate_wandb_refusals(tmp_path: Path) -> None:
    """``evaluate.py --wandb`` exits 2 with one line, before it evaluates and without writing
    a ``wandb/`` directory: on a run trained without W&B (``result.json``'s ``wandb_id``
    null), on a run whose lock another process holds (training), without wandb installed, and
    online without an API key."""
    proc = run_cli(*TINY, "--logdir", str(tmp_path / "runs"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    d = seed_dir(tmp_path / "runs", 0)
    assert json.loads((d / "result.json").read_text())["wandb_id"] is None
    env = wandb_env(tmp_path)

    def refused(code: str | None = None, **more: str) -> str:
        proc = evaluate_cli(str(d), "--wandb", env={**env, **more}, code=code)
        assert proc.returncode == 2, proc.stderr[-3000:]
        (line,) = proc.stderr.strip().splitlines()
        assert not (d / "wandb").exists() and not (d / "eval_final_0.json").exists()
        return line

    assert refused() == f"evaluate.py: error: {d} has no W&B run: train with --logger wandb"
    held = runlock.acquire([str(d)])
    try:
        assert f"{d} is training (pid {os.getpid()} " in refused()
    finally:
        runlock.release(held)
    no_wandb = "import sys; sys.modules['wandb'] = None; import evaluate; sys.exit(evaluate.main())"
    assert refused(no_wandb) == (
        'evaluate.py: error: --wandb needs wandb: pip install -e ".[wandb]" '
        "(or pip install wandb==0.32.0)"
    )
    online = refused(WANDB_MODE="online", NETRC=str(tmp_path / "no-netrc"))
    assert "wandb login" in online and "WANDB_MODE=offline" in online
