"""The random streams a group of runs draws its policy noise from.

``noise="per_member"`` (:data:`DEFAULT_NOISE`): member k samples from its own
``torch.Generator``, started by :func:`stream_after_build` in the state torch's global generator
has right after member k is built, so the member draws the stream its group of one draws. Its
draws go through :func:`drawing_from`, which swaps the generator's state into the global
generator for them (every sampler, TFP's seeds included, draws from the global one).
``noise="shared"``: one draw from torch's global generator for all members.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import torch

from harness.config import DEFAULT_NOISE, NOISE_MODES, Noise

__all__ = [
    "DEFAULT_NOISE",
    "NOISE_MODES",
    "Noise",
    "check_noise",
    "default_generator",
    "drawing_from",
    "stream_after_build",
]


def check_noise(noise: str, generators: Sequence[torch.Generator] | None, members: int) -> None:
    """``ValueError`` unless ``noise`` is a mode and ``per_member`` has one generator each."""
    if noise not in NOISE_MODES:
        raise ValueError(f"unknown noise mode {noise!r}")
    if noise == "per_member" and (generators is None or len(generators) != members):
        raise ValueError("noise='per_member' needs one torch.Generator per member")


def default_generator(device: torch.device) -> torch.Generator:
    """Torch's global generator of ``device`` (what the distributions draw from)."""
    if device.type == "cuda":
        index = device.index if device.index is not None else torch.cuda.current_device()
        return torch.cuda.default_generators[index]
    return torch.default_generator


def stream_after_build(device: torch.device) -> torch.Generator:
    """A generator in the state torch's global generator of ``device`` has now: right after
    a member is built, the stream its group of one draws its policy noise from."""
    generator = torch.Generator(device=device)
    generator.set_state(default_generator(device).get_state())
    return generator


@contextmanager
def drawing_from(generator: torch.Generator | None, device: torch.device) -> Iterator[None]:
    """Let the global generator of ``device`` draw from ``generator``'s stream, then advance
    ``generator`` by what was drawn and put the global stream back (``None``: draw from the
    global stream itself)."""
    if generator is None:
        yield
        return
    default = default_generator(device)
    saved = default.get_state()
    default.set_state(generator.get_state())
    try:
        yield
    finally:
        generator.set_state(default.get_state())
        default.set_state(saved)
