"""What this machine gives a run: the memory its buffers and networks need (refused beforehand,
not killed later by Linux), the ``--device`` and the ``--threads``."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

from harness.exits import UsageError


def require(cond: bool, message: str) -> None:
    """:class:`UsageError` ``message`` unless ``cond``."""
    if not cond:
        raise UsageError(message)


def available_memory() -> int | None:
    """Bytes of memory a new process can use: Linux's ``MemAvailable`` (free plus reclaimable,
    what the other processes leave), else the physical memory; ``None`` if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(
    buffer_size: int, hidden_sizes: Sequence[int], obs_dim: int, act_dim: int, members: int = 1
) -> None:
    """Refuse replay buffers or networks (``members`` of each) larger than the memory available
    (:func:`available_memory`): Linux would kill the process once the buffers fill.

    Tianshou allocates the buffer whole (obs, obs_next, act as float64 plus reward, flags and
    index arrays: ~8 bytes a value). The networks: actor and two critics with Adam's two
    moments and two target critics, float32.
    """
    memory = available_memory()
    if memory is None:
        return
    buffer = members * buffer_size * 8 * (2 * obs_dim + act_dim + 6)
    runs = f" x {members} runs" if members > 1 else ""
    require(
        buffer <= memory,
        f"--buffer-size {buffer_size}{runs} needs about {buffer / 2**30:.3g} GiB, more than "
        f"the {memory / 2**30:.3g} GiB of memory available",
    )
    widths = [obs_dim + act_dim, *hidden_sizes, max(1, 2 * act_dim)]
    weights = sum((a + 1) * b for a, b in zip(widths, widths[1:], strict=False))
    networks = members * 4 * weights * (3 * 3 + 2)
    require(
        networks <= memory,
        f"--hidden-sizes {' '.join(map(str, hidden_sizes))} needs about "
        f"{networks / 2**30:.3g} GiB of weights, more than the {memory / 2**30:.3g} GiB of "
        "memory available",
    )


def check_device(device: str) -> None:
    if device in ("auto", "cpu"):
        return
    import torch

    try:
        dev = torch.device(device)
    except RuntimeError:
        raise UsageError(f"invalid --device {device!r}") from None
    require(
        dev.type != "cuda" or torch.cuda.is_available(),
        f"--device {device} requested but CUDA is not available",
    )


def resolve_device(device: str) -> Any:
    """The ``torch.device`` of ``--device``: ``auto`` picks CUDA when available, else CPU."""
    import torch

    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def resolve_threads(threads: int) -> int:
    """``--threads``: 0 means every core this process may use."""
    return threads or len(os.sched_getaffinity(0))
