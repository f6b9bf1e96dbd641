"""The git a campaign needs: its pinned worktree, commits of chosen paths only, and what its
snapshots have cost the repository."""

from __future__ import annotations

import subprocess
from collections.abc import Sequence
from pathlib import Path


class GitError(RuntimeError):
    """A git command failed; its stderr's last line."""


def git(repo: Path, *args: str) -> str:
    proc = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True)
    if proc.returncode != 0:
        lines = proc.stderr.strip().splitlines() or [f"git {args[0]} exited {proc.returncode}"]
        raise GitError(lines[-1])
    return proc.stdout.strip()


def toplevel(path: Path) -> Path:
    return Path(git(path, "rev-parse", "--show-toplevel"))


def resolve(repo: Path, rev: str) -> str:
    return git(repo, "rev-parse", "--verify", f"{rev}^{{commit}}")


def worktree(repo: Path, code: Path, commit: str) -> None:
    """``code`` is a detached worktree of ``commit`` (made once, moved when the pin moves)."""
    if not (code / ".git").exists():
        git(repo, "worktree", "prune")
        code.parent.mkdir(parents=True, exist_ok=True)
        git(repo, "worktree", "add", "--detach", str(code), commit)
    elif git(code, "rev-parse", "HEAD") != commit:
        git(code, "checkout", "--detach", "-q", commit)


def commit_paths(repo: Path, paths: Sequence[Path], message: str) -> bool:
    """Commit the current state of ``paths`` (new, changed or deleted) and nothing else;
    whether there was anything to commit."""
    rel = [str(p.relative_to(repo)) for p in paths]
    tracked = set(git(repo, "ls-files", "--", *rel).splitlines()) if rel else set()
    present = [r for r in rel if (repo / r).exists() or r in tracked]
    if not present or not git(repo, "status", "--porcelain", "--", *present):
        return False
    git(repo, "add", "-A", "--", *present)
    git(repo, "commit", "-q", "--only", "-m", message, "--", *present)
    return True


def history_bytes(repo: Path, pattern: str) -> int:
    """Bytes of every blob ever committed at paths matching ``pattern`` (a pathspec glob)."""
    out = git(repo, "log", "--all", "--format=", "--raw", "--no-abbrev", "--", pattern)
    blobs = {line.split()[3] for line in out.splitlines() if line.startswith(":")}
    blobs.discard("0" * 40)
    if not blobs:
        return 0
    proc = subprocess.run(
        ["git", "-C", str(repo), "cat-file", "--batch-check=%(objectsize)"],
        input="\n".join(sorted(blobs)) + "\n",
        capture_output=True,
        text=True,
        check=True,
    )
    return sum(int(n) for n in proc.stdout.split() if n.isdigit())
