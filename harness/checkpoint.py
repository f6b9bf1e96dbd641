"""Per-epoch checkpoints that survive SIGKILL.

Layout: one ``checkpoint.pt`` per command, in the directory of its first run (a ``--seed`` run
is a group of one), and each run's buffer in its own directory::

    seed_0/checkpoint.pt          networks, optimisers, alpha, RNG states, counters, every
                                  run's bookkeeping (one atomic file: a kill leaves all runs
                                  at the same step)
    seed_k/buffer/chunk_00042.pt  run k's transitions added since the previous checkpoint

The replay buffer (up to 10^6 transitions) is not rewritten each epoch: every checkpoint first
writes, atomically, the chunk of transitions added since the previous one, then the checkpoint
that records how many chunks are valid. A crash between the two leaves an unreferenced chunk
that the next resume deletes, so the previous checkpoint stays consistent.
"""

from __future__ import annotations

import glob
import io
import os
import shutil
import signal
from typing import Any

import numpy as np
import torch
from tianshou.data import ReplayBuffer

from harness import tianshou_compat as compat
from harness.io import CHECKPOINT, atomic_write

BUFFER_DIR = "buffer"
SNAPSHOT = "snapshot.pt.xz"
"""The buffer-free compressed checkpoint of :mod:`harness.snapshot`."""
FORMAT_VERSION = 2


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable or does not match the requested run."""


def torch_save_atomic(path: str, obj: Any, fault_hook: bool = False) -> None:
    """``torch.save`` to ``path`` atomically; ``fault_hook`` enables the crash-test hook."""

    def write(fh: Any) -> None:
        buf = io.BytesIO()
        torch.save(obj, buf)
        data = buf.getvalue()
        if fault_hook:
            _maybe_die_midway(fh, data)
        fh.write(data)

    atomic_write(path, write)


def _chunk_path(run_dir: str, k: int) -> str:
    return os.path.join(run_dir, BUFFER_DIR, f"chunk_{k:05d}.pt")


class BufferChunks:
    """Incremental, append-only persistence of a single (non-vector) ReplayBuffer."""

    def __init__(self, run_dir: str) -> None:
        self.run_dir = run_dir
        self.n_chunks = 0
        self.saved_total = 0  # transitions ever added when the last chunk was written

    def save_new(self, buffer: ReplayBuffer, total_added: int) -> None:
        """Write the transitions added since the last call as one chunk."""
        new = min(total_added - self.saved_total, buffer.maxsize)
        if new <= 0:
            return
        end = compat.insertion_index(buffer)
        idx = (np.arange(end - new, end) % buffer.maxsize).astype(int)
        os.makedirs(os.path.join(self.run_dir, BUFFER_DIR), exist_ok=True)
        torch_save_atomic(_chunk_path(self.run_dir, self.n_chunks), compat.stored(buffer)[idx])
        self.n_chunks += 1
        self.saved_total = total_added

    def state(self, buffer: ReplayBuffer) -> dict[str, int]:
        """What a checkpoint records: chunk count and the buffer position they rebuild."""
        return {
            "n_chunks": self.n_chunks,
            "saved_total": self.saved_total,
            "insertion_idx": compat.insertion_index(buffer),
            "size": len(buffer),
        }

    def restore(self, state: dict[str, int], buffer: ReplayBuffer) -> None:
        """Refill ``buffer`` from the chunks a checkpoint references; drop later ones."""
        self.n_chunks, self.saved_total = state["n_chunks"], state["saved_total"]
        for k in range(self.n_chunks):
            batch = torch.load(_chunk_path(self.run_dir, k), weights_only=False)
            chunk = ReplayBuffer(len(batch))
            chunk.set_batch(batch)
            compat.set_size(chunk, len(batch))
            buffer.update(chunk)
        self.discard_unreferenced()
        insertion = compat.insertion_index(buffer)
        if (insertion, len(buffer)) != (state["insertion_idx"], state["size"]):
            raise CheckpointError(
                f"buffer chunks in {self.run_dir} rebuild {len(buffer)} transitions at index "
                f"{insertion}; the checkpoint recorded {state['size']} at "
                f"{state['insertion_idx']}"
            )

    def discard_unreferenced(self) -> None:
        """Delete chunks written after the checkpoint in force (crash mid-checkpoint)."""
        pattern = os.path.join(self.run_dir, BUFFER_DIR, "chunk_*.pt")
        for path in glob.glob(pattern):
            if int(os.path.basename(path)[6:11]) >= self.n_chunks:
                os.unlink(path)


FAULT_ENV = "SACBETA_FAULT_KILL_IN_CHECKPOINT"
"""Fault injection for the crash tests: SIGKILL this process halfway through writing the
N-th checkpoint (after its buffer chunk, before the rename)."""

_saves = [0]


def _maybe_die_midway(fh: Any, data: bytes) -> None:
    target = os.environ.get(FAULT_ENV)
    _saves[0] += 1
    if target is not None and _saves[0] == int(target):
        fh.write(data[: len(data) // 2])
        fh.flush()
        os.kill(os.getpid(), signal.SIGKILL)


def remove_resume_state(run_dir: str) -> None:
    """Delete what only a resume reads (``checkpoint.pt``, the buffer chunks and the snapshot)
    of a finished run; weights, ``progress.csv``, ``result.json``, ``config.json`` and the
    events stay."""
    path = os.path.join(run_dir, CHECKPOINT)  # first: a kill in between leaves no dangling
    if os.path.exists(path):  # reference to deleted chunks
        os.unlink(path)
    buffer_dir = os.path.join(run_dir, BUFFER_DIR)
    if os.path.isdir(buffer_dir):
        shutil.rmtree(buffer_dir)
    snap = os.path.join(run_dir, SNAPSHOT)
    if os.path.exists(snap):
        os.unlink(snap)


def save(path: str, state: dict[str, Any]) -> None:
    """Atomically write the checkpoint ``state`` to ``path`` (crash-test hook on)."""
    torch_save_atomic(path, {**state, "format_version": FORMAT_VERSION}, fault_hook=True)


def load(path: str) -> dict[str, Any]:
    """Read a checkpoint; :class:`CheckpointError` if missing, unreadable or of another
    format."""
    if not os.path.exists(path):
        raise CheckpointError(f"no checkpoint to resume at {path}")
    try:
        state = torch.load(path, weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means unreadable
        raise CheckpointError(f"unreadable checkpoint {path}: {type(exc).__name__}") from None
    if not isinstance(state, dict) or state.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint {path} has an unknown format")
    return state
