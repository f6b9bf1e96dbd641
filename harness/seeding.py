"""One seed determines everything: Python, NumPy, torch (and so TF's stateless sampler seeds)."""

from __future__ import annotations

import random
import zlib
from typing import Any

import numpy as np
import torch


def seed_everything(seed: int) -> None:
    """Seed Python, NumPy and torch; TF seeds are drawn from torch per call (tfp_bridge)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def derive_seed(seed: int, stream: str) -> int:
    """An independent 32-bit seed for a named generator of run ``seed`` (NumPy SeedSequence).

    Generators a library keeps for itself (Tianshou's ``ReplayBuffer`` sampler) get one, so
    that runs of different seeds draw different streams and no two generators of one run share
    a stream.
    """
    key = zlib.crc32(stream.encode())
    return int(np.random.SeedSequence(seed, spawn_key=(key,)).generate_state(1)[0])


def rng_state() -> dict[str, Any]:
    """Every RNG state a run depends on (for checkpoints)."""
    state = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore the states returned by :func:`rng_state`."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
