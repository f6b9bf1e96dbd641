"""The machine facts and the bf16 probe (``harness.machine``).

These run on any CI machine -- an AVX2-only AMD EPYC, an AMD EPYC with AVX-512 and
AVX512-BF16, or an AMX Intel Xeon -- so nothing here asserts what the real hardware has: the
real probe is only checked for its bounds and shape, and the decisions are checked through
the ``SACBETA_FAKE_BF16`` fakes and hand-made probes.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest
import torch

from harness import machine
from harness.machine import (
    BF16_FLAGS,
    FAKE_BF16_ENV,
    PAYS_MARGIN,
    PROBE_BUDGET_S,
    PROBE_MAX_REPS,
    PROBE_N,
    Bf16Probe,
    PrecisionError,
    describe_cpu,
    machine_facts,
    probe_bf16,
    resolve_precision,
)

FACT_KEYS = {
    "cpu_model",
    "cpu_id",
    "cpu_capability",
    "cpu_flags",
    "logical_cores",
    "torch_threads",
    "torch_version",
    "mkl_available",
    "mkl_version",
    "mkldnn_available",
    "mkldnn_version",
    "numpy_version",
    "python_version",
    "device",
    "gpu_name",
    "gpu_capability",
}


@pytest.fixture
def real(monkeypatch: pytest.MonkeyPatch) -> None:
    """The real probe, whatever the environment that runs the tests sets."""
    monkeypatch.delenv(FAKE_BF16_ENV, raising=False)


def _never(device: object, threads: int) -> Bf16Probe:
    raise AssertionError("resolve_precision('fp32') probed")


# ---------------------------------------------------------------------------------------------
# Facts
# ---------------------------------------------------------------------------------------------


def test_facts_are_json_and_complete() -> None:
    facts = machine_facts()
    assert FACT_KEYS <= facts.keys()
    assert json.loads(json.dumps(facts)) == facts
    assert isinstance(facts["cpu_model"], str) and facts["cpu_model"]
    assert facts["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert set(facts["cpu_flags"]) <= set(BF16_FLAGS)
    info = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    family = re.search(r"^cpu family\s*:\s*(\S+)", info, re.M)
    number = re.search(r"^model\s*:\s*(\S+)", info, re.M)
    expected = f"family {family[1]} model {number[1]}" if family and number else None
    assert facts["cpu_id"] == expected
    assert isinstance(facts["logical_cores"], int) and facts["logical_cores"] >= 1
    assert facts["torch_threads"] == torch.get_num_threads()
    assert facts["torch_version"] == torch.__version__
    assert facts["device"] == "cpu"
    for key in ("mkl_version", "mkldnn_version"):
        assert facts[key] is None or isinstance(facts[key], str)
    if not torch.cuda.is_available():
        assert facts["gpu_name"] is None and facts["gpu_capability"] is None


def test_facts_take_the_given_threads() -> None:
    assert machine_facts(threads=3)["torch_threads"] == 3


def test_facts_read_the_machine_once(monkeypatch: pytest.MonkeyPatch) -> None:
    """What makes the facts cheap, by counting instead of timing: ``/proc/cpuinfo`` and torch's
    build string are read on the first call only (later calls reuse the cached readings), and
    no call times a matmul."""
    reads: dict[str, int] = {"cpuinfo": 0, "show": 0}
    real_open, real_show = open, torch.__config__.show

    def counting_open(file: Any, *args: Any, **kwargs: Any) -> Any:
        reads["cpuinfo"] += file == "/proc/cpuinfo"
        return real_open(file, *args, **kwargs)

    def counting_show() -> str:
        reads["show"] += 1
        return real_show()

    def no_matmul(*args: Any, **kwargs: Any) -> float:
        raise AssertionError("machine_facts timed a matmul")

    monkeypatch.setattr(machine, "open", counting_open, raising=False)  # shadows the builtin
    monkeypatch.setattr(torch.__config__, "show", counting_show)
    monkeypatch.setattr(machine, "_time_matmul", no_matmul)
    machine._cpuinfo.cache_clear()  # as a fresh process: nothing read yet
    machine._build_versions.cache_clear()
    try:
        first = machine_facts()
        assert reads == {"cpuinfo": 1, "show": 1}
        for threads in (None, 1, 3):
            assert machine_facts(threads=threads).keys() == first.keys()
        assert machine_facts() == first
        assert reads == {"cpuinfo": 1, "show": 1}  # the cached readings, not a second read
    finally:
        machine._cpuinfo.cache_clear()  # later tests read the unpatched machine again
        machine._build_versions.cache_clear()


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the no-CUDA guard")
def test_facts_of_cuda_without_cuda() -> None:
    facts = machine_facts("cuda")
    assert facts["device"] == "cuda"
    assert facts["gpu_name"] is None and facts["gpu_capability"] is None
    json.dumps(facts)


def test_describe_cpu() -> None:
    amd = {"cpu_model": "AMD EPYC 7B13 64-Core Processor", "cpu_capability": "AVX2"}
    assert describe_cpu({**amd, "cpu_flags": ["avx2"]}) == "AMD EPYC 7B13 (AVX2)"
    xeon = {
        "cpu_model": "Intel(R) Xeon(R) Platinum 8480+",
        "cpu_capability": "AVX512",
        "cpu_flags": ["avx512_bf16", "amx_bf16", "amx_tile", "avx512f", "avx2"],
    }
    assert describe_cpu(xeon) == "Intel Xeon Platinum 8480+ (AVX512, AMX-BF16, AVX512-BF16)"
    old = {"cpu_model": "Intel(R) Xeon(R) CPU E5-2690 v4 @ 2.60GHz", "cpu_capability": "AVX2"}
    assert describe_cpu(old) == "Intel Xeon E5-2690 v4 (AVX2)"
    assert describe_cpu({}) == "unknown CPU (DEFAULT)"
    masked = {"cpu_model": "AMD EPYC", "cpu_id": "family 23 model 1", "cpu_capability": "AVX2"}
    assert describe_cpu(masked) == "AMD EPYC family 23 model 1 (AVX2)"
    assert describe_cpu({**amd, "cpu_id": "family 25 model 1"}) == "AMD EPYC 7B13 (AVX2)"
    described = describe_cpu(machine_facts())
    assert "\n" not in described and described.endswith(")")


# ---------------------------------------------------------------------------------------------
# The real probe: bounded, well formed, no side effects (never what the hardware has)
# ---------------------------------------------------------------------------------------------


class CountingMm:
    """``torch.mm`` that counts its calls and the operand shapes and dtypes (and skips the
    product where ``compute`` is false: under a fake clock it would only cost time)."""

    def __init__(self, compute: bool = True) -> None:
        self.calls: list[tuple[torch.Size, torch.Size, torch.dtype]] = []
        self.mm, self.compute = torch.mm, compute

    def __call__(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        self.calls.append((a.shape, b.shape, a.dtype))
        return self.mm(a, b) if self.compute else a


def test_real_probe_is_bounded_and_leaves_no_trace(
    real: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The real probe: its work is bounded by the repetition cap whatever the machine's speed
    (per dtype at most two warm-ups and ``PROBE_MAX_REPS`` timed (N, N) products: counted, not
    timed), it restores the thread count and leaves the global RNG alone, and its result is
    well formed. Never what the hardware has."""
    mm = CountingMm()
    monkeypatch.setattr(torch, "mm", mm)
    threads = torch.get_num_threads()
    rng = torch.get_rng_state()
    probe = probe_bf16()
    square = torch.Size([PROBE_N, PROBE_N])
    assert {(a, b) for a, b, _ in mm.calls} == {(square, square)}
    dtypes = [d for _, _, d in mm.calls]
    n = dtypes.count(torch.float32)  # per dtype: 1-2 warm-ups, then 1 to PROBE_MAX_REPS timed
    assert dtypes[:n] == [torch.float32] * n and set(dtypes[n:]) == {torch.bfloat16}, dtypes
    assert 2 <= n <= 2 + PROBE_MAX_REPS and 2 <= len(dtypes) - n <= 2 + PROBE_MAX_REPS
    assert torch.get_num_threads() == threads
    assert torch.equal(torch.get_rng_state(), rng)
    assert probe.fake is None and probe.device == "cpu" and probe.threads == 1
    assert probe.fp32_s is not None and probe.fp32_s > 0
    assert probe.bf16_s is not None and probe.bf16_s > 0
    assert probe.elapsed_s >= probe.fp32_s + probe.bf16_s
    assert probe.ratio == pytest.approx(probe.fp32_s / probe.bf16_s)
    assert probe.native == bool({"amx_bf16", "avx512_bf16"} & set(probe.flags))
    assert probe.pays == (probe.ratio >= PAYS_MARGIN)
    assert probe.cpu == describe_cpu(machine_facts())
    line = probe.message()
    assert "\n" not in line and probe.cpu in line and f"{probe.ratio:.3g}x" in line
    assert json.loads(json.dumps(probe.as_dict()))["pays"] == probe.pays


class SlowClock:
    """A stand-in for the ``time`` module whose clock advances ``tick`` seconds per reading."""

    def __init__(self, tick: float) -> None:
        self.now, self.tick = 0.0, tick

    def perf_counter(self) -> float:
        self.now += self.tick
        return self.now


@pytest.mark.parametrize(
    "tick,products",
    [
        (1e-6, lambda n: n == 2 + PROBE_MAX_REPS),  # fast: two warm-ups, the cap stops it
        (PROBE_BUDGET_S / 10, lambda n: 2 + 1 < n < 2 + PROBE_MAX_REPS),  # the budget stops it
        (60.0, lambda n: n == 1 + 1),  # a minute a product: one warm-up, one timed product
    ],
    ids=["fast-cap", "slow-budget", "very_slow-one_product"],
)
def test_probe_is_bounded_by_its_cap_and_budget(
    real: None, monkeypatch: pytest.MonkeyPatch, tick: float, products: Any
) -> None:
    """The probe's two bounds, on a fake clock (``harness.machine.time``) that advances
    ``tick`` seconds per reading, so any machine speed is simulated exactly: per dtype, one
    or two untimed warm-ups (the second only where the first was fast), then timed products
    until ``PROBE_MAX_REPS`` or ``PROBE_BUDGET_S``, whichever comes first. However slow the
    products, each dtype costs two of them."""
    mm = CountingMm(compute=False)
    monkeypatch.setattr(torch, "mm", mm)
    monkeypatch.setattr(machine, "time", SlowClock(tick))
    probe = probe_bf16()
    dtypes = [d for _, _, d in mm.calls]
    n = dtypes.count(torch.float32)
    assert dtypes == [torch.float32] * n + [torch.bfloat16] * n, dtypes
    assert products(n), n
    assert probe.fp32_s == pytest.approx(tick) and probe.bf16_s == pytest.approx(tick)


def test_real_probe_restores_other_thread_counts(real: None) -> None:
    before = torch.get_num_threads()
    probe_bf16(threads=max(1, before - 1) if before > 1 else 2)
    assert torch.get_num_threads() == before


def test_real_resolve_agrees_with_its_probe(real: None) -> None:
    precision, probe = resolve_precision("auto", "cpu", 1)
    assert probe is not None
    assert precision == ("bf16" if probe.pays else "fp32")


# ---------------------------------------------------------------------------------------------
# Decisions, through the fakes
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("requested", ["bf16", "auto"])
def test_fake_native_gives_bf16(monkeypatch: pytest.MonkeyPatch, requested: str) -> None:
    monkeypatch.setenv(FAKE_BF16_ENV, "native")
    precision, probe = resolve_precision(requested, "cpu", 1)
    assert precision == "bf16"
    assert probe is not None and probe.native and probe.pays and probe.fake == "native"
    assert probe.fp32_s is None and probe.bf16_s is None  # nothing timed


def test_fake_slow_refuses_bf16(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(FAKE_BF16_ENV, "slow")
    with pytest.raises(PrecisionError) as raised:
        resolve_precision("bf16", "cpu", 1)
    assert isinstance(raised.value, ValueError)
    line = str(raised.value)
    assert "\n" not in line
    assert describe_cpu(machine_facts()) in line
    assert "0.02x" in line and "slower" in line and "no native bf16" in line
    assert FAKE_BF16_ENV in line
    assert raised.value.probe.ratio == 0.02 and not raised.value.probe.native


def test_fake_slow_auto_gives_fp32(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(FAKE_BF16_ENV, "slow")
    precision, probe = resolve_precision("auto", "cpu", 1)
    assert precision == "fp32"
    assert probe is not None and not probe.pays


def test_fake_argument_overrides_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(FAKE_BF16_ENV, "slow")
    assert probe_bf16(fake="native").pays
    monkeypatch.setenv(FAKE_BF16_ENV, "native")
    assert not probe_bf16(fake="slow").pays


def test_unknown_fake_is_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(FAKE_BF16_ENV, "fast")
    with pytest.raises(ValueError, match=FAKE_BF16_ENV):
        probe_bf16()


def test_fp32_never_probes(monkeypatch: pytest.MonkeyPatch) -> None:
    assert resolve_precision("fp32", "cpu", 1, probe=_never) == ("fp32", None)
    monkeypatch.setenv(FAKE_BF16_ENV, "not-a-fake")  # probing would raise
    assert resolve_precision("fp32", "cpu", 4) == ("fp32", None)


def test_injected_probe_decides(monkeypatch: pytest.MonkeyPatch) -> None:
    slow = Bf16Probe(native=False, ratio=0.5, cpu="Test CPU (AVX2)")
    fast = Bf16Probe(native=True, ratio=2.5, cpu="Test CPU (AVX512, AMX-BF16)")
    calls: list[tuple[object, int]] = []

    def probe_with(result: Bf16Probe):
        def probe(device: object, threads: int) -> Bf16Probe:
            calls.append((device, threads))
            return result

        return probe

    assert resolve_precision("auto", "cpu", 3, probe=probe_with(fast)) == ("bf16", fast)
    assert resolve_precision("auto", "cpu", 3, probe=probe_with(slow)) == ("fp32", slow)
    with pytest.raises(PrecisionError, match=r"Test CPU \(AVX2\).*0\.5x"):
        resolve_precision("bf16", "cpu", 2, probe=probe_with(slow))
    assert calls == [("cpu", 3), ("cpu", 3), ("cpu", 2)]


def test_unknown_precision_is_an_error() -> None:
    with pytest.raises(ValueError, match="fp16"):
        resolve_precision("fp16", "cpu", 1, probe=_never)


# ---------------------------------------------------------------------------------------------
# Bf16Probe: the margin and the messages
# ---------------------------------------------------------------------------------------------


def test_pays_needs_the_margin() -> None:
    cpu = "Test CPU (AVX512, AMX-BF16)"
    assert Bf16Probe(native=True, ratio=PAYS_MARGIN, cpu=cpu).pays
    tie = Bf16Probe(native=True, ratio=1.05, cpu=cpu, flags=("amx_bf16",))
    assert not tie.pays
    line = tie.message()
    assert "would not pay" in line and "AMX-BF16" in line and f"needs {PAYS_MARGIN}x" in line
    assert Bf16Probe(native=True, ratio=None, cpu=cpu).pays  # nothing measured: native decides
    assert not Bf16Probe(native=False, ratio=None, cpu=cpu).pays


def test_message_examples() -> None:
    slow = Bf16Probe(native=False, ratio=0.0213, cpu="AMD EPYC 7B13 (AVX2)")
    assert slow.message() == (
        "--precision bf16 would be slower on this CPU: AMD EPYC 7B13 (AVX2) has no native bf16"
        " (no AMX or AVX512-BF16); a 256^3 bf16 matmul ran 0.0213x the fp32 speed"
    )
    fast = Bf16Probe(native=True, ratio=2.1, cpu="Xeon (AVX512, AMX-BF16)", flags=("amx_bf16",))
    assert fast.message().startswith("--precision bf16 pays on this CPU: Xeon")
    with pytest.raises(AttributeError):
        fast.ratio = 1.0  # type: ignore[misc]  # frozen


def test_cuda_probes_decide_by_capability() -> None:
    ampere = Bf16Probe(native=True, ratio=1.0, cpu="c", device="cuda:0", gpu="A100 (sm_80)")
    volta = Bf16Probe(native=False, ratio=1.0, cpu="c", device="cuda:0", gpu="V100 (sm_70)")
    assert ampere.pays and not volta.pays  # a launch-bound 256^3 ratio does not decide
    assert "this GPU: V100 (sm_70) has no native bf16" in volta.message()


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the no-CUDA guard")
def test_cuda_without_cuda(real: None) -> None:
    probe = probe_bf16("cuda")
    assert not probe.pays and probe.ratio is None
    assert "CUDA not available" in probe.message()
    assert resolve_precision("auto", "cuda", 1)[0] == "fp32"
    with pytest.raises(PrecisionError):
        resolve_precision("bf16", "cuda", 1)


def test_other_devices_are_an_error() -> None:
    with pytest.raises(ValueError, match="meta"):
        probe_bf16("meta")
