"""Error maps: false-colour FLIP and absolute-difference images, with colour bars, as PNG.

Two kinds of map, both of the scored images of :mod:`compare.scoring.metrics` (linear clipped to [0, 1],
then sRGB-encoded):

- ``"flip"``: FLIP's per-pixel error in [0, 1], magma colour map (FLIP's own), fixed scale 0..1.
- ``"absdiff"``: ``mean over R, G, B of |scored_test - scored_true|``, viridis colour map, scale
  0..``vmax`` (the report uses one ``vmax`` per scene so that its methods compare at a glance).

Each map is written twice: :func:`write_map` at the image's own resolution (pixel-aligned with the
renders, for the report's zoomable viewer; its colour bar is :func:`write_colorbar`, a separate
strip), and :func:`write_figure`, a matplotlib figure of the map beside its colour bar (PNG or SVG).

All files are written atomically (:func:`envmap_core.files.write_atomic`).
"""

from __future__ import annotations

import functools
import io
from pathlib import Path

import imageio.v3 as iio
import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg

from envmap_core.files import write_atomic
from matplotlib.figure import Figure   # not pyplot: no GUI backend, no global state

from compare.scoring.metrics import reference_display, to_display

__all__ = ["KINDS", "abs_difference", "absdiff_scale", "false_colour", "write_map", "write_colorbar",
           "write_figure"]

# kind -> (colour map, label of the colour bar)
KINDS = {"flip": ("magma", "FLIP error"),
         "absdiff": ("viridis", "|difference| (sRGB, mean of R, G, B)")}


def abs_difference(image_true, image_test) -> np.ndarray:
    """float32 [H, W]: mean over channels of |scored test - scored true| (scored: clipped sRGB), in [0, 1]."""
    image_true, image_test = np.asarray(image_true), np.asarray(image_test)
    if image_true.shape != image_test.shape or image_true.ndim != 3:
        raise ValueError(f"shape mismatch: image_true {image_true.shape}, image_test {image_test.shape}")
    return np.abs(to_display(image_test) - reference_display(image_true)).mean(axis=-1)


def absdiff_scale(diffs) -> float:
    """One ``absdiff`` colour scale for maps shown side by side: the 99.5th percentile over them
    (a sequence of [H, W] maps), in [0.02, 1]."""
    values = np.concatenate([np.ravel(d) for d in diffs]) if len(diffs) else np.zeros(1)
    return float(np.clip(np.percentile(values, 99.5), 0.02, 1.0))


def _check_kind(kind: str):
    if kind not in KINDS:
        raise ValueError(f"unknown error-map kind {kind!r} (expected one of {', '.join(KINDS)})")
    return KINDS[kind]


def false_colour(values, *, kind: str, vmax: float = 1.0) -> np.ndarray:
    """uint8 [H, W, 3]: ``values`` [H, W] mapped through the kind's colour map over [0, vmax].

    Raises
    ------
    ValueError
        For another kind, a non-2D array, NaN/Inf values or ``vmax <= 0``.
    """
    cmap_name, _ = _check_kind(kind)
    values = np.asarray(values, np.float64)
    if values.ndim != 2:
        raise ValueError(f"expected an error map of shape [H, W], got {values.shape}")
    if not np.isfinite(values).all():
        raise ValueError("error map has NaN or Inf values")
    if not vmax > 0:
        raise ValueError(f"vmax must be > 0, got {vmax}")
    rgba = colormaps[cmap_name](np.clip(values / vmax, 0.0, 1.0), bytes=True)
    return np.ascontiguousarray(rgba[..., :3])


def write_map(path, values, *, kind: str, vmax: float = 1.0) -> None:
    """Write the false-colour map of ``values`` [H, W] as a PNG of the same size, atomically."""
    rgb = false_colour(values, kind=kind, vmax=vmax)
    write_atomic(path, lambda temporary: iio.imwrite(temporary, rgb, extension=".png"))


def _format_vmax(vmax: float) -> str:
    return f"{vmax:.3g}"


def write_colorbar(path, *, kind: str, vmax: float = 1.0, width_px: int = 320) -> None:
    """Write a horizontal colour bar for ``kind`` over [0, vmax] with its label and ticks (PNG or SVG).

    A PNG is drawn once per kind, scale and width (:func:`_colorbar_png`; the report writes the same FLIP
    bar for every scene), its bytes written again for the next; an SVG is drawn each time."""
    _check_kind(kind)
    if str(path).lower().endswith(".png"):
        data = _colorbar_png(kind, float(vmax), width_px)
        write_atomic(path, lambda temporary: Path(temporary).write_bytes(data))
        return
    figure = _colorbar_figure(kind, vmax, width_px)
    write_atomic(path, lambda temporary: figure.savefig(temporary))


@functools.lru_cache(maxsize=32)
def _colorbar_png(kind: str, vmax: float, width_px: int) -> bytes:
    """The PNG file of :func:`write_colorbar`, bytes."""
    buffer = io.BytesIO()
    _colorbar_figure(kind, vmax, width_px).savefig(buffer, format="png")
    return buffer.getvalue()


def _colorbar_figure(kind: str, vmax: float, width_px: int) -> Figure:
    """The horizontal colour bar of ``kind`` over [0, vmax], with its label and ticks."""
    cmap_name, label = _check_kind(kind)
    figure = Figure(figsize=(width_px / 100, 0.62), dpi=100)
    axes = figure.add_axes((0.04, 0.62, 0.92, 0.3))
    gradient = np.linspace(0.0, vmax, 256)[None, :]
    axes.imshow(gradient, aspect="auto", cmap=cmap_name, extent=(0.0, vmax, 0.0, 1.0), vmin=0.0, vmax=vmax)
    axes.set_yticks([])
    ticks = np.linspace(0.0, vmax, 5)
    axes.set_xticks(ticks, [_format_vmax(t) for t in ticks], fontsize=7)
    axes.tick_params(axis="x", length=2, pad=1)
    figure.text(0.5, 0.02, label, ha="center", va="bottom", fontsize=7)
    return figure


def write_figure(path, values, *, kind: str, vmax: float = 1.0, title: str = "") -> None:
    """Write the false-colour map of ``values`` [H, W] beside a vertical colour bar (PNG or SVG).

    The map is drawn with nearest-neighbour interpolation, at least 300 px (3 inches) high. An
    untitled PNG is composed from arrays: the map magnified by a whole factor beside the colour bar
    drawn once per kind, scale and height (:func:`_vertical_bar`), as the report writes one per method
    and scene; a title or SVG is a matplotlib figure of its own.
    """
    cmap_name, label = _check_kind(kind)
    values = np.asarray(values, np.float64)
    rgb = false_colour(values, kind=kind, vmax=vmax)        # validates
    height, width = values.shape
    if not title and str(path).lower().endswith(".png"):
        factor = max(1, -(-300 // height))
        big = np.repeat(np.repeat(rgb, factor, axis=0), factor, axis=1)
        bar = _vertical_bar(kind, float(vmax), big.shape[0])
        gap = np.full((big.shape[0], 8, 3), 255, np.uint8)
        composed = np.ascontiguousarray(np.concatenate([big, gap, bar], axis=1))
        write_atomic(path, lambda temporary: iio.imwrite(temporary, composed, extension=".png"))
        return
    inches = max(3.0, height / 100)
    figure = Figure(figsize=(inches * width / height + 1.3, inches + (0.35 if title else 0.1)), dpi=100,
                    layout="constrained")
    axes = figure.add_subplot()
    shown = axes.imshow(values, cmap=cmap_name, vmin=0.0, vmax=vmax, interpolation="nearest")
    axes.set_axis_off()
    if title:
        axes.set_title(title, fontsize=9)
    figure.colorbar(shown, ax=axes, label=label, shrink=0.9)
    write_atomic(path, lambda temporary: figure.savefig(temporary))


@functools.lru_cache(maxsize=32)
def _vertical_bar(kind: str, vmax: float, height_px: int) -> np.ndarray:
    """uint8 [height_px, W, 3]: the colour bar of ``kind`` over [0, vmax], vertical, with ticks and label."""
    cmap_name, label = _check_kind(kind)
    figure = Figure(figsize=(1.2, height_px / 100), dpi=100)
    axes = figure.add_axes((0.12, 0.05, 0.18, 0.9))
    gradient = np.linspace(0.0, vmax, 256)[:, None]
    axes.imshow(gradient, aspect="auto", cmap=cmap_name, origin="lower", extent=(0.0, 1.0, 0.0, vmax),
                vmin=0.0, vmax=vmax)
    axes.set_xticks([])
    ticks = np.linspace(0.0, vmax, 5)
    axes.yaxis.tick_right()
    axes.set_yticks(ticks, [_format_vmax(t) for t in ticks], fontsize=7)
    axes.yaxis.set_label_position("right")
    axes.set_ylabel(label, fontsize=7)
    canvas = FigureCanvasAgg(figure)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    bar = rgba[..., :3].copy()
    if bar.shape[0] != height_px:          # the figure's pixel height rounds: pad or crop to the map's
        bar = np.concatenate([bar, np.full((max(0, height_px - bar.shape[0]), bar.shape[1], 3), 255, np.uint8)])[
            :height_px]
    bar.flags.writeable = False
    return bar
