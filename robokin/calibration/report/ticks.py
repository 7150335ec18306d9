"""Round tick values and their labels, for the plot (:mod:`robokin.calibration.report.chart`)
and the page's figures (:mod:`robokin.calibration.report.svg`): the page's own import stays
free of Pillow, which only the plot needs."""

from __future__ import annotations

import math
from collections.abc import Sequence


def nice_ticks(lo: float, hi: float, count: int = 6) -> list[float]:
    """Round tick values covering [lo, hi], about ``count`` of them (steps of 1, 2, 2.5, 5)."""
    if not hi > lo:
        hi = lo + (abs(lo) or 1.0)
    raw = (hi - lo) / count
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1, 2, 2.5, 5, 10) if m * power >= raw)
    first = math.ceil(lo / step - 1e-9)
    last = math.floor(hi / step + 1e-9)
    return [k * step for k in range(first, last + 1)]


def tick_labels(ticks: Sequence[float]) -> tuple[list[str], str]:
    """Tick labels, and an ``×1e-3``-style multiplier when the values are very small or large."""
    top = max((abs(t) for t in ticks), default=0.0)
    exponent = math.floor(math.log10(top)) if top > 0 else 0
    small, large = exponent <= -3, exponent >= 5  # counts up to 99999 read better in full
    scale, note = (10.0**exponent, f"×1e{exponent}") if small or large else (1.0, "")
    step = abs(ticks[1] - ticks[0]) / scale if len(ticks) > 1 else 1.0
    digits = max(0, -math.floor(math.log10(step) + 1e-9)) if step > 0 else 0
    if abs(step * 10**digits - round(step * 10**digits)) > 1e-6:  # 2.5-steps: one more digit
        digits += 1
    return [f"{t / scale:.{digits}f}" for t in ticks], note
