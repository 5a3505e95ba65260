"""Charts of accuracy against time, and the equal-time table.

Accuracy is the *masked* PSNR (dB, higher is better) and the masked mean FLIP (lower is better) of
:mod:`compare.scoring.metrics`; time is seconds per frame on a log axis (:mod:`compare.engine.timing`: a method's
warm median, a ladder rung's single render). The cube-map methods are points, the path-tracing
ladder a curve labelled with its spp, and the Pareto front over all of them (no other point both
as fast and as accurate) is drawn as a grey step line with ringed points.

Inputs are plain data: a method is a dict ``{"label", "seconds", "psnr_masked", "flip_masked",
...}`` and the ladder a list of :class:`compare.engine.timing.Rung`. Figures are made with matplotlib's
object API on the Agg canvas (no pyplot state) and written as PNG and SVG, atomically, and only when
what they draw changed since they were written (:func:`compare.pages.keep`: a rerun of the report
with nothing changed draws no chart).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from envmap_core.files import write_atomic
from compare import pages
from compare.engine.timing import Rung, equal_quality, equal_time
from compare.scoring.metrics import FLOOR_MARGIN_DB, at_floor, higher_is_better

__all__ = ["CHART_METRICS", "pareto_front", "plot_scene", "plot_summary", "equal_time_rows",
           "equal_time_markdown"]

# metric key -> (axis label, higher is better)
CHART_METRICS = {"psnr_masked": "masked PSNR (dB)", "flip_masked": "masked FLIP"}   # metric: axis label
_MARKERS = ("o", "s", "D", "^", "v", "P", "X", "*", "h", "<", ">", "p")
_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink",
            "tab:olive", "tab:cyan", "tab:gray")


# ---------------------------------------------------------------------------- Pareto front

def pareto_front(seconds: Sequence[float], values: Sequence[float], *, higher_is_better: bool) -> np.ndarray:
    """bool [N]: True where no other point is at least as fast and at least as good, and better in one.

    Points with a non-finite time or value are never on the front.
    """
    t = np.asarray(seconds, float)
    v = np.asarray(values, float) * (1.0 if higher_is_better else -1.0)
    finite = np.isfinite(t) & np.isfinite(v)
    front = finite.copy()
    for i in np.flatnonzero(finite):
        others = finite.copy()
        others[i] = False
        dominated = others & (t <= t[i]) & (v >= v[i]) & ((t < t[i]) | (v > v[i]))
        front[i] = not dominated.any()
    return front


def _finite(x) -> bool:
    return x is not None and math.isfinite(x)


# ---------------------------------------------------------------------------- per scene

def _draw_panel(axes, methods: Sequence[dict], ladder: Sequence[Rung], metric: str, *,
                colour: str = "black", label_points: bool = True, mark_front: bool = True):
    """Draw one metric against time: methods as points, the ladder as a curve, the Pareto front."""
    axis_label, higher = CHART_METRICS[metric], higher_is_better(metric)
    rungs = [r for r in ladder if _finite(r.scores.get(metric)) and r.seconds > 0]
    if rungs:
        axes.plot([r.seconds for r in rungs], [r.scores[metric] for r in rungs], "-", color=colour,
                  marker=".", lw=1.2, label="path tracing (spp)" if label_points else None, zorder=2)
        if label_points:
            for r in rungs:
                axes.annotate(f"{r.spp}", (r.seconds, r.scores[metric]), textcoords="offset points",
                              xytext=(3, -9 if higher else 4), fontsize=6.5, color=colour)
    shown = [m for m in methods if _finite(m.get(metric)) and _finite(m.get("seconds")) and m["seconds"] > 0]
    for k, m in enumerate(shown):
        axes.plot(m["seconds"], m[metric], _MARKERS[k % len(_MARKERS)], ms=6.5, ls="none",
                  color=_COLOURS[k % len(_COLOURS)] if label_points else colour,
                  label=m["label"] if label_points else None, zorder=3)
    if mark_front:
        times = [m["seconds"] for m in shown] + [r.seconds for r in rungs]
        values = [m[metric] for m in shown] + [r.scores[metric] for r in rungs]
        front = pareto_front(times, values, higher_is_better=higher)
        order = sorted((t, v) for t, v, f in zip(times, values, front) if f)
        if order:
            axes.step([t for t, _ in order], [v for _, v in order], where="post", color="0.55", lw=2.5,
                      alpha=0.45, zorder=1, label="Pareto front" if label_points else None)
            axes.plot([t for t, _ in order], [v for _, v in order], "o", ms=11, mfc="none", mec="0.45",
                      zorder=1)
    axes.set_xscale("log")
    axes.set_xlabel("seconds per frame (log)")
    axes.set_ylabel(axis_label + (" ↑" if higher else " ↓"))
    axes.grid(True, which="both", alpha=0.25)


def _save(figure: Figure, stem) -> list[str]:
    """Write ``stem.png`` and ``stem.svg``; the layout is solved once, for the PNG, and kept for the SVG
    (constrained layout is most of a chart's time, and solving it again moves nothing)."""
    paths = []
    for suffix in (".png", ".svg"):
        path = f"{stem}{suffix}"
        write_atomic(path, lambda temporary: figure.savefig(temporary, dpi=110))
        figure.set_layout_engine("none")
        paths.append(path)
    return paths


def _paths(stem) -> list[str]:
    return [f"{stem}{suffix}" for suffix in (".png", ".svg")]


def _drawn(methods: Sequence[dict], ladder: Sequence[Rung]) -> list:
    """What a chart draws of ``methods`` and ``ladder`` (its key, :func:`compare.pages.keep`)."""
    return [[[m.get("method"), m["label"], m.get("seconds"), *(m.get(k) for k in CHART_METRICS)] for m in methods],
            [[r.spp, r.seconds, *(r.scores.get(k) for k in CHART_METRICS)] for r in ladder]]


def plot_scene(stem, title: str, methods: Sequence[dict], ladder: Sequence[Rung]) -> list[str]:
    """Write ``stem.png`` and ``stem.svg``: masked PSNR and masked FLIP against time for one scene.

    Returns the two paths.
    """
    paths = _paths(stem)
    pages.keep(paths, ("scene chart", title, _drawn(methods, ladder)),
               lambda: _plot_scene(stem, title, methods, ladder))
    return paths


def _plot_scene(stem, title: str, methods: Sequence[dict], ladder: Sequence[Rung]) -> list[str]:
    figure = Figure(figsize=(10, 3.9), layout="constrained")
    panels = figure.subplots(1, 2)
    for axes, metric in zip(panels, CHART_METRICS):
        _draw_panel(axes, methods, ladder, metric)
    handles, labels = panels[0].get_legend_handles_labels()
    figure.legend(handles, labels, loc="outside right center", fontsize=7.5, frameon=False)
    figure.suptitle(title, fontsize=10)
    return _save(figure, stem)


def plot_summary(stem, scenes: dict[str, tuple[Sequence[dict], Sequence[Rung]]]) -> list[str]:
    """Write ``stem.png`` and ``stem.svg``: every scene in one figure (colour = scene, marker = method).

    ``scenes`` maps a scene name to its (methods, ladder). Each scene's ladder is a curve of its
    colour; the methods share one marker per ``method`` (else ``label``) across scenes, so a scene with
    Fresnel variants shows one point per mode with the same marker. No Pareto front (it is per scene).
    """
    paths = _paths(stem)
    pages.keep(paths, ("summary chart", [[name, _drawn(*scene)] for name, scene in scenes.items()]),
               lambda: _plot_summary(stem, scenes))
    return paths


def _plot_summary(stem, scenes: dict[str, tuple[Sequence[dict], Sequence[Rung]]]) -> list[str]:
    figure = Figure(figsize=(11, 4.4), layout="constrained")
    panels = figure.subplots(1, 2)
    labels = list(dict.fromkeys(m.get("method", m["label"]) for methods, _ in scenes.values() for m in methods))
    markers = {label: _MARKERS[k % len(_MARKERS)] for k, label in enumerate(labels)}
    for axes, metric in zip(panels, CHART_METRICS):
        for k, (name, (methods, ladder)) in enumerate(scenes.items()):
            colour = _COLOURS[k % len(_COLOURS)]
            _draw_panel(axes, [], ladder, metric, colour=colour, label_points=False, mark_front=False)
            for m in methods:
                if _finite(m.get(metric)) and _finite(m.get("seconds")) and m["seconds"] > 0:
                    axes.plot(m["seconds"], m[metric], markers[m.get("method", m["label"])], ms=6, color=colour, mec="black",
                              mew=0.4, zorder=3)
    # legend: scenes by colour (their ladder curves), methods by marker
    handles = [Line2D([], [], color=_COLOURS[k % len(_COLOURS)], marker=".", label=f"{name} (path ladder)")
               for k, name in enumerate(scenes)]
    handles += [Line2D([], [], color="0.3", marker=markers[label], ls="none", label=label) for label in labels]
    figure.legend(handles=handles, loc="outside right center", fontsize=7.5, frameon=False)
    figure.suptitle("All scenes: cube-map methods (markers; one per Fresnel mode for glass) against path "
                    "tracing (curves)", fontsize=10)
    return _save(figure, stem)


# ---------------------------------------------------------------------------- equal-time table

def equal_time_rows(methods: Sequence[dict], ladder: Sequence[Rung], *,
                    floor: float | None = None) -> list[dict[str, Any]]:
    """One row per method: its time and masked metrics, what path tracing reaches in that time,
    and the time path tracing needs for the method's masked PSNR.

    Row keys: ``label, seconds, psnr_masked, flip_masked, path_psnr_masked, path_flip_masked,
    path_spp, bound`` (see :func:`compare.engine.timing.equal_time`), ``equal_psnr_seconds``,
    ``equal_psnr_spp``, ``equal_psnr_bound`` (:func:`compare.engine.timing.equal_quality`), ``at_floor``.

    ``floor``: the methods' reference's own error (masked PSNR). A method at it
    (:func:`compare.scoring.metrics.at_floor`) is only known to be at least that good, so the path-tracing
    time is the one for ``floor - FLOOR_MARGIN_DB``, a lower bound (``equal_psnr_bound`` ``"at_least"``).
    """
    rows = []
    for m in methods:
        psnr_at = equal_time(ladder, m["seconds"], "psnr_masked")
        flip_at = equal_time(ladder, m["seconds"], "flip_masked")
        value = m.get("psnr_masked", math.nan)
        capped = at_floor(value, floor)
        needed = equal_quality(ladder, floor - FLOOR_MARGIN_DB if capped else value, "psnr_masked",
                               higher_is_better=True)
        if capped and needed["bound"] is None:
            needed = dict(needed, bound="at_least")
        rows.append({"label": m["label"], "seconds": m["seconds"], "psnr_masked": value,
                     "flip_masked": m.get("flip_masked"), "path_psnr_masked": psnr_at["value"],
                     "path_flip_masked": flip_at["value"], "path_spp": psnr_at["spp"], "bound": psnr_at["bound"],
                     "equal_psnr_seconds": needed["seconds"], "equal_psnr_spp": needed["spp"],
                     "equal_psnr_bound": needed["bound"], "at_floor": capped})
    return rows


def _cell(value, digits: int = 2, unit: str = "") -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}f}{unit}"


def _seconds(value) -> str:
    return "–" if value is None else f"{value * 1e3:.1f} ms" if value < 1 else f"{value:.2f} s"


def equal_time_markdown(rows: Sequence[dict]) -> str:
    """The equal-time table as GitHub Markdown (one line per method)."""
    lines = ["| method | time | PSNR (masked, pixel integral) | FLIP (masked) | path tracing in that time: PSNR | FLIP | spp "
             "| path tracing time for that PSNR |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for row in rows:
        if row["bound"] == "below":
            path = ("faster than 1 spp", "–", "–")
        else:
            prefix = "≥ " if row["bound"] == "above" else ""
            path = (prefix + _cell(row["path_psnr_masked"]), _cell(row["path_flip_masked"], 3),
                    prefix + _cell(row["path_spp"], 0))
        needed = {"below": "≤ " + _seconds(row["equal_psnr_seconds"]), "above": "> ladder",
                  "at_least": "≥ " + _seconds(row["equal_psnr_seconds"])}.get(
            row["equal_psnr_bound"], _seconds(row["equal_psnr_seconds"]))
        psnr = "≥ floor" if row.get("at_floor") else _cell(row["psnr_masked"])
        lines.append(f"| {row['label']} | {_seconds(row['seconds'])} | {psnr} "
                     f"| {_cell(row['flip_masked'], 3)} | {path[0]} | {path[1]} | {path[2]} | {needed} |")
    return "\n".join(lines) + "\n"
