"""The default update (FastSAC) computes what Tianshou's SAC computes; the benchmark runs.

Equivalence protocol: both algorithms are built by ``build_algorithm`` from the same seed (so
the same initial weights), then each does N updates from its own copy of one replay buffer
(the copy includes the buffer's sampler state, so both draw the same mini-batches) after the
same ``torch.manual_seed``. With the default single-tensor Adam every operation and its order
are Tianshou's, so losses and parameters must be *bitwise* equal. With ``--fused-adam`` the
fused kernel's last bits of each Adam step differ (float32; about 1e-7 relative per step), so
after 50 updates the tolerances are rtol 1e-4 / atol 1e-6 on losses and rtol 1e-4 / atol 1e-5
on parameters.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from tianshou.algorithm import SAC
from tianshou.data import Batch, ReplayBuffer
from tianshou.data.buffer.buffer_base import MalformedBufferError

from harness.config import Config
from harness.envs import EnvBundle
from harness.fast_sac import FastSAC, IncrementalNullCheckMixin
from harness.run import DivergenceError, NoGradCollector, build_algorithm, install_gradient_checks
from harness.seeding import seed_everything
from tests.helpers import train_updates

ROOT = Path(__file__).resolve().parent.parent
N_UPDATES = 50


def build_sac(cfg: Config, envs: EnvBundle, device: torch.device, fast: bool) -> SAC:
    """The harness's default update (``fast``) or ``--reference-update`` (Tianshou's SAC)."""
    return build_algorithm(dataclasses.replace(cfg, reference_update=not fast), envs, device)


def _pair(cfg: Config, envs: EnvBundle, fused: bool) -> tuple[SAC, FastSAC]:
    seed_everything(0)
    plain = build_sac(cfg, envs, torch.device("cpu"), fast=False)
    seed_everything(0)
    fast = build_sac(cfg, envs, torch.device("cpu"), fast=True)
    assert type(plain) is SAC and isinstance(fast, FastSAC)
    assert not fast.fused_adam  # the CLI default is the bitwise-equal kernel
    fast.set_fused_adam(fused)
    return plain, fast


def _train(algo: SAC, buffer: ReplayBuffer, n: int = N_UPDATES, seed: int = 123) -> np.ndarray:
    """``n`` updates from a private copy of ``buffer``; the per-update loss statistics."""
    return train_updates(algo, buffer, n, seed)


def _params(algo: SAC) -> dict[str, torch.Tensor]:
    """Every parameter and buffer, target critics and log alpha included."""
    return {k: v.detach().clone() for k, v in algo.state_dict().items() if k != "_optimizers"}


def _assert_same(plain: SAC, fast: SAC, a: np.ndarray, b: np.ndarray, exact: bool) -> None:
    pa, pb = _params(plain), _params(fast)
    assert pa.keys() == pb.keys()
    if exact:
        assert np.array_equal(a, b)
        for k in pa:
            assert torch.equal(pa[k], pb[k]), k
    else:
        np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-6)
        for k in pa:
            torch.testing.assert_close(pb[k], pa[k], rtol=1e-4, atol=1e-5, msg=k)


CASES = [
    ("beta_omt", False, "tfp"),
    ("tanh_normal", False, "tfp"),
    ("tanh_normal", True, "tfp"),
    ("normal", False, "tfp"),
    ("beta_ad", False, "torch"),
]


@pytest.mark.parametrize("fused", [False, True], ids=["exact-adam", "fused-adam"])
@pytest.mark.parametrize("dist,auto_alpha,backend", CASES)
def test_fast_update_matches_tianshou(
    envs: EnvBundle, replay: ReplayBuffer, dist: str, auto_alpha: bool, backend: str, fused: bool
) -> None:
    cfg = Config(dist=dist, auto_alpha=auto_alpha, ad_backend=backend)
    plain, fast = _pair(cfg, envs, fused)
    for k, v in _params(plain).items():
        assert torch.equal(v, _params(fast)[k]), f"initial {k} differs"
    a, b = _train(plain, replay), _train(fast, replay)
    assert np.isfinite(a).all() and a[:, 1].std() > 0  # the losses move
    _assert_same(plain, fast, a, b, exact=not fused)


def test_beta_ad_tfp_bridge(envs: EnvBundle, replay: ReplayBuffer) -> None:
    """The paper's Beta-AD (TFP through an autograd.Function) runs uncompiled, bitwise equal."""
    pytest.importorskip("tensorflow_probability")
    plain, fast = _pair(Config(dist="beta_ad"), envs, fused=False)
    a, b = _train(plain, replay, n=10), _train(fast, replay, n=10)
    _assert_same(plain, fast, a, b, exact=True)


def test_n_step_fallback_matches(envs: EnvBundle, replay: ReplayBuffer) -> None:
    """n-step returns go through Tianshou's own return code (with FastSAC's target/update)."""
    plain, fast = _pair(Config(dist="beta_omt"), envs, fused=False)
    plain.n_step_return_horizon = fast.n_step_return_horizon = 3
    assert not fast.fast_path_applies(replay)
    a, b = _train(plain, replay, n=10), _train(fast, replay, n=10)
    _assert_same(plain, fast, a, b, exact=True)


def test_state_dict_round_trip(envs: EnvBundle, replay: ReplayBuffer) -> None:
    """Same layout as SAC's: fast <-> plain checkpoints load, and training goes on identically."""
    plain, fast = _pair(Config(dist="beta_omt", auto_alpha=True), envs, fused=False)
    _train(plain, replay, n=5)
    _train(fast, replay, n=5)
    state = copy.deepcopy(fast.state_dict())
    assert state.keys() == plain.state_dict().keys()
    assert len(state["_optimizers"]) == 3
    _, fresh = _pair(Config(dist="beta_omt", auto_alpha=True), envs, fused=True)
    fresh.load_state_dict(copy.deepcopy(state))
    for group in fresh.critic_optim._optim.param_groups:
        assert group["fused"] is True  # re-applied after loading
    fresh.set_fused_adam(False)
    alpha_state = copy.deepcopy(fast.alpha._optim.state_dict())  # no shared tensors
    fresh.alpha._optim.load_state_dict(copy.deepcopy(alpha_state))
    seed_everything(0)
    other = build_sac(Config(dist="beta_omt", auto_alpha=True), envs, torch.device("cpu"), False)
    other.load_state_dict(copy.deepcopy(state))  # a fast checkpoint into stock SAC
    other.alpha._optim.load_state_dict(copy.deepcopy(alpha_state))
    a = _train(fast, replay, n=5, seed=7)
    b = _train(fresh, replay, n=5, seed=7)
    c = _train(other, replay, n=5, seed=7)
    _assert_same(fast, fresh, a, b, exact=True)
    _assert_same(fast, other, a, c, exact=True)


def test_gradient_checks_see_the_fast_optimizers(envs: EnvBundle, replay: ReplayBuffer) -> None:
    """``run.install_gradient_checks`` hooks policy_optim/critic_optim/critic2_optim: kept."""
    _, fast = _pair(Config(dist="beta_omt"), envs, fused=True)
    install_gradient_checks(fast)
    with torch.no_grad():
        next(fast.critic2.parameters())[0, 0] = float("nan")
    with pytest.raises(DivergenceError, match="critic2"):
        _train(fast, replay, n=1)


def _add(buffer: ReplayBuffer, value: float) -> None:
    """One transition whose observations are ``value``."""
    obs = np.full(3, value)
    batch = Batch(obs=obs, act=np.zeros(2), rew=0.0, terminated=False, truncated=False)
    batch.obs_next = obs.copy()
    buffer.add(batch)


class _Checker(IncrementalNullCheckMixin):
    """Just the mixin's bookkeeping (no trainer around it)."""


def test_incremental_null_check() -> None:
    """Whole buffer once, then only what each step added; wrap-around included."""
    buffer, checker = ReplayBuffer(4), _Checker()
    for _ in range(3):
        _add(buffer, 1.0)
    assert not checker._new_data_has_null(buffer, 2, 1)  # first call: full check
    buffer.obs[0, 0] = np.nan
    assert buffer.hasnull()
    start = buffer._insertion_idx
    _add(buffer, 1.0)
    assert not checker._new_data_has_null(buffer, start, 1)  # old rows are not re-checked
    buffer.obs[0, 0] = 1.0
    for value in (1.0, np.nan):  # wraps around to index 0, 1
        start = buffer._insertion_idx
        _add(buffer, value)
        assert checker._new_data_has_null(buffer, start, 1) == bool(np.isnan(value))
    assert _Checker()._new_data_has_null(buffer, buffer._insertion_idx, 0)  # full check


def test_incremental_null_check_in_a_trainer(envs: EnvBundle) -> None:
    """The mixin in front of OffPolicyTrainer trains and raises on a NaN observation; with the
    harness's ``NoGradCollector`` environment steps run without autograd, the update with it."""
    from tianshou.trainer import OffPolicyTrainer, OffPolicyTrainerParams

    class Trainer(IncrementalNullCheckMixin, OffPolicyTrainer):
        pass

    cfg = Config(hidden_sizes=[16, 16])
    algo = build_sac(cfg, envs, torch.device("cpu"), fast=True)
    buffer = ReplayBuffer(1000)
    collector = NoGradCollector(algo, envs.train, buffer)
    collector.reset()
    collector.collect(n_step=64, random=True)
    params = OffPolicyTrainerParams(
        training_collector=collector,
        max_epochs=1,
        epoch_num_steps=5,
        collection_step_num_env_steps=1,
        test_step_num_episodes=1,
        batch_size=32,
        show_progress=False,
    )
    trainer = Trainer(algo, params)
    trainer.reset(reset_collectors=False)
    grad_modes: dict[int, set[bool]] = {}
    forward = algo.policy.forward

    def spy(batch: Any, *args: Any, **kwargs: Any) -> Any:
        grad_modes.setdefault(len(batch.obs), set()).add(torch.is_grad_enabled())
        return forward(batch, *args, **kwargs)

    algo.policy.forward = spy  # type: ignore[method-assign]
    stats = trainer.execute_epoch()
    algo.policy.forward = forward  # type: ignore[method-assign]
    assert np.isfinite(stats.training_stat.critic1_loss)
    assert grad_modes == {1: {False}, 32: {False, True}}  # env steps; target and actor
    assert trainer._null_checked
    original = collector.collect

    def poisoned(*args: Any, **kwargs: Any) -> Any:
        result = original(*args, **kwargs)
        buffer.obs[buffer._insertion_idx - 1, 0] = np.nan
        return result

    collector.collect = poisoned  # type: ignore[method-assign]
    with pytest.raises(MalformedBufferError):
        trainer.execute_epoch()


def test_quick_benchmark(tmp_path: Path) -> None:
    """``benchmarks/throughput.py --quick``: stock vs the harness, the 2-process sweep, CSV + md."""
    prefix = tmp_path / "quick"
    t = time.time()
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "throughput.py"), "--quick"]
        + ["--variants", "stock", "beta_omt", "beta_omt:fused", "beta_omt:group2-bf16"]
        + ["--out", str(prefix)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=180,
        env={**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"},
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    csv_text = prefix.with_suffix(".csv").read_text()
    md = prefix.with_suffix(".md").read_text()
    for needle in ("stock", "beta_omt:default", "beta_omt:fused", "sweep1", "sweep2"):
        assert needle in csv_text
    assert "| beta_omt:default | 1 |" in md and "2 concurrent runs" in md
    assert "| beta_omt:group2-bf16 | 2 |" in md and "fraction of bound" in md
    print(f"quick benchmark: {time.time() - t:.1f} s")
