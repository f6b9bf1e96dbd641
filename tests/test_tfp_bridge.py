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
4. the autograd wrapper: NaN/inf derivatives raise, clamped samples get zero gradient.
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
    SAMPLE_EPS,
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
