"""Copy the small text outputs of a run tree into a results folder, and compare bf16 with fp32.

    python -m analysis.collect experiments/hopper50k results/hopper

copies ``{task}/{variant}/seed_{n}/{progress.csv,result.json,config.json}`` from the run tree
into ``DEST/runs/`` (no weights, checkpoints or events) and, where a task has both
``beta_omt`` and ``beta_omt-bf16``, writes ``DEST/precision_check.md``: for Beta-OMT in bf16
against fp32, per evaluation step, the bf16 seed mean against the fp32 band (mean ± 2 std over
seeds, population std as ``plot.py``), and a two-sided Mann-Whitney U test and Welch's t-test
of the final returns. With the tree ``DEST/runs`` itself nothing is copied and the check is
written again from the committed runs.
"""

from __future__ import annotations

import csv
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy import stats

from harness.cli import OneLineParser
from harness.exits import EXIT_OK, EXIT_USAGE

FILES = ("progress.csv", "result.json", "config.json")
CHECK = "precision_check.md"


def copy_runs(src: Path, dst: Path) -> list[Path]:
    """The run directories copied (those with a ``progress.csv``)."""
    copied = []
    for progress in sorted(src.glob("*/*/seed_*/progress.csv")):
        run = progress.parent
        out = dst / run.relative_to(src)
        out.mkdir(parents=True, exist_ok=True)
        for name in FILES:
            if (run / name).exists():
                shutil.copy2(run / name, out / name)
        copied.append(out)
    return copied


def returns(variant_dir: Path) -> dict[int, dict[int, float]]:
    """``{seed: {env_step: test_return_mean}}`` of every seed of a variant."""
    out = {}
    for run in sorted(variant_dir.glob("seed_*")):
        with open(run / "progress.csv") as fh:
            rows = list(csv.DictReader(fh))
        out[int(run.name[5:])] = {int(r["env_step"]): float(r["test_return_mean"]) for r in rows}
    return out


def precision_check(fp32: Path, bf16: Path) -> str:
    """Markdown: bf16 mean against the fp32 band per step, and tests of the final returns."""
    a, b = returns(fp32), returns(bf16)
    steps = sorted(set.intersection(*(set(r) for r in [*a.values(), *b.values()])))
    lines = [
        f"# Precision check: {bf16.name} against {fp32.name} ({fp32.parent.name})",
        "",
        f"fp32 seeds {sorted(a)}, bf16 seeds {sorted(b)}. Band: fp32 mean ± 2 std over seeds "
        "(population std, as `plot.py`).",
        "",
        "| env step | fp32 mean | fp32 band | bf16 mean | bf16 mean inside the band |",
        "|---:|---:|---:|---:|:---:|",
    ]
    inside = 0
    for step in steps:
        x = np.array([a[s][step] for s in sorted(a)])
        y = np.array([b[s][step] for s in sorted(b)])
        lo, hi = x.mean() - 2 * x.std(), x.mean() + 2 * x.std()
        ok = lo <= y.mean() <= hi
        inside += ok
        lines.append(
            f"| {step} | {x.mean():.1f} | [{lo:.1f}, {hi:.1f}] | {y.mean():.1f} | "
            f"{'yes' if ok else 'no'} |"
        )
    last = steps[-1]
    x = np.array([a[s][last] for s in sorted(a)])
    y = np.array([b[s][last] for s in sorted(b)])
    u = stats.mannwhitneyu(y, x, alternative="two-sided")
    t = stats.ttest_ind(y, x, equal_var=False)
    lines += [
        "",
        f"The bf16 mean is inside the fp32 band at {inside} of {len(steps)} evaluations.",
        "",
        f"Final returns at env step {last}: fp32 {x.mean():.1f} ± {x.std():.1f}, bf16 "
        f"{y.mean():.1f} ± {y.std():.1f} (mean ± population std). Two-sided Mann-Whitney U "
        f"= {u.statistic:.1f}, p = {u.pvalue:.3f}; Welch's t = {t.statistic:.2f}, "
        f"p = {t.pvalue:.3f}. A p-value above 0.05 means no difference is detected at this "
        "sample size (5 seeds each), not that the runs are equal.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Copy, then write the precision check where the runs allow it."""
    p = OneLineParser(prog="collect", description=__doc__.split("\n\n")[0])
    p.add_argument("tree", type=Path, help="the run tree, e.g. experiments/hopper50k")
    p.add_argument("dest", type=Path, help="the results folder, e.g. results/hopper")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    if not args.tree.is_dir():
        print(f"collect: error: {args.tree}: no such folder", file=sys.stderr)
        return EXIT_USAGE
    runs = args.dest / "runs"
    if args.tree.resolve() != runs.resolve():
        copied = copy_runs(args.tree, runs)
        print(f"copied {len(copied)} runs into {runs}")
    for task in sorted(p for p in runs.glob("*") if p.is_dir()):
        if (task / "beta_omt").is_dir() and (task / "beta_omt-bf16").is_dir():
            text = precision_check(task / "beta_omt", task / "beta_omt-bf16")
            (args.dest / CHECK).write_text(text)
            print(f"wrote {args.dest / CHECK}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
