"""What the sweep says about its runs: a status line per run as its process ends, the
table of all runs with the per-status counts, and ``{logdir}/logs/sweep_summary.json``."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from harness.sweep.jobs import Job, RunOutcome


def _fmt_duration(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    s = round(seconds)
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


def _fmt_return(run: RunOutcome) -> str:
    value = (run.result or {}).get("final_return_mean")
    return f"{value:.1f}" if isinstance(value, (int, float)) else "-"


def _fmt_step(run: RunOutcome) -> str:
    value = (run.result or {}).get("final_env_step")
    return str(value) if value is not None else "-"


def status_lines(job: Job, index: int, total: int) -> list[str]:
    """Live status of a finished process: one line per run, numbered from ``index``."""
    width = len(str(total))
    lines = []
    for i, run in enumerate(job.runs):
        line = (
            f"[{index + i:>{width}}/{total}] {run.spec.task} {run.spec.variant} "
            f"seed {run.spec.seed}: {run.status}  final {_fmt_return(run)} "
            f"@ {_fmt_step(run)}  ({_fmt_duration(job.duration_s)})"
        )
        if run.status == "failed":
            line += f"  {run.note}; log: {job.log}"
        elif run.note:
            line += f"  {run.note}"
        lines.append(line)
    return lines


def _counts_line(runs: Sequence[RunOutcome]) -> str:
    """``N runs: a diverged, b finished (k skipped as already ended)``."""
    counts: dict[str, int] = {}
    for r in runs:
        counts[r.status] = counts.get(r.status, 0) + 1
    skipped = sum(r.action == "skip" for r in runs)
    parts = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
    return f"{len(runs)} runs: {parts} ({skipped} skipped as already ended)"


def summary_table(runs: Sequence[RunOutcome], jobs: Sequence[Job]) -> str:
    """Plain-text table of all runs of the sweep plus the per-status counts."""
    time_of = {id(r): j.duration_s for j in jobs for r in j.runs}
    header = ["task", "variant", "seed", "action", "status", "final", "env_step", "time"]
    rows = [
        [
            r.spec.task,
            r.spec.variant,
            str(r.spec.seed),
            r.action,
            r.status,
            _fmt_return(r),
            _fmt_step(r),
            _fmt_duration(time_of.get(id(r))),
        ]
        for r in runs
    ]
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in [header, *rows]]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines.append(_counts_line(runs))
    return "\n".join(lines)


def _record(run: RunOutcome, job: Job | None) -> dict[str, Any]:
    """One run's entry of ``sweep_summary.json``."""
    return {
        "task": run.spec.task,
        "variant": run.spec.variant,
        "seed": run.spec.seed,
        "action": run.action,
        "status": run.status,
        "returncode": job.rc if job else None,
        "duration_s": job.duration_s if job else None,
        "note": run.note,
        "log": str(job.log) if job else None,
        "command": job.cmd if job else None,
        "group": [g.spec.seed for g in job.runs] if job and len(job.runs) > 1 else None,
        "final_return_mean": (run.result or {}).get("final_return_mean"),
        "final_env_step": (run.result or {}).get("final_env_step"),
    }


def write_summary(runs: Sequence[RunOutcome], jobs: Sequence[Job], root: Path) -> None:
    """Write ``{root}/logs/sweep_summary.json``: one record per run of this sweep, with the
    return code, duration, log and command of the process that ran it (``null`` if skipped)."""
    job_of = {id(r): j for j in jobs for r in j.runs}
    records = [_record(r, job_of.get(id(r))) for r in runs]
    path = root / "logs" / "sweep_summary.json"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(records, indent=2) + "\n")
    except OSError as exc:
        print(f"sweep: could not write {path}: {exc}", file=sys.stderr)
