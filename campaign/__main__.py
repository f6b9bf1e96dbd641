"""``python -m campaign {run,save,pause,resume} FOLDER``: a campaign's commands.

    setsid nohup python -m campaign run results/ant1m >/dev/null 2>&1 &   # start or resume
    python -m campaign save results/ant1m     # before a session ends: snapshots + text files
    python -m campaign pause results/ant1m    # before a speed measurement (SIGSTOP)
    python -m campaign resume results/ant1m   # after it (SIGCONT)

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
    p.add_argument("command", choices=("run", "save", "pause", "resume"))
    p.add_argument("folder", help="the campaign's results folder (or its campaign.toml)")
    ns = p.parse_args(argv)
    try:
        manifest = load(ns.folder)
        if ns.command in ("pause", "resume"):
            sig = signal.SIGSTOP if ns.command == "pause" else signal.SIGCONT
            print(signal_group(manifest, sig))
            return EXIT_OK
        camp = Campaign(manifest)
        if ns.command == "save":
            camp.echo = True
            camp.save()
            return EXIT_OK
        return camp.run()
    except (ManifestError, Refused, GitError) as exc:
        print(f"python -m campaign: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
