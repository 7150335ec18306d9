"""Small inline SVG figures: labelled axes, dots, lines, bars and coloured cells, as text.

The calibration report (:mod:`robokin.calibration.report.html`) embeds them in its page, so it needs
no script, font or image from anywhere.  Every string that reaches the SVG is escaped here (arm and
joint names come from URDF files).  Coordinates are written to 0.1 px, and a series of dots is one
``<path>`` of zero-length round-capped segments, so that a figure of a thousand points stays a few
kilobytes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robokin.calibration.report.ticks import nice_ticks, tick_labels
from robokin.model.spatial import Array

FONT = "font-family:sans-serif"


def escape(text: str) -> str:
    """``text`` safe inside an element and inside a quoted attribute: ``html.escape(text,
    quote=True)``'s replacements, whose module's import (its table of entities) a
    command would otherwise pay for these five."""
    return (text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
            .replace('"', "&quot;").replace("'", "&#x27;"))  # fmt: skip


@dataclass(frozen=True)
class Axes:
    """A plot area: ``box`` (left, top, right, bottom) [px] showing ``xlim`` × ``ylim``."""

    box: tuple[float, float, float, float]
    xlim: tuple[float, float]
    ylim: tuple[float, float]

    def x(self, values: Array | float) -> Array:
        """Data x to pixels."""
        left, _, right, _ = self.box
        fraction = (np.asarray(values, dtype=float) - self.xlim[0]) / (self.xlim[1] - self.xlim[0])
        return np.asarray(left + fraction * (right - left))

    def y(self, values: Array | float) -> Array:
        """Data y to pixels (upwards)."""
        _, top, _, bottom = self.box
        fraction = (np.asarray(values, dtype=float) - self.ylim[0]) / (self.ylim[1] - self.ylim[0])
        return np.asarray(bottom - fraction * (bottom - top))


def limits(values: Array, start_at_zero: bool = False) -> tuple[float, float]:
    """Limits covering the finite ``values`` with a 5 % margin (zero included if asked)."""
    finite = values[np.isfinite(values)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if start_at_zero:
        lo = min(lo, 0.0)
    if hi <= lo:
        pad = abs(lo) * 0.05 or 1.0
        lo, hi = lo - pad, hi + pad
    margin = 0.05 * (hi - lo)
    return (lo if start_at_zero and lo == 0.0 else lo - margin), hi + margin


class Figure:
    """An SVG of ``width × height`` px whose elements are appended as text."""

    def __init__(self, width: int, height: int, label: str) -> None:
        self.width, self.height, self.label = width, height, label
        self.parts: list[str] = []

    def text(self, x: float, y: float, text: str, anchor: str = "middle", size: int = 12,
             bold: bool = False, rotate: bool = False) -> None:  # fmt: skip
        """``text`` at (x, y) [px]; ``anchor``: start, middle or end; ``rotate``: upwards."""
        style = f"font-size:{size}px" + (";font-weight:bold" if bold else "")
        turn = f' transform="rotate(-90 {x:.1f} {y:.1f})"' if rotate else ""
        self.parts.append(f'<text x="{x:.1f}" y="{y:.1f}" text-anchor="{anchor}" '
                          f'style="{style}"{turn}>{escape(text)}</text>')  # fmt: skip

    def axes(self, box: tuple[float, float, float, float], xlim: tuple[float, float],
             ylim: tuple[float, float], title: str, xlabel: str, ylabel: str,
             yticks: bool = True) -> Axes:  # fmt: skip
        """A framed plot area with grid lines, tick labels, axis labels and a title
        (``yticks=False``: none along y, for rows of bars)."""
        axes = Axes(box, xlim, ylim)
        left, top, right, bottom = box
        grid: list[str] = []
        ticks = [t for t in nice_ticks(*ylim, count=5) if ylim[0] <= t <= ylim[1]]
        ticks = ticks if yticks else []
        labels, note = tick_labels(ticks)
        for value, label in zip(ticks, labels, strict=True):
            py = float(axes.y(value))
            grid.append(f"M{left:.1f} {py:.1f}H{right:.1f}")
            self.text(left - 5, py + 4, label, "end", 11)
        if note:  # the labels are multiples of it
            self.text(left + 3, top + 12, note, "start", 11)
        ticks = [t for t in nice_ticks(*xlim, count=6) if xlim[0] <= t <= xlim[1]]
        labels, note = tick_labels(ticks)
        for value, label in zip(ticks, labels, strict=True):
            px = float(axes.x(value))
            grid.append(f"M{px:.1f} {top:.1f}V{bottom:.1f}")
            self.text(px, bottom + 15, label, "middle", 11)
        if note:
            self.text(right, bottom + 32, note, "end", 11)
        self.parts.append(f'<path d="{"".join(grid)}" stroke="#e4e4e4" fill="none"/>')
        self.parts.append(f'<rect x="{left:.1f}" y="{top:.1f}" width="{right - left:.1f}" '
                          f'height="{bottom - top:.1f}" fill="none" stroke="#333"/>')  # fmt: skip
        self.text((left + right) / 2, top - 8, title, size=13, bold=True)
        self.text((left + right) / 2, bottom + 32, xlabel)
        self.text(left - 44, (top + bottom) / 2, ylabel, rotate=True)
        return axes

    def dots(self, axes: Axes, x: Array, y: Array, colour: str, size: float = 3.5,
             opacity: float = 1.0) -> None:  # fmt: skip
        """One round dot of diameter ``size`` [px] per finite point, as one path."""
        keep = np.isfinite(x) & np.isfinite(y)
        px, py = axes.x(x[keep]), axes.y(y[keep])
        d = "".join(f"M{a:.1f} {b:.1f}h0" for a, b in zip(px.tolist(), py.tolist(), strict=True))
        self.parts.append(f'<path class="series" d="{d}" stroke="{colour}" stroke-width="{size}"'
                          f' stroke-linecap="round" stroke-opacity="{opacity:g}"/>')  # fmt: skip

    def steps(self, axes: Axes, edges: Array, counts: Array, colour: str,
              opacity: float) -> None:  # fmt: skip
        """A histogram as one filled outline."""
        px, py = axes.x(edges), axes.y(counts)
        base = float(axes.y(0.0))
        d = [f"M{px[0]:.1f} {base:.1f}"]
        for k in range(len(counts)):
            d.append(f"V{py[k]:.1f}H{px[k + 1]:.1f}")
        d.append(f"V{base:.1f}Z")
        self.parts.append(f'<path class="series" d="{"".join(d)}" fill="{colour}" '
                          f'fill-opacity="{opacity:g}" stroke="{colour}"/>')  # fmt: skip

    def rect(self, x: float, y: float, width: float, height: float, colour: str,
             extra: str = "", tip: str = "") -> None:  # fmt: skip
        """A filled rectangle; ``extra``: more (escaped) attributes; ``tip``: its tooltip."""
        title = f"<title>{escape(tip)}</title>" if tip else ""
        size = f'width="{max(width, 0):.1f}" height="{max(height, 0):.1f}"'
        self.parts.append(f'<rect x="{x:.1f}" y="{y:.1f}" {size} fill="{colour}"{extra}>'
                          f"{title}</rect>")  # fmt: skip

    def legend(self, x: float, y: float, entries: Sequence[tuple[str, str]]) -> None:
        """Colour patches and labels from (x, y) [px] downwards."""
        for k, (label, colour) in enumerate(entries):
            self.rect(x, y + 16 * k - 9, 14, 10, colour)
            self.text(x + 20, y + 16 * k, label, "start", 11)

    def render(self) -> str:
        """The ``<svg>`` element."""
        # inline in HTML, an <svg> needs no namespace attribute (and the page names no URL)
        return (f'<svg width="{self.width}" '
                f'height="{self.height}" viewBox="0 0 {self.width} {self.height}" role="img" '
                f'aria-label="{escape(self.label)}" style="{FONT}">'
                + "".join(self.parts) + "</svg>")  # fmt: skip


def diverging(value: float) -> str:
    """A colour for a correlation in [-1, 1]: blue for -1, white for 0, red for +1."""
    if not math.isfinite(value):
        return "#bbbbbb"
    v = max(-1.0, min(1.0, value))
    far = (33, 102, 172) if v < 0 else (178, 24, 43)
    red, green, blue = (round(255 + (c - 255) * abs(v)) for c in far)
    return f"#{red:02x}{green:02x}{blue:02x}"
