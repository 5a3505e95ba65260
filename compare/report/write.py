"""The accuracy report's pages: every cube-map method against the ray-traced reference, with timings.

This module presents; it renders nothing. The report's cases (every method variant timed and
scored against the ground truth, every rung of the path-tracing ladder; :func:`compare.engine.plans.report_cases`)
run on the case engine (:func:`compare.study.write_report` runs them with the sweeps'), and
:func:`write_pages` turns the results into, per scene, PNG images, error maps and charts; then,
once, the summary chart and ``index.html``, ``metrics.json``, ``metrics.csv`` (one row per scene x
method x Fresnel mode) and ``summary.md``. A method's ``timing`` in ``metrics.json`` holds its
prepare (``prepare_s``), cold first frame (``cold_s``) and warm frames apart. The sweeps' results,
when given (:func:`compare.sweeps.page.summaries`), are shown in the page's own "Stability sweeps"
section, in ``metrics.json`` (key ``sweeps``) and in ``summary.md``; their own page is
:func:`compare.sweeps.page.write_sweep_report`'s, in ``sweeps/``. Where the run's wall time went
(:class:`compare.engine.profile.Profile`: by phase and by scene or sweep) is in the page's system
section, in ``metrics.json`` (``system.profile``) and in ``summary.md``. The ceilings, when given
(per scene, each method with fit inputs as configured, fitted and its texel ceiling:
:func:`compare.fit.ceilings.scene_ceilings`), are the page's "Ceilings" table, ``metrics.json``'s
``ceilings`` and a table in ``summary.md``.

Layout of ``out_dir``::

    index.html  metrics.json  metrics.csv  summary.md
    charts/summary.{png,svg}  charts/<scene>.{png,svg}
    <scene>/reference.png  <scene>/<variant>.png  <scene>/<variant>.flip.png  <scene>/<variant>.absdiff.png
    <scene>/linear.js (an HDR scene's linear images, for the viewer's exposure: compare.pages.linear_script)
    <scene>/<variant>.flip.figure.png (map beside its colour bar)  <scene>/{flip,absdiff}.colorbar.png
    sweeps/index.html  sweeps/breaking_points.csv  sweeps/sweeps.json  sweeps/<sweep>.{png,svg,csv}
    .<name>.key beside each image, chart and linear script: the digest it was drawn from (compare.pages.keep)

Scored images: each scene's display transform (:mod:`compare.scoring.display`; the default is
:data:`compare.scoring.metrics.SCORED_IMAGES`), named per scene in ``metrics.json`` (``display``:
``exposure``, ``tonemap``, ``description``) and on the page. A scene whose reference exceeds 1 also
gets HDR-FLIP, over the one exposure range of its reference (``hdr_flip_exposures``, also in the
``groundtruth`` info of each reference). The cube-map methods render on the
same ``ss x ss`` sub-pixel grid as the reference, so that silhouettes are antialiased alike and the
scores measure the lookups, not aliasing; their times are those of these supersampled frames.
Every file is written atomically; nothing is written to stdout.
"""

from __future__ import annotations

import csv
import datetime
import io
import json
import math
import os
import platform
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from envmap_core.files import write_text
from envmap_core.methods import EMULATED_DEVICE, MethodSpec
from envmap_core.scene import Scene, dump_scene, scene_digest

from compare import engine, pages
from compare.engine import timing
from compare.engine.cases import MethodCase, PathCase
from compare.engine.plans import AGREEMENT, CYCLES, TWO_TRANSMISSIONS
from compare.engine.profile import Part, Profile, Recorder
from compare.engine.selection import FULL, QUICK, ReportSettings, scene_has_glass, variant_slug
from compare.errors import InputError
from compare.report import charts, claims
from compare.scoring import display as display_transform
from compare.scoring import errormaps, metrics

__all__ = ["REPORT_SCHEMA", "ReportSettings", "FULL", "QUICK", "prepare_folder", "write_pages",
           "ReportOutcome", "strict_flags"]

REPORT_SCHEMA = 1


def _label(method: MethodSpec, fresnel: str | None) -> str:
    return method.label if fresnel is None else f"{method.label} · fresnel {fresnel}"


# ---------------------------------------------------------------------------- one scene

def _present_scene(scene: Scene, results: Sequence[engine.CaseResult], out_dir: Path,
                   settings: ReportSettings) -> dict[str, Any]:
    """Write one scene's images, error maps and charts from its results; return its entry of ``metrics.json``."""
    folder = out_dir / scene.name
    folder.mkdir(parents=True, exist_ok=True)
    second = {(r.case.tag[2], r.case.tag[3]): r for r in results if r.case.tag[0] == TWO_TRANSMISSIONS}
    against_cycles = {(r.case.tag[2], r.case.tag[3]): r for r in results if r.case.tag[0] == CYCLES}
    # agreement: its own line (write_pages); against Cycles: a column and the ranking
    results = [r for r in results if r.case.tag[0] not in (TWO_TRANSMISSIONS, AGREEMENT, CYCLES)]
    method_results = [r for r in results if isinstance(r.case, MethodCase)]
    reference = _reference_image(method_results or results)
    gt_info = dict((method_results or results)[0].reference) if results else {}
    ladder_gt = next((dict(r.reference) for r in results if isinstance(r.case, PathCase) and r.reference), None)
    gt_info.setdefault("integrator", "deterministic")
    gt_info.setdefault("ss", settings.ss)
    gt_info.setdefault("cached", False)
    gt_info.setdefault("seconds", math.nan)
    mask = next((r.mask for r in results if r.mask is not None), None)
    linear = {}               # the viewer's linear images: key (its item's "linear") -> image
    if reference is not None:
        _write_png(folder / "reference.png", reference)
        linear[f"{scene.name}/reference"] = reference
    # the references' own errors: a masked PSNR at its reference's floor reads "≥ floor"
    floors = {"methods": _finite_or_none(gt_info.get("noise_floor_psnr")),
              "ladder": _finite_or_none((ladder_gt or gt_info).get("noise_floor_psnr"))}
    # the methods' images against the ladder's reference too: the equal-time table and the charts set
    # both against the pixel integral, where a method's grid error counts as path tracing's noise does
    pixel = _pixel_integral(results)
    entries, ladder_entries, rungs, diffs, failures = [], [], [], {}, []
    for result in results:
        case = result.case
        if isinstance(case, MethodCase):
            _, _, method, fresnel = case.tag
            slug, label = variant_slug(method, fresnel), _label(method, fresnel)
        else:
            slug, label = f"path_{case.spp}spp", f"path {case.spp} spp"
        if not result.ok:
            failures.append({"label": label, "slug": slug, "error": result.error})
            continue
        _write_png(folder / f"{slug}.png", result.image)
        linear[f"{scene.name}/{slug}"] = result.image
        own = result.reference_image if result.reference_image is not None else reference   # the ladder's own
        diffs[slug] = (result.flip, errormaps.abs_difference(own, result.image))
        if isinstance(case, MethodCase):
            against = _equal_time_scores(pixel, result, scene)
            against["at_floor"] = metrics.at_floor(against["psnr_masked"], floors["ladder"])
            entries.append({"method": method.name, "params": dict(method.params), "fresnel": fresnel,
                            "label": label, "slug": slug, "seconds": result.seconds, "timing": result.timing,
                            "engine": method.method.is_engine, "device": result.timing.get("device"),
                            **result.scores, TWO_TRANSMISSIONS: _second_scores(second.get((method, fresnel))),
                            CYCLES: _second_scores(against_cycles.get((method, fresnel))),
                            "at_floor": metrics.at_floor(result.scores.get("psnr_masked"), floors["methods"]),
                            "pixel_integral": against})
        else:
            rung = timing.Rung(case.spp, result.seconds, dict(result.scores))
            rungs.append(rung)
            ladder_entries.append({"label": label, "slug": slug, "exclusive": result.timing.get("exclusive"),
                                   **rung.to_dict(),
                                   "at_floor": metrics.at_floor(result.scores.get("psnr_masked"), floors["ladder"])})

    # error maps: FLIP on its fixed 0..1 scale, |difference| on one scale per scene
    vmax = _absdiff_scale([d for _, d in diffs.values()])
    for slug, (flip_map, diff) in diffs.items():
        pages.write_error_map(folder / f"{slug}.flip.png", flip_map, kind="flip")
        pages.write_error_map(folder / f"{slug}.absdiff.png", diff, kind="absdiff", vmax=vmax)
    for entry in entries:           # figures with colour bars, for the cube-map methods
        pages.write_error_figure(folder / f"{entry['slug']}.flip.figure.png", diffs[entry["slug"]][0], kind="flip")
    pages.write_colorbar(folder / "flip.colorbar.png", kind="flip")
    pages.write_colorbar(folder / "absdiff.colorbar.png", kind="absdiff", vmax=vmax)
    if mask is not None:
        _write_png(folder / "mask.png", np.repeat(mask[..., None], 3, -1).astype(np.float32))

    # charts and the equal-time table, against the pixel integral; seconds of an emulated GPU (an engine
    # on SwiftShader) are no GPU's: those rows stay out of both
    timed_here = [e for e in entries if not timing.emulated(e["timing"])]
    charts.plot_scene(out_dir / "charts" / scene.name, scene.name, _against_pixel(timed_here), rungs)
    equal = charts.equal_time_rows(_against_pixel(timed_here), rungs, floor=floors["ladder"])
    width, height = scene.camera.resolution
    entry = {"name": scene.name, "file": str(scene.path), "description": scene.description,
            "digest": scene_digest(scene), "resolution": [width, height], "ss": settings.ss,
            "glass": scene_has_glass(scene), "hdr": bool(reference is not None and metrics.is_hdr(reference)),
            "display": display_transform.to_dict(scene.display),
            "scored_images": metrics.describe_scored_images(scene.display),
            "hdr_flip_exposures": gt_info.get("hdr_flip_exposures"),
            "reference_max": float(np.max(reference)) if reference is not None else math.nan,
            "mask_pixels": int(mask.sum()) if mask is not None else 0,
            "absdiff_scale": vmax, "groundtruth": gt_info, "ladder_groundtruth": ladder_gt, "floors": floors,
            "truth_max_depth": scene.groundtruth.max_depth,
            "methods": entries, "ladder": ladder_entries, "cycles_ranking": _cycles_ranking(entries),
            "failed": failures, "equal_time": equal, "toml": dump_scene(scene)}
    if linear and _ships_linear(entry):
        pages.write_linear(folder / "linear.js", linear)
    return entry


RANK_MARGIN_DB = 1.0   # a method ahead of another by less than this (masked PSNR) is tied with it, not ranked


def _cycles_ranking(entries: Sequence[dict]) -> dict[str, Any] | None:
    """The methods ranked by masked PSNR against Mitsuba and against Cycles (``report --against-cycles``):
    both orders (labels, best first) and ``flips``: each pair of methods ahead of one another by more than
    :data:`RANK_MARGIN_DB` against one truth and behind by more than that against the other (``ahead``,
    ``behind`` and both margins); a reordering within the margin is a tie against one of them (images at
    a reference's floor, whose order is its noise). None without scores against Cycles."""
    scored = [e for e in entries if e.get(CYCLES) and e.get("psnr_masked") is not None
              and math.isfinite(e["psnr_masked"]) and math.isfinite(e[CYCLES].get("psnr_masked", math.nan))]
    if not scored:
        return None
    mitsuba = [e["label"] for e in sorted(scored, key=lambda e: -e["psnr_masked"])]
    blender = [e["label"] for e in sorted(scored, key=lambda e: -e[CYCLES]["psnr_masked"])]
    flips = []
    for i, a in enumerate(scored):
        for b in scored[i + 1:]:
            by_mitsuba = a["psnr_masked"] - b["psnr_masked"]
            by_cycles = a[CYCLES]["psnr_masked"] - b[CYCLES]["psnr_masked"]
            if abs(by_mitsuba) > RANK_MARGIN_DB and abs(by_cycles) > RANK_MARGIN_DB and by_mitsuba * by_cycles < 0:
                ahead, behind = (a, b) if by_mitsuba > 0 else (b, a)
                flips.append({"ahead": ahead["label"], "behind": behind["label"], "mitsuba_db": abs(by_mitsuba),
                              "cycles_db": abs(by_cycles)})
    return {"mitsuba": mitsuba, "cycles": blender, "flips": flips, "margin_db": RANK_MARGIN_DB}


def _ships_linear(entry: dict) -> bool:
    """Whether a scene's viewer gets its linear images (``<scene>/linear.js``) besides the PNGs, from its
    entry of ``metrics.json``: an HDR scene's do (its PNGs clip the highlights the exposure slider should
    bring back), and so do those of a scene displayed otherwise than the PNGs (``display`` not 0 EV,
    clip); an LDR scene's PNGs hold its reference whole, at about half the size."""
    shown = entry["display"]
    default = display_transform.DEFAULT_DISPLAY
    return bool(entry["hdr"]) or (shown["exposure"], shown["tonemap"]) != (default.exposure, default.tonemap)


def _pixel_integral(results: Sequence[engine.CaseResult]) -> tuple | None:
    """The ladder's reference image, mask and HDR-FLIP range (None for an LDR reference) where it is not
    the methods' own (None: it is, or no rung)."""
    methods = next((r for r in results if isinstance(r.case, MethodCase)), None)
    path = next((r for r in results if isinstance(r.case, PathCase) and r.reference_image is not None), None)
    if path is None or methods is None or path.case.reference.key == methods.case.reference.key:
        return None
    recorded = path.reference.get("hdr_flip_exposures")
    return path.reference_image, path.mask, None if recorded is None else metrics.HdrFlipExposures(**recorded)


def _equal_time_scores(pixel: tuple | None, result: engine.CaseResult, scene) -> dict[str, float]:
    """The two scores the equal-time table and charts set against path tracing (``charts.CHART_METRICS``:
    masked PSNR and FLIP), against the ladder's pixel-integral reference where it is not the methods' own
    (``pixel``), else the case's own."""
    if pixel is None or not result.ok or not np.isfinite(result.image).all():
        return {name: result.scores.get(name, math.nan) for name in charts.CHART_METRICS}
    image_true, mask = pixel[0], pixel[1]
    return {"psnr_masked": metrics.psnr(image_true, result.image, mask=mask, display=scene.display),
            "flip_masked": metrics.flip(image_true, result.image, mask=mask, display=scene.display)}


def _against_pixel(entries: Sequence[dict]) -> list[dict]:
    """The method entries with their masked scores against the pixel integral (charts, equal time)."""
    return [dict(e, **e["pixel_integral"]) for e in entries]


def _finite_or_none(value) -> float | None:
    return float(value) if value is not None and math.isfinite(value) else None


def _second_scores(result: engine.CaseResult | None) -> dict[str, float] | None:
    """The masked scores against a second truth, the two-transmission one or Cycles' (None where there
    is none, or it failed)."""
    if result is None or not result.ok:
        return None
    return {k: result.scores[k] for k in ("psnr_masked", "ssim_masked", "flip_masked", "hdr_flip_masked",
                                          "relmse_masked", "ev_error_masked")}


def _reference_image(results: Sequence[engine.CaseResult]) -> np.ndarray | None:
    """The scene's reference image (every result of a scene shares it)."""
    return next((r.reference_image for r in results if r.reference_image is not None), None)


def _absdiff_scale(diffs: Sequence[np.ndarray]) -> float:
    """One |difference| colour scale per scene (:func:`compare.scoring.errormaps.absdiff_scale` of its maps)."""
    return errormaps.absdiff_scale(diffs)


_write_png = pages.write_png


# ---------------------------------------------------------------------------- the whole report

def prepare_folder(out_dir: str | os.PathLike) -> Path:
    """Create the report folder (and ``charts/``) before anything renders; InputError in one line."""
    out_dir = Path(out_dir)
    pages.page_folder(out_dir, "the report folder")
    (out_dir / "charts").mkdir(exist_ok=True)
    return out_dir


def write_pages(scenes: Sequence[Scene], results: Sequence[engine.CaseResult], out_dir: str | os.PathLike, *,
                settings: ReportSettings, started: datetime.datetime, executor: dict[str, Any],
                sweeps: Sequence[dict[str, Any]] = (), failed: Sequence[str] = (),
                notes: Sequence[str] = (), recorder: Recorder | None = None,
                ceilings: Sequence[dict[str, Any]] = (), agreements: dict[str, dict] | None = None) -> "ReportOutcome":
    """Write the report of ``scenes`` from the engine's ``results`` of :func:`compare.engine.plans.report_cases`.

    Per scene its images, error maps and charts; then the summary chart, ``index.html``,
    ``metrics.json``, ``metrics.csv`` and ``summary.md``. ``sweeps`` are sweep summaries
    (:func:`compare.sweeps.page.summaries`) shown in the page's "Stability sweeps" section;
    ``failed`` the one-line errors of every case of the run that failed (scenes' and sweeps');
    ``notes`` one-line remarks shown at the top (e.g. engines unavailable on this machine);
    ``ceilings`` the scenes' ceiling tables (:func:`compare.fit.ceilings.scene_ceilings`, plain data);
    ``agreements`` each scene's line of the two truths (:func:`compare.report.agreement.scene_agreement`,
    or ``{"skipped": why}``), in its entry as ``agreement`` (a flagged scene: in the outcome's ``flagged``);
    ``recorder`` the run's (:class:`compare.engine.profile.Recorder`; default: one started here, so
    the profile covers these pages alone), which gets this stage (``report pages``: each scene's images,
    error maps and charts for its scene, the rest report-wide) and gives the profile written: from its
    start to here, less the writing of the files that hold it (``metrics.json``, ``summary.md``,
    ``index.html``).
    """
    recorder = recorder or Recorder()
    out_dir = prepare_folder(out_dir)
    by_scene: dict[str, list] = {}
    for result in results:
        by_scene.setdefault(result.case.tag[1], []).append(result)
    with recorder.stage("report pages"):
        scene_entries = []
        for scene in scenes:
            with recorder.timed("images and pages", [Part("scene", scene.name)]):
                scene_entries.append(_present_scene(scene, by_scene.get(scene.name, []), out_dir, settings))
                scene_entries[-1]["agreement"] = (agreements or {}).get(scene.name)
        with recorder.timed("images and pages"):
            charts.plot_summary(out_dir / "charts" / "summary",
                                {r["name"]: (_against_pixel([e for e in r["methods"]
                                                             if not timing.emulated(e["timing"])]), _rungs(r))
                                 for r in scene_entries})
            system, checks = _system(results, executor, settings), _checks(scenes, scene_entries)
            table = _csv(scene_entries)
    profile = recorder.profile()
    system["profile"] = profile.to_dict()
    document = {"schema": REPORT_SCHEMA, "generated": started.isoformat(timespec="seconds"),
                "seconds": (datetime.datetime.now(datetime.timezone.utc) - started).total_seconds(),
                "settings": settings.to_dict(), "scored_images": metrics.SCORED_IMAGES,
                "system": system, "checks": checks,
                "scenes": scene_entries, "sweeps": list(sweeps), "ceilings": list(ceilings),
                "failed": list(failed), "notes": list(notes)}
    _write_text(out_dir / "metrics.json", json.dumps(pages.json_safe(document), indent=1, allow_nan=False) + "\n")
    _write_text(out_dir / "metrics.csv", table)
    _write_text(out_dir / "summary.md", _summary_markdown(document))
    _write_text(out_dir / "index.html", _html(document))
    false_claims = tuple(f"{c['claim']}: {c['measured']}" for c in document["checks"] if c["holds"] is False)
    return ReportOutcome(out_dir / "index.html", tuple(failed), false_claims, profile, strict_flags(scene_entries))


def strict_flags(scene_entries: Sequence[dict]) -> tuple[str, ...]:
    """The flagged scenes that fail ``report --strict``, one line each (the agreement and its cause), from
    the scenes' entries (``name`` and ``agreement``, :func:`compare.report.agreement.scene_agreement`): every
    flagged scene but one whose difference its translation declares (``declared``: an open glass sheet),
    which the page and metrics.json show all the same."""
    return tuple(f"{r['name']}: Mitsuba and Cycles disagree ({_agreement_text(r['agreement'])}); likely cause: "
                 f"{r['agreement']['cause']}" for r in scene_entries
                 if (r.get("agreement") or {}).get("flagged") and not r["agreement"].get("declared"))


@dataclass(frozen=True)
class ReportOutcome:
    """Where the report is, which cases failed (one line each: ``case id: error``), which of the
    scenes' claims were false (one line each: the claim and its numbers) and where the wall time
    went (:class:`compare.engine.profile.Profile`; None where nothing measured it)."""
    index: Path
    failed: tuple[str, ...] = ()
    false_claims: tuple[str, ...] = ()
    profile: Profile | None = None
    flagged: tuple[str, ...] = ()          # scenes whose two truths disagree undeclared, one line each (with the cause)

    @property
    def exit_code(self) -> int:
        return 1 if self.failed else 0

    def strict_exit_code(self) -> int:
        """``report --strict``: 1 also when a claim is false or a scene's two truths disagree (beyond what its
        translation declares: :func:`compare.truth.cycles.open_glass`)."""
        return 1 if self.failed or self.false_claims or self.flagged else 0


def _rungs(result: dict) -> list[timing.Rung]:
    names = [f"{m}_masked" for m in metrics.METRIC_NAMES] + list(metrics.METRIC_NAMES)
    return [timing.Rung(r["spp"], r["seconds"], {k: r[k] for k in names}) for r in result["ladder"]]


_write_text = write_text


# ---------------------------------------------------------------------------- system

def _system(results: Sequence[engine.CaseResult], executor: dict, settings: ReportSettings) -> dict[str, Any]:
    """Versions, the machine, the Mitsuba variant, the executor and how the timings were taken."""
    versions = {}
    for package in ("mitsuba", "drjit", "numpy", "scikit-image", "flip-evaluator", "matplotlib", "distributed"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = "not installed"
    variant = next((r.reference.get("variant") for r in results if r.reference.get("variant")), "none")
    parallel = executor.get("kind") != "serial"
    if not parallel:
        timings = "serial: every case in one process, one after the other; nothing else of the run ran meanwhile"
    elif settings.timing == "exclusive":
        timings = ("exclusive: the accuracy cases ran side by side first; then each timed case ran alone on the "
                   "cluster (one at a time, drjit using all of its machine's cores)")
    else:
        timings = "shared: timed cases ran side by side with others, so the timings were measured under load"
    return {"versions": versions, "python": platform.python_version(), "cpu": _cpu_name(),
            "cpu_count": os.cpu_count(), "platform": platform.platform(), "variant": variant,
            "executor": executor, "timings": timings}


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as file:
            for line in file:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


# ---------------------------------------------------------------------------- claims

def _checks(scenes: Sequence[Scene], results: Sequence[dict]) -> list[dict[str, Any]]:
    """Every scene's claims (``[[expect]]``, :mod:`compare.report.claims`) against its measured scores."""
    by_name = {r["name"]: r for r in results}
    return [check for scene in scenes if scene.name in by_name for check in claims.evaluate(scene, by_name[scene.name])]


# ---------------------------------------------------------------------------- CSV and Markdown

_CSV_SCORES = [f"{name}{suffix}" for name in metrics.METRIC_NAMES for suffix in ("", "_masked")]


def _csv(results: Sequence[dict]) -> str:
    """One row per scene x method x Fresnel mode."""
    buffer = io.StringIO()
    columns = ["scene", "method", "fresnel", "width", "height", "ss", "median_s", "prepare_s", "cold_s",
               "frames", *_CSV_SCORES, "display_exposure", "display_tonemap", "equal_time_path_psnr_masked", "equal_time_path_spp", "equal_time_bound",
               "equal_psnr_path_seconds", "equal_psnr_bound", "groundtruth_integrator", "reference_floor_psnr_masked",
               "at_floor", "pixel_integral_psnr_masked", "pixel_integral_floor_psnr_masked", "pixel_integral_at_floor"]
    writer = csv.DictWriter(buffer, columns, lineterminator="\n")
    writer.writeheader()
    for r in results:
        by_label = {row["label"]: row for row in r["equal_time"]}
        for entry in r["methods"]:
            equal = by_label.get(entry["label"], _NO_EQUAL_TIME)
            writer.writerow({"scene": r["name"], "method": entry["method"], "fresnel": entry["fresnel"] or "",
                             "width": r["resolution"][0], "height": r["resolution"][1], "ss": r["ss"],
                             "median_s": entry["timing"]["median_s"], "prepare_s": entry["timing"].get("prepare_s"),
                             "cold_s": entry["timing"]["cold_s"],
                             "frames": entry["timing"]["frames"],
                             **{k: _csv_number(entry[k]) for k in _CSV_SCORES},
                             "display_exposure": r["display"]["exposure"], "display_tonemap": r["display"]["tonemap"],
                             "equal_time_path_psnr_masked": _csv_number(equal["path_psnr_masked"]),
                             "equal_time_path_spp": _csv_number(equal["path_spp"]),
                             "equal_time_bound": equal["bound"] or "",
                             "equal_psnr_path_seconds": _csv_number(equal["equal_psnr_seconds"]),
                             "equal_psnr_bound": equal["equal_psnr_bound"] or "",
                             "groundtruth_integrator": r["groundtruth"]["integrator"],
                             "reference_floor_psnr_masked": _csv_number(r["floors"]["methods"]),
                             "at_floor": int(entry["at_floor"]),
                             "pixel_integral_psnr_masked": _csv_number(entry["pixel_integral"]["psnr_masked"]),
                             "pixel_integral_floor_psnr_masked": _csv_number(r["floors"]["ladder"]),
                             "pixel_integral_at_floor": int(entry["pixel_integral"]["at_floor"])})
    return buffer.getvalue()


#: the equal-time cells of a row left out of the comparison (seconds of an emulated GPU)
_NO_EQUAL_TIME = {"path_psnr_masked": None, "path_spp": None, "bound": "", "equal_psnr_seconds": None,
                  "equal_psnr_bound": ""}


def _agreement_text(line: dict) -> str:
    """A scene's agreement line as one sentence (the page's, the summary's, the flag's)."""
    if "skipped" in line:
        return f"not rendered by Cycles: {line['skipped']}"
    c = line.get("measured")
    if c is None:
        return "not measured"
    if c.get("error"):
        return f"Cycles failed: {c['error']}"
    floors = c["floors"]
    judged = "masked PSNR" if c.get("masked", True) else "PSNR (no object mask)"
    return (f"Mitsuba against Cycles {_f(c['psnr_masked'] if c.get('masked', True) else c['psnr'])} dB {judged}, "
            f"FLIP masked {_f(c['flip_masked'], 4)}"
            + (f", HDR-FLIP masked {_f(c['hdr_flip_masked'], 4)}" if c.get("hdr_flip_masked") is not None else "")
            + f"; floors: Mitsuba {_f(floors['mitsuba'])} dB, Cycles {_f(floors['cycles'])} dB, together "
            f"{_f(floors['combined'])} dB; Cycles {c['spp']} spp x {len(c.get('seeds') or [])} seeds, "
            f"{c['bounces']} bounces (Mitsuba's max_depth {c['max_depth']}), "
            f"{'cached' if c.get('cached') else _ms(c.get('seconds'))}"
            + ("; they agree" if c["agrees"] else "; they disagree" if c["agrees"] is False else "") + ".")


def _ranking_text(ranking: dict) -> str:
    """Whether the methods' ranking holds against Cycles, as one sentence."""
    if not ranking["flips"]:
        return (f"no two methods change places by more than {ranking['margin_db']:g} dB masked PSNR "
                f"({len(ranking['mitsuba'])} images; closer than that they are tied).")
    pairs = "; ".join(f"{f['ahead']} ahead of {f['behind']} by {f['mitsuba_db']:.1f} dB against Mitsuba, behind by "
                      f"{f['cycles_db']:.1f} dB against Cycles" for f in ranking["flips"])
    return f"the ranking changes: {pairs}."


def _csv_number(value) -> str:
    if value is None:
        return ""
    return repr(float(value)) if math.isfinite(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else "nan"


_f = pages.fixed
_MARK = {True: "✔", False: "✘", None: "–"}     # holds, false, not measured
_ms = pages.ms


def _reference_text(info: dict) -> str:
    """'deterministic ss 4', or 'path 1024 spp x 2 seeds (ldsampler)'."""
    if info["integrator"] == "path":
        sampler = f" ({info['sampler']})" if info.get("sampler") else ""
        return f"path {info['spp']} spp x {len(info['seeds'])} seeds{sampler}"
    return f"{info['integrator']} ss {info['ss']}"


def _exposure_text(result: dict) -> str:
    """'-1.92 to 3.78 EV, 6 exposures': a scene's HDR-FLIP range."""
    e = result["hdr_flip_exposures"]
    return f"{e['start']:.2f} to {e['stop']:.2f} EV, {e['count']} exposures"


def _summary_markdown(document: dict) -> str:
    settings, system = document["settings"], document["system"]
    lines = ["# envmap-compare accuracy report", "",
             f"Generated {document['generated']} in {document['seconds']:.0f} s"
             f"{' (--quick)' if settings['quick'] else ''}; Mitsuba {system['versions']['mitsuba']} "
             f"({system['variant']}), {system['cpu']} x {system['cpu_count']}.", "",
             f"Scored images: {document['scored_images']}. Masked = inside the object mask "
             f"(SSIM: mask eroded by {metrics.SSIM_BORDER} px). Times: warm median of {settings['frames']} frames "
             f"at {settings['ss']}x{settings['ss']} sub-pixel samples on a prepared renderer (set-up, the method's "
             f"prepare and the cold first frame after it listed apart). Executor: {_executor_text(system['executor'])}; timings "
             f"{system['timings']}.", "", f"Wall time: {system['profile']['summary']}.", ""]
    lines += [f"Note: {note}" for note in document.get("notes", [])] + ([""] if document.get("notes") else [])
    engines = sorted({e["label"] for r in document["scenes"] for e in r["methods"] if e.get("engine")})
    if engines:
        lines += [f"Engines ({', '.join(engines)}) render whole frames themselves; their times are those of "
                  f"{timing.ENGINE_FRAMES} warm frames after a cold one, and times measured on an emulated GPU "
                  f"(device \"{EMULATED_DEVICE}\") are listed but left out of the equal-time tables and charts.", ""]
    if document.get("failed"):
        lines += ["## Failed cases", ""] + [f"- {line}" for line in document["failed"]] + [""]
    if document["checks"]:
        lines += ["## Claims", "", "From the scene files' `[[expect]]` tables.", ""]
        lines += [f"- {_MARK[c['holds']]} {c['claim']}: {c['measured']}" for c in document["checks"]]
        lines.append("")
    for r in document["scenes"]:
        gt, lg = r["groundtruth"], r.get("ladder_groundtruth") or r["groundtruth"]
        gt_time = "cached" if gt["cached"] else _ms(gt["seconds"])
        floors = r["floors"]
        lines += [f"## {r['name']}", "",
                  f"{r['resolution'][0]}x{r['resolution'][1]}, reference: {_reference_text(gt)} ({gt_time}"
                  + (f"; max_depth {r['truth_max_depth']}, a restricted path set declared by the scene"
                     if r.get("truth_max_depth") else "") + "), "
                  f"floor {_f(floors['methods'])} dB ({gt.get('floor') or 'not measured'})"
                  + (f"; the ladder against the pixel-integral reference, {lg['integrator']} ss {lg['ss']} stratified, "
                     f"floor {_f(floors['ladder'])} dB ({lg.get('floor') or 'not measured'})"
                     if lg.get("key") != gt.get("key") else "")
                  + (f"; HDR (max {r['reference_max']:.3g}): read HDR-FLIP, relMSE and the EV error" if r["hdr"] else ""), "",
                  f"Scored images (PSNR, SSIM, FLIP): {r['scored_images']}."
                  + (f" HDR-FLIP: linear images, the reference's exposure range {_exposure_text(r)}."
                     if r.get("hdr_flip_exposures") else ""), "",
                  f"PSNR masked within {metrics.FLOOR_MARGIN_DB:g} dB of its reference's floor (or above): ≥ floor "
                  "(the measured value in metrics.json).", "",
                  "| method | time | PSNR | PSNR masked | SSIM masked | FLIP masked |"
                  + (" HDR-FLIP masked |" if r.get("hdr_flip_exposures") else "") + " relMSE masked |"
                  + (" EV error masked |" if r["hdr"] else ""),
                  "|---|---:|---:|---:|---:|---:|" + ("---:|" if r.get("hdr_flip_exposures") else "") + "---:|"
                  + ("---:|" if r["hdr"] else "")]
        for e in r["methods"] + r["ladder"]:
            masked = "≥ floor" if e.get("at_floor") else _f(e["psnr_masked"])
            seconds = _ms(e["seconds"]) + (" (CPU emulation)" if timing.emulated(e.get("timing") or {}) else "") \
                + (f" (measured {e['timing'].get('measured')})" if (e.get("timing") or {}).get("cached") else "")
            hdr = f" {_f(e['hdr_flip_masked'], 4)} |" if r.get("hdr_flip_exposures") else ""
            ev = f" {_f(e['ev_error_masked'], 3)} |" if r["hdr"] else ""
            lines.append(f"| {e['label']} | {seconds} | {_f(e['psnr'])} | {masked} "
                         f"| {_f(e['ssim_masked'], 4)} | {_f(e['flip_masked'], 4)} |{hdr} {_f(e['relmse_masked'], 4)} |{ev}")
        lines += ["", "Equal time (every image against the ladder's pixel-integral reference):", "",
                  charts.equal_time_markdown(r["equal_time"])]
        if r.get("agreement") is not None:
            lines += ["", f"Second truth: {_agreement_text(r['agreement'])}"
                      + (f" **Flagged**: likely cause: {r['agreement']['cause']}." if r["agreement"].get("flagged") else "")]
        if r.get("cycles_ranking"):
            lines += ["", "Against Cycles: " + _ranking_text(r["cycles_ranking"])]
    lines += _ceilings_markdown(document.get("ceilings") or [])
    if document["sweeps"]:
        quick = " (quick runs: few points, small images)" if any(s["quick"] for s in document["sweeps"]) else ""
        lines += ["", "## Stability sweeps", "",
                  f"Breaking value: the first value, easy to hard, at which a method fails the sweep's threshold"
                  f"{quick}. Curves: sweeps/index.html.", "",
                  "| sweep | method | failure | breaking value | reading |", "|---|---|---|---:|---|"]
        for s in document["sweeps"]:
            for line in s["lines"]:
                value = "–" if line["breaking_point"] is None else f"{line['breaking_point']:g}"
                lines.append(f"| {s['name']} | {line['label']} | {s['failure']} | {value} | {line['reading']} |")
        lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- ceilings

_CEILING_NOTE = ("as configured: the report's masked PSNR; fitted: its inputs fitted to the truth (Adam, a few steps "
                 "rendered at the quick settings), scored as the report scores; texel ceiling: the cube map's texels "
                 "fitted with the lookup fixed, scored from a camera the fit did not use (the scene's orbited about "
                 "its target), at the quick settings, as configured → fitted")


def _ceiling_rows(ceilings: Sequence[dict]) -> list[dict[str, Any]]:
    """One row per scene x method of the ceiling tables: its cells as text (``–`` where a part does not
    apply, ``failed`` where it could not run)."""
    rows = []
    for table in ceilings:
        for row in table["rows"]:
            fit, texels = row["fit"], row["texels"]
            if "error" in fit:
                fitted, inputs = "failed", fit["error"]
            else:
                fitted = _f(fit["fitted"]) + (f" ({fit['fitted'] - fit['configured']:+.2f})"
                                              if fit["fitted"] is not None and fit["configured"] is not None else "")
                inputs = ", ".join(f"{name} {value}" for name, value in fit["fitted_params"].items())
            if texels is None:
                held, training = "–", ""
            elif "error" in texels:
                held, training = "failed", texels["error"]
            else:
                held = f"{_f(texels['held_out']['configured'])} → {_f(texels['held_out']['texels'])}"
                training = (f"training view {_f(texels['training']['configured'])} → {_f(texels['training']['texels'])}"
                            f"; {texels['width']} px, {texels['steps']} iterations")
            rows.append({"scene": table["scene"], "label": row["label"],
                         "configured": "failed" if "error" in fit else _f(fit["configured"]), "fitted": fitted,
                         "inputs": inputs, "texels": held, "texels_training": training})
    return rows


def _ceilings_markdown(ceilings: Sequence[dict]) -> list[str]:
    rows = _ceiling_rows(ceilings)
    if not rows:
        return []
    lines = ["", "## Ceilings", "", f"Masked PSNR (dB). {_CEILING_NOTE}.", "",
             "| scene | method | as configured | fitted | fitted inputs | texel ceiling, held-out view | training view |",
             "|---|---|---:|---:|---|---:|---|"]
    lines += [f"| {r['scene']} | {r['label']} | {r['configured']} | {r['fitted']} | {r['inputs']} | {r['texels']} "
              f"| {r['texels_training']} |" for r in rows]
    return lines + [""]


# ---------------------------------------------------------------------------- HTML

def _html(document: dict) -> str:
    """The static page (``templates/report.html``): inline CSS and JS, images referenced by relative path."""
    linear_scenes = [r["name"] for r in document["scenes"] if _ships_linear(r)]
    viewer_data = {r["name"]: {"items": _linear_keys(_viewer_items(r), r["name"] in linear_scenes),
                               "width": r["resolution"][0], "height": r["resolution"][1],
                               "display": r["display"]}
                   for r in document["scenes"]}
    title = (f"envmap-compare report ({len(document['scenes'])} scenes"
             + (f", {len(document['sweeps'])} sweeps)" if document["sweeps"] else ")"))
    return pages.render_page(
        "compare.report", "report.html", title=title, script=pages.viewer_script(), ssim_border=metrics.SSIM_BORDER,
        linear_scenes=linear_scenes,
        floor_margin=f"{metrics.FLOOR_MARGIN_DB:g}",
        data=json.dumps(pages.json_safe(viewer_data)).replace("</", "<\\/"), profile=_profile_rows(document["system"]["profile"]),
        ceiling_rows=_ceiling_rows(document.get("ceilings") or []), ceiling_note=_CEILING_NOTE,
        agreement_text=_agreement_text, ranking_text=_ranking_text,
        executor_text=_executor_text(
            document["system"]["executor"]), metric_columns=(("psnr", 2), ("ssim", 4), ("flip", 4), ("hdr_flip", 4),
                                                             ("relmse", 4), ("ev_error", 3)),
        **document)


def _profile_rows(profile: dict) -> dict[str, list[tuple[str, float, float, str]]]:
    """The system section's wall-time tables: (name, seconds, share of the total in %, detail) of each
    phase that took time (``other`` always; the sweeps' detail their own phases) and of each part."""
    total = profile["total_s"] or 1.0
    detail = ", ".join(f"{phase} {seconds:.1f}" for phase, seconds in profile["sweep_phases"].items() if seconds > 0)
    phases = [(phase, seconds, 100 * seconds / total, detail if phase == "sweeps" else "")
              for phase, seconds in profile["phases"].items() if seconds > 0 or phase == "other"]
    parts = [(part, seconds, 100 * seconds / total, "") for part, seconds in profile["by_part"].items()]
    return {"phases": phases, "parts": parts}


def _linear_keys(items: list[dict], linear: bool) -> list[dict]:
    """The viewer's items with their key in the scene's ``linear.js`` (``linear``: its PNG's path less
    ``.png``, as ``_present_scene`` names them; None where the scene ships none)."""
    return [dict(item, linear=item["src"].removesuffix(".png") if linear else None) for item in items]


def _viewer_items(result: dict) -> list[dict]:
    name = result["name"]
    items = [{"label": "reference (Mitsuba)", "src": f"{name}/reference.png", "flip": None, "absdiff": None,
              "kind": "reference", "figure": None}]
    for e in result["methods"]:
        items.append({"label": e["label"], "src": f"{name}/{e['slug']}.png", "flip": f"{name}/{e['slug']}.flip.png",
                      "absdiff": f"{name}/{e['slug']}.absdiff.png", "kind": "method",
                      "psnr_masked": e["psnr_masked"], "flip_masked": e["flip_masked"],
                      "hdr_flip_masked": e["hdr_flip_masked"], "figure": f"{name}/{e['slug']}.flip.figure.png"})
    for e in result["ladder"]:
        items.append({"label": e["label"], "src": f"{name}/{e['slug']}.png", "flip": f"{name}/{e['slug']}.flip.png",
                      "absdiff": f"{name}/{e['slug']}.absdiff.png", "kind": "path",
                      "psnr_masked": e["psnr_masked"], "flip_masked": e["flip_masked"],
                      "hdr_flip_masked": e["hdr_flip_masked"], "figure": None})
    return items


def _executor_text(executor: dict) -> str:
    peaks = sorted((executor.get("peak_memory_bytes") or {}).values())
    memory = f"; peak memory per process {peaks[0] / 2**20:.0f}–{peaks[-1] / 2**20:.0f} MB" if peaks else ""
    if executor.get("kind") == "serial":
        return "serial, in one process" + memory
    where = "a local cluster" if executor.get("local") else f"the Dask scheduler at {executor.get('scheduler')}"
    return f"Dask: {executor.get('workers')} workers on {executor.get('hosts')} host(s), {where}{memory}"


