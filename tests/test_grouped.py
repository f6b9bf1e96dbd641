"""Grouped runs (``harness.grouped``): K stacked SAC runs compute what K single runs compute.

Protocol (as ``tests/test_fast_sac.py``): members are built by ``build_algorithm`` after
``seed_everything(seed_k)``, so member k starts from the single run's weights; both sides draw
the same mini-batch indices and start their updates from the same torch seed.

Why bitwise equality is expected, and asserted. Every op of the update is element-wise or a
per-member reduction, except the matrix products. On this CPU (MKL sgemm, one thread)
``torch.baddbmm`` on ``[K, B, in] x [K, in, out]`` gives, per member, bitwise the result of
``F.linear`` on ``[B, in]`` (forward and all three gradients) for K = 1 and for every layer
with more than one output; a one-output layer (the critics' last) takes another kernel when
K > 1 and differs in the last bits (measured: 1.7e-5 on a [256, 256] x [256, 1] product),
which is why :func:`harness.grouped.stacked_linear` runs those as K ``addmm`` calls. Adam,
Polyak and alpha are element-wise on the stacked tensors. So: a K = 1 group equals FastSAC
bitwise (losses, parameters, targets, alpha and Adam moments after 50 updates: max abs
difference 0.0), and with per-member noise a member of a K = 3 group equals the K = 1 group
of its generator bitwise. A BLAS whose batched kernel sums in another order would break
these assertions; the right tolerance there is FastSAC's fused-Adam one (rtol 1e-4, atol 1e-5
on parameters after 50 updates), since the error is last-bit rounding per step.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import torch
from tianshou.algorithm import SAC
from tianshou.data import Batch, ReplayBuffer

from harness.config import Config
from harness.envs import EnvBundle
from harness.grouped import GroupBatch, GroupedSAC, gather_batch
from harness.run import build_algorithm
from harness.seeding import seed_everything
from tests.helpers import train_updates

CPU = torch.device("cpu")
N_UPDATES = 50
SMALL = [32, 32]


def build(cfg: Config, envs: EnvBundle, seed: int) -> SAC:
    """The single run's algorithm for ``seed`` (its initial weights)."""
    seed_everything(seed)
    return build_algorithm(cfg, envs, CPU)


def generators(k: int, base: int = 100) -> list[torch.Generator]:
    return [torch.Generator().manual_seed(base + i) for i in range(k)]


def make_group(
    cfg: Config, envs: EnvBundle, k: int, noise: str = "shared", precision: str = "fp32"
) -> GroupedSAC:
    """Members seeded 0..k-1; per-member noise from generators seeded 100..100+k-1."""
    gens = generators(k) if noise == "per_member" else None
    algos = [build(cfg, envs, s) for s in range(k)]
    return GroupedSAC(algos, noise=noise, generators=gens, precision=precision)


def batches(buffer: ReplayBuffer, k: int, n: int, seed: int = 5) -> list[GroupBatch]:
    """``n`` group mini-batches of 256 with independent indices per member."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        idx = [rng.integers(0, len(buffer), 256) for _ in range(k)]
        out.append(gather_batch([buffer] * k, idx, CPU))
    return out


def member_batch(batch: GroupBatch, k: int) -> GroupBatch:
    """Member ``k``'s part of ``batch`` as a K = 1 batch."""
    fields = (batch.obs, batch.act, batch.rew, batch.terminated, batch.obs_next)
    return GroupBatch(*(t[k : k + 1].clone() for t in fields))


def losses(stats: Any) -> np.ndarray:
    """``[K, 5]``: actor, critic1, critic2 losses, alpha, alpha loss (0 for a fixed alpha)."""
    alpha_loss = stats.alpha_loss if stats.alpha_loss is not None else torch.zeros_like(stats.alpha)
    cols = [stats.actor_loss, stats.critic1_loss, stats.critic2_loss, stats.alpha, alpha_loss]
    return torch.stack(cols, 1).numpy()


def train_fast(algo: SAC, buffer: ReplayBuffer, n: int, seed: int = 123) -> np.ndarray:
    """``n`` FastSAC updates from a private copy of ``buffer`` (its sampler state included)."""
    return train_updates(algo, buffer, n, seed)


def train_k1(group: GroupedSAC, buffer: ReplayBuffer, n: int, seed: int = 123) -> np.ndarray:
    """The same mini-batches as :func:`train_fast` (drawn from a copy of the same sampler)."""
    buffer = copy.deepcopy(buffer)
    torch.manual_seed(seed)
    rows = []
    for _ in range(n):
        idx = buffer.sample_indices(256)
        rows.append(losses(group.update(gather_batch([buffer], [idx], CPU)))[0])
    return np.array(rows, dtype=np.float64)


def sac_state(algo: SAC) -> dict[str, Any]:
    """Parameters, targets, log alpha and every Adam state of a single run (alpha's too)."""
    state = {k: v.detach().clone() for k, v in algo.state_dict().items() if k != "_optimizers"}
    optims = [w._optim for w in algo._optimizers]
    if hasattr(algo.alpha, "_optim"):
        optims.append(algo.alpha._optim)
    for i, optim in enumerate(optims):
        for j, s in optim.state_dict()["state"].items():
            for key, value in s.items():
                state[f"optim{i}.{j}.{key}"] = value.clone()
    return state


def assert_same_state(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def group_tensors(group: GroupedSAC) -> dict[str, torch.Tensor]:
    """Every per-member tensor of a group (parameters, targets, alpha, Adam moments)."""
    state = group.state_dict()
    out = {k: v.detach() for k, v in state.items() if v.dim() > 0 and k != "active"}
    for name in ("actor_optim", "critic_optim", "alpha_optim"):
        optim = getattr(group, name)
        if optim is None:
            continue
        for i, p in enumerate(optim.param_groups[0]["params"]):
            for key, value in optim.state.get(p, {}).items():
                if key != "step":
                    out[f"{name}.{i}.{key}"] = value
    return out


def grads(group: GroupedSAC) -> dict[str, torch.Tensor]:
    return {n: p.grad.clone() for n, p in group.named_parameters() if p.grad is not None}


def assert_members(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor], members: list[int]):
    """Bitwise equal slices of ``members`` in every tensor."""
    assert a.keys() == b.keys()
    for key in a:
        for i in members:
            assert torch.equal(a[key][i], b[key][i]), f"{key}[{i}]"


def differs(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor], member: int) -> bool:
    return any(not torch.equal(a[key][member], b[key][member]) for key in a)


# ---------------------------------------------------------------------------- (a) K = 1


K1_CASES = [
    ("beta_omt", False, SMALL),
    ("tanh_normal", False, SMALL),
    ("tanh_normal", True, SMALL),
    ("normal", False, SMALL),
    ("beta_ad", False, SMALL),
    ("beta_omt", True, [256, 256]),
]


@pytest.mark.parametrize("dist,auto_alpha,hidden", K1_CASES)
def test_k1_group_is_fast_sac(
    envs: EnvBundle, replay: ReplayBuffer, dist: str, auto_alpha: bool, hidden: list[int]
) -> None:
    """A group of one equals FastSAC bitwise over 50 updates (see the module docstring): same
    losses; same parameters, targets, alpha and Adam moments (``write_member``). Beta-AD runs
    with ``ad_backend="torch"``; the last case is the paper's 256x256 network."""
    cfg = Config(dist=dist, auto_alpha=auto_alpha, ad_backend="torch", hidden_sizes=hidden)
    fast = build(cfg, envs, 0)
    group = GroupedSAC([build(cfg, envs, 0)])
    initial = group.member_state_dict(0)
    for key, value in initial.items():
        assert torch.equal(value, fast.state_dict()[key]), f"initial {key}"
    a, b = train_fast(fast, replay, N_UPDATES), train_k1(group, replay, N_UPDATES)
    assert np.isfinite(a).all() and a[:, 1].std() > 0
    assert np.array_equal(a, b)
    member = build(cfg, envs, 7)  # other weights: everything must be overwritten
    group.write_member(0, member)
    assert_same_state(sac_state(fast), sac_state(member))


def test_group_of_trained_runs_continues_them(envs: EnvBundle, replay: ReplayBuffer) -> None:
    """Stacking trained members copies their Adam moments: FastSAC trained 5 updates, then
    grouped, goes on bitwise as FastSAC itself (automatic alpha, its optimiser included)."""
    cfg = Config(dist="tanh_normal", auto_alpha=True, hidden_sizes=SMALL)
    fast = build(cfg, envs, 0)
    train_fast(fast, replay, 5, seed=1)
    group = GroupedSAC([copy.deepcopy(fast)])
    a, b = train_fast(fast, replay, 10), train_k1(group, replay, 10)
    assert np.array_equal(a, b)
    member = build(cfg, envs, 7)
    group.write_member(0, member)
    assert_same_state(sac_state(fast), sac_state(member))


# ---------------------------------------------------------------------------- member export


def test_member_export_is_the_single_run_format(envs: EnvBundle, replay: ReplayBuffer) -> None:
    """Member k's weights: ``SAC.state_dict`` keys and shapes (``[out, in]`` weights), a
    ``policy.state_dict()`` that loads strictly and acts as the group does, and a group
    rebuilt from the exported algorithms equals the original (Adam moments included)."""
    cfg = Config(dist="beta_omt", auto_alpha=True, hidden_sizes=SMALL)
    group = make_group(cfg, envs, 3)
    for k in range(3):
        assert_same_state(group.member_state_dict(k), sac_state(build(cfg, envs, k)))
    for batch in batches(replay, 3, 3):
        group.update(batch)
    obs = batches(replay, 3, 1, seed=9)[0].obs
    exported = []
    for k in range(3):
        algo = build(cfg, envs, 7)
        group.write_member(k, algo)
        exported.append(algo)
        policy = build(cfg, envs, 8).policy
        policy.load_state_dict(group.member_policy_state_dict(k), strict=True)
        with torch.no_grad():
            act = policy(Batch(obs=obs[k], info=Batch())).act
        assert torch.equal(act, group.act(obs, deterministic=True)[k])
    assert_members(group_tensors(GroupedSAC(exported)), group_tensors(group), [0, 1, 2])


def test_members_must_share_the_variant(envs: EnvBundle) -> None:
    """Members of another family or network shape are refused."""
    beta = build(Config(hidden_sizes=SMALL), envs, 0)
    with pytest.raises(ValueError, match="distribution family"):
        GroupedSAC([beta, build(Config(dist="normal", hidden_sizes=SMALL), envs, 1)])
    with pytest.raises(ValueError, match="actor architecture"):
        GroupedSAC([beta, build(Config(hidden_sizes=[16, 16]), envs, 1)])


# ---------------------------------------------------------------------------- (b) isolation


def _perturb_data(batch: GroupBatch, j: int) -> GroupBatch:
    out = GroupBatch(*(t.clone() for t in vars(batch).values()))
    out.obs[j] += 0.5
    out.obs_next[j] -= 0.5
    out.rew[j] += 1.0
    return out


def _perturb_params(group: GroupedSAC, j: int) -> None:
    with torch.no_grad():
        for p in group.parameters():
            p[j] += 0.01


def _run(group: GroupedSAC, data: list[GroupBatch], seed: int = 3) -> dict[str, torch.Tensor]:
    torch.manual_seed(seed)
    for batch in data:
        group.update(batch)
    return grads(group)


ISOLATION = [
    ("tanh_normal", "shared", 1, "fp32"),
    ("normal", "shared", 1, "fp32"),
    ("beta_omt", "per_member", 0, "fp32"),
    ("beta_omt", "per_member", 2, "bf16"),
]


@pytest.mark.parametrize("what", ["data", "params"])
@pytest.mark.parametrize("dist,noise,j,precision", ISOLATION)
def test_members_are_isolated(
    envs: EnvBundle,
    replay: ReplayBuffer,
    dist: str,
    noise: str,
    j: int,
    precision: str,
    what: str,
) -> None:
    """K = 3: perturbing member j's mini-batches (or its parameters) leaves the gradients and
    every tensor of the other members bitwise unchanged after 3 updates (same torch seed).

    Shared noise is one draw for [K, B, A]: Gaussian noise is a fixed count of normals per
    element, so the other members' noise does not move. Torch's Beta sampler is a rejection
    sampler whose consumption of the stream depends on the concentrations, so with shared
    noise Beta families are isolated only in distribution (see
    :func:`test_shared_beta_noise_couples_the_draws`); per-member noise makes them bitwise
    isolated too.
    """
    cfg = Config(dist=dist, hidden_sizes=SMALL)
    data = batches(replay, 3, 3)
    ref = make_group(cfg, envs, 3, noise, precision)
    pert = make_group(cfg, envs, 3, noise, precision)
    if what == "params":
        _perturb_params(pert, j)
    else:
        data_p = [_perturb_data(b, j) for b in data]
    grads_ref = _run(ref, data)
    grads_pert = _run(pert, data if what == "params" else data_p)
    others = [i for i in range(3) if i != j]
    assert_members(grads_ref, grads_pert, others)
    assert_members(group_tensors(ref), group_tensors(pert), others)
    assert differs(group_tensors(ref), group_tensors(pert), j)


def test_shared_beta_noise_couples_the_draws(envs: EnvBundle, replay: ReplayBuffer) -> None:
    """The documented limit of shared noise for Beta families: a change of the *last* member's
    data moves member 0's later draws once a rejection decision of member 2 flips (torch's
    Marsaglia-Tsang sampler accepts most proposals, so flips are rare: here within 3
    updates). Every draw is still exact: the stream after a stopping time is again i.i.d.
    Per-member noise (above) has no such coupling."""
    cfg = Config(dist="beta_omt", hidden_sizes=SMALL)
    data = batches(replay, 3, 3)
    ref, pert = make_group(cfg, envs, 3), make_group(cfg, envs, 3)
    assert differs(_run(ref, data), _run(pert, [_perturb_data(b, 2) for b in data]), 0)


FREEZE = [("tanh_normal", "shared", "rew"), ("beta_omt", "per_member", "obs_next")]


@pytest.mark.parametrize("dist,noise,field", FREEZE)
def test_diverged_member_is_frozen(
    envs: EnvBundle, replay: ReplayBuffer, dist: str, noise: str, field: str
) -> None:
    """A NaN in member 1's reward (critic loss) or next observation (target distribution)
    freezes member 1 only: ``finite``/``active`` flag it, its parameters, targets and Adam
    moments stay as before the update for all later updates, and members 0 and 2 are bitwise
    the members of a group in which nothing diverged."""
    cfg = Config(dist=dist, hidden_sizes=SMALL)
    data = batches(replay, 3, 5)
    ref, test = make_group(cfg, envs, 3, noise), make_group(cfg, envs, 3, noise)
    before = {k: v.clone() for k, v in group_tensors(test).items()}
    poisoned = GroupBatch(*(t.clone() for t in vars(data[0]).values()))
    getattr(poisoned, field)[1, 7] = float("nan")
    torch.manual_seed(3)
    flags = [test.update(poisoned)] + [test.update(b) for b in data[1:]]
    _run(ref, data)
    for stats in flags:
        assert stats.finite.tolist() == [True, False, True]
        assert stats.active.tolist() == [True, False, True]
        assert np.isfinite(losses(stats)[[0, 2]]).all()
    after = group_tensors(test)
    for key, value in after.items():
        expected = before[key][1] if key in before else torch.zeros_like(value[1])
        assert torch.equal(value[1], expected), key
    assert_members(group_tensors(ref), after, [0, 2])


# ---------------------------------------------------------------------------- (c) K > 1


def test_group_members_equal_k1_groups_with_their_noise(
    envs: EnvBundle, replay: ReplayBuffer
) -> None:
    """Per-member noise: each member of a K = 3 group (Beta-OMT, automatic alpha) equals the
    K = 1 group of its seed and generator bitwise over 50 updates (losses and all tensors).
    With the K = 1 test above, member k is FastSAC with seed k fed the same noise stream."""
    cfg = Config(dist="beta_omt", auto_alpha=True, hidden_sizes=SMALL)
    group = make_group(cfg, envs, 3, "per_member")
    gens = generators(3)
    singles = [
        GroupedSAC([build(cfg, envs, k)], noise="per_member", generators=[gens[k]])
        for k in range(3)
    ]
    for batch in batches(replay, 3, N_UPDATES):
        rows = losses(group.update(batch))
        for k, single in enumerate(singles):
            assert np.array_equal(rows[k], losses(single.update(member_batch(batch, k)))[0])
    for k, single in enumerate(singles):
        one = group_tensors(single)
        assert_members({key: v[k : k + 1] for key, v in group_tensors(group).items()}, one, [0])


def _loss_curves(make: Callable[[], list[GroupedSAC]], data: list[GroupBatch], seed: int):
    groups = make()
    torch.manual_seed(seed)
    rows = []
    for batch in data:
        if len(groups) == 1:
            rows.append(losses(groups[0].update(batch))[:, :3])
        else:
            per = [g.update(member_batch(batch, k)) for k, g in enumerate(groups)]
            rows.append(np.stack([losses(s)[0, :3] for s in per]))
    return np.array(rows)  # [updates, K, 3]


def test_shared_noise_group_matches_single_runs_statistically(
    envs: EnvBundle, replay: ReplayBuffer
) -> None:
    """Shared noise (the default): a K = 3 group and three K = 1 groups on the same data differ
    only in which random numbers each member draws, so their loss curves must differ no more
    than one single run differs from itself under another torch seed.

    Tolerance: the per-member mean relative critic-loss difference over 50 updates (group vs
    single runs, seed 1) is at most 2x that of single runs seed 1 vs seed 2 (measured: 0.03
    vs 0.035), and the members' mean losses agree within 5 %.
    """
    cfg = Config(dist="beta_omt", hidden_sizes=SMALL)
    data = batches(replay, 3, N_UPDATES)

    def singles() -> list[GroupedSAC]:
        return [GroupedSAC([build(cfg, envs, k)]) for k in range(3)]

    grouped = _loss_curves(lambda: [make_group(cfg, envs, 3)], data, seed=1)
    one, other = _loss_curves(singles, data, seed=1), _loss_curves(singles, data, seed=2)

    def rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return (np.abs(a - b) / np.abs(b)).mean(0)[:, 1:]  # [K, critic1/critic2]

    assert (rel(grouped, one) <= 2 * rel(other, one)).all()
    means_g, means_1 = grouped.mean(0)[:, 1:], one.mean(0)[:, 1:]
    np.testing.assert_allclose(means_g, means_1, rtol=0.05)


# ---------------------------------------------------------------------------- bf16


def test_bf16_update_is_close_to_fp32_and_keeps_fp32_state(
    envs: EnvBundle, replay: ReplayBuffer
) -> None:
    """``precision="bf16"``: the update's hidden layers run in bfloat16, nothing else.

    Same members, same mini-batch, same torch seed: the first update's losses and gradients
    differ from fp32 (so the bf16 path ran) by what bfloat16's 8-bit mantissa allows
    (relative 2e-2 on losses, gradient cosine above 0.99); every parameter, target, alpha and
    Adam moment stays float32; acting (outside the update) is float32 and bitwise fp32's.
    """
    cfg = Config(dist="beta_omt", hidden_sizes=[256, 256])
    fp32, bf16 = (
        make_group(cfg, envs, 2, "per_member"),
        make_group(cfg, envs, 2, "per_member", "bf16"),
    )
    obs = torch.as_tensor(replay.obs[:8], dtype=torch.float32).expand(2, 8, -1)
    assert torch.equal(fp32.act(obs, True), bf16.act(obs, True))
    (batch,) = batches(replay, 2, 1)
    torch.manual_seed(0)
    lf = losses(fp32.update(batch))
    torch.manual_seed(0)
    lb = losses(bf16.update(batch))
    assert not np.array_equal(lf, lb)
    np.testing.assert_allclose(lb[:, :3], lf[:, :3], rtol=2e-2)
    for name, g32 in grads(fp32).items():
        g16 = grads(bf16)[name]
        assert g16.dtype == torch.float32
        cos = torch.nn.functional.cosine_similarity(g32.flatten(), g16.flatten(), dim=0)
        assert cos > 0.99, (name, float(cos))
    assert all(t.dtype == torch.float32 for t in group_tensors(bf16).values())
    assert bf16.hidden_dtype is None and bf16.act(obs, True).dtype == torch.float32


def test_bf16_needs_seeds_and_is_recorded(tmp_path: Any) -> None:
    from harness.config import UsageError, parse_command

    with pytest.raises(UsageError, match="--precision bf16 needs --seeds"):
        parse_command(["--precision", "bf16", "--seed", "1"])
    with pytest.raises(UsageError, match="--reference-update"):
        parse_command(["--seeds", "0", "1", "--reference-update"])
    cmd = parse_command(["--precision", "bf16", "--seeds", "0", "1"])
    assert cmd.config.precision == "bf16" and cmd.config.to_dict()["precision"] == "bf16"
    with pytest.raises(ValueError, match="unknown precision"):
        GroupedSAC([], precision="fp16")
