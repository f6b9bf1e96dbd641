"""Gaussian policy distributions: unbounded Normal and tanh-squashed TanhNormal.

* Normal: the raw sample is what the critic sees; the action sent to the environment is
  clipped to the action bounds (paper's "SAC-Normal", Tianshou 0.5 behaviour).
* TanhNormal: y = tanh(x), x ~ N(mu, sigma), with Tianshou's log-prob correction
  log pi(y) = log N(x) - sum log(1 - y^2 + eps) (Haarnoja et al. 2018, Eq. 21; paper's
  "SAC-TanhNormal").
"""

from __future__ import annotations

import numpy as np
import torch
from torch.distributions import Distribution, Normal, constraints

TANH_EPS = float(np.finfo(np.float32).eps)
"""Tianshou's epsilon inside log(1 - tanh(x)^2 + eps)."""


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
        x = self.base.rsample(sample_shape)
        y = torch.tanh(x)
        self._cache = (y, x)
        return y

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        if self._cache is not None and value is self._cache[0]:
            x = self._cache[1]
        else:
            x = torch.atanh(value.clamp(-1.0 + TANH_EPS, 1.0 - TANH_EPS))
        return self.base.log_prob(x) - torch.log(1.0 - value.pow(2) + TANH_EPS)

    @property
    def mode(self) -> torch.Tensor:
        """tanh of the Gaussian mean (the mean has no closed form): Tianshou's eval action."""
        return torch.tanh(self.base.loc)


__all__ = ["Normal", "TanhNormal", "TANH_EPS"]
