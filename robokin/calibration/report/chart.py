"""Small raster charts drawn with Pillow: line plots and filled histograms on labelled axes.

Drawn with matplotlib, the calibration plot would be most of a small ``robokin
calibrate``'s run time (its import alone), so it is drawn here with Pillow instead.  The
chart is drawn at twice its size and scaled down, which smooths its lines.  The font is
Pillow's own scalable one (``ImageFont.load_default(size)``, Pillow 10.1 or later), so no
other package is needed for it.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from PIL import Image, ImageDraw, ImageFont

from robokin.calibration.report.ticks import nice_ticks, tick_labels

SCALE = 2  # drawn at twice the size, then scaled down
Colour = tuple[int, int, int]
Values = Sequence[float] | NDArray[np.number]  # a series of data values


def hex_colour(text: str) -> Colour:
    """``"#d9531e"`` as an RGB triple."""
    red, green, blue = (int(text[i : i + 2], 16) for i in (1, 3, 5))
    return red, green, blue


@lru_cache(maxsize=8)
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """Pillow's scalable font at ``size`` pixels (its fixed bitmap font without FreeType)."""
    return ImageFont.load_default(size)


# Pillow's font covers ASCII and a few signs of Latin-1 (± ° ·): the labels' other signs are
# spelled in ASCII, and any character still missing is drawn as "?" rather than a box
_ASCII = str.maketrans(
    {"‖": "|", "−": "-", "–": "-", "—": "-", "×": "x", "µ": "u", "μ": "u", "σ": "s",
     "²": "^2", "³": "^3", "→": "->", "≤": "<=", "≥": ">="}
)  # fmt: skip
_NO_GLYPH = "\U0010fff0"  # a private-use code point no font draws: its mask is the box


@lru_cache(maxsize=1024)
def _mask(char: str) -> tuple[tuple[int, int], bytes]:
    mask = _font(26).getmask(char)
    return mask.size, bytes(mask)


@lru_cache(maxsize=1024)
def has_glyph(char: str) -> bool:
    """Whether the chart's font draws ``char`` (rather than its box for a missing glyph)."""
    return _mask(char) != _mask(_NO_GLYPH)  # the box's mask drawn once


def drawable(text: str) -> str:
    """``text`` as the chart draws it: in ASCII where the font lacks a sign, ``?`` for the rest."""
    return "".join(c if has_glyph(c) else "?" for c in text.translate(_ASCII))


def _power(value: float) -> str:
    """``1e-3``-style label of a power of ten (``1``, ``10``, ``100`` written out)."""
    k = round(math.log10(value))
    return f"{10**k:g}" if 0 <= k <= 3 else f"1e{k}"


@dataclass
class Axes:
    """One plot area: its box on the image [px, final size] and its data limits."""

    box: tuple[int, int, int, int]  # left, top, right, bottom
    xlim: tuple[float, float]
    ylim: tuple[float, float]  # with log_y: of log10(y)
    xticks: list[float] = field(default_factory=list)
    yticks: list[float] = field(default_factory=list)  # data values, also with log_y
    log_y: bool = False

    def points(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`point` of arrays of data coordinates."""
        left, top, right, bottom = self.box
        if self.log_y:
            y = np.where(y > 0, np.log10(np.where(y > 0, y, 1.0)), self.ylim[0])
        fx = (x - self.xlim[0]) / (self.xlim[1] - self.xlim[0])
        fy = (y - self.ylim[0]) / (self.ylim[1] - self.ylim[0])
        return SCALE * (left + fx * (right - left)), SCALE * (bottom - fy * (bottom - top))

    def point(self, x: float, y: float) -> tuple[float, float]:
        """Data coordinates to pixels of the drawing (SCALE × the final size)."""
        left, top, right, bottom = self.box
        if self.log_y:
            y = math.log10(y) if y > 0 else self.ylim[0]
        fx = (x - self.xlim[0]) / (self.xlim[1] - self.xlim[0])
        fy = (y - self.ylim[0]) / (self.ylim[1] - self.ylim[0])
        return SCALE * (left + fx * (right - left)), SCALE * (bottom - fy * (bottom - top))


class Chart:
    """A white image of ``width × height`` pixels on which axes are drawn."""

    def __init__(self, width: int, height: int) -> None:
        self.size = (width, height)
        self.image = Image.new("RGB", (SCALE * width, SCALE * height), (255, 255, 255))
        # an opaque image; a colour with alpha is blended into it where it is drawn
        self.draw = ImageDraw.Draw(self.image, "RGBA")

    def text(self, xy: tuple[float, float], text: str, size: int = 13, anchor: str = "mm",
             colour: Colour = (0, 0, 0), rotate: bool = False) -> None:  # fmt: skip
        """``text`` at ``xy`` [px, final size]; ``anchor`` as Pillow's (``"mm"``: centred)."""
        font, text = _font(SCALE * size), drawable(text)
        x, y = SCALE * xy[0], SCALE * xy[1]
        if not rotate:
            self.draw.text((x, y), text, fill=colour, font=font, anchor=anchor)
            return
        _, _, right, bottom = self.draw.textbbox((0, 0), text, font=font, anchor="lt")
        label = Image.new("RGBA", (int(right) + 2, int(bottom) + 2), (255, 255, 255, 0))
        ImageDraw.Draw(label).text((0, 0), text, fill=colour, font=font, anchor="lt")
        label = label.rotate(90, expand=True)
        at = (int(x - label.width / 2), int(y - label.height / 2))
        self.image.paste(label, at, label)  # blended by the label's own alpha

    def axes(self, box: tuple[int, int, int, int], x: Values, y: Values,
             integer_x: bool = False, log_y: bool = False) -> Axes:  # fmt: skip
        """Axes in ``box`` [px] whose limits cover the data ``x``, ``y`` with a margin
        (``log_y``: a logarithmic y axis, ticks at powers of ten)."""
        xs, ys = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        xs, ys = xs[np.isfinite(xs)], ys[np.isfinite(ys)]  # a point at infinity is not drawn
        if log_y:
            ys = np.log10(ys[ys > 0])
        x0, x1 = (float(xs.min()), float(xs.max())) if xs.size else (0.0, 1.0)
        y0, y1 = (float(ys.min()), float(ys.max())) if ys.size else (0.0, 1.0)
        if x1 <= x0:
            x0, x1 = x0 - 0.5, x1 + 0.5
        if y1 <= y0:
            pad = abs(y0) * 0.05 or 1.0
            y0, y1 = y0 - pad, y1 + pad
        dx, dy = 0.05 * (x1 - x0), 0.05 * (y1 - y0)
        axes = Axes(box, (x0 - dx, x1 + dx), (y0 - dy, y1 + dy), log_y=log_y)
        axes.xticks = nice_ticks(*axes.xlim)
        if integer_x:
            axes.xticks = [t for t in axes.xticks if float(t).is_integer()]
            if len(axes.xticks) > 8:
                axes.xticks = nice_ticks(*axes.xlim, count=6)
                axes.xticks = [t for t in axes.xticks if float(t).is_integer()] or axes.xticks
        if log_y:
            low, high = math.floor(axes.ylim[0]), math.ceil(axes.ylim[1])
            axes.ylim = (float(low), float(max(high, low + 1)))
            axes.yticks = [10.0**k for k in range(low, int(axes.ylim[1]) + 1)]
        else:
            axes.yticks = nice_ticks(*axes.ylim)
        self._frame(axes)
        return axes

    def _frame(self, axes: Axes) -> None:
        left, top, right, bottom = (SCALE * v for v in axes.box)
        grid = (225, 225, 225)
        for value in axes.xticks:
            px, _ = axes.point(value, axes.ylim[0])
            if left <= px <= right:
                self.draw.line([(px, top), (px, bottom)], fill=grid, width=SCALE)
        for value in axes.yticks:
            _, py = axes.point(axes.xlim[0], value)
            if top <= py <= bottom:
                self.draw.line([(left, py), (right, py)], fill=grid, width=SCALE)

    def finish_axes(self, axes: Axes, title: str, xlabel: str, ylabel: str) -> None:
        """The box, ticks and their labels, the axis labels and the title (over the data)."""
        left, top, right, bottom = axes.box
        self.draw.rectangle([SCALE * left, SCALE * top, SCALE * right, SCALE * bottom],
                            outline=(0, 0, 0), width=SCALE)  # fmt: skip
        labels, note = tick_labels(axes.xticks)
        for value, label in zip(axes.xticks, labels, strict=True):
            px, _ = axes.point(value, axes.ylim[0])
            if SCALE * left - 1 <= px <= SCALE * right + 1:
                self.draw.line([(px, SCALE * bottom), (px, SCALE * (bottom + 4))],
                               fill=(0, 0, 0), width=SCALE)  # fmt: skip
                self.text((px / SCALE, bottom + 6), label, 11, "mt")
        labels, note = tick_labels(axes.yticks)
        if axes.log_y:
            labels, note = [_power(t) for t in axes.yticks], ""
        for value, label in zip(axes.yticks, labels, strict=True):
            _, py = axes.point(axes.xlim[0], value)
            if SCALE * top - 1 <= py <= SCALE * bottom + 1:
                self.draw.line([(SCALE * (left - 4), py), (SCALE * left, py)],
                               fill=(0, 0, 0), width=SCALE)  # fmt: skip
                self.text((left - 6, py / SCALE), label, 11, "rm")
        if note:
            self.text((left, top - 3), note, 11, "lb")
        self.text(((left + right) / 2, bottom + 24), xlabel, 12, "mt")
        self.text((left - 56, (top + bottom) / 2), ylabel, 12, rotate=True)
        self.text(((left + right) / 2, top - 16), title, 13, "mb")

    def line(self, axes: Axes, x: Values, y: Values, colour: Colour,
             markers: bool = True) -> None:  # fmt: skip
        xs, ys = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        if xs.shape != ys.shape:
            raise ValueError(f"x and y differ in length ({xs.size} and {ys.size})")
        finite = np.isfinite(ys)
        px, py = axes.points(xs[finite], ys[finite])
        points = list(zip(px.tolist(), py.tolist(), strict=True))
        if len(points) > 1:
            self.draw.line(points, fill=colour, width=2 * SCALE, joint="curve")
        if markers:
            r = 3.5 * SCALE
            for px, py in points:
                self.draw.ellipse([px - r, py - r, px + r, py + r], fill=colour)

    def steps(self, axes: Axes, edges: Values, counts: Values, colour: Colour,
              alpha: float) -> None:  # fmt: skip
        """A histogram as one filled outline of translucent ``colour``, blended into the
        image where it is drawn."""
        outline = [axes.point(edges[0], 0.0)]
        for k, count in enumerate(counts):
            outline += [axes.point(edges[k], count), axes.point(edges[k + 1], count)]
        outline.append(axes.point(edges[-1], 0.0))
        self.draw.polygon(outline, fill=(*colour, round(255 * alpha)))

    def legend(self, axes: Axes, entries: Sequence[tuple[str, Colour, float]]) -> None:
        """Patches and labels in the top right corner of ``axes``."""
        font = _font(SCALE * 11)
        width = max(self.draw.textlength(drawable(t), font=font) for t, _, _ in entries) / SCALE
        right, top = axes.box[2] - 6, axes.box[1] + 6
        left = right - width - 40
        height = 8 + 18 * len(entries)
        self.draw.rectangle([SCALE * left, SCALE * top, SCALE * right, SCALE * (top + height)],
                            fill=(255, 255, 255), outline=(200, 200, 200), width=SCALE)  # fmt: skip
        for k, (label, colour, alpha) in enumerate(entries):
            y = top + 13 + 18 * k
            shade = tuple(round(c * alpha + 255 * (1 - alpha)) for c in colour)
            self.draw.rectangle([SCALE * (left + 8), SCALE * (y - 5), SCALE * (left + 28),
                                 SCALE * (y + 5)], fill=shade)  # fmt: skip
            self.text((left + 34, y), label, 11, "lm")

    def png(self) -> bytes:
        """The chart at its final size, as PNG bytes."""
        final = self.image.reduce(SCALE)  # a box filter: SCALE² pixels each
        buffer = io.BytesIO()
        buffer.name = "chart.png"  # by its name Pillow loads its PNG writer alone; format=
        final.save(buffer, compress_level=1)  # would load five (BMP, GIF, JPEG, PPM, PNG)
        return buffer.getvalue()


def warm() -> None:
    """Load what a first chart loads (the font at the chart's sizes, the glyph checks of
    the characters labels use, the PNG writer), so that a process waiting to draw one
    (:mod:`robokin.calibration.child`) draws it sooner."""
    chart = Chart(8, 8)
    for size in (11, 12, 13):
        chart.text((4, 4), "0123456789 .,:;()[]+-=|/%_ abcdefghijklmnopqrstuvwxyz", size)
    chart.text((4, 4), "ABCDEFGHIJKLMNOPQRSTUVWXYZ ‖−–×µσ²→", 13)
    chart.png()
