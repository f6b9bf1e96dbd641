"""The compiled TFP bridge returns TensorFlow Probability's own Beta samples and gradients.

TFP 0.25's ``random_gamma`` has two exact samplers (runtime ids 1: default rejection sampler,
2: TF's CPU kernel, swapped in by Grappler's implementation selector). The plain eager-tape use
of TFP always gets runtime 1 (the selector fails under an eager tape); the bridge switches the
selector off, so it runs the same sampler. The checks are:

1. bridge == the naive eager ``GradientTape`` over ``tfd.Beta(a, b).sample(seed)``, bit for
   bit (samples and both gradients), on fixed seeds, and == plain eager sampling;
2. the gradients are TFP's estimator draw by draw: with the gamma draws of the same call
   exposed, dz/da = z (1 - z) RandomGammaGrad(a, g1) / g1 computed separately in eager TF, and
   both equal the exact derivative (mpmath) to float32 accuracy;
3. the draws follow the Beta law (KS against scipy, fixed seeds);
4. the autograd wrapper: NaN/inf derivatives raise, clamped samples get zero gradient;
5. small concentrations (``--ablation non_concave``): TFP's NaN derivative is the float32
   underflow of the gamma draw, and the error names it and ``--ad-backend torch``; huge ones
   (``no_clip``) stay finite; invalid ones (inf, NaN, 0, subnormal) raise before TF runs.
"""

from __future__ import annotations

import mpmath as mp
import numpy as np
import pytest
import scipy.stats as st
import torch

pytest.importorskip("tensorflow_probability")

from distributions import tfp_bridge  # noqa: E402
from distributions.beta import (  # noqa: E402
    FLOAT32_TINY,
    SAMPLE_EPS,
    BetaAD,
    InvalidConcentrationError,
    NonFiniteGradientError,
    _BridgeSample,
    _mask_numpy,
    _mask_torch,
)

SEEDS = [np.array(s, np.int32) for s in ([1, 2], [123, 456], [2**31 - 2, 7])]


def _conc(n: int, seed: int) -> np.ndarray:
    """float32 concentrations 1 + e^s, s ~ U(-20, 2): the policy's range (Table 3)."""
    return (1 + np.exp(np.random.default_rng(seed).uniform(-20, 2, n))).astype(np.float32)


def _tf() -> tuple:
    import tensorflow as tf
    import tensorflow_probability as tfp

    return tf, tfp


def _exact_dlog_g(a: float, g: float) -> float:
    """d log g / da = -(dP(a, g)/da) / (g p(g | a)) with mpmath (40 digits)."""
    with mp.workdps(40):
        a_, g_ = mp.mpf(float(a)), mp.mpf(float(g))
        pdf = mp.exp((a_ - 1) * mp.log(g_) - g_ - mp.loggamma(a_))
        if g_ > a_:
            d = mp.diff(lambda s: mp.gammainc(s, g_, mp.inf, regularized=True), a_)
        else:
            d = -mp.diff(lambda s: mp.gammainc(s, 0, g_, regularized=True), a_)
        return float(d / (pdf * g_))


def test_bridge_equals_naive_eager_tape_on_fixed_seeds() -> None:
    tf, tfp = _tf()
    for n, k in ((2048, 0), (7, 1), (60000, 2)):
        a, b = _conc(n, k), _conc(n, k + 10)
        for seed in SEEDS:
            zn, dan, dbn = tfp_bridge.naive_sample_beta_with_grads(a, b, seed)
            ta, tb = torch.tensor(a), torch.tensor(b)
            z, da, db = tfp_bridge.sample_beta_with_grads(ta, tb, True, seed)
            z_only, none_a, none_b = tfp_bridge.sample_beta_with_grads(ta, tb, False, seed)
            np.testing.assert_array_equal(z.numpy(), zn)
            np.testing.assert_array_equal(da.numpy(), dan)
            np.testing.assert_array_equal(db.numpy(), dbn)
            np.testing.assert_array_equal(z_only.numpy(), zn)
            assert none_a is None and none_b is None
            assert z.dtype == da.dtype == torch.float32 and z.shape == (n,)
            plain = tfp.distributions.Beta(a, b).sample(seed=tf.constant(seed)).numpy()
            np.testing.assert_array_equal(plain, zn)
    a, b = _conc(64, 3), _conc(64, 4)
    for compiled in (True, False):
        diag = tfp_bridge.sample_beta_with_gammas(a, b, SEEDS[0], compiled=compiled)
        assert float(diag["runtime1"]) == 1.0 and float(diag["runtime2"]) == 1.0


def _check_estimator(diag: dict, a: np.ndarray, b: np.ndarray, n_exact: int) -> None:
    """dz/da, dz/db of one TFP draw vs RandomGammaGrad (eager TF) and vs mpmath."""
    tf, _ = _tf()
    z = diag["z"]
    np.testing.assert_allclose(z, 1 / (1 + np.exp(-(diag["log_g1"] - diag["log_g2"]))), rtol=1e-6)
    zz = z * (1 - z)
    g1, g2 = (tf.math.exp(diag[k]).numpy() for k in ("log_g1", "log_g2"))  # as TFP does
    rgg = tf.raw_ops.RandomGammaGrad
    ref_a = zz * rgg(alpha=a, sample=g1).numpy() / g1
    ref_b = -zz * rgg(alpha=b, sample=g2).numpy() / g2
    np.testing.assert_allclose(diag["dz_da"], ref_a, rtol=1e-6, atol=1e-30)
    np.testing.assert_allclose(diag["dz_db"], ref_b, rtol=1e-6, atol=1e-30)
    z64 = 1 / (1 + np.exp(-(diag["log_g1"].astype(np.float64) - diag["log_g2"])))
    zz64 = z64 * (1 - z64)
    idx = np.linspace(0, a.size - 1, n_exact).astype(int)
    ga, gb = g1.astype(np.float64), g2.astype(np.float64)
    ex_a = np.array([zz64[i] * _exact_dlog_g(a[i], ga[i]) for i in idx])
    ex_b = np.array([-zz64[i] * _exact_dlog_g(b[i], gb[i]) for i in idx])
    # float32 TF: RandomGammaGrad is good to ~1e-5, z(1 - z) to a few ulp.
    np.testing.assert_allclose(diag["dz_da"][idx], ex_a, rtol=1e-4)
    np.testing.assert_allclose(diag["dz_db"][idx], ex_b, rtol=1e-4)


def test_bridge_gradient_is_tfps_estimator_per_draw() -> None:
    a, b = _conc(4096, 2), _conc(4096, 3)
    for seed in SEEDS:
        z, da, db = tfp_bridge.sample_beta_with_grads(torch.tensor(a), torch.tensor(b), True, seed)
        diag = tfp_bridge.sample_beta_with_gammas(a, b, seed)
        # The replayed Beta._sample_n is the bridge's graph: identical outputs.
        np.testing.assert_array_equal(diag["z"], z.numpy())
        np.testing.assert_array_equal(diag["dz_da"], da.numpy())
        np.testing.assert_array_equal(diag["dz_db"], db.numpy())
        _check_estimator(diag, a, b, n_exact=25)


def test_naive_eager_tape_replay_is_the_same_estimator() -> None:
    a, b = _conc(1024, 4), _conc(1024, 5)
    seed = SEEDS[1]
    z, da, db = tfp_bridge.naive_sample_beta_with_grads(a, b, seed)
    diag = tfp_bridge.sample_beta_with_gammas(a, b, seed, compiled=False)
    np.testing.assert_array_equal(diag["z"], z)
    np.testing.assert_array_equal(diag["dz_da"], da)
    np.testing.assert_array_equal(diag["dz_db"], db)
    _check_estimator(diag, a, b, n_exact=10)


@pytest.mark.parametrize("ab", [(1.0, 1.0), (1.5, 6.0), (1.0 + 1e-6, 8.389), (0.3, 0.5)])
def test_bridge_draws_follow_the_beta_law(ab: tuple[float, float]) -> None:
    """KS against scipy's Beta CDF, n = 20000, fixed seed, reject at p < 1e-3."""
    n = 20000
    a, b = np.full(n, ab[0], np.float32), np.full(n, ab[1], np.float32)
    seed = np.array([42, 4242], np.int32)
    z, _, _ = tfp_bridge.sample_beta_with_grads(torch.tensor(a), torch.tensor(b), False, seed)
    law = st.beta(float(a[0]), float(b[0])).cdf
    assert st.kstest(z.double().numpy(), law).pvalue > 1e-3


def test_seed_comes_from_torch() -> None:
    a = torch.full((256, 3), 2.0)
    torch.manual_seed(9)
    first = tfp_bridge.sample_beta_with_grads(a, a, True)
    torch.manual_seed(9)
    second = tfp_bridge.sample_beta_with_grads(a, a, True)
    for u, v in zip(first, second, strict=True):
        assert torch.equal(u, v) and u.shape == (256, 3)
    assert not torch.equal(first[0], tfp_bridge.sample_beta_with_grads(a, a, True)[0])
    z64, _, _ = tfp_bridge.sample_beta_with_grads(a.double(), a.double(), False)
    assert z64.dtype == torch.float64


def _fake_sampler(z: torch.Tensor, da: torch.Tensor, db: torch.Tensor):
    def sampler(a: torch.Tensor, b: torch.Tensor, need_grad: bool):  # fresh tensors, as required
        return (z.clone(), da.clone(), db.clone()) if need_grad else (z.clone(), None, None)

    return sampler


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_derivative_raises(bad: float) -> None:
    a = torch.full((5,), 2.0, requires_grad=True)
    b = torch.full((5,), 3.0, requires_grad=True)
    z = torch.full((5,), 0.4)
    good = torch.ones(5)
    for da, db in (
        (torch.tensor([1, 1, bad, 1, 1.0]), good),
        (good, torch.tensor([bad, 1, 1, 1, 1.0])),
    ):
        with pytest.raises(NonFiniteGradientError, match="non-finite Beta-AD derivative"):
            _BridgeSample.apply(a, b, _fake_sampler(z, da, db))
    # Inputs that need no gradient: no derivative is requested, so nothing is checked.
    out = _BridgeSample.apply(a.detach(), b.detach(), _fake_sampler(z, da, db))
    assert torch.equal(out, z)


def test_numpy_and_torch_masks_agree() -> None:
    """The CPU (in-place NumPy) and any-device (torch) clamp masks give the same result."""
    z = torch.tensor([0.0, 1e-9, SAMPLE_EPS, 0.5, 1 - SAMPLE_EPS, 1.0, float("nan")])
    da = torch.tensor([1.0, float("nan"), 2.0, 3.0, 4.0, float("inf"), 5.0])
    db = -da
    ta, tb, tfinite = _mask_torch(z, da, db)
    na, nb, nfinite = _mask_numpy(z, da.clone(), db.clone())
    assert torch.equal(ta, na) and torch.equal(tb, nb) and tfinite == nfinite is True
    assert ta.tolist() == [0.0, 0.0, 2.0, 3.0, 4.0, 0.0, 0.0]
    bad = torch.tensor([1.0, 1.0, 1.0, float("nan"), 1.0, 1.0, 1.0])
    assert _mask_torch(z, bad, db)[2] is _mask_numpy(z, bad.clone(), db.clone())[2] is False


def test_session_bridge_graphs_agree() -> None:
    """The flattened per-size graphs equal TFP's own dynamic-shape graph bit for bit."""
    import tensorflow as tf

    fast = tfp_bridge._compiled()["bridge"]
    assert fast.inlined  # TFP 0.25: the self-check passed, so the flattened graphs are used
    reference = tfp_bridge._SessionBridge(tf, max_static_sizes=0)  # TFP's graph for every size
    for n in (1, 3, 768, 5000):
        ab = np.stack([_conc(n, n), _conc(n, n + 1)])
        # the comparison is flattened per-size graph vs TFP's shared dynamic-shape graph
        assert (
            fast.callers(n) is fast._callers[n] and reference.callers(n) is reference._callers[None]
        )
        for seed in SEEDS:
            for ours, theirs in zip(fast.callers(n), reference.callers(n), strict=True):
                np.testing.assert_array_equal(ours(ab, seed), theirs(ab, seed))
    capped = tfp_bridge._SessionBridge(tf, max_static_sizes=1)
    assert capped.callers(7) is capped.callers(9)  # past the cap: the shared dynamic graph
    ab = np.stack([_conc(9, 1), _conc(9, 2)])
    np.testing.assert_array_equal(
        capped.callers(9)[1](ab, SEEDS[0]), fast.callers(9)[1](ab, SEEDS[0])
    )


def test_session_bridge_falls_back_to_tfps_graph(monkeypatch: pytest.MonkeyPatch) -> None:
    """A flattened graph that fails to build, or draws other samples, is not used."""
    import tensorflow as tf

    def broken(tf_: object, ab: object, seed: object) -> tuple:
        raise AttributeError("no _random_gamma_rejection in this TFP")

    def different(tf_: object, ab: object, seed: object) -> tuple:
        z, stacked = tfp_bridge._tfp_beta_graph(tf, ab, seed)
        return z * 0.5, stacked

    a, b = _conc(50, 5), _conc(50, 6)
    zn, dan, _ = tfp_bridge.naive_sample_beta_with_grads(a, b, SEEDS[1])
    for builder in (broken, different):
        monkeypatch.setattr(tfp_bridge, "_inlined_beta_graph", builder)
        with pytest.warns(UserWarning, match="using TFP's own graph"):
            bridge = tfp_bridge._SessionBridge(tf)
        assert not bridge.inlined
        out = bridge.callers(50)[1](np.stack([a, b]), SEEDS[1])
        np.testing.assert_array_equal(out[0], zn)
        np.testing.assert_array_equal(out[1], dan)


def test_clamped_samples_get_zero_gradient() -> None:
    a = torch.full((4,), 2.0, requires_grad=True)
    b = torch.full((4,), 3.0, requires_grad=True)
    z = torch.tensor([1e-9, 0.3, 1 - 1e-9, SAMPLE_EPS])
    da, db = torch.full((4,), 5.0), torch.tensor([float("nan"), -2.0, float("inf"), -2.0])
    out = _BridgeSample.apply(a, b, _fake_sampler(z, da, db))  # NaN/inf only where clamped
    out.sum().backward()
    assert a.grad.tolist() == [0.0, 5.0, 0.0, 5.0] and b.grad.tolist() == [0.0, -2.0, 0.0, -2.0]
    # Real TFP draws in the clamp region: tests/test_distributions.py (both Beta classes).


# ------------------------------------------- small concentrations (--ablation non_concave)


def test_tfp_nan_derivative_is_the_float32_gamma_underflow() -> None:
    """TFP's dz/da is NaN exactly where the float32 gamma draw g1 underflows below 1.18e-38.

    TFP differentiates log g as RandomGammaGrad(a, g) / g with g = exp(log g) in float32, which
    TF flushes to 0 below the smallest normal number: 0/0. This is the cause the error names.
    """
    a = np.full(20_000, 0.003, np.float32)
    out = tfp_bridge.sample_beta_with_gammas(a, a, SEEDS[0], compiled=True)
    nan_a = ~np.isfinite(out["dz_da"])
    underflow = np.exp(out["log_g1"].astype(np.float64)) < FLOAT32_TINY
    assert 0.5 < nan_a.mean() < 0.95 and np.array_equal(nan_a, underflow)
    assert np.isfinite(out["z"]).all() and np.isfinite(out["log_g1"]).all()  # log space: fine


def test_small_concentrations_raise_naming_cause_and_torch_backend() -> None:
    """alpha = beta = 0.005 (reachable with non_concave): the error says why and what to do."""
    torch.manual_seed(0)
    a = torch.full((4096,), 0.005, requires_grad=True)
    with pytest.raises(NonFiniteGradientError) as err:
        BetaAD(a, a, backend="tfp").rsample()
    msg = str(err.value)
    assert "TFP's gamma sampler returned a NaN derivative" in msg
    assert "concentration 0.005" in msg and "underflows below 1.18e-38" in msg
    assert "--ablation non_concave" in msg and "--ad-backend torch" in msg
    assert err.value.wrt in ("alpha", "beta") and err.value.alpha == pytest.approx(0.005)
    # the same draws with the torch backend are finite
    torch.manual_seed(0)
    BetaAD(a, a, backend="torch").rsample().sum().backward()
    assert torch.isfinite(a.grad).all()


def test_explained_error_from_a_fake_tfp_sampler(monkeypatch: pytest.MonkeyPatch) -> None:
    """Unit level (no TF): a NaN derivative at concentration 0.004 from the "tfp" sampler."""
    from distributions import beta as beta_mod

    z, da = torch.tensor([0.3, 0.4]), torch.tensor([1.0, float("nan")])
    monkeypatch.setattr(beta_mod, "_sampler_for", lambda backend: _fake_sampler(z, da, da))
    a = torch.tensor([2.0, 0.004], requires_grad=True)
    b = torch.tensor([2.0, 0.01], requires_grad=True)
    with pytest.raises(NonFiniteGradientError, match=r"concentration 0\.004 .*--ad-backend torch"):
        BetaAD(a, b, backend="tfp").rsample()
    big = torch.tensor([2.0, 3.0], requires_grad=True)  # no known cause: still the workaround
    with pytest.raises(NonFiniteGradientError, match="non-finite derivative.*--ad-backend torch"):
        BetaAD(big, big, backend="tfp").rsample()
    with pytest.raises(NonFiniteGradientError, match="^non-finite Beta-AD derivative dz/dalpha"):
        BetaAD(a, b, backend="torch").rsample()  # other backends: the plain message


def test_huge_concentrations_stay_finite() -> None:
    """--ablation no_clip can reach float32's largest concentrations: TFP stays finite there."""
    for a_, b_ in ((3e38, 3e38), (1e20, 1e20), (1e6, 1e6), (1e9, 1.0)):
        a = torch.full((64,), a_, requires_grad=True)
        b = torch.full((64,), b_, requires_grad=True)
        BetaAD(a, b, backend="tfp").rsample().sum().backward()
        assert torch.isfinite(a.grad).all() and torch.isfinite(b.grad).all()


@pytest.mark.parametrize("bad", [float("inf"), float("nan"), 0.0, 1e-40, -1.0])
@pytest.mark.parametrize("need_grad", [False, True])
def test_invalid_concentrations_raise_before_tf(
    bad: float, need_grad: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """inf/NaN (TF's sampler never returns), 0 and subnormals (NaN): a clear error, no TF call."""

    class NoTF:
        def callers(self, n: int) -> None:
            raise AssertionError("TF was called with an invalid concentration")

    monkeypatch.setattr(tfp_bridge, "_compiled", lambda: {"bridge": NoTF()})
    a, b = torch.full((2, 3), 2.0), torch.full((2, 3), 2.0)
    b[1, 2] = bad
    with pytest.raises(InvalidConcentrationError, match=r"at beta=.* \(element 5\).*no_clip"):
        tfp_bridge.sample_beta_with_grads(a, b, need_grad)
