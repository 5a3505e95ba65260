"""The sweep report: failure curves, breaking points, JSON and CSV, and an HTML page.

For each :class:`~compare.sweeps.sweep.SweepResult` a failure curve (the failure metric against the swept
parameter, one line per method and Fresnel mode, the threshold as a dashed line, each line's
breaking point ringed and labelled), then one page listing every sweep. Layout of ``out_dir``::

    index.html             the page: a breaking-point table, then one section per sweep
    breaking_points.csv    one row per sweep x line: the breaking point (empty: never breaks)
    sweeps.json            everything: each sweep's settings, rows and breaking points
    <sweep>.png, .svg      the failure curve
    <sweep>.csv            one row per point x line, every score

A sweep whose values decrease (a room shrinking) is drawn with its x axis reversed, so that every
curve reads from easy (left) to hard (right). Scores that are +-Inf (identical images: PSNR Inf)
are drawn at the top of the axis and written as null in JSON, ``inf`` in CSV; so are PSNRs more
than 50 dB above the threshold (the axis stops there, so that the threshold region stays legible).
NaN (nothing to score, or a non-finite image) is a gap in the curve, null / ``nan``. A sweep with
``axis = "points"`` places its values evenly, labelled with the values. The page uses the accuracy
report's stylesheet and links back to it (``report_link``: ``../latest/index.html`` by default,
``../index.html`` inside the accuracy report). Figures use matplotlib's object API (no pyplot
state); every file is written atomically.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from matplotlib.figure import Figure

from envmap_core.files import write_atomic, write_text
from envmap_core.scene import dump_scene

from compare import pages
from compare.errors import InputError
from compare.scoring import metrics
from compare.sweeps.sweep import SweepResult

__all__ = ["write_sweep_report", "summaries", "plot_failure_curve", "breaking_point_rows", "reference_floor_min",
           "reference_kinds",
           "sweep_document", "ROW_FIELDS"]

ROW_FIELDS = ("index", "value", "scene_value", "method", "fresnel", "label", "psnr", "ssim", "flip", "hdr_flip",
              "relmse", "ev_error", "psnr_masked", "ssim_masked", "flip_masked", "hdr_flip_masked", "relmse_masked",
              "ev_error_masked", "failed", "nonfinite",
              "nonfinite_reference", "mask_pixels", "seconds", "reference_integrator",
              "reference_floor_psnr_masked", "at_floor")
_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive")
_MARKERS = ("o", "s", "D", "^", "v", "P", "X", "*")
_PSNR_SPAN = 50.0    # dB above the threshold where the PSNR axis stops
_AXIS_LABELS = {"psnr": "PSNR (dB)", "ssim": "SSIM", "flip": "FLIP", "hdr_flip": "HDR-FLIP", "relmse": "relMSE",
                "ev_error": "EV error (stops)"}


# ---------------------------------------------------------------------------- the curve

def plot_failure_curve(result: SweepResult, path_stem: str | Path) -> None:
    """Write the failure curve as ``<path_stem>.png`` and ``.svg``, unless they were drawn from the same
    curves by the same code (:func:`compare.pages.keep`)."""
    sweep, failure = result.sweep, result.sweep.failure
    drawn = [sweep.name, result.quick, failure.describe(), failure.metric, failure.threshold, failure.masked,
             sweep.scale, sweep.axis_label, list(sweep.values),
             [[label, *result.curve(label), result.breaking.get(label)] for label in result.labels]]
    pages.keep([f"{path_stem}{suffix}" for suffix in (".png", ".svg")], ("failure curve", drawn),
               lambda: _plot_failure_curve(result, path_stem))


def _plot_failure_curve(result: SweepResult, path_stem: str | Path) -> None:
    sweep, failure = result.sweep, result.sweep.failure
    figure = Figure(figsize=(7.2, 4.2), dpi=110, layout="constrained")
    ax = figure.add_subplot()
    finite = [s for label in result.labels for s in result.curve(label)[1] if math.isfinite(s)]
    if failure.metric == "psnr":
        finite = [min(s, failure.threshold + _PSNR_SPAN) for s in finite]
    low = min(finite + [failure.threshold])
    high = max(finite + [failure.threshold])
    pad = 0.08 * (high - low or 1.0)
    top, bottom = high + pad, low - pad
    for k, label in enumerate(result.labels):
        values, scores = result.curve(label)
        shown = [top if s >= top - pad else bottom if s == -math.inf else s for s in scores]
        if sweep.scale == "points":
            values = list(range(len(values)))
        colour, marker = _COLOURS[k % len(_COLOURS)], _MARKERS[k % len(_MARKERS)]
        ax.plot(values, shown, color=colour, marker=marker, markersize=4.5, linewidth=1.6, label=label)
        broken = result.breaking.get(label)
        if broken is not None:
            at = result.curve(label)[0].index(broken)
            score = shown[at] if math.isfinite(shown[at]) else bottom
            ax.plot([values[at]], [score], linestyle="none", marker="o", markersize=11, markerfacecolor="none",
                    markeredgecolor=colour, markeredgewidth=1.8)
            ax.annotate(f"{broken:g}", (values[at], score), textcoords="offset points", xytext=(6, -13 - 11 * k),
                        color=colour, fontsize=8)
    ax.axhline(failure.threshold, color="tab:red", linestyle="--", linewidth=1.2,
               label=f"failure: {failure.describe()}")
    ax.set_ylim(bottom, top)
    if sweep.scale == "log":
        ax.set_xscale("log")
    if sweep.scale == "points":
        shown_values = result.curve(result.labels[0])[0]
        ax.set_xticks(range(len(shown_values)), [f"{v:g}" for v in shown_values], fontsize=8)
    elif len(sweep.values) > 1 and sweep.values[-1] < sweep.values[0]:
        ax.invert_xaxis()
    ax.set_xlabel(sweep.axis_label)
    ax.set_ylabel(("masked " if failure.masked else "") + _AXIS_LABELS[failure.metric])
    ax.set_title(f"{sweep.name}{' (quick)' if result.quick else ''}", fontsize=11)
    ax.grid(True, color="#dddddd", linewidth=0.6)
    ax.legend(fontsize=8, loc="best")
    for suffix in (".png", ".svg"):
        write_atomic(Path(f"{path_stem}{suffix}"), lambda temporary: figure.savefig(temporary))


# ---------------------------------------------------------------------------- tables

def breaking_point_rows(results: Sequence[SweepResult]) -> list[dict]:
    """One dict per sweep x line: ``sweep``, ``line``, ``parameter``, ``failure``, ``breaking_point``
    (None: never fails), ``last_value``, ``worst`` (the line's worst score), ``reference_floor_min``
    (the lowest floor of the sweep's references, masked PSNR dB; None: not measured) and ``unresolved``
    (a PSNR threshold within :data:`compare.scoring.metrics.FLOOR_MARGIN_DB` of that floor, or above it: the
    references cannot tell a pass from a failure there)."""
    rows = []
    for result in results:
        failure = result.sweep.failure
        floor = reference_floor_min(result)
        unresolved = failure.metric == "psnr" and floor is not None and metrics.at_floor(failure.threshold, floor)
        for label in result.labels:
            values, scores = result.curve(label)
            finite = [s for s in scores if not math.isnan(s)]
            worst = (min(finite) if failure.higher_is_better else max(finite)) if finite else math.nan
            rows.append({"sweep": result.sweep.name, "line": label, "parameter": result.sweep.axis_label,
                         "failure": failure.describe(), "breaking_point": result.breaking[label],
                         "first_value": values[0], "last_value": values[-1], "worst": worst,
                         "reference_floor_min": floor, "unresolved": unresolved,
                         "reference_floors": {k["integrator"]: k["floor_min"] for k in reference_kinds(result)}})
    return rows


def reference_floor_min(result: SweepResult) -> float | None:
    """The lowest measured floor of the sweep's references (masked PSNR, dB), or None; over every
    kind of reference the sweep uses (:func:`reference_kinds` gives each kind's own)."""
    floors = [kind["floor_min"] for kind in reference_kinds(result) if kind["floor_min"] is not None]
    return min(floors) if floors else None


def reference_kinds(result: SweepResult) -> list[dict[str, Any]]:
    """The kinds of reference a sweep's points use, in sweep order: one dict per (integrator, how
    its floor was measured) with ``integrator``, ``floor`` (how; None: not measured), ``points``
    (the sweep values that use it) and ``floor_min`` (its lowest masked-PSNR floor, dB; None: not
    measured). The roughness sweep, e.g., has two: r = 0 on the deterministic grid reference, the
    other points path-traced."""
    kinds: dict[tuple, dict[str, Any]] = {}
    for value, row in _point_rows(result).items():
        how = row.get("reference_floor") or None
        kind = kinds.setdefault((_point_integrator(row), how), {
            "integrator": _point_integrator(row), "floor": how, "points": [], "floor_min": None})
        kind["points"].append(value)
        floor = row.get("reference_floor_psnr_masked")
        if floor is not None and math.isfinite(floor):
            kind["floor_min"] = floor if kind["floor_min"] is None else min(kind["floor_min"], floor)
    return list(kinds.values())


def _point_rows(result: SweepResult) -> dict:
    """The first row of each sweep value (every line at one value is scored against one reference)."""
    rows: dict = {}
    for row in result.rows:
        rows.setdefault(row["value"], row)
    return rows


def _point_integrator(row: dict) -> str:
    return row.get("reference_integrator") or "deterministic"


def sweep_document(result: SweepResult) -> dict:
    """Everything about one sweep run, JSON-ready (non-finite numbers as null)."""
    sweep = result.sweep
    settings = sweep.settings(result.quick)
    return pages.json_safe({
        "name": sweep.name, "description": sweep.description, "file": sweep.path.name,
        "scene": sweep.scene.path.name, "parameter": sweep.parameter, "relative_to": sweep.relative_to,
        "axis_label": sweep.axis_label, "values": [r for r in dict.fromkeys(r["value"] for r in result.rows)],
        "lines": [{"method": m.name, "params": dict(m.params), "fresnel": f} for m, f in sweep.lines],
        "failure": {"metric": sweep.failure.metric, "masked": sweep.failure.masked,
                    "threshold": sweep.failure.threshold, "key": sweep.failure.key},
        "groundtruth": {"scene": sweep.groundtruth.scene, "geometry": sweep.groundtruth.geometry,
                        "integrator": _integrator(result), "floor_min_psnr_masked": reference_floor_min(result),
                        "kinds": reference_kinds(result)},
        "settings": {"quick": result.quick, "resolution": settings.resolution, "ss": settings.ss},
        "reference_seconds": result.reference_seconds,
        "breaking_points": result.breaking, "rows": list(result.rows),
        "base_scene_toml": dump_scene(sweep.scene)})


def _csv_text(rows: Sequence[dict], fields: Sequence[str]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(fields), lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _csv_value(row.get(k)) for k in fields})
    return buffer.getvalue()


def _csv_value(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "nan" if math.isnan(value) else "inf" if value == math.inf else "-inf" if value == -math.inf \
            else f"{value:.6g}"
    return str(value)


# ---------------------------------------------------------------------------- the page

def summaries(results: Sequence[SweepResult]) -> list[dict[str, Any]]:
    """Each sweep's summary (the report's ``metrics.json`` key ``sweeps``, its page section and
    ``summary.md``): what was swept and every line's breaking point, as plain data."""
    entries = []
    for result in results:
        sweep = result.sweep
        rows = breaking_point_rows([result])
        lines = []
        for (method, fresnel), row in zip(sweep.lines, rows):
            values = result.curve(row["line"])[0]
            lines.append({"label": row["line"], "method": method.name, "params": dict(method.params),
                          "fresnel": fresnel,
                          "breaking_point": row["breaking_point"], "first_value": row["first_value"],
                          "last_value": row["last_value"], "worst": row["worst"],
                          "reference_floor_min": row["reference_floor_min"], "unresolved": row["unresolved"],
                          "reading": _reading(row, values, sweep.failure.metric)})
        entries.append({"name": sweep.name, "file": sweep.path.name, "description": sweep.description,
                        "parameter": sweep.parameter, "axis_label": sweep.axis_label,
                        "failure": sweep.failure.describe(), "quick": result.quick,
                        "points": len(dict.fromkeys(r["value"] for r in result.rows)),
                        "curve": f"sweeps/{sweep.name}.png", "lines": lines})
    return entries


def _reading(row: dict, values: Sequence, metric: str) -> str:
    """One line on a breaking point: the last value run at which the line passes, the first at which it
    fails, and its worst score."""
    unit = " dB" if metric == "psnr" else ""
    worst = "no score" if row["worst"] is None or not math.isfinite(row["worst"]) else f"{row['worst']:.3g}{unit}"
    broken = row["breaking_point"]
    caveat = (f"; not resolved: the threshold is within {metrics.FLOOR_MARGIN_DB:g} dB of the reference's floor, "
              f"{row['reference_floor_min']:.1f} dB" if row.get("unresolved") else "")
    if broken is None:
        return f"holds over the whole range, {row['first_value']:g} to {row['last_value']:g} (worst {worst}{caveat})"
    at = values.index(broken)
    if at == 0:
        return f"fails from the first value, {broken:g} (worst {worst}{caveat})"
    return f"passes at {values[at - 1]:g}, fails at the next value, {broken:g} (worst {worst}{caveat})"


def write_sweep_report(results: Sequence[SweepResult], out_dir: str | Path, *,
                       report_link: str = "../latest/index.html") -> Path:
    """Write curves, tables and the page for ``results`` into ``out_dir``; return the page's path.

    ``report_link`` is the accuracy report's page, relative to ``out_dir`` (the page's first link).

    Raises
    ------
    InputError
        When ``out_dir`` cannot be created.
    """
    out_dir = pages.page_folder(out_dir, "the sweep report folder")
    for result in results:
        plot_failure_curve(result, out_dir / result.sweep.name)
        _write_text(out_dir / f"{result.sweep.name}.csv", _csv_text(result.rows, ROW_FIELDS))
    table = breaking_point_rows(results)
    _write_text(out_dir / "breaking_points.csv", _csv_text(table, list(table[0]) if table else ["sweep"]))
    document = {"schema": 1, "sweeps": [sweep_document(r) for r in results]}
    _write_text(out_dir / "sweeps.json", json.dumps(document, indent=1, allow_nan=False) + "\n")
    _write_text(out_dir / "index.html", _page(results, table, report_link))
    return out_dir / "index.html"


_write_text = write_text


def _page(results: Sequence[SweepResult], table: Sequence[dict], report_link: str) -> str:
    """The sweep page (``templates/sweeps.html``)."""
    nonfinite = sum(row["nonfinite"] + row["nonfinite_reference"] for r in results for row in r.rows)
    failed = [f"{r.sweep.name} {row['label']} at {row['value']:g}: {row['error']}" for r in results for row in r.rows
              if row.get("error")]
    return pages.render_page("compare.sweeps", "sweeps.html", title=f"envmap-compare sweeps ({len(results)})", table=table,
                             report_link=report_link, nonfinite=nonfinite, failed=failed,
                             floor_margin=metrics.FLOOR_MARGIN_DB,
                             quick=any(r.quick for r in results), sections=[_section(r) for r in results])


def _section(result: SweepResult) -> dict:
    """What the template shows of one sweep: its settings and the score table (value x line)."""
    sweep = result.sweep
    settings = sweep.settings(result.quick)
    width, height = settings.resolution or sweep.scene.camera.resolution
    rows = []
    for value in dict.fromkeys(r["value"] for r in result.rows):
        cells, floor, kind = [], None, None
        for label in result.labels:
            row = next(r for r in result.rows if r["value"] == value and r["label"] == label)
            cells.append({"score": row[sweep.failure.key], "failed": row["failed"],
                          "at_floor": row.get("at_floor") and sweep.failure.key == "psnr_masked"})
            floor = row.get("reference_floor_psnr_masked")
            kind = {"integrator": _point_integrator(row), "floor_how": row.get("reference_floor") or None}
        rows.append({"value": value, "cells": cells, "floor": floor, **kind})
    return {"name": sweep.name, "description": sweep.description, "file": sweep.path.name,
            "scene": sweep.scene.path.name, "parameter": sweep.parameter, "relative_to": sweep.relative_to,
            "width": width, "height": height, "ss": settings.ss, "geometry": sweep.groundtruth.geometry,
            "reference": "the base scene, once" if sweep.groundtruth.scene == "base" else "every point",
            "integrator": _integrator(result), "kinds": reference_kinds(result),
            "floor_margin": metrics.FLOOR_MARGIN_DB,
            "reference_seconds": result.reference_seconds, "failure": sweep.failure.describe(),
            "axis_label": sweep.axis_label, "labels": list(result.labels), "rows": rows}




def _integrator(result: SweepResult) -> str:
    """The references' Mitsuba integrator ("deterministic", "path"; both, joined, if points differ)."""
    found = list(dict.fromkeys(_point_integrator(r) for r in result.rows))
    return " / ".join(found) if found else "deterministic"
