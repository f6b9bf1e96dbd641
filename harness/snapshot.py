"""Snapshots: a command's checkpoint without its replay buffer, compressed, small enough to
commit.

A run on a machine that may vanish (preemptible instances, a campaign that outlives its VM)
keeps its ``checkpoint.pt`` and buffer chunks as ignored files, and loses them with the
machine. A snapshot is what a resume needs except the buffer: the networks, the Polyak targets,
Adam's state, alpha, every RNG state, the counters and each run's bookkeeping. It is one
xz-compressed file in the first run's directory (``seed_0/snapshot.pt.xz``), replaced by each
newer one. ``--resume`` on a run whose ``checkpoint.pt`` is gone continues from it and refills
each buffer with the restored policy (``--start-steps`` draws, as a resume without a buffer
does); ``result.json`` lists each such resume (``snapshot_resumes``).

Two precisions (``--snapshot-precision``):

``fp32``
    every tensor as the checkpoint holds it: the resume differs from an uninterrupted run only
    by its refilled buffer (an Ant group of 5: 15.4 MB).
``bf16``
    the networks in bfloat16, each Polyak target as a bfloat16 difference from its critic
    (targets trail their critics closely, so the difference keeps more of their bits), Adam's
    second moment in bfloat16 and its first moment dropped (it restarts from zero, so Adam's
    first steps after the resume are shorter than they would have been, never longer): an Ant
    group of 5 is about 4.3 MB. The relative rounding of each weight is at most 2^-9, far below
    the change the refilled buffer makes.
"""

from __future__ import annotations

import io
import lzma
import os
from typing import Any

import torch

from harness import checkpoint as ckpt
from harness.io import atomic_write

SNAPSHOT = ckpt.SNAPSHOT
PRECISIONS = ("fp32", "bf16")
FORMAT_VERSION = 1
_TARGET = "_target."


def from_checkpoint(state: dict[str, Any], precision: str) -> dict[str, Any]:
    """The snapshot of the checkpoint ``state`` (as :func:`harness.checkpoint.load` returns
    it, or as the driver builds it) at ``precision``; ``state`` is left unchanged."""
    if precision not in PRECISIONS:
        raise ValueError(f"unknown snapshot precision {precision!r}")
    snap = {key: value for key, value in state.items() if key not in ("members", "model")}
    snap["members"] = [{**member, "chunks": None} for member in state["members"]]
    model = state["model"]
    snap["model"] = model if precision == "fp32" else _packed(model)
    snap["format_version"] = ckpt.FORMAT_VERSION
    snap["snapshot"] = {
        "precision": precision,
        "env_step": state["counters"]["env_step"],
        "format_version": FORMAT_VERSION,
    }
    return snap


def to_checkpoint(snap: dict[str, Any]) -> dict[str, Any]:
    """The checkpoint a resume reads from the snapshot ``snap``: float32 tensors again, no
    buffer chunks (so the resume refills every buffer)."""
    info = snap.get("snapshot")
    if not isinstance(info, dict) or info.get("format_version") != FORMAT_VERSION:
        raise ckpt.CheckpointError("not a snapshot of a known format")
    state = {key: value for key, value in snap.items() if key != "model"}
    model = snap["model"]
    state["model"] = model if info["precision"] == "fp32" else _unpacked(model)
    return state


def _packed(model: dict[str, Any]) -> dict[str, Any]:
    group = model["group"]
    packed = {}
    for key, value in group.items():
        if _TARGET in key:
            packed[key] = (value - group[key.replace(_TARGET, ".")]).bfloat16()
        elif value.is_floating_point():
            packed[key] = value.bfloat16()
        else:
            packed[key] = value
    optim = {name: None if o is None else _packed_adam(o) for name, o in model["optim"].items()}
    return {**model, "group": packed, "optim": optim}


def _packed_adam(state: dict[str, Any]) -> dict[str, Any]:
    per = {
        i: {k: v.bfloat16() if k == "exp_avg_sq" else v for k, v in s.items() if k != "exp_avg"}
        for i, s in state["state"].items()
    }
    return {**state, "state": per}


def _unpacked(model: dict[str, Any]) -> dict[str, Any]:
    group = {
        key: value.float() if value.is_floating_point() else value
        for key, value in model["group"].items()
    }
    for key in group:
        if _TARGET in key:
            group[key] = group[key.replace(_TARGET, ".")] + group[key]
    optim = {}
    for name, o in model["optim"].items():
        if o is None:
            optim[name] = None
            continue
        per = {}
        for i, s in o["state"].items():
            second = s["exp_avg_sq"].float()
            per[i] = {**s, "exp_avg": torch.zeros_like(second), "exp_avg_sq": second}
        optim[name] = {**o, "state": per}
    return {**model, "group": group, "optim": optim}


def save(path: str, snap: dict[str, Any]) -> int:
    """Write ``snap`` to ``path`` atomically, xz-compressed; its size in bytes."""
    buf = io.BytesIO()
    torch.save(snap, buf)
    data = lzma.compress(buf.getvalue(), preset=6)
    atomic_write(path, lambda fh: fh.write(data))
    return len(data)


def load(path: str) -> dict[str, Any]:
    """The checkpoint a resume reads from the snapshot at ``path``
    (:class:`harness.checkpoint.CheckpointError` if missing, unreadable or of another
    format)."""
    if not os.path.exists(path):
        raise ckpt.CheckpointError(f"no snapshot to resume at {path}")
    try:
        with open(path, "rb") as fh:
            raw = lzma.decompress(fh.read())
        snap = torch.load(io.BytesIO(raw), weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any decoding failure means unreadable
        raise ckpt.CheckpointError(f"unreadable snapshot {path}: {type(exc).__name__}") from None
    if not isinstance(snap, dict) or snap.get("format_version") != ckpt.FORMAT_VERSION:
        raise ckpt.CheckpointError(f"snapshot {path} has an unknown format")
    try:
        return to_checkpoint(snap)
    except ckpt.CheckpointError as exc:
        raise ckpt.CheckpointError(f"snapshot {path}: {exc}") from None


def make(checkpoint_path: str, out: str, precision: str) -> int:
    """The snapshot of the checkpoint file ``checkpoint_path`` written to ``out``; its size.
    (The campaign runner's way to take one at a session's end.)"""
    return save(out, from_checkpoint(ckpt.load(checkpoint_path), precision))


def main(argv: list[str] | None = None) -> int:
    """``python -m harness.snapshot CHECKPOINT OUT [--precision bf16]``."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m harness.snapshot", description=make.__doc__)
    p.add_argument("checkpoint")
    p.add_argument("out")
    p.add_argument("--precision", choices=PRECISIONS, default="bf16")
    ns = p.parse_args(argv)
    try:
        size = make(ns.checkpoint, ns.out, ns.precision)
    except ckpt.CheckpointError as exc:
        print(f"python -m harness.snapshot: error: {exc}", flush=True)
        return 2
    print(f"snapshot {ns.out}: {size / 1e6:.2f} MB ({ns.precision})", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
