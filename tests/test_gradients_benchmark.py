"""``benchmarks/gradients.py --quick``: the report's tables and the claims made from them.

Timings are only checked for presence; accuracy and unbiasedness are checked with tolerances
(the full run's numbers are in docs/gradients.md).
"""

from __future__ import annotations

import csv
import importlib.util
import sys
from pathlib import Path

import pytest

pytest.importorskip("tensorflow_probability")

ROOT = Path(__file__).resolve().parent.parent


def _load_benchmark():
    spec = importlib.util.spec_from_file_location(
        "gradients_bench", ROOT / "benchmarks" / "gradients.py"
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def _rows(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        return list(reader.fieldnames or []), list(reader)


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, Path]:
    bench = _load_benchmark()
    out = tmp_path_factory.mktemp("gradients")
    assert bench.main(["--quick", "--out", str(out)]) == 0
    return bench, out


def test_accuracy_table(report: tuple[object, Path]) -> None:
    bench, out = report
    cols, rows = _rows(out / "accuracy.csv")
    assert cols == bench.ACCURACY_COLUMNS
    by = {r["estimator"]: r for r in rows}
    assert set(by) == set(bench.ESTIMATORS)
    for r in rows:
        assert int(r["n"]) > 0
    # AD estimators: exact up to float32 (torch: float64 inside) / TF's float32 kernel.
    assert float(by["torch_ad"]["max_rel_err"]) < 1e-6
    assert float(by["tfp_ad"]["max_rel_err"]) < 1e-4
    # OMT: an approximation of the Beta-CDF derivative; accurate in the median.
    assert float(by["omt"]["median_rel_err"]) < 1e-5
    assert float(by["omt"]["max_rel_err"]) < 5e-3


def test_mc_gradients_are_unbiased(report: tuple[object, Path]) -> None:
    bench, out = report
    cols, rows = _rows(out / "unbiasedness.csv")
    assert cols == bench.MC_COLUMNS
    assert {r["estimator"] for r in rows} == set(bench.ESTIMATORS)
    assert {(r["f"], r["wrt"]) for r in rows} == {(f, w) for f in ("z^2", "log z") for w in "ab"}
    for r in rows:
        assert abs(float(r["z_score"])) < 4, r
        assert float(r["per_sample_var"]) > 0 and float(r["std_err"]) > 0


def test_timing_table_and_markdown(report: tuple[object, Path]) -> None:
    bench, out = report
    cols, rows = _rows(out / "timing.csv")
    assert cols == bench.TIMING_COLUMNS
    timed = {(r["estimator"], r["what"]) for r in rows}
    for est in bench.ESTIMATORS:
        assert (est, "rsample+backward") in timed
    assert all(float(r["median_ms"]) > 0 for r in rows)
    md = (out / "gradients.md").read_text()
    for title in ("Per-sample relative error", "Monte-Carlo gradients", "Time per call"):
        assert title in md
    for columns in (bench.ACCURACY_COLUMNS, bench.MC_COLUMNS, bench.TIMING_COLUMNS):
        assert "| " + " | ".join(columns) + " |" in md
