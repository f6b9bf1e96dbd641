"""The SAC update (``harness.update.GroupedSAC``) against Tianshou's own ``SAC.update``.

Members are built by ``build_algorithm`` after ``seed_everything(seed_k)``, so member k starts
from the weights of seed k; both sides draw the same mini-batch indices (a copy of the same
buffer sampler) and the same noise stream (a generator seeded as the reference's global one).

What is exact and what is not. The update is Tianshou's arithmetic op for op, but a batched
``baddbmm`` is not the kernel ``F.linear`` runs, and the kernels differ between CPUs (AVX2,
AVX-512, AMX). So the engine equals Tianshou to float32 rounding: ``tests.helpers.tolerance``
allows
``n * ULPS_PER_UPDATE`` float32 epsilons of relative error after ``n`` updates (each update
rounds through reductions of up to 256 terms, ~sqrt(256) = 16 ulps, in the forward pass and
again in both backward products and Adam; 64 bounds that with room, and the error of one
update feeds the next at most linearly over the few dozen updates compared). What must be
exact is exact: the mini-batch indices, the noise streams (generator states after the
updates) and, within one group, the isolation of members (every op is per member, so a
member's bits cannot depend on another member's values).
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

from harness import tianshou_compat as compat
from harness.batches import GroupBatch, gather_batch
from harness.config import Config
from harness.envs import EnvBundle
from harness.policy import build_algorithm
from harness.seeding import seed_everything
from harness.stacking import member_view, optim_links, stacked_states
from harness.update import GroupedSAC
from tests.helpers import tolerance, train_updates

CPU = torch.device("cpu")
N_UPDATES = 50
SMALL = [32, 32]


def close(a: Any, b: Any, n_updates: int, what: str = "") -> None:
    tol = tolerance(n_updates)
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=tol, atol=tol, err_msg=what)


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


def sac_state(algo: SAC) -> dict[str, Any]:
    """Parameters, targets, log alpha and every Adam state of a single run (alpha's too)."""
    state = {
        k: v.detach().clone() for k, v in algo.state_dict().items() if k != compat.OPTIMIZERS_KEY
    }
    optims = compat.torch_optimizers(algo)
    for i, optim in enumerate(optims):
        for j, s in optim.state_dict()["state"].items():
            for key, value in s.items():
                state[f"optim{i}.{j}.{key}"] = value.clone()
    return state


def group_member_state(group: GroupedSAC, k: int, algo: SAC) -> dict[str, Any]:
    """Member ``k`` of ``group`` as :func:`sac_state` reads a single run: its parameters
    (``member_state_dict``) and the group's Adam states of its slices, under the keys of
    ``algo``'s optimisers (``algo``, a harness algorithm of the same variant, gives only the
    parameter order)."""
    state = group.member_state_dict(k)
    optims = compat.torch_optimizers(algo)
    links = {id(link.member): link for link in optim_links(group, algo)}
    for i, optim in enumerate(optims):
        link = links[id(optim)]
        by_param = {
            id(p.member): (p, s) for p, s in zip(link.params, stacked_states(link), strict=True)
        }
        for j, param in enumerate(optim.param_groups[0]["params"]):
            stacked, stacked_state = by_param[id(param)]
            for key, value in stacked_state.items():
                view = value.clone() if key == "step" else member_view(value, k, stacked.layout)
                state[f"optim{i}.{j}.{key}"] = view
    return state


def assert_same_state(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def group_tensors(group: GroupedSAC) -> dict[str, torch.Tensor]:
    """Every per-member tensor of a group (parameters, targets, alpha, Adam moments)."""
    state = group.state_dict()
    out = {k: v.detach() for k, v in state.items() if v.dim() > 0 and k != "active"}
    flats = {"actor_optim": group.flats["actor"], "critic_optim": group.flats["critics"]}
    for name in ("actor_optim", "critic_optim", "alpha_optim"):
        optim = getattr(group, name)
        if optim is None:
            continue
        (p,) = optim.param_groups[0]["params"]
        for key, value in optim.state.get(p, {}).items():
            if key != "step":  # per member: the storage's per-layer views [K, ...]
                views = flats[name].views(value) if name in flats else [value]
                for i, view in enumerate(views):
                    out[f"{name}.{i}.{key}"] = view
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


K1_CASES = [  # dist, auto alpha, hidden sizes, fused Adam, Beta-AD backend, updates
    ("beta_omt", False, SMALL, False, "torch", N_UPDATES),
    ("tanh_normal", False, SMALL, False, "torch", N_UPDATES),
    ("tanh_normal", True, SMALL, False, "torch", N_UPDATES),
    ("normal", False, SMALL, False, "torch", N_UPDATES),
    ("beta_ad", False, SMALL, False, "torch", N_UPDATES),
    ("beta_ad", True, [16, 16], False, "tfp", 10),
    ("beta_omt", True, [256, 256], False, "torch", N_UPDATES),
    ("tanh_normal", False, SMALL, True, "torch", N_UPDATES),
]


class IndexLog:
    """Every ``sample_indices`` draw of a buffer (patched on the class)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.calls: list[np.ndarray] = []
        original = ReplayBuffer.sample_indices

        def sample_indices(buf: ReplayBuffer, batch_size: int | None) -> np.ndarray:
            idx = original(buf, batch_size)
            self.calls.append(np.array(idx))
            return idx

        monkeypatch.setattr(ReplayBuffer, "sample_indices", sample_indices)

    def take(self) -> list[np.ndarray]:
        calls, self.calls = self.calls, []
        return calls


def train_reference(algo: SAC, buffer: ReplayBuffer, n: int, seed: int = 123) -> np.ndarray:
    """``n`` Tianshou ``SAC.update`` calls from a private copy of ``buffer``."""
    return train_updates(algo, buffer, n, seed)


def train_k1(group: GroupedSAC, buffer: ReplayBuffer, n: int) -> np.ndarray:
    """The same mini-batches as :func:`train_reference` (a copy of the same sampler)."""
    buffer = copy.deepcopy(buffer)
    rows = []
    for _ in range(n):
        idx = buffer.sample_indices(256)
        rows.append(losses(group.update(gather_batch([buffer], [idx], CPU)))[0])
    return np.array(rows, dtype=np.float64)


def k1_group(algo: SAC, seed: int = 123, **kw: Any) -> tuple[GroupedSAC, torch.Generator]:
    """A group of one of ``algo`` whose noise stream is ``torch.manual_seed(seed)``'s."""
    generator = torch.Generator().manual_seed(seed)
    return GroupedSAC([algo], noise="per_member", generators=[generator], **kw), generator


def assert_close_state(a: dict[str, Any], b: dict[str, Any], n_updates: int) -> None:
    assert a.keys() == b.keys()
    for key in a:
        close(a[key], b[key], n_updates, key)


@pytest.mark.parametrize("dist,auto_alpha,hidden,fused,backend,n", K1_CASES)
def test_k1_update_matches_tianshou(
    envs: EnvBundle,
    replay: ReplayBuffer,
    monkeypatch: pytest.MonkeyPatch,
    dist: str,
    auto_alpha: bool,
    hidden: list[int],
    fused: bool,
    backend: str,
    n: int,
) -> None:
    """A group of one against Tianshou's ``SAC.update`` over ``n`` updates: the same
    mini-batch indices and noise stream, bitwise; losses, parameters, targets, alpha and Adam
    moments within float32 rounding (:func:`tolerance`). Every family runs; Beta-AD on both
    backends (TFP, the default, with a 16x16 network and 10 updates: each TFP call is slow);
    the 256x256 case is the paper's network; the last case runs Adam's fused kernel."""
    cfg = Config(dist=dist, auto_alpha=auto_alpha, ad_backend=backend, hidden_sizes=hidden)
    reference = build(cfg, envs, 0)
    group, generator = k1_group(build(cfg, envs, 0), fused_adam=fused)
    for key, value in group.member_state_dict(0).items():
        assert torch.equal(value, reference.state_dict()[key]), f"initial {key}"
    log = IndexLog(monkeypatch)
    a = train_reference(reference, replay, n)
    ref_indices, ref_stream = log.take(), torch.get_rng_state()
    b = train_k1(group, replay, n)
    assert all(np.array_equal(x, y) for x, y in zip(ref_indices, log.take(), strict=True))
    assert torch.equal(generator.get_state(), ref_stream)
    assert np.isfinite(a).all() and a[:, 1].std() > 0
    close(b, a, n, "losses")
    assert_close_state(group_member_state(group, 0, reference), sac_state(reference), n)


def test_group_of_trained_runs_continues_them(envs: EnvBundle, replay: ReplayBuffer) -> None:
    """Stacking trained members copies their Adam moments: a Tianshou SAC trained 5 updates,
    then grouped, goes on as Tianshou itself (automatic alpha, its optimiser included)."""
    cfg = Config(dist="tanh_normal", auto_alpha=True, hidden_sizes=SMALL)
    reference = build(cfg, envs, 0)
    train_reference(reference, replay, 5, seed=1)
    group, _ = k1_group(copy.deepcopy(reference))
    a, b = train_reference(reference, replay, 10), train_k1(group, replay, 10)
    close(b, a, 15, "losses")
    assert_close_state(group_member_state(group, 0, reference), sac_state(reference), 15)


# ---------------------------------------------------------------------------- member export


def test_member_export_is_the_single_run_format(envs: EnvBundle, replay: ReplayBuffer) -> None:
    """Member k's weights: ``SAC.state_dict`` keys and shapes (``[out, in]`` weights), a
    ``policy.state_dict()`` that loads strictly and acts as the group does (to rounding: its
    ``nn.Linear`` runs ``F.linear``, the group ``baddbmm``), and a group rebuilt from
    algorithms holding the exported state (``SAC.load_state_dict`` and the Adam states
    Tianshou's optimisers load) equals the original (Adam moments included)."""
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
        load_member(algo, group_member_state(group, k, algo))
        exported.append(algo)
        policy = build(cfg, envs, 8).policy
        policy.load_state_dict(group.member_policy_state_dict(k), strict=True)
        with torch.no_grad():
            act = policy(Batch(obs=obs[k], info=Batch())).act
        close(act, group.act(obs, deterministic=True)[k], 1, "evaluation action")
    rebuilt = GroupedSAC(exported, noise="shared")
    assert_members(group_tensors(rebuilt), group_tensors(group), [0, 1, 2])


def load_member(algo: SAC, state: dict[str, Any]) -> None:
    """Load :func:`group_member_state`'s parameters and Adam states into ``algo`` (through
    ``SAC.load_state_dict`` and ``torch.optim.Optimizer.load_state_dict``)."""
    params = {k: v for k, v in state.items() if not k.startswith("optim")}
    algo.load_state_dict({**algo.state_dict(), **params})
    optims = compat.torch_optimizers(algo)
    for i, optim in enumerate(optims):
        saved = optim.state_dict()
        prefix = f"optim{i}."
        for key, value in state.items():
            if key.startswith(prefix):
                j, name = key[len(prefix) :].split(".")
                saved["state"].setdefault(int(j), {})[name] = value.clone()
        optim.load_state_dict(saved)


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


@pytest.mark.parametrize("hidden", [SMALL, [256, 256]], ids=["32x32", "256x256"])
def test_group_members_equal_k1_groups_with_their_noise(
    envs: EnvBundle, replay: ReplayBuffer, hidden: list[int]
) -> None:
    """Per-member noise: each member of a K = 3 group (Beta-OMT, automatic alpha) equals the
    K = 1 group of its seed and generator over 50 updates, to float32 rounding (losses and
    all tensors), and draws the same noise stream bitwise. At 256x256 the group's heads,
    critic outputs and first layers run through ``StackedLinear``, the K = 1 groups' through
    ``torch.baddbmm``, so their tensors differ by more than in-kernel rounding where Adam
    divides a rounding-level gradient by a rounding-level second moment: there at least
    99.9 % of every tensor's elements must be within the tolerance and all within 10 x lr."""
    cfg = Config(dist="beta_omt", auto_alpha=True, hidden_sizes=hidden)
    group = make_group(cfg, envs, 3, "per_member")
    gens = generators(3)
    singles = [
        GroupedSAC([build(cfg, envs, k)], noise="per_member", generators=[gens[k]])
        for k in range(3)
    ]
    for n, batch in enumerate(batches(replay, 3, N_UPDATES), start=1):
        rows = losses(group.update(batch))
        for k, single in enumerate(singles):
            close(rows[k], losses(single.update(member_batch(batch, k)))[0], n, f"member {k}")
    tol = tolerance(N_UPDATES)
    for k, single in enumerate(singles):
        grouped = group_tensors(group)
        for key, value in group_tensors(single).items():
            if hidden == SMALL:
                close(grouped[key][k], value[0], N_UPDATES, f"{key}[{k}]")
                continue
            a, b = np.asarray(grouped[key][k]), np.asarray(value[0])
            within = np.abs(a - b) <= tol + tol * np.abs(b)
            assert within.mean() >= 0.999, f"{key}[{k}]: {within.mean():.5f} within"
            assert np.abs(a - b).max() <= 10 * cfg.critic_lr, key
        assert torch.equal(group.generators[k].get_state(), single.generators[0].get_state())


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
    """Shared noise (``noise="shared"``; per-member noise is the default): a K = 3 group and
    three K = 1 groups on the same data differ only in which random numbers each member draws,
    so their loss curves must differ no more than one single run differs from itself under
    another torch seed.

    Tolerance: the per-member mean relative critic-loss difference over 50 updates (group vs
    single runs, seed 1) is at most 2x that of single runs seed 1 vs seed 2 (measured: 0.03
    vs 0.035), and the members' mean losses agree within 5 %.
    """
    cfg = Config(dist="beta_omt", hidden_sizes=SMALL)
    data = batches(replay, 3, N_UPDATES)

    def singles() -> list[GroupedSAC]:
        return [GroupedSAC([build(cfg, envs, k)], noise="shared") for k in range(3)]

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
    assert bf16.act(obs, True).dtype == torch.float32


def test_precision_is_parsed_and_recorded() -> None:
    """``--precision bf16`` (faked fast hardware) applies to ``--seed`` and ``--seeds`` runs,
    never to ``--reference-update``; ``auto`` resolves to what pays."""
    from harness.config import parse_command
    from harness.exits import UsageError

    native = {"SACBETA_FAKE_BF16": "native"}
    with pytest.MonkeyPatch.context() as mp:
        for key, value in native.items():
            mp.setenv(key, value)
        assert parse_command(["--precision", "bf16", "--seed", "1"]).config.precision == "bf16"
        cmd = parse_command(["--precision", "auto", "--seeds", "0", "1"])
        assert cmd.config.precision == "bf16" and cmd.config.variant == "beta_omt-bf16"
        with pytest.raises(UsageError, match="--reference-update"):
            parse_command(["--precision", "bf16", "--reference-update"])
        mp.setenv("SACBETA_FAKE_BF16", "slow")
        assert parse_command(["--precision", "auto"]).config.precision == "fp32"
    with pytest.raises(UsageError, match="--reference-update"):
        parse_command(["--seeds", "0", "1", "--reference-update"])
    with pytest.raises(ValueError, match="unknown precision"):
        GroupedSAC([], precision="fp16")


@pytest.mark.parametrize("fan_in,fan_out", [(256, 3), (64, 1), (11, 64), (5, 4), (64, 64)])
def test_stacked_linear_gradients(fan_in: int, fan_out: int) -> None:
    """:class:`StackedLinear`'s own backward (every branch: narrow output, output 1, narrow
    input, wide) against finite differences in float64 (``gradcheck``) and against autograd
    through ``torch.baddbmm`` in float32."""
    from harness.stacked_ops import StackedLinear

    gen = torch.Generator().manual_seed(0)

    def inputs(dtype: torch.dtype, k: int, b: int) -> list[torch.Tensor]:
        shapes = [(k, b, fan_in), (k, fan_in, fan_out), (k, 1, fan_out)]
        return [torch.randn(s, generator=gen, dtype=dtype, requires_grad=True) for s in shapes]

    small = inputs(torch.float64, 2, 5)
    assert torch.autograd.gradcheck(StackedLinear.apply, small)
    x, w, b = inputs(torch.float32, 3, 32)
    grad = torch.randn(3, 32, fan_out, generator=gen)
    mine = torch.autograd.grad(StackedLinear.apply(x, w, b), (x, w, b), grad)
    out = torch.baddbmm(b, x, w)
    ref = torch.autograd.grad(out, (x, w, b), grad)
    torch.testing.assert_close(StackedLinear.apply(x, w, b), out)
    for m, r in zip(mine, ref, strict=True):
        torch.testing.assert_close(m, r)


def test_foreach_adam_is_the_per_tensor_adam_bitwise() -> None:
    """The group's Adam runs in torch's foreach form on the CPU; it calls the per-tensor
    kernels of the loop form (torch's CPU default, Tianshou's), so the bits are the same."""
    shapes = [(1, 11, 64), (1, 1, 64), (1, 64, 3), (1, 1, 3)]
    final = []
    for foreach in (False, True):
        gen = torch.Generator().manual_seed(0)
        params = [torch.nn.Parameter(torch.randn(s, generator=gen)) for s in shapes]
        optim = torch.optim.Adam(params, lr=3e-4, foreach=foreach)
        for _ in range(20):
            for p in params:
                p.grad = torch.randn(p.shape, generator=gen)
            optim.step()
        final.append([p.detach().clone() for p in params])
    assert all(torch.equal(a, b) for a, b in zip(*final, strict=True))


def test_one_tensor_state_reads_a_per_layer_adam() -> None:
    """A checkpoint's Adam over per-layer tensors loads as the Adam over their storage."""
    from harness.stacking import one_tensor_state

    torch.manual_seed(0)
    shapes = [(2, 5, 4), (2, 1, 4), (2, 4, 1), (2, 1, 1)]
    layers = [torch.randn(s) for s in shapes]
    flat = torch.cat([t.flatten() for t in layers])
    per_layer = torch.optim.Adam(layers, lr=1e-3, foreach=True)
    one = torch.optim.Adam([flat], lr=1e-3, foreach=True)
    fresh = one_tensor_state(torch.optim.Adam(layers).state_dict())
    assert fresh["state"] == {} and fresh["param_groups"][0]["params"] == [0]
    for _ in range(3):
        grads = [torch.randn(s) for s in shapes]
        for t, g in zip(layers, grads):
            t.grad = g
        flat.grad = torch.cat([g.flatten() for g in grads])
        per_layer.step()
        one.step()
    loaded = torch.optim.Adam([flat.clone()], lr=1e-3, foreach=True)
    loaded.load_state_dict(one_tensor_state(per_layer.state_dict()))
    (p,) = loaded.param_groups[0]["params"]
    for key, value in one.state[flat].items():
        assert torch.equal(loaded.state[p][key], value), key
    assert one_tensor_state(one.state_dict()) == one.state_dict()
