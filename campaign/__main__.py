"""``python -m campaign {run,save,pause,resume,status} FOLDER``: a campaign's commands.

    setsid nohup python -m campaign run results/ant1m >/dev/null 2>&1 &   # start or resume
    python -m campaign status results/ant1m   # each group: state, env step, return, ETA
    python -m campaign save results/ant1m     # before a session ends: snapshots + text files
    python -m campaign pause results/ant1m    # before a speed measurement (SIGSTOP)
    python -m campaign resume results/ant1m   # after it (SIGCONT)

``status`` also takes any run root (a ``--logdir``, or a copy of committed runs).

Exit codes: 0 done, 2 refused or bad input (one line on stderr).
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Sequence

from harness.cli import OneLineParser
from harness.exits import EXIT_OK, EXIT_USAGE


def main(argv: Sequence[str] | None = None) -> int:
    from campaign.gitops import GitError
    from campaign.manifest import ManifestError, load
    from campaign.runner import Campaign, Refused, signal_group

    p = OneLineParser(prog="python -m campaign", description=__doc__.splitlines()[0])
    p.add_argument("command", choices=("run", "save", "pause", "resume", "status"))
    p.add_argument("folder", help="the campaign's results folder (or its campaign.toml)")
    p.add_argument(
        "--min-age-h",
        type=float,
        default=1.0,
        help="save: take a group's snapshot only if its committed one is at least this old",
    )
    ns = p.parse_args(argv)
    try:
        if ns.command == "status":
            return _status(ns.folder)
        manifest = load(ns.folder)
        if ns.command in ("pause", "resume"):
            sig = signal.SIGSTOP if ns.command == "pause" else signal.SIGCONT
            print(signal_group(manifest, sig))
            return EXIT_OK
        camp = Campaign(manifest)
        if ns.command == "save":
            camp.echo = True
            camp.save(min_age_h=ns.min_age_h)
            return EXIT_OK
        return camp.run()
    except (ManifestError, Refused, GitError) as exc:
        print(f"python -m campaign: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


def _status(folder: str) -> int:
    """Print the status table of a campaign folder or any run root."""
    from pathlib import Path

    from campaign import gitops
    from campaign.manifest import MANIFEST, load
    from campaign.status import committed as committed_state
    from campaign.status import group_status, groups_under, table

    root = Path(folder)
    if not root.is_dir():
        print(f"python -m campaign: error: {folder} is not a directory", file=sys.stderr)
        return EXIT_USAGE
    groups: dict[str, list[Path]] = {}
    runs = root
    if (root / MANIFEST).exists():
        manifest = load(root)
        runs = manifest.runs
        groups = {g.name: manifest.run_dirs(g) for g in manifest.groups}
    for name, dirs in groups_under(runs).items():
        groups.setdefault(name, dirs)
    try:
        repo: Path | None = gitops.toplevel(root.resolve())
    except gitops.GitError:
        repo = None
    statuses = []
    for name, dirs in groups.items():
        status = group_status(name, dirs)
        if repo is not None and status.state != "not started":
            status.committed = committed_state(repo, dirs)
        statuses.append(status)
    print(table(statuses, with_commits=repo is not None))
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
