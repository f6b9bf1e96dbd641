#!/usr/bin/env python
"""Is learning unchanged by a change that alters bits? Two arms, the same seeds, one verdict.

    python benchmarks/learning_check.py --logdir experiments/learning \\
        --arm before=--no-fused-adam --arm after= --seeds 0 1 2 3 4 --total-steps 20000
    python benchmarks/learning_check.py --logdir experiments/learning --arm before --arm after \\
        --compare-only                                   # the runs exist: compare them

Each arm ``LABEL[@COMMIT][=ARGS]`` trains ``mujoco_sac.py --seeds ...`` (one grouped process
per arm, the arms side by side; ``--single``: one ``--seed`` run after another, for a change
of the group of one) into ``LOGDIR/LABEL``; ``@COMMIT`` runs that commit from a git
worktree under ``.wt/`` (the previous commit against this one), ``ARGS`` are extra
``mujoco_sac.py`` arguments. Two runs of one seed share their first ``--start-steps``
(uniform-random) steps and then drift apart however small the change, so the comparison is
statistical, per seed, on two numbers of each run's evaluation curve (10 deterministic
episodes every 5000 steps, the paper's protocol):

* **final**: the last evaluation's mean return;
* **mean**: the mean of the evaluations after the warm-up (the area under the curve).

For each, the difference of the arms' means over seeds (B - A) with a 95 % percentile
bootstrap CI over seeds (paired by seed, 10 000 resamples, fixed generator) and the seed
noise: the standard deviation over seeds of arm A. **Rule**: learning is *unchanged within
seed noise* when both CIs contain 0; otherwise *changed*. With 5 seeds a percentile bootstrap
covers less than 95 %, so the rule flags a rounding-level change more often than 1 in 20: it
errs towards refusing a change. It prints a Markdown report (the
rule, the commands, both arms' curves and per-seed numbers) and writes it to ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESAMPLES = 10_000
RULE = (
    "learning is **unchanged within seed noise** when the 95 % paired bootstrap CI of the "
    "difference of means (B - A) contains 0 for both the final return and the mean return "
    "after the warm-up; otherwise **changed**"
)


@dataclass(frozen=True)
class Arm:
    label: str
    commit: str | None
    args: tuple[str, ...]


def parse_arm(spec: str) -> Arm:
    """``LABEL[@COMMIT][=ARGS]``."""
    head, _, args = spec.partition("=")
    label, _, commit = head.partition("@")
    if not label or "/" in label:
        raise SystemExit(f"learning_check.py: bad --arm {spec!r} (LABEL[@COMMIT][=ARGS])")
    return Arm(label, commit or None, tuple(args.split()))


def code_dir(arm: Arm) -> Path:
    """The checkout an arm runs from: this one, or a worktree of its commit."""
    if arm.commit is None:
        return ROOT
    path = ROOT / ".wt" / f"learn-{arm.commit}"
    if not path.exists():
        cmd = ["git", "worktree", "add", "--detach", str(path), arm.commit]
        done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        if done.returncode != 0:
            why = (done.stderr.strip().splitlines() or ["git failed"])[-1]
            raise SystemExit(f"learning_check.py: no worktree of {arm.commit!r}: {why}")
    return path


def command(arm: Arm, ns: argparse.Namespace, seed: int | None = None) -> list[str]:
    """The arm's ``mujoco_sac.py`` command: its group, or (``--single``) the run of ``seed``."""
    seeds = ["--seeds", *map(str, ns.seeds)] if seed is None else ["--seed", str(seed)]
    return [
        *("mujoco_sac.py", "--task", ns.task, "--dist", ns.dist, *seeds),
        *("--total-steps", str(ns.total_steps), "--logdir", str(Path(ns.logdir) / arm.label)),
        *arm.args,
    ]


def shown(arm: Arm, ns: argparse.Namespace) -> str:
    """An arm's command as a user types it (in the arm's checkout)."""
    if ns.single:
        return "; ".join("python " + " ".join(command(arm, ns, s)) for s in ns.seeds)
    return "python " + " ".join(command(arm, ns))


def train(arms: list[Arm], ns: argparse.Namespace) -> None:
    """The arms side by side (each its group, or its runs one after another); fail naming the
    arm and its log on a non-zero exit."""
    from concurrent.futures import ThreadPoolExecutor

    here = argparse.Namespace(**{**vars(ns), "logdir": os.path.abspath(ns.logdir)})

    def run_arm(arm: Arm) -> int:  # in the arm's checkout, so the log directory is absolute
        cwd, path = code_dir(arm), Path(ns.logdir) / f"{arm.label}.log"
        cmds = [command(arm, here, s) for s in ns.seeds] if ns.single else [command(arm, here)]
        with open(path, "w") as log:
            for cmd in cmds:
                rc = subprocess.run([sys.executable, *cmd], cwd=cwd, stdout=log, stderr=log)
                if rc.returncode != 0:
                    return rc.returncode
        return 0

    with ThreadPoolExecutor(len(arms)) as pool:
        codes = list(pool.map(run_arm, arms))
    for arm, code in zip(arms, codes):
        if code != 0:
            raise SystemExit(f"learning_check.py: arm {arm.label} exited {code}, see its log")


def curve(path: Path) -> tuple[list[int], list[float]]:
    """(env steps, mean test returns) of one ``progress.csv``."""
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    return [int(r["env_step"]) for r in rows], [float(r["test_return_mean"]) for r in rows]


def arm_curves(logdir: Path, arm: Arm, ns: argparse.Namespace) -> dict[int, tuple]:
    out = {}
    for seed in ns.seeds:
        path = logdir / arm.label / ns.task / ns.dist / f"seed_{seed}" / "progress.csv"
        if not path.exists():
            raise SystemExit(f"learning_check.py: {path} is missing (train the arm first)")
        steps, returns = curve(path)
        if steps[-1] != ns.total_steps:
            raise SystemExit(f"learning_check.py: {path} ends at {steps[-1]}, not {ns.total_steps}")
        out[seed] = (steps, returns)
    return out


def summary(steps: list[int], returns: list[float], start: int) -> tuple[float, float]:
    """(final, mean after the warm-up) of one curve."""
    after = [r for s, r in zip(steps, returns) if s > start]
    return returns[-1], statistics.fmean(after)


def paired_ci(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """mean(b - a) and its 95 % percentile bootstrap CI over seeds (paired)."""
    diff = b - a
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(diff), size=(RESAMPLES, len(diff)))
    means = diff[idx].mean(1)
    return float(diff.mean()), float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))


def report(arms: list[Arm], curves: list[dict[int, tuple]], ns: argparse.Namespace) -> str:
    a, b = arms
    lines = [
        f"# Learning check: {b.label} against {a.label}",
        "",
        f"{ns.task}, `{ns.dist}`, seeds {' '.join(map(str, ns.seeds))}, "
        f"{ns.total_steps} steps. Rule: {RULE}.",
        "",
        "Commands (from `benchmarks/learning_check.py`):",
        "",
        *(f"- {x.label} ({x.commit or 'this checkout'}): `{shown(x, ns)}`" for x in arms),
        "",
        "| env step | " + " | ".join(f"{arm.label} mean ± std" for arm in arms) + " |",
        "| ---: | " + " | ".join("---:" for _ in arms) + " |",
    ]
    steps = curves[0][ns.seeds[0]][0]
    for i, step in enumerate(steps):
        cells = []
        for c in curves:
            vals = [c[s][1][i] for s in ns.seeds]
            cells.append(f"{statistics.fmean(vals):.1f} ± {statistics.pstdev(vals):.1f}")
        lines.append(f"| {step} | " + " | ".join(cells) + " |")
    heads = " | ".join(f"{x.label} final | {x.label} mean" for x in arms)
    lines += ["", f"| seed | {heads} |"]
    lines.append("| ---: |" + " ---: | ---: |" * len(arms))
    sums = [{s: summary(*c[s], ns.start_steps) for s in ns.seeds} for c in curves]
    for s in ns.seeds:
        cells = [f"{sm[s][0]:.1f} | {sm[s][1]:.1f}" for sm in sums]
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    verdicts = []
    lines += ["", "| statistic | A mean | B mean | seed noise (std of A) | B - A | 95 % CI |"]
    lines.append("| --- | ---: | ---: | ---: | ---: | --- |")
    for j, name in enumerate(("final return", "mean return after the warm-up")):
        xa = np.array([sums[0][s][j] for s in ns.seeds])
        xb = np.array([sums[1][s][j] for s in ns.seeds])
        d, lo, hi = paired_ci(xa, xb)
        verdicts.append(lo <= 0.0 <= hi)
        lines.append(
            f"| {name} | {xa.mean():.1f} | {xb.mean():.1f} | {xa.std():.1f} | {d:+.1f} | "
            f"[{lo:+.1f}, {hi:+.1f}] |"
        )
    verdict = "unchanged within seed noise" if all(verdicts) else "changed"
    lines += ["", f"**Verdict: learning is {verdict}.**", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="learning_check.py", description=__doc__.split("\n")[0])
    p.add_argument("--arm", action="append", required=True, help="LABEL[@COMMIT][=ARGS], twice")
    p.add_argument("--logdir", default="experiments/learning")
    p.add_argument("--task", default="Hopper-v4")
    p.add_argument("--dist", default="beta_omt")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--total-steps", type=int, default=20_000)
    p.add_argument("--start-steps", type=int, default=10_000, help="the runs' warm-up")
    p.add_argument("--single", action="store_true", help="--seed runs, not one --seeds group")
    p.add_argument("--compare-only", action="store_true", help="compare existing runs")
    p.add_argument("--out", type=Path, help="also write the report here")
    ns = p.parse_args(argv)
    arms = [parse_arm(s) for s in ns.arm]
    if len(arms) != 2 or arms[0].label == arms[1].label:
        p.error("give two --arm with different labels")
    os.makedirs(ns.logdir, exist_ok=True)
    if not ns.compare_only:
        train(arms, ns)
    md = report(arms, [arm_curves(Path(ns.logdir), arm, ns) for arm in arms], ns)
    print(md)
    if ns.out:
        ns.out.parent.mkdir(parents=True, exist_ok=True)
        ns.out.write_text(md + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
