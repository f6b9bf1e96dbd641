"""The campaign runner (``python -m campaign``) on a manifest: the pinned worktree, the
per-group commits of text files, the refusal to resume a run that another commit began, the
refusal of a second runner, in a scratch git repository with a stand-in ``run_all.sh`` (no
training)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers import ROOT

GRID = ROOT / "results" / "grid100k" / "campaign.toml"

#: Writes one finished seed per variant it is given, and an ignored checkpoint beside it;
#: records each call's arguments and the commit it ran from; ``$HOLD`` makes it wait for that
#: file to appear first.
FAKE_RUN_ALL = r"""#!/usr/bin/env bash
set -euo pipefail
echo "$(git rev-parse HEAD) $*" >>"$CALLS"
if [[ -n "${EDIT:-}" ]] && mkdir "$EDIT.once" 2>/dev/null; then  # edit the manifest, once
  { printf '# a longer header\n%.0s' 1 2 3 4 5 6 7 8; cat "$EDIT"; } >"$EDIT.new"
  cat "$EDIT.new" >"$EDIT" && rm "$EDIT.new"
fi
while [[ -n "${HOLD:-}" && ! -e "$HOLD" ]]; do sleep 0.2; done
logdir= dists=() tasks=(Hopper-v4) abl=
while [[ $# -gt 0 ]]; do
  case $1 in
    --logdir) logdir=$2; shift 2 ;;
    --dists) shift; dists=(); while [[ $# -gt 0 && $1 != --* ]]; do dists+=("$1"); shift; done ;;
    --tasks) shift; tasks=(); while [[ $# -gt 0 && $1 != --* ]]; do tasks+=("$1"); shift; done ;;
    --ablations) abl="-$2"; shift 2 ;;
    --) break ;;
    *) shift ;;
  esac
done
for task in "${tasks[@]}"; do
  for dist in "${dists[@]}"; do
    d="$logdir/$task/$dist$abl/seed_0"
    mkdir -p "$d"
    [[ -e "$d/result.json" ]] && continue
    echo "{\"git_commit\": \"$(git rev-parse HEAD)\"}" >"$d/config.json"
    echo "env_step,wall_time_s" >"$d/progress.csv"
    echo '{"status": "finished"}' >"$d/result.json"
    echo weights >"$d/checkpoint.pt"
  done
done
"""


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(repo), *args], check=True, capture_output=True, text=True
    ).stdout.strip()


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    """A repository with a stand-in ``run_all.sh`` and the grid's manifest, pinned at HEAD
    and cut to seed 0."""
    repo = tmp_path / "repo"
    here = repo / "results" / "grid100k"
    here.mkdir(parents=True)
    (repo / "run_all.sh").write_text(FAKE_RUN_ALL)
    ignored = "*.pt\n*.log\n.campaign/\nresults/*/campaign.pgid\nresults/*/.lock\n"
    (repo / ".gitignore").write_text(ignored + "results/*/runs/**/.lock\n")
    _git(repo, "init", "-q", "-b", "main")
    _git(repo, "config", "user.email", "test@example.com")
    _git(repo, "config", "user.name", "test")
    _git(repo, "add", ".")
    _git(repo, "commit", "-q", "-m", "initial")
    text = GRID.read_text().replace("seeds = [0, 1, 2, 3, 4]", "seeds = [0]")
    text = re.sub(r'pinned = "[0-9a-f]+"', f'pinned = "{_git(repo, "rev-parse", "HEAD")}"', text)
    (here / "campaign.toml").write_text(text)
    _git(repo, "add", "results/grid100k/campaign.toml")
    _git(repo, "commit", "-q", "-m", "pin")
    return repo


def _campaign(
    repo: Path, *args: str, wait: bool = True, folder: str = "grid100k", **env: str
) -> subprocess.CompletedProcess | subprocess.Popen:
    environ = {**os.environ, "PYTHON": sys.executable, "CALLS": str(repo.parent / "calls")}
    cmd = [sys.executable, "-m", "campaign", *(args or ("run",)), str(repo / "results" / folder)]
    environ = {**environ, "CAMPAIGN_POLL_S": "0.2", **env}
    if not wait:
        return subprocess.Popen(cmd, cwd=ROOT, env=environ, text=True, stderr=subprocess.PIPE)
    return subprocess.run(cmd, cwd=ROOT, env=environ, capture_output=True, text=True, timeout=120)


def _only(repo: Path, groups: str) -> None:
    """Cut the manifest to the bounded groups of ``groups`` (TOML lines), committed."""
    path = repo / "results" / "grid100k" / "campaign.toml"
    text = path.read_text()
    head = text[: text.index("[[groups]]")]
    path.write_text(head + groups)
    _git(repo, "commit", "-qam", "cut the manifest")


def test_groups_committed_from_the_pinned_commit(repo: Path) -> None:
    manifest = (repo / "results" / "grid100k" / "campaign.toml").read_text()
    pinned = re.search(r'pinned = "([0-9a-f]+)"', manifest).group(1)
    _git(repo, "commit", "-q", "--allow-empty", "-m", "work on main after the pin")
    done = _campaign(repo)
    assert done.returncode == 0, done.stderr
    calls = (repo.parent / "calls").read_text().splitlines()
    assert len(calls) == 16 and all(c.startswith(pinned) for c in calls)  # the worktree's commit
    assert all("--jobs 1 --threads 1" in c for c in calls)
    dists = [c.split("--dists ")[1].split()[0] for c in calls]  # two at a time: nearly in order
    assert dists[:3].count("normal") >= 2 and dists[5:].count("normal") == 0
    normal = [c for c in calls if "--dists normal" in c]
    assert all("--total-steps 15000" in c and "--seeds 0 --logdir" in c for c in normal)
    assert sum("--tasks Walker2d-v4 --dists beta_omt" in c for c in calls[3:6]) == 1
    assert all("--total-steps 100000" in c for c in calls if c not in normal)
    log = _git(repo, "log", "--format=%s")
    for group in ("Hopper-v4/normal", "Hopper-v4/beta_omt", "Ant-v4/tanh_normal"):
        assert f"results/grid100k: {group} (commit {pinned[:7]})" in log
    committed = _git(repo, "ls-files", "results/grid100k/runs").splitlines()
    assert sorted(Path(f).name for f in committed) == sorted(
        ["config.json", "progress.csv", "result.json"] * 16
    )  # text files only, no checkpoint
    assert _git(repo, "status", "--porcelain") == ""
    # started again: every run has ended, nothing new to run or commit, the same history
    head = _git(repo, "rev-parse", "HEAD")
    assert _campaign(repo).returncode == 0
    assert _git(repo, "rev-parse", "HEAD") == head
    assert len((repo.parent / "calls").read_text().splitlines()) == 16


def test_refuses_a_run_another_commit_began(repo: Path) -> None:
    run = repo / "results" / "grid100k" / "runs" / "Ant-v4" / "beta_ad" / "seed_0"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"git_commit": "0" * 40}))
    done = _campaign(repo)
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1
    log = (repo / "results" / "grid100k" / "campaign.log").read_text()
    assert f"refused: {run}/config.json began on {'0' * 40}" in log
    assert not (repo.parent / "calls").exists()  # nothing ran


def test_a_second_runner_is_refused(repo: Path) -> None:
    _only(repo, '[[groups]]\ntasks = ["Hopper-v4"]\ndists = ["beta_omt"]\n')
    hold = repo.parent / "go"
    first = _campaign(repo, wait=False, HOLD=str(hold))
    try:
        for _ in range(100):  # the first has started its group
            if (repo.parent / "calls").exists():
                break
            time.sleep(0.1)
        second = _campaign(repo)
        assert second.returncode == 2, second.stderr
        assert "already running" in second.stderr and "pid" in second.stderr
        assert len(second.stderr.strip().splitlines()) == 1
    finally:
        hold.write_text("")
        first.wait(timeout=60)
    assert first.returncode == 0
    assert len((repo.parent / "calls").read_text().splitlines()) == 1


def test_ablation_groups_and_order(repo: Path) -> None:
    """An ablation table expands to one group each, without the baseline, after the groups
    before it; jobs = 2 starts the next group on the slot the first frees."""
    _only(
        repo,
        '[[groups]]\ntasks = ["Ant-v4"]\ndists = ["beta_omt", "tanh_normal"]\n'
        '[[groups]]\ntasks = ["Ant-v4"]\ndists = ["beta_omt"]\n'
        'ablations = ["no_clip", "softplus"]\nflags = ["--total-steps", "100000"]\n',
    )
    done = _campaign(repo)
    assert done.returncode == 0, done.stderr
    calls = (repo.parent / "calls").read_text().splitlines()
    assert len(calls) == 4
    assert not any("--ablation" in c for c in calls[:2])  # the groups before it start first
    assert sum("--ablation --no-baseline --ablations no_clip" in c for c in calls[2:]) == 1
    log = _git(repo, "log", "--format=%s")
    assert "results/grid100k: Ant-v4/beta_omt-softplus" in log


def test_an_edit_while_it_runs_changes_nothing(repo: Path) -> None:
    """The manifest is read once, when the runner starts."""
    path = repo / "results" / "grid100k" / "campaign.toml"
    done = _campaign(repo, EDIT=str(path))
    assert done.returncode == 0, done.stderr
    assert len((repo.parent / "calls").read_text().splitlines()) == 16  # each group once
    log = (repo / "results" / "grid100k" / "campaign.log").read_text()
    assert log.count("campaign ended") == 1 and "Hopper-v4/beta_omt" in _git(repo, "log")
    assert path.read_text().startswith("# a longer header\n" * 8)


def test_bad_manifest_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "campaign.toml").write_text("pinned = 3\n")
    proc = subprocess.run(
        [sys.executable, "-m", "campaign", "run", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "pinned must name a commit" in proc.stderr
