"""The ETA of the console lines and of ``--progress-bar`` (:class:`harness.runlog.Pace`)."""

from __future__ import annotations

import re

import pytest

from harness.runlog import Pace, eta_text, format_duration
from tests.helpers import TINY, run_cli


class Clock:
    """A clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.mark.parametrize(
    "seconds, text",
    [(0, "0s"), (41.6, "42s"), (60, "1m00s"), (725, "12m05s"), (11220, "3h07m"), (187200, "2d04h")],
)
def test_durations_are_short(seconds: float, text: str) -> None:
    assert format_duration(seconds) == text


def test_eta_is_the_time_left_at_the_recent_rate() -> None:
    """No rate before the first epoch (warm-up excluded); then steps left over the rate since
    the oldest of the last ``window`` marks; 0 at ``total_steps``."""
    clock = Clock()
    pace = Pace(total_steps=10_000, window=2, clock=clock)
    assert pace.eta_now(1000) is None and eta_text(None) == "ETA --"  # the warm-up's line
    pace.mark(1000)  # the first epoch starts after the warm-up and the initial evaluation
    clock.now += 100  # 1000 steps in 100 s: 10 steps/s
    assert pace.eta_now(2000) == pytest.approx(800.0)
    pace.mark(2000)
    clock.now += 25  # faster now: 1000 steps in 25 s
    assert pace.eta_now(3000) == pytest.approx(7000 * 125 / 2000)  # both epochs in the window
    pace.mark(3000)
    clock.now += 25
    assert pace.eta_now(4000) == pytest.approx(6000 * 50 / 2000)  # the oldest mark dropped
    assert pace.eta_now(10_000) == 0.0 and eta_text(0.0) == "ETA 0s"


def test_eta_is_one_figure_per_evaluation_round() -> None:
    """Every member's line of one round shows the figure the first one computed."""
    clock = Clock()
    pace = Pace(total_steps=3000, clock=clock)
    pace.mark(1000)
    clock.now += 10
    first = pace.eta(2000)
    clock.now += 5  # the other members' evaluations take time
    assert pace.eta(2000) == first and pace.eta_now(2000) != first


LINE = re.compile(
    r"^(seed \d+ )?env_step +\d+ \| test return +-?[\d.]+ \+- +[\d.]+ \| length +[\d.]+ \| "
    r"(warm-up done|\s*[\d.]+ steps/s) \| ETA (--|\d+[smhd][\dsmh]*)$"
)


def test_every_console_line_and_the_bar_carry_the_eta(tmp_path) -> None:
    """A group's lines: each evaluation line ends with the ETA (``--`` on the warm-up's line,
    ``0s`` on the last), the members of one round show the same one; the bar shows it too."""
    args = [*TINY, "--seeds", "0", "1", "--progress-bar", "--logdir", str(tmp_path)]
    proc = run_cli(*args)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = [line for line in proc.stdout.splitlines() if "env_step" in line]
    assert len(lines) == 6 and all(LINE.match(line) for line in lines), lines
    etas = [line.rsplit("ETA ", 1)[1] for line in lines]
    assert etas[:2] == ["--", "--"] and etas[-2:] == ["0s", "0s"]
    assert etas[2] == etas[3] and etas[2] != "--"  # one figure per group
    assert re.search(r"ETA \d", proc.stderr) and "Epoch #2" in proc.stderr


def test_the_reference_paths_bar_carries_the_eta(tmp_path) -> None:
    """``--reference-update --progress-bar``: Tianshou's own bar shows the run's ETA in its
    postfix, and the console lines carry it as the engine's do."""
    args = [*TINY, "--reference-update", "--progress-bar", "--logdir", str(tmp_path)]
    proc = run_cli(*args)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = [line for line in proc.stdout.splitlines() if "env_step" in line]
    assert lines and all(LINE.match(line) for line in lines), lines
    assert re.search(r"ETA=\d+[smhd]", proc.stderr), proc.stderr[-2000:]
