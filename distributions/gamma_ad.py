"""Native PyTorch implicit reparameterization gradients for Gamma and Beta samples (no TensorFlow).

This is the estimator of "SAC-Beta-AD" (paper, Sec. 3.2) computed without TensorFlow: the
implicit reparameterization gradient of Figurnov, Mohamed & Mnih (2018), "Implicit
Reparameterization Gradients", Eq. (5): for x ~ Gamma(alpha, 1) with CDF P(alpha, x) (the
regularised lower incomplete gamma function),

    dx/dalpha = -(dP(alpha, x)/dalpha) / p(x | alpha),

where dP/dalpha is obtained, as in TensorFlow's ``RandomGammaGrad`` (Eigen's
``gamma_sample_der_alpha``, after Moore 1982, Algorithm AS 187), by forward-mode
differentiation -- dual numbers (value, d/dalpha) -- of the two classical evaluations of
P(alpha, x):

* the power series  P = x^a e^-x / Gamma(a+1) * (1 + sum_n x^n / ((a+1)...(a+n))), for x < a + 1;
* the continued fraction of Q = 1 - P = x^a e^-x / Gamma(a) * p_k/q_k (three-term recurrences
  for p_k, q_k), otherwise.

The density's factor x^a e^-x / Gamma(a) cancels analytically, so we return
d log x / dalpha directly (no ``lgamma``, no underflow for tiny x):

* series:  d log x/da = -(S' + S (log x - psi(a + 1))) / a,  S = 1 + sum_n c_n, S' = dS/da;
* fraction: d log x/da = F' + F (log x - psi(a)),             F = p_k / q_k,    F' = dF/da.

The evaluation is vectorised for small-batch speed rather than iterated term by term: the
series' terms and their derivatives come from one ``cumprod``/``cumsum`` over a block of terms
(c_n = prod_k x/(a+k), dc_n/da = -c_n sum_k 1/(a+k)), and a block of fraction steps is one
product of 2x2 recurrence matrices evaluated as a balanced tree of dual-number matrix products
(so the Python cost is logarithmic in the number of steps). Blocks repeat, on the rows not yet
converged, until the derivative converges to ~1e-13 relative. Internals are float64; float32 in,
float32 out. All code is device-agnostic tensor code (CPU or CUDA).

Beta(a, b) samples are z = g1 / (g1 + g2) = sigmoid(log g1 - log g2), g1 ~ Gamma(a, 1),
g2 ~ Gamma(b, 1), computed in log space as TensorFlow Probability does. Since
dz/dg1 = z (1 - z) / g1 and dz/dg2 = -z (1 - z) / g2 (and g1 depends only on a, g2 only on b):

    dz/da =  z (1 - z) d log g1 / da,      dz/db = -z (1 - z) d log g2 / db.

Gamma draws use ``torch._standard_gamma`` (torch's global generator, so ``torch.manual_seed``
makes them reproducible); for concentrations < 1 the draw is Gamma(a + 1) * U^(1/a), taken in
log space (as TFP's CPU sampler does), so tiny draws keep their gradient.

Cross-checked against ``tf.raw_ops.RandomGammaGrad`` and an mpmath high-precision derivative
in ``tests/test_gamma_ad.py``.
"""

from __future__ import annotations

import torch

REL_TOL = 1e-13
"""Convergence tolerance of the series/fraction derivative (relative, float64)."""

SERIES_BLOCK = 16
"""Series terms evaluated per vectorised block."""

FRACTION_BLOCK = 16
"""Continued-fraction steps per vectorised block (a power of two: one tree product)."""

SERIES_BELOW = 7.0
"""Use the series where x < max(a + 1, SERIES_BELOW), the continued fraction elsewhere."""

MAX_TERMS = 1024
"""Most series terms or fraction steps per element (TF's float64 kernel stops at 500)."""

_TINY = 1e-300


def _dual_matmul(
    a: torch.Tensor, da: torch.Tensor, b: torch.Tensor, db: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Product of batched 2x2 dual matrices (a + eps da)(b + eps db); layout ``[2, 2, ...]``."""

    def mm(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return x[:, 0:1] * y[0:1] + x[:, 1:2] * y[1:2]

    return mm(a, b), mm(da, b) + mm(a, db)


def _normalise(m: torch.Tensor, dm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rescale each dual matrix by its largest |entry| (the convergents are scale-free)."""
    s = m.abs().amax(dim=(0, 1), keepdim=True).clamp_min(_TINY)
    return m / s, dm / s


def _series_dlog(a: torch.Tensor, x: torch.Tensor, ell: torch.Tensor) -> torch.Tensor:
    """d log x / da from the forward-mode-differentiated power series (use for x < a + 1).

    ``ell`` is log x - psi(a + 1). Per block of terms n = o+1 .. o+K, with C_n = prod x/(a+j)
    and S_n = sum 1/(a+j) over j = o+1 .. n (cumulative product and sum), the terms are
    c_n = c_o C_n and dc_n/da = -c_n (s_o + S_n).
    """
    out = torch.empty_like(a)
    c_o = torch.ones_like(a)  # c_0 = 1
    s_o = torch.zeros_like(a)  # s_0 = 0
    ans = torch.ones_like(a)  # S = 1 + sum c_n
    dans = torch.zeros_like(a)  # S' = sum dc_n/da
    rows = torch.arange(a.shape[0], device=a.device)
    k = torch.arange(1, SERIES_BLOCK + 1, device=a.device, dtype=a.dtype)
    offset = 0
    while True:
        inv = (a[:, None] + (k + offset)).reciprocal_()
        cp = torch.cumprod(inv.mul(x[:, None]), dim=1)
        cs = torch.cumsum(inv, dim=1)
        sum_c = cp.sum(dim=1)
        sum_cs = torch.linalg.vecdot(cp, cs)
        ans = ans + c_o * sum_c
        dans = dans - c_o * (s_o * sum_c + sum_cs)
        c_o = c_o * cp[:, -1]
        s_o = s_o + cs[:, -1]
        offset += SERIES_BLOCK
        done = c_o * s_o <= REL_TOL * dans.abs()
        if offset >= MAX_TERMS:
            done = torch.ones_like(done)
        if bool(done.all()):
            out[rows] = -(dans + ans * ell) / a
            return out
        if bool(done.any()):
            d = done.nonzero().squeeze(1)
            out[rows[d]] = -(dans[d] + ans[d] * ell[d]) / a[d]
            keep = (~done).nonzero().squeeze(1)
            a, x, ell, rows = a[keep], x[keep], ell[keep], rows[keep]
            c_o, s_o, ans, dans = c_o[keep], s_o[keep], ans[keep], dans[keep]


def _fraction_dlog(a: torch.Tensor, x: torch.Tensor, ell: torch.Tensor) -> torch.Tensor:
    """d log x / da from the forward-mode-differentiated continued fraction (x >= a + 1).

    ``ell`` is log x - psi(a).

    Eigen's recurrence (``igammac_cf_impl``): with y_k = 1 - a + k, z_k = x + 2 - a + 2k,
    (p_k, p_{k-1}) = M_k (p_{k-1}, p_{k-2}), M_k = [[z_k, -y_k k], [1, 0]], and the same for q;
    dM_k/da = [[-1, k], [0, 0]]. Start: p_0 = x + 1, p_-1 = 1, q_0 = x (x + 2 - a), q_-1 = x,
    dq_0/da = -x. A block of steps is the product M_K ... M_1 (dual), by pairwise tree reduction.
    """
    n = a.shape[0]
    out = torch.empty_like(a)
    rows = torch.arange(n, device=a.device)
    one, zero = torch.ones_like(a), torch.zeros_like(a)
    z0 = x + 2.0 - a
    # State: columns (p, q), rows (k, k-1); layout [2, 2, n].
    st = torch.stack([torch.stack([x + 1.0, x * z0]), torch.stack([one, x])])
    dst = torch.stack([torch.stack([zero, -x]), torch.stack([zero, zero])])
    k = torch.arange(1, FRACTION_BLOCK + 1, device=a.device, dtype=a.dtype)
    offset = 0
    while True:
        kk = (k + offset).expand(a.shape[0], FRACTION_BLOCK)
        zk = z0[:, None] + 2.0 * kk
        yck = ((1.0 - a)[:, None] + kk) * kk
        ones, zeros = torch.ones_like(zk), torch.zeros_like(zk)
        m = torch.stack([torch.stack([zk, -yck]), torch.stack([ones, zeros])])
        dm = torch.stack([torch.stack([-ones, kk]), torch.stack([zeros, zeros])])
        while m.shape[-1] > 1:  # tree product: later steps multiply from the left
            m, dm = _normalise(
                *_dual_matmul(m[..., 1::2], dm[..., 1::2], m[..., 0::2], dm[..., 0::2])
            )
        st, dst = _normalise(*_dual_matmul(m[..., 0], dm[..., 0], st, dst))
        offset += FRACTION_BLOCK
        ans = st[:, 0] / st[:, 1]  # convergents K and K - 1
        dans = (dst[:, 0] - ans * dst[:, 1]) / st[:, 1]
        res_all = dans + ans * ell
        res = res_all[0]
        done = (res - res_all[1]).abs() <= REL_TOL * res.abs()
        if offset >= MAX_TERMS:
            done = torch.ones_like(done)
        if bool(done.all()):
            out[rows] = res
            return out
        if bool(done.any()):
            out[rows[done]] = res[done]
            keep = ~done
            a, x, ell, z0, rows = a[keep], x[keep], ell[keep], z0[keep], rows[keep]
            st, dst = st[..., keep], dst[..., keep]


def log_gamma_grad_alpha(alpha: torch.Tensor, log_x: torch.Tensor) -> torch.Tensor:
    """d log x / d alpha for x ~ Gamma(alpha, 1), given log x (implicit reparameterization).

    Equals ``RandomGammaGrad(alpha, x) / x`` of TensorFlow (Figurnov et al. 2018), computed in
    float64 and returned in the dtype of ``alpha``. Shapes must match.
    """
    dtype = alpha.dtype
    a = alpha.detach().to(torch.float64).reshape(-1)
    lx = log_x.detach().to(torch.float64).reshape(-1)
    x = lx.exp()
    psi = torch.digamma(a)
    series = (x < a + 1.0) | (x < SERIES_BELOW)
    if bool(series.all()):
        out = _series_dlog(a, x, lx - psi - a.reciprocal())  # psi(a + 1) = psi(a) + 1/a
    else:
        out = torch.empty_like(a)
        idx_s = series.nonzero().squeeze(1)
        idx_f = (~series).nonzero().squeeze(1)
        if idx_s.numel():
            a_s = a[idx_s]
            out[idx_s] = _series_dlog(
                a_s, x[idx_s], lx[idx_s] - psi[idx_s] - a_s.reciprocal()
            )
        out[idx_f] = _fraction_dlog(a[idx_f], x[idx_f], lx[idx_f] - psi[idx_f])
    return out.reshape(alpha.shape).to(dtype)


def gamma_grad_alpha(alpha: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """dx/d alpha = -(dP(alpha, x)/d alpha) / p(x | alpha) for x ~ Gamma(alpha, 1).

    The per-sample implicit reparameterization gradient of Figurnov et al. (2018), Eq. (5);
    the same quantity as TensorFlow's ``tf.raw_ops.RandomGammaGrad(alpha, x)``. 0 at x = 0.
    """
    x64 = x.detach().to(torch.float64)
    d = log_gamma_grad_alpha(alpha.to(torch.float64), x64.log())
    return torch.where(x64 > 0, x64 * d, torch.zeros_like(d)).to(alpha.dtype)


def sample_log_gamma(alpha: torch.Tensor) -> torch.Tensor:
    """log g, g ~ Gamma(alpha, 1), float64, from torch's global generator (log space for alpha < 1)."""
    a = alpha.detach().to(torch.float64)
    small = a < 1.0
    if not bool(small.any()):
        return torch._standard_gamma(a).log()
    boosted = torch._standard_gamma(torch.where(small, a + 1.0, a)).log()
    u = torch.rand_like(a)
    return boosted + torch.where(small, torch.log1p(-u) / a, torch.zeros_like(a))


def sample_beta_with_grads(
    a: torch.Tensor, b: torch.Tensor, need_grad: bool
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """Sample z ~ Beta(a, b); return z and, if ``need_grad``, dz/da and dz/db (same contract as
    :func:`distributions.tfp_bridge.sample_beta_with_grads`).

    :param a: concentration1 (any shape, float32 or float64, any device).
    :param b: concentration0, same shape as ``a``.
    :param need_grad: whether to compute the implicit gradients (Figurnov et al. 2018).
    """
    shape, dtype = a.shape, a.dtype
    ab = torch.stack((a.detach(), b.detach())).to(torch.float64).reshape(-1)
    log_g = sample_log_gamma(ab)
    lg1, lg2 = log_g.reshape(2, -1)
    z = torch.sigmoid(lg1 - lg2)
    if not need_grad:
        return z.reshape(shape).to(dtype), None, None
    dlog = log_gamma_grad_alpha(ab, log_g).reshape(2, -1)
    zz = z * (1.0 - z)
    da = zz * dlog[0]
    db = -zz * dlog[1]
    return tuple(t.reshape(shape).to(dtype) for t in (z, da, db))  # type: ignore[return-value]
