"""``results/grid100k/campaign.sh``: the pinned worktree, the per-group commits of text files,
and the refusal to resume a run that another commit began, in a scratch git repository with
a stand-in ``run_all.sh`` (no training)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import ROOT

SCRIPT = ROOT / "results" / "grid100k" / "campaign.sh"

#: Writes one finished seed per variant it is given, and an ignored checkpoint beside it;
#: records each call's arguments and the commit it ran from.
FAKE_RUN_ALL = r"""#!/usr/bin/env bash
set -euo pipefail
echo "$(git rev-parse HEAD) $*" >>"$CALLS"
if [[ -n "${EDIT:-}" ]]; then  # change the running script in place, as an editor saving it
  { printf '# a longer header\n%.0s' 1 2 3 4 5 6 7 8; cat "$EDIT"; } >"$EDIT.new"
  cat "$EDIT.new" >"$EDIT" && rm "$EDIT.new"
fi
logdir= dists=() tasks=(Hopper-v4)
while [[ $# -gt 0 ]]; do
  case $1 in
    --logdir) logdir=$2; shift 2 ;;
    --dists) shift; dists=(); while [[ $# -gt 0 && $1 != --* ]]; do dists+=("$1"); shift; done ;;
    --tasks) shift; tasks=(); while [[ $# -gt 0 && $1 != --* ]]; do tasks+=("$1"); shift; done ;;
    --) break ;;
    *) shift ;;
  esac
done
for task in "${tasks[@]}"; do
  for dist in "${dists[@]}"; do
    d="$logdir/$task/$dist/seed_0"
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
    """A repository with the campaign script, a stand-in ``run_all.sh`` and PINNED at HEAD."""
    repo = tmp_path / "repo"
    here = repo / "results" / "grid100k"
    here.mkdir(parents=True)
    shutil.copy(SCRIPT, here / "campaign.sh")
    (repo / "run_all.sh").write_text(FAKE_RUN_ALL)
    (repo / ".gitignore").write_text("*.pt\n*.log\n.campaign/\nresults/*/campaign.pgid\n")
    _git(repo, "init", "-q", "-b", "main")
    _git(repo, "config", "user.email", "test@example.com")
    _git(repo, "config", "user.name", "test")
    _git(repo, "add", ".")
    _git(repo, "commit", "-q", "-m", "initial")
    (here / "PINNED").write_text(_git(repo, "rev-parse", "HEAD") + "\n")
    _git(repo, "add", "results/grid100k/PINNED")
    _git(repo, "commit", "-q", "-m", "pin")
    return repo


def _campaign(repo: Path, **env: str) -> subprocess.CompletedProcess:
    environ = {**os.environ, "PYTHON": sys.executable, "CALLS": str(repo.parent / "calls")}
    return subprocess.run(
        ["bash", str(repo / "results" / "grid100k" / "campaign.sh")],
        env={**environ, **env},
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_groups_committed_from_the_pinned_commit(repo: Path) -> None:
    pinned = (repo / "results" / "grid100k" / "PINNED").read_text().strip()
    _git(repo, "commit", "-q", "--allow-empty", "-m", "work on main after the pin")
    done = _campaign(repo, CAMPAIGN_TASKS="Hopper-v4", CAMPAIGN_DISTS="beta_omt", CAMPAIGN_JOBS="1")
    assert done.returncode == 0, done.stderr
    calls = (repo.parent / "calls").read_text().splitlines()
    assert len(calls) == 2 and all(c.startswith(pinned) for c in calls)  # the worktree's commit
    assert "--dists normal" in calls[0] and "--jobs 1" in calls[0]
    assert "--tasks Hopper-v4 --dists beta_omt" in calls[1] and "--total-steps 100000" in calls[1]
    log = _git(repo, "log", "--format=%s")
    for group in ("Hopper-v4/normal", "Hopper-v4/beta_omt"):
        assert f"results/grid100k: {group} (commit {pinned[:7]})" in log
    committed = _git(repo, "ls-files", "results/grid100k/runs").splitlines()
    assert sorted(Path(f).name for f in committed) == sorted(
        ["config.json", "progress.csv", "result.json"] * 2
    )  # text files only, no checkpoint
    assert _git(repo, "status", "--porcelain") == ""
    # started again: every run has ended, nothing new to commit, the same history
    head = _git(repo, "rev-parse", "HEAD")
    assert _campaign(repo, CAMPAIGN_TASKS="Hopper-v4", CAMPAIGN_DISTS="beta_omt").returncode == 0
    assert _git(repo, "rev-parse", "HEAD") == head


def test_refuses_a_run_another_commit_began(repo: Path) -> None:
    run = repo / "results" / "grid100k" / "runs" / "Ant-v4" / "beta_ad" / "seed_0"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"git_commit": "0" * 40}))
    done = _campaign(repo)
    assert done.returncode == 2
    log = (repo / "results" / "grid100k" / "campaign.log").read_text()
    assert f"refused: {run}/config.json began on {'0' * 40}" in log
    assert not (repo.parent / "calls").exists()  # nothing ran


def test_an_edit_while_it_runs_changes_nothing(repo: Path) -> None:
    """bash reads a script as it goes; the campaign's is read whole before it runs."""
    script = repo / "results" / "grid100k" / "campaign.sh"
    done = _campaign(repo, CAMPAIGN_TASKS="Hopper-v4", CAMPAIGN_DISTS="beta_omt", EDIT=str(script))
    assert done.returncode == 0, done.stderr
    assert len((repo.parent / "calls").read_text().splitlines()) == 2  # both phases, once each
    log = (repo / "results" / "grid100k" / "campaign.log").read_text()
    assert log.count("campaign ended") == 1 and "Hopper-v4/beta_omt" in _git(repo, "log")
    assert script.read_text().startswith("# a longer header\n" * 8)
