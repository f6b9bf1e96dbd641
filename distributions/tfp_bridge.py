"""NumPy bridge to TensorFlow Probability's Beta sampler and its implicit gradients.

TFP draws Beta(a, b) as sigmoid(log g1 - log g2) with log-space gammas g_i ~ Gamma(., 1); the
gradient of each gamma draw w.r.t. its concentration is TensorFlow's ``RandomGammaGrad``
(forward-mode differentiation of the regularised incomplete gamma function, Figurnov et al.
2018). Because every sample depends only on its own (a_i, b_i), the reverse-mode gradient of
``sum(z)`` w.r.t. ``a`` and ``b`` is exactly the per-element derivative dz_i/da_i, dz_i/db_i.

TensorFlow is imported lazily, on the first Beta-AD sample, so other variants never pay for it.
Before its first op, GPUs are hidden from TensorFlow and its thread pools are bounded to the
run's torch thread count. Randomness is stateless: each call draws a fresh int32 seed pair from
torch's global generator, so ``torch.manual_seed`` alone makes the TF samples reproducible.
The graph is compiled once (``tf.function`` over flat 1-D float32 inputs of any length).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

_STATE: dict[str, Any] = {}


def _configure_tf() -> Any:
    """Import TensorFlow once: CPU only, thread pools bounded by ``torch.get_num_threads()``."""
    if "tf" in _STATE:
        return _STATE["tf"]
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    import tensorflow as tf

    try:
        tf.config.set_visible_devices([], "GPU")
        threads = max(1, torch.get_num_threads())
        tf.config.threading.set_intra_op_parallelism_threads(threads)
        tf.config.threading.set_inter_op_parallelism_threads(1)
    except RuntimeError:  # already initialised by the caller: keep its settings
        pass
    _STATE["tf"] = tf
    return tf


def _compiled() -> tuple[Any, Any]:
    """Return the compiled (sample-only, sample-and-gradients) TF functions."""
    if "fns" in _STATE:
        return _STATE["fns"]
    tf = _configure_tf()
    import tensorflow_probability as tfp

    tfd = tfp.distributions
    spec = [
        tf.TensorSpec([None], tf.float32),
        tf.TensorSpec([None], tf.float32),
        tf.TensorSpec([2], tf.int32),
    ]

    @tf.function(input_signature=spec, autograph=False)
    def sample(a: Any, b: Any, seed: Any) -> Any:
        return tfd.Beta(a, b).sample(seed=seed)

    @tf.function(input_signature=spec, autograph=False)
    def sample_and_grads(a: Any, b: Any, seed: Any) -> Any:
        with tf.GradientTape() as tape:
            tape.watch([a, b])
            z = tfd.Beta(a, b).sample(seed=seed)
        da, db = tape.gradient(z, [a, b])
        return z, da, db

    _STATE["fns"] = (sample, sample_and_grads)
    return _STATE["fns"]


def draw_seed() -> np.ndarray:
    """Draw a stateless TF seed pair from torch's global generator (reproducible per run)."""
    return torch.randint(0, 2**31 - 1, (2,), dtype=torch.int64).numpy().astype(np.int32)


def sample_beta_with_grads(
    a: torch.Tensor, b: torch.Tensor, need_grad: bool, seed: np.ndarray | None = None
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """Sample z ~ Beta(a, b) with TFP; return z and, if ``need_grad``, dz/da and dz/db.

    :param a: concentration1, any shape (float32 on any device; TF runs on the CPU).
    :param b: concentration0, same shape as ``a``.
    :param need_grad: whether to compute the implicit gradients.
    :param seed: optional explicit int32 seed pair (default: drawn from torch).
    """
    sample, sample_and_grads = _compiled()
    if seed is None:
        seed = draw_seed()
    shape, device = a.shape, a.device
    a_np = a.detach().to("cpu", torch.float32).contiguous().reshape(-1).numpy()
    b_np = b.detach().to("cpu", torch.float32).contiguous().reshape(-1).numpy()
    if not need_grad:
        z = sample(a_np, b_np, seed).numpy()
        return torch.from_numpy(z).reshape(shape).to(device), None, None
    z, da, db = (t.numpy() for t in sample_and_grads(a_np, b_np, seed))
    out = (torch.from_numpy(x).reshape(shape).to(device) for x in (z, da, db))
    return tuple(out)  # type: ignore[return-value]


def naive_sample_beta_with_grads(
    a: np.ndarray, b: np.ndarray, seed: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference path: fresh ``tf.Variable``s and an eager ``GradientTape`` per call.

    Used by the tests to prove the compiled bridge returns TFP's own samples and gradients.
    """
    tf = _configure_tf()
    import tensorflow_probability as tfp

    va = tf.Variable(np.asarray(a, np.float32).reshape(-1))
    vb = tf.Variable(np.asarray(b, np.float32).reshape(-1))
    with tf.GradientTape() as tape:
        z = tfp.distributions.Beta(va, vb).sample(seed=tf.constant(seed, tf.int32))
    da, db = tape.gradient(z, [va, vb])
    shape = np.shape(a)
    return z.numpy().reshape(shape), da.numpy().reshape(shape), db.numpy().reshape(shape)
