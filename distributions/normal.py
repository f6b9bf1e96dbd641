"""Gaussian policy distributions: unbounded Normal and tanh-squashed TanhNormal.

* Normal: the raw sample is what the critic sees; the action sent to the environment is
  clipped to the action bounds (paper's "SAC-Normal", Tianshou 0.5 behaviour).
* TanhNormal: y = tanh(x), x ~ N(mu, sigma), with Tianshou's log-prob correction
  log pi(y) = log N(x) - sum log(1 - y^2 + eps) (Haarnoja et al. 2018, Eq. 21; paper's
  "SAC-TanhNormal").

Point estimates of TanhNormal. Its mean has no closed form. ``median`` = tanh(mu) (tanh is
monotone, so it maps the Gaussian's median to y's median); this is the deterministic
evaluation action of Tianshou's SAC and so of the paper ("the distribution mean", Sec. 4.2,
is the Gaussian's mean pushed through tanh). ``mode`` is the true argmax of y's density,
which differs from tanh(mu): at mu = 1, sigma = 0.5 the median is 0.762, the mode 0.895.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.distributions import Distribution, Normal, constraints

TANH_EPS = float(np.finfo(np.float32).eps)
"""Tianshou's epsilon inside log(1 - tanh(x)^2 + eps)."""

MODE_MAX_ITER = 200
"""Newton steps at most for :attr:`TanhNormal.mode` (a few suffice away from scale ~ 0.71)."""


class TanhNormal(Distribution):
    """tanh(N(loc, scale)), element-wise; log-density with Tianshou's eps correction.

    ``rsample`` caches the pre-tanh sample of its last call so that ``log_prob`` of that very
    tensor uses the exact ``x`` instead of ``atanh(y)`` (which is ill-conditioned near +-1).
    """

    arg_constraints = {"loc": constraints.real, "scale": constraints.positive}
    support = constraints.interval(-1.0, 1.0)
    has_rsample = True

    def __init__(
        self, loc: torch.Tensor, scale: torch.Tensor, validate_args: bool | None = None
    ) -> None:
        self.base = Normal(loc, scale, validate_args=validate_args)
        self._cache: tuple[torch.Tensor, torch.Tensor] | None = None
        super().__init__(self.base.batch_shape, validate_args=validate_args)

    @property
    def loc(self) -> torch.Tensor:
        return self.base.loc

    @property
    def scale(self) -> torch.Tensor:
        return self.base.scale

    def expand(self, batch_shape: torch.Size, _instance: TanhNormal | None = None) -> TanhNormal:
        new = self._get_checked_instance(TanhNormal, _instance)
        new.base = self.base.expand(batch_shape)
        new._cache = None
        super(TanhNormal, new).__init__(torch.Size(batch_shape), validate_args=False)
        new._validate_args = self._validate_args
        return new

    def rsample(self, sample_shape: torch.Size | tuple[int, ...] = torch.Size()) -> torch.Tensor:
        return self.squash(self.base.rsample(sample_shape))

    def squash(self, x: torch.Tensor) -> torch.Tensor:
        """y = tanh(x) of a sample ``x`` of :attr:`base`, remembered for :meth:`log_prob`."""
        y = torch.tanh(x)
        self._cache = (y, x)
        return y

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        """Tianshou's log pi(y) = log N(atanh y) - log(1 - y^2 + eps), element-wise.

        With ``validate_args`` a value outside the support [-1, 1] raises ``ValueError`` (as
        for torch's distributions) instead of giving NaN.
        """
        if self._validate_args:
            self._validate_sample(value)
        if self._cache is not None and value is self._cache[0]:
            x = self._cache[1]
        else:
            x = torch.atanh(value.clamp(-1.0 + TANH_EPS, 1.0 - TANH_EPS))
        return self.base.log_prob(x) - torch.log(1.0 - value.pow(2) + TANH_EPS)

    @property
    def median(self) -> torch.Tensor:
        """tanh(loc), the median of y (tanh is monotone): Tianshou's deterministic eval action.

        Not the mean (no closed form) and not the mode (see :attr:`mode`).
        """
        return torch.tanh(self.base.loc)

    @property
    def mode(self) -> torch.Tensor:
        """The argmax of the density of y = tanh(x), x ~ N(loc, scale), element-wise.

        With u = atanh(y), log p(y) = -(u - loc)^2 / (2 scale^2) + 2 log cosh(u) + const
        (the Gaussian density over the Jacobian 1 - y^2 = 1 / cosh(u)^2), so the stationary
        points solve h(u) = loc + 2 scale^2 tanh(u) - u = 0. The density vanishes at y = +-1
        for every scale (the Gaussian tail beats 1 / (1 - y^2)), so the mode is interior. For
        scale <= 1/sqrt(2) h is decreasing and its root is unique; for larger scales the
        density can be bimodal, and the global maximum is the root on the side of loc (for
        u > 0 and loc > 0, f(u) - f(-u) = 2 u loc / scale^2 > 0), which is unique there since
        h is concave for u > 0. At loc = 0 with scale > 1/sqrt(2) the two modes tie (y = 0 is
        then a minimum); the positive one is returned.

        Computed in float64 by Newton's method on h from u = |loc| + 2 scale^2, which
        decreases monotonically to that root (h concave, h' < 0 right of it); no gradient.
        """
        with torch.no_grad():
            loc = self.base.loc.to(torch.float64)
            c = 2.0 * self.base.scale.to(torch.float64).pow(2)
            m = loc.abs()
            u = m + c
            for _ in range(MODE_MAX_ITER):
                h = m + c * torch.tanh(u) - u
                dh = c / torch.cosh(u).pow(2) - 1.0
                step = torch.where(dh < 0.0, h / dh, torch.zeros_like(h))
                new = torch.maximum(torch.minimum(u - step, u), m)
                done = bool((u - new <= 1e-15 * (1.0 + new)).all())
                u = new
                if done:
                    break
            y = torch.tanh(torch.where(loc < 0.0, -u, u))
        return y.to(self.base.loc.dtype)


__all__ = ["Normal", "TanhNormal", "TANH_EPS"]
