"""A campaign's manifest: what it runs, in which order, from which commit, on how many cores.

A campaign is a results folder (``results/<name>/``) holding ``campaign.toml``::

    pinned = "55fa2e70ac34bead28ebd19f2e923a6af81ab159"  # the commit every run trains on
    jobs = 2          # groups trained at once (one process each)
    threads = 1       # torch threads of each process
    seeds = [0, 1, 2, 3, 4]

    [[groups]]        # expanded task-major: for each task, each dist (and ablation)
    tasks = ["Ant-v4"]
    dists = ["beta_omt", "tanh_normal"]
    flags = ["--total-steps", "1000000"]    # passed to every run (after the sweep's --)
    snapshot = true   # commit a snapshot of each group in flight (harness.snapshot)

    [[groups]]
    tasks = ["Ant-v4"]
    dists = ["beta_omt"]
    ablations = ["no_clip", "non_concave", "softplus"]   # one group each, no baseline
    flags = ["--total-steps", "100000"]

    [snapshots]
    precision = "bf16"   # --snapshot-precision of the snapshots the runner takes
    budget_mb = 100      # the most all the campaign's committed snapshots may add
    every_hours = 2.5    # the runner also takes and commits one this often (0: only on save)

The runs live in ``results/<name>/runs`` (``{task}/{variant}/seed_{n}``). Groups start in
the manifest's order, ``jobs`` at a time; each is one ``run_all.sh`` call of the pinned
commit for one (task, variant), so a core freed by a group that ends takes the next group.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

MANIFEST = "campaign.toml"


class ManifestError(ValueError):
    """A manifest that cannot be run; one line for the user."""


@dataclass(frozen=True)
class Group:
    """One (task, variant) of the campaign and how it trains."""

    task: str
    dist: str
    ablation: str | None
    seeds: tuple[int, ...]
    flags: tuple[str, ...]
    snapshot: bool

    @property
    def variant(self) -> str:
        return self.dist if self.ablation is None else f"{self.dist}-{self.ablation}"

    @property
    def name(self) -> str:
        return f"{self.task}/{self.variant}"

    def sweep_args(self, runs: Path, threads: int) -> list[str]:
        """``run_all.sh`` arguments that train this group and nothing else."""
        args = ["--tasks", self.task, "--dists", self.dist]
        if self.ablation is not None:
            args += ["--ablation", "--no-baseline", "--ablations", self.ablation]
        args += ["--seeds", *map(str, self.seeds), "--logdir", str(runs)]
        args += ["--jobs", "1", "--threads", str(threads)]
        return [*args, "--", *self.flags]


@dataclass(frozen=True)
class Manifest:
    """A parsed ``campaign.toml`` (see the module docstring)."""

    path: Path
    pinned: str
    jobs: int
    threads: int
    groups: tuple[Group, ...]
    snapshot_precision: str = "bf16"
    snapshot_budget_mb: float = 100.0
    snapshot_every_h: float = 0.0

    @property
    def folder(self) -> Path:
        return self.path.parent

    @property
    def name(self) -> str:
        return self.folder.name

    @property
    def runs(self) -> Path:
        return self.folder / "runs"

    def run_dirs(self, group: Group) -> list[Path]:
        return [self.runs / group.task / group.variant / f"seed_{s}" for s in group.seeds]


def _list(table: dict[str, Any], key: str, kind: type, where: str) -> list[Any]:
    value = table.get(key)
    if not isinstance(value, list) or not value or not all(isinstance(v, kind) for v in value):
        raise ManifestError(f"{where}: {key} must be a non-empty list of {kind.__name__}")
    return value


def _groups(data: dict[str, Any], seeds: list[int]) -> list[Group]:
    tables = data.get("groups")
    if not isinstance(tables, list) or not tables:
        raise ManifestError("no [[groups]] in the manifest")
    out = []
    for i, t in enumerate(tables):
        where = f"[[groups]] #{i + 1}"
        tasks, dists = _list(t, "tasks", str, where), _list(t, "dists", str, where)
        ablations = _list(t, "ablations", str, where) if "ablations" in t else [None]
        flags = t.get("flags", [])
        if not isinstance(flags, list) or not all(isinstance(f, str) for f in flags):
            raise ManifestError(f"{where}: flags must be a list of strings")
        group_seeds = _list(t, "seeds", int, where) if "seeds" in t else seeds
        for task in tasks:
            for dist in dists:
                for abl in ablations:
                    snap = bool(t.get("snapshot", False))
                    out.append(Group(task, dist, abl, tuple(group_seeds), tuple(flags), snap))
    names = [g.name for g in out]
    if len(set(names)) != len(names):
        raise ManifestError("a (task, variant) appears in two groups")
    return out


def load(path: str | Path) -> Manifest:
    """Read and check ``path`` (a ``campaign.toml`` or the folder holding one)."""
    path = Path(path)
    if path.is_dir():
        path = path / MANIFEST
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ManifestError(f"cannot read {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ManifestError(f"{path}: {exc}") from None
    pinned = data.get("pinned")
    if not isinstance(pinned, str) or not pinned:
        raise ManifestError(f"{path}: pinned must name a commit")
    jobs, threads = data.get("jobs", 2), data.get("threads", 1)
    if not (isinstance(jobs, int) and jobs >= 1 and isinstance(threads, int) and threads >= 1):
        raise ManifestError(f"{path}: jobs and threads must be integers >= 1")
    seeds = _list(data, "seeds", int, str(path)) if "seeds" in data else [0, 1, 2, 3, 4]
    snaps = data.get("snapshots", {})
    precision = snaps.get("precision", "bf16")
    if precision not in ("fp32", "bf16"):
        raise ManifestError(f"{path}: [snapshots] precision must be fp32 or bf16")
    return Manifest(
        path=path.resolve(),
        pinned=pinned,
        jobs=jobs,
        threads=threads,
        groups=tuple(_groups(data, seeds)),
        snapshot_precision=precision,
        snapshot_budget_mb=float(snaps.get("budget_mb", 100)),
        snapshot_every_h=float(snaps.get("every_hours", 0)),
    )
