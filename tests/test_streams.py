"""Batched per-member-stream samples (``distributions.streams.rsample_streams``) equal the loop.

The reference is the per-member loop of a group with ``noise="per_member"``
(``harness.update.sample_member`` / ``harness.policy.sample_actions``): member k builds its own
distribution from ``raw1[k], raw2[k]``, ``rsample``-s it inside
``harness.streams.drawing_from(generators[k])`` and takes ``log_prob`` of the sample; actions
and log-probs are stacked. The batched path builds one distribution of ``[K, B, A]`` and calls
``rsample_streams``. For every family, Beta ablation, Beta-AD backend and K in {1, 3}, bit for
bit (equal bit patterns, NaNs included): the samples, log pi, the gradients of an actor-style
loss w.r.t. the raw head outputs, and the generators' states afterwards (and torch's global
generators untouched). The ``softplus`` ablation is bitwise only for B * A a multiple of 32
(torch's softplus kernel; see ``distributions/streams.py``), so it is tested at B = 32.
Beta-AD with TFP samples all members in one session run, whose member k is exactly a separate
``sample_beta_with_grads`` call with member k's seed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest
import torch
from torch.distributions import Independent

from distributions import streams
from distributions.beta import (
    SAMPLE_EPS,
    InvalidConcentrationError,
    NonFiniteGradientError,
    clamp_sample,
)
from distributions.registry import DistOptions, get_family
from harness.streams import drawing_from

A = 3
ALPHA = 0.2

# (family, ablation, backend); B = 32 for softplus: torch's softplus kernel rounds its SIMD
# body and its scalar tail differently, so its batched values equal the members' only when
# B * A is a multiple of 32 (see distributions/streams.py); every other op is position-free.
BETA_ABLATIONS = [(), ("no_clip",), ("softplus",), ("non_concave",), ("no_clip", "softplus")]
CASES = [
    *[("beta_omt", abl, "tfp") for abl in BETA_ABLATIONS],
    *[("beta_ad", abl, "tfp") for abl in BETA_ABLATIONS],
    *[("beta_ad", abl, "torch") for abl in BETA_ABLATIONS],
    ("normal", (), "tfp"),
    ("tanh_normal", (), "tfp"),
]


def _case_id(case: tuple) -> str:
    family, abl, backend = case
    return "-".join([family, *(["torch"] if backend == "torch" else []), *abl]) or family


def _needs_tfp(family: str, backend: str) -> None:
    if family == "beta_ad" and backend == "tfp":
        pytest.importorskip("tensorflow_probability")


def _raw(
    k: int, b: int, seed: int, family: str, ablation: tuple, device: str = "cpu"
) -> tuple[torch.Tensor, ...]:
    """Raw head outputs ``[K, B, A]`` (leaves): N(0, 1.5^2), some beyond the clip interval
    [-20, 2]; unclipped Beta heads also get concentrations e^25 whose samples are clamped."""
    g = torch.Generator().manual_seed(seed)
    raw1 = torch.randn(k, b, A, generator=g) * 1.5
    raw2 = torch.randn(k, b, A, generator=g) * 1.5
    raw1[:, 0, 0], raw2[:, 1, 1] = 2.5, -21.0  # clipped (unless no_clip)
    if family.startswith("beta") and "no_clip" in ablation and "softplus" not in ablation:
        raw1[-1, 2, 0] = 25.0  # alpha = 7e10, beta ~ 1: z rounds to 1 -> clamped
        raw2[-1, 3, 2] = 25.0  # z ~ 1e-11 -> clamped
    return raw1.to(device).requires_grad_(), raw2.to(device).requires_grad_()


def _generators(k: int, seed: int, device: str = "cpu") -> list[torch.Generator]:
    return [torch.Generator(device=device).manual_seed(seed * 100 + i) for i in range(k)]


def _copies(generators: Sequence[torch.Generator]) -> list[torch.Generator]:
    out = []
    for g in generators:
        c = torch.Generator(device=g.device)
        c.set_state(g.get_state())
        out.append(c)
    return out


def _critic(act: torch.Tensor) -> torch.Tensor:
    """A fixed nonlinear stand-in for min_i Q_i(s, a): ``[K, B, 1]``."""
    w = torch.linspace(-1.0, 1.0, act.shape[-1], device=act.device)
    return (torch.sin(act) * w).sum(-1, keepdim=True) - 0.3 * act.pow(2).sum(-1, keepdim=True)


def _loop(family, options, raw1, raw2, generators):
    """The per-member loop (harness sample_member + sample_actions): z, action, log pi."""
    zs, acts, log_probs = [], [], []
    for r1, r2, g in zip(raw1.unbind(0), raw2.unbind(0), generators, strict=True):
        with drawing_from(g, r1.device):
            dist = Independent(family.make(r1, r2, options), 1)
            z = dist.rsample()
            log_prob = dist.log_prob(z).unsqueeze(-1)
        zs.append(z)
        acts.append(family.to_action(z))
        log_probs.append(log_prob)
    return torch.stack(zs), torch.stack(acts), torch.stack(log_probs)


def _batched(family, options, raw1, raw2, generators):
    """The same with one batched distribution and :func:`rsample_streams`."""
    base = family.make(raw1, raw2, options)
    z = streams.rsample_streams(base, generators)
    log_prob = Independent(base, 1).log_prob(z).unsqueeze(-1)
    return z, family.to_action(z), log_prob


def _run(path, family, options, raw1, raw2, generators, grad: bool = True):
    """Outputs of ``path`` and the gradients of the actor-style loss w.r.t. raw1, raw2."""
    if not grad:
        with torch.no_grad():
            return path(family, options, raw1, raw2, generators), None
    z, act, log_prob = path(family, options, raw1, raw2, generators)
    loss = (ALPHA * log_prob - _critic(act)).mean(1).sum()  # per-member mean, summed
    grads = torch.autograd.grad(loss, [raw1, raw2])
    return (z, act, log_prob), grads


_BITS = {torch.float32: torch.int32, torch.float64: torch.int64}


def _assert_bitwise(xs: Sequence[torch.Tensor], ys: Sequence[torch.Tensor], what: str) -> None:
    """Equal bit patterns (stricter than ``torch.equal``: the sign of 0 and NaNs count too)."""
    for i, (x, y) in enumerate(zip(xs, ys, strict=True)):
        assert x.shape == y.shape and x.dtype == y.dtype, f"{what}[{i}]: {x.shape} vs {y.shape}"
        bits = _BITS.get(x.dtype)
        same = torch.equal(x.view(bits), y.view(bits)) if bits else torch.equal(x, y)
        assert same, f"{what}[{i}]: {(x != y).sum().item()} elements differ"


def _global_states() -> list[torch.Tensor]:
    cuda = torch.cuda.get_rng_state_all() if torch.cuda.is_initialized() else []
    return [torch.get_rng_state(), *cuda]


def _compare(case: tuple, k: int, b: int, seed: int, grad: bool = True, device="cpu") -> dict:
    """Batched vs loop on copies of the same generators: bitwise outputs, gradients and
    generator states; the global generators stay as they were (the loop swaps them back)."""
    family_name, ablation, backend = case
    _needs_tfp(family_name, backend)
    family = get_family(family_name)
    options = DistOptions(ablation=ablation, ad_backend=backend)
    raw1, raw2 = _raw(k, b, seed, family_name, ablation, device)
    gens = _generators(k, seed, device)
    ref_gens = _copies(gens)
    global_states = _global_states()
    got, got_grads = _run(_batched, family, options, raw1, raw2, gens, grad)
    _assert_bitwise(_global_states(), global_states, "global generator states")
    ref, ref_grads = _run(_loop, family, options, raw1, raw2, ref_gens, grad)
    _assert_bitwise(_global_states(), global_states, "global generator states (loop)")
    _assert_bitwise(got, ref, "z, action, log pi")
    if grad:
        _assert_bitwise(got_grads, ref_grads, "d loss / d raw1, raw2")
    states = [g.get_state() for g in gens]
    _assert_bitwise(states, [g.get_state() for g in ref_gens], "generator states")
    # every generator was drawn from
    fresh = _generators(k, seed, device)
    assert not any(torch.equal(s, g.get_state()) for s, g in zip(states, fresh, strict=True))
    return {"z": got[0], "grads": got_grads, "raw": (raw1, raw2), "family": family}


@pytest.mark.parametrize("case", CASES, ids=_case_id)
@pytest.mark.parametrize("k", [1, 3])
def test_batched_streams_equal_the_member_loop(case: tuple, k: int) -> None:
    bs = (32,) if "softplus" in case[1] else (5, 8)  # 5 * 3: all-tail and split members
    for b in bs:
        out = _compare(case, k, b, seed=b * 10 + k)
        assert out["z"].shape == (k, b, A)
        if case[0].startswith("beta"):
            z = out["z"]
            assert bool(((z >= SAMPLE_EPS) & (z <= 1 - SAMPLE_EPS)).all())
            if "no_clip" in case[1] and "softplus" not in case[1]:
                # the clamp was exercised (at both ends). At concentration e^25 the gradient
                # of Beta-OMT is NaN (torch's OMT gradient times 0 at the clamp), in the loop
                # as here: no finiteness check.
                ends = clamp_sample(torch.tensor([1.0, 0.0], device=z.device))
                assert torch.equal(torch.stack([z[-1, 2, 0], z[-1, 3, 2]]).detach(), ends)
                continue
        assert all(bool(torch.isfinite(g).all()) for g in out["grads"])


CUDA_CASES = [
    ("beta_omt", (), "tfp"),
    ("beta_omt", ("no_clip",), "tfp"),
    ("beta_ad", (), "torch"),
    ("beta_ad", ("no_clip",), "torch"),
    ("normal", (), "tfp"),
    ("tanh_normal", (), "tfp"),
]


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("case", CUDA_CASES, ids=_case_id)
def test_batched_streams_equal_the_member_loop_on_cuda(case: tuple) -> None:
    """The same on CUDA (CUDA generators; Beta-AD with the torch backend's CUDA code)."""
    for k, b in ((1, 8), (3, 5), (3, 256)):
        for grad in (True, False):
            out = _compare(case, k, b, seed=b + k, grad=grad, device="cuda")
            assert out["z"].device.type == "cuda"


@pytest.mark.parametrize(
    "case",
    [
        ("beta_omt", (), "tfp"),
        ("beta_ad", (), "tfp"),
        ("beta_ad", (), "torch"),
        ("tanh_normal", (), "tfp"),
    ],
    ids=_case_id,
)
def test_no_grad_streams_equal_the_member_loop(case: tuple) -> None:
    """Under torch.no_grad (target and environment-step samples): the same samples."""
    _compare(case, 3, 8, seed=5, grad=False)


@pytest.mark.parametrize("case", [c for c in CASES if not c[1]], ids=_case_id)
def test_comparison_detects_swapped_generators(case: tuple) -> None:
    """Negative control: with the generators in another order the batched sample differs
    from the loop (so the equality above is the generators' order, not a coincidence)."""
    family_name, ablation, backend = case
    _needs_tfp(family_name, backend)
    family = get_family(family_name)
    options = DistOptions(ablation=ablation, ad_backend=backend)
    raw1, raw2 = _raw(3, 8, 1, family_name, ablation)
    gens = _generators(3, 1)
    with torch.no_grad():
        swapped = _batched(family, options, raw1, raw2, _copies(gens)[::-1])[0]
        ref = _loop(family, options, raw1, raw2, _copies(gens))[0]
    # members 0 and 2 swapped their streams; member 1 kept its own (and only its own matters)
    assert not torch.equal(swapped[0], ref[0]) and not torch.equal(swapped[2], ref[2])
    assert torch.equal(swapped[1], ref[1])


def test_member_k_depends_only_on_generator_k() -> None:
    """Member 1's sample is that of a group of one with generator 1 (members independent)."""
    family = get_family("beta_omt")
    raw1, raw2 = _raw(3, 8, 2, "beta_omt", ())
    gens = _generators(3, 2)
    with torch.no_grad():
        group = streams.rsample_streams(family.make(raw1, raw2, DistOptions()), _copies(gens))
        alone = streams.rsample_streams(
            family.make(raw1[1:2], raw2[1:2], DistOptions()), _copies(gens)[1:2]
        )
    assert torch.equal(group[1:2], alone)


def test_rsample_streams_rejects_what_it_cannot_sample() -> None:
    from torch.distributions import Beta

    c = torch.ones(2, 4, A)
    with pytest.raises(TypeError, match="no per-stream sampler for Beta"):
        streams.rsample_streams(Beta(c, c), _generators(2, 0))
    assert not streams.supports_streams(Beta(c, c))
    dist = get_family("normal").make(c, c, DistOptions())
    assert streams.supports_streams(dist)
    with pytest.raises(ValueError, match="leading axis of 3"):
        streams.rsample_streams(dist, _generators(3, 0))


@pytest.mark.parametrize("impl", ["numba", "torch"])
def test_gamma_ad_generator_draws_what_the_global_generator_draws(impl: str) -> None:
    """The torch backend's ``generator=``: the draws (gammas and, for concentrations < 1, the
    uniforms) and the final state of the loop's swapped-in global generator."""
    if impl == "numba":
        pytest.importorskip("numba")
    from distributions import gamma_ad

    conc = torch.tensor([[0.3, 2.0, 1.5], [0.05, 7.0, 1.0]], dtype=torch.float32)
    for a, b in ((conc, conc.flip(0)), (conc + 1, conc + 2)):  # with and without a < 1
        g, ref = _generators(1, 3)[0], _generators(1, 3)[0]
        got = gamma_ad.sample_beta_with_grads(a, b, True, impl, generator=g)
        with drawing_from(ref, torch.device("cpu")):
            want = gamma_ad.sample_beta_with_grads(a, b, True, impl)
        _assert_bitwise([*got, g.get_state()], [*want, ref.get_state()], f"{impl} draws")


# ---------------------------------------------------------------- Beta-AD with TFP: one run


def _spy_bridge(monkeypatch: pytest.MonkeyPatch) -> dict[str, int]:
    """Count the runs of the bridge's session callables (single-member and members')."""
    from distributions import tfp_bridge

    bridge = tfp_bridge._compiled()["bridge"]
    counts = {"single": 0, "members": 0}

    def counting(callers, kind):
        def wrap(fn):
            def run(*args):
                counts[kind] += 1
                return fn(*args)

            return run

        return tuple(wrap(fn) for fn in callers)

    callers, member_callers = bridge.callers, bridge.member_callers
    monkeypatch.setattr(bridge, "callers", lambda n: counting(callers(n), "single"))
    monkeypatch.setattr(
        bridge, "member_callers", lambda k, n: counting(member_callers(k, n), "members")
    )
    return counts


@pytest.mark.parametrize("grad", [True, False])
def test_tfp_group_is_one_session_run(grad: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("tensorflow_probability")
    case = ("beta_ad", (), "tfp")
    _compare(case, 3, 8, seed=3, grad=grad)  # builds and checks the graphs
    counts = _spy_bridge(monkeypatch)
    _compare(case, 3, 8, seed=4, grad=grad)  # batched (spied) and loop (spied)
    assert counts == {"members": 1, "single": 3}


def test_tfp_members_equal_separate_calls() -> None:
    """Member k of one run == sample_beta_with_grads(a[k], b[k], seed=seeds[k]), bit for bit,
    for static sizes, several K, and with and without gradients."""
    pytest.importorskip("tensorflow_probability")
    from distributions import tfp_bridge

    rng = np.random.default_rng(0)
    for k, shape in ((1, (8, A)), (3, (5, A)), (5, (256, A)), (2, (1,))):
        conc = 1 + np.exp(rng.uniform(-20, 2, (2, k, *shape)))
        a, b = (torch.tensor(c, dtype=torch.float32) for c in conc)
        seeds = rng.integers(0, 2**31 - 1, (k, 2)).astype(np.int32)
        for need_grad in (True, False):
            got = tfp_bridge.sample_beta_members(a, b, need_grad, seeds)
            ref = [
                tfp_bridge.sample_beta_with_grads(a[i], b[i], need_grad, seeds[i]) for i in range(k)
            ]
            for j, out in enumerate(got):
                if out is None:
                    assert not need_grad and j > 0
                    continue
                assert out.shape == a.shape
                _assert_bitwise([out], [torch.stack([r[j] for r in ref])], f"output {j}")


def test_tfp_members_with_tfps_own_graph() -> None:
    """Past the static sizes (TFP's dynamic graph) and past the members' graphs cap (one run
    per member) the members still equal their separate calls."""
    pytest.importorskip("tensorflow_probability")
    import tensorflow as tf

    from distributions import tfp_bridge

    tfp_bridge._compiled()
    bridge = tfp_bridge._SessionBridge(tf, max_static_sizes=1)  # static: only the check's 64
    rng = np.random.default_rng(1)
    for k, n in ((3, 24), (3, 30), (2, 64)):
        ab = (1 + np.exp(rng.uniform(-20, 2, (k, 2, n)))).astype(np.float32)
        seeds = rng.integers(0, 2**31 - 1, (k, 2)).astype(np.int32)
        single = bridge.callers(n)
        for fn, ref, axis in zip(bridge.member_callers(k, n), single, (0, 1), strict=True):
            want = np.stack([ref(ab[i], seeds[i]) for i in range(k)], axis=axis)
            np.testing.assert_array_equal(fn(ab, seeds), want)
    assert set(bridge._members) == {(3, None)}  # (2, 64) is past the cap: per-member runs


def test_tfp_members_fall_back_when_the_graph_differs(monkeypatch: pytest.MonkeyPatch) -> None:
    """A members' graph that does not reproduce the separate calls is not used."""
    pytest.importorskip("tensorflow_probability")
    import tensorflow as tf

    from distributions import tfp_bridge

    tfp_bridge._compiled()
    bridge = tfp_bridge._SessionBridge(tf)
    built = bridge._build

    def off(n, builder, members=None):  # members' graphs whose member 1 is another draw
        if members is None:
            return built(n, builder)
        sample, grads = built(n, builder, members)
        return (lambda ab, s: sample(ab, s[::-1])), (lambda ab, s: grads(ab, s[::-1]))

    monkeypatch.setattr(bridge, "_build", off)
    with pytest.warns(UserWarning, match="does not reproduce the members' separate calls"):
        fns = bridge.member_callers(2, 12)
    ab = np.ones((2, 2, 12), np.float32) * 2
    seeds = np.array([[1, 2], [3, 4]], np.int32)
    single = bridge.callers(12)
    np.testing.assert_array_equal(fns[0](ab, seeds)[1], single[0](ab[1], seeds[1]))


def test_tfp_member_seeds_are_draw_seed_under_drawing_from() -> None:
    pytest.importorskip("tensorflow_probability")
    from distributions import tfp_bridge

    gens = _generators(3, 7)
    ref = _copies(gens)
    seeds = tfp_bridge.member_seeds(gens)
    for i, g in enumerate(ref):
        with drawing_from(g, torch.device("cpu")):
            np.testing.assert_array_equal(seeds[i], tfp_bridge.draw_seed())
    _assert_bitwise([g.get_state() for g in gens], [g.get_state() for g in ref], "states")


def test_tfp_invalid_concentration_names_value_and_member(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """One check for the whole batch, before TF runs; the message names the value."""
    from distributions import tfp_bridge

    class NoTF:
        def member_callers(self, k: int, n: int) -> None:
            raise AssertionError("TF was called with an invalid concentration")

    monkeypatch.setattr(tfp_bridge, "_compiled", lambda: {"bridge": NoTF()})
    a, b = torch.full((3, 2, A), 2.0), torch.full((3, 2, A), 2.0)
    b[1, 1, 2] = float("inf")
    seeds = np.zeros((3, 2), np.int32)
    with pytest.raises(InvalidConcentrationError, match=r"at beta=inf \(element 5\) of member 1"):
        tfp_bridge.sample_beta_members(a, b, True, seeds)
    a[2, 0, 0] = float("nan")
    with pytest.raises(InvalidConcentrationError, match=r"at beta=inf \(element 5\) of member 1"):
        tfp_bridge.sample_beta_members(a, b, False, seeds)
    # through the distribution: raw outputs that overflow exp(x) without the clip
    raw = torch.zeros(3, 2, A)
    raw[2, 1, 0] = 100.0
    dist = get_family("beta_ad").make(raw, raw.clone(), DistOptions(ablation=("no_clip",)))
    with pytest.raises(InvalidConcentrationError, match=r"alpha=inf \(element 3\) of member 2"):
        streams.rsample_streams(dist, _generators(3, 0))


def test_tfp_non_finite_derivative_is_raised_explained() -> None:
    """non_concave at concentration 0.01: TFP's NaN derivative raises for the batch, with the
    explanation BetaAD.rsample gives; restoring the states reproduces the draw."""
    pytest.importorskip("tensorflow_probability")
    raw = torch.full((3, 64, A), float(np.log(0.01)), requires_grad=True)
    dist = get_family("beta_ad").make(raw, raw, DistOptions(ablation=("non_concave",)))
    gens = _generators(3, 9)
    saved = [g.get_state() for g in gens]
    with pytest.raises(NonFiniteGradientError, match="NaN derivative.*--ad-backend torch"):
        streams.rsample_streams(dist, gens)
    for g, s in zip(gens, saved, strict=True):
        g.set_state(s)
    with torch.no_grad():  # no derivatives: nothing to check, the same draws
        z = streams.rsample_streams(dist, gens)
    assert bool(torch.isfinite(z).all())


def test_a_group_samples_softplus_heads_member_by_member() -> None:
    """``supports_streams`` refuses the position-rounded heads, and a group's sample of a
    ``softplus`` Beta at B * A = 15 (not a multiple of 32: the batched head would round some
    elements differently) is bitwise the member loop's."""
    from harness.policy import PolicySpec
    from harness.update import sample_group

    family, options = get_family("beta_omt"), DistOptions(("softplus",), "tfp")
    raw1, raw2 = _raw(3, 5, 4, "beta_omt", ("softplus",))
    dist = family.make(raw1, raw2, options)
    assert not streams.supports_streams(dist, ("softplus",))
    assert streams.supports_streams(dist, ("no_clip",))
    gens = _generators(3, 4)
    _, act, log_prob = _loop(family, options, raw1, raw2, _copies(gens))
    spec = PolicySpec(family, options, log_prob_jacobian=False, check_finite=True)
    got = sample_group(spec, raw1, raw2, True, gens)
    assert torch.equal(got.act, act) and torch.equal(got.log_prob, log_prob)
