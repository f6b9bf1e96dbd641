"""The engine (``harness.engine``): K >= 1 seeds in one process, K ordinary run directories,
per-member buffers, evaluation, divergence and checkpoints, against the reference path
(``harness.reference``: Tianshou's own SAC, Collector, ReplayBuffer and OffPolicyTrainer).

Tiny settings (``tests/helpers.TINY``: Hopper, 16x16 networks, batch 32, 200-step epochs), one
torch thread. The strongest check: every member of a group draws the mini-batch indices of
the reference run of its seed bitwise, and writes its progress rows, events and weights to
float32 rounding (``tests.helpers.tolerance``), which exercises the whole
engine (warm-up, lean collection with ``harness.collect``, per-member sampling, evaluation,
best/final weights). Within one group, members are bitwise independent of each other.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from tianshou.data import ReplayBuffer

from harness.checkpoint import FAULT_ENV, CheckpointError
from harness.config import Config
from harness.engine import Engine, execute
from harness.envs import make_envs
from harness.exits import UsageError
from harness.io import CHECKPOINT, PROGRESS_COLUMNS
from harness.policy import build_algorithm
from harness.reference import ReferenceRun
from harness.seeding import seed_everything
from tests.helpers import ROOT, read_progress, tolerance, without_time
from tests.helpers import TINY as CLI_TINY
from tests.helpers import TINY_CONFIG as TINY

STEPS = [200, 400, 600]
RESULT_KEYS = {
    "status", "reason", "task", "dist", "ablation", "variant", "seed", "final_return_mean",
    "final_return_std", "final_env_step", "best_return_mean", "best_env_step", "last_step",
    "steps_per_s", "train_time_s", "test_time_s", "wall_time_s", "refill_steps",
    "inexact_resumes", "snapshot_resumes", "device", "threads", "env_backend", "group",
    "wandb_id",
}  # fmt: skip
"""``result.json``'s keys (finished runs add ``"buffer_kept"``)."""


@pytest.fixture(autouse=True)
def one_thread() -> None:
    torch.set_num_threads(1)


def tensorboard_scalars(run: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar of the TensorBoard events in ``run``: tag -> [(step, value)]."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run), size_guidance={"scalars": 0})
    events.Reload()
    return {
        tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]
    }


def untimed(scalars: dict[str, list[tuple[int, float]]]) -> dict[str, list[tuple[int, float]]]:
    """``scalars`` without the wall-clock ones (timings, speeds)."""
    timed = ("time", "speed", "timing/")
    return {k: v for k, v in scalars.items() if not any(t in k for t in timed)}


def config(root: Path, **kw: Any) -> Config:
    return Config(**{**TINY, "logdir": str(root), **kw})


def run_dir(cfg: Config, seed: int) -> Path:
    return Path(dataclasses.replace(cfg, seed=seed).run_dir)


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Config:
    """An uninterrupted K = 2 group (tanh_normal: Gaussian noise, so members are bitwise
    isolated, see ``tests/test_update.py``)."""
    cfg = config(tmp_path_factory.mktemp("pair"), dist="tanh_normal")
    assert execute(cfg, [0, 1]) == 0
    return cfg


# ----------------------------------------------------------------------------- outputs


def test_group_writes_ordinary_run_dirs(pair: Config) -> None:
    """Both members: the single run's files, columns, rows and result keys; weights in the
    single-run format that load strictly into the member's policy; resume state deleted."""
    for seed in (0, 1):
        d = run_dir(pair, seed)
        names = {p.name for p in d.iterdir() if not p.name.startswith(("events.out", ".lock"))}
        assert names == {"config.json", "progress.csv", "result.json"} | {
            "policy_best.pt",
            "policy_final.pt",
        }
        scalars = tensorboard_scalars(d)  # train/ and update/ start at env step 1000
        config_json = json.loads((d / "config.json").read_text())
        assert config_json["group"] == [0, 1] and config_json["seed"] == seed
        header = (d / "progress.csv").read_text().splitlines()[0]
        assert tuple(header.split(",")) == PROGRESS_COLUMNS
        rows = read_progress(d / "progress.csv")
        assert [int(r["env_step"]) for r in rows] == STEPS
        assert [int(r["update_step"]) for r in rows] == [0, 200, 400]
        assert all(np.isfinite(float(r["test_return_mean"])) for r in rows)
        assert rows[0]["critic1_loss"] == "" and float(rows[-1]["critic1_loss"]) > 0
        result = json.loads((d / "result.json").read_text())
        assert set(result) == RESULT_KEYS | {"buffer_kept"}
        assert result["wandb_id"] is None  # --logger tensorboard
        assert result["status"] == "finished" and result["seed"] == seed
        assert result["last_step"] == 600 and result["final_env_step"] == 600
        assert result["final_return_mean"] == float(rows[-1]["test_return_mean"])
        test = scalars["test/returns_stat/mean"]
        assert [step for step, _ in test] == STEPS
        np.testing.assert_allclose(
            [v for _, v in test], [float(r["test_return_mean"]) for r in rows], rtol=1e-6
        )
        saved = torch.load(d / "policy_final.pt", weights_only=False)
        assert saved["config"] == dataclasses.replace(pair, seed=seed).to_dict()
        seed_everything(seed)
        envs = make_envs("Hopper-v4", seed, 1, True)
        algo = build_algorithm(dataclasses.replace(pair, seed=seed), envs, torch.device("cpu"))
        algo.policy.load_state_dict(saved["policy"], strict=True)
    assert not (run_dir(pair, 0) / CHECKPOINT).exists()


def test_evaluate_and_plot_read_the_member_dirs(pair: Config) -> None:
    """``evaluate.py`` rebuilds each member's policy from its files; ``plot.py`` finds both
    seeds as finished runs."""
    import evaluate
    import plot

    for seed in (0, 1):
        d = str(run_dir(pair, seed))
        cfg = evaluate.config_from_json(evaluate.read_run_config(d), d)
        assert cfg.seed == seed
        evaluate.load_policy(cfg, os.path.join(d, "policy_final.pt"), torch.device("cpu"), False)
    runs = plot.discover_runs(Path(pair.logdir))
    assert sorted((r.seed, r.status, r.final_step) for r in runs) == [
        (0, "finished", 600),
        (1, "finished", 600),
    ]


def test_finished_members_refuse_a_restart(pair: Config) -> None:
    """A finished member without --resume/--overwrite is a UsageError; --resume of a finished
    group is a no-op (exit 0)."""
    with pytest.raises(UsageError, match="already finished"):
        execute(pair, [0, 1])
    with pytest.raises(UsageError, match="already finished"):
        execute(pair, [1, 2])
    before = (run_dir(pair, 0) / "progress.csv").read_bytes()
    assert execute(dataclasses.replace(pair, resume=True), [0, 1]) == 0
    assert (run_dir(pair, 0) / "progress.csv").read_bytes() == before


def test_kept_buffer_needs_checkpoints(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """``--no-checkpoint --keep-buffer`` keeps nothing, and ``result.json`` says so; the
    progress bar (``--progress-bar``) shows each epoch on stderr."""
    cfg = config(tmp_path, dist="tanh_normal", checkpoint=False, keep_buffer=True)
    assert execute(dataclasses.replace(cfg, progress_bar=True), [0, 1]) == 0
    for seed in (0, 1):
        result = json.loads((run_dir(cfg, seed) / "result.json").read_text())
        assert result["buffer_kept"] is False
        assert not (run_dir(cfg, seed) / CHECKPOINT).exists()
    assert "Epoch #2" in capsys.readouterr().err


# ----------------------------------------------------------------------------- single run


class IndexLog:
    """Every ``ReplayBuffer.sample_indices`` draw, by buffer."""

    def __init__(self) -> None:
        self.calls: dict[int, list[np.ndarray]] = {}

    def of(self, buffer: ReplayBuffer) -> list[np.ndarray]:
        return self.calls.get(id(buffer), [])


@pytest.fixture
def index_log(monkeypatch: pytest.MonkeyPatch) -> Iterator[IndexLog]:
    log, original = IndexLog(), ReplayBuffer.sample_indices

    def sample_indices(self: ReplayBuffer, batch_size: int | None) -> np.ndarray:
        out = original(self, batch_size)
        if batch_size:  # 0 asks for every index (Tianshou's NaN scan): no draw
            log.calls.setdefault(id(self), []).append(out.copy())
        return out

    monkeypatch.setattr(ReplayBuffer, "sample_indices", sample_indices)
    yield log


def reference_run(cfg: Config) -> ReferenceRun:
    os.makedirs(cfg.run_dir, exist_ok=True)
    run = ReferenceRun(dataclasses.replace(cfg, reference_update=True))
    assert run.train(None) == 0
    return run


def assert_rows_close(ref: list[dict[str, str]], mine: list[dict[str, str]]) -> None:
    """Same counters; every other column within float32 rounding of its update count."""
    assert len(ref) == len(mine)
    for a, b in zip(ref, mine):
        for key in ("env_step", "update_step", "epoch"):
            assert a[key] == b[key], key
        n = max(int(a["update_step"]), 1)
        for key in a.keys() - {"env_step", "update_step", "epoch", "wall_time_s"}:
            if a[key] == "" or b[key] == "":
                assert a[key] == b[key], key
                continue
            np.testing.assert_allclose(float(b[key]), float(a[key]), rtol=tolerance(n),
                                       atol=tolerance(n), err_msg=key)  # fmt: skip


def assert_scalars_close(ref: dict, mine: dict, updates: int) -> None:
    """Each TensorBoard scalar within the rounding of the updates behind it: its env step
    (one update per step, at most ``updates``), or all ``updates`` for the ``info/`` tags,
    whose step axis is the epoch."""
    assert ref.keys() == mine.keys()
    for tag in ref:
        assert [s for s, _ in ref[tag]] == [s for s, _ in mine[tag]], tag
        n = updates if tag.startswith("info/") else min(max(s for s, _ in ref[tag]), updates)
        a, b = [v for _, v in ref[tag]], [v for _, v in mine[tag]]
        np.testing.assert_allclose(b, a, rtol=tolerance(n), atol=tolerance(n), err_msg=tag)


CASES = {
    "K2-envpool": ([0, 1], "per_member", {}),
    "K2-gymnasium-auto_alpha-2_updates": (
        [2, 0],
        "per_member",
        {"envpool": False, "auto_alpha": True, "updates_per_step": 2.0, "total_steps": 400},
    ),
    "K1-shared_noise": ([1], "shared", {}),
}
"""Beta-OMT runs every case; the other distributions run the K = 2 group (below)."""
DIST_CASES = [
    pytest.param(dist, *CASES[case], id=f"{dist}-{case}")
    for dist, cases in {
        "beta_omt": list(CASES),
        "beta_ad": ["K2-envpool"],  # the default ad_backend, TFP
        "normal": ["K2-envpool"],
        "tanh_normal": ["K2-envpool"],
    }.items()
    for case in cases
]


@pytest.mark.parametrize("dist,seeds,noise,extra", DIST_CASES)
def test_members_match_their_reference_runs(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    index_log: IndexLog,
    dist: str,
    seeds: list[int],
    noise: str,
    extra: dict[str, Any],
) -> None:
    """Each distribution (Beta-OMT, Beta-AD on its default TFP backend, Normal, tanh-Normal):
    every member of the group (per-member noise; with shared noise a group of one) draws the
    mini-batch indices of the reference run of its seed (its buffer's own generator), stores
    the same transitions (same episode ends; observations to rounding) and writes its progress
    rows, TensorBoard scalars (wall-clock tags aside) and best and final weights to float32
    rounding."""
    import distributions.beta

    backends, sampler_for = set(), distributions.beta._sampler_for
    monkeypatch.setattr(
        distributions.beta, "_sampler_for", lambda b: backends.add(b) or sampler_for(b)
    )
    extra = {"dist": dist, **extra}
    cfg = config(tmp_path / "group", **extra)
    updates = int((cfg.total_steps - cfg.start_steps) * cfg.updates_per_step)
    group = Engine(dataclasses.replace(cfg, group_noise=noise), seeds)
    assert group.train(None) == 0
    for m in group.members:
        ref = reference_run(config(tmp_path / "ref", seed=m.run.cfg.seed, **extra))
        a, b = index_log.of(ref.run.buffer), index_log.of(m.run.buffer)
        assert len(a) == len(b) == updates
        assert all(np.array_equal(x, y) for x, y in zip(a, b))
        n = len(m.run.buffer)
        assert len(ref.run.buffer) == n
        for key in ("terminated", "truncated", "done"):
            assert np.array_equal(
                ref.run.buffer.get(np.arange(n), key), m.run.buffer.get(np.arange(n), key)
            )
        np.testing.assert_allclose(
            m.run.buffer.obs[:n],
            ref.run.buffer.obs[:n],
            rtol=tolerance(updates),
            atol=tolerance(updates),
        )
        d_ref, d_group = Path(ref.run.files.dir), Path(m.run.files.dir)
        assert_rows_close(
            read_progress(d_ref / "progress.csv"), read_progress(d_group / "progress.csv")
        )
        assert_scalars_close(
            untimed(tensorboard_scalars(d_ref)), untimed(tensorboard_scalars(d_group)), len(a)
        )
        for name in ("policy_final.pt", "policy_best.pt"):
            x = torch.load(d_ref / name, weights_only=False)["policy"]
            y = torch.load(d_group / name, weights_only=False)["policy"]
            assert x.keys() == y.keys(), name
            for k in x:
                np.testing.assert_allclose(
                    y[k], x[k], rtol=tolerance(updates), atol=tolerance(updates), err_msg=k
                )
    if len(seeds) > 1:
        first, second = (index_log.of(m.run.buffer) for m in group.members[:2])
        assert not all(np.array_equal(x, y) for x, y in zip(first, second))
    assert backends == ({"tfp"} if dist == "beta_ad" else set())  # Beta-AD's default backend


# ----------------------------------------------------------------------------- divergence


class NanReward:
    """A vector env whose rewards turn NaN from the ``after``-th step on."""

    def __init__(self, env: Any, after: int) -> None:
        self.env, self.after, self.steps = env, after, 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def __len__(self) -> int:
        return len(self.env)

    def step(self, *args: Any, **kwargs: Any) -> Any:
        obs, rew, terminated, truncated, info = self.env.step(*args, **kwargs)
        self.steps += 1
        if self.steps >= self.after:
            rew = np.full_like(rew, np.nan)
        return obs, rew, terminated, truncated, info


@pytest.mark.parametrize("how", ["reward", "parameters"])
def test_one_member_diverges_alone(tmp_path: Path, pair: Config, how: str) -> None:
    """NaN in member 1 (its env's reward from its 450th step, i.e. env step 449, or its actor
    weights at the end of the first epoch): member 1 stops with status diverged at that env
    step and the reason; member 0 finishes bitwise as in the group where nothing diverged
    (members are independent by construction); the group exits 3 and keeps its
    checkpoint."""
    cfg = dataclasses.replace(pair, logdir=str(tmp_path))
    group = Engine(cfg, [0, 1])
    victim = group.members[1]
    if how == "reward":
        env = NanReward(victim.train_collector.env, after=450)
        victim.train_collector.env = env
    else:
        original = group.check_weights

        def poison(run: Any, named: Any) -> bool:
            if run.index == 1:
                with torch.no_grad():
                    group.group.actor[0][1, 0, 0] = float("nan")
                named = group.group.member_state_dict(1).items()
            return original(run, named)

        group.check_weights = poison  # type: ignore[method-assign]
    assert group.train(None) == 3
    result = json.loads((run_dir(cfg, 1) / "result.json").read_text())
    assert result["status"] == "diverged"
    if how == "reward":
        assert result["last_step"] == 449 and "NaN" in result["reason"]
    else:
        assert result["last_step"] == 400 and "non-finite parameter" in result["reason"]
    assert [int(r["env_step"]) for r in read_progress(run_dir(cfg, 1) / "progress.csv")] == (
        [200, 400] if how == "reward" else [200]
    )
    assert not (run_dir(cfg, 1) / "policy_final.pt").exists()
    assert json.loads((run_dir(cfg, 0) / "result.json").read_text())["status"] == "finished"
    ok = without_time(read_progress(run_dir(cfg, 0) / "progress.csv"))
    assert ok == without_time(read_progress(run_dir(pair, 0) / "progress.csv"))
    assert (run_dir(cfg, 0) / CHECKPOINT).exists()


def test_beta_ad_sampler_error_freezes_its_member(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Beta-AD's derivative check (``NonFiniteGradientError``) failing in member 1's sampler
    mid-run stops member 1 alone (status diverged, the error in the reason, exit 3); member 0
    finishes. The torch back end is called once per member, 0, 1, 0, 1, ...: the 1002nd call
    is member 1's. Its derivatives are made NaN for those concentrations, so that the
    group's batched sample fails and the member loop it falls back to finds member 1."""
    from distributions import gamma_ad

    calls, victim, original = [0], [], gamma_ad.sample_beta_with_grads

    def sample(a: torch.Tensor, b: torch.Tensor, need_grad: bool, **kwargs: Any) -> Any:
        calls[0] += 1
        if calls[0] == 1002 and need_grad:
            victim.append(a.clone())
        z, da, db = original(a, b, need_grad, **kwargs)
        if need_grad and victim and torch.equal(a, victim[0]):
            da = torch.full_like(da, float("nan"))
        return z, da, db

    monkeypatch.setattr(gamma_ad, "sample_beta_with_grads", sample)
    cfg = config(tmp_path, dist="beta_ad", ad_backend="torch")
    assert execute(cfg, [0, 1]) == 3
    result = json.loads((run_dir(cfg, 1) / "result.json").read_text())
    assert result["status"] == "diverged" and "NonFiniteGradientError" in result["reason"]
    assert 200 < result["last_step"] < 600
    assert json.loads((run_dir(cfg, 0) / "result.json").read_text())["status"] == "finished"


# ----------------------------------------------------------------------------- kill, resume


def run_group_cli(*args: str, env: dict[str, str] | None = None) -> Any:
    """``mujoco_sac.py --seeds ...`` from the repository root (text output)."""
    full_env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3", **(env or {})}
    cmd = [sys.executable, str(ROOT / "mujoco_sac.py"), *args]
    return subprocess.run(cmd, cwd=ROOT, env=full_env, capture_output=True, text=True)


def test_cli_refuses_bad_seeds_in_one_line(tmp_path: Path) -> None:
    """Repeated --seeds and --seed in group mode exit 2 with one line, nothing written."""
    for extra in (["--seeds", "0", "0"], ["--seeds", "0", "1", "--seed", "3"]):
        proc = run_group_cli(*CLI_TINY, "--logdir", str(tmp_path), *extra)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert not (tmp_path / "Hopper-v4").exists()


def test_kill_mid_checkpoint_then_resume_completes_every_member(tmp_path: Path) -> None:
    """SIGKILL (the CLI, ``FAULT_ENV``) halfway through the third group checkpoint (env step
    600 of 1000; rows up to 600 written): a restart without --resume is refused, --resume
    continues both members from env step 400 (not with other seeds or another noise mode),
    every evaluation appears exactly once and the resume state is deleted. The members' envs
    (gymnasium's here; EnvPool's in ``tests/test_resume.py``) are re-simulated: every row is
    the uninterrupted group's."""
    cfg = config(tmp_path, total_steps=1000, dist="tanh_normal", envpool=False)
    args = [*CLI_TINY, "--total-steps", "1000", "--dist", "tanh_normal", "--no-envpool"]
    args += ["--seeds", "0", "1"]
    proc = run_group_cli(*args, "--logdir", str(tmp_path), env={FAULT_ENV: "3"})
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    first = run_dir(cfg, 0)
    assert list(first.glob(f".tmp-*{CHECKPOINT}")), "expected a torn checkpoint"
    for seed in (0, 1):
        steps = [int(r["env_step"]) for r in read_progress(run_dir(cfg, seed) / "progress.csv")]
        assert steps == [200, 400, 600]
        assert len(list((run_dir(cfg, seed) / "buffer").glob("chunk_*.pt"))) == 3
    with pytest.raises(UsageError, match="--resume"):
        execute(cfg, [0, 1])
    for other in ([1, 0], [1]):  # another order, or one member alone
        with pytest.raises(UsageError, match="belongs to the group --seeds 0 1"):
            execute(dataclasses.replace(cfg, resume=True), other)
    with pytest.raises(CheckpointError, match="noise"):
        execute(dataclasses.replace(cfg, resume=True, group_noise="shared"), [0, 1])
    assert execute(dataclasses.replace(cfg, resume=True), [0, 1]) == 0
    whole = dataclasses.replace(cfg, logdir=str(tmp_path / "uninterrupted"))
    assert execute(whole, [0, 1]) == 0
    for seed in (0, 1):
        d = run_dir(cfg, seed)
        rows = read_progress(d / "progress.csv")
        assert [int(r["env_step"]) for r in rows] == [200, 400, 600, 800, 1000]
        assert without_time(rows) == without_time(
            read_progress(run_dir(whole, seed) / "progress.csv")
        )
        result = json.loads((d / "result.json").read_text())
        assert result["status"] == "finished" and result["last_step"] == 1000
        assert result["inexact_resumes"] == 0
        assert len(json.loads((d / "config.json").read_text())["launches"]) == 2
        assert not (d / "buffer").exists() and not list(d.glob(".tmp-*"))
    assert not (first / CHECKPOINT).exists()


class Killed(BaseException):
    """Stands in for SIGKILL in-process (nothing after it runs)."""


@pytest.mark.parametrize("kill", ["after_checkpoint", "before_checkpoint"])
def test_resume_keeps_a_diverged_member_stopped(tmp_path: Path, kill: str) -> None:
    """Member 1 diverges at env step 449 (NaN reward); the group is killed after the checkpoint
    at 800 (which records the divergence) or right after the divergence (the checkpoint at 400
    still has member 1 running, its result.json says diverged). --resume finishes member 0 and
    leaves member 1 diverged as it was; exit 3."""
    cfg = config(tmp_path, total_steps=1000, dist="tanh_normal")
    group = Engine(cfg, [0, 1])
    group.members[1].train_collector.env = NanReward(group.members[1].train_collector.env, 450)
    saves, save, diverge = [0], group.save_checkpoint, group.diverge

    def save_then_die() -> None:
        save()
        saves[0] += 1
        if kill == "after_checkpoint" and saves[0] == 5:  # 200, 400, 600, 800
            raise Killed

    def diverge_then_die(run: Any, reason: str) -> None:
        diverge(run, reason)
        if kill == "before_checkpoint":
            raise Killed

    group.save_checkpoint = save_then_die  # type: ignore[method-assign]
    group.diverge = diverge_then_die  # type: ignore[method-assign]
    with pytest.raises(Killed):
        group.train(None)
    diverged = (run_dir(cfg, 1) / "result.json").read_text()
    assert json.loads(diverged)["last_step"] == 449
    assert execute(dataclasses.replace(cfg, resume=True), [0, 1]) == 3
    assert (run_dir(cfg, 1) / "result.json").read_text() == diverged
    rows = read_progress(run_dir(cfg, 0) / "progress.csv")
    assert [int(r["env_step"]) for r in rows] == [200, 400, 600, 800, 1000]
    assert json.loads((run_dir(cfg, 0) / "result.json").read_text())["status"] == "finished"


def test_kept_buffers_continue_to_more_steps(tmp_path: Path) -> None:
    """``keep_buffer``: a finished group keeps its checkpoint and chunks and --resume with a
    larger ``total_steps`` continues both members; without them it is a UsageError."""
    cfg = config(tmp_path, total_steps=400, dist="tanh_normal", keep_buffer=True)
    assert execute(cfg, [0, 1]) == 0
    assert (run_dir(cfg, 0) / CHECKPOINT).exists()
    more = dataclasses.replace(cfg, total_steps=600, resume=True, keep_buffer=False)
    assert execute(more, [0, 1]) == 0
    for seed in (0, 1):
        d = run_dir(cfg, seed)
        assert [int(r["env_step"]) for r in read_progress(d / "progress.csv")] == STEPS
        assert json.loads((d / "result.json").read_text())["last_step"] == 600
        assert not (d / "buffer").exists()
    with pytest.raises(UsageError, match="--keep-buffer"):
        execute(dataclasses.replace(more, total_steps=800), [0, 1])


def test_any_null_is_pandas_isnull_of_every_stored_array() -> None:
    """The new-transition check reads each stored array at the given positions as
    ``pandas.isnull`` does (NaN and None are null, inf is not), nested Batches included."""
    import pandas as pd
    from tianshou.data import Batch

    from harness.engine import any_null

    arrays = [
        np.array([1.0, np.nan, 2.0], np.float32),
        np.array([np.inf, -np.inf, 0.0]),
        np.array([1 + 1j, complex(np.nan, 0), 0j]),
        np.array([None, 1, "a"], dtype=object),
        np.array(["2020-01-01", "NaT", "2020-01-02"], dtype="datetime64[D]"),
        np.array([1, 2, 3]),
        np.array([True, False, True]),
    ]
    for arr in arrays:
        for idx in (slice(0, 3), np.array([0]), np.array([1]), np.array([2])):
            assert any_null(arr, idx) == bool(np.any(pd.isnull(arr[idx]))), (arr, idx)
    nested = Batch(a=np.zeros((3, 2)), info=Batch(x=np.array([0.0, 0.0, np.nan])))
    assert not any_null(nested, np.array([0])) and any_null(nested, np.array([2]))
