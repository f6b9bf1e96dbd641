"""Error types and constants shared by the Beta-AD modules (``beta``, ``gamma_ad``, ``tfp_bridge``).

Holds what the Beta distributions and both of their AD samplers need, so that the samplers
import this module instead of :mod:`distributions.beta` (which imports them lazily) and the
package's import graph has no cycle:

* :class:`NonFiniteGradientError` -- an implicit-reparameterization derivative is NaN or inf;
* :class:`InvalidConcentrationError` -- a concentration admits no draw (NaN, inf or <= 0);
* :func:`first_invalid_concentration` -- names the first such concentration in messages;
* :data:`FLOAT32_TINY` -- float32's smallest normal number, TF's effective zero;
* :data:`AD_BACKENDS` -- the ``BetaAD(backend=...)`` / ``--ad-backend`` choices.

Imports only ``math`` and NumPy (no torch, TensorFlow or numba). The names are re-exported by
:mod:`distributions.beta` (and the errors by :mod:`distributions`), where callers import them.
"""

from __future__ import annotations

import math

import numpy as np

AD_BACKENDS = ("tfp", "torch")
"""Backends of ``BetaAD``: TensorFlow Probability's sampler or the native torch/numba one."""

FLOAT32_TINY = float(np.finfo(np.float32).tiny)
"""Smallest normal float32 (1.18e-38): TF flushes smaller gamma draws and concentrations to 0."""


class NonFiniteGradientError(FloatingPointError):
    """Raised when an implicit-reparameterization derivative is NaN or infinite.

    ``alpha``, ``beta`` and ``z`` are the values at the first offending element and ``wrt``
    names the offending derivative (``"alpha"`` or ``"beta"``; ``""`` when not known).
    """

    def __init__(
        self,
        message: str,
        *,
        alpha: float = math.nan,
        beta: float = math.nan,
        z: float = math.nan,
        wrt: str = "",
    ) -> None:
        super().__init__(message)
        self.alpha, self.beta, self.z, self.wrt = alpha, beta, z, wrt


class InvalidConcentrationError(NonFiniteGradientError):
    """A Beta-AD concentration is not a positive finite number: no draw or derivative exists.

    Raised by the samplers before any work (TFP's gamma sampler never returns for an infinite
    or NaN concentration). Unclipped heads (``--ablation no_clip``) can overflow exp(x) to
    inf, and with ``non_concave`` underflow it to 0.
    """


def first_invalid_concentration(conc: np.ndarray, lowest: float) -> str:
    """Name the first NaN, infinite or < ``lowest`` entry of ``conc`` (all alphas, then betas)."""
    flat = conc.reshape(-1)
    i = int(np.flatnonzero(~((flat >= lowest) & (flat < np.inf)))[0])
    n = flat.shape[0] // 2
    return f"{'alpha' if i < n else 'beta'}={float(flat[i]):.6g} (element {i % n})"


__all__ = [
    "AD_BACKENDS",
    "FLOAT32_TINY",
    "InvalidConcentrationError",
    "NonFiniteGradientError",
    "first_invalid_concentration",
]
