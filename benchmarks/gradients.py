"""Accuracy and speed of the Beta implicit-gradient estimators (SAC-Beta-OMT vs SAC-Beta-AD).

Estimators (paper, Sec. 3.2):

* ``omt``      -- PyTorch's ``Beta.rsample``: the optimal-mass-transport approximation of
                  Jankowiak & Obermeyer (2018), "Pathwise Derivatives Beyond the
                  Reparameterization Trick" (``distributions.beta.BetaOMT``).
* ``tfp_ad``   -- TensorFlow Probability through the compiled bridge: z = g1/(g1+g2) with the
                  gamma draws' implicit gradients of Figurnov, Mohamed & Mnih (2018), "Implicit
                  Reparameterization Gradients" (``BetaAD(backend="tfp")``).
* ``torch_ad`` -- the same estimator without TensorFlow (``distributions.gamma_ad``,
                  ``BetaAD(backend="torch")``; numba kernel on CPU).

Report sections:

1. per-sample relative error of dz/da and dz/db against an exact reference (mpmath, 40 digits)
   on a grid of float32 concentrations 1 + e^s, s in [-20, 2] (the policy's range): for OMT the
   Beta-CDF implicit derivative -(dI_z(a, b)/da) / p(z), for AD the exact derivative of the gamma
   ratio given the same gamma draws, z (1 - z) d log g1/da (resp. -z (1 - z) d log g2/db);
2. Monte-Carlo gradients of E[z^2] and E[log z] w.r.t. a and b with their standard errors
   against the closed forms (unbiasedness), and the per-sample gradient variance;
3. time per call (sample + backward through ``rsample``) at batch 256 x {3, 6, 8} on this CPU,
   and on CUDA when available; plus the samplers alone, the naive eager-tape TFP reference and
   the vectorised torch code path (the CUDA path) on CPU.

Run ``python benchmarks/gradients.py`` (about 2 minutes on 2 CPU cores) or ``--quick`` (tests).
Writes ``accuracy.csv``, ``unbiasedness.csv``, ``timing.csv`` and ``gradients.md`` to ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import mpmath as mp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.special as sp  # noqa: E402
import torch  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from distributions import gamma_ad, tfp_bridge  # noqa: E402
from distributions.beta import SAMPLE_EPS, BetaAD, BetaOMT  # noqa: E402

ESTIMATORS = ("omt", "tfp_ad", "torch_ad")
ACCURACY_COLUMNS = ["estimator", "n", "clamped", "median_rel_err", "p99_rel_err", "max_rel_err"]
MC_COLUMNS = [
    "estimator",
    "alpha",
    "beta",
    "f",
    "wrt",
    "n",
    "mc_grad",
    "std_err",
    "analytic",
    "z_score",
    "per_sample_var",
]
TIMING_COLUMNS = ["estimator", "what", "device", "batch", "median_ms", "ratio_to_omt"]


@dataclass(frozen=True)
class Settings:
    """Sizes of one report run."""

    grid: int  # grid points per concentration (grid^2 pairs)
    draws: int  # draws per pair for the accuracy section
    mc_n: int  # Monte-Carlo draws per (alpha, beta)
    mc_cases: tuple[tuple[float, float], ...]
    dims: tuple[int, ...]  # action dimensions timed at batch 256
    rounds: int  # timing rounds (estimators alternate within each)
    iters: int  # calls per estimator and round


FULL = Settings(
    grid=12,
    draws=6,
    mc_n=200_000,
    mc_cases=((1.5, 3.0), (1.0 + np.exp(-3.0), 1.0 + np.exp(2.0)), (6.0, 1.2)),
    dims=(3, 6, 8),
    rounds=6,
    iters=50,
)
QUICK = Settings(
    grid=3,
    draws=2,
    mc_n=20_000,
    mc_cases=((1.5, 3.0), (1.0 + np.exp(-3.0), 1.0 + np.exp(2.0))),
    dims=(8,),
    rounds=2,
    iters=8,
)


# ----------------------------------------------------------------------------- references


def exact_dlog_gamma(a: float, g: float) -> float:
    """d log g / da for g ~ Gamma(a, 1): -(dP(a, g)/da) / (g p(g | a)), mpmath at 40 digits."""
    with mp.workdps(40):
        a_, g_ = mp.mpf(float(a)), mp.mpf(float(g))
        pdf = mp.exp((a_ - 1) * mp.log(g_) - g_ - mp.loggamma(a_))
        if g_ > a_:  # dP/da = -dQ/da; Q is the accurate tail there
            d = mp.diff(lambda s: mp.gammainc(s, g_, mp.inf, regularized=True), a_)
        else:
            d = -mp.diff(lambda s: mp.gammainc(s, 0, g_, regularized=True), a_)
        return float(d / (pdf * g_))


def exact_beta_cdf_grad(z: float, a: float, b: float, wrt: str) -> float:
    """-(dI_z(a, b)/d wrt) / p(z | a, b): the Beta-CDF implicit derivative, mpmath 40 digits."""
    with mp.workdps(40):
        z_, a_, b_ = mp.mpf(float(z)), mp.mpf(float(a)), mp.mpf(float(b))
        if wrt == "a":
            di = mp.diff(lambda s: mp.betainc(s, b_, 0, z_, regularized=True), a_)
        else:
            di = mp.diff(lambda s: mp.betainc(a_, s, 0, z_, regularized=True), b_)
        log_pdf = (a_ - 1) * mp.log(z_) + (b_ - 1) * mp.log1p(-z_) - mp.log(mp.beta(a_, b_))
        return float(-di / mp.exp(log_pdf))


# ----------------------------------------------------------------------------- draws


def _draw(estimator: str, a: torch.Tensor, b: torch.Tensor) -> dict[str, np.ndarray]:
    """One draw per element with the estimator's per-sample dz/da, dz/db (float32, as the
    policy receives them) and what the exact reference needs (float64)."""
    if estimator == "omt":
        a_, b_ = a.clone().requires_grad_(), b.clone().requires_grad_()
        z = BetaOMT(a_, b_).rsample()
        da, db = torch.autograd.grad(z.sum(), [a_, b_])
        return {"z": z.detach().numpy(), "dz_da": da.numpy(), "dz_db": db.numpy()}
    if estimator == "tfp_ad":
        out = tfp_bridge.sample_beta_with_gammas(a.numpy(), b.numpy(), tfp_bridge.draw_seed())
        lg1, lg2 = out["log_g1"].astype(np.float64), out["log_g2"].astype(np.float64)
    else:
        out = {k: v.numpy() for k, v in gamma_ad.sample_beta_with_gammas(a, b).items()}
        lg1, lg2 = out["log_g1"], out["log_g2"]
    return {
        "z": out["z"].astype(np.float32),
        "dz_da": out["dz_da"].astype(np.float32),
        "dz_db": out["dz_db"].astype(np.float32),
        "log_g1": lg1,
        "log_g2": lg2,
    }


def accuracy(settings: Settings, seed: int) -> list[dict[str, object]]:
    """Section 1: per-sample relative errors against the exact references."""
    s = np.linspace(-20.0, 2.0, settings.grid)
    sa, sb = (v.reshape(-1) for v in np.meshgrid(s, s))
    a = torch.tensor(np.repeat(1.0 + np.exp(sa), settings.draws), dtype=torch.float32)
    b = torch.tensor(np.repeat(1.0 + np.exp(sb), settings.draws), dtype=torch.float32)
    a64, b64 = a.double().numpy(), b.double().numpy()
    rows = []
    for k, est in enumerate(ESTIMATORS):
        torch.manual_seed(seed + k)
        d = _draw(est, a, b)
        inside = (d["z"] >= SAMPLE_EPS) & (d["z"] <= 1 - SAMPLE_EPS)
        errs = []
        for i in np.flatnonzero(inside):
            if est == "omt":
                z = float(d["z"][i])
                ref_a = exact_beta_cdf_grad(z, a64[i], b64[i], "a")
                ref_b = exact_beta_cdf_grad(z, a64[i], b64[i], "b")
            else:
                lg1, lg2 = d["log_g1"][i], d["log_g2"][i]
                z64 = 1.0 / (1.0 + np.exp(lg2 - lg1))
                zz = z64 * (1.0 - z64)
                ref_a = zz * exact_dlog_gamma(a64[i], np.exp(lg1))
                ref_b = -zz * exact_dlog_gamma(b64[i], np.exp(lg2))
            errs += [
                abs(d["dz_da"][i] - ref_a) / abs(ref_a),
                abs(d["dz_db"][i] - ref_b) / abs(ref_b),
            ]
        e = np.array(errs)
        rows.append(
            {
                "estimator": est,
                "n": e.size,
                "clamped": int((~inside).sum()),
                "median_rel_err": float(np.median(e)),
                "p99_rel_err": float(np.percentile(e, 99)),
                "max_rel_err": float(e.max()),
            }
        )
    return rows


# ----------------------------------------------------------------------------- unbiasedness


def _analytic(f: str, wrt: str, a: float, b: float) -> float:
    """d/d(wrt) of E[z^2] = a (a + 1) / (s (s + 1)) or of E[log z] = psi(a) - psi(s), s = a + b."""
    s = a + b
    if f == "log":
        trigamma_s = float(sp.polygamma(1, s))
        return float(sp.polygamma(1, a)) - trigamma_s if wrt == "a" else -trigamma_s
    den = (s * (s + 1)) ** 2
    num = a * (a + 1) * (2 * s + 1)
    return ((2 * a + 1) * s * (s + 1) - num) / den if wrt == "a" else -num / den


def _make(estimator: str, a: torch.Tensor, b: torch.Tensor) -> torch.distributions.Distribution:
    if estimator == "omt":
        return BetaOMT(a, b)
    return BetaAD(a, b, backend="tfp" if estimator == "tfp_ad" else "torch")


def unbiasedness(settings: Settings, seed: int) -> list[dict[str, object]]:
    """Section 2: Monte-Carlo gradients of E[z^2], E[log z] vs closed form; per-sample variance."""
    rows = []
    n = settings.mc_n
    for c, (a0, b0) in enumerate(settings.mc_cases):
        for k, est in enumerate(ESTIMATORS):
            torch.manual_seed(seed + 100 * c + k)
            a = torch.full((n,), a0, dtype=torch.float32, requires_grad=True)
            b = torch.full((n,), b0, dtype=torch.float32, requires_grad=True)
            z = _make(est, a, b).rsample()
            for f in ("square", "log"):
                val = z**2 if f == "square" else z.log()
                ga, gb = torch.autograd.grad(val.sum(), [a, b], retain_graph=True)
                for wrt, g in (("a", ga), ("b", gb)):
                    g64 = g.double()
                    mc, var = g64.mean().item(), g64.var().item()
                    se = (var / n) ** 0.5
                    exact = _analytic(f, wrt, a0, b0)
                    rows.append(
                        {
                            "estimator": est,
                            "alpha": round(a0, 6),
                            "beta": round(b0, 6),
                            "f": "z^2" if f == "square" else "log z",
                            "wrt": wrt,
                            "n": n,
                            "mc_grad": mc,
                            "std_err": se,
                            "analytic": exact,
                            "z_score": (mc - exact) / se,
                            "per_sample_var": var,
                        }
                    )
    return rows


# ----------------------------------------------------------------------------- timing


Key = tuple[str, str]  # (estimator, what is timed)


def _time_blocks(
    fns: dict[Key, Callable[[], object]], settings: Settings, sync: Callable[[], None]
) -> dict[Key, float]:
    """Median seconds per call; estimators alternate in blocks (``rounds`` x ``iters`` each) so
    machine-load drift hits them alike, and no two back ends interleave call by call."""
    for f in fns.values():  # warm-up: tracing, numba compilation, allocator
        for _ in range(5):
            f()
    sync()
    times: dict[Key, list[float]] = {k: [] for k in fns}
    for _ in range(settings.rounds):
        for k, f in fns.items():
            for _ in range(settings.iters):
                t = time.perf_counter()
                f()
                sync()
                times[k].append(time.perf_counter() - t)
    return {k: float(np.median(v)) for k, v in times.items()}


def timing(settings: Settings) -> list[dict[str, object]]:
    """Section 3: ms per call at batch 256 x d (sample + backward; samplers alone)."""
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    rows = []
    for device in devices:
        sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
        for d in settings.dims:
            torch.manual_seed(d)
            a = (1 + 7 * torch.rand(256, d, device=device)).requires_grad_()
            b = (1 + 7 * torch.rand(256, d, device=device)).requires_grad_()
            an, bn = a.detach().cpu().numpy(), b.detach().cpu().numpy()

            def step(est: str, a: torch.Tensor = a, b: torch.Tensor = b) -> Callable[[], None]:
                def run() -> None:
                    _make(est, a, b).rsample().sum().backward()

                return run

            fns: dict[Key, Callable[[], object]] = {
                ("omt", "rsample+backward"): step("omt"),
                ("tfp_ad", "rsample+backward"): step("tfp_ad"),
                ("torch_ad", "rsample+backward"): step("torch_ad"),
                ("tfp_ad", "sampler"): lambda a=a, b=b: tfp_bridge.sample_beta_with_grads(
                    a, b, True
                ),
                ("torch_ad", "sampler"): lambda a=a, b=b: gamma_ad.sample_beta_with_grads(
                    a, b, True
                ),
            }
            if device == "cpu":
                fns[("tfp_naive_eager_tape", "sampler")] = lambda an=an, bn=bn: (
                    tfp_bridge.naive_sample_beta_with_grads(an, bn, tfp_bridge.draw_seed())
                )
            med = _time_blocks(fns, settings, sync)
            if device == "cpu":  # the vectorised torch code (the CUDA path), on one CPU thread:
                # with more threads, MKL's parallel log/exp stall whenever a core is busy.
                threads = torch.get_num_threads()
                torch.set_num_threads(1)
                try:
                    med |= _time_blocks(
                        {
                            ("torch_ad[torch code]", "sampler, 1 thread"): lambda a=a, b=b: (
                                gamma_ad.sample_beta_with_grads(a, b, True, impl="torch")
                            )
                        },
                        settings,
                        sync,
                    )
                finally:
                    torch.set_num_threads(threads)
            omt = med[("omt", "rsample+backward")]
            for (est, what), sec in med.items():
                rows.append(
                    {
                        "estimator": est,
                        "what": what,
                        "device": device,
                        "batch": f"256x{d}",
                        "median_ms": sec * 1e3,
                        "ratio_to_omt": sec / omt,
                    }
                )
    return rows


# ----------------------------------------------------------------------------- output


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1e4 else f"{v:.3e}"
    return str(v)


def markdown_table(rows: list[dict[str, object]], columns: list[str]) -> str:
    """GitHub markdown table of ``rows`` (floats to 3 significant digits)."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_fmt(r[c]) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def _write_csv(path: Path, rows: list[dict[str, object]], columns: list[str]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns)
        w.writeheader()
        w.writerows(rows)


def environment() -> str:
    """One line describing where the numbers come from."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    tf = tfp_bridge._STATE.get("tf")
    tf_threads = (
        f"{tf.config.threading.get_intra_op_parallelism_threads()}/"
        f"{tf.config.threading.get_inter_op_parallelism_threads()}"
        if tf is not None
        else "n/a"
    )
    return (
        f"{cpu}, {os.cpu_count()} cores, load avg {load:.2f}; torch {torch.__version__} "
        f"({torch.get_num_threads()} threads), TF intra/inter threads {tf_threads}, "
        f"cuda={torch.cuda.is_available()}"
    )


def main(argv: list[str] | None = None) -> int:
    """Run the report; print the markdown and write CSV + markdown to ``--out``."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    p.add_argument("--quick", action="store_true", help="tiny sizes (for tests)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--skip-timing", action="store_true")
    p.add_argument(
        "--threads", type=int, default=None, help="torch threads (TF's follow); default: torch's"
    )
    args = p.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    settings = QUICK if args.quick else FULL
    t0 = time.perf_counter()
    acc = accuracy(settings, args.seed)
    mc = unbiasedness(settings, args.seed)
    tim = [] if args.skip_timing else timing(settings)
    cmd = " ".join(["python benchmarks/gradients.py", *(sys.argv[1:] if argv is None else argv)])
    parts = [
        "## Beta implicit-gradient estimators: accuracy and speed",
        f"`{cmd}` -- {environment()}; {time.perf_counter() - t0:.0f} s.",
        "### Per-sample relative error vs exact (mpmath) reference, float32, "
        f"concentrations 1 + e^s, s in [-20, 2] ({settings.grid}x{settings.grid} grid, "
        f"{settings.draws} draws each, dz/da and dz/db pooled)",
        markdown_table(acc, ACCURACY_COLUMNS),
        "### Monte-Carlo gradients vs closed form (z_score = (mc - analytic) / std_err)",
        markdown_table(mc, MC_COLUMNS),
    ]
    if tim:
        parts += [
            "### Time per call, median over alternating blocks (ms)",
            markdown_table(tim, TIMING_COLUMNS),
        ]
    report = "\n\n".join(parts) + "\n"
    print(report)
    args.out.mkdir(parents=True, exist_ok=True)
    _write_csv(args.out / "accuracy.csv", acc, ACCURACY_COLUMNS)
    _write_csv(args.out / "unbiasedness.csv", mc, MC_COLUMNS)
    _write_csv(args.out / "timing.csv", tim, TIMING_COLUMNS)
    (args.out / "gradients.md").write_text(report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
