#!/usr/bin/env python3
"""Figures, Table 2 and aggregate statistics of the SAC-Beta paper from a run tree.

A thin CLI over the ``analysis`` package (one concern a module; :mod:`analysis.report` runs
them all). Reads only ``{root}/{task}/{variant}/seed_{n}/progress.csv`` (and ``result.json``,
``config.json`` where present) under ``--root`` (default ``experiments/``), and writes to
``--out`` (default ``{root}/figures/``):

* **Fig. 1** of the paper (``fig1_{task}.{png,pdf}`` per task and the panel
  figure ``fig1_mujoco.{png,pdf}``): test return vs. environment steps of
  SAC-Beta-AD, SAC-Beta-OMT, SAC-Normal and SAC-TanhNormal -- "average return
  +- 2 standard deviations over 5 random seeds, smoothed using a centered
  moving average with radius 1" (caption of Fig. 1).
* **Fig. 2** of the paper (``fig2_ablation_Ant-v4.{png,pdf}``): SAC-Beta-OMT
  and its ``-no_clip``, ``-non_concave``, ``-softplus`` ablations on Ant-v4,
  drawn the same way (caption of Fig. 2). Where the base variant's runs go beyond
  the ablations' horizon (a 10⁶ group beside 10⁵ ablations), Fig. 2 and its table
  use the base's first env steps, up to that horizon.
* **Table 2** of the paper (``table2.{md,tex,json}``): final average return
  +- 2 std over seeds per task x distribution next to the paper's numbers,
  with the number of seeds and the smallest final env step of each cell; plus
  the same for the ablation (``table_ablation.{md,tex}``).
* **Aggregate statistics** (``aggregate.{md,json}``, rliable): IQM and mean of
  normalised final scores with 95% stratified-bootstrap CIs, and the
  probability of improvement of SAC-Beta-AD / SAC-Beta-OMT over SAC-TanhNormal.
  This goes beyond the paper, which reports no aggregate.

Conventions (the paper states none of these, so they are choices made here):

* Seeds are aligned on ``env_step``; at each step the mean and std use the
  seeds that have that step, so a run that ended early (e.g. the diverging
  ``no_clip`` ablation, which the paper says "terminates prematurely after
  ~400k time steps") is drawn up to where it stopped; the legend gives the
  seed counts and the step where fewer seeds remain.
* Smoothing is applied to the aggregated mean and std curves (mean +- 2 *
  smoothed std), as in the Tianshou-derived plotter of the authors' code.
* std is the population standard deviation (``ddof=0``, ``np.std``), the
  convention of the authors' Tianshou-derived plotter, so that our ± 2 std
  bands and Table 2 cells compare with the paper's; ``--ddof 1`` gives the
  sample std, sqrt(n / (n - 1)) times wider (1.118x with 5 seeds). The tables
  and figures say which was used. With a single seed the std is undefined (for
  either choice) and printed as ``-``.
* "Final return" of a seed = ``test_return_mean`` of its last evaluation.
* Aggregate scores are normalised per task by the paper's SAC-TanhNormal
  final return on that task (Table 2: Ant-v4 5309, HalfCheetah-v4 12198,
  Hopper-v4 3316, Walker2d-v4 4198).

Problems with the data (missing, partial, malformed runs) produce a
``PlotWarning`` and the run is left out or drawn as far as it goes; the script
never fails because of the data. So do a cell whose runs differ in settings
(``harness.settings.differences`` on their ``config.json``) and, for a
campaign's root (``results/<name>/runs`` beside ``campaign.toml``), its groups
not started and in flight. Resumes from a committed snapshot (``result.json``'s
``snapshot_resumes``) are marked on the curves (``^``) and listed in
``notes.txt``. Warnings are also written to ``notes.txt``.
Bad input -- bad flags, or a ``--root`` that does not exist or is not a
directory -- is one line ``plot.py: error: ...`` on stderr and exit 2
(``harness.exits.EXIT_USAGE``), before anything is written.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from analysis.curves import DEFAULT_DDOF
from analysis.report import output_dir, run
from analysis.runs import PlotWarning, discover_runs
from harness.cli import OneLineParser
from harness.exits import EXIT_OK, EXIT_USAGE

__all__ = ["PlotWarning", "build_parser", "discover_runs", "main", "run"]


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface of ``plot.py``."""
    p = OneLineParser(description="Fig. 1, Fig. 2, Table 2 and rliable aggregates from a run tree.")
    p.add_argument("--root", default="experiments", help="run tree (default: experiments)")
    p.add_argument("--out", default=None, help="output dir (default: {root}/figures)")
    p.add_argument("--bootstrap-reps", type=int, default=2000, help="bootstrap reps (2000)")
    p.add_argument("--bootstrap-seed", type=int, default=0, help="bootstrap RNG seed (0)")
    p.add_argument(
        "--ddof",
        type=int,
        default=DEFAULT_DDOF,
        choices=(0, 1),
        help="std estimator: 0 = population std, np.std, as the paper's plotter (default); "
        "1 = sample std",
    )
    p.add_argument("--smooth-radius", type=int, default=1, help="moving-average radius (1)")
    p.add_argument("--decimals", type=int, default=0, help="decimals in the tables (0)")
    p.add_argument("--formats", nargs="+", default=["png", "pdf"], help="figure formats")
    p.add_argument("--no-aggregate", action="store_true", help="skip the rliable statistics")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point: returns 0 (data problems are warnings, not errors), or 2 with one line
    on stderr for bad input (bad flags, a ``--root`` that is not a directory)."""
    args = build_parser().parse_args(argv)
    root = Path(args.root)
    if not root.is_dir():
        why = "not a directory" if root.exists() else "no such directory"
        print(f"plot.py: error: --root {root}: {why}", file=sys.stderr)
        return EXIT_USAGE
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", PlotWarning)
        written = run(args)
    out = output_dir(args)
    messages = [str(w.message) for w in caught if issubclass(w.category, PlotWarning)]
    for w in caught:
        if not issubclass(w.category, PlotWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    for msg in messages:
        print(f"plot.py: warning: {msg}", file=sys.stderr)
    notes_path = out / "notes.txt"
    previous = notes_path.read_text(encoding="utf-8") if notes_path.exists() else ""
    notes_path.write_text("".join(f"warning: {m}\n" for m in messages) + previous, encoding="utf-8")
    print(f"wrote {len(written)} files to {out} ({len(messages)} warning(s))")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
