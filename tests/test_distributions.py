"""Distribution families: shapes, densities, sampling law and implicit gradients.

References are independent of the code under test: scipy densities and CDFs, finite
differences of scipy's regularised incomplete beta function, and closed-form moments.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
import scipy.special as sp
import scipy.stats as st
import torch

from distributions import (
    SAMPLE_EPS,
    BetaAD,
    BetaOMT,
    TanhNormal,
    beta_concentration,
    gaussian_scale,
    get_family,
)
from distributions.registry import FAMILIES, DistOptions
from tests.helpers import run_python

BETAS = [BetaOMT, BetaAD]


def _conc(n: int, seed: int, lo: float = -3.0, hi: float = 2.0) -> np.ndarray:
    """Concentrations 1 + e^s, s ~ U(lo, hi): the policy's range (Table 3 clip)."""
    return np.exp(np.random.default_rng(seed).uniform(lo, hi, n)) + 1.0


@pytest.mark.parametrize("cls", BETAS)
def test_beta_shapes_support_and_constraints(cls: type) -> None:
    torch.manual_seed(0)
    a, b = torch.full((4, 3), 2.0), torch.full((4, 3), 5.0)
    d = cls(a, b)
    assert d.has_rsample and d.support.check(torch.tensor(0.5))
    assert set(d.arg_constraints) == {"concentration1", "concentration0"}
    assert d.rsample().shape == (4, 3)
    assert d.rsample((7,)).shape == (7, 4, 3)
    assert d.rsample((2, 5)).shape == (2, 5, 4, 3)
    z = d.rsample((1000,))
    assert float(z.min()) >= SAMPLE_EPS and float(z.max()) <= 1 - SAMPLE_EPS
    e = d.expand(torch.Size([6, 4, 3]))
    assert type(e) is cls and e.rsample().shape == (6, 4, 3)
    if cls is BetaAD:
        assert e.backend == d.backend
    torch.testing.assert_close(d.mean, torch.full((4, 3), 2.0 / 7.0))
    torch.testing.assert_close(d.mode, torch.full((4, 3), 1.0 / 5.0))
    assert torch.isfinite(d.entropy()).all()


@pytest.mark.parametrize("cls", BETAS)
def test_beta_log_prob_matches_scipy(cls: type) -> None:
    a, b = _conc(50, 1), _conc(50, 2)
    z = np.random.default_rng(3).uniform(0.01, 0.99, 50)
    d = cls(torch.tensor(a), torch.tensor(b))
    ours = d.log_prob(torch.tensor(z)).numpy()
    np.testing.assert_allclose(ours, st.beta.logpdf(z, a, b), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(d.entropy().numpy(), st.beta.entropy(a, b), rtol=1e-8)


@pytest.mark.parametrize("cls", BETAS)
@pytest.mark.parametrize("ab", [(1.0, 1.0), (1.5, 6.0), (8.0, 2.5), (1.0 + 1e-6, 1.0 + 7.3)])
def test_beta_samples_follow_beta_law(cls: type, ab: tuple[float, float]) -> None:
    """Kolmogorov-Smirnov against scipy's Beta CDF, n = 20000, fixed seed, reject at p < 1e-3."""
    torch.manual_seed(123)
    a, b = ab
    z = cls(torch.tensor([a]), torch.tensor([b])).sample((20000,)).flatten().double().numpy()
    assert st.kstest(z, st.beta(a, b).cdf).pvalue > 1e-3


def _fd_omt_reference(z: np.ndarray, a: np.ndarray, b: np.ndarray, wrt: str) -> np.ndarray:
    """-dI_z(a, b)/d(param) / pdf(z) with central finite differences of scipy's betainc."""
    h = 1e-6
    if wrt == "a":
        di = (sp.betainc(a + h, b, z) - sp.betainc(a - h, b, z)) / (2 * h)
    else:
        di = (sp.betainc(a, b + h, z) - sp.betainc(a, b - h, z)) / (2 * h)
    return -di / st.beta.pdf(z, a, b)


def test_omt_gradient_matches_incomplete_beta_reference() -> None:
    torch.manual_seed(0)
    a = torch.tensor(_conc(2000, 4), requires_grad=True)
    b = torch.tensor(_conc(2000, 5), requires_grad=True)
    z = BetaOMT(a, b).rsample()
    z.sum().backward()
    zn, an, bn = (t.detach().numpy() for t in (z, a, b))
    inside = (zn > 1e-6) & (zn < 1 - 1e-6)
    for grad, wrt in ((a.grad, "a"), (b.grad, "b")):
        ref = _fd_omt_reference(zn, an, bn, wrt)
        rel = np.abs(grad.numpy() - ref)[inside] / np.abs(ref)[inside]
        assert np.median(rel) < 1e-5, np.median(rel)
        assert rel.max() < 5e-3, rel.max()


@pytest.mark.parametrize("cls", BETAS)
@pytest.mark.parametrize("power", [1, 2])
def test_mc_gradient_of_moments_is_unbiased(cls: type, power: int) -> None:
    """d/da E[z^k] by Monte Carlo vs closed form; tolerance 4 standard errors + 1e-4."""
    torch.manual_seed(7)
    n = 100_000
    a0, b0 = 1.7, 3.2
    a = torch.tensor(a0, dtype=torch.float32, requires_grad=True)
    b = torch.tensor(b0, dtype=torch.float32)
    z = cls(a.expand(n), b.expand(n)).rsample()
    per_sample = []
    for i in range(0, n, 25_000):
        (g,) = torch.autograd.grad((z[i : i + 25_000] ** power).sum(), a, retain_graph=True)
        per_sample.append(g.item())
    # Per-sample derivative d(z^k)/da for the SE: k z^(k-1) dz/da, obtained with a vector vjp.
    a_vec = torch.full((n,), a0, requires_grad=True)
    z2 = cls(a_vec, b.expand(n)).rsample()
    (dz,) = torch.autograd.grad((z2**power).sum(), a_vec)
    mc, se = dz.double().mean().item(), dz.double().std().item() / np.sqrt(n)
    s = a0 + b0
    if power == 1:  # E[z] = a / (a + b)
        exact = b0 / s**2
    else:  # E[z^2] = a (a + 1) / (s (s + 1))
        exact = ((2 * a0 + 1) * s * (s + 1) - a0 * (a0 + 1) * (2 * s + 1)) / (s * (s + 1)) ** 2
    assert abs(mc - exact) < 4 * se + 1e-4, (mc, exact, se)
    assert abs(sum(per_sample) / n - exact) < 4 * se + 1e-4


@pytest.mark.parametrize(("cls", "beta"), [(BetaOMT, 1e4), (BetaAD, 1e6)])
def test_clamped_sample_has_zero_gradient(cls: type, beta: float) -> None:
    """Concentrations that push samples into the clamp region get no gradient there."""
    torch.manual_seed(0)
    a = torch.full((2000,), 1.0, requires_grad=True)
    b = torch.full((2000,), beta, requires_grad=True)
    z = cls(a, b).rsample()
    z.sum().backward()
    clamped = z.detach() <= SAMPLE_EPS
    assert clamped.any() and (~clamped).any()
    assert torch.all(a.grad[clamped] == 0) and torch.isfinite(a.grad).all()
    assert torch.all(a.grad[~clamped] > 0)


def test_tanh_normal_log_prob_and_shapes() -> None:
    torch.manual_seed(0)
    loc, scale = torch.randn(5, 3), torch.rand(5, 3) + 0.1
    d = TanhNormal(loc, scale)
    y = d.rsample((4,))
    assert y.shape == (4, 5, 3) and float(y.abs().max()) <= 1.0
    x = torch.atanh(y.clamp(-1 + 1e-6, 1 - 1e-6))
    # Tianshou's formula: log N(x) - log(1 - tanh(x)^2 + eps)
    expected = st.norm.logpdf(x.numpy(), loc.numpy(), scale.numpy()) - np.log(
        1 - y.numpy() ** 2 + np.finfo(np.float32).eps
    )
    np.testing.assert_allclose(d.log_prob(y).detach().numpy(), expected, rtol=1e-4, atol=1e-3)
    torch.testing.assert_close(d.median, torch.tanh(loc))
    assert d.expand(torch.Size([2, 5, 3])).rsample().shape == (2, 5, 3)


def _tanh_normal_grid_argmax(loc: float, scale: float, n: int = 2_000_001) -> float:
    """Argmax over a fine grid of y's density N(atanh y; loc, scale) / (1 - y^2) (scipy)."""
    y = np.linspace(-1.0, 1.0, n)[1:-1]
    return float(y[np.argmax(st.norm.logpdf(np.arctanh(y), loc, scale) - np.log1p(-y * y))])


def test_tanh_normal_median_is_tanh_loc() -> None:
    """tanh(loc) is y's median: the Normal CDF at atanh(median) is 1/2, and so is the MC rate."""
    loc = torch.tensor([1.0, -0.3, 0.0, 2.5], dtype=torch.float64)
    scale = torch.tensor([0.5, 2.0, 0.1, 1.0], dtype=torch.float64)
    d = TanhNormal(loc, scale)
    med = d.median
    torch.testing.assert_close(med, torch.tanh(loc))
    cdf = st.norm.cdf(np.arctanh(med.numpy()), loc.numpy(), scale.numpy())
    np.testing.assert_allclose(cdf, 0.5, atol=1e-12)
    torch.manual_seed(0)
    below = (d.sample((100_000,)) < med).double().mean(0).numpy()
    np.testing.assert_allclose(below, 0.5, atol=4 * 0.5 / np.sqrt(100_000))


@pytest.mark.parametrize(
    ("loc", "scale"),
    [(1.0, 0.5), (-1.0, 0.5), (0.0, 0.3), (0.7, 0.2), (-2.0, 0.4), (0.3, 0.9), (0.0, 0.8)],
)
def test_tanh_normal_mode_is_the_density_argmax(loc: float, scale: float) -> None:
    """The mode is the argmax of y's density (grid reference), not tanh(loc)."""
    mode = float(TanhNormal(torch.tensor([loc]), torch.tensor([scale])).mode)
    ref = _tanh_normal_grid_argmax(loc, scale)
    if loc == 0.0 and scale > 2**-0.5:  # two equal modes (y = 0 is a minimum): positive one
        ref = abs(ref)
    assert mode == pytest.approx(ref, abs=2e-6)


def test_tanh_normal_mode_differs_from_median() -> None:
    """At loc = 1, scale = 0.5 the peak is at 0.895, tanh(loc) = 0.762."""
    d = TanhNormal(torch.tensor([1.0]), torch.tensor([0.5]))
    assert float(d.mode) == pytest.approx(0.895219, abs=1e-6)
    assert float(d.median) == pytest.approx(0.761594, abs=1e-6)
    # bimodal for scale > 1/sqrt(2): the global peak lies on loc's side, near +-1 here
    wide = TanhNormal(torch.tensor([0.3, -0.3]), torch.tensor([2.0, 2.0])).mode
    assert float(wide[0]) > 0.999 and float(wide[1]) < -0.999


def test_tanh_normal_eval_action_is_the_median() -> None:
    """The registry's evaluation action for tanh_normal is tanh(loc) (Tianshou), named median."""
    fam = get_family("tanh_normal")
    d = fam.make(torch.ones(2, 3), torch.full((2, 3), float(np.log(0.5))), DistOptions())
    torch.testing.assert_close(fam.eval_action(d), torch.tanh(torch.ones(2, 3)))
    torch.testing.assert_close(fam.eval_action(d), d.median)
    assert not torch.allclose(fam.eval_action(d), d.mode)


def test_tanh_normal_log_prob_validates_support() -> None:
    """With validate_args, a value outside [-1, 1] raises like torch's distributions."""
    d = TanhNormal(torch.zeros(3), torch.ones(3), validate_args=True)
    with pytest.raises(ValueError, match="support"):
        d.log_prob(torch.tensor([0.5, 1.5, 0.0]))
    with pytest.raises(ValueError, match="support"):
        d.log_prob(torch.tensor([-1.0001, 0.0, 0.0]))
    assert torch.isfinite(d.log_prob(torch.tensor([-1.0, 0.0, 1.0]))).all()  # closed interval
    y = d.rsample()
    assert torch.isfinite(d.log_prob(y)).all()  # the cached pre-tanh path is validated too
    lax = TanhNormal(torch.zeros(3), torch.ones(3), validate_args=False)
    assert torch.isnan(lax.log_prob(torch.tensor([0.5, 1.5, 0.0])))[1]  # unchecked: NaN


def test_concentration_heads_give_intended_ranges() -> None:
    raw = torch.linspace(-50, 50, 1001)
    default = beta_concentration(raw)
    assert float(default.min()) == pytest.approx(1 + np.exp(-20), rel=1e-6)
    assert float(default.max()) == pytest.approx(1 + np.exp(2), rel=1e-6)
    non_concave = beta_concentration(raw, ["non_concave"])
    assert float(non_concave.min()) == pytest.approx(np.exp(-20), rel=1e-5)
    assert float(non_concave.max()) == pytest.approx(np.exp(2), rel=1e-6)
    soft = beta_concentration(raw, ["softplus"])
    assert float(soft.min()) == pytest.approx(1 + np.log1p(np.exp(-20)), rel=1e-6)
    assert float(soft.max()) == pytest.approx(1 + np.log1p(np.exp(2)), rel=1e-6)
    no_clip = beta_concentration(raw, ["no_clip"])
    assert float(no_clip.max()) == pytest.approx(1 + np.exp(50), rel=1e-5)
    assert float(no_clip.min()) == pytest.approx(1.0)
    scale = gaussian_scale(raw)
    assert float(scale.min()) == pytest.approx(np.exp(-20), rel=1e-5)
    assert float(scale.max()) == pytest.approx(np.exp(2), rel=1e-6)
    with pytest.raises(ValueError, match="unknown Beta ablation"):
        beta_concentration(raw, ["bogus"])


def test_registry_entries_build_their_distributions() -> None:
    assert set(FAMILIES) == {"beta_ad", "beta_omt", "normal", "tanh_normal"}
    raw = torch.zeros(2, 3)
    opts = DistOptions()
    for name, fam in FAMILIES.items():
        d = fam.make(raw, raw, opts)
        s = d.rsample()
        act = fam.to_action(s)
        assert act.shape == (2, 3)
        if name.startswith("beta"):
            torch.testing.assert_close(fam.eval_action(d), torch.full((2, 3), 0.5))
            assert float(act.abs().max()) < 1.0
    with pytest.raises(KeyError, match="unknown dist"):
        get_family("gamma")


ROOT = Path(__file__).resolve().parent.parent
PACKAGE = "distributions"


def _package_import_graph(pkg_dir: Path) -> dict[str, set[str]]:
    """Intra-package imports of every module of ``pkg_dir``: module -> modules it imports.

    Every ``import``/``from ... import`` statement counts, at any depth (function-level, lazy
    imports included); relative imports are resolved. ``from distributions import x`` is an
    edge to the submodule ``x`` when there is one, else to the package (its ``__init__``).
    The implicit import of the parent package by a submodule import is not an edge.
    """
    package = pkg_dir.name
    modules = {
        package if f.stem == "__init__" else f"{package}.{f.stem}": f
        for f in sorted(pkg_dir.glob("*.py"))
    }
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        edges: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: resolve against the package
                    base = f"{package}.{base}" if base else package
                subs = [f"{base}.{alias.name}" for alias in node.names]
                targets = [t for t in subs if t in modules] or [base]
            else:
                continue
            edges.update(t for t in targets if t in modules and t != name)
        graph[name] = edges
    return graph


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a path (first node repeated at the end), or ``None``."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_import_graph_finds_cycles() -> None:
    """The checker itself: a lazy (function-level) import closing a loop is a cycle."""
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


def test_distributions_import_graph_is_acyclic() -> None:
    graph = _package_import_graph(ROOT / PACKAGE)
    # The parser sees function-level imports: BetaAD imports its samplers lazily.
    assert {f"{PACKAGE}.tfp_bridge", f"{PACKAGE}.gamma_ad"} <= graph[f"{PACKAGE}.beta"]
    assert graph[f"{PACKAGE}.errors"] == set()
    cycle = _find_cycle(graph)
    assert cycle is None, "import cycle in distributions/: " + " -> ".join(cycle or [])


def test_light_families_do_not_load_tensorflow_or_numba() -> None:
    """Importing the package and registry, building and sampling the Beta-OMT and Gaussian
    families (and importing the Beta-AD samplers' modules) loads no TF, TFP or numba."""
    code = (
        "import sys, torch\n"
        "import distributions\n"
        "from distributions.registry import FAMILIES, get_family, DistOptions\n"
        "import distributions.gamma_ad, distributions.tfp_bridge, distributions.errors\n"
        "raw = torch.zeros(4, 3, requires_grad=True)\n"
        "for name in ('beta_omt', 'normal', 'tanh_normal'):\n"
        "    fam = get_family(name)\n"
        "    d = fam.make(raw, raw, DistOptions())\n"
        "    s = d.rsample()\n"
        "    d.log_prob(s).sum().backward()\n"
        "    d.sample()\n"
        "heavy = ('tensorflow', 'tensorflow_probability', 'numba')\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in heavy)\n"
        "assert not bad, bad\n"
        "print('ok')\n"
    )
    run_python(code)


def test_beta_ad_torch_backend_falls_back_without_numba() -> None:
    """numba is imported on first use only; where it cannot be, ``impl="auto"`` runs the torch
    code and ``impl="numba"`` says why it cannot run."""
    code = (
        "import sys, torch\n"
        "sys.modules['numba'] = None  # any `import numba` now raises ImportError\n"
        "from distributions import BetaAD, gamma_ad\n"
        "a = torch.full((4, 3), 2.0, requires_grad=True)\n"
        "BetaAD(a, a, backend='torch').rsample().sum().backward()\n"
        "assert torch.isfinite(a.grad).all()\n"
        "assert gamma_ad._resolve('auto', torch.device('cpu')) == 'torch'\n"
        "try:\n"
        "    gamma_ad.sample_beta_with_grads(a, a, True, impl='numba')\n"
        "except RuntimeError as exc:\n"
        "    assert 'needs numba' in str(exc), exc\n"
        "else:\n"
        "    raise AssertionError('impl=numba ran without numba')\n"
        "print('ok')\n"
    )
    run_python(code)


def test_harness_import_graph_is_acyclic() -> None:
    """``harness/`` too: config -> engine -> update -> distributions, no module importing a
    module that imports it back (function-level imports included)."""
    graph = _package_import_graph(ROOT / "harness")
    assert "harness.update" in graph["harness.engine"]
    cycle = _find_cycle(graph)
    assert cycle is None, "import cycle in harness/: " + " -> ".join(cycle or [])
