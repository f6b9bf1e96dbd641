"""The one rule for what may differ between a run on disk and a command that meets it.

A run's settings are fixed once it starts: every setting that changes what the run computes
(every hyperparameter of the paper's Table 3, the warm-up, the evaluation protocol, the buffer,
the precision, the env backend, the Adam kernel, the noise streams, ...) must be the same in a
command that resumes, skips or continues it. Only the settings of :data:`MAY_DIFFER` may
change between launches: where and how fast the run trains, what it logs and prints, how it
persists itself, and the spelling of ``--logdir``. ``--total-steps`` may only grow, and only
where the run can continue: an unfinished run, or a finished one whose buffer was kept
(``--keep-buffer``).

:func:`differences` is used by ``mujoco_sac.py`` (``--resume`` and the "already finished"
message, :mod:`harness.runfiles`), by the sweep (which refuses to skip or resume a run made
with other settings) and through it by the campaign runner, and by ``plot.py`` (a cell whose
runs differ).
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from harness.config import Config

MAY_DIFFER = frozenset(
    {
        "threads",
        "device",
        "logdir",
        "progress_bar",
        "check_finite",
        "resume",
        "overwrite",
        "checkpoint",
        "checkpoint_buffer",
        "keep_buffer",
        "snapshot_every",
        "snapshot_precision",
        "logger",
        "wandb_project",
        "wandb_entity",
        "wandb_group",
        "wandb_tags",
    }
)
"""Settings that never change what a run computes (placement, logging, persistence)."""

HORIZON = "total_steps"
SETTINGS = tuple(f.name for f in fields(Config))


def differences(
    saved: dict[str, Any], current: dict[str, Any], can_grow: bool = True
) -> list[tuple[str, Any, Any]]:
    """The settings in which the run on disk (``saved``: its ``config.json`` or its
    checkpoint's config) and the command (``current``: ``Config.to_dict()``) differ and may
    not, as ``(name, on disk, now)``. ``can_grow``: the run can continue, so a larger
    ``--total-steps`` is allowed. A setting the run's files predate is taken as equal."""
    out = []
    for key in SETTINGS:
        if key in MAY_DIFFER or key not in current:
            continue
        old, new = saved.get(key, current[key]), current[key]
        if key == "ablation" and isinstance(old, list):
            old, new = sorted(old), sorted(new)
        if key == HORIZON and can_grow and isinstance(old, int) and new >= old:
            continue
        if _norm(old) != _norm(new):
            out.append((key, old, new))
    return out


def _norm(value: Any) -> Any:
    """JSON turns tuples into lists and keeps floats apart from ints only by their text."""
    if isinstance(value, (list, tuple)):
        return [_norm(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, (int, float)):
        return float(value)
    return value


def describe(diffs: list[tuple[str, Any, Any]]) -> str:
    """``alpha 0.2 on disk, 0.1 now; actor_lr ...`` for a message."""
    return "; ".join(
        f"--{k.replace('_', '-')} {old!r} on disk, {new!r} now" for k, old, new in diffs
    )
