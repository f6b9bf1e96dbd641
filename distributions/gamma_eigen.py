"""Eigen's float64 ``gamma_sample_der_alpha`` ported line by line and compiled with numba: the
``"numba"`` implementation of :mod:`distributions.gamma_ad` (CPU tensors; the estimator of
SAC-Beta-AD, paper Sec. 3.2, as TensorFlow's ``RandomGammaGrad`` computes it).

:func:`numba_kernels` compiles two loops over numpy float64 arrays: d log x/da of Gamma draws
(``"dlog"``) and Beta draws with their derivatives, fused (``"beta"``). Both call
:func:`_dlog_one`, the plain-Python transcription.
"""

from __future__ import annotations

import math
from typing import Any

EIGEN_MAX_ITER = 500
"""Eigen's iteration cap for float64 ``gamma_sample_der_alpha`` (used by the numba kernel)."""


def _dlog_one(a: float, lx: float) -> float:  # pragma: no cover - compiled by numba
    """d log x / da at (a, log x): Eigen's ``gamma_sample_der_alpha`` in float64.

    ``igamma_generic_impl`` picks the fraction iff x > 1 and x > a; ``igamma_series_impl`` and
    ``igammac_cf_impl`` are transcribed in SAMPLE_DERIVATIVE mode with their stopping rules
    and 500-iteration cap; the final factor x (and Eigen's ``main_igamma_term == 0`` cut-off)
    are dropped to return d log x/da. Plain Python; :func:`numba_kernels` registers it with
    numba (``register_jitable``), which then compiles it into the loops below.
    """
    machep = 1.1102230246251565e-16  # cephes_helper<double>::machep() = eps / 2
    big = 4503599627370496.0  # 1 / eps
    biginv = 2.220446049250313e-16
    if not a > 0.0 or lx != lx:
        return math.nan
    x = math.exp(lx)
    # psi(a): recurrence up to z >= 10, then the asymptotic series (error ~1e-16).
    z = a
    psi = 0.0
    while z < 10.0:
        psi -= 1.0 / z
        z += 1.0
    iz2 = 1.0 / (z * z)
    poly = iz2 * (
        1.0 / 12
        - iz2
        * (
            1.0 / 120
            - iz2 * (1.0 / 252 - iz2 * (1.0 / 240 - iz2 * (1.0 / 132 - iz2 * (691.0 / 32760))))
        )
    )
    psi += math.log(z) - 0.5 / z - poly
    if x > 1.0 and x > a:  # igammac_cf_impl
        y = 1.0 - a
        zz = x + y + 1.0
        c = 0.0
        pkm2 = 1.0
        qkm2 = x
        pkm1 = x + 1.0
        qkm1 = zz * x
        ans = pkm1 / qkm1
        dpkm2 = 0.0
        dqkm2 = 0.0
        dpkm1 = 0.0
        dqkm1 = -x
        dans = (dpkm1 - ans * dqkm1) / qkm1
        for _ in range(EIGEN_MAX_ITER):
            c += 1.0
            y += 1.0
            zz += 2.0
            yc = y * c
            pk = pkm1 * zz - pkm2 * yc
            qk = qkm1 * zz - qkm2 * yc
            dpk = dpkm1 * zz - pkm1 - dpkm2 * yc + pkm2 * c
            dqk = dqkm1 * zz - qkm1 - dqkm2 * yc + qkm2 * c
            if qk != 0.0:
                ans = pk / qk
                dans_prev = dans
                dans = (dpk - ans * dqk) / qk
                if abs(dans - dans_prev) <= machep:
                    break
            pkm2 = pkm1
            pkm1 = pk
            qkm2 = qkm1
            qkm1 = qk
            dpkm2 = dpkm1
            dpkm1 = dpk
            dqkm2 = dqkm1
            dqkm1 = dqk
            if abs(pk) > big:
                pkm2 *= biginv
                pkm1 *= biginv
                qkm2 *= biginv
                qkm1 *= biginv
                dpkm2 *= biginv
                dpkm1 *= biginv
                dqkm2 *= biginv
                dqkm1 *= biginv
        return dans + ans * (lx - psi)
    # igamma_series_impl
    r = a
    c = 1.0
    ans = 1.0
    dc = 0.0
    dans = 0.0
    for _ in range(EIGEN_MAX_ITER):
        r += 1.0
        term = x / r
        dterm = -x / (r * r)
        dc = term * dc + dterm * c
        dans += dc
        c *= term
        ans += c
        if abs(dc) <= machep * abs(dans):
            break
    return -(dans + ans * (lx - psi - 1.0 / a)) / a


def _dlog_loop(a: Any, log_x: Any, out: Any) -> None:  # pragma: no cover - compiled
    """out[i] = d log x/da at (a[i], log_x[i]) (numpy float64 arrays)."""
    for i in range(a.shape[0]):
        out[i] = _dlog_one(a[i], log_x[i])


def _beta_loop(conc: Any, g: Any, u: Any, need_grad: bool, out: Any) -> None:  # pragma: no cover
    """Beta draws and derivatives from gamma draws, fused (numpy float64 arrays).

    ``conc`` = (a, b) flat (2n), ``g`` their Gamma draws (of a + 1 where a < 1, then scaled by
    ``u``^(1/a) in log space; ``u`` empty when no concentration is < 1). ``out`` rows:
    z, dz/da, dz/db, log g1, log g2.
    """
    n = conc.shape[0] // 2
    for i in range(n):
        lg1 = math.log(g[i])
        lg2 = math.log(g[n + i])
        if u.shape[0]:
            if conc[i] < 1.0:
                lg1 += math.log1p(-u[i]) / conc[i]
            if conc[n + i] < 1.0:
                lg2 += math.log1p(-u[n + i]) / conc[n + i]
        t = lg1 - lg2  # z = sigmoid(t)
        if t >= 0.0:
            z = 1.0 / (1.0 + math.exp(-t))
        else:
            e = math.exp(t)
            z = e / (1.0 + e)
        out[0, i] = z
        out[3, i] = lg1
        out[4, i] = lg2
        if need_grad:
            zz = z * (1.0 - z)
            out[1, i] = zz * _dlog_one(conc[i], lg1)
            out[2, i] = -zz * _dlog_one(conc[n + i], lg2)


_NUMBA: dict[str, Any] = {}


def numba_kernels() -> dict[str, Any] | None:
    """The compiled loops, or ``None`` without numba.

    numba is imported here, on the first use of the numba implementation (``impl="auto"`` or
    ``"numba"`` with CPU tensors), not when this module is imported; the result, ``None``
    included, is kept for the process. The loops are compiled lazily on their first call and
    cached on disk (``cache=True``).
    """
    if "kernels" not in _NUMBA:
        try:  # numba ships with Tianshou; without it the torch code path is used everywhere
            import numba
            from numba.extending import register_jitable
        except ImportError:  # pragma: no cover
            _NUMBA["kernels"] = None
        else:
            register_jitable(_dlog_one)  # callable from the loops' compiled code (same object)
            jit = numba.njit(cache=True, nogil=True)
            _NUMBA["kernels"] = {"dlog": jit(_dlog_loop), "beta": jit(_beta_loop)}
    return _NUMBA["kernels"]
