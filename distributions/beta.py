"""Beta policy distributions with implicit reparameterization gradients.

Both classes are the Beta(alpha, beta) density on (0, 1) (paper, Sec. 3) and differ only in
how ``rsample`` obtains dz/dalpha and dz/dbeta:

* :class:`BetaOMT` -- PyTorch's ``Beta.rsample``, whose backward is the optimal-mass-transport
  implicit gradient of Jankowiak & Obermeyer (2018) (paper's "SAC-Beta-OMT").
* :class:`BetaAD` -- z = g1 / (g1 + g2) with g_i ~ Gamma(conc_i, 1), whose gradient is the
  implicit reparameterization gradient of Figurnov et al. (2018), obtained by forward-mode
  differentiation of the regularised incomplete gamma function (paper's "SAC-Beta-AD").
  The default backend asks TensorFlow Probability for the sample and both derivatives through
  a NumPy bridge; ``backend="torch"`` computes the same estimator natively (no TensorFlow).

Samples are clamped to ``[1e-7, 1 - 1e-7]`` (paper, Table 3: "Beta sample interval"); a clamped
sample carries zero gradient.

Non-finite derivatives raise :class:`NonFiniteGradientError`. The one known source is the TFP
backend with concentrations < 1, which only ``--ablation non_concave`` can produce: TFP
differentiates its log-space gamma draw as ``RandomGammaGrad(c, g) / g`` with the float32
g = exp(log g), which TF flushes to 0 below 1.18e-38, giving 0/0 = NaN (the draw itself is fine
in log space). A z inside the clamp interval needs both gammas of the element that small, so
both concentrations must be small: per sample, P = 0.03 at alpha = beta = 0.01, 2e-4 at 0.05,
1e-7 at 0.1, 2e-14 at 0.2 (never with the +1 shift of the default head). The error message then
names this cause and the workaround ``--ad-backend torch``, whose float64 log-space derivative
stays finite there. Concentrations that are NaN, infinite or not positive (for TFP: below
1.18e-38, which TF treats as 0) raise :class:`InvalidConcentrationError` before any sampling,
in the TFP bridge and the torch backend's CPU kernel (TFP's sampler never returns for inf).

The error types and the constants shared with the samplers (``AD_BACKENDS``, ``FLOAT32_TINY``,
``first_invalid_concentration``) live in :mod:`distributions.errors` and are re-exported here.
The samplers :mod:`distributions.tfp_bridge` (TensorFlow) and :mod:`distributions.gamma_ad`
(numba) are imported on the first Beta-AD sample of their backend; they do not import this
module.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch.distributions import Beta, constraints

from distributions.errors import (
    AD_BACKENDS,
    FLOAT32_TINY,
    InvalidConcentrationError,
    NonFiniteGradientError,
    first_invalid_concentration,
)

SAMPLE_EPS = 1e-7
"""Beta samples are clipped to [SAMPLE_EPS, 1 - SAMPLE_EPS] (paper, Table 3)."""

__all__ = [  # the error types and shared constants live in distributions.errors
    "AD_BACKENDS",
    "FLOAT32_TINY",
    "SAMPLE_EPS",
    "BetaAD",
    "BetaOMT",
    "InvalidConcentrationError",
    "NonFiniteGradientError",
    "clamp_sample",
    "explain_non_finite",
    "first_invalid_concentration",
    "zero_clamped_and_check",
]


def clamp_sample(z: torch.Tensor) -> torch.Tensor:
    """Clamp a Beta sample to the paper's interval (Table 3); clamped entries get zero gradient."""
    return z.clamp(SAMPLE_EPS, 1.0 - SAMPLE_EPS)


class BetaOMT(Beta):
    """Beta distribution whose ``rsample`` uses PyTorch's OMT implicit gradient, clamped."""

    arg_constraints = {
        "concentration1": constraints.positive,
        "concentration0": constraints.positive,
    }
    support = constraints.unit_interval
    has_rsample = True

    def rsample(self, sample_shape: torch.Size | tuple[int, ...] = torch.Size()) -> torch.Tensor:
        """Draw ``sample_shape + batch_shape`` samples; gradient: OMT (Jankowiak & Obermeyer)."""
        return clamp_sample(super().rsample(sample_shape))


def _mask_numpy(
    z: torch.Tensor, da: torch.Tensor, db: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, bool]:
    """CPU: zero the clamped entries in place through NumPy views (microseconds, not torch ops)."""
    zn, dan, dbn = z.numpy(), da.numpy(), db.numpy()
    inside = (zn >= SAMPLE_EPS) & (zn <= 1.0 - SAMPLE_EPS)
    if not inside.all():
        dan[~inside] = 0.0
        dbn[~inside] = 0.0
    return da, db, bool(np.isfinite(dan).all() and np.isfinite(dbn).all())


def _mask_torch(
    z: torch.Tensor, da: torch.Tensor, db: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, bool]:
    """Any device: the same with torch ops (new tensors)."""
    inside = (z >= SAMPLE_EPS) & (z <= 1.0 - SAMPLE_EPS)
    da = torch.where(inside, da, torch.zeros_like(da))
    db = torch.where(inside, db, torch.zeros_like(db))
    return da, db, bool(torch.isfinite(da).all() & torch.isfinite(db).all())


def zero_clamped_and_check(
    a: torch.Tensor, b: torch.Tensor, z: torch.Tensor, da: torch.Tensor, db: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Zero dz/da, dz/db where z is outside [eps, 1 - eps] (clamped, Table 3); raise on NaN/inf.

    On the CPU ``da`` and ``db`` are modified in place (the samplers return fresh tensors).
    """
    mask = _mask_numpy if z.device.type == "cpu" else _mask_torch
    da, db, finite = mask(z, da, db)
    if not finite:
        bad_a = ~torch.isfinite(da.flatten())
        bad = bad_a | ~torch.isfinite(db.flatten())
        i = int(bad.nonzero()[0])
        wrt = "alpha" if bool(bad_a[i]) else "beta"
        ai, bi, zi = (float(t.flatten()[i]) for t in (a, b, z))
        raise NonFiniteGradientError(
            f"non-finite Beta-AD derivative dz/d{wrt} at alpha={ai:.6g}, beta={bi:.6g}, z={zi:.6g}",
            alpha=ai,
            beta=bi,
            z=zi,
            wrt=wrt,
        )
    return da, db


def explain_non_finite(exc: NonFiniteGradientError, backend: str) -> NonFiniteGradientError:
    """The error to raise for ``exc`` from ``backend``: with the cause and the workaround.

    For the TFP backend and a concentration < 1 (the known case; see the module docstring) the
    message names TFP's float32 underflow and ``--ad-backend torch``; otherwise ``exc``.
    """
    if backend != "tfp" or type(exc) is not NonFiniteGradientError or not exc.wrt:
        return exc
    conc = exc.alpha if exc.wrt == "alpha" else exc.beta
    where = f"at alpha={exc.alpha:.6g}, beta={exc.beta:.6g}, z={exc.z:.6g}"
    if not conc < 1.0:
        return NonFiniteGradientError(
            f"TFP's gamma sampler returned a non-finite derivative dz/d{exc.wrt} {where}; "
            "rerun with --ad-backend torch (the same estimator in float64)",
            alpha=exc.alpha,
            beta=exc.beta,
            z=exc.z,
            wrt=exc.wrt,
        )
    return NonFiniteGradientError(
        f"TFP's gamma sampler returned a NaN derivative dz/d{exc.wrt} for concentration "
        f"{conc:.3g} ({where}): TFP's gradient RandomGammaGrad(c, g) / g is 0/0 once the "
        f"float32 gamma draw g underflows below {FLOAT32_TINY:.3g} (per draw: P = 0.42 at "
        "concentration 0.01, 2e-4 at 0.1; reachable with --ablation non_concave); rerun with "
        "--ad-backend torch (the same estimator in float64 log space, finite there)",
        alpha=exc.alpha,
        beta=exc.beta,
        z=exc.z,
        wrt=exc.wrt,
    )


class _BridgeSample(torch.autograd.Function):
    """z ~ Beta(a, b) with externally computed per-element derivatives dz/da, dz/db.

    ``sampler(a, b, need_grad)`` returns fresh tensors ``(z, dz_da, dz_db)`` with the shape of
    ``a`` (derivatives ``None`` when ``need_grad`` is false). Backward multiplies the incoming
    gradient by the saved derivatives (the implicit reparameterization chain rule, Eq. (9)).
    """

    @staticmethod
    def forward(ctx: Any, a: torch.Tensor, b: torch.Tensor, sampler: Any) -> torch.Tensor:  # type: ignore[override]
        need_grad = ctx.needs_input_grad[0] or ctx.needs_input_grad[1]
        z, da, db = sampler(a.detach(), b.detach(), need_grad)
        if need_grad:
            da, db = zero_clamped_and_check(a, b, z, da, db)
            ctx.save_for_backward(da, db)
        return z

    @staticmethod
    def backward(ctx: Any, grad_z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, None]:  # type: ignore[override]
        da, db = ctx.saved_tensors
        return grad_z * da, grad_z * db, None


def _sampler_for(backend: str) -> Any:
    """Return the (a, b, need_grad) -> (z, da, db) sampler of an AD backend."""
    if backend == "tfp":
        from distributions import tfp_bridge

        return tfp_bridge.sample_beta_with_grads
    if backend == "torch":
        from distributions import gamma_ad

        return gamma_ad.sample_beta_with_grads
    raise ValueError(f"unknown AD backend {backend!r}; choose from {AD_BACKENDS}")


class BetaAD(Beta):
    """Beta distribution whose ``rsample`` uses the AD implicit gradient (Figurnov et al.).

    :param concentration1: alpha (> 0).
    :param concentration0: beta (> 0).
    :param backend: ``"tfp"`` (TensorFlow Probability's gamma sampler and ``random_gamma_grad``,
        the paper's reference implementation) or ``"torch"`` (the same estimator without
        TensorFlow: Eigen's ``gamma_sample_der_alpha`` ported to float64, numba-compiled on the
        CPU, vectorised torch code elsewhere; see ``distributions/gamma_ad.py``).
    """

    arg_constraints = {
        "concentration1": constraints.positive,
        "concentration0": constraints.positive,
    }
    support = constraints.unit_interval
    has_rsample = True

    def __init__(
        self,
        concentration1: torch.Tensor,
        concentration0: torch.Tensor,
        backend: str = "tfp",
        validate_args: bool | None = None,
    ) -> None:
        if backend not in AD_BACKENDS:
            raise ValueError(f"unknown AD backend {backend!r}; choose from {AD_BACKENDS}")
        self.backend = backend
        super().__init__(concentration1, concentration0, validate_args=validate_args)

    def expand(self, batch_shape: torch.Size, _instance: BetaAD | None = None) -> BetaAD:
        new = self._get_checked_instance(BetaAD, _instance)
        new.backend = self.backend
        return super().expand(batch_shape, _instance=new)  # type: ignore[return-value]

    def rsample(self, sample_shape: torch.Size | tuple[int, ...] = torch.Size()) -> torch.Tensor:
        """Draw ``sample_shape + batch_shape`` samples with AD implicit gradients, clamped."""
        shape = self._extended_shape(torch.Size(sample_shape))
        return self.rsample_with(_sampler_for(self.backend), shape)

    def rsample_with(self, sampler: Any, shape: torch.Size) -> torch.Tensor:
        """:meth:`rsample` of ``shape`` (``sample_shape + batch_shape``) with another sampler
        of this backend's contract: ``sampler(a, b, need_grad) -> (z, dz_da, dz_db)`` on the
        expanded concentrations (e.g. one that draws member k of a group from its own stream,
        :func:`distributions.streams.rsample_streams`)."""
        a = self.concentration1.expand(shape)
        b = self.concentration0.expand(shape)
        if not torch.is_grad_enabled():  # e.g. the target and env-step samples: no derivatives
            z, _, _ = sampler(a.detach(), b.detach(), False)
            return clamp_sample(z)
        try:
            z = _BridgeSample.apply(a, b, sampler)
        except NonFiniteGradientError as exc:
            raise explain_non_finite(exc, self.backend) from None
        return clamp_sample(z)

    def sample(self, sample_shape: torch.Size | tuple[int, ...] = torch.Size()) -> torch.Tensor:
        with torch.no_grad():
            return self.rsample(sample_shape)
