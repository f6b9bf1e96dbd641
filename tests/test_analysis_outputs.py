"""The analysis package's outputs, byte for byte, and what it says of a campaign in flight.

``tests/fixtures/analysis/mini`` is a small committed campaign (synthetic runs: two tasks,
Beta-OMT, TanhNormal and Normal, a ``no_clip`` ablation with a diverged seed, and one run in
flight outside the manifest). ``tests/fixtures/analysis/expected`` holds what ``plot.py``
writes for it (``--bootstrap-reps 200 --formats
png``), the PNGs included (byte-stable on one machine kind and library set), and the two
summary blocks of ``python -m analysis.summarize``. Then a partial campaign like
``results/ant1m``: a 10⁶-style group in flight, a group not started, Fig. 2's baseline cut to the
ablations' horizon, a resume from a snapshot and a cell whose runs differ in settings.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import plot
from analysis import readme as blocks
from analysis.collect import main as collect_main
from analysis.groups import layout
from tests.helpers import ROOT

FIXTURE = ROOT / "tests" / "fixtures" / "analysis"
MINI = FIXTURE / "mini"
EXPECTED = FIXTURE / "expected"
SUMMARIES = ("groups_block.md", "readme_block.md")


def test_plot_outputs_match_the_committed_fixture(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every file of ``expected/`` (tables, aggregates, claims, notes, PNGs) comes out the same."""
    monkeypatch.chdir(ROOT)  # claims.md names the root as given
    root = MINI.relative_to(ROOT) / "runs"
    argv = ["--root", str(root), "--out", str(tmp_path), "--bootstrap-reps", "200"]
    assert plot.main([*argv, "--formats", "png"]) == 0
    names = sorted(p.name for p in EXPECTED.iterdir() if p.name not in SUMMARIES)
    assert {"table2.md", "claims.md", "notes.txt", "fig1_mujoco.png"} <= set(names)
    for name in names:
        assert (tmp_path / name).read_bytes() == (EXPECTED / name).read_bytes(), name


def test_summary_blocks_match_the_committed_fixture() -> None:
    """The groups' table with its cost lines, and the main README's block, of the fixture."""
    lay = layout(MINI)
    assert lay.tasks == ("Walker2d-v4", "Hopper-v4")  # the order of their last manifest group
    assert lay.variants[:3] == ("normal", "beta_omt", "tanh_normal")
    assert blocks.block(lay) + "\n" == (EXPECTED / "groups_block.md").read_text()
    text = blocks.readme_block(lay, MINI, EXPECTED, ROOT / "README.md")
    assert text + "\n" == (EXPECTED / "readme_block.md").read_text()


def test_collect_rewrites_the_hopper_precision_check(tmp_path: Path) -> None:
    """``python -m analysis.collect`` copies a tree's text files and writes the bf16 check,
    the same bytes as ``results/hopper/precision_check.md``."""
    hopper = ROOT / "results" / "hopper"
    assert collect_main([str(hopper / "runs"), str(tmp_path)]) == 0
    copied = sorted(p.relative_to(tmp_path / "runs") for p in (tmp_path / "runs").rglob("*.csv"))
    assert copied == sorted(p.relative_to(hopper / "runs") for p in hopper.rglob("*.csv"))
    check = (tmp_path / "precision_check.md").read_bytes()
    assert check == (hopper / "precision_check.md").read_bytes()


# ------------------------------------------------------------- a campaign in flight

HEADER = "env_step,update_step,epoch,wall_time_s,test_return_mean,test_return_std"
MANIFEST = """pinned = "0123456789abcdef0123456789abcdef01234567"
seeds = [0, 1, 2]

[[groups]]
tasks = ["Ant-v4"]
dists = ["beta_omt", "tanh_normal"]
flags = ["--total-steps", "60000"]

[[groups]]
tasks = ["Ant-v4"]
dists = ["beta_omt"]
ablations = ["no_clip", "softplus"]
flags = ["--total-steps", "30000"]
"""


def _run(runs: Path, variant: str, seed: int, last: int, total: int, **result: object) -> Path:
    """A run to env step ``last`` of ``total``; ``result.json`` where ``result`` is given."""
    d = runs / "Ant-v4" / variant / f"seed_{seed}"
    d.mkdir(parents=True)
    rows = [HEADER] + [
        f"{s},{s - 10000},{i},{100.0 * (i + 1)},{1000.0 - 10 * i + 50 * seed},5.0"
        for i, s in enumerate(range(10000, last + 1, 5000))
    ]
    (d / "progress.csv").write_text("\n".join(rows) + "\n")
    dist, _, abl = variant.partition("-")
    cfg = {"task": "Ant-v4", "dist": dist, "ablation": [abl] if abl else [], "seed": seed}
    cfg |= {"alpha": 0.2, "total_steps": total, "git_commit": "0123456789abcdef"}
    (d / "config.json").write_text(json.dumps(cfg))
    if result:
        final = float(rows[-1].split(",")[4])
        ended = {"seed": seed, "status": "finished", "reason": None, "last_step": last}
        ended |= {"final_return_mean": final, "final_env_step": last, "wall_time_s": 360.0}
        (d / "result.json").write_text(json.dumps({**ended, **result}))
    return d


@pytest.fixture
def ant_campaign(tmp_path: Path) -> Path:
    """Beta-OMT: 2 seeds ended at 6×10⁴ (seed 0 resumed from a snapshot), seed 2 at 4.5×10⁴;
    TanhNormal in flight at 4×10⁴, seed 2 with another α; no_clip ended at 3×10⁴; softplus
    not started."""
    folder = tmp_path / "ant"
    runs = folder / "runs"
    runs.mkdir(parents=True)
    (folder / "campaign.toml").write_text(MANIFEST)
    resume = [{"env_step": 25000, "buffer_size": 25000, "precision": "bf16"}]
    _run(runs, "beta_omt", 0, 60000, 60000, snapshot_resumes=resume)
    _run(runs, "beta_omt", 1, 60000, 60000, snapshot_resumes=[])
    _run(runs, "beta_omt", 2, 45000, 60000)
    for seed in range(3):
        d = _run(runs, "tanh_normal", seed, 40000, 60000)
        if seed == 2:
            cfg = json.loads((d / "config.json").read_text())
            (d / "config.json").write_text(json.dumps({**cfg, "alpha": 0.1}))
    for seed in range(2):
        _run(runs, "beta_omt-no_clip", seed, 30000, 30000, snapshot_resumes=[])
    return folder


def test_plot_on_a_campaign_in_flight(ant_campaign: Path, tmp_path: Path) -> None:
    """Exit 0; the groups not started and in flight are named; Fig. 2's baseline is the 6×10⁴
    group's first 3×10⁴ steps; the resume and the settings that differ are reported."""
    out = tmp_path / "figures"
    argv = ["--root", str(ant_campaign / "runs"), "--out", str(out), "--bootstrap-reps", "50"]
    assert plot.main([*argv, "--formats", "png"]) == 0
    notes = (out / "notes.txt").read_text()
    for expected in (
        "Ant-v4/beta_omt-softplus: not started (in campaign.toml, no runs under the root yet)",
        "Ant-v4/beta_omt: in flight, every seed at env_step 45000 or beyond",
        "Ant-v4/tanh_normal: runs differ in settings: --alpha 0.2 in seed_0, 0.1 in seed_2",
        "Ant-v4/beta_omt: seed 0 resumed from a snapshot at env_step 25000 (buffer refilled "
        "to 25000, snapshot in bf16)",
    ):
        assert expected in notes, (expected, notes)
    abl = (out / "table_ablation.md").read_text()
    assert "SAC-Beta-OMT: the first 3×10⁴ steps of its 6×10⁴ runs" in abl
    assert "(n=3, 30k)" in abl and "SAC-Beta-OMT: 3 first 3×10⁴" in abl
    assert "SAC-Beta-OMT-no_clip: 2 finished" in abl
    t2 = json.loads((out / "table2.json").read_text())["tasks"]["Ant-v4"]
    assert t2["beta_omt"]["ours"]["final_env_steps"] == [60000, 60000, 45000]
    assert t2["beta_omt"]["paper"] == {"mean": 5456.0, "two_std": 260.0}
    claims = json.loads((out / "claims.json").read_text())
    (omt,) = claims["claim2"]["across_tasks"]
    assert omt["statistic"] == "P(beta_omt > tanh_normal)" and omt["tasks"] == ["Ant-v4"]
    assert claims["claim1"]["verdict"] == "not checked"
    for name in ("fig1_Ant-v4.png", "fig1_mujoco.png", "fig2_ablation_Ant-v4.png"):
        assert (out / name).stat().st_size > 1000, name


def test_summary_of_a_campaign_in_flight(ant_campaign: Path, tmp_path: Path) -> None:
    """The groups' table names the group not started and those running; the main README's
    block shows where the long groups are."""
    lay = layout(ant_campaign)
    assert lay.variants == ("beta_omt", "tanh_normal", "beta_omt-no_clip", "beta_omt-softplus")
    table = blocks.block(lay)
    assert "| Ant-v4 | beta_omt-softplus | | | | not started |" in table
    assert "| Ant-v4 | tanh_normal | 0123456 |" in table and "| 40000 so far |" in table
    out = tmp_path / "figures"
    plot.main(["--root", str(lay.runs), "--out", str(out), "--no-aggregate", "--formats", "png"])
    text = blocks.readme_block(lay, ant_campaign, out, tmp_path / "README.md")
    assert text.startswith("**Ant-v4 at 6×10⁴ steps**, 3 seeds")
    assert "| Ant | running, at 4.5 × 10⁴ (5456) | running, at 4 × 10⁴ (5309) |" in text
    assert "![Fig. 2 at 3×10⁴ steps](figures/fig2_ablation_Ant-v4.png)" in text
    assert "None checked yet." in text


def test_cut_only_where_the_base_goes_further(ant_campaign: Path) -> None:
    """Fig. 2's base is cut to the ablations' horizon only where its runs go beyond it."""
    from analysis.ablation import ablation_runs
    from analysis.runs import PlotWarning, discover_runs, group_runs

    with pytest.warns(PlotWarning):
        grouped = group_runs(discover_runs(ant_campaign / "runs"))["Ant-v4"]
    runs, cut = ablation_runs(grouped, "beta_omt", ["beta_omt", "beta_omt-no_clip"])
    assert cut == 30000 and [r.final_step for r in runs["beta_omt"]] == [30000] * 3
    assert {r.status for r in runs["beta_omt"]} == {"first 3×10⁴"}
    assert [r.final_step for r in grouped["beta_omt"]] == [60000, 60000, 45000]  # not changed
    runs, cut = ablation_runs(grouped, "beta_omt", ["beta_omt"])
    assert cut is None and runs["beta_omt"] == grouped["beta_omt"]
