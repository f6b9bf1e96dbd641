"""The generic campaign runner: trains a manifest's groups from its pinned commit and commits
what they produce.

    setsid nohup python -m campaign run results/ant1m >/dev/null 2>&1 &   # start, or again

* **Pinned.** Every group trains from a detached git worktree of the manifest's ``pinned``
  commit at ``.campaign/<name>`` (ignored), through that commit's ``run_all.sh``: work on main
  never touches a run in flight. A run that another commit began is refused (exit 2): finish
  it on its commit or delete its directory.
* **Idempotent.** The sweep skips finished runs and resumes unfinished ones (from
  ``checkpoint.pt``, or from the committed snapshot on a machine without it), so the runner
  may be stopped at any moment and started again.
* **One at a time.** The runner holds the campaign folder's lock (:mod:`harness.runlock`); a
  second one is refused with one line, so "start it first thing in every session" is always
  safe. Before starting anything it refuses runs that another process holds.
* **Commits.** Each group whose runs have all ended gets its text files (``config.json``,
  ``progress.csv``, ``result.json``) committed at once, its snapshot removed; groups in flight
  get theirs and a fresh snapshot (:meth:`Campaign.save`, ``python -m campaign save``) within
  the manifest's snapshot budget.
* **Its log** is ``results/<name>/campaign.log`` (ignored); the sweep's per-process logs are
  under ``runs/logs/`` (ignored).
* **Read whole.** The manifest and the runner's code are read once, when it starts.
* **Paused** for a speed measurement with ``python -m campaign pause`` / ``resume`` (SIGSTOP /
  SIGCONT to its process group, recorded in ``campaign.pgid``).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterable
from pathlib import Path

from campaign import gitops
from campaign.manifest import Group, Manifest
from harness import preflight, runlock
from harness.checkpoint import SNAPSHOT
from harness.io import CHECKPOINT

TEXT_FILES = ("config.json", "progress.csv", "result.json")
POLL_ENV = "CAMPAIGN_POLL_S"
PACE_MARGIN = 0.1
"""Share of the snapshot budget allowed ahead of a group's progress (see ``_allowance``)."""


class Refused(RuntimeError):
    """The campaign cannot start; one line for the user."""


class Campaign:
    """A manifest bound to its repository, worktree, log and lock."""

    def __init__(self, manifest: Manifest, python: str | None = None) -> None:
        self.m = manifest
        self.repo = gitops.toplevel(manifest.folder)
        self.commit = gitops.resolve(self.repo, manifest.pinned)
        self.code = self.repo / ".campaign" / manifest.name
        self.log_path = manifest.folder / "campaign.log"
        self.python = python or os.environ.get("PYTHON") or sys.executable
        self.poll_s = float(os.environ.get(POLL_ENV, "60"))
        self.echo = False  # say() also prints (the interactive commands)

    # -- what is on disk ---------------------------------------------------------------
    def ended(self, group: Group) -> bool:
        return all((d / "result.json").exists() for d in self.m.run_dirs(group))

    def started(self, group: Group) -> bool:
        return any((d / "config.json").exists() for d in self.m.run_dirs(group))

    def snapshot_path(self, group: Group) -> Path:
        return self.m.run_dirs(group)[0] / SNAPSHOT

    def in_flight(self) -> list[Group]:
        return [g for g in self.m.groups if self.started(g) and not self.ended(g)]

    def other_commits(self) -> list[str]:
        """Unfinished runs that another commit began."""
        out = []
        for group in self.m.groups:
            for d in self.m.run_dirs(group):
                cfg = d / "config.json"
                if not cfg.exists() or (d / "result.json").exists():
                    continue
                began = json.loads(cfg.read_text()).get("git_commit")
                if began != self.commit:
                    out.append(f"{cfg} began on {began}, the manifest pins {self.commit}")
        return out

    # -- log ------------------------------------------------------------------------------
    def say(self, message: str) -> None:
        stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        with open(self.log_path, "a") as fh:
            fh.write(f"[{stamp}] {message}\n")
        if self.echo:
            print(message, flush=True)

    # -- commits --------------------------------------------------------------------------
    def _files(self, group: Group, names: Iterable[str]) -> list[Path]:
        return [d / n for d in self.m.run_dirs(group) for n in names]

    def commit_ended(self) -> None:
        """Commit the text files of every group whose runs have all ended, and its snapshot's
        removal; nothing else."""
        for group in self.m.groups:
            if not self.ended(group):
                continue
            snap = self.snapshot_path(group)
            if snap.exists():
                snap.unlink()  # an ended group needs no snapshot
            paths = [*self._files(group, TEXT_FILES), snap]
            self._commit(paths, f"results/{self.m.name}: {group.name} (commit {self.commit[:7]})")

    def _commit(self, paths: list[Path], message: str) -> None:
        try:
            if gitops.commit_paths(self.repo, paths, message):
                self.say(f"committed: {message}")
        except gitops.GitError as exc:
            self.say(f"commit failed ({exc}); retried at the next poll: {message}")

    def save(self, min_age_h: float = 0.0) -> None:
        """For each group in flight: a fresh snapshot (groups with ``snapshot = true``, whose
        last committed one is at least ``min_age_h`` old, within the budget), then its
        in-flight text files and the snapshot, committed."""
        for group in self.in_flight():
            paths = self._files(group, ("config.json", "progress.csv"))
            if group.snapshot and self._snapshot_due(group, min_age_h) and self._snapshot(group):
                paths.append(self.snapshot_path(group))
            step = _last_step(self.m.run_dirs(group)[0])
            self._commit(paths, f"results/{self.m.name}: {group.name} in flight at {step}")

    def _snapshot_due(self, group: Group, min_age_h: float) -> bool:
        rel = self.snapshot_path(group).relative_to(self.repo)
        when = gitops.git(self.repo, "log", "-1", "--format=%ct", "--", str(rel))
        return not when or time.time() - int(when) >= min_age_h * 3600

    def _snapshot(self, group: Group) -> bool:
        """Write the group's snapshot from its checkpoint with the pinned code; whether it
        fits the budget (else the committed one is put back)."""
        first = self.m.run_dirs(group)[0]
        ckpt, snap = first / CHECKPOINT, self.snapshot_path(group)
        if not ckpt.exists():
            return False
        cmd = [self.python, "-m", "harness.snapshot", str(ckpt), str(snap)]
        cmd += ["--precision", self.m.snapshot_precision]
        proc = subprocess.run(cmd, cwd=self.code, capture_output=True, text=True)
        if proc.returncode != 0:
            self.say(f"snapshot of {group.name} failed: {(proc.stdout + proc.stderr).strip()}")
            return False
        spent = gitops.history_bytes(self.repo, str(self.m.runs.relative_to(self.repo) / "*"))
        size = snap.stat().st_size
        allowed = self._allowance(group)
        if spent + size > allowed:
            self.say(
                f"snapshot of {group.name} not committed: {size / 1e6:.1f} MB would take the "
                f"snapshots to {(spent + size) / 1e6:.1f} MB, past the {allowed / 1e6:.1f} MB "
                f"their {self.m.snapshot_budget_mb:g} MB budget allows at this step"
            )
            rel = str(snap.relative_to(self.repo))
            if gitops.git(self.repo, "ls-files", "--", rel):
                gitops.git(self.repo, "checkout", "--", rel)
            else:
                snap.unlink()
            return False
        self.say(f"snapshot of {group.name}: {proc.stdout.strip()} ({spent / 1e6:.1f} MB before)")
        return True

    def _allowance(self, group: Group) -> float:
        """Bytes the snapshots may have cost by now: the budget paced by the group's progress
        (its share of ``--total-steps`` plus :data:`PACE_MARGIN`), so that it lasts to the
        end of the horizon rather than running out halfway."""
        first = self.m.run_dirs(group)[0]
        config = json.loads((first / "config.json").read_text())
        step = int(_last_step(first).split()[-1])
        share = step / max(1, int(config.get("total_steps", 1)))
        return self.m.snapshot_budget_mb * 1e6 * min(1.0, share + PACE_MARGIN)

    # -- running --------------------------------------------------------------------------
    def check(self) -> None:
        """The refusals before anything starts (:class:`Refused`)."""
        others = self.other_commits()
        if others:
            raise Refused(f"refused: {others[0]}; finish it on that commit or delete its run")
        dirs = [d for g in self.m.groups for d in self.m.run_dirs(g)]
        held = preflight.held(dirs)
        if held:
            raise Refused(f"refused: {held[0]}")

    def run(self) -> int:
        """Train every group (``jobs`` at a time, in order), committing as they end."""
        try:
            lock = runlock.acquire([str(self.m.folder)])
        except runlock.RunLocked as exc:
            raise Refused(f"campaign {self.m.name} is already running: {exc}") from None
        try:
            self._write_pgid()
            try:
                self.check()
            except Refused as exc:
                self.say(str(exc))
                raise
            gitops.worktree(self.repo, self.code, self.commit)
            self.say(f"campaign {self.m.name} at {self.commit} ({len(self.m.groups)} groups)")
            return self._schedule()
        finally:
            runlock.release(lock)

    def _write_pgid(self) -> None:
        try:
            os.setpgrp()
        except OSError:
            pass  # already a session leader (setsid): its own group
        (self.m.folder / "campaign.pgid").write_text(f"{os.getpgrp()}\n")

    def _schedule(self) -> int:
        pending = [g for g in self.m.groups if not self.ended(g)]
        running: dict[Group, subprocess.Popen] = {}
        every_h = self.m.snapshot_every_h
        next_save = time.time() + every_h * 3600
        while pending or running:
            while pending and len(running) < self.m.jobs:
                group = pending.pop(0)
                running[group] = self._start(group)
            time.sleep(self.poll_s)
            for group, proc in list(running.items()):
                if proc.poll() is not None:
                    del running[group]
                    self.say(f"{group.name}: sweep exit {proc.returncode}")
            self.commit_ended()
            if every_h > 0 and time.time() >= next_save:
                self.save(min_age_h=every_h / 2)
                next_save = time.time() + every_h * 3600
        self.commit_ended()
        self.say("campaign ended")
        return 0

    def _start(self, group: Group) -> subprocess.Popen:
        args = group.sweep_args(self.m.runs, self.m.threads)
        self.say(f"{group.name}: bash run_all.sh {' '.join(args)}")
        env = {**os.environ, "PYTHON": self.python}
        log = open(self.log_path, "a")  # noqa: SIM115 - the child keeps it open
        return subprocess.Popen(
            ["bash", "run_all.sh", *args], cwd=self.code, env=env, stdout=log, stderr=log
        )


def _last_step(run_dir: Path) -> str:
    try:
        rows = (run_dir / "progress.csv").read_text().strip().splitlines()
    except OSError:
        return "env step 0"
    return f"env step {rows[-1].split(',')[0]}" if len(rows) > 1 else "env step 0"


def signal_group(manifest: Manifest, sig: signal.Signals) -> str:
    """SIGSTOP / SIGCONT to the running campaign's process group; what was done."""
    path = manifest.folder / "campaign.pgid"
    if not path.exists():
        raise Refused(f"campaign {manifest.name} has no campaign.pgid: it never ran here")
    pgid = int(path.read_text().strip())
    try:
        os.killpg(pgid, sig)
    except ProcessLookupError:
        raise Refused(f"campaign {manifest.name} is not running (process group {pgid})") from None
    return f"campaign {manifest.name}: {sig.name} sent to process group {pgid}"
