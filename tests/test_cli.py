"""End-to-end CLI tests: every variant trains a few hundred steps and writes all outputs;
same seed gives identical curves; bad input exits 2 with one line and writes nothing."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from harness.io import PROGRESS_COLUMNS
from harness.runlock import LOCK
from tests.helpers import TINY, read_progress, run_cli, without_time

VARIANTS = [
    ("beta_ad", []),
    ("beta_omt", []),
    ("normal", []),
    ("tanh_normal", []),
    ("beta_omt", ["--ablation", "softplus", "non_concave"]),
]


def _run_dir(root: Path, dist: str, ablation: list[str], seed: int = 0) -> Path:
    variant = "-".join([dist, *sorted(ablation[1:])])
    return root / "Hopper-v4" / variant / f"seed_{seed}"


@pytest.fixture(scope="module")
def smoke_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("smoke")
    for dist, ablation in VARIANTS:
        proc = run_cli(*TINY, "--dist", dist, *ablation, "--logdir", str(root))
        assert proc.returncode == 0, proc.stderr[-3000:]
    return root


@pytest.mark.parametrize(("dist", "ablation"), VARIANTS)
def test_smoke_run_writes_every_output(smoke_root: Path, dist: str, ablation: list[str]) -> None:
    d = _run_dir(smoke_root, dist, ablation)
    for name in ("config.json", "progress.csv", "result.json", "policy_best.pt"):
        assert (d / name).is_file(), name
    assert (d / "policy_final.pt").is_file()
    assert not (d / "checkpoint.pt").exists() and not (d / "buffer").exists()  # no --keep-buffer
    assert any(p.name.startswith("events.out.tfevents") for p in d.iterdir())
    rows = read_progress(d / "progress.csv")
    assert list(rows[0]) == list(PROGRESS_COLUMNS)
    assert [int(r["env_step"]) for r in rows] == [200, 400, 600]
    assert all(float(r["actor_loss"]) == float(r["actor_loss"]) for r in rows[1:])
    result = json.loads((d / "result.json").read_text())
    assert result["status"] == "finished" and result["final_env_step"] == 600
    assert result["final_return_mean"] == pytest.approx(float(rows[-1]["test_return_mean"]))
    assert result["steps_per_s"] > 0
    config = json.loads((d / "config.json").read_text())
    assert config["dist"] == dist and config["batch_size"] == 32
    assert config["versions"]["tianshou"].startswith("2.0")
    assert "git_commit" in config and config["env_backend"] in ("envpool", "gymnasium")


def test_bf16_is_refused_where_it_would_be_slower(tmp_path: Path) -> None:
    """``--precision bf16`` on hardware without fast bf16 (the probe faked slow, so the test
    means the same on every CPU) exits 2 with one line naming the CPU and the ratio."""
    proc = run_cli(
        *TINY, "--precision", "bf16", "--logdir", str(tmp_path), env={"SACBETA_FAKE_BF16": "slow"}
    )
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()
    assert "would be slower on this CPU" in line and "0.02x the fp32 speed" in line, line
    assert "--precision fp32 or auto" in line
    assert not (tmp_path / "Hopper-v4").exists()


@pytest.mark.parametrize("dist,seed_flag", [("beta_ad", "--seed"), ("beta_omt", "--seeds")])
def test_same_seed_gives_identical_progress(
    smoke_root: Path, tmp_path: Path, dist: str, seed_flag: str
) -> None:
    """The same command twice writes the same ``progress.csv`` (wall time aside), and
    ``--seeds 0`` writes what ``--seed 0`` writes (a ``--seed`` run is a group of one)."""
    proc = run_cli(*TINY, "--dist", dist, seed_flag, "0", "--logdir", str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    first = read_progress(_run_dir(smoke_root, dist, []) / "progress.csv")
    second = read_progress(_run_dir(tmp_path, dist, []) / "progress.csv")
    assert without_time(first) == without_time(second)


def test_other_variants_do_not_import_tensorflow(tmp_path: Path) -> None:
    """A whole beta_omt run (TensorBoard writer included) never imports TensorFlow."""
    import subprocess
    import sys

    args = [*TINY, "--dist", "beta_omt", "--logdir", str(tmp_path)]
    code = (
        "import sys, mujoco_sac; rc = mujoco_sac.main(sys.argv[1:]);"
        "assert rc == 0, rc; assert 'tensorflow' not in sys.modules, 'tensorflow imported'"
    )
    root = Path(__file__).parent.parent
    proc = subprocess.run([sys.executable, "-c", code, *args], cwd=root, capture_output=True)
    assert proc.returncode == 0, proc.stderr[-2000:]


BAD_INPUT = [
    (["--task", "Nope-v9"], "unknown task 'Nope-v9'"),
    (["--dist", "gamma"], "unknown dist 'gamma'"),
    (["--dist", "normal", "--ablation", "no_clip"], "does not apply to dist 'normal'"),
    (["--ablation", "bogus"], "ablation 'bogus' does not apply"),
    (["--batch-size", "0"], "--batch-size must be positive"),
    (["--total-steps", "-5"], "--total-steps must be positive"),
    (["--wandb-project", "p"], "--wandb-project needs --logger wandb"),
    (["--logger", "wandb", "--wandb-tags", "t" * 65], "a W&B tag has 1 to 64 characters"),
    (["--epoch-steps", "0"], "--epoch-steps must be positive"),
    (["--hidden-sizes", "0", "4"], "--hidden-sizes must be positive"),
    (["--start-steps", "700"], "must be below --total-steps"),
    (["--gamma", "1.5"], "--gamma must be in (0, 1]"),
    (["--seed", "abc"], "invalid int value"),
    (["--seed", "-1"], "--seed must be in [0, "),
    (["--seed", "4294967295"], "--seed must be in [0, "),
    (["--resume", "--overwrite"], "exclude each other"),
    (["--task", "CartPole-v1"], "needs a continuous (Box) action space"),
    (["--total-steps", "1.5e3.5"], "invalid integer value: '1.5e3.5'"),
    (["--total-steps", "2.5"], "invalid integer value: '2.5'"),
    (["--batch-size", "1e-3"], "invalid integer value: '1e-3'"),
    (["--buffer-size", "inf"], "invalid integer value: 'inf'"),
    (["--reference-update", "--fused-adam"], "--fused-adam applies to the engine's update"),
    (["--alpha", "inf"], "--alpha must be finite"),
    (["--auto-alpha", "--target-entropy", "nan"], "--target-entropy must be finite"),
    (["--buffer-size", "1e18"], "GiB of memory available"),
    (["--updates-per-step", "0.2"], "--updates-per-step must be a whole number >= 1"),
    (["--threads", "100000"], "--threads must be in [0, "),
    (["--batch-size", "6000"], "must not exceed --buffer-size"),
    (["--seeds", "0", "1", "0"], "--seeds repeat: [0, 1, 0]"),
    (["--seed", "1", "--seeds", "0", "1"], "--seed and --seeds exclude each other"),
    (["--seeds", "0", "-4"], "--seeds must be in [0, "),
    (["--hidden-sizes", "1000000", "1000000"], "GiB of weights, more than the"),
    (["--seeds", "0", "1", "--reference-update"], "--reference-update trains one --seed"),
    (["--reference-update", "--precision", "auto"], "--precision applies to the engine's"),
]


@pytest.mark.parametrize(("args", "message"), BAD_INPUT)
def test_bad_input_exits_2_with_one_line(tmp_path: Path, args: list[str], message: str) -> None:
    proc = run_cli(*TINY, *args, "--logdir", str(tmp_path / "exp"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "exp" / "Hopper-v4").exists()


def test_scientific_counts_and_exact_budget(tmp_path: Path) -> None:
    """``1e3``-style counts are accepted; a budget that is not the warm-up plus a multiple of
    ``--epoch-steps`` ends with a shorter epoch at exactly ``--total-steps``."""
    args = ["--total-steps", "3e2", "--start-steps", "1E2", "--epoch-steps", "500"]
    proc = run_cli(*TINY, *args, "--logdir", str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    d = _run_dir(tmp_path, "beta_omt", [])
    rows = read_progress(d / "progress.csv")
    assert [(int(r["env_step"]), int(r["update_step"])) for r in rows] == [(100, 0), (300, 200)]
    config = json.loads((d / "config.json").read_text())
    assert (config["total_steps"], config["start_steps"]) == (300, 100)
    assert json.loads((d / "result.json").read_text())["last_step"] == 300


def test_no_warm_up(tmp_path: Path) -> None:
    """``--start-steps 0``: no random steps; the first evaluation is of the initial policy."""
    args = ["--start-steps", "0", "--total-steps", "300"]
    proc = run_cli(*TINY, *args, "--logdir", str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = read_progress(_run_dir(tmp_path, "beta_omt", []) / "progress.csv")
    assert [(int(r["env_step"]), int(r["update_step"])) for r in rows] == [
        (0, 0),
        (200, 200),
        (300, 300),
    ]


def test_unwritable_logdir(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    proc = run_cli(*TINY, "--logdir", str(blocker / "sub"))
    assert proc.returncode == 2 and "cannot write to --logdir" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_finished_run_is_not_overwritten(smoke_root: Path) -> None:
    d = _run_dir(smoke_root, "normal", [])
    before = {p.name: p.stat().st_mtime_ns for p in d.iterdir() if p.name != LOCK}
    proc = run_cli(*TINY, "--dist", "normal", "--logdir", str(smoke_root))
    assert proc.returncode == 2 and "already finished" in proc.stderr
    assert {p.name: p.stat().st_mtime_ns for p in d.iterdir() if p.name != LOCK} == before
    proc = run_cli(*TINY, "--dist", "normal", "--logdir", str(smoke_root), "--resume")
    assert proc.returncode == 0 and "nothing to resume" in proc.stdout
    assert {p.name: p.stat().st_mtime_ns for p in d.iterdir() if p.name != LOCK} == before


def test_help_lists_every_flag() -> None:
    proc = run_cli("--help")
    assert proc.returncode == 0
    for flag in ("--dist", "--ablation", "--ad-backend", "--auto-alpha", "--resume", "--device"):
        assert flag in proc.stdout
    assert os.path.basename("mujoco_sac.py") in proc.stdout


def test_gymnasium_fallback_runs(tmp_path: Path) -> None:
    proc = run_cli(*TINY, "--dist", "tanh_normal", "--no-envpool", "--logdir", str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    d = _run_dir(tmp_path, "tanh_normal", [])
    assert json.loads((d / "config.json").read_text())["env_backend"] == "gymnasium"
    assert [int(r["env_step"]) for r in read_progress(d / "progress.csv")] == [200, 400, 600]
    assert "test return" in proc.stdout


def test_memory_check_counts_every_member_of_a_group() -> None:
    """A buffer size that fits once in the available memory but not five times is refused
    for ``--seeds`` with five seeds only (Hopper: 31 values of 8 bytes a transition)."""
    from harness.config import parse_command
    from harness.exits import UsageError
    from harness.resources import available_memory

    memory = available_memory()
    assert memory is not None and memory > 0
    size = str(memory // (3 * 8 * 31))
    parse_command(["--seed", "0", "--buffer-size", size])
    with pytest.raises(UsageError, match=r"x 5 runs needs about .* GiB of memory available"):
        parse_command(["--seeds", "0", "1", "2", "3", "4", "--buffer-size", size])


def test_another_tianshou_release_exits_2_with_one_line(tmp_path: Path) -> None:
    """The private names of Tianshou the harness uses are checked against its release."""
    import subprocess
    import sys

    args = [*TINY, "--logdir", str(tmp_path)]
    code = (
        "import sys, tianshou; tianshou.__version__ = '9.9.9'; import mujoco_sac;"
        "sys.exit(mujoco_sac.main(sys.argv[1:]))"
    )
    root = Path(__file__).parent.parent
    proc = subprocess.run(
        [sys.executable, "-c", code, *args], cwd=root, capture_output=True, text=True
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith("mujoco_sac.py: error: tianshou 9.9.9 is installed")
    assert "Traceback" not in proc.stderr
    assert not list(tmp_path.rglob("progress.csv"))


def test_adam_kernel_default_and_resume_guard() -> None:
    """The engine's Adam is the fused kernel unless ``--no-fused-adam``; the oracle keeps
    Tianshou's Adam; a checkpoint of the other kernel is refused on resume (one line)."""
    from harness.checkpoint import CheckpointError
    from harness.config import parse_command
    from harness.runfiles import check_matches

    assert parse_command([]).config.fused_adam is True
    assert parse_command(["--no-fused-adam"]).config.fused_adam is False
    assert parse_command(["--reference-update"]).config.fused_adam is False
    assert parse_command(["--reference-update", "--no-fused-adam"]).config.fused_adam is False
    foreach = parse_command(["--no-fused-adam"]).config.to_dict()
    fused = parse_command([]).config.to_dict()
    check_matches(fused, fused)
    with pytest.raises(CheckpointError, match="fused_adam is False in the checkpoint, True now"):
        check_matches(foreach, fused)
