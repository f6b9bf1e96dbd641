"""evaluate.py: faithful re-evaluation of saved runs, videos, filmstrips and bad input."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import evaluate
from harness import render
from harness.checkpoint import FAULT_ENV
from tests.helpers import ROOT, TINY, read_progress, run_cli

# TINY trains 600 steps: checkpoint 1 follows the warm-up evaluation (step 200), checkpoints
# 2 and 3 follow the evaluations at steps 400 and 600 (the last one).
LAST_CHECKPOINT = "3"
EARLIER_EVALUATIONS = "2"  # before the last row's: those of steps 200 and 400


def run_eval(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run ``evaluate.py`` from the repository root (text output)."""
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"}
    cmd = [sys.executable, str(ROOT / "evaluate.py"), *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished tiny run, killed while writing its last checkpoint and resumed from the one
    before (its envs re-simulated: its rows are the uninterrupted run's); the resumed launch
    evaluates once, at the last step, with the weights it then saves as ``policy_final.pt``.
    """
    root = tmp_path_factory.mktemp("evaluate")
    killed = run_cli(*TINY, "--logdir", str(root), env={FAULT_ENV: LAST_CHECKPOINT})
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-3000:]
    resumed = run_cli(*TINY, "--logdir", str(root), "--resume")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "at env step 400" in resumed.stdout  # one evaluation (600) in the resumed launch
    return root / "Hopper-v4" / "beta_omt" / "seed_0"


@pytest.fixture(scope="session")  # set up before ``trained``: a skip costs no training
def gl_backend() -> str:
    """The OpenGL backend evaluate.py would use; skips (with the reason) where none renders."""
    backend, problem = render.pick_gl_backend(os.environ)
    if problem:
        pytest.skip(f"no OpenGL backend renders MuJoCo here: {problem}")
    return backend


def _json(path: Path) -> dict:
    return json.loads(path.read_text())


def test_final_evaluation_matches_the_harness(trained: Path) -> None:
    """evaluate.py --rewind 2 returns bit for bit the harness's own last evaluation.

    Exact because every input is the same: the weights (``policy_final.pt`` is saved after the
    last evaluation, with nothing trained in between), the environments (``make_envs`` with
    the config's backend, ``min(episodes, 10)`` of them, seeded ``seed + 1``, reset as the two
    earlier evaluations reset them, in the training launch and in the resumed one's rewind),
    the collector (``NoGradCollector``, reset then ``collect(n_episode=...)`` as Tianshou's
    trainer does) and the action rule (the distribution mean, which draws no random numbers).
    The CSV and the JSON store floats as ``repr``, which round-trips.
    """
    proc = run_eval(str(trained), "--episodes", "2", "--rewind", EARLIER_EVALUATIONS)
    assert proc.returncode == 0, proc.stderr[-3000:]
    last = read_progress(trained / "progress.csv")[-1]
    assert int(last["env_step"]) == 600
    assert not (trained / "eval_final_0.json").exists()  # apart from fresh-env results
    result = _json(trained / f"eval_final_0_rewind{EARLIER_EVALUATIONS}.json")
    assert result["return_mean"] == float(last["test_return_mean"])
    assert result["return_std"] == float(last["test_return_std"])
    assert result["length_mean"] == float(last["test_length_mean"])
    assert (result["seed"], result["env_seed"], result["stochastic"]) == (0, 1, False)
    assert result["trained_env_step"] == 600 and len(result["returns"]) == 2
    assert result["rewind"] == 2


def _gif_frames(path: Path) -> tuple[int, int, tuple[int, int]]:
    """(frames, total duration in ms, (width, height)) of a GIF."""
    from PIL import Image

    with Image.open(path) as im:
        durations = []
        for k in range(im.n_frames):
            im.seek(k)
            durations.append(im.info["duration"])
        return len(durations), sum(durations), im.size


STRIDE = 5  # Hopper acts at 125 Hz; --fps 25 keeps every 5th recorded state


def test_gif_video_and_filmstrip(gl_backend: str, trained: Path, tmp_path: Path) -> None:
    gif, strip = tmp_path / "out" / "hop.gif", tmp_path / "strip.png"
    args = ["--episodes", "0", "--weights", "best", "--video", str(gif), "--video-episodes", "2"]
    args += ["--max-steps", "12", "--filmstrip", str(strip), "--filmstrip-frames", "4"]
    proc = run_eval(str(trained), *args, "--width", "160", "--height", "120", timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"({gl_backend})" in proc.stdout
    found = re.search(r"lengths (\d+), (\d+);", proc.stdout)
    written = re.search(r"wrote video .*, (\d+) frames at 25 fps", proc.stdout)
    assert found and written, proc.stdout
    lengths = [int(n) for n in found.groups()]
    expected = sum(n // STRIDE + 1 for n in lengths)  # states 0..n of each episode
    assert int(written.group(1)) == expected
    frames, duration, size = _gif_frames(gif)
    assert size == (160, 120)
    assert duration == expected * 40  # pillow merges repeated frames, adding their durations
    assert 1 <= frames <= expected
    import imageio.v3 as iio

    picture = iio.imread(strip)
    tiles = len(render.spaced(lengths[0] + 1, 4))
    assert picture.shape == (120, tiles * 90 + (tiles - 1) * 2, 3)  # 3:4 crops, 2 px gaps
    assert not list(trained.glob("eval_best_*.json"))  # --episodes 0 scores nothing


def test_stochastic_with_mp4_is_saved_apart(trained: Path, tmp_path: Path, gl_backend: str) -> None:
    deterministic = trained / "eval_final_0.json"
    before = deterministic.read_bytes() if deterministic.exists() else None
    mp4 = tmp_path / "hop.mp4"
    args = ["--episodes", "2", "--stochastic", "--video", str(mp4), "--max-steps", "10"]
    proc = run_eval(str(trained), *args, "--width", "160", "--height", "112", timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = _json(trained / "eval_final_0_stochastic.json")
    assert result["stochastic"] is True and "sampled" in result["action"]
    assert (deterministic.read_bytes() if deterministic.exists() else None) == before
    last = read_progress(trained / "progress.csv")[-1]
    assert result["return_mean"] != float(last["test_return_mean"])  # it did sample
    rendered = result["rendered"]
    assert rendered["gl_backend"] == gl_backend and rendered["video_fps"] == 25.0
    assert rendered["video_frames"] == rendered["lengths"][0] // STRIDE + 1
    import imageio.v2 as iio2

    frames = iio2.mimread(mp4, memtest=False)
    assert len(frames) == rendered["video_frames"] and frames[0].shape == (112, 160, 3)


# ----------------------------------------------------------------------------- bad input


def _fake_run(tmp_path: Path, trained: Path, **changes: object) -> Path:
    """A copy of ``trained``'s config.json (and weights) with some keys changed or removed."""
    d = tmp_path / "run"
    d.mkdir()
    config = _json(trained / "config.json")
    for key, value in changes.items():
        if value is None:
            config.pop(key)
        else:
            config[key] = value
    (d / "config.json").write_text(json.dumps(config))
    shutil.copy(trained / "policy_final.pt", d / "policy_final.pt")
    return d


def _one_line_error(capsys: pytest.CaptureFixture[str], code: int, *needles: str) -> None:
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("evaluate.py: error:"), err
    for needle in needles:
        assert needle in err, err


def test_not_a_run_exits_2_with_one_line(tmp_path: Path) -> None:
    proc = run_eval(str(tmp_path))
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"evaluate.py: error: {str(tmp_path)!r} is not a run directory (no config.json)"
    ]


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"dist": None}, "no 'dist'"),
        ({"hidden_sizes": "16 16"}, "'hidden_sizes'"),
        ({"seed": True}, "'seed'"),
        ({"dist": "gamma_ad"}, "unknown dist"),
        ({"batch_size": -1}, "--batch-size must be positive"),
    ],
)
def test_config_that_no_longer_parses(
    tmp_path: Path, trained: Path, capsys: pytest.CaptureFixture[str], changes: dict, needle: str
) -> None:
    run = _fake_run(tmp_path, trained, **changes)
    code = evaluate.main([str(run), "--episodes", "1"])
    _one_line_error(capsys, code, "no longer parses", needle)
    assert not list(run.glob("eval_*.json"))


def test_weights_that_do_not_fit(
    tmp_path: Path, trained: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _fake_run(tmp_path, trained, hidden_sizes=[8, 8])
    _one_line_error(capsys, evaluate.main([str(run)]), "hidden_sizes=[16, 16]")
    (run / "policy_final.pt").write_bytes(b"not a weights file")
    _one_line_error(capsys, evaluate.main([str(run)]), "unreadable weights file")


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--weights", "best"], ("no policy_best.pt",)),
        (["--video", "x.avi"], ("--video must end in .mp4 or .gif",)),
        (["--filmstrip", "x.jpg"], ("--filmstrip must end in .png",)),
        (["--video", "{run}/policy_final.pt/x.gif"], ("cannot write --video",)),
        (["--filmstrip", "{run}/config.json/strip.png"], ("cannot write --filmstrip",)),
        (["--video-episodes", "0", "--video", "x.gif"], ("--video-episodes must be >= 1",)),
        (["--episodes", "0"], ("--episodes 0 needs --video or --filmstrip",)),
        (["--width", "161", "--video", "x.gif"], ("--width must be even",)),
        (["--rewind", "-1"], ("--rewind must be >= 0",)),
        (["--rewind", "1", "--episodes", "11"], ("--rewind needs --episodes 1..10",)),
        (["--rewind", "1", "--episodes", "0", "--video", "x.gif"], ("--rewind needs --episodes",)),
    ],
)
def test_bad_outputs_and_options(
    tmp_path: Path,
    trained: Path,
    capsys: pytest.CaptureFixture[str],
    args: list[str],
    needles: tuple[str, ...],
) -> None:
    run = _fake_run(tmp_path, trained)
    code = evaluate.main([str(run), *(a.format(run=run) for a in args)])
    _one_line_error(capsys, code, *needles)
    assert sorted(p.name for p in run.iterdir()) == ["config.json", "policy_final.pt"]


def test_video_directory_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{}")
    (tmp_path / "v.gif").mkdir()
    code = evaluate.main([str(run), "--video", str(tmp_path / "v.gif")])
    _one_line_error(capsys, code, "is a directory")


# ----------------------------------------------------------------------------- rendering setup


def test_backend_choice(monkeypatch: pytest.MonkeyPatch) -> None:
    assert render.gl_candidates({"MUJOCO_GL": "glfw"}) == ["glfw"]
    monkeypatch.setattr(render.shutil, "which", lambda name: None)
    monkeypatch.setattr(render.os.path, "exists", lambda path: False)
    assert render.gl_candidates({}) == ["osmesa"]
    monkeypatch.setattr(render.os.path, "exists", lambda path: path == "/dev/nvidia0")
    assert render.gl_candidates({}) == ["egl", "osmesa"]


def test_failed_backend_falls_back_then_reports(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(render, "gl_candidates", lambda environ: ["egl", "osmesa"])
    monkeypatch.setattr(render, "gl_problem", lambda b, e: None if b == "osmesa" else "no")
    assert render.pick_gl_backend({}) == ("osmesa", None)
    monkeypatch.setattr(render, "gl_problem", lambda b, e: f"{b} broken")
    assert render.pick_gl_backend({}) == ("osmesa", "osmesa broken")


def test_missing_osmesa_names_the_package(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(render.ctypes.util, "find_library", lambda name: None)
    assert "apt-get install libosmesa6" in str(render.gl_problem("osmesa", {}))


def test_spaced_frames() -> None:
    assert render.spaced(51, 6) == [0, 10, 20, 30, 40, 50]
    assert render.spaced(3, 8) == [0, 1, 2]
