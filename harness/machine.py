"""The machine a run runs on: facts for provenance and the bf16 probe.

:func:`machine_facts` gathers, cheaply (no matmul, a few milliseconds), what a run's provenance
needs to say where it ran: the CPU model, torch's CPU capability, the bf16-relevant CPU flags,
the cores and torch threads, the torch / MKL / oneDNN / NumPy versions and, on CUDA, the GPU.
:func:`describe_cpu` turns those facts into one short phrase ("AMD EPYC 7B13 (AVX2)") for error
messages and benchmark table headers.

``--precision bf16`` pays only where the hardware has native bfloat16 arithmetic. On a Xeon with
AMX or AVX512-BF16 the update is about 2x faster; on a CPU with AVX2 alone torch emulates bf16
and a 256^3 bf16 matmul runs some 60x slower than in float32, a trap. :func:`probe_bf16` reads the
CPU flags and times a 256x256x256 product in both dtypes (bounded: about 0.15 s where bf16 is
60x slower), and :func:`resolve_precision` turns a requested ``--precision`` (``fp32``,
``bf16``, ``auto``) into the one to run, raising :class:`PrecisionError` where ``bf16`` was asked
for and would not pay.

Faking the probe (tests, CI, a subprocess test of the CLI): set the environment variable
``SACBETA_FAKE_BF16`` (:data:`FAKE_BF16_ENV`) to

- ``native``: bf16 pays -- native support and a matmul ratio of :data:`FAKE_RATIOS` ``["native"]``
  (2.0);
- ``slow``: bf16 does not pay -- no native support and a ratio of 0.02 (AVX2 alone);
- unset or empty: the real probe.

Any other value raises ``ValueError``. A faked probe times nothing, keeps the real CPU's
description and says it was faked (:attr:`Bf16Probe.fake`, and in :meth:`Bf16Probe.message`).
``probe_bf16(fake=...)`` takes the same values and overrides the variable; in-process tests can
instead pass their own ``probe=`` callable to :func:`resolve_precision`. ``--precision fp32``
never probes, so the variable is not even read then.
"""

from __future__ import annotations

import functools
import os
import platform
import re
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

#: The environment variable that fakes :func:`probe_bf16` (see the module docstring).
FAKE_BF16_ENV = "SACBETA_FAKE_BF16"

#: The matmul ratio (fp32 time / bf16 time) a faked probe reports, per fake.
FAKE_RATIOS: dict[str, float] = {"native": 2.0, "slow": 0.02}

#: The CPU flags (``/proc/cpuinfo``) that matter to bf16, in the order facts list them.
BF16_FLAGS = ("avx512_bf16", "amx_bf16", "amx_tile", "avx512f", "avx2")

#: Flags that mean native bf16 arithmetic on a CPU, with their names in messages.
NATIVE_BF16_FLAGS = {"amx_bf16": "AMX-BF16", "avx512_bf16": "AVX512-BF16"}

#: The lowest CUDA compute capability with native bf16 (Ampere, sm_80).
CUDA_NATIVE_BF16 = (8, 0)

#: bf16 must run the probe's matmul at least this much faster than fp32 to pay. The matmul is
#: an upper bound on the update's gain: only the hidden layers' matmuls go bf16, the casts
#: around them cost extra, and the losses stay fp32, so a matmul barely ahead of fp32 (1.0-1.2x,
#: within the noise of a min-of-few timing on a busy machine) buys nothing. Where bf16 is
#: native the matmul ratio is about 2x or more, so 1.2 keeps those and drops the ties.
PAYS_MARGIN = 1.2

#: The probe's product: (N, N) @ (N, N), the size of the harness's hidden layers and batch.
PROBE_N = 256

#: Seconds each dtype's timing may take after its warm-up (it stops early at the repetition cap).
PROBE_BUDGET_S = 0.1

#: The most timed repetitions per dtype (fp32 reaches it in ~10 ms; a slow bf16 stops at the
#: budget after a few).
PROBE_MAX_REPS = 10

_PRECISIONS = ("fp32", "bf16", "auto")


class PrecisionError(ValueError):
    """``--precision bf16`` where it would not pay; ``str()`` is the probe's one-line message."""

    def __init__(self, probe: Bf16Probe) -> None:
        super().__init__(probe.message())
        self.probe = probe


# ---------------------------------------------------------------------------------------------
# Facts
# ---------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _cpuinfo() -> tuple[str | None, frozenset[str], str | None]:
    """The first CPU's ``model name``, ``flags`` and family/model numbers from ``/proc/cpuinfo``
    (None, {}, None if absent).

    The numbers ("family 23 model 1") tell CPU generations apart where a VM masks the model
    name: the project's AVX2 VMs all report "AMD EPYC", and one of them ran the 256³ sgemm at
    18 G multiply-adds/s, another at 32-45. Cached: the hardware does not change under a
    process, and on a many-core machine the file is large. Reading stops at the first CPU's
    flags.
    """
    model: str | None = None
    flags: frozenset[str] = frozenset()
    numbers: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                key, sep, value = line.partition(":")
                if not sep:
                    continue
                key = key.strip()
                if key == "model name" and model is None:
                    model = " ".join(value.split()) or None
                elif key in ("cpu family", "model") and key not in numbers:
                    numbers[key] = value.strip()
                elif key == "flags":
                    flags = frozenset(value.split())
                    break
    except OSError:
        pass
    ident = (
        f"family {numbers['cpu family']} model {numbers['model']}"
        if numbers.keys() == {"cpu family", "model"}
        else None
    )
    return model, flags, ident


@functools.lru_cache(maxsize=1)
def _build_versions() -> tuple[str | None, str | None]:
    """MKL and oneDNN versions as this torch build prints them in ``torch.__config__.show()``.

    E.g. "Intel(R) oneAPI Math Kernel Library Version 2024.2-Product Build 20240605 ..." ->
    "2024.2" and "Intel(R) MKL-DNN v3.12.0 (Git Hash ...)" -> "3.12.0"; None where not shown.
    """
    try:
        config = torch.__config__.show()
    except Exception:  # a build without the config string: versions unknown, facts still fine
        return None, None
    mkl = re.search(r"Math Kernel Library Version ([0-9][0-9.]*[0-9])", config)
    dnn = re.search(r"(?:MKL-DNN|oneDNN|DNNL) v([0-9][0-9.]*[0-9])", config)
    return (mkl.group(1) if mkl else None), (dnn.group(1) if dnn else None)


def _logical_cores() -> int:
    """Logical cores this process may run on (its affinity mask; all cores where unsupported)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # macOS, Windows
        return os.cpu_count() or 1


def _cuda_facts(device: torch.device) -> tuple[str | None, str | None]:
    """GPU name and compute capability ("9.0") of a CUDA ``device``; (None, None) without CUDA."""
    if device.type != "cuda" or not torch.cuda.is_available():
        return None, None
    index = device.index if device.index is not None else torch.cuda.current_device()
    major, minor = torch.cuda.get_device_capability(index)
    return torch.cuda.get_device_name(index), f"{major}.{minor}"


def machine_facts(device: str | torch.device = "cpu", threads: int | None = None) -> dict[str, Any]:
    """What a run's provenance records about where it ran: plain JSON-serialisable values.

    Cheap (a few ms, no matmul): ``/proc/cpuinfo`` and torch's build string are read once
    per process.

    :param device: the run's torch device; a CUDA device adds its GPU's name and capability.
    :param threads: the run's torch thread count, where it sets one; else torch's current one.
    :return: ``cpu_model``, ``cpu_id`` ("family 23 model 1" from ``/proc/cpuinfo``; None
        where absent), ``cpu_capability`` (torch's: "AVX2", "AVX512", "DEFAULT", ...),
        ``cpu_flags`` (those of :data:`BF16_FLAGS` present), ``logical_cores`` (this process's
        affinity), ``torch_threads``, ``torch_version``, ``mkl_available``, ``mkl_version``,
        ``mkldnn_available``, ``mkldnn_version``, ``numpy_version``, ``python_version``,
        ``os`` ("Linux 6.8.0-..."), ``machine`` ("x86_64"), ``device``, ``gpu_name`` and
        ``gpu_capability`` (None off CUDA).
    """
    dev = torch.device(device)
    model, flags, ident = _cpuinfo()
    mkl_version, dnn_version = _build_versions()
    gpu_name, gpu_capability = _cuda_facts(dev)
    uname = platform.uname()
    return {
        "cpu_model": model or platform.processor() or uname.machine or "unknown CPU",
        "cpu_id": ident,
        "cpu_capability": str(torch.backends.cpu.get_cpu_capability()),
        "cpu_flags": [flag for flag in BF16_FLAGS if flag in flags],
        "logical_cores": _logical_cores(),
        "torch_threads": int(threads if threads is not None else torch.get_num_threads()),
        "torch_version": str(torch.__version__),
        "mkl_available": bool(torch.backends.mkl.is_available()),
        "mkl_version": mkl_version,
        "mkldnn_available": bool(torch.backends.mkldnn.is_available()),
        "mkldnn_version": dnn_version,
        "numpy_version": str(np.__version__),
        "python_version": platform.python_version(),
        "os": f"{uname.system} {uname.release}".strip(),
        "machine": uname.machine,
        "device": str(dev),
        "gpu_name": gpu_name,
        "gpu_capability": gpu_capability,
    }


def _short_model(model: str) -> str:
    """A CPU model name without trademarks, clock and core count ("Intel Xeon Platinum 8480+")."""
    model = re.sub(r"\((?:R|TM|tm|r)\)", "", model)
    model = re.sub(r"\s*@\s*[\d.]+\s*[GM]Hz.*$", "", model)
    model = re.sub(r"\s+\d+-Core Processor\s*$", "", model)
    model = re.sub(r"\bCPU\b|\s+Processor\s*$", "", model)
    return " ".join(model.split()) or "unknown CPU"


def describe_cpu(facts: dict[str, Any]) -> str:
    """One short phrase for the CPU of :func:`machine_facts`: its model, torch's capability and
    any native bf16, e.g. "AMD EPYC 7B13 (AVX2)" or "Intel Xeon Platinum 8480+ (AVX512, AMX-BF16)";
    a model name with no digit in it (a VM's "AMD EPYC") gets the family and model numbers,
    "AMD EPYC family 23 model 1 (AVX2)". Masked names with digits ("QEMU Virtual CPU version
    2.5+") keep their name only; ``cpu_id`` in the facts has the numbers either way.
    """
    parts = [str(facts.get("cpu_capability") or "DEFAULT")]
    flags = set(facts.get("cpu_flags") or ())
    parts += [name for flag, name in NATIVE_BF16_FLAGS.items() if flag in flags]
    model = _short_model(str(facts.get("cpu_model") or ""))
    if facts.get("cpu_id") and not re.search(r"\d", model):
        model = f"{model} {facts['cpu_id']}"
    return f"{model} ({', '.join(parts)})"


# ---------------------------------------------------------------------------------------------
# The bf16 probe
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Bf16Probe:
    """Whether ``--precision bf16`` pays on a device, and the evidence.

    :param native: hardware bf16 arithmetic: AMX-BF16 or AVX512-BF16 on a CPU, compute
        capability >= 8.0 on CUDA.
    :param ratio: fp32 time / bf16 time of a timed 256x256x256 matmul (> 1: bf16 faster);
        None where not measured.
    :param cpu: :func:`describe_cpu` of the machine.
    :param device: the probed torch device ("cpu", "cuda:0").
    :param threads: torch threads the CPU matmuls ran on.
    :param gpu: the GPU ("NVIDIA H100 80GB HBM3 (sm_90)") on CUDA, else None.
    :param flags: the CPU's bf16-relevant flags (:data:`BF16_FLAGS` present).
    :param fp32_s: seconds of the fastest fp32 product (None where not measured).
    :param bf16_s: seconds of the fastest bf16 product (None where not measured).
    :param elapsed_s: seconds the whole probe took.
    :param fake: the :data:`FAKE_BF16_ENV` value that faked this probe, else None.
    """

    native: bool
    ratio: float | None
    cpu: str
    device: str = "cpu"
    threads: int = 1
    gpu: str | None = None
    flags: tuple[str, ...] = ()
    fp32_s: float | None = None
    bf16_s: float | None = None
    elapsed_s: float = 0.0
    fake: str | None = None

    @property
    def pays(self) -> bool:
        """bf16 is worth running: on CUDA, native support (the 256^3 product is launch-bound
        there, so its ratio is only recorded); elsewhere the measured matmul ratio reaches
        :data:`PAYS_MARGIN` (native support alone where no ratio was measured)."""
        if self.device.startswith("cuda"):
            return self.native
        if self.ratio is not None:
            return self.ratio >= PAYS_MARGIN
        return self.native

    def message(self) -> str:
        """One line on whether bf16 pays here and why, for errors, logs and provenance, e.g.
        "--precision bf16 would be slower on this CPU: AMD EPYC 7B13 (AVX2) has no native bf16
        (no AMX or AVX512-BF16); a 256^3 bf16 matmul ran 0.0263x the fp32 speed"."""
        on_gpu = self.device.startswith("cuda")
        if on_gpu and self.gpu is None and self.fake is None:
            return f"--precision bf16 would not pay: {self.device} asked for, CUDA not available"
        where = "this GPU" if on_gpu else "this CPU"
        what = (self.gpu or self.device) if on_gpu else self.cpu
        if on_gpu:
            support = "native bf16 (sm_80+)" if self.native else "no native bf16 (needs sm_80+)"
        elif self.native:
            support = f"native bf16 ({self._native_names()})"
        else:
            support = "no native bf16 (no AMX or AVX512-BF16)"
        if self.pays:
            verdict = "pays"
        elif self.ratio is not None and self.ratio < 1.0:
            verdict = "would be slower"
        else:
            verdict = "would not pay"
        line = f"--precision bf16 {verdict} on {where}: {what} has {support}"
        if self.ratio is not None:
            line += f"; a {PROBE_N}^3 bf16 matmul ran {self.ratio:.3g}x the fp32 speed"
            if not self.pays and self.ratio >= 1.0:
                line += f" (needs {PAYS_MARGIN}x)"
        if self.fake is not None:
            line += f" [faked by {FAKE_BF16_ENV}={self.fake}]"
        return line

    def _native_names(self) -> str:
        names = [name for flag, name in NATIVE_BF16_FLAGS.items() if flag in self.flags]
        return ", ".join(names) or "AMX-BF16 or AVX512-BF16"

    def as_dict(self) -> dict[str, Any]:
        """The probe as plain JSON-serialisable values, with ``pays`` and ``message``."""
        return {**asdict(self), "pays": self.pays, "message": self.message()}


def _time_matmul(dtype: torch.dtype, device: torch.device) -> float:
    """Seconds of the fastest of a few (N, N) @ (N, N) products in ``dtype`` on ``device``.

    One or two untimed warm-ups (the second skipped where the first was slow), then repetitions
    until :data:`PROBE_MAX_REPS` or :data:`PROBE_BUDGET_S`, whichever comes first, so a bf16
    that is 60x slower costs a few products, not ten. The inputs come from a private generator:
    the global RNG a seeded run depends on is left alone.
    """
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(PROBE_N, PROBE_N, generator=gen).to(device=device, dtype=dtype)
    b = torch.randn(PROBE_N, PROBE_N, generator=gen).to(device=device, dtype=dtype)
    cuda = device.type == "cuda"
    reps_per_sample = 20 if cuda else 1  # a GPU product takes microseconds: time a batch

    def once() -> float:
        if cuda:
            torch.cuda.synchronize(device)
        start = time.perf_counter()
        for _ in range(reps_per_sample):
            torch.mm(a, b)
        if cuda:
            torch.cuda.synchronize(device)
        return (time.perf_counter() - start) / reps_per_sample

    with torch.inference_mode():
        if once() < PROBE_BUDGET_S / 4:
            once()
        best = float("inf")
        start = time.perf_counter()
        for _ in range(PROBE_MAX_REPS):
            best = min(best, once())
            if time.perf_counter() - start >= PROBE_BUDGET_S:
                break
    return best


def _fake_value(fake: str | None) -> str | None:
    """The fake in force: ``fake`` if given, else :data:`FAKE_BF16_ENV`; None for the real probe."""
    value = os.environ.get(FAKE_BF16_ENV, "") if fake is None else fake
    value = value.strip().lower()
    if not value:
        return None
    if value not in FAKE_RATIOS:
        raise ValueError(
            f"{FAKE_BF16_ENV}={value!r}: choose from {sorted(FAKE_RATIOS)} or leave it unset"
        )
    return value


def probe_bf16(
    device: str | torch.device = "cpu", threads: int = 1, *, fake: str | None = None
) -> Bf16Probe:
    """Probe whether bf16 pays on ``device``: native support, and a timed 256^3 matmul.

    On a CPU: the flags of ``/proc/cpuinfo`` decide ``native``; the product is timed in fp32
    and bf16 on ``threads`` torch threads (restored afterwards), about 0.15 s in all where bf16
    is 60x slower, ~0.03 s where it is native. On CUDA: compute capability >= 8.0 decides
    ``native`` (and :attr:`Bf16Probe.pays`); the product is timed between synchronizes and
    recorded. A CUDA device without CUDA gives a probe that does not pay (no error).

    :param device: the torch device the run's update uses ("cpu", "cuda", "cuda:1").
    :param threads: torch threads for the CPU timing: the run's own count.
    :param fake: "native" or "slow" fakes the probe (nothing timed); None reads
        :data:`FAKE_BF16_ENV`; "" forces the real probe.
    :raises ValueError: an unknown fake, or a device that is neither CPU nor CUDA.
    """
    start = time.perf_counter()
    dev = torch.device(device)
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"probe_bf16: device {str(dev)!r} is neither cpu nor cuda")
    facts = machine_facts(dev, threads)
    cpu = describe_cpu(facts)
    flags = tuple(facts["cpu_flags"])
    fake_value = _fake_value(fake)
    if fake_value is not None:
        return Bf16Probe(
            native=fake_value == "native",
            ratio=FAKE_RATIOS[fake_value],
            cpu=cpu,
            device=str(dev),
            threads=threads,
            gpu=facts["gpu_name"],
            flags=flags,
            elapsed_s=time.perf_counter() - start,
            fake=fake_value,
        )
    if dev.type == "cuda":
        if facts["gpu_name"] is None:
            return Bf16Probe(
                native=False, ratio=None, cpu=cpu, device=str(dev), threads=threads, flags=flags
            )
        major, minor = (int(x) for x in facts["gpu_capability"].split("."))
        native = (major, minor) >= CUDA_NATIVE_BF16
        fp32_s = _time_matmul(torch.float32, dev)
        bf16_s = _time_matmul(torch.bfloat16, dev)
        gpu = f"{facts['gpu_name']} (sm_{major}{minor})"
    else:
        native = any(flag in flags for flag in NATIVE_BF16_FLAGS)
        gpu = None
        before = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            fp32_s = _time_matmul(torch.float32, dev)
            bf16_s = _time_matmul(torch.bfloat16, dev)
        finally:
            torch.set_num_threads(before)
    return Bf16Probe(
        native=native,
        ratio=fp32_s / bf16_s if bf16_s > 0 else None,
        cpu=cpu,
        device=str(dev),
        threads=threads,
        gpu=gpu,
        flags=flags,
        fp32_s=fp32_s,
        bf16_s=bf16_s,
        elapsed_s=time.perf_counter() - start,
    )


def resolve_precision(
    requested: str,
    device: str | torch.device,
    threads: int,
    *,
    probe: Callable[[str | torch.device, int], Bf16Probe] = probe_bf16,
) -> tuple[str, Bf16Probe | None]:
    """The precision to run for a requested ``--precision``, and the probe that decided it.

    - ``"fp32"``: ("fp32", None), probing nothing;
    - ``"bf16"``: ("bf16", probe) where bf16 pays, else :class:`PrecisionError`;
    - ``"auto"``: ("bf16", probe) where bf16 pays, else ("fp32", probe); never raises
      :class:`PrecisionError`.

    :param requested: ``"fp32"``, ``"bf16"`` or ``"auto"``.
    :param device: the run's torch device.
    :param threads: the run's torch threads (the CPU probe times on as many).
    :param probe: called as ``probe(device, threads)``; :func:`probe_bf16` unless a test
        passes its own.
    :raises PrecisionError: ``"bf16"`` where it would not pay; ``str()`` is the one-line reason.
    :raises ValueError: an unknown ``requested``.
    """
    if requested not in _PRECISIONS:
        raise ValueError(f"unknown precision {requested!r}; choose from {list(_PRECISIONS)}")
    if requested == "fp32":
        return "fp32", None
    result = probe(device, threads)
    if result.pays:
        return "bf16", result
    if requested == "bf16":
        raise PrecisionError(result)
    return "fp32", result
