"""Tests of plot.py and the analysis package: Fig. 1/Fig. 2 files, Table 2 numbers, rliable
aggregates, claims, robustness.

All data are synthetic ``progress.csv`` files with known means and stds, written
to ``tmp_path`` in the output layout of ``mujoco_sac.py``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from analysis.ablation import group_title
from analysis.aggregates import aggregate_markdown, aggregate_statistics
from analysis.claims import (
    BOUNDED_DISTS,
    CLAIM_RULES,
    CONTRADICTED,
    NOT_CHECKED,
    SUPPORTED,
    UNDECIDED,
    claim_alike,
    claim_competitive,
    claim_normal_fails,
    combine_verdicts,
    seed_scores,
    verdict_alike,
    verdict_better,
    verdict_competitive,
)
from analysis.curves import (
    DEFAULT_DDOF,
    aggregate_curve,
    best_variants,
    final_cell,
    final_table,
    smooth,
    std,
)
from analysis.figures import curve_label, draw_panel, figure_note
from analysis.fmt import fmt_horizon
from analysis.runs import discover_runs, group_runs
from analysis.tables import table2_json, table2_latex, table2_markdown

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

paper = importlib.import_module("paper_results")
plot = importlib.import_module("plot")  # the CLI
PROGRESS_COLUMNS = importlib.import_module("harness.io").PROGRESS_COLUMNS

HEADER = ",".join(PROGRESS_COLUMNS)
STEPS = list(range(10_000, 55_000, 5_000))  # 9 evaluations: 10k (after warm-up) .. 50k
OFFSETS = [-200.0, -100.0, 0.0, 100.0, 200.0]  # seeds 0..4: mean 0, std 141.42 (ddof=0)
SAMPLE_STD = math.sqrt(sum(o * o for o in OFFSETS) / (len(OFFSETS) - 1))
POP_STD = math.sqrt(sum(o * o for o in OFFSETS) / len(OFFSETS))

#: final mean of each variant on each task; bold (best) is known per row
FINAL = {
    "Ant-v4": {"beta_ad": 5000, "beta_omt": 5500, "normal": -3000, "tanh_normal": 5309},
    "HalfCheetah-v4": {
        "beta_ad": 8000,
        "beta_omt": 9000,
        "normal": -600,
        "tanh_normal": 12198,
    },
    "Hopper-v4": {"beta_ad": 3500, "beta_omt": 2900, "normal": 4, "tanh_normal": 3316},
    "Walker2d-v4": {
        "beta_ad": 4500,
        "beta_omt": 4400,
        "normal": -7,
        "tanh_normal": 4198,
    },
}
BEST = {"Ant-v4": "beta_omt", "HalfCheetah-v4": "tanh_normal", "Hopper-v4": "beta_ad"}
BEST["Walker2d-v4"] = "beta_ad"
ABLATION_FINAL = {
    "beta_omt": 5500,
    "beta_omt-no_clip": 1000,
    "beta_omt-non_concave": 4000,
    "beta_omt-softplus": 4500,
}


def write_run(
    root: Path,
    task: str,
    variant: str,
    seed: int,
    steps: list[int],
    returns: list[float],
    status: str | None = "finished",
) -> Path:
    """Write a run directory like mujoco_sac.py does (losses empty on the first row)."""
    run_dir = root / task / variant / f"seed_{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    lines = [HEADER]
    for i, (s, r) in enumerate(zip(steps, returns)):
        loss = "" if i == 0 else "0.5"
        lines.append(
            f"{s},{max(0, s - 10000)},{i},{i * 1.5},{r},12.0,1000.0,{loss},{loss},{loss},0.2,"
        )
    (run_dir / "progress.csv").write_text("\n".join(lines) + "\n")
    dist, _, abl = variant.partition("-")
    config = {
        "task": task,
        "dist": dist,
        "ablation": [abl] if abl else [],
        "seed": seed,
    }
    (run_dir / "config.json").write_text(json.dumps(config))
    if status is not None:
        result = {
            "status": status,
            "task": task,
            "variant": variant,
            "seed": seed,
            "final_return_mean": returns[-1],
            "final_env_step": steps[-1],
        }
        (run_dir / "result.json").write_text(json.dumps(result))
    return run_dir


def curve_for(final: float, seed: int, n: int = len(STEPS)) -> list[float]:
    """Linear ramp from 0 to ``final + OFFSETS[seed]`` over the first ``n`` steps."""
    end = final + OFFSETS[seed]
    return [end * (i + 1) / len(STEPS) for i in range(n)]


@pytest.fixture
def full_root(tmp_path: Path) -> Path:
    """Complete synthetic grid: 4 tasks x 4 dists x 5 seeds + the Ant-v4 ablation."""
    root = tmp_path / "experiments"
    for task, row in FINAL.items():
        for dist, final in row.items():
            for seed in range(5):
                write_run(root, task, dist, seed, STEPS, curve_for(final, seed))
    for variant, final in ABLATION_FINAL.items():
        if variant == "beta_omt":
            continue
        for seed in range(5):
            write_run(root, "Ant-v4", variant, seed, STEPS, curve_for(final, seed))
    return root


def args_for(root: Path, **kw: object) -> argparse.Namespace:
    argv = ["--root", str(root), "--bootstrap-reps", "200"]
    for k, v in kw.items():
        argv += [f"--{k.replace('_', '-')}", str(v)]
    return plot.build_parser().parse_args(argv)


# ------------------------------------------------------------------- smoothing


def test_smooth_centred_radius_one_shrinks_at_ends() -> None:
    y = np.array([0.0, 3.0, 6.0, 9.0, 30.0])
    expected = [1.5, 3.0, 6.0, 15.0, 19.5]
    np.testing.assert_allclose(smooth(y, 1), expected)
    np.testing.assert_allclose(smooth(y, 0), y)
    np.testing.assert_allclose(smooth([4.0], 1), [4.0])
    np.testing.assert_allclose(smooth([2.0, 4.0], 1), [3.0, 3.0])
    np.testing.assert_allclose(smooth(y, 2), [3.0, 4.5, 9.6, 12.0, 15.0])
    assert smooth([], 1).size == 0


# ---------------------------------------------------------------- aggregation


def test_aggregate_curve_aligns_seeds_and_uses_available_ones(tmp_path: Path) -> None:
    root = tmp_path / "r"
    write_run(root, "Ant-v4", "beta_omt-no_clip", 0, STEPS, [10.0] * 9)
    write_run(root, "Ant-v4", "beta_omt-no_clip", 1, STEPS, [20.0] * 9)
    write_run(root, "Ant-v4", "beta_omt-no_clip", 2, STEPS[:4], [60.0] * 4, "diverged")
    runs = group_runs(discover_runs(root))["Ant-v4"]["beta_omt-no_clip"]
    c = aggregate_curve(runs)
    np.testing.assert_array_equal(c.steps, STEPS)
    np.testing.assert_array_equal(c.n, [3] * 4 + [2] * 5)
    np.testing.assert_allclose(c.mean[:4], 30.0)
    np.testing.assert_allclose(c.mean[4:], 15.0)
    np.testing.assert_allclose(c.std[0], np.std([10, 20, 60]))  # default: ddof=0
    np.testing.assert_allclose(c.std[-1], np.std([10, 20]))
    np.testing.assert_allclose(aggregate_curve(runs, 1).std[0], np.std([10, 20, 60], ddof=1))
    assert c.seed_ends == {2: STEPS[3]}
    assert c.drop_step() == STEPS[4]
    label = curve_label("beta_omt-no_clip", c)
    assert "n=3" in label and "fewer from 30k" in label and "min 2" in label


def test_std_ddof_and_single_seed() -> None:
    assert std([1.0, 3.0], 1) == pytest.approx(math.sqrt(2.0))
    assert std([1.0, 3.0], 0) == pytest.approx(1.0)
    assert std([1.0, 3.0]) == pytest.approx(1.0)  # default: the paper's np.std
    assert math.isnan(std([1.0], 1))
    assert math.isnan(std([1.0], 0))  # one seed: no spread, either way


def test_default_std_is_the_papers_population_std(tmp_path: Path) -> None:
    """Default ddof=0 (np.std, the authors' plotter); --ddof 1 on request; both say so."""
    assert plot.build_parser().parse_args([]).ddof == 0
    assert plot.build_parser().parse_args(["--ddof", "1"]).ddof == 1
    root = tmp_path / "r"
    for seed, off in enumerate(OFFSETS):
        write_run(root, "Ant-v4", "beta_ad", seed, STEPS, [1000.0 + off] * len(STEPS))
    cell = final_table(group_runs(discover_runs(root)), paper.DISTS)["Ant-v4"]
    assert cell["beta_ad"].two_std == pytest.approx(2 * POP_STD)
    assert SAMPLE_STD / POP_STD == pytest.approx(1.118, abs=1e-3)
    for ddof, value, note in (
        (0, 2 * POP_STD, "population std (ddof=0, np.std: the convention of the paper's"),
        (1, 2 * SAMPLE_STD, "sample std (ddof=1), sqrt(n/(n-1)) times"),
    ):
        out = tmp_path / f"o{ddof}"
        argv = ["--root", str(root), "--out", str(out), "--no-aggregate", "--formats", "png"]
        extra = [] if ddof == 0 else ["--ddof", "1"]  # ddof 0: the default
        with pytest.warns(plot.PlotWarning):  # only Ant-v4/beta_ad: other panels left out
            plot.run(plot.build_parser().parse_args(argv + extra))
        t2 = json.loads((out / "table2.json").read_text())
        assert t2["ddof"] == ddof and note in t2["std"]
        ours = t2["tasks"]["Ant-v4"]["beta_ad"]["ours"]
        assert ours["two_std"] == pytest.approx(value)
        assert f"1000 ± {value:.0f}" in (out / "table2.md").read_text()
        assert note in (out / "table2.md").read_text()
        assert note in (out / "table2.tex").read_text()
    assert "ddof=0" in figure_note(0, 1) and "radius 1" in figure_note(0, 1)


# --------------------------------------------------------------------- Table 2


def test_table2_numbers_bold_and_seed_counts(full_root: Path) -> None:
    grouped = group_runs(discover_runs(full_root))
    table = final_table(grouped, paper.DISTS)
    for task, row in FINAL.items():
        for dist, final in row.items():
            cell = table[task][dist]
            assert cell.n == 5
            assert cell.min_step == STEPS[-1]
            assert cell.mean == pytest.approx(final)
            assert cell.two_std == pytest.approx(2 * POP_STD)
        assert best_variants(table[task]) == {BEST[task]}

    md = table2_markdown(table)
    two_std = f"{2 * POP_STD:.0f}"  # 283 (ddof=0; 316 with ddof=1)
    assert two_std == "283"
    lines = {ln.split("|")[1].strip(): ln for ln in md.splitlines() if ln.startswith("| ")}
    for task, row in FINAL.items():
        cells = [c.strip() for c in lines[task].strip().strip("|").split("|")]
        assert cells[0] == task
        for j, dist in enumerate(paper.DISTS):
            ours, theirs = cells[1 + 2 * j], cells[2 + 2 * j]
            value = f"{row[dist]} ± {two_std}"
            if dist == BEST[task]:
                assert ours == f"**{value}** (n=5, 50k)"
            else:
                assert ours == f"{value} (n=5, 50k)"
            p = paper.TABLE2[task][dist]
            pv = f"{p.mean:.0f} ± {p.two_std:.0f}"
            assert theirs == (f"**{pv}**" if paper.TABLE2_BOLD[task] == dist else pv)
    assert "population std (ddof=0" in md
    assert "5456 ± 260" in md and "12198 ± 1054" in md and "-3000 ± 3" in md

    tex = table2_latex(table)
    assert r"$\mathbf{5500} \pm \mathbf{283}$" in tex  # Ant-v4, beta_omt ours
    assert r"$\mathbf{5456} \pm \mathbf{260}$" in tex  # Ant-v4, beta_omt paper
    assert r"$5000 \pm 283$ {\scriptsize (5, 50k)}" in tex

    table1 = final_table(grouped, paper.DISTS, ddof=1)
    assert table1["Ant-v4"]["beta_ad"].two_std == pytest.approx(2 * SAMPLE_STD)


def test_table2_counts_partial_cells(tmp_path: Path) -> None:
    root = tmp_path / "r"
    write_run(root, "Hopper-v4", "beta_ad", 0, STEPS, [1.0] * 8 + [100.0])
    write_run(root, "Hopper-v4", "beta_ad", 1, STEPS[:5], [300.0] * 5, status=None)
    with pytest.warns(plot.PlotWarning, match="unfinished"):
        grouped = group_runs(discover_runs(root))
    cell = final_table(grouped, paper.DISTS)["Hopper-v4"]["beta_ad"]
    assert (cell.n, cell.min_step, cell.mean) == (2, STEPS[4], 200.0)
    assert cell.statuses == ["finished", "unfinished"]
    md = table2_markdown({"Hopper-v4": {"beta_ad": cell}})
    assert f"**200 ± {2 * np.std([100, 300]):.0f}** (n=2, 30k)" in md
    one = final_cell(grouped["Hopper-v4"]["beta_ad"][:1])
    assert "100 ± -" in table2_markdown({"Hopper-v4": {"beta_ad": one}})


# ---------------------------------------------------------------- aggregates


def test_aggregate_statistics_normalised_and_reproducible(full_root: Path) -> None:
    table = final_table(group_runs(discover_runs(full_root)), paper.DISTS)
    agg = aggregate_statistics(table, reps=200, seed=3)
    tn = agg["variants"]["tanh_normal"]
    # tanh_normal finals average to the paper's normaliser on every task
    assert tn["mean"]["point"] == pytest.approx(
        np.mean([(f + o) / f for f in (5309, 12198, 3316, 4198) for o in OFFSETS])
    )
    assert tn["tasks"] == list(paper.TASKS) and tn["runs_per_task"] == 5
    for v in paper.DISTS:
        e = agg["variants"][v]
        for m in ("iqm", "mean"):
            lo, hi = e[m]["ci"]
            assert lo <= e[m]["point"] <= hi
    poi = agg["probability_of_improvement"]
    assert set(poi) == {"P(beta_ad > tanh_normal)", "P(beta_omt > tanh_normal)"}
    assert 0.0 <= poi["P(beta_ad > tanh_normal)"]["point"] <= 1.0
    state = np.random.get_state()[1].copy()
    again = aggregate_statistics(table, reps=200, seed=3)
    assert again == agg
    np.testing.assert_array_equal(np.random.get_state()[1], state)  # global RNG restored
    md = aggregate_markdown(agg)
    assert "IQM" in md and "SAC-TanhNormal final return" in md


def test_aggregate_warns_and_skips_with_too_few_seeds(tmp_path: Path) -> None:
    root = tmp_path / "r"
    write_run(root, "Ant-v4", "beta_ad", 0, STEPS, [1.0] * 9)
    write_run(root, "Ant-v4", "tanh_normal", 0, STEPS, [1.0] * 9)
    write_run(root, "Ant-v4", "tanh_normal", 1, STEPS, [2.0] * 9)
    table = final_table(group_runs(discover_runs(root)), paper.DISTS)
    with pytest.warns(plot.PlotWarning) as rec:
        agg = aggregate_statistics(table, reps=50)
    text = " ".join(str(w.message) for w in rec)
    assert "beta_ad has no paper task" in text and "only 1 task" in text
    assert set(agg["variants"]) == {"tanh_normal"}
    assert agg["probability_of_improvement"] == {}


# -------------------------------------------------------------- end to end


FIGURES = [f"fig1_{t}" for t in paper.TASKS] + ["fig1_mujoco", "fig2_ablation_Ant-v4"]


def test_cli_writes_every_file(full_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "figs"
    proc = subprocess.run(
        [
            sys.executable,
            str(REPO / "plot.py"),
            "--root",
            str(full_root),
            "--out",
            str(out),
            "--bootstrap-reps",
            "100",
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert "warning" not in proc.stderr.lower(), proc.stderr
    for stem in FIGURES:
        for ext in ("png", "pdf"):
            path = out / f"{stem}.{ext}"
            assert path.is_file() and path.stat().st_size > 1000, path
    assert (out / "fig1_mujoco.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "fig1_mujoco.pdf").read_bytes()[:5] == b"%PDF-"
    for name in (
        "table2.md",
        "table2.tex",
        "table2.json",
        "table_ablation.md",
        "table_ablation.tex",
        "aggregate.md",
        "aggregate.json",
        "notes.txt",
    ):
        assert (out / name).is_file(), name
    t2 = json.loads((out / "table2.json").read_text())
    cell = t2["tasks"]["Walker2d-v4"]["beta_ad"]
    assert cell["ours"]["n_seeds"] == 5 and cell["bold"] is True
    assert cell["ours"]["two_std"] == pytest.approx(2 * POP_STD)
    assert cell["paper"] == {"mean": 4523.0, "two_std": 409.0}
    abl = (out / "table_ablation.md").read_text()
    assert "**5500 ± 283** (n=5, 50k)" in abl and "1000 ± 283 (n=5, 50k)" in abl
    assert "population std (ddof=0" in (out / "table_ablation.tex").read_text()
    agg = json.loads((out / "aggregate.json").read_text())
    assert agg["bootstrap"]["reps"] == 100
    assert "Table 2" in proc.stdout


def test_partial_missing_malformed_runs_warn_but_do_not_crash(tmp_path: Path) -> None:
    root = tmp_path / "experiments"
    for seed in range(3):
        write_run(root, "Hopper-v4", "beta_ad", seed, STEPS, curve_for(3000, seed))
        write_run(root, "Ant-v4", "beta_omt", seed, STEPS, curve_for(5000, seed))
    # ablation: seed 0 died at 30k (diverged), seed 1 is still running (no result.json)
    write_run(root, "Ant-v4", "beta_omt-no_clip", 0, STEPS[:5], [1.0] * 5, "diverged")
    write_run(root, "Ant-v4", "beta_omt-no_clip", 1, STEPS[:7], [2.0] * 7, status=None)
    write_run(root, "Ant-v4", "beta_omt-no_clip", 2, STEPS, [3.0] * 9)
    # malformed: wrong header, a bad middle row, binary garbage, header only
    bad = write_run(root, "Hopper-v4", "beta_omt", 0, STEPS, [1.0] * 9)
    (bad / "progress.csv").write_text("step,return\n1,2\n")
    bad = write_run(root, "Hopper-v4", "beta_omt", 1, STEPS, [1.0] * 9)
    text = (bad / "progress.csv").read_text().splitlines()
    text[3] = "15000,xx,1"
    (bad / "progress.csv").write_text("\n".join(text) + "\n")
    bad = write_run(root, "Hopper-v4", "beta_omt", 2, STEPS, [1.0] * 9)
    (bad / "progress.csv").write_bytes(b"\xff\xfe\x00garbage")
    bad = write_run(root, "Hopper-v4", "normal", 0, STEPS, [1.0] * 9)
    (bad / "progress.csv").write_text(HEADER + "\n")
    # truncated last line: kept, the broken row dropped
    trunc = write_run(root, "Hopper-v4", "tanh_normal", 0, STEPS, [7.0] * 9)
    with open(trunc / "progress.csv", "a") as fh:
        fh.write("55000,45000,9,1")
    # a seed directory without progress.csv, and a broken result.json
    (root / "Hopper-v4" / "tanh_normal" / "seed_1").mkdir(parents=True)
    broken = write_run(root, "Hopper-v4", "tanh_normal", 2, STEPS, [9.0] * 9)
    (broken / "result.json").write_text("{not json")

    args = args_for(root, out=tmp_path / "out")
    with pytest.warns(plot.PlotWarning) as rec:
        written = plot.run(args)
    messages = "\n".join(str(w.message) for w in rec)
    for expected in (
        "Hopper-v4/beta_omt/seed_0: malformed progress.csv (header lacks env_step",
        "Hopper-v4/beta_omt/seed_1: malformed progress.csv (data row 3",
        "Hopper-v4/beta_omt/seed_2: malformed progress.csv",
        "Hopper-v4/normal/seed_0: progress.csv has no evaluations yet",
        "Hopper-v4/tanh_normal/seed_0: dropped a truncated last row",
        "Hopper-v4/tanh_normal/seed_1: no progress.csv",
        "Hopper-v4/tanh_normal/seed_2: unreadable result.json",
        "Ant-v4/beta_omt-no_clip/seed_1: unfinished (no result.json): used up to env_step 40000",
        "Fig. 1: no runs for HalfCheetah-v4, Walker2d-v4",
    ):
        assert expected in messages, (expected, messages)
    out = tmp_path / "out"
    for stem in [
        "fig1_Ant-v4",
        "fig1_Hopper-v4",
        "fig1_mujoco",
        "fig2_ablation_Ant-v4",
    ]:
        for ext in ("png", "pdf"):
            assert out / f"{stem}.{ext}" in written
            assert (out / f"{stem}.{ext}").stat().st_size > 1000
    assert not (out / "fig1_Walker2d-v4.png").exists()
    t2 = json.loads((out / "table2.json").read_text())["tasks"]
    assert t2["Hopper-v4"]["beta_omt"]["ours"] is None  # all three seeds malformed
    tn = t2["Hopper-v4"]["tanh_normal"]["ours"]
    assert tn["n_seeds"] == 2 and tn["final_env_steps"] == [50000, 50000]
    assert tn["statuses"] == ["finished", "unfinished"]
    abl = (out / "table_ablation.md").read_text()
    assert "2 ± 2 (n=3, 30k)" in abl  # mean(1, 2, 3) = 2, 2 * std = 1.63
    assert "1 diverged, 1 finished, 1 unfinished" in abl
    notes = (out / "notes.txt").read_text()
    assert "seed 0 ends at env_step 30000" in notes

    # the same through the CLI: rc 0, warnings on stderr and in notes.txt
    proc = run_plot(root)
    assert proc.returncode == 0, proc.stderr
    assert "plot.py: warning: Hopper-v4/beta_omt/seed_0: malformed" in proc.stderr
    assert "warning: " in (root / "figures" / "notes.txt").read_text()


def run_plot(root: Path, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """``plot.py --root ROOT --no-aggregate`` in a subprocess (text output)."""
    cmd = [sys.executable, str(REPO / "plot.py"), "--root", str(root), "--no-aggregate"]
    return subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=120, cwd=cwd)


def test_missing_or_empty_root_does_not_crash(tmp_path: Path) -> None:
    with pytest.warns(plot.PlotWarning) as rec:
        plot.run(args_for(tmp_path / "nope", out=tmp_path / "o1"))
    assert any("does not exist" in str(w.message) for w in rec)
    (tmp_path / "empty" / "logs").mkdir(parents=True)
    with pytest.warns(plot.PlotWarning) as rec:
        plot.run(args_for(tmp_path / "empty"))
    messages = [str(w.message) for w in rec]
    assert any(m.startswith("no runs with a usable progress.csv") for m in messages)
    assert "Fig. 1: no runs of beta_ad/beta_omt/normal/tanh_normal: skipped" in messages
    md = (tmp_path / "empty" / "figures" / "table2.md").read_text()
    assert "5068 ± 940" in md and "—" in md  # paper numbers still shown
    assert plot.main(["--root", str(tmp_path / "empty"), "--no-aggregate"]) == 0


@pytest.mark.parametrize("kind", ["missing", "file"])
def test_cli_root_not_a_directory_exits_2_with_one_line(tmp_path: Path, kind: str) -> None:
    """A ``--root`` that does not exist (or is a file) is bad input: exit 2, one stderr line,
    nothing written (the data problems of an existing root stay warnings with exit 0)."""
    root = tmp_path / "nope"
    if kind == "file":
        root.write_text("not a run tree\n")
    proc = run_plot(root, cwd=tmp_path)
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("plot.py: error: --root "), proc.stderr
    assert str(root) in lines[0]
    assert ("not a directory" if kind == "file" else "no such directory") in lines[0]
    assert not (root / "figures").exists() and sorted(tmp_path.iterdir()) == (
        [root] if kind == "file" else []
    )
    assert plot.main(["--root", str(root), "--bootstrap-reps", "10"]) == 2


def test_group_title_names_the_paper_ablation_or_other_variants() -> None:
    ablation = ["beta_omt", "beta_omt-no_clip", "beta_omt-softplus"]
    assert group_title("Ant-v4", "beta_omt", ablation) == (
        "Ablation of SAC-Beta-OMT on Ant-v4 (Fig. 2)"
    )
    assert group_title("Hopper-v4", "beta_omt", ["beta_omt", "beta_omt-bf16"]) == (
        "Variants of SAC-Beta-OMT on Hopper-v4"
    )


# ------------------------------------------------------------ the paper's claims

REPS = 200  # bootstrap reps in the claim tests (fast; the CLI default is 2000)
#: interleaved, equally spread scores: P(X > Y) = 0.4875 for 40 seeds each, CI inside [0.25, 0.75]
SAME_X = [float(2 * i) for i in range(40)]
SAME_Y = [float(2 * i + 1) for i in range(40)]
#: 3 seeds each with a huge spread and overlap: P(X > Y) = 6/9, CI reaches 0.5 and beyond
WIDE_X = [0.0, 1000.0, 2000.0]
WIDE_Y = [-500.0, 500.0, 1500.0]
HIGH = [5000.0, 5100.0, 5200.0, 5300.0, 5400.0]
LOW = [-10.0, -5.0, 0.0, 5.0, 10.0]


def test_claim_rules_on_intervals() -> None:
    S, C, U = SUPPORTED, CONTRADICTED, UNDECIDED
    assert [verdict_alike(ci) for ci in [(0.3, 0.7), (0.25, 0.75), (0.5, 0.5)]] == [S] * 3
    assert [verdict_alike(ci) for ci in [(0.0, 0.49), (0.51, 1.0), (1.0, 1.0)]] == [C] * 3
    assert [verdict_alike(ci) for ci in [(0.2, 0.7), (0.3, 0.8), (0.0, 1.0)]] == [U] * 3
    assert [verdict_competitive(ci) for ci in [(0.25, 0.5), (0.6, 1.0)]] == [S] * 2
    assert [verdict_competitive(ci) for ci in [(0.0, 0.49), (0.3, 0.4)]] == [C] * 2
    assert verdict_competitive((0.1, 0.9)) == U
    assert verdict_better((0.51, 1.0)) == S and verdict_better((0.5, 1.0)) == U
    assert verdict_better((0.0, 0.49)) == C and verdict_better((0.2, 0.8)) == U
    assert combine_verdicts([S, S]) == S and combine_verdicts([S, U]) == U
    assert combine_verdicts([S, C, U]) == C and combine_verdicts([]) == NOT_CHECKED
    assert combine_verdicts([S, NOT_CHECKED]) == S


def test_claim1_alike_supported_contradicted_undecided() -> None:
    r = claim_alike({"Hopper-v4": SAME_X}, {"Hopper-v4": SAME_Y}, REPS)
    (c,) = r.across
    assert c.point == pytest.approx(0.4875) and 0.25 <= c.ci[0] <= 0.5 <= c.ci[1] <= 0.75
    assert r.verdict == SUPPORTED and r.task_verdicts == {"Hopper-v4": SUPPORTED}
    r = claim_alike({"Ant-v4": HIGH, "Hopper-v4": HIGH}, {"Ant-v4": LOW, "Hopper-v4": LOW}, REPS)
    assert r.across[0].point == 1.0 and r.across[0].ci == (1.0, 1.0)
    assert r.across[0].tasks == ("Ant-v4", "Hopper-v4") and r.verdict == CONTRADICTED
    r = claim_alike({"Hopper-v4": WIDE_X}, {"Hopper-v4": WIDE_Y}, REPS)
    lo, hi = r.across[0].ci
    assert r.across[0].point == pytest.approx(6 / 9) and lo <= 0.5 <= hi and hi > 0.75
    assert r.verdict == UNDECIDED
    # a missing variant, or a single seed: not checked, and said so
    r = claim_alike({"Hopper-v4": HIGH}, {}, REPS)
    assert r.verdict == NOT_CHECKED and r.skipped
    r = claim_alike({"Hopper-v4": HIGH}, {"Hopper-v4": [1.0]}, REPS)
    assert r.verdict == NOT_CHECKED and "beta_omt 1" in r.skipped[0]


def test_claim2_competitive_supported_contradicted_undecided() -> None:
    t = "Walker2d-v4"
    r = claim_competitive({t: SAME_X}, {t: SAME_Y}, {t: SAME_Y}, REPS)
    assert [c.verdict for c in r.across] == [SUPPORTED] * 2 and r.verdict == SUPPORTED
    r = claim_competitive({t: HIGH}, {t: HIGH}, {t: LOW}, REPS)  # Beta far better
    assert r.verdict == SUPPORTED
    far_below = [x - 1000.0 for x in LOW]
    r = claim_competitive({t: far_below}, {t: SAME_X}, {t: SAME_Y}, REPS)  # AD clearly worse
    assert [c.verdict for c in r.across] == [CONTRADICTED, SUPPORTED]
    assert r.verdict == CONTRADICTED
    r = claim_competitive({t: WIDE_Y}, {t: WIDE_Y}, {t: WIDE_X}, REPS)
    lo, hi = r.across[0].ci
    assert r.across[0].point == pytest.approx(3 / 9) and lo < 0.25 and hi >= 0.5
    assert r.verdict == UNDECIDED
    r = claim_competitive({t: SAME_X}, {}, {t: SAME_Y}, REPS)  # one Beta variant only
    assert [c.key for c in r.across] == ["P(beta_ad > tanh_normal)"]
    assert r.verdict == SUPPORTED and any("beta_omt" in s for s in r.skipped)


def test_claim3_normal_fails_supported_contradicted_undecided() -> None:
    tasks = ("Ant-v4", "Hopper-v4")
    high = {t: HIGH for t in tasks}
    bounded = {v: high for v in BOUNDED_DISTS}
    r = claim_normal_fails(bounded, {t: LOW for t in tasks}, REPS)
    assert r.task_verdicts == {t: SUPPORTED for t in tasks} and r.verdict == SUPPORTED
    assert sum(len(cs) for cs in r.per_task.values()) == 6 and len(r.across) == 3
    # Normal clearly better than beta_omt on Hopper-v4: contradicted there, and overall
    bounded2 = {**bounded, "beta_omt": {"Ant-v4": HIGH, "Hopper-v4": LOW}}
    r = claim_normal_fails(bounded2, {"Ant-v4": LOW, "Hopper-v4": HIGH}, REPS)
    assert r.task_verdicts["Hopper-v4"] == CONTRADICTED and r.verdict == CONTRADICTED
    # 3 seeds with a huge spread on Hopper-v4: undecided there, so undecided overall
    bounded3 = {v: {"Ant-v4": HIGH, "Hopper-v4": WIDE_X} for v in BOUNDED_DISTS}
    r = claim_normal_fails(bounded3, {"Ant-v4": LOW, "Hopper-v4": WIDE_Y}, REPS)
    assert r.task_verdicts == {"Ant-v4": SUPPORTED, "Hopper-v4": UNDECIDED}
    assert r.verdict == UNDECIDED
    assert claim_normal_fails({}, {"Ant-v4": LOW}, REPS).verdict == NOT_CHECKED


def test_claim_poi_matches_aggregate_statistics(full_root: Path) -> None:
    """The same rliable P, bootstrap and seed as aggregate.md (P is invariant to the
    per-task normalisation of the aggregates)."""
    table = final_table(group_runs(discover_runs(full_root)), paper.DISTS)
    agg = aggregate_statistics(table, REPS, 3, variants=())["probability_of_improvement"]
    sc = {v: seed_scores(table, v) for v in ("beta_ad", "beta_omt", "tanh_normal")}
    claim2 = claim_competitive(sc["beta_ad"], sc["beta_omt"], sc["tanh_normal"], REPS, 3)
    for c in claim2.across:
        assert c.point == pytest.approx(agg[c.key]["point"])
        assert list(c.ci) == pytest.approx(agg[c.key]["ci"])


def test_horizon_format_and_short_curve_label(tmp_path: Path) -> None:
    assert [fmt_horizon(s) for s in (15_000, 100_000, 50_000, 10**6)] == [
        "1.5×10⁴",
        "10⁵",
        "5×10⁴",
        "10⁶",
    ]
    assert fmt_horizon(15_000, latex=True) == r"$1.5\times10^{4}$"
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = tmp_path / "r"
    for seed in range(3):
        write_run(root, "Ant-v4", "beta_ad", seed, STEPS, curve_for(5000, seed))
        write_run(root, "Ant-v4", "normal", seed, STEPS[:2], [-3000.0, -2998.0 + seed])
    grouped = group_runs(discover_runs(root))
    fig, ax = plt.subplots()
    notes = draw_panel(ax, "Ant-v4", grouped["Ant-v4"], paper.DISTS)
    labels = ax.get_legend_handles_labels()[1]
    lines = {line.get_label(): line.get_ydata() for line in ax.get_lines()}
    plt.close(fig)
    assert labels == ["SAC-Beta-AD (n=3)", "SAC-Normal (n=3; to 1.5×10⁴)"]
    # two evaluations, shorter than the radius-1 window: drawn as measured, not averaged
    np.testing.assert_allclose(lines["SAC-Normal (n=3; to 1.5×10⁴)"], [-3000.0, -2997.0])
    ad = aggregate_curve(grouped["Ant-v4"]["beta_ad"], DEFAULT_DDOF)
    np.testing.assert_allclose(lines["SAC-Beta-AD (n=3)"], smooth(ad.mean, 1))
    assert any("normal: runs to env_step 15000" in n for n in notes)
    table = final_table(grouped, paper.DISTS)
    md = table2_markdown(table)
    assert "| SAC-Beta-AD (5×10⁴) | SAC-Beta-AD (paper, 10⁶) |" in md
    assert "| SAC-Normal (1.5×10⁴) | SAC-Normal (paper, 10⁶) |" in md
    assert r"ours ($1.5\times10^{4}$) & paper ($10^{6}$)" in table2_latex(table)
    assert table2_json(table, 0)["horizons"] == {"beta_ad": 50_000, "normal": 15_000}


def test_cli_writes_claims_md_with_rules_verdicts_and_horizons(tmp_path: Path) -> None:
    root = tmp_path / "runs"
    for task in ("Ant-v4", "Hopper-v4"):
        for seed in range(5):
            for dist, final in (("beta_ad", 3000), ("beta_omt", 3000), ("tanh_normal", 9000)):
                write_run(root, task, dist, seed, STEPS, curve_for(final, seed))
            # Normal: a shorter horizon, 1.5e4 steps; seed 4 diverged
            status = "diverged" if seed == 4 else "finished"
            write_run(root, task, "normal", seed, STEPS[:2], [1.0, 3.0 + seed], status)
    out = tmp_path / "out"
    cmd = [sys.executable, str(REPO / "plot.py"), "--root", str(root), "--out", str(out)]
    cmd += ["--bootstrap-reps", "50", "--formats", "png"]
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    md = (out / "claims.md").read_text()
    assert CLAIM_RULES.rstrip("\n") in md and "50 reps, seed 0" in md
    sections = md.split("## Claim ")[1:]
    verdicts = [s.split("**Verdict: ")[1].split("**")[0] for s in sections]
    # AD == OMT with 5 seeds each: CI contains 0.5 but is wide; TanhNormal far better
    assert verdicts == [UNDECIDED, CONTRADICTED, SUPPORTED]
    assert "normal 5 seeds @ 1.5×10⁴; 1 diverged" in md
    assert "beta_ad 5 seeds/task @ 5×10⁴; normal 5 seeds/task @ 1.5×10⁴; 2 diverged" in md
    assert "Runs in the table: 40, of which 2 diverged" in md
    normal_runs = "(normal 5 seeds @ 1.5×10⁴; 1 diverged)"
    assert f"Ant-v4: SAC-Normal mean final return 5.0 {normal_runs} is outside" in md
    assert f"Hopper-v4: SAC-Normal mean final return 5.0 {normal_runs} is inside" in md
    js = json.loads((out / "claims.json").read_text())
    assert [js[f"claim{i}"]["verdict"] for i in (1, 2, 3)] == verdicts
    assert "| SAC-Normal (1.5×10⁴) | SAC-Normal (paper, 10⁶) |" in (out / "table2.md").read_text()
    assert "normal: runs to env_step 15000" in (out / "notes.txt").read_text()
    assert (out / "fig1_mujoco.png").stat().st_size > 1000
    # --no-aggregate: claims.md still written, with the rules, and says why nothing was checked
    with pytest.warns(plot.PlotWarning) as rec:
        argv = ["--root", str(root), "--out", str(tmp_path / "o2"), "--no-aggregate"]
        plot.run(plot.build_parser().parse_args(argv + ["--formats", "png"]))
    assert any("claims: not checked" in str(w.message) for w in rec)
    md2 = (tmp_path / "o2" / "claims.md").read_text()
    assert CLAIM_RULES.rstrip("\n") in md2 and "--no-aggregate" in md2
    assert md2.count("**Verdict: not checked**") == 3 and "is inside" in md2


def test_docs_claims_quotes_the_rules() -> None:
    doc = (REPO / "docs" / "claims.md").read_text(encoding="utf-8")
    assert CLAIM_RULES.rstrip("\n") in doc
    assert "claims.md" in (REPO / "docs" / "sweep.md").read_text(encoding="utf-8")
