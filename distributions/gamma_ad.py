"""Implicit reparameterization gradients for Gamma and Beta samples without TensorFlow.

The estimator of "SAC-Beta-AD" (paper, Sec. 3.2) without TensorFlow: the implicit
reparameterization gradient of Figurnov, Mohamed & Mnih (2018), "Implicit Reparameterization
Gradients", Eq. (5). For x ~ Gamma(a, 1) with CDF P(a, x), the regularised lower incomplete
gamma function,

    dx/da = -(dP(a, x)/da) / p(x | a),

where dP/da comes, as in TensorFlow's ``RandomGammaGrad`` (Eigen's ``gamma_sample_der_alpha``,
after Moore 1982, Algorithm AS 187), from forward-mode differentiation -- dual numbers
(value, d/da) -- of one of two classical evaluations of P(a, x):

* the power series  P = x^a e^-x / Gamma(a + 1) * S,  S = 1 + sum_n x^n / ((a+1)...(a+n));
* the continued fraction  Q = 1 - P = x^a e^-x / Gamma(a) * F,  F = lim p_k / q_k (three-term
  recurrences for p_k and q_k).

The density's factor x^a e^-x / Gamma(a) cancels analytically, so we return d log x / da,
which needs only log x (no underflow for tiny draws, no ``lgamma``):

* series:    d log x/da = -(S' + S (log x - psi(a + 1))) / a,
* fraction:  d log x/da =   F' + F (log x - psi(a)).

Two implementations of the same estimator, both with float64 internals (float32 in, float32
out):

* ``"numba"`` (CPU tensors, default there): Eigen's float64 loop ported line by line -- same
  series/fraction switch (fraction iff x > 1 and x > a), recurrences, stopping rules and 500
  iteration cap -- compiled with numba (a dependency of Tianshou), in
  :mod:`distributions.gamma_eigen`. It matches mpmath to ~1e-13 and TF's float64
  ``RandomGammaGrad`` to < 1e-12 (``tests/test_gamma_ad.py``).
  Differences: our output is d log x/da, and we do not return 0 where Eigen's x^a e^-x/Gamma(a)
  underflows (tiny x), since the log-space form needs no such cut-off.
* ``"torch"`` (any device, e.g. CUDA; the fallback without numba): device-agnostic tensor
  code, vectorised across samples *and* terms. A block of series terms is one ``cumprod`` and
  one ``cumsum`` (c_n = prod_j x/(a+j), dc_n/da = -c_n sum_j 1/(a+j), the dual part of the
  recurrence in closed form); a block of fraction steps is the product of the 2x2 recurrence
  matrices as a balanced tree, in dual numbers carried as complex a + i h (h = 2^-200, so h^2
  vanishes below double precision and complex arithmetic *is* dual arithmetic). Series for
  x < max(10, a + 1) (cheaper per term in this form; < 1e-10 lost to cancellation), fraction
  beyond; blocks repeat on unconverged rows until a 1e-13 relative change.

Beta(a, b) draws are z = g1 / (g1 + g2) = sigmoid(log g1 - log g2), g1 ~ Gamma(a, 1),
g2 ~ Gamma(b, 1), in log space as TensorFlow Probability does. With dz/dg1 = z (1 - z) / g1,
dz/dg2 = -z (1 - z) / g2, and g1 depending on a only, g2 on b only:

    dz/da = z (1 - z) d log g1/da,      dz/db = -z (1 - z) d log g2/db.

Gamma draws use ``torch._standard_gamma`` (torch's global generator: ``torch.manual_seed``
makes them reproducible; or an explicit ``generator``, which draws what the global generator
would draw in that generator's state). For concentrations < 1 the draw is
Gamma(a + 1) U^(1/a), formed in log space as in TFP's CPU sampler, so tiny draws keep a finite
log and gradient.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from distributions.errors import InvalidConcentrationError, first_invalid_concentration
from distributions.gamma_eigen import numba_kernels

IMPLS = ("auto", "numba", "torch")
"""``"auto"``: numba for CPU tensors when numba is importable, else the torch code."""

REL_TOL = 1e-13
"""Torch path: stop when the derivative changes by less than this (relative) over a step."""

SERIES_BLOCK = 16
"""Torch path: series terms per vectorised block."""

FRACTION_BLOCK = 16
"""Torch path: fraction steps per vectorised block (a power of two: one tree product)."""

SERIES_BELOW = 10.0
"""Torch path: series where x < max(SERIES_BELOW, a + 1), fraction elsewhere. The fraction
needs <= 10 steps for x >= 10, but a step costs ~10 series terms in the vectorised form; below
x = 10 the series loses < 1e-10 to cancellation."""

MAX_TERMS = 1024
"""Torch path: most series terms or fraction steps per element."""

DUAL_H = 2.0**-200
"""Torch path: dual-number step; a + eps is carried as the complex a + i h (d/da = Im / h)."""


def _series_dlog(a: torch.Tensor, x: torch.Tensor, ell: torch.Tensor) -> torch.Tensor:
    """d log x / da by the forward-mode-differentiated power series.

    ``ell`` is log x - psi(a + 1). A block of terms n = o+1 .. o+K has, with
    C_n = prod x/(a+j), S_n = sum 1/(a+j) over j = o+1 .. n (one ``cumprod``, one ``cumsum``),
    c_n = c_o C_n and dc_n/da = -c_n (s_o + S_n): the dual part of Eigen's recurrence in closed
    form. Rows not converged after a block continue with the next one.
    """
    out = rows = None  # rows: indices of the rows still iterating (None: all of them)
    ans = torch.ones_like(a)  # S = 1 + sum c_n
    dans = torch.zeros_like(a)  # S' = sum dc_n/da
    c_o = torch.ones_like(a)  # last term so far (c_0 = 1)
    s_o = torch.zeros_like(a)  # sum 1/(a+j) so far
    k = torch.arange(1, SERIES_BLOCK + 1, device=a.device, dtype=a.dtype)
    offset = 0
    while True:
        inv = (a[:, None] + (k + offset)).reciprocal_()
        cp = torch.cumprod(inv * x[:, None], dim=1)
        cs = torch.cumsum(inv, dim=1)
        sum_c = cp.sum(dim=1)
        ans = ans + c_o * sum_c
        dans = dans - c_o * (s_o * sum_c + torch.linalg.vecdot(cp, cs))
        c_o = c_o * cp[:, -1]
        s_o = s_o + cs[:, -1]
        offset += SERIES_BLOCK
        todo = c_o * s_o > REL_TOL * dans.abs()
        more = offset < MAX_TERMS and bool(todo.any())
        out, rows = _store_rows(out, rows, -(dans + ans * ell) / a)
        if not more:
            return out
        i = todo.nonzero().squeeze(1)
        a, x, ell, ans, dans, c_o, s_o, rows = (
            t[i] for t in (a, x, ell, ans, dans, c_o, s_o, rows)
        )


def _fraction_dlog(a: torch.Tensor, x: torch.Tensor, ell: torch.Tensor) -> torch.Tensor:
    """d log x / da by the forward-mode-differentiated continued fraction.

    ``ell`` is log x - psi(a). Eigen's recurrence (``igammac_cf_impl``): with y_k = 1 - a + k,
    z_k = x + 2 - a + 2k, (p_k, p_{k-1}) = M_k (p_{k-1}, p_{k-2}), M_k = [[z_k, -y_k k], [1, 0]],
    the same for q, from p_0 = x + 1, p_-1 = 1, q_0 = x (x + 2 - a), q_-1 = x, and
    F = p_k / q_k. In dual numbers a -> a + eps. A block of steps is the product
    M_K ... M_1, formed as a balanced tree (each M_k scaled by 1/Re z_k, which cancels in
    p/q). Rows not converged after a block continue with the next one.
    """
    out = rows = None
    ad = torch.complex(a, torch.full_like(a, DUAL_H))  # a + eps
    z0 = x + 2.0 - ad
    # State: rows (k, k-1), columns (p, q); layout [2, 2, n].
    one = torch.ones_like(z0)
    st = torch.stack([torch.stack([x + 1.0, x * z0]), torch.stack([one, x * one])])
    k = torch.arange(1, FRACTION_BLOCK + 1, device=a.device, dtype=a.dtype)
    offset = 0
    while True:
        kk = k + offset
        zk = z0[:, None] + 2.0 * kk
        scale = zk.real.reciprocal()
        yck = ((1.0 - ad)[:, None] + kk) * (kk * scale)
        m = torch.stack(
            [torch.stack([zk * scale, -yck]), torch.stack([scale + 0j, torch.zeros_like(zk)])]
        )
        while m.shape[-1] > 1:  # later steps multiply from the left
            m = _cmatmul(m[..., 1::2], m[..., 0::2])
        st = _cmatmul(m[..., 0], st)
        st = st / st.real.abs().amax(dim=(0, 1), keepdim=True)
        offset += FRACTION_BLOCK
        f = st[:, 0] / st[:, 1]  # convergents K and K - 1, as dual numbers
        r = f.imag / DUAL_H + f.real * ell
        res = r[0]
        todo = (res - r[1]).abs() > REL_TOL * res.abs()
        more = offset < MAX_TERMS and bool(todo.any())
        out, rows = _store_rows(out, rows, res)
        if not more:
            return out
        i = todo.nonzero().squeeze(1)
        ad, z0, ell, rows, st = ad[i], z0[i], ell[i], rows[i], st[..., i]


def _store_rows(
    out: torch.Tensor | None, rows: torch.Tensor | None, res: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Write the results of the rows still iterating (``rows``; None: all) into ``out``."""
    if rows is None:
        return res, torch.arange(res.shape[0], device=res.device)
    out[rows] = res  # type: ignore[index]
    return out, rows  # type: ignore[return-value]


def _cmatmul(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Batched 2x2 matrix product, layout ``[2, 2, ...]``."""
    return x[:, 0:1] * y[0:1] + x[:, 1:2] * y[1:2]


def _dlog_torch(a: torch.Tensor, lx: torch.Tensor) -> torch.Tensor:
    """Torch path of :func:`log_gamma_grad_alpha` (flat float64 tensors, any device)."""
    x = lx.exp()
    psi = torch.digamma(a)
    series = (x < SERIES_BELOW) | (x < a + 1.0)
    n_s = int(series.sum())
    if n_s == a.shape[0]:
        return _series_dlog(a, x, lx - psi - a.reciprocal())  # psi(a + 1) = psi(a) + 1/a
    if n_s == 0:
        return _fraction_dlog(a, x, lx - psi)
    out = torch.empty_like(a)
    cols = torch.stack((a, x, lx, psi))
    i_s = series.nonzero().squeeze(1)
    a_s, x_s, lx_s, psi_s = cols[:, i_s]
    out[i_s] = _series_dlog(a_s, x_s, lx_s - psi_s - a_s.reciprocal())
    i_f = (~series).nonzero().squeeze(1)
    a_f, x_f, lx_f, psi_f = cols[:, i_f]
    out[i_f] = _fraction_dlog(a_f, x_f, lx_f - psi_f)
    return out


def _resolve(impl: str, device: torch.device) -> str:
    if impl not in IMPLS:
        raise ValueError(f"unknown implementation {impl!r}; choose from {IMPLS}")
    if impl == "auto":
        return "numba" if device.type == "cpu" and numba_kernels() is not None else "torch"
    if impl == "numba" and (device.type != "cpu" or numba_kernels() is None):
        raise RuntimeError("the numba implementation needs numba and CPU tensors")
    return impl


def log_gamma_grad_alpha(
    alpha: torch.Tensor, log_x: torch.Tensor, impl: str = "auto"
) -> torch.Tensor:
    """d log x / d alpha for x ~ Gamma(alpha, 1), given log x (implicit reparameterization).

    Equals ``RandomGammaGrad(alpha, x) / x`` of TensorFlow (Figurnov et al. 2018), computed in
    float64 and returned in the dtype (and on the device) of ``alpha``.

    :param alpha: concentrations (> 0), any shape.
    :param log_x: log of the Gamma(alpha, 1) draws, same shape.
    :param impl: ``"auto"``, ``"numba"`` (CPU) or ``"torch"`` (any device); see module doc.
    """
    a = alpha.detach().to(torch.float64).reshape(-1).contiguous()
    lx = log_x.detach().to(a.device, torch.float64).reshape(-1).contiguous()
    if _resolve(impl, a.device) == "numba":
        out_np = np.empty(a.shape[0])
        numba_kernels()["dlog"](a.numpy(), lx.numpy(), out_np)
        out = torch.from_numpy(out_np)
    else:
        out = _dlog_torch(a, lx)
    return out.reshape(alpha.shape).to(alpha.dtype)


def gamma_grad_alpha(alpha: torch.Tensor, x: torch.Tensor, impl: str = "auto") -> torch.Tensor:
    """dx/d alpha = -(dP(alpha, x)/d alpha) / p(x | alpha) for x ~ Gamma(alpha, 1).

    The per-sample implicit reparameterization gradient of Figurnov et al. (2018), Eq. (5): the
    quantity of TensorFlow's ``tf.raw_ops.RandomGammaGrad(alpha, x)``; 0 at x = 0 (as there).

    :param alpha: concentrations (> 0), any shape.
    :param x: Gamma(alpha, 1) draws (>= 0), same shape.
    :param impl: see :func:`log_gamma_grad_alpha`.
    """
    x64 = x.detach().to(torch.float64)
    d = log_gamma_grad_alpha(alpha.to(torch.float64), x64.log(), impl)
    return torch.where(x64 > 0, x64 * d, torch.zeros_like(d)).to(alpha.dtype)


def sample_log_gamma(alpha: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """log g, g ~ Gamma(alpha, 1), in float64, from ``generator`` (default: torch's global one).

    For alpha < 1: log Gamma(alpha + 1) + log(U) / alpha (log space, as TFP's CPU sampler).
    """
    a = alpha.detach().to(torch.float64)
    small = a < 1.0
    if not bool(small.any()):
        return torch._standard_gamma(a, generator=generator).log()
    boosted = torch._standard_gamma(torch.where(small, a + 1.0, a), generator=generator).log()
    u = _uniform_like(a, generator)
    return boosted + torch.where(small, torch.log1p(-u) / a, torch.zeros_like(a))


def _invalid(conc: np.ndarray) -> Exception:
    """The error for a concentration that is not positive and finite (the numba loop's input)."""
    return InvalidConcentrationError(
        f"no Gamma draw for the Beta-AD concentration {first_invalid_concentration(conc, 5e-324)}"
        ": concentrations must be positive and finite; unclipped heads (--ablation no_clip) "
        "overflow exp(x) to inf, and with non_concave underflow it to 0"
    )


def _uniform_like(x: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """U(0, 1) of ``x``'s shape, dtype and device: ``torch.rand_like(x)``'s draw, from
    ``generator`` (default: torch's global one)."""
    return torch.rand(x.shape, dtype=x.dtype, device=x.device, generator=generator)


def _beta_draw(
    a: torch.Tensor,
    b: torch.Tensor,
    need_grad: bool,
    impl: str,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, ...]:
    """Flat float64 (z, dz/da, dz/db, log g1, log g2); derivatives ``None`` unless needed."""
    ab = torch.stack((a.detach().reshape(-1), b.detach().reshape(-1))).to(torch.float64)
    ab = ab.reshape(-1)
    if _resolve(impl, ab.device) == "numba":
        # Same draws as the torch code (same RNG calls); the rest fused in one compiled loop,
        # which also keeps MKL's multithreaded log/exp out of the way for these small arrays.
        conc = ab.numpy()
        if not (conc.min() > 0.0 and conc.max() < math.inf):  # NaN fails both
            raise _invalid(conc)
        small = conc < 1.0
        boost = bool(small.any())
        g = torch._standard_gamma(
            torch.from_numpy(np.where(small, conc + 1.0, conc)), generator=generator
        )
        u = _uniform_like(ab, generator) if boost else torch.empty(0, dtype=torch.float64)
        out = np.empty((5, conc.shape[0] // 2))
        numba_kernels()["beta"](conc, g.numpy(), u.numpy(), need_grad, out)
        z, da, db, lg1, lg2 = torch.from_numpy(out)
        return (z, da, db, lg1, lg2) if need_grad else (z, None, None, lg1, lg2)
    log_g = sample_log_gamma(ab, generator)
    lg1, lg2 = log_g.reshape(2, -1)
    z = torch.sigmoid(lg1 - lg2)
    if not need_grad:
        return z, None, None, lg1, lg2
    dlog = log_gamma_grad_alpha(ab, log_g, impl).reshape(2, -1)
    zz = z * (1.0 - z)
    return z, zz * dlog[0], -zz * dlog[1], lg1, lg2


def sample_beta_with_grads(
    a: torch.Tensor,
    b: torch.Tensor,
    need_grad: bool,
    impl: str = "auto",
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """Sample z ~ Beta(a, b); return z and, if ``need_grad``, dz/da and dz/db.

    Same contract as :func:`distributions.tfp_bridge.sample_beta_with_grads` (the
    ``backend="torch"`` sampler of :class:`distributions.beta.BetaAD`).

    :param a: concentration1 (any shape, float32 or float64, any device).
    :param b: concentration0, same shape as ``a``.
    :param need_grad: whether to compute the implicit gradients (Figurnov et al. 2018).
    :param impl: see :func:`log_gamma_grad_alpha`.
    :param generator: the generator of ``a``'s device to draw from (default: torch's global
        one); the draws are those of the global generator in ``generator``'s state, which
        ends where the global one would.
    :returns: tensors with the shape, dtype and device of ``a``; finite for every positive
        finite float32 concentration (2e-9 .. 3.4e38 and subnormals, ``tests/test_gamma_ad.py``).
    :raises InvalidConcentrationError: (numba kernel) a concentration is 0, negative, inf or NaN.
    """
    z, da, db, _, _ = _beta_draw(a, b, need_grad, impl, generator)
    out = tuple(None if t is None else t.reshape(a.shape).to(a.dtype) for t in (z, da, db))
    return out  # type: ignore[return-value]


def sample_beta_with_gammas(
    a: torch.Tensor, b: torch.Tensor, impl: str = "auto"
) -> dict[str, torch.Tensor]:
    """Diagnostics: one Beta draw per element with the gamma draws behind it (flat, float64).

    :returns: ``z``, ``dz_da``, ``dz_db``, ``log_g1``, ``log_g2`` -- the same draw and
        derivatives that :func:`sample_beta_with_grads` returns for the same torch RNG state.
    """
    z, da, db, lg1, lg2 = _beta_draw(a, b, True, impl)
    return {"z": z, "dz_da": da, "dz_db": db, "log_g1": lg1, "log_g2": lg2}
