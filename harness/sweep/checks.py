"""What the sweep decides, or refuses, before any process starts: the precision of its runs
(the bf16 probe, once) and :mod:`harness.preflight` (runs other processes hold, runs made
with other settings)."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from harness import preflight
from harness.sweep.grid import RunSpec
from harness.sweep.jobs import RunOutcome
from harness.sweep.plan import value_in


def _without_precision(extra: list[str]) -> list[str]:
    """``extra`` with every ``--precision`` flag and its value left out."""
    kept = [a for a in extra if not a.startswith("--precision=")]
    while "--precision" in kept:
        at = kept.index("--precision")
        del kept[at : at + 2]
    return kept


def resolve_precision(
    extra: list[str], threads: int, parser: argparse.ArgumentParser
) -> tuple[str, list[str]]:
    """``--precision`` after ``--``, decided once for the sweep (its runs' directories depend
    on it): ``auto`` becomes what the hardware probe picks, and ``bf16`` where it would be
    slower is a one-line error (``harness.machine.resolve_precision``)."""
    requested = value_in(extra, "--precision") or "fp32"
    if requested == "fp32":
        return "fp32", extra
    from harness.machine import PrecisionError
    from harness.machine import resolve_precision as probe
    from harness.resources import resolve_device

    device = resolve_device(value_in(extra, "--device") or "auto")
    try:
        precision, _ = probe(requested, device, threads)
    except (PrecisionError, ValueError) as exc:
        parser.error(str(exc))
    return precision, [*_without_precision(extra), "--precision", precision]


def _settings_refusal(root: Path, lines: Sequence[str]) -> str:
    """The refusal text of runs on disk made with other settings."""
    return "\n".join(
        [
            f"sweep: error: {len(lines)} runs in {root} were made with other settings "
            "(a run's settings are fixed once it starts):",
            *(f"  {line}" for line in lines),
            "  nothing started: pass --overwrite to start these runs again, choose another "
            "--logdir, or, where a finished run kept its buffer, continue it to the longer "
            "horizon with mujoco_sac.py --resume",
        ]
    )


def refusal(
    runs: Sequence[RunOutcome], root: Path, extra: Sequence[str], overwrite: bool
) -> str | frozenset[RunSpec]:
    """:mod:`harness.preflight` before anything starts: the refusal text (a run another
    process holds; runs made with other settings, unless ``overwrite``), or the runs to start
    again with ``--overwrite``."""
    locked = preflight.held([r.spec.run_dir(root) for r in runs])
    if locked:
        return f"sweep: error: {locked[0]}" + (
            f" (and {len(locked) - 1} more runs)" if len(locked) > 1 else ""
        )
    on_disk = [
        preflight.Planned(
            r.spec.name,
            r.spec.run_dir(root),
            [*r.spec.train_args(), "--logdir", str(root), *extra],
            r.action == "skip",
        )
        for r in runs
        if r.action in ("skip", "resume")
    ]
    lines = preflight.conflicts(on_disk)
    if not lines:
        return frozenset()
    names = {line.split(":", 1)[0] for line in lines}
    if overwrite:
        return frozenset(r.spec for r in runs if r.spec.name in names)
    return _settings_refusal(root, lines)
