"""Native implicit reparameterization gradients (``distributions.gamma_ad``).

References independent of the code under test: mpmath's regularised incomplete gamma function
(the exact dx/da = -(dP/da) / p(x) by high-precision numerical differentiation), scipy's
distributions and special functions, closed-form Beta moments, and TensorFlow's
``RandomGammaGrad`` where TensorFlow is installed.
"""

from __future__ import annotations

from pathlib import Path

import mpmath as mp
import numpy as np
import pytest
import scipy.special as sp
import scipy.stats as st
import torch

from distributions import gamma_ad
from distributions.beta import SAMPLE_EPS, BetaAD, InvalidConcentrationError
from tests.helpers import run_python

ROOT = Path(__file__).resolve().parent.parent
IMPLS = ["numba", "torch"]


def _exact_dx_dalpha(a: float, x: float) -> float:
    """-(dP(a, x)/da) / p(x | a) with mpmath at 40 digits (P via the upper tail when x > a)."""
    with mp.workdps(40):
        a_, x_ = mp.mpf(a), mp.mpf(x)
        pdf = mp.exp((a_ - 1) * mp.log(x_) - x_ - mp.loggamma(a_))
        if x_ > a_:
            dq = mp.diff(lambda s: mp.gammainc(s, x_, mp.inf, regularized=True), a_)
            return float(dq / pdf)
        dp = mp.diff(lambda s: mp.gammainc(s, 0, x_, regularized=True), a_)
        return float(-dp / pdf)


def _policy_conc(shape: tuple[int, ...]) -> torch.Tensor:
    """Concentrations 1 + e^s, s ~ U(-20, 2): the policy's range (paper, Table 3)."""
    return 1 + torch.exp(torch.empty(shape).uniform_(-20, 2))


def _grid_points() -> tuple[np.ndarray, np.ndarray]:
    """Concentrations 1 + e^s over the policy's range s in [-20, 2], plus a < 1 and large a,
    each at Gamma quantiles from 1e-6 to 1 - 1e-6 (the x that occur)."""
    alphas = np.concatenate([1.0 + np.exp(np.linspace(-20, 2, 9)), [0.05, 0.4, 25.0, 300.0]])
    qs = np.array([1e-6, 1e-3, 0.05, 0.3, 0.5, 0.7, 0.95, 0.999, 1 - 1e-6])
    a = np.repeat(alphas, qs.size)
    x = st.gamma.ppf(np.tile(qs, alphas.size), a)
    return a, x


@pytest.mark.parametrize("impl", IMPLS)
def test_dx_dalpha_matches_mpmath(impl: str) -> None:
    a, x = _grid_points()
    exact = np.array([_exact_dx_dalpha(ai, xi) for ai, xi in zip(a, x, strict=True)])
    ours = gamma_ad.gamma_grad_alpha(torch.tensor(a), torch.tensor(x), impl).numpy()
    rel = np.abs(ours - exact) / np.abs(exact)
    # numba: Eigen's float64 loop (~1e-15); torch: series up to x = 10 loses < 1e-10.
    assert rel.max() < (1e-12 if impl == "numba" else 1e-9), (impl, rel.max())


def test_implementations_agree_on_policy_draws() -> None:
    torch.manual_seed(0)
    a = torch.cat([_policy_conc((20000,)), 0.05 + torch.rand(2000), 10 + 90 * torch.rand(500)])
    a = a.double()
    log_x = gamma_ad.sample_log_gamma(a)
    d_nb = gamma_ad.log_gamma_grad_alpha(a, log_x, "numba")
    d_th = gamma_ad.log_gamma_grad_alpha(a, log_x, "torch")
    torch.testing.assert_close(d_th, d_nb, rtol=1e-9, atol=0)
    assert d_nb.dtype == torch.float64 and torch.isfinite(d_nb).all()
    with pytest.raises(ValueError, match="unknown implementation"):
        gamma_ad.log_gamma_grad_alpha(a, log_x, "cuda")


def test_implementations_draw_the_same_beta_samples() -> None:
    """Same torch RNG calls in both code paths: same draws; derivatives agree to 1e-9."""
    a = torch.cat([_policy_conc((3000,)), 0.05 + torch.rand(300)])
    b = torch.cat([_policy_conc((3000,)), 0.3 + torch.rand(300)])
    out = {}
    for impl in IMPLS:
        torch.manual_seed(21)
        out[impl] = gamma_ad.sample_beta_with_gammas(a, b, impl)
    for key in ("z", "log_g1", "log_g2"):
        torch.testing.assert_close(out["torch"][key], out["numba"][key], rtol=1e-13, atol=1e-300)
    for key in ("dz_da", "dz_db"):
        torch.testing.assert_close(out["torch"][key], out["numba"][key], rtol=1e-9, atol=1e-300)


def test_matches_tensorflow_random_gamma_grad() -> None:
    """Per-sample dx/da vs ``tf.raw_ops.RandomGammaGrad`` on the same (a, x): a in [1, 1+e^2]."""
    tf = pytest.importorskip("tensorflow")
    rng = np.random.default_rng(1)
    a = np.concatenate([1 + 7.389 * rng.random(10000), 1 + np.exp(rng.uniform(-20, 2, 10000))])
    x = rng.gamma(a)
    a32, x32 = a.astype(np.float32), x.astype(np.float32)
    tf32 = tf.raw_ops.RandomGammaGrad(alpha=a32, sample=x32).numpy().astype(np.float64)
    tf64 = tf.raw_ops.RandomGammaGrad(alpha=a, sample=x).numpy()
    for impl in IMPLS:
        ours32 = gamma_ad.gamma_grad_alpha(torch.tensor(a32), torch.tensor(x32), impl).numpy()
        assert ours32.dtype == np.float32
        rel = np.abs(ours32 - tf32) / np.abs(tf32)
        assert rel.max() <= 1e-4, (impl, rel.max())
        assert np.median(rel) < 1e-6
        ours64 = gamma_ad.gamma_grad_alpha(torch.tensor(a), torch.tensor(x), impl).numpy()
        rel64 = np.abs(ours64 - tf64) / np.abs(tf64)
        assert rel64.max() < (1e-11 if impl == "numba" else 1e-9), (impl, rel64.max())


def test_gamma_grad_edge_cases() -> None:
    a = torch.tensor([2.0, 2.0, 0.0, -1.0, 1e-3], dtype=torch.float64)
    x = torch.tensor([0.0, 1.5, 1.0, 1.0, 1e-200], dtype=torch.float64)
    for impl in IMPLS:
        g = gamma_ad.gamma_grad_alpha(a, x, impl)
        assert g[0] == 0  # x = 0, as TF
        assert torch.isfinite(g[1]) and g[1] > 0
        assert torch.isnan(g[2]) and torch.isnan(g[3])  # a <= 0: domain error
        # log space: tiny draws of small a keep an exact, finite d log x / da
        dlog = gamma_ad.log_gamma_grad_alpha(a[4:], x[4:].log(), impl)
        exact = (sp.digamma(1 + 1e-3) - np.log(1e-200)) / 1e-3  # x -> 0 limit
        assert float(dlog) == pytest.approx(exact, rel=1e-6)


def test_import_does_not_load_tensorflow() -> None:
    code = (
        "import sys, torch\n"
        "import distributions.gamma_ad as g\n"
        "from distributions.beta import BetaAD\n"
        "a = torch.full((4, 3), 2.0, requires_grad=True)\n"
        "BetaAD(a, a, backend='torch').rsample().sum().backward()\n"
        "g.sample_beta_with_grads(a, a, True, impl='torch')\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('tensorflow', 'tensorflow_probability'))\n"
        "assert not bad, bad\n"
        "print('ok')\n"
    )
    run_python(code)


@pytest.mark.parametrize("impl", IMPLS)
def test_beta_sampler_contract_and_chain_rule(impl: str) -> None:
    """Shapes/dtypes, and dz/da = z(1-z) dlog g1/da, dz/db = -z(1-z) dlog g2/db against the
    exact (mpmath) derivative given the same gamma draws."""
    torch.manual_seed(3)
    a, b = _policy_conc((4, 5)), _policy_conc((4, 5))
    z, da, db = gamma_ad.sample_beta_with_grads(a, b, True, impl)
    assert z.shape == da.shape == db.shape == (4, 5) and z.dtype == torch.float32
    assert bool(((z > 0) & (z < 1)).all()) and bool((da > 0).all()) and bool((db < 0).all())
    z0, none1, none2 = gamma_ad.sample_beta_with_grads(a, b, False, impl)
    assert none1 is None and none2 is None and z0.shape == (4, 5)
    torch.manual_seed(3)
    a2, b2 = _policy_conc((4, 5)), _policy_conc((4, 5))  # replay: same RNG state as above
    assert torch.equal(a2, a) and torch.equal(b2, b)
    d = gamma_ad.sample_beta_with_gammas(a, b, impl)
    torch.testing.assert_close(d["z"].float().reshape(4, 5), z, rtol=0, atol=0)
    g1, g2 = d["log_g1"].exp().numpy(), d["log_g2"].exp().numpy()
    zz = (d["z"] * (1 - d["z"])).numpy()
    ad, bd = a.double().reshape(-1).numpy(), b.double().reshape(-1).numpy()
    ex_a = zz * np.array([_exact_dx_dalpha(u, v) / v for u, v in zip(ad, g1, strict=True)])
    ex_b = -zz * np.array([_exact_dx_dalpha(u, v) / v for u, v in zip(bd, g2, strict=True)])
    np.testing.assert_allclose(d["dz_da"].numpy(), ex_a, rtol=1e-9)
    np.testing.assert_allclose(d["dz_db"].numpy(), ex_b, rtol=1e-9)
    np.testing.assert_allclose(da.reshape(-1).numpy(), ex_a, rtol=1e-6)


@pytest.mark.parametrize("ab", [(1.0, 1.0), (1.0 + 1e-6, 8.389), (3.0, 1.5), (0.3, 0.5)])
def test_samples_follow_beta_law(ab: tuple[float, float]) -> None:
    """KS against scipy's Beta CDF, n = 20000, fixed seed, reject at p < 1e-3 (a < 1 exercises
    the log-space draw)."""
    torch.manual_seed(11)
    n = 20000
    a, b = (torch.full((n,), v, dtype=torch.float64) for v in ab)
    z, _, _ = gamma_ad.sample_beta_with_grads(a, b, False)
    assert st.kstest(z.numpy(), st.beta(*ab).cdf).pvalue > 1e-3


def test_reproducible_from_torch_seed() -> None:
    a = torch.full((64,), 2.5)
    torch.manual_seed(5)
    first = gamma_ad.sample_beta_with_grads(a, a, True)
    torch.manual_seed(5)
    second = gamma_ad.sample_beta_with_grads(a, a, True)
    for u, v in zip(first, second, strict=True):
        assert torch.equal(u, v)
    assert not torch.equal(first[0], gamma_ad.sample_beta_with_grads(a, a, True)[0])


@pytest.mark.parametrize("f", ["log", "square"])
def test_betaad_torch_backend_mc_gradient_unbiased(f: str) -> None:
    """d/da and d/db of E[log z] = psi(a) - psi(a+b) and of E[z^2] by Monte Carlo through
    ``BetaAD(backend="torch")``: within 4 standard errors of the closed form."""
    torch.manual_seed(7)
    n, a0, b0 = 200_000, 1.7, 3.2
    a = torch.full((n,), a0, dtype=torch.float64, requires_grad=True)
    b = torch.full((n,), b0, dtype=torch.float64, requires_grad=True)
    z = BetaAD(a, b, backend="torch").rsample()
    assert float(z.detach().min()) >= SAMPLE_EPS
    (z.log() if f == "log" else z**2).sum().backward()
    s = a0 + b0
    if f == "log":
        exact_a = sp.polygamma(1, a0) - sp.polygamma(1, s)
        exact_b = -sp.polygamma(1, s)
    else:  # E[z^2] = a (a + 1) / (s (s + 1))
        den = (s * (s + 1)) ** 2
        exact_a = ((2 * a0 + 1) * s * (s + 1) - a0 * (a0 + 1) * (2 * s + 1)) / den
        exact_b = -a0 * (a0 + 1) * (2 * s + 1) / den
    for g, exact in ((a.grad, exact_a), (b.grad, exact_b)):
        mc, se = g.mean().item(), g.std().item() / np.sqrt(n)
        assert abs(mc - exact) < 4 * se, (f, mc, exact, se)


# Concentrations the Beta ablations can reach (distributions/heads.py): non_concave down to
# e^-20 = 2.1e-9 (and, with no_clip, subnormal), no_clip up to float32's largest (3.4e38).
EXTREME = [
    (2.1e-9, 2.1e-9),
    (1e-6, 1e-6),
    (0.005, 0.005),
    (0.05, 0.01),
    (2.1e-9, 7.39),
    (1e-40, 1e-40),
    (3e38, 3e38),
    (3e38, 1.0),
    (1e6, 0.005),
]


@pytest.mark.parametrize("impl", IMPLS)
def test_finite_at_extreme_ablation_concentrations(impl: str) -> None:
    """Where TFP's float32 derivative is NaN (tests/test_tfp_bridge.py), ours stays finite."""
    torch.manual_seed(0)
    a = torch.tensor([p[0] for p in EXTREME]).repeat_interleave(512)
    b = torch.tensor([p[1] for p in EXTREME]).repeat_interleave(512)
    z, da, db = gamma_ad.sample_beta_with_grads(a, b, True, impl=impl)
    assert torch.isfinite(z).all() and torch.isfinite(da).all() and torch.isfinite(db).all()
    assert ((z >= 0) & (z <= 1)).all()


def test_betaad_torch_backend_finite_gradient_at_small_concentrations() -> None:
    torch.manual_seed(0)
    a = torch.full((4096,), 0.005, requires_grad=True)
    b = torch.full((4096,), 0.003, requires_grad=True)
    BetaAD(a, b, backend="torch").rsample().sum().backward()
    assert torch.isfinite(a.grad).all() and torch.isfinite(b.grad).all()
    assert (a.grad != 0).any()


@pytest.mark.parametrize("bad", [0.0, float("inf"), float("nan")])
def test_invalid_concentration_raises(bad: float) -> None:
    """0 (exp underflow with no_clip non_concave), inf, NaN: one clear error, not a crash."""
    a = torch.full((3,), 2.0)
    a[1] = bad
    with pytest.raises(InvalidConcentrationError, match=r"alpha=.* \(element 1\).*no_clip"):
        gamma_ad.sample_beta_with_grads(a, torch.full((3,), 2.0), True, impl="numba")
