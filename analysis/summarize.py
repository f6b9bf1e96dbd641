"""A campaign's groups, its cost and what 10⁶ steps would cost; its README blocks.

    python -m analysis.summarize results/grid100k                    # print the groups' block
    python -m analysis.summarize results/grid100k --write            # refresh it in its README
    python -m analysis.summarize results/grid100k --readme [--write] # the main README's block
    python -m analysis.summarize --runs results/ant1m/runs           # any campaign root

The folder is a campaign's results folder (its ``runs/``, ``README.md``, ``figures/`` and,
where the generic runner ran it, ``campaign.toml``); without one, the folder above ``--runs``.
``--runs DIR`` reads another copy of the runs, e.g. only what is committed while a group is in
flight: ``git archive HEAD results/grid100k/runs | tar -x -C /tmp/g``, then ``--runs
/tmp/g/results/grid100k/runs``. ``--write`` replaces the block between its markers (the
folder's README, or with ``--readme`` the main README); without it the block is printed.
``--readme`` reads ``plot.py``'s ``table2.json`` and ``claims.json`` in ``--figures``
(default: the folder's ``figures/``). What the blocks hold: :mod:`analysis.groups`,
:mod:`analysis.readme`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from analysis import readme
from analysis.groups import layout
from harness.cli import OneLineParser
from harness.exits import EXIT_OK, EXIT_USAGE


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface of ``python -m analysis.summarize``."""
    p = OneLineParser(prog="summarize", description=__doc__.split("\n\n")[0])
    p.add_argument("folder", nargs="?", type=Path, help="the campaign's results folder")
    p.add_argument("--write", action="store_true", help="write the block, not print it")
    p.add_argument(
        "--readme",
        action="store_true",
        help="the main README's block (from plot.py's figures), not the folder README's",
    )
    p.add_argument("--figures", type=Path, help="plot.py's --out (default: FOLDER/figures)")
    p.add_argument("--runs", type=Path, help="the run root (default: FOLDER/runs)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Print or write a block; 2 with one line on stderr for bad input."""
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if args.folder is None and args.runs is None:
        parser.error("name the campaign's folder, or --runs")
    folder = (args.folder or args.runs.parent).resolve()
    if args.runs is not None and not args.runs.is_dir():
        print(f"summarize: error: --runs {args.runs}: no such folder", file=sys.stderr)
        return EXIT_USAGE
    if not folder.is_dir():
        print(f"summarize: error: {folder}: no such folder", file=sys.stderr)
        return EXIT_USAGE
    lay = layout(folder, args.runs.resolve() if args.runs else None)
    if args.readme:
        figures = (args.figures or folder / "figures").resolve()
        text = readme.readme_block(lay, folder, figures, readme.MAIN_README)
        if args.write:
            readme.replace(readme.MAIN_README, *readme.main_markers(lay), text)
        else:
            print(text)
    elif args.write:
        readme.replace(folder / "README.md", readme.BEGIN, readme.END, readme.block(lay))
    else:
        print(readme.block(lay))
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
