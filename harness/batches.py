"""A group's mini-batches: member k's transitions of its own buffer, stacked along a leading
member axis, with the dtypes Tianshou's ``SAC.update`` reads them in."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tianshou.data import Batch, ReplayBuffer

from harness import tianshou_compat as compat


@dataclass
class GroupBatch:
    """Per-member mini-batches: obs ``[K, B, obs]``, act ``[K, B, A]``, rew ``[K, B]`` (float64,
    as the buffer stores it), terminated ``[K, B]`` (bool), obs_next ``[K, B, obs]``."""

    obs: torch.Tensor
    act: torch.Tensor
    rew: torch.Tensor
    terminated: torch.Tensor
    obs_next: torch.Tensor


def _obs_next(buffer: ReplayBuffer, indices: np.ndarray) -> Any:
    """s' of the transitions ``indices`` (stored, or the next transition's obs)."""
    if compat.saves_obs_next(buffer):
        return buffer.get(indices, "obs_next", Batch())
    return buffer.get(buffer.next(indices), "obs", Batch())


def gather_batch(
    buffers: Sequence[ReplayBuffer], indices: Sequence[np.ndarray], device: torch.device
) -> GroupBatch:
    """Member k's mini-batch ``indices[k]`` of ``buffers[k]`` as a :class:`GroupBatch`
    (the arrays Tianshou's ``SAC.update`` reads, with its dtypes)."""

    def stack(key: str, dtype: torch.dtype) -> torch.Tensor:
        arrays = [buf.get(idx, key) for buf, idx in zip(buffers, indices)]
        return torch.as_tensor(np.stack(arrays), device=device, dtype=dtype)

    obs_next = np.stack([_obs_next(buf, idx) for buf, idx in zip(buffers, indices)])
    rew = np.stack([buf.rew[idx] for buf, idx in zip(buffers, indices)])
    term = np.stack([buf.terminated[idx] for buf, idx in zip(buffers, indices)])
    return GroupBatch(
        obs=stack("obs", torch.float32),
        act=stack("act", torch.float32),
        rew=torch.as_tensor(rew, device=device, dtype=torch.float64),
        terminated=torch.as_tensor(term, device=device, dtype=torch.bool),
        obs_next=torch.as_tensor(obs_next, device=device, dtype=torch.float32),
    )
