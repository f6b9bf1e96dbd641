"""Tests of run_all.sh / sweep.py with a stub trainer (``SAC_TRAIN_CMD``).

The stub mimics the output contract of ``mujoco_sac.py`` (run directory,
``config.json``, ``progress.csv``, ``result.json``, exit codes 0/2/3/other)
in milliseconds; ``STUB_BEHAVIOUR`` (JSON ``{"task/variant/seed": what}``)
makes chosen runs crash, diverge or reject their input.
"""

from __future__ import annotations

import importlib
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from harness.sweep.grid import RunSpec, expand_grid  # noqa: E402
from harness.sweep.plan import TRAIN_CMD_ENV  # noqa: E402

paper = importlib.import_module("paper_results")
sweep = importlib.import_module("sweep")

STUB = r"""
import argparse, contextlib, json, os, sys, time

p = argparse.ArgumentParser()
p.add_argument("--task", required=True)
p.add_argument("--dist", required=True)
p.add_argument("--seed", type=int)
p.add_argument("--seeds", type=int, nargs="+")
p.add_argument("--ablation", nargs="*", default=[])
p.add_argument("--logdir", default="experiments")
p.add_argument("--threads", type=int, default=0)
p.add_argument("--resume", action="store_true")
p.add_argument("--overwrite", action="store_true")
p.add_argument("--total-steps", type=int, default=1000000)
p.add_argument("--epoch-steps", type=int, default=5000)
p.add_argument("--start-steps", type=int, default=10000)
args = p.parse_args()
if (args.seed is None) == (args.seeds is None):
    sys.exit("stub: exactly one of --seed and --seeds")
seeds = args.seeds or [args.seed]
variant = "-".join([args.dist, *sorted(args.ablation)])
behaviour = json.loads(os.environ.get("STUB_BEHAVIOUR", "{}"))


def run_dir(seed):
    return os.path.join(args.logdir, args.task, variant, f"seed_{seed}")


keys = [f"{args.task}/{variant}/{s}" for s in seeds]
print(f"stub trainer {' '.join(keys)} resume={args.resume} threads={args.threads}", flush=True)
if any(behaviour.get(k) == "bad_input" for k in keys):
    print("mujoco_sac.py: error: bad input", file=sys.stderr)
    sys.exit(2)
for seed in seeds:
    os.makedirs(run_dir(seed), exist_ok=True)
    with open(os.path.join(run_dir(seed), "calls.txt"), "a") as fh:
        fh.write(json.dumps(sys.argv[1:]) + "\n")
    config = {"task": args.task, "dist": args.dist, "ablation": args.ablation,
              "seed": seed, "total_steps": args.total_steps}
    if args.seeds:
        config["group"] = seeds
    with open(os.path.join(run_dir(seed), "config.json"), "w") as fh:
        json.dump(config, fh)
    with open(os.path.join(run_dir(seed), "cwd.txt"), "w") as fh:
        fh.write(os.getcwd())
if args.seeds and behaviour.get("checkpoint"):
    open(os.path.join(run_dir(seeds[0]), "checkpoint.pt"), "w").close()
# STUB_MUJOCO: warn into MUJOCO_LOG.TXT of the working directory, as MuJoCo does, before and
# after the sleep; "moved": inside the trainer's harness.envs.mujoco_log_into, "left": as a
# process killed before it moved them
mujoco = os.environ.get("STUB_MUJOCO", "")
guard = contextlib.nullcontext()
if mujoco == "moved":
    sys.path.insert(0, os.environ["STUB_REPO"])
    from harness.envs import mujoco_log_into
    guard = mujoco_log_into(run_dir(seeds[0]))
with guard:
    for when in ("starts", "ends"):
        if mujoco:
            with open("MUJOCO_LOG.TXT", "a") as fh:
                fh.write(f"WARNING: {keys[0]} {when}\n")
        if when == "starts":
            time.sleep(float(os.environ.get("STUB_SLEEP", "0")))
if any(behaviour.get(k) == "stray" for k in keys):
    open("stray.txt", "w").close()  # something else in its working directory
rc = 0
for seed, key in zip(seeds, keys):
    what = behaviour.get(key, "finish")
    if os.path.exists(os.path.join(run_dir(seed), "result.json")):
        continue
    steps = list(range(args.start_steps, args.total_steps + 1, args.epoch_steps))
    if what == "diverge":
        steps = steps[:2]
    with open(os.path.join(run_dir(seed), "progress.csv"), "w") as fh:
        fh.write("env_step,update_step,epoch,wall_time_s,test_return_mean,test_return_std,"
                 "test_length_mean,actor_loss,critic1_loss,critic2_loss,alpha,alpha_loss\n")
        for i, s in enumerate(steps):
            fh.write(f"{s},{s - args.start_steps},{i},0.1,{100.0 * i + seed},1,1000,,,,0.2,\n")
    if what == "crash":
        print("Traceback: boom", file=sys.stderr)
        sys.exit(1)
    status = "diverged" if what == "diverge" else "finished"
    rc = max(rc, 3 if what == "diverge" else 0)
    final = 100.0 * (len(steps) - 1) + seed
    with open(os.path.join(run_dir(seed), "result.json"), "w") as fh:
        json.dump({"status": status, "task": args.task, "variant": variant, "seed": seed,
                   "final_return_mean": final, "final_return_std": 1.0,
                   "final_env_step": steps[-1], "best_return_mean": final,
                   "best_env_step": steps[-1], "steps_per_s": 1000.0,
                   "last_step": steps[-1]}, fh)
sys.exit(rc)
"""


@pytest.fixture
def stub_env(tmp_path: Path) -> dict[str, str]:
    """Environment for run_all.sh: stub trainer, this interpreter, no behaviours."""
    stub = tmp_path / "stub_trainer.py"
    stub.write_text(STUB)
    env = dict(os.environ)
    env[TRAIN_CMD_ENV] = shlex.join([sys.executable, str(stub)])
    env["PYTHON"] = sys.executable
    env.pop("STUB_BEHAVIOUR", None)
    env.pop("STUB_SLEEP", None)
    return env


def run_all(
    args: list[str], env: dict[str, str], cwd: Path, timeout: float = 60
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["bash", str(REPO / "run_all.sh"), *args],
        env=env,
        cwd=cwd,
        check=False,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def commands(stdout: str) -> list[list[str]]:
    """The trainer commands printed by --dry-run."""
    return [
        shlex.split(ln) for ln in stdout.splitlines() if ln and not ln.startswith(("sweep:", "#"))
    ]


def calls(run_dir: Path) -> list[list[str]]:
    path = run_dir / "calls.txt"
    return [json.loads(ln) for ln in path.read_text().splitlines()] if path.exists() else []


# -------------------------------------------------------------------- grids


def test_grid_expansion_matches_the_paper() -> None:
    grid = expand_grid()
    assert len(grid) == 80 == len(set(grid))
    assert {r.task for r in grid} == set(paper.TASKS)
    assert {r.variant for r in grid} == set(paper.DISTS)
    assert {r.seed for r in grid} == {0, 1, 2, 3, 4}
    abl = expand_grid(ablation=True)
    assert len(abl) == 20 == len(set(abl))
    assert {r.task for r in abl} == {"Ant-v4"}
    assert {r.variant for r in abl} == set(paper.ABLATION_VARIANTS)
    narrow = expand_grid(["Hopper-v4"], ["beta_ad", "normal"], [0, 1])
    assert len(narrow) == 4
    assert len(expand_grid(ablation=True, ablations=["no_clip"], seeds=[0])) == 2
    spec = RunSpec("Ant-v4", "beta_omt", 3, ("softplus",))
    root = Path("/x")
    assert spec.run_dir(root) == root / "Ant-v4" / "beta_omt-softplus" / "seed_3"
    assert spec.log_path(root) == root / "logs" / "Ant-v4_beta_omt-softplus_seed3.log"
    assert spec.train_args()[-2:] == ["--ablation", "softplus"]
    assert RunSpec("Ant-v4", "beta_omt", 0, ("softplus", "no_clip")).variant == (
        "beta_omt-no_clip-softplus"
    )


def test_dry_run_prints_commands(tmp_path: Path, stub_env: dict[str, str]) -> None:
    stub_env.pop(TRAIN_CMD_ENV)
    proc = run_all(["--dry-run", "--logdir", "exp"], stub_env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    cmds = commands(proc.stdout)
    assert len(cmds) == 16  # one process per (task, dist), its 5 seeds grouped
    assert "80 runs" in proc.stdout and "16 processes" in proc.stdout
    assert cmds[0][:2] == [sys.executable, str(REPO / "mujoco_sac.py")]
    assert all(c[c.index("--seeds") + 1 : c.index("--seeds") + 6] == list("01234") for c in cmds)
    assert all("--seed" not in c for c in cmds)
    cells = {(c[c.index("--task") + 1], c[c.index("--dist") + 1]) for c in cmds}
    assert cells == {(t, d) for t in paper.TASKS for d in paper.DISTS}
    assert all(c[c.index("--logdir") + 1] == str(tmp_path / "exp") for c in cmds)
    cores = os.cpu_count() or 1
    assert all(c[c.index("--threads") + 1] == str(max(1, cores // cores)) for c in cmds)
    assert not (tmp_path / "exp").exists()  # a dry run writes nothing

    proc = run_all(["--dry-run", "--group-size", "1"], stub_env, tmp_path)
    cmds = commands(proc.stdout)
    assert len(cmds) == 80 and all("--seeds" not in c for c in cmds)
    assert sorted(int(c[c.index("--seed") + 1]) for c in cmds) == sorted(list(range(5)) * 16)

    proc = run_all(["--dry-run", "--ablation"], stub_env, tmp_path)
    cmds = commands(proc.stdout)
    assert len(cmds) == 4
    assert sum("--ablation" in c for c in cmds) == 3
    assert {c[c.index("--ablation") + 1] for c in cmds if "--ablation" in c} == set(paper.ABLATIONS)

    proc = run_all(["--dry-run", "--seeds", "0", "1", "2", "--group-size", "2"], stub_env, tmp_path)
    cmds = commands(proc.stdout)
    assert len(cmds) == 32
    assert sum("--seeds" in c for c in cmds) == 16
    assert all(
        c[c.index("--seeds") + 1 : c.index("--seeds") + 3] == ["0", "1"]
        for c in cmds
        if "--seeds" in c
    )
    assert all(c[c.index("--seed") + 1] == "2" for c in cmds if "--seed" in c)

    proc = run_all(
        [
            "--dry-run",
            "--tasks",
            "Hopper-v4",
            "--seeds",
            "0",
            "1",
            "--jobs",
            "1",
            "--",
            "--total-steps",
            "20000",
        ],
        stub_env,
        tmp_path,
    )
    cmds = commands(proc.stdout)
    assert len(cmds) == 4
    assert all(c[-2:] == ["--total-steps", "20000"] for c in cmds)
    assert all(c[c.index("--threads") + 1] == str(cores) for c in cmds)

    proc = run_all(["--dry-run", "--seeds", "0", "--", "--threads", "3"], stub_env, tmp_path)
    cmds = commands(proc.stdout)
    assert all(c.count("--threads") == 1 and c[-1] == "3" for c in cmds)


def test_reserved_or_bad_arguments_exit_2(tmp_path: Path, stub_env: dict[str, str]) -> None:
    proc = run_all(["--dry-run", "--", "--seed", "3"], stub_env, tmp_path)
    assert proc.returncode == 2 and "--seed" in proc.stderr
    proc = run_all(["--dry-run", "--dists", "gamma"], stub_env, tmp_path)
    assert proc.returncode == 2
    proc = run_all(["--dry-run", "--jobs", "0"], stub_env, tmp_path)
    assert proc.returncode == 2
    proc = run_all(["--dry-run", "--", "--seeds", "3"], stub_env, tmp_path)
    assert proc.returncode == 2 and "--seeds" in proc.stderr
    for bad in (["--group-size", "-1"], ["--seeds", "1", "1"]):
        proc = run_all(["--dry-run", *bad], stub_env, tmp_path)
        assert proc.returncode == 2 and proc.stderr.count("\n") <= 3, proc.stderr


# ------------------------------------------------------------- local runs

GRID = ["--tasks", "Hopper-v4", "--dists", "beta_ad", "beta_omt", "--seeds", "0", "1"]


def test_runs_logs_skip_and_resume(tmp_path: Path, stub_env: dict[str, str]) -> None:
    exp = tmp_path / "exp"
    done = exp / "Hopper-v4" / "beta_ad" / "seed_0"
    done.mkdir(parents=True)
    (done / "result.json").write_text(
        json.dumps({"status": "finished", "final_return_mean": 1.5, "final_env_step": 5})
    )
    half = exp / "Hopper-v4" / "beta_omt" / "seed_1"
    half.mkdir(parents=True)
    (half / "config.json").write_text("{}")

    proc = run_all(
        [*GRID, "--logdir", str(exp), "--jobs", "2", "--", "--total-steps", "20000"],
        stub_env,
        tmp_path,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = proc.stdout
    assert "4 runs" in out and "1 already ended (skipped), 1 to resume, 2 new" in out
    assert calls(done) == []  # finished: skipped
    assert [c.count("--resume") for c in calls(half)] == [1]
    for variant, seed in [("beta_ad", 1), ("beta_omt", 0)]:
        run_dir = exp / "Hopper-v4" / variant / f"seed_{seed}"
        (c,) = calls(run_dir)
        assert "--resume" not in c and c[-2:] == ["--total-steps", "20000"]
        assert (run_dir / "result.json").exists()
    # one log per launched run, holding that run's console output
    logs = sorted(p.name for p in (exp / "logs").glob("*.log"))
    assert logs == [
        "Hopper-v4_beta_ad_seed1.log",
        "Hopper-v4_beta_omt_seed0.log",
        "Hopper-v4_beta_omt_seed1.log",
    ]
    text = (exp / "logs" / "Hopper-v4_beta_omt_seed1.log").read_text()
    assert "stub trainer Hopper-v4/beta_omt/1 resume=True" in text
    # live status lines (one per launched run) and the summary table
    status_lines = [ln for ln in out.splitlines() if ln.startswith("[")]
    assert len(status_lines) == 3
    assert any("Hopper-v4 beta_ad seed 1: finished  final 201.0 @ 20000" in s for s in status_lines)
    assert "task" in out and "variant" in out and "skip" in out
    assert "4 runs: 4 finished (1 skipped as already ended)" in out
    summary = json.loads((exp / "logs" / "sweep_summary.json").read_text())
    assert len(summary) == 4 and {r["status"] for r in summary} == {"finished"}

    # idempotent: a second sweep with the same settings runs nothing
    again = run_all(
        [*GRID, "--logdir", str(exp), "--", "--total-steps", "20000"], stub_env, tmp_path
    )
    assert again.returncode == 0
    assert "4 already ended (skipped), 0 to resume, 0 new" in again.stdout
    assert [len(calls(exp / "Hopper-v4" / "beta_omt" / f"seed_{s}")) for s in (0, 1)] == [1, 1]


def test_failure_exits_nonzero_after_the_others_and_diverged_is_recorded(
    tmp_path: Path, stub_env: dict[str, str]
) -> None:
    exp = tmp_path / "exp"
    stub_env["STUB_BEHAVIOUR"] = json.dumps(
        {
            "Hopper-v4/beta_ad/0": "crash",  # first run of the grid
            "Hopper-v4/beta_omt/0": "diverge",
            "Hopper-v4/beta_ad/1": "bad_input",
        }
    )
    proc = run_all(
        [*GRID, "--logdir", str(exp), "--jobs", "1", "--group-size", "1"], stub_env, tmp_path
    )
    assert proc.returncode == 1, proc.stdout + proc.stderr
    # the remaining run was still run to completion after the failures
    assert (exp / "Hopper-v4" / "beta_omt" / "seed_1" / "result.json").exists()
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("[")]
    assert len(lines) == 4
    assert "beta_ad seed 0: failed" in lines[0] and "crashed (exit 1)" in lines[0]
    assert "Hopper-v4_beta_ad_seed0.log" in lines[0]
    assert "beta_omt seed 0: diverged" in proc.stdout
    assert "beta_ad seed 1: failed" in proc.stdout and "bad input (exit 2)" in proc.stdout
    assert "4 runs: 1 diverged, 2 failed, 1 finished" in proc.stdout
    assert "2 run(s) failed" in proc.stderr
    log = (exp / "logs" / "Hopper-v4_beta_ad_seed0.log").read_text()
    assert "Traceback: boom" in log
    summary = {
        (r["variant"], r["seed"]): r
        for r in json.loads((exp / "logs" / "sweep_summary.json").read_text())
    }
    assert summary[("beta_omt", 0)]["status"] == "diverged"
    assert summary[("beta_omt", 0)]["returncode"] == 3
    assert summary[("beta_ad", 0)]["status"] == "failed"

    # rerun: the crashed run (config.json, no result.json) resumes, the bad-input
    # one (nothing written) starts afresh; diverged and finished runs are skipped
    stub_env["STUB_BEHAVIOUR"] = "{}"
    proc = run_all(
        [*GRID, "--logdir", str(exp), "--jobs", "2", "--group-size", "1"], stub_env, tmp_path
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "2 already ended (skipped), 1 to resume, 1 new" in proc.stdout
    assert calls(exp / "Hopper-v4" / "beta_ad" / "seed_0")[-1][-1] == "--resume"
    assert "4 runs: 1 diverged, 3 finished" in proc.stdout


def test_grouped_sweep_one_process_per_cell(tmp_path: Path, stub_env: dict[str, str]) -> None:
    exp = tmp_path / "exp"
    stub_env["STUB_BEHAVIOUR"] = json.dumps({"Hopper-v4/beta_omt/1": "diverge"})
    grid = ["--tasks", "Hopper-v4", "--dists", "beta_ad", "beta_omt", "--seeds", "0", "1", "2"]
    proc = run_all([*grid, "--logdir", str(exp), "--jobs", "2"], stub_env, tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr  # a diverged member is no failure
    assert "6 runs" in proc.stdout and "2 processes" in proc.stdout
    for variant in ("beta_ad", "beta_omt"):
        group = [calls(exp / "Hopper-v4" / variant / f"seed_{s}") for s in (0, 1, 2)]
        assert group[0] == group[1] == group[2] and len(group[0]) == 1
        cmd = group[0][0]
        assert cmd[cmd.index("--seeds") + 1 : cmd.index("--seeds") + 4] == ["0", "1", "2"]
    logs = sorted(p.name for p in (exp / "logs").glob("*.log"))
    assert logs == ["Hopper-v4_beta_ad_seeds0-1-2.log", "Hopper-v4_beta_omt_seeds0-1-2.log"]
    assert len([ln for ln in proc.stdout.splitlines() if ln.startswith("[")]) == 6
    assert "beta_omt seed 1: diverged" in proc.stdout
    assert "6 runs: 1 diverged, 5 finished" in proc.stdout
    summary = {
        (r["variant"], r["seed"]): r
        for r in json.loads((exp / "logs" / "sweep_summary.json").read_text())
    }
    assert summary[("beta_omt", 1)]["returncode"] == 3 and summary[("beta_omt", 1)]["group"] == [
        0,
        1,
        2,
    ]
    assert summary[("beta_omt", 0)]["status"] == "finished"


def test_grouped_crash_resumes_the_recorded_group(tmp_path: Path, stub_env: dict[str, str]) -> None:
    exp = tmp_path / "exp"
    cell = exp / "Hopper-v4" / "beta_omt"
    grid = ["--tasks", "Hopper-v4", "--dists", "beta_omt", "--logdir", str(exp)]
    stub_env["STUB_BEHAVIOUR"] = json.dumps({"Hopper-v4/beta_omt/1": "crash", "checkpoint": True})
    proc = run_all([*grid, "--seeds", "0", "1", "2"], stub_env, tmp_path)
    assert proc.returncode == 1
    assert "beta_omt seed 0: finished" in proc.stdout
    assert "beta_omt seed 1: failed" in proc.stdout and "crashed (exit 1)" in proc.stdout
    assert (
        "beta_omt seed 2: failed" in proc.stdout and "3 runs: 2 failed, 1 finished" in proc.stdout
    )

    # a narrower sweep still resumes the whole recorded group from its checkpoint
    stub_env["STUB_BEHAVIOUR"] = "{}"
    proc = run_all([*grid, "--seeds", "2", "--dry-run"], stub_env, tmp_path)
    (cmd,) = commands(proc.stdout)
    assert cmd[cmd.index("--seeds") + 1 : cmd.index("--seeds") + 4] == ["0", "1", "2"]
    assert cmd.count("--resume") == 1
    assert "2 runs" in proc.stdout and "2 to resume" in proc.stdout

    # without the group checkpoint only the unfinished members restart, as a group
    (cell / "seed_0" / "checkpoint.pt").unlink()
    proc = run_all([*grid, "--seeds", "0", "1", "2", "3"], stub_env, tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 already ended (skipped), 2 to resume, 1 new" in proc.stdout
    resumed = calls(cell / "seed_1")[-1]
    assert resumed == calls(cell / "seed_2")[-1] and resumed[-1] == "--resume"
    assert resumed[resumed.index("--seeds") + 1 : resumed.index("--seeds") + 3] == ["1", "2"]
    (fresh,) = calls(cell / "seed_3")
    assert fresh[fresh.index("--seed") + 1] == "3" and "--resume" not in fresh
    assert "4 runs: 4 finished (1 skipped as already ended)" in proc.stdout


def test_grouped_bad_input_fails_every_member(tmp_path: Path, stub_env: dict[str, str]) -> None:
    exp = tmp_path / "exp"
    stub_env["STUB_BEHAVIOUR"] = json.dumps({"Hopper-v4/normal/1": "bad_input"})
    grid = ["--tasks", "Hopper-v4", "--dists", "normal", "--seeds", "0", "1", "--logdir", str(exp)]
    proc = run_all(grid, stub_env, tmp_path)
    assert proc.returncode == 1
    assert proc.stdout.count("bad input (exit 2)") == 2 and "2 run(s) failed" in proc.stderr
    assert "Hopper-v4_normal_seeds0-1.log" in proc.stderr


def test_bf16_runs_have_their_own_variant(tmp_path: Path, stub_env: dict[str, str]) -> None:
    """``-- --precision bf16`` (the hardware probe faked fast): runs live in ``{dist}-bf16``
    (as mujoco_sac.py names them); ``auto`` is decided once by the sweep and passed on as
    what it chose; where bf16 would be slower the sweep exits 2 with one line."""
    exp = tmp_path / "exp"
    done = exp / "Hopper-v4" / "beta_omt-bf16" / "seed_0"
    done.mkdir(parents=True)
    (done / "result.json").write_text(json.dumps({"status": "finished"}))
    grid = ["--tasks", "Hopper-v4", "--dists", "beta_omt", "--seeds", "0", "1", "--dry-run"]
    grid += ["--logdir", str(exp), "--group-size", "1"]
    for precision in ("bf16", "auto"):
        env = {**stub_env, "SACBETA_FAKE_BF16": "native"}
        proc = run_all([*grid, "--", "--precision", precision], env, tmp_path)
        assert "# skip Hopper-v4/beta_omt-bf16/seed_0: finished" in proc.stdout
        (cmd,) = commands(proc.stdout)
        assert cmd[cmd.index("--seed") + 1] == "1"
        assert cmd[cmd.index("--precision") + 1] == "bf16" and cmd.count("--precision") == 1
    slow = {**stub_env, "SACBETA_FAKE_BF16": "slow"}
    proc = run_all([*grid, "--", "--precision", "bf16"], slow, tmp_path)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "would be slower" in proc.stderr
    proc = run_all([*grid, "--", "--precision", "auto"], slow, tmp_path)
    cmds = commands(proc.stdout)
    assert len(cmds) == 2 and "beta_omt-bf16" not in proc.stdout
    assert all(cmd[cmd.index("--precision") + 1] == "fp32" for cmd in cmds)


def test_only_diverged_is_not_a_failure(tmp_path: Path, stub_env: dict[str, str]) -> None:
    stub_env["STUB_BEHAVIOUR"] = json.dumps({"Ant-v4/beta_omt-no_clip/0": "diverge"})
    proc = run_all(
        ["--ablation", "--seeds", "0", "--logdir", str(tmp_path / "e")],
        stub_env,
        tmp_path,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    result = json.loads(
        (tmp_path / "e" / "Ant-v4" / "beta_omt-no_clip" / "seed_0" / "result.json").read_text()
    )
    assert result["status"] == "diverged"
    assert "4 runs: 1 diverged, 3 finished" in proc.stdout


def test_main_in_process(
    tmp_path: Path, stub_env: dict[str, str], capsys: pytest.CaptureFixture[str]
) -> None:
    exp = tmp_path / "exp"
    rc = sweep.main(
        [
            "--tasks",
            "Walker2d-v4",
            "--dists",
            "normal",
            "--seeds",
            "4",
            "--logdir",
            str(exp),
            "--train-cmd",
            stub_env[TRAIN_CMD_ENV],
        ]
    )
    assert rc == 0
    assert (exp / "Walker2d-v4" / "normal" / "seed_4" / "result.json").exists()
    assert "1 runs: 1 finished" in capsys.readouterr().out


# -------------------------------------------------------------------- working directories


def _two_cells(exp: Path) -> list[str]:
    """Two processes at once: Hopper-v4 x beta_ad, beta_omt x seeds 0, 1."""
    grid = ["--tasks", "Hopper-v4", "--dists", "beta_ad", "beta_omt", "--seeds", "0", "1"]
    return [*grid, "--jobs", "2", "--logdir", str(exp)]


def _warnings(dist: str) -> str:
    """What the stub of the cell ``dist`` warns into MUJOCO_LOG.TXT."""
    key = f"Hopper-v4/{dist}/0"
    return f"WARNING: {key} starts\nWARNING: {key} ends\n"


def _ran_apart(exp: Path, dist: str) -> None:
    """The process of the cell ``dist`` ran in ``logs/{its log's name}/``, now removed, and
    its first run directory's ``mujoco_log.txt`` holds its own warnings only."""
    cell = exp / "Hopper-v4" / dist
    workdir = exp / "logs" / f"Hopper-v4_{dist}_seeds0-1"
    assert {(cell / f"seed_{s}" / "cwd.txt").read_text() for s in (0, 1)} == {str(workdir)}
    assert not workdir.exists()
    assert (cell / "seed_0" / "mujoco_log.txt").read_text() == _warnings(dist)
    assert not (cell / "seed_1" / "mujoco_log.txt").exists()


def test_each_process_has_its_own_working_directory(
    tmp_path: Path, stub_env: dict[str, str]
) -> None:
    """Two processes at once, each warning into MUJOCO_LOG.TXT of its working directory while
    the other does (with harness.envs.mujoco_log_into, as the trainer): each keeps its own
    warnings in its run (in one shared directory the first to end would take both, and the
    other none), and the sweep's own working directory gets no MUJOCO_LOG.TXT."""
    exp = tmp_path / "exp"
    env = {**stub_env, "STUB_MUJOCO": "moved", "STUB_REPO": str(REPO), "STUB_SLEEP": "2"}
    proc = run_all(_two_cells(exp), env, tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for dist in ("beta_ad", "beta_omt"):
        _ran_apart(exp, dist)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exp", "stub_trainer.py"]


def test_warnings_a_process_left_go_to_its_run(tmp_path: Path, stub_env: dict[str, str]) -> None:
    """What a process left in its MUJOCO_LOG.TXT (as one killed before it moved them) goes to
    its first run's mujoco_log.txt, crashed or not; a working directory with anything else in
    it is kept."""
    exp = tmp_path / "exp"
    behaviour = {"Hopper-v4/beta_omt/0": "crash", "Hopper-v4/beta_ad/0": "stray"}
    env = {**stub_env, "STUB_MUJOCO": "left", "STUB_BEHAVIOUR": json.dumps(behaviour)}
    proc = run_all(_two_cells(exp), env, tmp_path)
    assert proc.returncode == 1 and "2 run(s) failed" in proc.stderr, proc.stdout + proc.stderr
    for dist in ("beta_ad", "beta_omt"):
        log = exp / "Hopper-v4" / dist / "seed_0" / "mujoco_log.txt"
        assert log.read_text() == _warnings(dist)
    assert not (exp / "logs" / "Hopper-v4_beta_omt_seeds0-1").exists()
    kept = exp / "logs" / "Hopper-v4_beta_ad_seeds0-1"
    assert sorted(p.name for p in kept.iterdir()) == ["stray.txt"]


def test_a_relative_trainer_command_is_anchored(tmp_path: Path, stub_env: dict[str, str]) -> None:
    """A relative file of ``--train-cmd`` is the sweep's working directory's, though each
    process runs in its own."""
    exp = tmp_path / "exp"
    grid = ["--tasks", "Hopper-v4", "--dists", "normal", "--seeds", "0", "--logdir", str(exp)]
    grid += ["--train-cmd", f"{shlex.quote(sys.executable)} stub_trainer.py"]
    proc = run_all([*grid, "--dry-run"], stub_env, tmp_path)
    (cmd,) = commands(proc.stdout)
    assert cmd[:2] == [sys.executable, str((tmp_path / "stub_trainer.py").resolve())]
    proc = run_all(grid, stub_env, tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (exp / "Hopper-v4" / "normal" / "seed_0" / "result.json").exists()


# -------------------------------------------------------------------- ray


def test_ray_local_two_runs(tmp_path: Path, stub_env: dict[str, str]) -> None:
    pytest.importorskip("ray")
    exp = tmp_path / "exp"
    stub_env["RAY_AUTH_MODE"] = stub_env.get("RAY_AUTH_MODE", "disabled")
    stub_env["STUB_BEHAVIOUR"] = json.dumps({"Hopper-v4/beta_omt/0": "diverge"})
    stub_env.update(STUB_MUJOCO="moved", STUB_REPO=str(REPO))
    proc = run_all(
        [
            "--ray",
            "--tasks",
            "Hopper-v4",
            "--dists",
            "beta_ad",
            "beta_omt",
            "--seeds",
            "0",
            "1",
            "--threads",
            "1",
            "--logdir",
            str(exp),
        ],
        stub_env,
        tmp_path,
        timeout=180,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "ray (local)" in proc.stdout
    assert "2 processes" in proc.stdout  # Ray groups the seeds as the local sweep does
    ad = exp / "Hopper-v4" / "beta_ad" / "seed_0"
    assert json.loads((ad / "result.json").read_text())["status"] == "finished"
    (cmd,) = calls(ad)
    assert cmd[cmd.index("--threads") + 1] == "1" and cmd[cmd.index("--seeds") + 1 :][:2] == [
        "0",
        "1",
    ]
    omt = json.loads((exp / "Hopper-v4" / "beta_omt" / "seed_0" / "result.json").read_text())
    assert omt["status"] == "diverged"
    log = (exp / "logs" / "Hopper-v4_beta_ad_seeds0-1.log").read_text()
    assert "(ray)" in log and "stub trainer Hopper-v4/beta_ad/0 Hopper-v4/beta_ad/1" in log
    for dist in ("beta_ad", "beta_omt"):
        _ran_apart(exp, dist)  # each task in its process's own working directory
    assert "4 runs: 1 diverged, 3 finished" in proc.stdout
