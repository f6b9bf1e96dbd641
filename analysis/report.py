"""Everything ``plot.py`` writes for a run tree, in one pass (the layout: ``plot.py``'s
docstring): Table 2 beside the paper's, the ablation tables, Fig. 1 and Fig. 2, the rliable
aggregates, ``claims.md`` and ``notes.txt``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import paper_results as paper
from analysis.aggregates import aggregate_markdown, aggregate_statistics
from analysis.checks import warn_campaign, warn_settings
from analysis.claims_report import write_claims
from analysis.curves import Cell, final_table
from analysis.figures import make_figures
from analysis.runs import discover_runs, group_runs, warn
from analysis.tables import ablation_tables, table2_json, table2_latex, table2_markdown


def output_dir(args: argparse.Namespace) -> Path:
    """``--out``, or ``{root}/figures``."""
    return Path(args.out) if args.out else Path(args.root) / "figures"


def run(args: argparse.Namespace) -> list[Path]:
    """Do everything ``plot.py`` does (warnings are emitted, not caught); return written paths."""
    root, out = Path(args.root), output_dir(args)
    out.mkdir(parents=True, exist_ok=True)
    grouped = group_runs(discover_runs(root))
    if root.is_dir():
        warn_settings(grouped)
        warn_campaign(root, grouped)
    table = final_table(grouped, paper.DISTS, args.ddof)
    written = write_table2(table, out, args)
    written += write_ablation(grouped, out, args)
    figs, notes = make_figures(grouped, out, args.ddof, args.smooth_radius, args.formats)
    written += figs
    for note in notes:
        print(f"note: {note}")
    agg = None if args.no_aggregate else aggregates(table, args)
    if agg is not None:
        (out / "aggregate.json").write_text(json.dumps(agg, indent=2) + "\n", encoding="utf-8")
        agg_md = aggregate_markdown(agg)
        (out / "aggregate.md").write_text(agg_md, encoding="utf-8")
        written += [out / "aggregate.json", out / "aggregate.md"]
        print(agg_md)
    written += write_claims(table, out, args, agg_skipped=args.no_aggregate)
    (out / "notes.txt").write_text("".join(f"{n}\n" for n in notes), encoding="utf-8")
    return written


def write_table2(
    table: dict[str, dict[str, Cell]], out: Path, args: argparse.Namespace
) -> list[Path]:
    """``table2.{md,tex,json}``: Table 2 of the paper beside ours; prints the Markdown."""
    md = table2_markdown(table, paper.DISTS, args.ddof, args.decimals)
    (out / "table2.md").write_text(md, encoding="utf-8")
    (out / "table2.tex").write_text(
        table2_latex(table, paper.DISTS, args.ddof, args.decimals), encoding="utf-8"
    )
    (out / "table2.json").write_text(
        json.dumps(table2_json(table, args.ddof), indent=2) + "\n", encoding="utf-8"
    )
    print(md)
    return [out / "table2.md", out / "table2.tex", out / "table2.json"]


def write_ablation(grouped: dict[str, Any], out: Path, args: argparse.Namespace) -> list[Path]:
    """``table_ablation.{md,tex}`` where the tree has ablation groups (Fig. 2's numbers)."""
    md, tex = ablation_tables(grouped, args.ddof, args.decimals)
    if not md:
        return []
    (out / "table_ablation.md").write_text("\n\n".join(md) + "\n", encoding="utf-8")
    (out / "table_ablation.tex").write_text("\n".join(tex), encoding="utf-8")
    print("\n\n".join(md) + "\n")
    return [out / "table_ablation.md", out / "table_ablation.tex"]


def aggregates(
    table: dict[str, dict[str, Cell]], args: argparse.Namespace
) -> dict[str, Any] | None:
    """rliable's aggregates of Table 2, or ``None`` (with a warning) where they fail."""
    try:
        return aggregate_statistics(table, args.bootstrap_reps, args.bootstrap_seed)
    except ImportError as exc:
        warn(f"aggregate statistics need rliable ({exc}): skipped")
    except Exception as exc:  # noqa: BLE001 - report, keep the other outputs
        warn(f"aggregate statistics failed ({type(exc).__name__}: {exc}): skipped")
    return None
