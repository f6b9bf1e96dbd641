"""What a sweep (and the campaign runner through it) checks before it starts any process.

* **Settings** (:mod:`harness.settings`): a run on disk made with other settings than the
  sweep's command would give it is never skipped as done nor resumed; the sweep lists every
  such run with the settings that differ and exits 2 (``--overwrite`` starts them again).
* **Locks** (:mod:`harness.runlock`): a run another process holds (a training process, or a
  second sweep's) refuses the whole sweep, which then starts nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from harness import runlock, settings
from harness.io import json_object


@dataclass(frozen=True)
class Planned:
    """A run of the sweep that exists on disk: its name, directory, the training arguments
    the sweep would give it, and whether it has ended (``result.json``)."""

    name: str
    run_dir: Path
    args: list[str]
    ended: bool


def _can_continue(run: Planned) -> bool:
    """Whether a finished run can grow its horizon: only with a kept buffer."""
    result = json_object(run.run_dir / "result.json")
    return bool(result and result.get("buffer_kept"))


def conflicts(runs: Sequence[Planned]) -> list[str]:
    """One line per run on disk made with settings the sweep's command would change:
    ``name: --alpha 0.2 on disk, 0.1 now``; a finished run to a longer horizon says whether
    it can continue there."""
    from harness.config import parse_settings

    lines = []
    for run in runs:
        saved = json_object(run.run_dir / "config.json")
        if saved is None:
            continue
        cfg, _ = parse_settings(run.args)
        grow = not run.ended
        diffs = settings.differences(saved, cfg.to_dict(), can_grow=grow)
        if not diffs:
            continue
        line = f"{run.name}: {settings.describe(diffs)}"
        if run.ended and [d[0] for d in diffs] == [settings.HORIZON]:
            line += (
                " (its buffer was kept: continue it with mujoco_sac.py --resume)"
                if _can_continue(run)
                else " (it ended there; its buffer is gone, so it cannot continue)"
            )
        lines.append(line)
    return lines


def held(run_dirs: Sequence[Path]) -> list[str]:
    """The refusal line of each run directory another process holds."""
    return [msg for d in run_dirs if (msg := runlock.in_use(str(d))) is not None]
