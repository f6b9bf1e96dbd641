"""What a run tree says about itself before any number is drawn from it: the runs of a cell
that were made with different settings, and, for a campaign's root, the groups of its
manifest that have not started and those still in flight.

A Table 2 cell or a curve mixes the seeds of one (task, variant); the paper's are five seeds
of one configuration (Table 3). Settings that change what a run computes may not differ
between them: :func:`harness.settings.differences` is the project's one rule for that.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from analysis.runs import Run, warn
from campaign.manifest import MANIFEST
from harness.settings import differences

#: Settings that differ between the seeds of one cell by design.
PER_SEED = frozenset({"seed"})


def settings_differences(runs: Sequence[Run]) -> list[str]:
    """One line per run of a cell whose ``config.json`` differs from the cell's first run's
    in a setting that changes what a run computes (``--total-steps`` included)."""
    with_config = [r for r in runs if r.config]
    if len(with_config) < 2:
        return []
    first = with_config[0]
    lines = []
    for run in with_config[1:]:
        diffs = [
            d for d in differences(first.config, run.config, can_grow=False) if d[0] not in PER_SEED
        ]
        if diffs:
            said = "; ".join(
                f"--{k.replace('_', '-')} {a!r} in seed_{first.seed}, {b!r} in seed_{run.seed}"
                for k, a, b in diffs
            )
            lines.append(f"{run.task}/{run.variant}: runs differ in settings: {said}")
    return lines


def warn_settings(grouped: dict[str, dict[str, list[Run]]]) -> None:
    """Warn about every cell whose runs differ in settings (:func:`settings_differences`)."""
    for variants in grouped.values():
        for runs in variants.values():
            for line in settings_differences(runs):
                warn(line)


def manifest_groups(root: Path) -> list[tuple[str, str]] | None:
    """``(task, variant)`` of every group in the manifest beside ``root`` (a campaign's
    ``results/<name>/runs``), in the manifest's order; ``None`` where there is none or it
    cannot be read (a warning says so)."""
    path = root.parent / MANIFEST
    if not path.is_file():
        return None
    from campaign.manifest import ManifestError, load

    try:
        manifest = load(path)
    except ManifestError as exc:
        warn(f"{path}: {exc}: the campaign's groups are not checked")
        return None
    return [(g.task, g.variant) for g in manifest.groups]


def warn_campaign(root: Path, grouped: dict[str, dict[str, list[Run]]]) -> None:
    """For a campaign's root: warn about each group of its manifest that has no run yet, and
    name the groups still in flight with the env step they have reached."""
    groups = manifest_groups(root)
    if groups is None:
        return
    for task, variant in groups:
        runs = grouped.get(task, {}).get(variant)
        if not runs:
            warn(f"{task}/{variant}: not started (in {MANIFEST}, no runs under the root yet)")
        elif any(r.result is None for r in runs):
            step = min(r.final_step for r in runs)
            warn(f"{task}/{variant}: in flight, every seed at env_step {step} or beyond")
