"""Bridge to TensorFlow Probability's Beta sampler and its implicit reparameterization gradients.

TFP draws Beta(a, b) as sigmoid(log g1 - log g2) with log-space gammas g_i ~ Gamma(., 1); the
gradient of each gamma draw w.r.t. its concentration is TensorFlow's ``RandomGammaGrad``
(forward-mode differentiation of the regularised incomplete gamma function: Figurnov, Mohamed
& Mnih 2018, "Implicit Reparameterization Gradients"). Every sample depends only on its own
(a_i, b_i), so the reverse-mode gradient of ``sum(z)`` w.r.t. ``a`` and ``b`` is exactly the
per-element derivative dz_i/da_i, dz_i/db_i. This is the paper's reference implementation of
SAC-Beta-AD (TensorFlow + TFP, paper Sec. 4.3).

Speed. One call is one run of a TF1 graph by a ``tf.compat.v1.Session`` (the cheapest way
into TF's runtime: an identity graph costs 0.08 ms here, a ``tf.function`` call 0.3 ms):

* the executor is TF's single-threaded one and runs in the caller's thread
  (``inter_op_parallelism_threads=-1``): no hand-off to a thread pool and back;
* feeds and fetches are NumPy arrays (a stacked ``[2, n]`` float32 input, a stacked
  ``[3, n]`` output z, dz/da, dz/db): no eager tensors, one conversion each way;
* each sample size has its own graph with TFP's nested ``tf.function`` layers flattened
  (:func:`_inlined_beta_graph`), checked bit for bit against TFP's own graph before use;
* the sample-only graph (``torch.no_grad``: target and environment-step samples) skips the
  derivatives;
* TensorFlow is imported lazily, on the first Beta-AD sample; GPUs are hidden from it and its
  intra-op pool is bounded by ``torch.get_num_threads()``.

What remains is TF's own work -- the rejection sampler and ``RandomGammaGrad`` (0.19 ms per
2048 draws, traced) -- and the cost of entering TF's runtime with cold caches: after the torch
work of an SAC update even the identity graph takes ~0.3 ms (L2 evictions; the same happens to
a tiny NumPy call, 2 -> 30 us). No XLA: under ``jit_compile`` TFP switches to XLA's RNG (other
samples) and it was slower here.

Randomness is stateless: each call draws a fresh int32 seed pair from torch's global
generator, so ``torch.manual_seed`` alone makes the TF samples reproducible. The sample-only
and sample-with-gradient graphs give the same z for the same seed.

Groups of runs. :func:`sample_beta_members` samples K members (leading axis) in *one* session
run, member k with its own seed pair (:func:`member_seeds` draws them from per-member
generators): a graph with the per-member graph built K times side by side
(:meth:`_SessionBridge.member_callers`), whose member k is checked on first use to give
exactly what a separate call with member k's seed gives.

Gamma runtime (TF 2.18 / TFP 0.25). TFP's ``random_gamma`` has two exact samplers: its
default, pure-TF batched Marsaglia-Tsang rejection sampler (runtime id 1; used on GPU/TPU/XLA)
and TF's C++ ``stateless_gamma`` kernel (id 2), which Grappler's implementation selector swaps
in on CPU. The selector fails under an *eager* ``GradientTape`` ("function_optimizer failed"),
so the plain eager-tape use of TFP (:func:`naive_sample_beta_with_grads`) always runs the
default sampler, while a ``tf.function`` would run the CPU kernel -- different draws for the
same seed. We switch the selector off (in the bridge session's Grappler options, and
process-wide for the compiled diagnostics), so the bridge runs the default sampler too: it
returns *exactly* the samples and gradients of the naive eager tape for the same seed (the CPU
kernel would save 0.05 ms on a 1x3 draw and nothing at 256x8). Both paths use
``RandomGammaGrad`` for the gradient. The diagnostics
:func:`sample_beta_with_gammas` expose the gamma draws and runtime ids.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from distributions.errors import (
    FLOAT32_TINY,
    InvalidConcentrationError,
    first_invalid_concentration,
)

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


def _tfp_beta_graph(tf: Any, ab: Any, seed: Any) -> tuple[Any, Any]:
    """``z = tfd.Beta(a, b).sample(seed)`` and ``tf.gradients``: TFP's public API, as built."""
    tfd, _, _ = _tfp_modules()
    a, b = ab[0], ab[1]
    z = tfd.Beta(a, b).sample(seed=seed)
    return z, tf.stack([z, *tf.gradients(z, [a, b])])


def _inlined_beta_graph(tf: Any, ab: Any, seed: Any) -> tuple[Any, Any]:
    """The same graph with TFP's function-call layers flattened (TFP 0.25, eager semantics).

    ``tfd.Beta.sample`` reaches the rejection sampler through two nested ``tf.function``
    calls per gamma (``_random_gamma_no_gradient`` and the implementation-selecting stub),
    which the executor runs as separate function invocations. This builds, op for op, what
    they contain: ``Beta._sample_n`` (seed split with salt "beta", log-space gammas of shape
    [1, n], ``sigmoid(log g1 - log g2)``), ``random_gamma_with_runtime`` and
    ``_random_gamma_no_gradient`` (their ``sanitize_seed`` calls), the default runtime
    ``_random_gamma_rejection``, and the gradient of ``_random_gamma_bwd`` with
    ``_compute_partials(log_space=True)``: ``sum_0(dlg * RandomGammaGrad(a, e^lg) / e^lg)``.
    :class:`_SessionBridge` checks it against :func:`_tfp_beta_graph` bit for bit before use.
    """
    _, gamma_lib, samplers = _tfp_modules()
    n = ab.shape[1]

    def log_gamma(conc: Any, gamma_seed: Any) -> Any:
        gamma_seed = samplers.sanitize_seed(samplers.sanitize_seed(gamma_seed, salt="random_gamma"))

        @tf.custom_gradient
        def draw(c: Any) -> Any:
            lg = gamma_lib._random_gamma_rejection([1, n], c, None, None, gamma_seed, True)

            def grad(dlg: Any) -> Any:
                g = tf.math.exp(lg)
                return tf.reduce_sum(dlg * (tf.raw_ops.RandomGammaGrad(alpha=c, sample=g) / g), [0])

            return lg, grad

        return draw(conc)

    a, b = ab[0], ab[1]
    seed1, seed2 = samplers.split_seed(seed, salt="beta")
    z = tf.reshape(tf.math.sigmoid(log_gamma(a, seed1) - log_gamma(b, seed2)), [n])
    return z, tf.stack([z, *tf.gradients(z, [a, b])])


MAX_STATIC_SIZES = 32
"""Distinct sample sizes that get their own graph (beyond: TFP's graph with a dynamic shape)."""


class _SessionBridge:
    """TFP's Beta sample (and its gradients) as TF1 graphs run by one ``tf.compat.v1.Session``.

    * TF's single-threaded executor runs every op in the caller's thread
      (``inter_op_parallelism_threads=-1``): no hand-off to a TF thread pool and back, which
      was most of the cost of a small call (1x3 sample: 0.44 ms with a ``tf.function``,
      0.15 ms here).
    * Feeds and fetches are NumPy arrays: no eager tensors are built.
    * Each flattened size ``n`` gets its own graph ("compiled once per shape") built by
      :func:`_inlined_beta_graph`, provided that on the first use it reproduced TFP's own graph
      (:func:`_tfp_beta_graph`) bit for bit on two seeds; otherwise, and beyond
      :data:`MAX_STATIC_SIZES` sizes, TFP's own graph (with a dynamic size) is used.
    * Groups: K members of ``n`` draws get one graph per (K, n) with that graph built K times
      (:meth:`member_callers`), checked on first use against K runs of the member's graph.
    * Grappler's implementation selector is off, as for the eager paths (module docstring).
    """

    def __init__(self, tf: Any, max_static_sizes: int = MAX_STATIC_SIZES) -> None:
        from tensorflow.core.protobuf import rewriter_config_pb2

        self._tf = tf
        self.max_static_sizes = max_static_sizes
        self.graph = tf.Graph()
        config = tf.compat.v1.ConfigProto(
            intra_op_parallelism_threads=max(1, torch.get_num_threads()),
            inter_op_parallelism_threads=-1,
            device_count={"GPU": 0},
        )
        config.graph_options.rewrite_options.implementation_selector = (
            rewriter_config_pb2.RewriterConfig.OFF
        )
        config.experimental.executor_type = "SINGLE_THREADED_EXECUTOR"
        self.session = tf.compat.v1.Session(graph=self.graph, config=config)
        self._callers: dict[int | None, tuple[Any, Any]] = {}
        self._members: dict[tuple[int, int | None], tuple[Any, Any]] = {}
        self.inlined = self._inlined_matches_tfp()

    def _build(self, n: int | None, builder: Any, members: int | None = None) -> tuple[Any, Any]:
        """Callers of ``builder``'s graph for ``n`` draws (``None``: any).

        ``members``: the graph of ``builder`` built once per member on slices of stacked feeds
        ``ab [members, 2, n]``, ``seeds [members, 2]``, its outputs stacked to ``z [members, n]``
        and ``[z; da; db]`` ``[3, members, n]``: one run for all members.
        """
        tf = self._tf
        scope = f"beta_{builder.__name__}_{n or 'any'}" + (f"_x{members}" if members else "")
        with self.graph.as_default(), tf.name_scope(scope):
            if members is None:
                ab = tf.compat.v1.placeholder(tf.float32, [2, n], name="ab")
                seed = tf.compat.v1.placeholder(tf.int32, [2], name="seed")
                z, stacked = builder(tf, ab, seed)
            else:
                ab = tf.compat.v1.placeholder(tf.float32, [members, 2, n], name="ab")
                seed = tf.compat.v1.placeholder(tf.int32, [members, 2], name="seeds")
                outs = [builder(tf, ab[i], seed[i]) for i in range(members)]
                z = tf.stack([out[0] for out in outs])
                stacked = tf.stack([out[1] for out in outs], axis=1)
        make = self.session.make_callable
        return make(z, [ab, seed]), make(stacked, [ab, seed])

    def _inlined_matches_tfp(self, n: int = 64) -> bool:
        """Whether :func:`_inlined_beta_graph` reproduces TFP's graph here (else: warn)."""
        conc = (1 + np.exp(np.random.default_rng(0).uniform(-20, 2, (2, n)))).astype(np.float32)
        theirs = self._build(n, _tfp_beta_graph)
        try:  # TFP internals of another version may not even build
            ours = self._build(n, _inlined_beta_graph)
            same = all(
                np.array_equal(mine(conc, seed), ref(conc, seed))
                for seed in (np.array([1, 2], np.int32), np.array([2**31 - 2, 77], np.int32))
                for mine, ref in zip(ours, theirs, strict=True)
            )
        except Exception:  # noqa: BLE001 -- any failure means: use TFP's own graph
            same = False
        if not same:
            warnings.warn(
                "TFP bridge: the flattened Beta graph does not reproduce tfd.Beta.sample in "
                "this TFP version; using TFP's own graph (slower).",
                stacklevel=2,
            )
        elif len(self._callers) < self.max_static_sizes:
            self._callers[n] = ours
        return same

    def callers(self, n: int) -> tuple[Any, Any]:
        """``(sample, sample_and_grads)`` for ``n`` draws: ``(ab, seed) -> z | [z; da; db]``."""
        if n in self._callers:
            return self._callers[n]
        if not self.inlined or len(self._callers) >= self.max_static_sizes:
            if None not in self._callers:
                self._callers[None] = self._build(None, _tfp_beta_graph)
            return self._callers[None]
        self._callers[n] = self._build(n, _inlined_beta_graph)
        return self._callers[n]

    def member_callers(self, members: int, n: int) -> tuple[Any, Any]:
        """``(sample, sample_and_grads)`` for K = ``members`` members of ``n`` draws each:
        ``(ab [K, 2, n], seeds [K, 2]) -> z [K, n] | [z; da; db] [3, K, n]``.

        One run of a members' graph, built from the graph :meth:`callers` uses for ``n``
        (flattened with a static size, or TFP's own with a dynamic one). On its first use it
        must give, for every member, exactly what that graph gives with the member's seed (two
        draws of random concentrations and seeds); where it does not (with a warning), and
        beyond :data:`MAX_STATIC_SIZES` members' graphs, one run of :meth:`callers` per member.
        """
        single = self.callers(n)
        static = n in self._callers
        key = (members, n if static else None)
        if key in self._members:
            return self._members[key]
        if len(self._members) >= self.max_static_sizes:
            return _run_per_member(single)
        builder = _inlined_beta_graph if static else _tfp_beta_graph
        built = self._build(key[1], builder, members)
        if not self._members_match(built, single, members, n):
            warnings.warn(
                f"TFP bridge: the graph of {members} members x {n} draws does not reproduce "
                "the members' separate calls; sampling them one call each (slower).",
                stacklevel=2,
            )
            built = _run_per_member(single)
        self._members[key] = built
        return built

    @staticmethod
    def _members_match(
        built: tuple[Any, Any], single: tuple[Any, Any], members: int, n: int
    ) -> bool:
        """Whether every member of ``built`` equals ``single`` with that member's seed."""
        rng = np.random.default_rng(members * 1_000_003 + n)
        for _ in range(2):
            conc = (1 + np.exp(rng.uniform(-20, 2, (members, 2, n)))).astype(np.float32)
            seeds = rng.integers(0, 2**31 - 1, (members, 2)).astype(np.int32)
            for mine, theirs in zip(built, _run_per_member(single), strict=True):
                if not np.array_equal(mine(conc, seeds), theirs(conc, seeds)):
                    return False
        return True


def _run_per_member(single: tuple[Any, Any]) -> tuple[Any, Any]:
    """Members' callers (see :meth:`_SessionBridge.member_callers`) that make one run of the
    single-member callers ``single`` per member and stack the outputs."""
    sample, sample_and_grads = single

    def sample_members(ab: np.ndarray, seeds: np.ndarray) -> np.ndarray:
        return np.stack([sample(x, s) for x, s in zip(ab, seeds, strict=True)])

    def sample_and_grads_members(ab: np.ndarray, seeds: np.ndarray) -> np.ndarray:
        return np.stack([sample_and_grads(x, s) for x, s in zip(ab, seeds, strict=True)], 1)

    return sample_members, sample_and_grads_members


def _compiled() -> dict[str, Any]:
    """Build (once) the session callers and the diagnostic functions."""
    if "fns" in _STATE:
        return _STATE["fns"]
    tf = _configure_tf()
    _, gamma_lib, samplers = _tfp_modules()
    spec = [tf.TensorSpec([2, None], tf.float32), tf.TensorSpec([2], tf.int32)]
    bridge = _SessionBridge(tf)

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
        "bridge": bridge,
        "with_gammas": tf.function(with_gammas, input_signature=spec, autograph=False),
        "with_gammas_eager": with_gammas,
    }
    return _STATE["fns"]


def draw_seed(generator: torch.Generator | None = None) -> np.ndarray:
    """Draw a stateless TF seed pair from torch's global CPU generator (reproducible per run),
    or from the CPU ``generator``: the draw the global one would make in its state."""
    seed = torch.randint(0, 2**31 - 1, (2,), dtype=torch.int64, generator=generator)
    return seed.numpy().astype(np.int32)


def member_seeds(generators: Sequence[torch.Generator]) -> np.ndarray:
    """``[K, 2]`` int32 seed pairs, member k's drawn as :func:`draw_seed` draws it while
    ``generators[k]``'s state is swapped into the global generator of its device.

    For a CPU generator that is ``draw_seed(generators[k])`` (the same draw and the same
    advance of ``generators[k]``). :func:`draw_seed` always draws from the *CPU* global
    generator, so a swapped-in generator of another device (CUDA) is not drawn from: those
    members' seeds come from torch's global CPU generator, in member order, as they would.
    """
    return np.stack([draw_seed(g if g.device.type == "cpu" else None) for g in generators])


def _stacked(a: torch.Tensor, b: torch.Tensor) -> np.ndarray:
    """``[2, n]`` float32 CPU array of the flattened concentrations."""
    ab = torch.stack((a.detach().reshape(-1), b.detach().reshape(-1)))
    return ab.to("cpu", torch.float32).numpy()


def _check_concentrations(ab: np.ndarray) -> None:
    """:class:`InvalidConcentrationError` unless every concentration of ``ab`` ``[2, n]`` or,
    for members, ``[K, 2, n]`` is finite and at least float32's smallest normal number; the
    message names the first offending one (and its member)."""
    if ab.min() >= FLOAT32_TINY and ab.max() < np.inf:  # NaN fails both
        return
    if ab.ndim == 2:
        where = first_invalid_concentration(ab, FLOAT32_TINY)
    else:
        valid = ((ab >= FLOAT32_TINY) & (ab < np.inf)).reshape(ab.shape[0], -1).all(1)
        k = int(np.flatnonzero(~valid)[0])
        where = f"{first_invalid_concentration(ab[k], FLOAT32_TINY)} of member {k}"
    raise InvalidConcentrationError(
        f"TFP's gamma sampler cannot draw Beta-AD samples at {where}: it never returns for an "
        f"inf or NaN concentration and gives NaN for one below {FLOAT32_TINY:.3g} (float32's "
        "smallest normal number); unclipped heads (--ablation no_clip) overflow exp(x) to "
        "inf, and with non_concave underflow it to 0"
    )


def sample_beta_with_grads(
    a: torch.Tensor, b: torch.Tensor, need_grad: bool, seed: np.ndarray | None = None
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """Sample z ~ Beta(a, b) with TFP; return z and, if ``need_grad``, dz/da and dz/db.

    :param a: concentration1, any shape (float32 on any device; TF runs on the CPU).
    :param b: concentration0, same shape as ``a``.
    :param need_grad: whether to compute the implicit gradients.
    :param seed: optional explicit int32 seed pair (default: drawn from torch).
    :returns: tensors with the shape, dtype and device of ``a`` (computed in float32 by TF).
    :raises InvalidConcentrationError: a concentration is NaN, infinite or below float32's
        smallest normal number (TF's sampler would not return, or return NaN).
    """
    fns = _compiled()
    if seed is None:
        seed = draw_seed()
    shape, device = a.shape, a.device
    ab = _stacked(a, b)
    _check_concentrations(ab)
    sample, sample_and_grads = fns["bridge"].callers(ab.shape[1])
    if not need_grad:
        z = sample(ab, np.asarray(seed, np.int32))
        return torch.from_numpy(z).reshape(shape).to(device, a.dtype), None, None
    out = sample_and_grads(ab, np.asarray(seed, np.int32))
    z, da, db = torch.from_numpy(out).to(device, a.dtype).unbind(0)
    return z.reshape(shape), da.reshape(shape), db.reshape(shape)


def sample_beta_members(
    a: torch.Tensor, b: torch.Tensor, need_grad: bool, seeds: np.ndarray
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """:func:`sample_beta_with_grads` of K members (the leading axis) in one session run.

    Member k's z, dz/da, dz/db are exactly those of
    ``sample_beta_with_grads(a[k], b[k], need_grad, seed=seeds[k])`` (checked by the bridge
    on the first use of each (K, size); where it fails, it makes those K runs instead).

    :param a: concentration1, shape ``[K, ...]`` (float32 on any device; TF runs on the CPU).
    :param b: concentration0, same shape as ``a``.
    :param need_grad: whether to compute the implicit gradients.
    :param seeds: ``[K, 2]`` int32 seed pairs, one per member (e.g. :func:`member_seeds`).
    :returns: tensors with the shape, dtype and device of ``a``.
    :raises InvalidConcentrationError: as :func:`sample_beta_with_grads`, for the whole batch
        (the message names the first offending concentration and its member), before TF runs.
    """
    fns = _compiled()
    shape, device, k = a.shape, a.device, a.shape[0]
    seeds = np.asarray(seeds, np.int32).reshape(k, 2)
    ab = torch.stack((a.detach().reshape(k, -1), b.detach().reshape(k, -1)), 1)
    ab = ab.to("cpu", torch.float32).numpy()
    _check_concentrations(ab)
    sample, sample_and_grads = fns["bridge"].member_callers(k, ab.shape[2])
    if not need_grad:
        z = sample(ab, seeds)
        return torch.from_numpy(z).reshape(shape).to(device, a.dtype), None, None
    out = sample_and_grads(ab, seeds)
    z, da, db = torch.from_numpy(out).to(device, a.dtype).unbind(0)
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
    :param compiled: inside a ``tf.function`` (a graph, like the bridge's session) or under an
        eager tape (the naive reference's mode).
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
