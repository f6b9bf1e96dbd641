"""Number and step formats shared by the tables, the claims and the figures.

The paper writes horizons as powers of ten (Sec. 4.2: "10⁶ time steps") and its Table 2 cells
as ``mean ± 2 std`` rounded to integers; these helpers print both ways.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


def fmt_num(x: float, decimals: int) -> str:
    """``x`` to ``decimals`` places; ``-`` for ``nan`` (one seed), ``0`` for ``-0``."""
    if math.isnan(x):
        return "-"
    s = f"{x:.{decimals}f}"
    return "0" if decimals == 0 and s == "-0" else s


def fmt_steps(step: int) -> str:
    """An env step in thousands, as the tables' seed notes give it: ``30000`` -> ``30k``."""
    return f"{step / 1000:g}k" if step >= 1000 else str(step)


_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


def fmt_horizon(step: int, latex: bool = False) -> str:
    """An env step in the paper's style: ``15000`` -> ``1.5×10⁴``, ``10**6`` -> ``10⁶``.

    ``latex=True`` gives ``$1.5\\times10^{4}$``. Steps below 10 are printed as they are.
    """
    step = int(step)
    if step < 10:
        return f"${step}$" if latex else str(step)
    e = int(math.floor(math.log10(step)))
    mant = f"{step / 10**e:.6g}"
    if latex:
        return "$" + ("" if mant == "1" else mant + r"\times") + f"10^{{{e}}}$"
    return ("" if mant == "1" else mant + "×") + "10" + str(e).translate(_SUPERSCRIPT)


def std_note(ddof: int) -> str:
    """Which std the numbers use, for captions and table notes."""
    if ddof == 0:
        return "population std (ddof=0, np.std: the convention of the paper's plotter)"
    if ddof == 1:
        return (
            "sample std (ddof=1), sqrt(n/(n-1)) times the paper's population std "
            "(1.118x with 5 seeds)"
        )
    return f"std with ddof={ddof}"


def tex_escape(s: str) -> str:
    """``s`` with LaTeX's ``_`` escaped (variant names such as ``beta_omt-no_clip``)."""
    return s.replace("_", r"\_")


def status_counts(statuses: Sequence[str]) -> str:
    """``1 diverged, 4 finished``: how many runs ended how, by status name."""
    counts: dict[str, int] = {}
    for s in statuses:
        counts[s] = counts.get(s, 0) + 1
    return ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
