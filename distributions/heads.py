"""Parameter transforms of the actor heads (paper, Sec. 4.2 and the ablation of Sec. 4.4).

The policy network outputs two raw vectors per observation. For the Beta families they are the
log shifted concentrations: concentration = exp(clip(x, -20, 2)) + 1 (Table 3: "Log shifted
concentration interval"). Ablation options, combinable:

* ``no_clip``     -- no clipping of x (SAC-Beta-OMT-no_clip),
* ``non_concave`` -- no +1 shift, so concentrations may be < 1 (SAC-Beta-OMT-non_concave),
* ``softplus``    -- softplus(x) instead of exp(x) (SAC-Beta-OMT-softplus, after Chou et al.).

For the Gaussian families they are the mean and the log standard deviation, the latter clipped
to [-20, 2] (Table 3: "Log standard deviation interval").
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
import torch.nn.functional as F

LOG_CLIP = (-20.0, 2.0)
"""Clip interval of log shifted concentrations and log standard deviations (Table 3)."""

BETA_ABLATIONS = ("no_clip", "non_concave", "softplus")


def beta_concentration(raw: torch.Tensor, ablation: Iterable[str] = ()) -> torch.Tensor:
    """Map a raw head output to a Beta concentration: exp(clip(raw, -20, 2)) + 1 by default."""
    opts = set(ablation)
    unknown = opts - set(BETA_ABLATIONS)
    if unknown:
        raise ValueError(
            f"unknown Beta ablation(s) {sorted(unknown)}; choose from {BETA_ABLATIONS}"
        )
    x = raw if "no_clip" in opts else raw.clamp(*LOG_CLIP)
    conc = F.softplus(x) if "softplus" in opts else torch.exp(x)
    return conc if "non_concave" in opts else conc + 1.0


def gaussian_scale(raw_log_std: torch.Tensor) -> torch.Tensor:
    """Standard deviation exp(clip(log_std, -20, 2)) (Table 3)."""
    return raw_log_std.clamp(*LOG_CLIP).exp()
