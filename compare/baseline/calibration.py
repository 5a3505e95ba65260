"""Calibration of the accuracy baseline: every case measured as a user's CI would vary it, levels from the spread.

Calibration
-----------
Both renderers are deterministic, and the check renders one fixed view: what can move a score
between the machine that wrote the baseline and a user's CI is what differs between machines and
installs. The calibration measures what of that can be measured on one machine:

- the number of drjit LLVM worker threads (``THREAD_COUNTS``, set with ``drjit.set_thread_count``):
  every case is rendered at each, the cube-map method *and* its reference (the deterministic
  integrator, re-rendered outside the ground-truth cache for every count but the first), and scored;
- repeat renders of a case (``METHOD_REPEATS``; the largest difference is recorded: 0.0);
- for a scene whose reference is path-traced (rough mirrors), the reference's random stream: every such
  case is also scored against the reference rendered with each seed set of ``REFERENCE_SEED_SETS``.
  Another Mitsuba variant or sampler draws other random numbers, so its reference differs by the
  reference's own noise (measured: rough_spheres' scores against the same spp on ``scalar_rgb``
  moved by up to 0.79 dB PSNR and 0.006 FLIP with every path in its truth, beyond the floors; 0.035 dB
  and 0.0010 FLIP with the one-bounce truth it declares), which these seed sets sample.

Not measured here, and so covered by the floors: the Mitsuba variant (the deterministic integrator
needs a JIT variant, ``llvm_ad_rgb`` or ``cuda_ad_rgb``: ``scalar_rgb`` runs the path tracer only, which
the check does not use), other CPUs (vector width, LLVM version) and other versions of the
dependencies (the file records the versions; another version is a note). The oldest allowed minor
versions against the newest moved no value by more than 4e-4 (``reports/README.md``). From the samples of a
case (mean ``m``, sample standard deviation ``s``, largest deviation from the mean ``d``)::

    warn margin = max(WARN_SIGMAS * s, d, WARN_FLOOR)        # 2 sigma, at least 0.5 dB / 0.005
    fail margin = max(FAIL_SIGMAS * s, d, FAIL_FLOOR)        # 3 sigma, at least 1.0 dB / 0.01
    PSNR, SSIM:  warn = m - warn margin,  fail = m - fail margin
    FLIP:        warn = m + warn margin,  fail = m + fail margin

The earlier calibration turned the camera by sub-pixel offsets and took the spread of the scores
over those views: that measures how a score depends on the view, which no CI run changes, and it let
``room_offset/box_projected`` fall from 35.6 to 23.9 dB before failing. ``shifts`` is kept as an
option (default: the check's view only). PSNR samples above ``PSNR_CAP`` = 10 log10(12 * 255^2) =
58.9 dB, the PSNR of 8-bit quantization error, count as 58.9 dB. The levels are rounded outwards
(looser) to the precision written; a margin is never smaller than the spread actually measured, so
the baseline passes at the settings it was measured at.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
from typing import Iterable, Mapping, Sequence

import drjit as dr
import numpy as np

from envmap_core.methods import MethodSpec
from envmap_core.scene import load_scene

from compare.baseline.check import _format_value, measure, measured_methods, report_settings, run_settings
from compare.engine import selection
from compare.errors import InputError
from compare.scoring.metrics import higher_is_better
from compare.baseline.thresholds import (DECIMALS, FAIL_FLOOR, FAIL_SIGMAS, METRICS, PSNR_CAP, WARN_FLOOR, WARN_SIGMAS,
                         CaseKey, Calibration, Entry, Limit, Settings, Thresholds, _family)

__all__ = ["CALIBRATION_SHIFTS", "SUBPIXEL_SHIFTS", "THREAD_COUNTS", "METHOD_REPEATS", "REFERENCE_SEED_SETS", "limit_from_samples",
           "thresholds_from_samples", "calibrate", "merge_scenes", "format_calibration", "thread_count"]

# views of the calibration: the check's only (x, y pixel turns of the camera; the first must be the check's)
CALIBRATION_SHIFTS = ((0.0, 0.0),)
# the sub-pixel views of the earlier calibration (how a score depends on the view; not what CI varies)
SUBPIXEL_SHIFTS = ((0.0, 0.0), (0.25, 0.0), (0.0, 0.25), (0.25, 0.25), (-0.125, 0.375), (0.375, -0.125))
THREAD_COUNTS = (1, 2, 5)  # drjit LLVM worker threads each case is rendered at (reference and method)
METHOD_REPEATS = 2         # renders per case during calibration (their difference is recorded)
REFERENCE_SEED_SETS = ((2000, 2001), (3000, 3001), (4000, 4001))   # path-traced references: other random streams


@contextlib.contextmanager
def thread_count(threads: int):
    """drjit's LLVM backend with ``threads`` worker threads inside the block (restored after)."""
    before = dr.thread_count()
    dr.set_thread_count(threads)
    try:
        yield
    finally:
        dr.set_thread_count(before)

# ---------------------------------------------------------------------------- calibration

def _round_outwards(value: float, decimals: int, *, down: bool) -> float:
    scale = 10.0 ** decimals
    # round(..., 6) first: 19.5 * 100 must floor to 1950, not to 1949 through a representation error
    return (math.floor if down else math.ceil)(round(value * scale, 6)) / scale


def limit_from_samples(metric: str, samples: Iterable[float], *, warn_sigmas: float = WARN_SIGMAS,
                       fail_sigmas: float = FAIL_SIGMAS, warn_floor: Mapping[str, float] = WARN_FLOOR,
                       fail_floor: Mapping[str, float] = FAIL_FLOOR) -> Limit:
    """The levels of ``metric`` from its calibration ``samples`` (one value per reference render).

    Parameters
    ----------
    metric : str
        A score's name (:func:`compare.scoring.metrics.higher_is_better`), e.g. ``"psnr_masked"``.
    samples : iterable of float
        At least one value; PSNR values above ``PSNR_CAP`` (58.9 dB, the error of 8-bit
        quantization; identical images give inf) count as the cap.

    Returns
    -------
    Limit
        ``mean -/+ max(k sigma, largest deviation, floor)`` (see the module docstring), rounded
        outwards to ``DECIMALS``; ``sigma`` is the sample standard deviation (0 for one sample).

    Raises
    ------
    ValueError
        No samples, an unknown metric, or a NaN sample (an empty mask: nothing to calibrate).
    """
    higher = higher_is_better(metric)          # ValueError for an unknown metric
    family = _family(metric)
    values = np.asarray(list(samples), np.float64)
    if values.size == 0:
        raise ValueError(f"{metric}: no samples")
    if np.isnan(values).any():
        raise ValueError(f"{metric}: NaN sample (empty mask?)")
    if family == "psnr":
        values = np.minimum(values, PSNR_CAP)
    mean = float(values.mean())
    sigma = float(values.std(ddof=1)) if values.size > 1 and np.ptp(values) > 0 else 0.0
    spread = float(np.abs(values - mean).max())
    warn_margin = max(warn_sigmas * sigma, spread, warn_floor[family])
    fail_margin = max(fail_sigmas * sigma, spread, fail_floor[family], warn_margin)
    sign = -1.0 if higher else 1.0
    down = sign < 0
    decimals = DECIMALS[family]
    return Limit(metric, warn=_round_outwards(mean + sign * warn_margin, decimals, down=down),
                 fail=_round_outwards(mean + sign * fail_margin, decimals, down=down),
                 mean=float(f"{mean:.6g}"), sigma=float(f"{sigma:.3g}"))


def thresholds_from_samples(samples: Mapping[CaseKey, Mapping[str, Iterable[float]]], settings: Settings, *,
                            shifts_px: Iterable[tuple[float, float]] = (), method_repeats: int = 0,
                            method_max_abs_diff: float = 0.0, metrics: Iterable[str] = METRICS,
                            thread_counts: Iterable[int] = (),
                            reference_seeds: Iterable[Iterable[int]] = ()) -> Thresholds:
    """Thresholds for every case of ``samples`` (case -> metric -> calibration values).

    A metric that has no value for a case (NaN: masked SSIM of objects smaller than its 5-px border at
    the quick resolution, say) gets no level there; the case's other metrics do.
    """
    metrics = tuple(metrics)
    # a metric absent for a case (HDR-FLIP of an LDR reference) or NaN there gets no level
    entries = tuple(Entry(key, {m: limit_from_samples(m, samples[key][m]) for m in metrics
                                if m in samples[key] and not any(math.isnan(v) for v in samples[key][m])})
                    for key in sorted(samples))
    calibration = Calibration(
        shifts_px=tuple((float(x), float(y)) for x, y in shifts_px), method_repeats=method_repeats,
        method_max_abs_diff=float(method_max_abs_diff), thread_counts=tuple(int(t) for t in thread_counts),
        reference_seeds=tuple(tuple(int(seed) for seed in seeds) for seeds in reference_seeds),
        **_sigma_stats(entries, metrics))
    return Thresholds(settings, entries, calibration)


def _sigma_stats(entries: Sequence[Entry], metrics: Iterable[str]) -> dict:
    """The calibration's ``sigma_max`` and ``sigma_median`` over ``entries``, per metric."""
    sigmas = {m: [e.limits[m].sigma for e in entries if m in e.limits] for m in metrics}
    return {"sigma_max": {m: float(f"{max(v):.3g}") for m, v in sigmas.items() if v},
            "sigma_median": {m: float(f"{float(np.median(v)):.3g}") for m, v in sigmas.items() if v}}


def merge_scenes(baseline: Thresholds, update: Thresholds, *, methods: Iterable[str] | None = None) -> Thresholds:
    """``baseline`` with the entries ``update`` measured put in: every entry of each scene ``update``
    measured is replaced by ``update``'s (a restricted ``check --update SCENE...``: the other scenes keep
    their levels), or with ``methods`` (names: ``check --update --method M``) only those methods'
    entries on those scenes, the other methods' kept. The calibration record is ``update``'s, its sigma
    figures over the merged entries.

    Raises
    ------
    InputError
        When the two were measured at other settings (their levels would not be comparable).
    """
    mismatches = baseline.settings.mismatches(update.settings)
    if mismatches:
        name = baseline.path.name if baseline.path else "thresholds"
        raise InputError(f"{name}: settings: the baseline was measured at other settings ({'; '.join(mismatches)}, "
                         f"baseline vs this run): rewrite it whole with `check --update` and no scene")
    measured = {e.key.scene for e in update.entries}
    chosen = None if methods is None else set(methods)

    def replaced(entry: Entry) -> bool:
        return entry.key.scene in measured and (chosen is None or entry.key.method in chosen)

    entries = tuple(sorted([e for e in baseline.entries if not replaced(e)] + list(update.entries),
                           key=lambda e: e.key))
    calibration = dataclasses.replace(update.calibration, **_sigma_stats(entries, METRICS))
    return Thresholds(update.settings, entries, calibration, baseline.path)


def calibrate(*, quick: bool = True, scene_paths: Sequence[str | os.PathLike] | None = None,
              scenes_dir: str | os.PathLike = "scenes", settings=None, use_cache: bool = True,
              shifts: Sequence[tuple[float, float]] = CALIBRATION_SHIFTS,
              thread_counts: Sequence[int] = THREAD_COUNTS, progress: bool | None = None,
              executor=None, renderers=None, methods: Sequence[MethodSpec] | None = None,
              reference_seeds: Sequence[Sequence[int]] = REFERENCE_SEED_SETS,
              cache_dir: str | os.PathLike | None = None) -> Thresholds:
    """Measure every case at each of ``thread_counts`` (and each view of ``shifts``); levels from the spread.

    The first thread count's pass reads the references through the ground-truth cache (and runs on
    ``executor``); every other pass runs in this process with drjit set to that many threads and
    renders its references afresh, without the engines (:attr:`~envmap_core.methods.Method.is_engine`:
    they render in Chromium, whatever drjit's threads). The first view's renders of the first pass are repeated
    ``METHOD_REPEATS`` times and the largest difference recorded (0 for the deterministic renderer).
    Then the scenes with a path-traced reference are measured once more per seed set of
    ``reference_seeds`` (through the cache, on ``executor``). The levels are :func:`limit_from_samples`
    of all the scores of a case. Other parameters as :func:`run_check`.
    """
    shifts = tuple((float(x), float(y)) for x, y in shifts)
    if not shifts or shifts[0] != (0.0, 0.0):
        raise ValueError(f"the first shift must be (0, 0), the view the check renders; got {shifts[:1]}")
    if not thread_counts or any(int(t) < 1 for t in thread_counts):
        raise ValueError(f"thread counts must be >= 1, got {tuple(thread_counts)}")
    run = run_settings(quick, settings=settings)
    paths = selection.scene_files(scene_paths or (), scenes_dir=scenes_dir)
    chosen = tuple(methods) if methods is not None else measured_methods(None)
    base = settings or report_settings(quick)
    samples: dict = {}
    max_abs_diff, variant = 0.0, ""

    def add(measured):
        for key, metric_samples in measured.samples.items():
            for metric, values in metric_samples.items():
                samples.setdefault(key, {}).setdefault(metric, []).extend(values)

    for k, threads in enumerate(thread_counts):
        # an engine renders in its own process (Chromium), not on drjit's threads: measured at the first count
        on_drjit = chosen if k == 0 else tuple(m for m in chosen if not m.method.is_engine)
        if not on_drjit:
            continue
        with thread_count(int(threads)):
            measured = measure(paths, base, on_drjit, shifts=shifts,
                               repeats=METHOD_REPEATS if k == 0 else 1, use_cache=use_cache and k == 0,
                               progress=progress, executor=executor if k == 0 else None, renderers=renderers,
                               cache_dir=cache_dir)
        max_abs_diff, variant = max(max_abs_diff, measured.max_abs_diff), variant or measured.variant
        add(measured)
    rough = [p for p in paths if selection.has_rough_surfaces(load_scene(p))]
    seed_sets = tuple(tuple(int(seed) for seed in seeds) for seeds in reference_seeds) if rough else ()
    for seeds in seed_sets:
        add(measure(rough, dataclasses.replace(base, reference_seeds=seeds), chosen, shifts=shifts[:1], repeats=1,
                    use_cache=use_cache, progress=progress, executor=executor, renderers=renderers,
                    cache_dir=cache_dir))
    return thresholds_from_samples(samples, dataclasses.replace(run, variant=variant),
                                   shifts_px=shifts, method_repeats=METHOD_REPEATS,
                                   method_max_abs_diff=max_abs_diff, thread_counts=thread_counts,
                                   reference_seeds=seed_sets)


def format_calibration(thresholds: Thresholds) -> str:
    """The calibration as a plain-text table: mean, sigma and the two levels per case and metric."""
    header = ("case", "metric", "mean", "sigma", "warn", "fail")
    body = [(e.key.id, m, _format_value(m, limit.mean), f"{limit.sigma:.2g}" if limit.sigma is not None else "-",
             _format_value(m, limit.warn), _format_value(m, limit.fail))
            for e in sorted(thresholds.entries, key=lambda e: e.key) for m, limit in e.limits.items()]
    widths = [max(len(row[i]) for row in [header, *body]) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths))).rstrip()
             for row in [header, tuple("-" * w for w in widths), *body]]
    c = thresholds.calibration
    threads = f" at {', '.join(map(str, c.thread_counts))} drjit threads" if c.thread_counts else ""
    lines += ["", f"{len(c.shifts_px)} views (camera turned by {', '.join(f'({x:g}, {y:g})' for x, y in c.shifts_px)}"
                  f" px){threads}; {c.method_repeats} renders per case, largest difference between them "
                  f"{c.method_max_abs_diff:g}"]
    return "\n".join(lines) + "\n"

