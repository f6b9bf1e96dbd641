#!/usr/bin/env python
"""Copy the small text outputs of the Hopper-v4 50k runs into this directory and compare bf16
with fp32.

    python results/hopper/collect.py experiments/hopper50k

copies ``{task}/{variant}/seed_{n}/{progress.csv,result.json,config.json}`` from the run tree
into ``results/hopper/runs/`` (no weights, checkpoints or events) and writes
``precision_check.md``: for Beta-OMT in bf16 against fp32, per evaluation step, the bf16 seed
mean against the fp32 band (mean ± 2 std over seeds, population std as ``plot.py``), and a
two-sided Mann-Whitney U test and Welch's t-test of the final returns.
"""

from __future__ import annotations

import csv
import shutil
import sys
from pathlib import Path

import numpy as np
from scipy import stats

HERE = Path(__file__).resolve().parent
FILES = ("progress.csv", "result.json", "config.json")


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


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: collect.py RUN_TREE (e.g. experiments/hopper50k)", file=sys.stderr)
        return 2
    src = Path(argv[0])
    copied = copy_runs(src, HERE / "runs")
    print(f"copied {len(copied)} runs into {HERE / 'runs'}")
    task = HERE / "runs" / "Hopper-v4"
    if (task / "beta_omt").is_dir() and (task / "beta_omt-bf16").is_dir():
        (HERE / "precision_check.md").write_text(
            precision_check(task / "beta_omt", task / "beta_omt-bf16")
        )
        print(f"wrote {HERE / 'precision_check.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
