"""Policy distribution families of the SAC-Beta reproduction (paper, Sec. 3 and 4.2)."""

from distributions.beta import (
    SAMPLE_EPS,
    BetaAD,
    BetaOMT,
    InvalidConcentrationError,
    NonFiniteGradientError,
)
from distributions.heads import BETA_ABLATIONS, LOG_CLIP, beta_concentration, gaussian_scale
from distributions.normal import TanhNormal
from distributions.registry import FAMILIES, DistOptions, Family, get_family, register

__all__ = [
    "BETA_ABLATIONS",
    "FAMILIES",
    "LOG_CLIP",
    "SAMPLE_EPS",
    "BetaAD",
    "BetaOMT",
    "DistOptions",
    "Family",
    "InvalidConcentrationError",
    "NonFiniteGradientError",
    "TanhNormal",
    "beta_concentration",
    "gaussian_scale",
    "get_family",
    "register",
]
