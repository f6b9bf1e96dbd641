"""Bridge to TensorFlow Probability's Beta sampler and its implicit reparameterization gradients.

TFP draws Beta(a, b) as sigmoid(log g1 - log g2) with log-space gammas g_i ~ Gamma(., 1); the
gradient of each gamma draw w.r.t. its concentration is TensorFlow's ``RandomGammaGrad``
(forward-mode differentiation of the regularised incomplete gamma function: Figurnov, Mohamed
& Mnih 2018, "Implicit Reparameterization Gradients"). Every sample depends only on its own
(a_i, b_i), so the reverse-mode gradient of ``sum(z)`` w.r.t. ``a`` and ``b`` is exactly the
per-element derivative dz_i/da_i, dz_i/db_i. This is the paper's reference implementation of
SAC-Beta-AD (TensorFlow + TFP, paper Sec. 4.3).

Speed (the whole sample + gradient is one TF graph call):

* the graph is ``tfd.Beta(a, b).sample(seed)`` under a ``GradientTape`` inside one
  ``tf.function`` over a stacked ``[2, n]`` float32 input; its result is one stacked
  ``[3, n]`` tensor (z, dz/da, dz/db), so there is one conversion each way;
* it is called through the concrete function's flat-call entry point, skipping
  ``tf.function``'s per-call argument binding (a public-API fallback is kept);
* TensorFlow is imported lazily, on the first Beta-AD sample, GPUs are hidden from it and its
  thread pools are bounded by ``torch.get_num_threads()`` before its first op.

No XLA: under ``jit_compile`` TFP switches to its XLA-friendly sampler with XLA's RNG (other
samples, slower here).

Randomness is stateless: each call draws a fresh int32 seed pair from torch's global
generator, so ``torch.manual_seed`` alone makes the TF samples reproducible. The sample-only
and sample-with-gradient graphs give the same z for the same seed.

Gamma runtime (TF 2.18 / TFP 0.25). TFP's ``random_gamma`` has two exact samplers: its
default, pure-TF batched Marsaglia-Tsang rejection sampler (runtime id 1; used on GPU/TPU/XLA)
and TF's C++ ``stateless_gamma`` kernel (id 2), which Grappler's implementation selector swaps
in on CPU. The selector fails under an *eager* ``GradientTape`` ("function_optimizer failed"),
so the plain eager-tape use of TFP (:func:`naive_sample_beta_with_grads`) always runs the
default sampler, while a ``tf.function`` would run the CPU kernel -- different draws for the
same seed. We switch the selector off (``implementation_selector: False``, a process-wide
Grappler option), so the bridge runs the default sampler too: it returns *exactly* the samples
and gradients of the naive eager tape for the same seed, at the same speed (the CPU kernel is
not faster here). Both paths use ``RandomGammaGrad`` for the gradient. The diagnostics
:func:`sample_beta_with_gammas` expose the gamma draws and runtime ids.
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

    # One gamma sampler everywhere (see the module docstring): TFP's default runtime.
    tf.config.optimizer.set_experimental_options({"implementation_selector": False})
    try:
        tf.config.set_visible_devices([], "GPU")
        threads = max(1, torch.get_num_threads())
        tf.config.threading.set_intra_op_parallelism_threads(threads)
        tf.config.threading.set_inter_op_parallelism_threads(threads)
    except RuntimeError:  # already initialised by the caller: keep its settings
        pass
    _STATE["tf"] = tf
    return tf


def _tfp_modules() -> tuple[Any, Any, Any]:
    """Return (tfd, TFP's gamma module, TFP's samplers) -- the pieces Beta._sample_n uses."""
    import tensorflow_probability as tfp
    from tensorflow_probability.python.distributions import gamma as gamma_lib
    from tensorflow_probability.python.internal import samplers

    return tfp.distributions, gamma_lib, samplers


def _flat_caller(fn: Any) -> Any:
    """Fastest way to call a traced ``tf.function`` on flat eager tensors."""
    concrete = fn.get_concrete_function()
    captured = list(concrete.captured_inputs)
    atomic = getattr(concrete, "_inference_function", None)
    if atomic is None or not hasattr(atomic, "call_flat"):  # other TF versions
        return lambda *args: [concrete(*args)]
    return lambda *args: atomic.call_flat(*args, *captured)


def _compiled() -> dict[str, Any]:
    """Trace (once) the TF functions; return flat callers and the diagnostic function."""
    if "fns" in _STATE:
        return _STATE["fns"]
    tf = _configure_tf()
    tfd, gamma_lib, samplers = _tfp_modules()
    spec = [tf.TensorSpec([2, None], tf.float32), tf.TensorSpec([2], tf.int32)]

    @tf.function(input_signature=spec, autograph=False)
    def sample(ab: Any, seed: Any) -> Any:
        return tfd.Beta(ab[0], ab[1]).sample(seed=seed)

    @tf.function(input_signature=spec, autograph=False)
    def sample_and_grads(ab: Any, seed: Any) -> Any:
        a, b = ab[0], ab[1]
        with tf.GradientTape() as tape:
            tape.watch([a, b])
            z = tfd.Beta(a, b).sample(seed=seed)
        da, db = tape.gradient(z, [a, b])
        return tf.stack([z, da, db])

    def with_gammas(ab: Any, seed: Any) -> dict[str, Any]:
        # Beta._sample_n of TFP 0.25, step by step, with the gamma draws and runtime ids.
        a, b = ab[0], ab[1]
        with tf.GradientTape() as tape:
            tape.watch([a, b])
            seed1, seed2 = samplers.split_seed(seed, salt="beta")
            lg1, rt1 = gamma_lib.random_gamma_with_runtime(
                shape=[1], concentration=a, seed=seed1, log_space=True
            )
            lg2, rt2 = gamma_lib.random_gamma_with_runtime(
                shape=[1], concentration=b, seed=seed2, log_space=True
            )
            z = tf.math.sigmoid(lg1 - lg2)[0]
        da, db = tape.gradient(z, [a, b])
        return {
            "z": z,
            "dz_da": da,
            "dz_db": db,
            "log_g1": lg1[0],
            "log_g2": lg2[0],
            "runtime1": rt1,
            "runtime2": rt2,
        }

    _STATE["fns"] = {
        "sample": _flat_caller(sample),
        "sample_and_grads": _flat_caller(sample_and_grads),
        "with_gammas": tf.function(with_gammas, input_signature=spec, autograph=False),
        "with_gammas_eager": with_gammas,
    }
    return _STATE["fns"]


def draw_seed() -> np.ndarray:
    """Draw a stateless TF seed pair from torch's global generator (reproducible per run)."""
    return torch.randint(0, 2**31 - 1, (2,), dtype=torch.int64).numpy().astype(np.int32)


def _stacked(a: torch.Tensor, b: torch.Tensor) -> np.ndarray:
    """``[2, n]`` float32 CPU array of the flattened concentrations."""
    ab = torch.stack((a.detach().reshape(-1), b.detach().reshape(-1)))
    return ab.to("cpu", torch.float32).numpy()


def sample_beta_with_grads(
    a: torch.Tensor, b: torch.Tensor, need_grad: bool, seed: np.ndarray | None = None
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """Sample z ~ Beta(a, b) with TFP; return z and, if ``need_grad``, dz/da and dz/db.

    :param a: concentration1, any shape (float32 on any device; TF runs on the CPU).
    :param b: concentration0, same shape as ``a``.
    :param need_grad: whether to compute the implicit gradients.
    :param seed: optional explicit int32 seed pair (default: drawn from torch).
    :returns: tensors with the shape, dtype and device of ``a`` (computed in float32 by TF).
    """
    fns = _compiled()
    tf = _STATE["tf"]
    if seed is None:
        seed = draw_seed()
    shape, device = a.shape, a.device
    args = (tf.constant(_stacked(a, b)), tf.constant(seed, tf.int32))
    if not need_grad:
        (z,) = fns["sample"](*args)
        return torch.from_numpy(z.numpy()).reshape(shape).to(device, a.dtype), None, None
    (out,) = fns["sample_and_grads"](*args)
    z, da, db = torch.from_numpy(out.numpy()).to(device, a.dtype).unbind(0)
    return z.reshape(shape), da.reshape(shape), db.reshape(shape)


def sample_beta_with_gammas(
    a: torch.Tensor | np.ndarray,
    b: torch.Tensor | np.ndarray,
    seed: np.ndarray,
    compiled: bool = True,
) -> dict[str, np.ndarray]:
    """Diagnostics: TFP's Beta sample and gradients *with* the gamma draws behind them.

    Replays ``tfd.Beta._sample_n`` step by step (same seed splitting and ``random_gamma``
    calls), so ``z`` equals ``tfd.Beta(a, b).sample(seed=seed)`` of the same mode.

    :param a: concentration1 (flattened).
    :param b: concentration0, same size.
    :param seed: int32 seed pair.
    :param compiled: inside ``tf.function`` (the bridge's mode) or under an eager tape (the
        naive reference's mode).
    :returns: numpy arrays ``z, dz_da, dz_db, log_g1, log_g2`` and the runtime ids
        ``runtime1, runtime2`` of the two gamma draws (1: TFP's default rejection sampler,
        2: TF's CPU ``stateless_gamma`` kernel).
    """
    fns = _compiled()
    tf = _STATE["tf"]
    ab = np.stack([np.asarray(a, np.float32).reshape(-1), np.asarray(b, np.float32).reshape(-1)])
    if compiled:
        out = fns["with_gammas"](tf.constant(ab), tf.constant(seed, tf.int32))
    else:
        out = fns["with_gammas_eager"](tf.constant(ab), tf.constant(seed, tf.int32))
    return {k: np.asarray(v.numpy()) for k, v in out.items()}


def naive_sample_beta_with_grads(
    a: np.ndarray, b: np.ndarray, seed: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference path: fresh ``tf.Variable``s and an eager ``GradientTape`` per call.

    Used by the tests and the benchmark as the plain, uncompiled use of TFP.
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
