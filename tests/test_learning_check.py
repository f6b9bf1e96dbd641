"""``benchmarks/learning_check.py``: its verdict rule on synthetic curves with a known answer."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from tests.helpers import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import learning_check  # noqa: E402

SEEDS = [0, 1, 2, 3, 4]
BASE = [100.0, 140.0, 120.0, 90.0, 130.0]


def _write(root: Path, label: str, finals: list[float]) -> None:
    for seed, final in zip(SEEDS, finals):
        d = root / label / "Hopper-v4" / "beta_omt" / f"seed_{seed}"
        d.mkdir(parents=True)
        rows = [(10000, 50.0), (15000, final - 20.0), (20000, final)]
        lines = ["env_step,test_return_mean"] + [f"{s},{r}" for s, r in rows]
        (d / "progress.csv").write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    "shift,verdict",
    [(lambda i: (-1) ** i * 5.0, "unchanged within seed noise"), (lambda i: 200.0, "changed")],
)
def test_verdict_rule(tmp_path: Path, capsys: pytest.CaptureFixture[str], shift, verdict) -> None:
    """Arms that differ by seed noise around zero are unchanged; a shift of 200 (ten times
    the seed noise) on every seed is a change."""
    _write(tmp_path, "a", BASE)
    _write(tmp_path, "b", [x + shift(i) for i, x in enumerate(BASE)])
    out = tmp_path / "report.md"
    argv = ["--logdir", str(tmp_path), "--arm", "a", "--arm", "b=--no-fused-adam"]
    assert learning_check.main([*argv, "--compare-only", "--out", str(out)]) == 0
    text = out.read_text()
    assert f"**Verdict: learning is {verdict}.**" in text
    assert "--no-fused-adam" in text and text.strip() == capsys.readouterr().out.strip()


def test_missing_or_short_runs_exit_with_one_line(tmp_path: Path) -> None:
    _write(tmp_path, "a", BASE)
    with pytest.raises(SystemExit, match="seed_0/progress.csv is missing"):
        learning_check.main(
            ["--logdir", str(tmp_path), "--arm", "a", "--arm", "b", "--compare-only"]
        )
    with pytest.raises(SystemExit, match="ends at 20000, not 30000"):
        argv = ["--logdir", str(tmp_path), "--arm", "a", "--arm", "a2", "--compare-only"]
        _write(tmp_path, "a2", BASE)
        learning_check.main([*argv, "--total-steps", "30000"])


def test_unknown_commit_exits_with_one_line(tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="no worktree of 'nosuchcommit'"):
        learning_check.code_dir(learning_check.parse_arm("x@nosuchcommit"))
    with pytest.raises(SystemExit, match="bad --arm"):
        learning_check.parse_arm("@abc")
