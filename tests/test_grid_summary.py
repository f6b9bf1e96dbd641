"""``python -m analysis.summarize``: the groups' rows, the 10⁶ projection, the README blocks
(:mod:`analysis.groups`, :mod:`analysis.readme`), on a campaign laid out as the grid's."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from analysis import readme as blocks
from analysis import summarize
from analysis.groups import costs, group_row, layout, projected_hours
from tests.helpers import ROOT

GRID_MANIFEST = ROOT / "results" / "grid100k" / "campaign.toml"


def _grid(folder: Path) -> Path:
    """A campaign folder with the grid's manifest (16 groups, seeds 0-4)."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(GRID_MANIFEST, folder / "campaign.toml")
    return folder


def _run_dir(
    root: Path, task: str, variant: str, seed: int, steps: list[int], walls: list[float] = ()
) -> Path:
    d = root / task / variant / f"seed_{seed}"
    d.mkdir(parents=True)
    machine = {"cpu_model": "AMD EPYC", "cpu_capability": "AVX2"}
    total = 15000 if variant == "normal" else 100000  # the grid's horizons
    cfg = {"git_commit": "abcdef0123", "machine": machine, "total_steps": total}
    (d / "config.json").write_text(json.dumps(cfg))
    walls = list(walls) or [s / 100 for s in steps]
    rows = ["env_step,update_step,wall_time_s"] + [
        f"{s},{max(s - 10000, 0)},{w}" for s, w in zip(steps, walls)
    ]
    (d / "progress.csv").write_text("\n".join(rows) + "\n")
    return d


def _finish(d: Path, seed: int, final: float, reason: str | None = None) -> None:
    result = {
        "seed": seed,
        "status": "diverged" if reason else "finished",
        "reason": reason,
        "last_step": 20000,
        "final_return_mean": final,
        "final_env_step": 20000,
        "wall_time_s": 7200.0 + seed,
    }
    (d / "result.json").write_text(json.dumps(result))


def test_rows(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    runs = _grid(tmp_path) / "runs"
    for seed in range(2):
        d = _run_dir(runs, "Hopper-v4", "beta_omt", seed, [10000, 15000, 20000])
        _finish(d, seed, 100.0 + seed, "non-finite loss" if seed == 1 else None)
        _run_dir(runs, "Ant-v4", "beta_ad", seed, [10000, 15000])
    assert summarize.main([str(tmp_path)]) == 0
    rows = {
        tuple(c.strip() for c in line.split("|")[1:3]): line
        for line in capsys.readouterr().out.splitlines()
    }
    done = rows[("Hopper-v4", "beta_omt")]
    assert "abcdef0" in done and "AMD EPYC (AVX2)" in done and "2.00 h" in done
    assert "2/2 diverged/finished" in done and "100.0, 101.0 | 100.5 |" in done
    assert "seed 1: non-finite loss at 20000" in done and done.endswith("at 20000 |  |")
    running = rows[("Ant-v4", "beta_ad")]
    assert "0/2 running" in running and "15000 so far" in running and "None" not in running
    assert "not started" in rows[("Walker2d-v4", "tanh_normal")]


def test_projection_median_rate(tmp_path: Path) -> None:
    """The median per-step rate after the first learning epoch, times the steps to 10⁶."""
    steps = [10000, 15000, 20000, 25000, 30000, 35000]
    # per-step rates 0.3 (first learning epoch, left out), then 0.08, 0.2, 0.1, 0.5:
    # median 0.15, unlike their min (0.08) and mean (0.22)
    walls = [100.0, 1600.0, 2000.0, 3000.0, 3500.0, 6000.0]
    d = _run_dir(tmp_path, "Hopper-v4", "beta_omt", 0, steps, walls)
    assert projected_hours(d) == pytest.approx((100.0 + 0.15 * 990_000) / 3600)
    # a repeated row (no steps between) is skipped, not divided by
    d2 = _run_dir(tmp_path, "Hopper-v4", "beta_ad", 0, steps[:3] + [20000], walls[:3] + [2001.0])
    assert projected_hours(d2) == pytest.approx((100.0 + 0.08 * 990_000) / 3600)
    # SAC-Normal's two evaluations: no interval after the first learning epoch
    one = _run_dir(tmp_path, "Ant-v4", "normal", 0, [10000, 15000], [10.0, 510.0])
    assert projected_hours(one) is None
    bare = _run_dir(tmp_path, "Ant-v4", "beta_ad", 0, [10000])
    assert projected_hours(bare) is None
    (d / "progress.csv").write_text("env_step,update_step\n10000,0\n15000,5000\n20000,10000\n")
    assert projected_hours(d) is None  # no wall_time_s column


def test_diverged_seed_and_cpu_id(tmp_path: Path) -> None:
    """A seed that diverged early: its own step and a None final return; the CPU's numbers."""
    runs = _grid(tmp_path) / "runs"
    for seed, (final, step) in enumerate([(10.0, 20000), (None, 15000), (30.0, 20000)]):
        d = _run_dir(runs, "Hopper-v4", "beta_omt", seed, [10000, 15000, 20000][: step // 5000 - 1])
        machine = {"cpu_model": "AMD EPYC", "cpu_id": "family 23 model 1", "cpu_capability": "AVX2"}
        (d / "config.json").write_text(json.dumps({"git_commit": "abcdef0123", "machine": machine}))
        _finish(d, seed, final, "non-finite loss" if final is None else None)
        result = json.loads((d / "result.json").read_text())
        (d / "result.json").write_text(json.dumps({**result, "final_env_step": step}))
    row = group_row(layout(tmp_path), "Hopper-v4", "beta_omt")
    assert "| AMD EPYC family 23 model 1 (AVX2) |" in row
    assert "| 10.0, none, 30.0 | 20.0 (steps differ) | 15000/20000 |" in row
    assert "seed 1: non-finite loss at 20000" in row


def test_launches(tmp_path: Path) -> None:
    """A resumed group: its launches (``config.json``) close the row, with how exact its
    resumes were where ``result.json`` counts them."""
    d = _run_dir(_grid(tmp_path) / "runs", "Hopper-v4", "beta_ad", 0, [10000, 15000, 20000])
    lay = layout(tmp_path)
    cfg = json.loads((d / "config.json").read_text())
    launches = [{"time": "2026-12-22T04:24:36"}, {"time": "2026-12-22T06:17:02"}]
    (d / "config.json").write_text(json.dumps({**cfg, "launches": launches}))
    _finish(d, 0, 7.0)
    assert group_row(lay, "Hopper-v4", "beta_ad").endswith("| 7.0 | 20000 |  | 2 |")
    assert blocks.block(lay).splitlines()[0].endswith("| divergences | launches |")
    for inexact, label in ((0, "2 (exact)"), (1, "2 (1 inexact)")):
        result = json.loads((d / "result.json").read_text())
        (d / "result.json").write_text(json.dumps({**result, "inexact_resumes": inexact}))
        assert group_row(lay, "Hopper-v4", "beta_ad").endswith(f"| {label} |")


def test_write_replaces_the_block(tmp_path: Path) -> None:
    runs = _grid(tmp_path) / "runs"
    d = _run_dir(runs, "Hopper-v4", "beta_omt", 0, [10000, 15000, 20000])
    _finish(d, 0, 42.0)
    readme = tmp_path / "README.md"
    readme.write_text(f"head\n{blocks.BEGIN}\nold table\n{blocks.END}\ntail\n")
    assert summarize.main([str(tmp_path), "--write"]) == 0
    text = readme.read_text()
    assert text.startswith(f"head\n{blocks.BEGIN}\n| task |") and text.endswith(
        f"{blocks.END}\ntail\n"
    )
    assert "old table" not in text and "| 42.0 | 42.0 | 20000 |" in text
    assert "1 ended group, 2.0 h" in text and "No group" not in text
    assert "Projected: 1 of the grid's 16 groups, " in text and "not projected" not in text
    readme.write_text("no markers\n")
    with pytest.raises(SystemExit, match="lacks the markers"):
        summarize.main([str(tmp_path), "--write"])
    with pytest.raises(SystemExit) as exc:
        summarize.main(["--bogus"])
    assert exc.value.code == 2


def _cell(mean: float, n: int = 5, step: int = 100000, statuses: list[str] = ()) -> dict:
    ours = {
        "n_seeds": n,
        "mean": mean,
        "two_std": 10.0,
        "min_final_env_step": step,
        "statuses": list(statuses) or ["finished"] * n,
    }
    return {"ours": ours if n else None, "paper": {"mean": -3000.0, "two_std": 6.0}}


def _stat(name: str, point: float, ci: tuple[float, float], tasks: list[str]) -> dict:
    return {"statistic": name, "point": point, "ci": list(ci), "tasks": tasks}


def _figures(root: Path) -> Path:
    """plot.py's two JSON files for a grid of two tasks with one group missing."""
    figures = root / "figures"
    figures.mkdir()
    tasks = {
        "Ant-v4": {
            "beta_ad": _cell(57.0),
            "beta_omt": _cell(70.4, statuses=["finished"] * 4 + ["diverged"]),
            "tanh_normal": _cell(0.0, n=0),
            "normal": _cell(-2999.0, step=15000),
        },
        "Hopper-v4": {
            "beta_ad": _cell(300.0, step=40000),
            "beta_omt": _cell(310.0),
            "tanh_normal": _cell(700.0),
            "normal": _cell(3.6, step=15000),
        },
    }
    (figures / "table2.json").write_text(json.dumps({"tasks": tasks}))
    both = ["Ant-v4", "Hopper-v4"]
    claims = {
        "claim1": {
            "title": "A and B alike",
            "verdict": "supported",
            "across_tasks": [_stat("P(beta_ad > beta_omt)", 0.545, (0.345, 0.74), both)],
        },
        "claim2": {
            "title": "Beta competitive",
            "verdict": "contradicted",
            "across_tasks": [
                _stat("P(beta_ad > tanh_normal)", 0.2, (0.02, 0.42), ["Hopper-v4"]),
                _stat("P(beta_omt > tanh_normal)", 0.14, (0.0, 0.38), ["Hopper-v4"]),
            ],
        },
        "claim3": {
            "title": "Normal fails",
            "verdict": "undecided",
            "task_verdicts": {"Ant-v4": "supported", "Hopper-v4": "undecided"},
        },
    }
    (figures / "claims.json").write_text(json.dumps(claims))
    return figures


def test_readme_block(tmp_path: Path) -> None:
    """The main README's block: plot.py's cells and verdicts as written, what is missing."""
    runs = _grid(tmp_path) / "runs"
    for seed in range(2):
        steps = [10000, 15000, 20000, 25000]
        _finish(
            _run_dir(runs, "Hopper-v4", "beta_omt", seed, steps, [100, 600, 1100, 1600]), seed, 1.0
        )
    main_readme = tmp_path / "README.md"
    text = blocks.readme_block(layout(tmp_path), tmp_path, _figures(tmp_path), main_readme)
    rows = {line.split("|")[1].strip(): line for line in text.splitlines() if line.startswith("| ")}
    assert rows["Ant"] == (
        "| Ant | 57 ± 10 (−3000) | 70 ± 10, 1 diverged (−3000) | not run (−3000) "
        "| −2999 ± 10 (−3000) |"
    )
    assert "| running, at 4 × 10⁴ (−3000) | 310 ± 10 (−3000) |" in rows["Hopper"]
    assert "| 4 ± 10 (−3000) |" in rows["Hopper"]  # Normal ends at its own horizon
    assert (
        "1. A and B alike: **supported**, P(beta_ad > beta_omt) 0.55 [0.34, 0.74] over Ant, Hopper."
        in text
    )
    assert "P(beta_ad > tanh_normal) 0.20 [0.02, 0.42]; P(beta_omt" in text
    assert "0.14 [0.00, 0.38], each over Hopper." in text
    assert "3. Normal fails: **undecided** (supported on Ant; undecided on Hopper)." in text
    assert "fig1_mujoco.png" not in text  # no figure drawn
    # one group of one thread ended after 2 h; 0.1 s per step after the first learning epoch
    assert "Time taken: 1 group, 2 h (1 h of the 2 cores). At 10⁶ steps a 5-seed" in text
    assert f"Beta-OMT {(100 + 0.1 * 990_000) / 3600:.0f}–" in text
    (tmp_path / "figures" / "fig1_mujoco.png").write_bytes(b"")
    again = blocks.readme_block(layout(tmp_path), tmp_path, tmp_path / "figures", main_readme)
    assert "![Fig. 1 at 10⁵ steps](figures/fig1_mujoco.png)" in again


def test_readme_write_and_missing_figures(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folder = _grid(tmp_path / "grid100k")
    (folder / "runs").mkdir()
    readme = tmp_path / "README.md"
    monkeypatch.setattr(blocks, "MAIN_README", readme)
    begin, end = blocks.main_markers(layout(folder))
    assert (begin, end) == ("<!-- grid100k: begin -->", "<!-- grid100k: end -->")
    readme.write_text(f"a\n{begin}\nold\n{end}\nb\n")
    figures = _figures(tmp_path)
    assert summarize.main([str(folder), "--readme", "--write", "--figures", str(figures)]) == 0
    text = readme.read_text()
    assert text.startswith(f"a\n{begin}\n**All four tasks") and "old" not in text
    assert "([grid100k/](grid100k/README.md): commands" in text
    assert text.endswith(f"{end}\nb\n") and "Time taken" not in text
    with pytest.raises(SystemExit, match="table2.json not found; run python plot.py"):
        summarize.main([str(folder), "--readme", "--figures", str(tmp_path / "none")])


def test_two_thread_group(tmp_path: Path) -> None:
    """A group on 2 threads holds both cores: said in its row, counted twice in the VM's time,
    and kept out of the one-core spans of the projection."""
    runs = _grid(tmp_path) / "runs"
    steps, walls = [10000, 15000, 20000, 25000], [100, 600, 1100, 1600]
    for task, threads in (("Hopper-v4", 2), ("Ant-v4", 1)):
        d = _run_dir(runs, task, "tanh_normal", 0, steps, walls)
        cfg = json.loads((d / "config.json").read_text())
        (d / "config.json").write_text(
            json.dumps({**cfg, "threads": 0, "resolved_threads": threads})
        )
        _finish(d, 0, 5.0)
    lay = layout(tmp_path)
    assert "| AMD EPYC (AVX2), 2 threads |" in group_row(lay, "Hopper-v4", "tanh_normal")
    assert "| AMD EPYC (AVX2) |" in group_row(lay, "Ant-v4", "tanh_normal")
    lines = "\n".join(blocks.cost_lines(lay))
    assert "2 ended groups, 4.0 h of wall time summed over groups, i.e. about 3.0 h" in lines
    hours = (100 + 0.1 * 990_000) / 3600
    assert f"tanh_normal {hours:.0f}–{hours:.0f} h (Hopper-v4 tanh_normal on 2 threads" in lines
    assert f"{hours * 3 / 48:.1f} days of the 2 cores" in lines


def test_readme_cost_without_projection(tmp_path: Path) -> None:
    """Only SAC-Normal ended: the time taken, and no 10⁶ figure (nothing to project from)."""
    _finish(_run_dir(_grid(tmp_path) / "runs", "Ant-v4", "normal", 0, [10000, 15000]), 0, -3000.0)
    lay = layout(tmp_path)
    line = blocks.readme_cost(lay, costs(lay), {}, 100_000)[-1]
    assert line == "Time taken: 1 group, 2 h (1 h of the 2 cores)."


def test_runs_option(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """``--runs`` reads another run root (e.g. a ``git archive`` of the committed files)."""
    _run_dir(_grid(tmp_path) / "runs", "Hopper-v4", "beta_omt", 0, [10000, 15000])
    committed = tmp_path / "committed"
    _finish(_run_dir(committed, "Hopper-v4", "tanh_normal", 0, [10000, 20000]), 0, 42.0)
    assert summarize.main([str(tmp_path), "--runs", str(committed)]) == 0
    out = capsys.readouterr().out
    assert "| Hopper-v4 | beta_omt | | | | not started |" in out
    assert "1/1 finished | 42.0 | 42.0 |" in out
    assert summarize.main([str(tmp_path), "--runs", str(tmp_path / "none")]) == 2
    assert "--runs " in capsys.readouterr().err
