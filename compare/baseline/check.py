"""Regression check: a committed accuracy baseline per scene x method, and a check against it.

The baseline (``reports/thresholds.toml``, written by ``envmap-compare check --update``) holds, for
every case (scene x method, x Fresnel mode where the scene has glass), a warn and a fail level for
each metric, and the settings the values were measured at. The check renders every case at those
settings, scores it against the ray-traced reference and compares.

Metrics and levels
------------------
The metrics are those of :mod:`compare.scoring.metrics` inside the object mask: ``psnr_masked`` and
``ssim_masked`` (higher is better: a value *below* a level trips it), ``flip_masked`` and, for a
case whose reference exceeds 1 (:data:`~compare.baseline.thresholds.HDR_METRICS`), ``hdr_flip_masked``
and ``ev_error_masked`` (lower is better: a value *above* a level trips it). Those two see the
highlights the clipped metrics clip away: HDR-FLIP over the reference's own exposure range sees
their shape, the EV error (stops of light missing or added, unclipped) their energy: a sun's
reflection 10 % too dim moves it by 0.14 EV on ``sun_glossy`` while HDR-FLIP, already near its
maximum on glossy's misplaced highlight, moves by 0.001. A value equal to a level passes; NaN fails.

The levels are one-sided: a score that moves *towards* the reference passes. A score better than
the baseline's mean by more than its warn margin is shown as ``better`` with a note (exit code
unchanged): a method far from the truth can move closer by a bug -- on ``glass_sphere`` the
single-interface refraction scores better with a wrong ``ior = 2.4`` than with the true 1.5 --
so such a jump deserves a look, and a rewrite of the baseline to keep the check tight.

Entries that do not match what is run are *warnings*, not errors: a case rendered without an
entry gives ``no threshold for <case>``, an entry for a scene, method or mode that no longer
exists gives ``<case> no longer exists``; the entries of a method that cannot run on this machine
(the web engines without Chromium: :func:`compare.engine.selection.available_methods`) are not
checked, one warning saying which and why. Running at other settings than the file's is an error
(the values would not be comparable); other versions of the libraries are a note.

The baseline's file format is :mod:`compare.baseline.thresholds`; how its levels are measured,
:mod:`compare.baseline.calibration`.
"""

from __future__ import annotations

import dataclasses
import math
from importlib import metadata
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from envmap_core import methods as registry
from envmap_core.camera import camera_frame
from envmap_core.image_io import write_image
from envmap_core.methods import MethodSpec
from envmap_core.scene import load_scene, with_overrides

from compare import engine
from compare.engine import plans, selection
from compare.engine.progress import progress_bar
from compare.errors import InputError
from compare.scoring import errormaps
from compare.baseline.thresholds import (BETTER, DECIMALS, EXIT_CODES, FAIL, HDR_METRICS, METRICS, NOTE, OK, WARN, CaseKey, Settings,
                         Thresholds, _family, load_thresholds)

__all__ = ["Row", "Problem", "CheckResult", "compare", "format_table", "result_to_json", "VERSIONED", "turned",
           "report_settings", "run_settings", "measure", "measured_methods", "run_check", "load_thresholds"]

# ---------------------------------------------------------------------------- comparison

@dataclass(frozen=True)
class Row:
    """One line of the result table: a case's metric, its value and levels (None without an entry)."""
    key: CaseKey
    metric: str
    value: float
    warn: float | None
    fail: float | None
    status: str                  # OK, BETTER, WARN, FAIL, or "-" without a threshold


@dataclass(frozen=True)
class Problem:
    """A failure, warning or note, one line; ``image`` is the diff image written for a failure."""
    level: str                   # FAIL, WARN or NOTE
    message: str
    key: CaseKey | None = None
    metric: str | None = None
    image: str | None = None


@dataclass(frozen=True)
class CheckResult:
    """What :func:`compare` found: the table's rows and the problems, worst first."""
    rows: tuple[Row, ...]
    problems: tuple[Problem, ...]
    settings: Settings | None = None
    thresholds_path: Path | None = None

    @property
    def status(self) -> str:
        levels = {p.level for p in self.problems}
        return FAIL if FAIL in levels else WARN if WARN in levels else OK

    @property
    def exit_code(self) -> int:
        """0 all pass, 1 warnings only, 2 any failure (idiff's codes)."""
        return EXIT_CODES[self.status]

    def failed_cases(self) -> list[CaseKey]:
        return sorted({p.key for p in self.problems if p.level == FAIL and p.key is not None})


def _format_value(metric: str, value: float | None) -> str:
    if value is None:
        return "-"
    if math.isnan(value) or math.isinf(value):
        return str(value)
    return f"{value:.{DECIMALS[_family(metric)]}f}"


def _unit(metric: str) -> str:
    return " dB" if _family(metric) == "psnr" else ""


def compare(measured: Mapping[CaseKey, Mapping[str, float]], thresholds: Thresholds, *,
            settings: Settings | None = None) -> CheckResult:
    """Compare measured scores with the thresholds; pure (renders nothing, writes nothing).

    Parameters
    ----------
    measured : mapping
        Case -> metric name -> value, for every case that was run (metrics beyond an entry's
        limits are ignored).
    thresholds : Thresholds
        The baseline.
    settings : Settings, optional
        What ``measured`` was run at; differing library versions or variant become notes.

    Returns
    -------
    CheckResult
        A row per case and metric of its entry (of :data:`METRICS` for a case without one); a
        FAIL or WARN problem per level tripped, a WARN ``no threshold for <case>`` per case
        without an entry and ``<case> no longer exists`` per entry not run, and notes.
    """
    rows, problems = [], []
    for key in sorted(measured):
        values = measured[key]
        entry = thresholds.entry(key)
        if entry is None:
            problems.append(Problem(WARN, f"no threshold for {key.id} (add it with `envmap-compare check "
                                          f"--update`)", key))
            rows += [Row(key, m, float(values[m]), None, None, "-") for m in METRICS if m in values]
            continue
        for metric, limit in entry.limits.items():
            if metric not in values:
                problems.append(Problem(WARN, f"{key.id}: {metric} was not measured", key, metric))
                continue
            value = float(values[metric])
            status = limit.status(value)
            if status == OK and limit.better(value):
                status = BETTER
                problems.append(Problem(NOTE, f"{key.id}: {metric} {_format_value(metric, value)}{_unit(metric)} is "
                                              f"better than the baseline's {_format_value(metric, limit.mean)} by more "
                                              f"than the warn margin: an improvement, or a changed method that "
                                              f"happens to score better; rewrite the baseline to keep the check tight",
                                        key, metric))
            rows.append(Row(key, metric, value, limit.warn, limit.fail, status))
            if status in (WARN, FAIL):
                level = limit.fail if status == FAIL else limit.warn
                side = "below" if limit.direction == "min" else "above"
                other = f"warn {_format_value(metric, limit.warn)}" if status == FAIL else \
                    f"fail {_format_value(metric, limit.fail)}"
                problems.append(Problem(status, f"{key.id}: {metric} {_format_value(metric, value)}{_unit(metric)}"
                                                f" {side} the {status} level {_format_value(metric, level)}"
                                                f"{_unit(metric)} ({other})", key, metric))
    for entry in thresholds.entries:
        if entry.key not in measured:
            problems.append(Problem(WARN, f"{entry.key.id} no longer exists (a stale entry: remove it, or "
                                          f"rewrite the file with `envmap-compare check --update`)", entry.key))
    if settings is not None:
        problems += _version_notes(thresholds.settings, settings)
    order = {FAIL: 0, WARN: 1, NOTE: 2}
    problems.sort(key=lambda p: order[p.level])
    return CheckResult(tuple(rows), tuple(problems), settings, thresholds.path)


def _version_notes(baseline: Settings, run: Settings) -> list[Problem]:
    notes = []
    if baseline.variant and run.variant and baseline.variant != run.variant:
        notes.append(Problem(NOTE, f"variant {run.variant}, the baseline was measured with {baseline.variant}"))
    for name, version in sorted(run.versions.items()):
        then = baseline.versions.get(name)
        if then is not None and then != version:
            notes.append(Problem(NOTE, f"{name} {version}, the baseline was measured with {then}"))
    return notes


# ---------------------------------------------------------------------------- output

def format_table(result: CheckResult) -> str:
    """The result as a plain-text table (value / warn / fail / status per case and metric), then one
    line per problem, then the verdict."""
    header = ("scene", "method", "fresnel", "metric", "value", "warn", "fail", "status")
    body = [(r.key.scene, r.key.method, r.key.fresnel or "-", r.metric, _format_value(r.metric, r.value),
             _format_value(r.metric, r.warn), _format_value(r.metric, r.fail),
             r.status.upper() if r.status in (WARN, FAIL) else r.status) for r in result.rows]
    widths = [max(len(row[i]) for row in [header, *body]) for i in range(len(header))]
    numeric = {4, 5, 6}

    def line(cells):
        return "  ".join(c.rjust(w) if i in numeric else c.ljust(w)
                         for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    lines = [line(header), line(["-" * w for w in widths]), *map(line, body), ""]
    for problem in result.problems:
        text = f"{problem.level.upper()}: {problem.message}"
        lines.append(text + (f"; diff: {problem.image}" if problem.image else ""))
    counts = {level: sum(p.level == level for p in result.problems) for level in (FAIL, WARN)}
    verdict = {OK: "ok", WARN: "warnings", FAIL: "FAILED"}[result.status]
    lines.append(f"check {verdict}: {len(result.rows)} values, {counts[FAIL]} failures, {counts[WARN]} warnings"
                 f" (exit {result.exit_code})")
    return "\n".join(lines) + "\n"


def _json_number(value):
    if value is None or math.isfinite(value):
        return value
    return str(value)                     # "nan", "inf": JSON has no such numbers


def result_to_json(result: CheckResult) -> dict:
    """The result as plain JSON-ready data: status, exit code, settings, rows, problems."""
    settings = None
    if result.settings is not None:
        settings = {name: (list(v) if isinstance(v, tuple) else dict(v) if isinstance(v, Mapping) else v)
                    for name, v in dataclasses.asdict(result.settings).items()}
    return {
        "status": result.status, "exit_code": result.exit_code,
        "thresholds": str(result.thresholds_path) if result.thresholds_path else None,
        "settings": settings,
        "rows": [{"case": r.key.id, "scene": r.key.scene, "method": r.key.method, "fresnel": r.key.fresnel,
                  "metric": r.metric, "value": _json_number(r.value), "warn": r.warn, "fail": r.fail,
                  "status": r.status} for r in result.rows],
        "problems": [{"level": p.level, "message": p.message, "case": p.key.id if p.key else None,
                      "metric": p.metric, "image": p.image} for p in result.problems],
    }


# ---------------------------------------------------------------------------- the run

VERSIONED = ("mitsuba", "drjit", "numpy", "scikit-image", "flip-evaluator")


@dataclass(frozen=True)
class _Measured:
    """What one pass over the scenes gave: samples per view, and the images of the first view."""
    samples: dict            # CaseKey -> metric -> [value per view]
    images: dict             # CaseKey -> (reference, image, mask), first view
    max_abs_diff: float      # largest |difference| between repeat renders of a case
    variant: str


def report_settings(quick: bool):
    """The report's settings the check runs at: ``compare.engine.selection.QUICK`` or ``FULL``."""
    return selection.QUICK if quick else selection.FULL


def run_settings(quick: bool, *, variant: str = "", settings=None) -> Settings:
    """The :class:`Settings` of a run at the report's quick or full settings (or ``settings``, a
    ``compare.report.write.ReportSettings``); the reference uses the methods' grid, as in the report."""
    settings = settings or report_settings(quick)
    versions = {}
    for name in VERSIONED:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return Settings(width=settings.width, ss=settings.ss, integrator="deterministic", groundtruth_ss=settings.ss,
                    quick=settings.quick, variant=variant, versions=versions)


def turned(scene, shift_px: tuple[float, float]):
    """``scene`` with its camera turned so that the pixel grid moves by ``shift_px`` (x right, y down,
    in pixels of the image centre): the same view sampled on a shifted grid."""
    if shift_px == (0.0, 0.0):
        return scene
    frame = camera_frame(scene.camera)
    distance = float(np.linalg.norm(np.subtract(scene.camera.target, scene.camera.origin)))
    dx, dy = shift_px
    dir_world = frame.forward + (dx * frame.right - dy * frame.up) / frame.focal
    target = frame.origin + distance * dir_world / np.linalg.norm(dir_world)
    return with_overrides(scene, {"camera.target": [float(v) for v in target]})


def measured_methods(thresholds: Thresholds | None, extra: Sequence[MethodSpec] = ()) -> tuple[MethodSpec, ...]:
    """The methods a run measures: those the baseline names (at their defaults) and ``extra``;
    every registered method when there is no baseline yet."""
    if thresholds is None:
        chosen = [registry.spec(name) for name in registry.names()]
    else:
        names = dict.fromkeys(e.key.method for e in thresholds.entries)
        chosen = [registry.spec(name) for name in names if name in registry.names()]
    for method in extra:
        if method not in chosen:
            chosen.append(method)
    return tuple(chosen)


def measure(scene_paths, settings, methods, *, shifts: Sequence[tuple[float, float]], repeats: int,
             use_cache: bool, progress: bool | None, executor=None, renderers=None,
             cache_dir: str | os.PathLike | None = None) -> _Measured:
    """Render every case on each view of ``shifts`` and score it against that view's reference; the
    first view's cases are rendered ``repeats`` times (their largest difference is recorded) and
    their images kept."""
    views = []
    for path in scene_paths:
        base = selection.resized(load_scene(path), settings.width)
        views += [plans.CheckView(base, turned(base, shift), view) for view, shift in enumerate(shifts)]
    cases = plans.check_cases(views, settings, methods, repeats=repeats,
                              key=lambda base, method, fresnel: CaseKey(base.name, method.label, fresnel))
    with progress_bar(cases, show=progress) as advance:
        results = engine.run_cases(cases, executor=executor, renderers=renderers, use_cache=use_cache,
                                   cache_dir=cache_dir, progress=advance)
    samples, images, first, max_abs_diff, variant = {}, {}, {}, 0.0, ""
    for result in results:
        key, view = result.case.tag
        if not result.ok:
            raise InputError(f"check: case {result.case.id} failed: {result.error}")
        variant = variant or result.reference.get("variant") or ""
        if view == -1:
            max_abs_diff = max(max_abs_diff, float(np.abs(result.image - first[key]).max()))
            continue
        for metric in METRICS:
            if metric in HDR_METRICS and result.reference.get("hdr_flip_exposures") is None:
                continue            # an LDR reference: not held
            samples.setdefault(key, {}).setdefault(metric, []).append(result.scores[metric])
        if view == 0:
            first[key] = result.image
            images[key] = (result.reference_image, result.image, result.mask)
    return _Measured(samples, images, max_abs_diff, variant)


def run_check(thresholds: Thresholds, *, quick: bool = True, out_dir: str | os.PathLike = "reports/check",
              scene_paths: Sequence[str | os.PathLike] | None = None, scenes_dir: str | os.PathLike = "scenes",
              settings=None, use_cache: bool = True, progress: bool | None = None, executor=None,
              renderers=None, methods: Sequence[MethodSpec] = (),
              cache_dir: str | os.PathLike | None = None) -> CheckResult:
    """Render and score every case, compare with ``thresholds``, write a diff image per failing case.

    Parameters
    ----------
    thresholds : Thresholds
        The baseline (:func:`load_thresholds`).
    quick : bool
        Run at ``compare.report.write.QUICK`` (else ``FULL``); must match the baseline's settings.
    out_dir : path
        Receives, per failing case, ``<scene>__<method>[__<fresnel>].diff.png`` (|difference| of
        the scored images, mean of R, G, B, viridis over 0..its maximum) beside ``.test.png`` and
        ``.reference.png``.
    scene_paths : sequence of path, optional
        The scene files (default: every ``*.toml`` in ``scenes_dir``, as the report).
    settings : compare.report.write.ReportSettings, optional
        Other settings than the report's (tests).
    use_cache : bool
        Read and write the ground-truth cache.
    progress : bool, optional
        A tqdm bar on stderr; default: when stderr is a terminal.
    executor, renderers : optional
        As :func:`compare.engine.run.run_cases`.
    methods : sequence of MethodSpec
        Methods to measure besides those the baseline names (e.g. ``--method module:attr``).
    cache_dir : path, optional
        The ground-truth cache folder (default ``$ENVMAP_CACHE`` or ``.cache/groundtruth``).

    Raises
    ------
    InputError
        When the run's settings are not those the baseline was measured at.
    """
    run = run_settings(quick, settings=settings)
    mismatches = thresholds.settings.mismatches(run)
    if mismatches:
        name = thresholds.path.name if thresholds.path else "thresholds"
        hint = "run `envmap-compare check --quick`" if thresholds.settings.quick and not run.quick else \
            "run at the baseline's settings, or rewrite it with `check --update`"
        raise InputError(f"{name}: settings: the baseline was measured at other settings "
                         f"({'; '.join(mismatches)}, baseline vs this run): {hint}")
    paths = selection.scene_files(scene_paths or (), scenes_dir=scenes_dir)
    chosen, unavailable = selection.available_methods(measured_methods(thresholds, methods))
    if unavailable:     # not run here: their entries are not checked (a warning), nor "no longer exist"
        ran_methods = {m.label for m in chosen}
        thresholds = dataclasses.replace(thresholds, entries=tuple(e for e in thresholds.entries
                                                                   if e.key.method in ran_methods))
    measured = measure(paths, settings or report_settings(quick), chosen,
                        shifts=((0.0, 0.0),), repeats=1, use_cache=use_cache, progress=progress,
                        executor=executor, renderers=renderers, cache_dir=cache_dir)
    run = dataclasses.replace(run, variant=measured.variant)
    values = {key: {m: v[0] for m, v in metric_samples.items()} for key, metric_samples in measured.samples.items()}
    if scene_paths:     # a chosen subset: the other scenes' entries are not run, not stale
        ran = {key.scene for key in values}
        thresholds = dataclasses.replace(thresholds, entries=tuple(e for e in thresholds.entries
                                                                   if e.key.scene in ran))
    result = compare(values, thresholds, settings=run)
    skipped = tuple(Problem(WARN, f"{note}; their entries are not checked") for note in unavailable)
    result = dataclasses.replace(result, problems=tuple(p for p in result.problems if p.level == FAIL) + skipped
                                 + tuple(p for p in result.problems if p.level != FAIL))
    return _with_diff_images(result, measured.images, Path(out_dir))


def _with_diff_images(result: CheckResult, images: Mapping, out_dir: Path) -> CheckResult:
    """Write reference, test and |difference| PNGs of every failing case; name the diff in its problems."""
    written = {}
    for key in result.failed_cases():
        if key not in images:
            continue
        reference, image, _ = images[key]
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise InputError(f"{out_dir}: cannot create the output folder ({error.strerror})") from None
        diff = errormaps.abs_difference(reference, image)
        path = out_dir / f"{key.slug}.diff.png"
        errormaps.write_map(path, diff, kind="absdiff", vmax=max(float(diff.max()), 1.0 / 255))
        write_image(out_dir / f"{key.slug}.test.png", image)
        write_image(out_dir / f"{key.slug}.reference.png", reference)
        written[key] = str(path)
    problems = tuple(dataclasses.replace(p, image=written[p.key]) if p.level == FAIL and p.key in written else p
                     for p in result.problems)
    return dataclasses.replace(result, problems=problems)


