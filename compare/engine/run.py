"""The case engine: references, renders, scores and timings of a list of cases, on any executor.

The report, the sweeps and the check declare what they measure; :mod:`compare.engine.plans` turns
that into a list of cases (:mod:`compare.engine.cases`: ``MethodCase | PathCase``, each scored
against a ``GridReference | PixelIntegral | PathReference``), :func:`run_cases` runs them and
the presenters read the :class:`~compare.engine.cases.CaseResult` objects; none of them renders
or scores itself. :func:`run_parts` runs several such lists in one run (a parallel executor stays
busy) and hands back each list's results.

Pipeline
--------
1. Every distinct reference is rendered once (Mitsuba through the ground-truth cache,
   :mod:`compare.truth.cache`: the deterministic integrator on a grid, its jittered renders for
   a pixel integral, or the path tracer's seeds; Cycles' seeds for a
   :class:`~compare.engine.cases.CyclesReference`, and an agreement case's other truth), in
   parallel on a parallel executor. A reference
   whose maximum exceeds 1 gets its HDR-FLIP exposure range here, from itself alone
   (``info["hdr_flip_exposures"]``, :func:`compare.scoring.metrics.hdr_flip_exposures`): every case
   scored against it uses that range, so no test image moves its own.
2. Every timed case runs, on a parallel executor one at a time (:meth:`Executor.map` with
   ``exclusive=True``: nothing else of the run is running then), unless the run's timing policy is
   ``"shared"``; a result's ``timing["exclusive"]`` says which.
3. Every untimed case runs, in parallel. After the timed ones, so that a timed case's cold frame
   is not warmed by an untimed render of the same image (a glass scene's method against its
   two-transmission truth renders the very frame the timed case times: before, an engine's page
   already held the scene and drjit's kernels were already compiled when the timed case began).

Each stage is measured in the parent and each task reports its own seconds by phase (a reference's
render and its floor, a case's image and its scores) to the run's
:class:`~compare.engine.profile.Recorder`, which adds them up into a wall-time profile.

A case that raises is run once more; a case that fails twice (or whose worker died twice) comes
back with ``error`` set to a one-line message and no image, and the run goes on.

An engine method (:attr:`envmap_core.methods.Method.is_engine`) runs through the same
:class:`~envmap_core.render.Renderer` (its ``frame`` hook), is scored on the same object mask as every
method (the reference's) and timed with fewer warm frames (:data:`compare.engine.timing.ENGINE_FRAMES`);
its own stages and device are in ``timing["engine"]`` and ``timing["device"]``.

Timing of a cube-map case (:func:`compare.engine.timing.time_frames`): a
:class:`~envmap_core.render.Renderer` is set up once (``setup_s``: mesh and texture upload); the
method's ``prepare`` is timed with envmap_core's process-wide caches cleared first
(:func:`envmap_core.render.clear_prepare_caches`: ``prepare_s``, a bake, a probe capture, a
thickness cast, the same in whatever order the cases run, on whichever worker); then one cold
frame (``cold_s``: kernel compilation, no prepare) and ``frames`` warm frames; ``seconds`` is the
warm median. A path-tracing case: an untimed warm-up (one pass of each pass size the render uses,
:func:`compare.truth.groundtruth.pass_counts`), then the timed render (``seconds``: the whole call,
Mitsuba's scene construction included).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from envmap_core.render import Renderer, clear_prepare_caches
from envmap_core.scene import Scene

from compare.engine import case_cache as case_cache_module
from compare.engine import timing as frame_timing
from compare.engine.cases import (AgreementCase, Case, CaseResult, CyclesReference, GridReference, ImageCase,
                                  MethodCase, PathCase, PathReference, PixelIntegral, Reference)
from compare.engine.executors import Executor, SerialExecutor, TaskFailure
from compare.engine.profile import Recorder, case_phase, reference_phase
from compare.scoring import metrics
from compare.truth import cache, cycles, groundtruth

__all__ = ["GridReference", "PixelIntegral", "PathReference", "CyclesReference", "Reference", "MethodCase", "PathCase",
           "ImageCase", "AgreementCase", "Case", "CaseResult", "Renderers", "default_renderers", "render_reference", "run_cases", "run_parts", "failed",
           "TIMING_POLICIES"]

TIMING_POLICIES = ("exclusive", "shared")
WORK_KEY = "work_s"    # a reference renderer's info: seconds of its parts counted apart (the engine takes it out)
WARMUP_SEED = 4093     # the untimed warm-up render of a path case (no ladder uses seeds this high)


# ---------------------------------------------------------------------------- renderers

@dataclass(frozen=True)
class Renderers:
    """What renders: the cube-map renderer, the ground truth and the path tracer.

    :func:`default_renderers` binds the project's own; tests substitute stand-ins. Each must be
    a module-level function (picklable) for a Dask executor.

    cubemap(scene) -> object with ``render(method_spec, ss=, fresnel=)`` returning an object with
        ``image`` (float32 [H, W, 3]) and ``mask`` (bool [H, W]), and optionally
        ``prepared(method_spec)`` (the method's prepare, timed apart when present);
    reference(reference, use_cache, cache_dir) -> (image float32 [H, W, 3], mask bool [H, W], info dict);
        ``info["work_s"]``, optional, holds seconds of its render counted apart by phase
        (:mod:`compare.engine.profile`: ``{"floors": s}``, the default's second render at twice the
        grid); the engine takes it out of the info;
    path(scene, spp, seed) -> image float32 [H, W, 3].
    The Mitsuba variant a run used is in each reference's ``info["variant"]``.
    """
    cubemap: Callable
    reference: Callable
    path: Callable


def _cubemap_renderer(scene: Scene):
    return Renderer(scene)


def _object_mask(scene: Scene, ss: int):
    """bool [H, W]: the cube-map renderer's coverage on the ``ss x ss`` grid (the scores' mask); all False
    for a scene without objects (the background alone, a restricted comparison of two truths)."""
    if not scene.objects:
        width, height = scene.camera.resolution
        return np.zeros((height, width), bool)
    return Renderer(scene).render("per_pixel_eye", ss=ss).mask


def _floor_mask(mask: np.ndarray) -> np.ndarray | None:
    """The pixels a reference's floor is measured on: its object mask, or the whole image where the mask
    is empty (a scene without objects: only the unmasked scores mean anything there)."""
    return mask if mask.any() else None


def _mean(entries) -> tuple[np.ndarray, list[np.ndarray]]:
    images = [e.image for e in entries]
    return (images[0] if len(images) == 1 else np.mean(images, axis=0).astype(np.float32)), images


def _sources(entries) -> dict[str, Any]:
    return {"cached": all(e.hit for e in entries), "seconds": sum(e.seconds for e in entries),
            "key": "+".join(e.key for e in entries), "variant": entries[0].settings.get("variant")}


def _reference(reference: Reference, use_cache: bool, cache_dir: str | None):
    """Render ``reference`` through the ground-truth cache: (image, mask, info), each kind its own way."""
    def cached(**settings):
        return cache.render_cached(reference.scene, cache=cache_dir, use_cache=use_cache, **settings)

    if isinstance(reference, CyclesReference):
        mask = _object_mask(reference.scene, reference.mask_ss)
        entries = [cycles.render_cached(reference.scene, spp=reference.spp, seed=seed, cache_dir=cache_dir,
                                        use_cache=use_cache) for seed in reference.seeds]
        image, images = _mean(entries)
        info = {"integrator": "cycles", "spp": reference.spp, "seeds": list(reference.seeds), "ss": None,
                "geometry": "mesh", "paths": "all", "max_depth": entries[0].settings["max_depth"],
                "bounces": entries[0].settings["bounces"], "blender": entries[0].settings["blender"],
                "floor": f"from the spread of {len(entries)} seeds", **_sources(entries),
                "noise_floor_psnr": metrics.noise_floor_psnr(images, mask=_floor_mask(mask),
                                                             display=reference.scene.display)}
        return image, mask, info
    if isinstance(reference, PathReference):
        mask = _object_mask(reference.scene, reference.mask_ss)
        entries = [cached(integrator="path", spp=reference.spp, seed=seed, sampler=reference.sampler)
                   for seed in reference.seeds]
        image, images = _mean(entries)
        # the path tracer renders the scene's triangles and counts every path
        info = {"integrator": "path", "spp": reference.spp, "seeds": list(reference.seeds),
                "sampler": reference.sampler, "ss": None,
                "geometry": "mesh", "paths": "all", "floor": f"from the spread of {len(entries)} seeds",
                **_sources(entries), "noise_floor_psnr": metrics.noise_floor_psnr(images, mask=_floor_mask(mask),
                                                                                 display=reference.scene.display)}
        return image, mask, info
    mask = _object_mask(reference.scene, reference.ss)
    grid = dict(integrator="deterministic", ss=reference.ss, geometry=reference.geometry, paths=reference.paths)
    if isinstance(reference, PixelIntegral):
        entries = [cached(**grid, jitter=seed) for seed in reference.seeds]
    else:
        entries = [cached(**grid)]
    image, images = _mean(entries)
    info = {"integrator": "deterministic", "ss": reference.ss, "geometry": reference.geometry,
            "paths": reference.paths, "max_depth": entries[0].settings.get("max_depth")}
    if isinstance(reference, PixelIntegral):
        info.update(jitter=list(reference.seeds), floor=f"from the spread of {len(entries)} jitter seeds")
    info.update(_sources(entries))
    if isinstance(reference, PixelIntegral):
        info["noise_floor_psnr"] = metrics.noise_floor_psnr(images, mask=_floor_mask(mask),
                                                            display=reference.scene.display)
    elif reference.floor and 2 * reference.ss <= groundtruth.MAX_SS:
        start = time.perf_counter()
        finer = cached(**dict(grid, ss=2 * reference.ss))
        info.update(noise_floor_psnr=metrics.psnr(finer.image, image, mask=mask, display=reference.scene.display),
                    floor=f"its distance to the same integrator at {2 * reference.ss}x{2 * reference.ss}",
                    cached=info["cached"] and finer.hit, seconds=info["seconds"] + finer.seconds)
        info[WORK_KEY] = {"floors": time.perf_counter() - start}
    return image, mask, info


def render_reference(reference: Reference, *, use_cache: bool = True,
                     cache_dir: str | os.PathLike | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """One reference as :func:`run_cases` renders it: (image float32 [H, W, 3], object mask bool [H, W],
    info dict with its identity and, where measured, ``noise_floor_psnr``, its own error)."""
    image, mask, info = _reference(reference, use_cache, None if cache_dir is None else str(cache_dir))
    info.pop(WORK_KEY, None)
    return image, mask, info


def _path(scene: Scene, spp: int, seed: int):
    return groundtruth.render(scene, integrator="path", spp=spp, seed=seed)


def default_renderers() -> Renderers:
    """The cube-map renderer (:class:`envmap_core.render.Renderer`), the deterministic Mitsuba ground
    truth through the ground-truth cache, and Mitsuba's path tracer."""
    return Renderers(_cubemap_renderer, _reference, _path)


# ---------------------------------------------------------------------------- tasks (run on workers)

def _reference_task(reference: Reference, renderers: Renderers, use_cache: bool, cache_dir: str | None):
    """Render ``reference``: (image, mask, info, seconds by phase of :mod:`compare.engine.profile`)."""
    start = time.perf_counter()
    image, mask, info = renderers.reference(reference, use_cache, cache_dir)
    image = np.asarray(image, np.float32)
    rendered = time.perf_counter()
    info = dict(info)
    own = dict(info.pop(WORK_KEY, None) or {})
    # the HDR-FLIP exposure range, once, from the reference alone: every image scored against it shares it
    exposures = metrics.hdr_flip_exposures(image) if np.isfinite(image).all() else None
    info = {**info, "hdr_flip_exposures": None if exposures is None else exposures.to_dict()}
    work = {reference_phase(reference): rendered - start - sum(own.values()), **own,
            "metrics": time.perf_counter() - rendered}
    return image, np.asarray(mask, bool), info, work


def _references_of(case: Case) -> tuple[Reference, ...]:
    """The references ``case`` needs: its own, and an agreement case's other truth."""
    return (case.reference, case.truth) if isinstance(case, AgreementCase) else (case.reference,)


def _exposures(info: dict) -> metrics.HdrFlipExposures | None:
    """The reference's HDR-FLIP range from its info (None: not computed, an LDR reference)."""
    recorded = info.get("hdr_flip_exposures")
    return None if recorded is None else metrics.HdrFlipExposures(**recorded)


def _case_task(case: Case, reference_image: np.ndarray, reference_mask: np.ndarray, renderers: Renderers,
               exclusive: bool, exposures: metrics.HdrFlipExposures | None = None,
               given: np.ndarray | None = None) -> dict:
    """Render, time and score one case; plain data back (never drjit objects), with ``work``: its seconds
    by phase (:mod:`compare.engine.profile`: making the image, then scoring it). ``given``: an agreement
    case's image (its Mitsuba truth)."""
    began = time.perf_counter()
    timing: dict[str, Any] = {}
    if isinstance(case, MethodCase):
        start = time.perf_counter()
        renderer = renderers.cubemap(case.scene)
        setup = time.perf_counter() - start

        def frame():
            return renderer.render(case.method, ss=case.ss, fresnel=case.fresnel or "exact")

        if case.timed:
            def prepare():
                clear_prepare_caches()          # the same work whatever this process prepared before
                renderer.prepared(case.method)

            timed, results = frame_timing.time_frames(
                frame, frames=case.frames, prepare=prepare if hasattr(renderer, "prepared") else None,
                minimum=case.min_frames)
            result = results[-1]
            timing = {"seconds": timed.median_s, **timed.to_dict(), "setup_s": setup, "exclusive": exclusive}
        else:
            result = frame()
        image, mask = np.asarray(result.image, np.float32), np.asarray(result.mask, bool)
        engine = getattr(result, "engine", None)
        if engine and case.timed:
            # an engine's own stages and its device; scored on the cube-map renderer's object mask, as
            # every method is (its own rasterization may differ along silhouettes)
            timing.update(engine=dict(engine), device=engine.get("device"))
        if engine is not None and case.engine:
            mask = reference_mask
    elif isinstance(case, ImageCase):       # given: scored only, with the reference grid's object mask
        image, mask = case.image, reference_mask
    elif isinstance(case, AgreementCase):   # the other truth: scored only, on the Cycles reference's mask
        image, mask = np.asarray(given, np.float32), reference_mask
    else:
        if case.timed:      # warm-up, untimed: one pass of each size the render uses (not the whole render)
            width, height = case.scene.camera.resolution
            for count in dict.fromkeys(groundtruth.pass_counts(width, height, case.spp)):
                renderers.path(case.scene, count, WARMUP_SEED)
        mark = time.perf_counter()
        image = np.asarray(renderers.path(case.scene, case.spp, case.seed), np.float32)
        if case.timed:
            timing = {"seconds": time.perf_counter() - mark, "exclusive": exclusive}
        mask = reference_mask
    rendered = time.perf_counter()
    bad_test = int(image.size - np.count_nonzero(np.isfinite(image)))
    bad_true = int(reference_image.size - np.count_nonzero(np.isfinite(reference_image)))
    flip = None
    if bad_test or bad_true:
        scores = metrics.nan_scores()
    else:
        # the scene's display transform for the picture metrics; the reference's own HDR-FLIP range
        scores, error = metrics.score_and_flip_map(reference_image, image, mask=mask, display=case.scene.display,
                                                   hdr_exposures=exposures)
        flip = error if case.flip_map else None
    work = {case_phase(case): rendered - began}
    work["metrics"] = work.get("metrics", 0.0) + time.perf_counter() - rendered
    return {"image": image, "mask": mask, "scores": scores, "timing": timing, "nonfinite": bad_test,
            "nonfinite_reference": bad_true, "flip": flip, "work": work}


# ---------------------------------------------------------------------------- the run

def run_cases(cases: Sequence[Case], *, executor: Executor | None = None, renderers: Renderers | None = None,
              use_cache: bool = True, cache_dir: str | os.PathLike | None = None, timing: str = "exclusive",
              progress: Callable[[str], None] | None = None, recorder: Recorder | None = None,
              case_cache: bool = False) -> list[CaseResult]:
    """Run ``cases``: references first, then the untimed cases, then the timed ones.

    Parameters
    ----------
    cases : sequence of Case
        Ids must differ.
    executor : Executor, optional
        :class:`~compare.engine.executors.SerialExecutor` (default) or a Dask one.
    renderers : Renderers, optional
        Default :func:`default_renderers`.
    use_cache : bool
        Read and write the ground-truth cache.
    cache_dir : path, optional
        The ground-truth cache folder (default ``$ENVMAP_CACHE`` or ``.cache/groundtruth``), made
        absolute so that every worker reads the same one.
    timing : {"exclusive", "shared"}
        ``exclusive``: timed cases run one at a time with nothing else of the run running;
        ``shared``: side by side (timings measured under load, marked so).
    progress : callable, optional
        Called with a short description after each reference and case.
    recorder : Recorder, optional
        Gets the run's three stages (``references``, ``untimed cases``, ``timed cases``) and the seconds
        each task spent by phase (:mod:`compare.engine.profile`; a reference's for every part that uses it).
    case_cache : bool
        Read and write the case cache (:mod:`compare.engine.case_cache`, the ``cases/`` folder of the
        ground-truth cache): a case whose inputs and code are unchanged is read back (``cached``), not
        made. Only with ``use_cache`` and the default renderers (a stand-in's images are not the code's).

    Returns
    -------
    list of CaseResult, in the order of ``cases``.
    """
    if timing not in TIMING_POLICIES:
        raise ValueError(f"timing must be one of {', '.join(TIMING_POLICIES)}, got {timing!r}")
    ids = [c.id for c in cases]
    if len(set(ids)) != len(ids):
        raise ValueError("case ids must differ")
    executor = executor or SerialExecutor()
    renderers_given, renderers = renderers, renderers or default_renderers()
    folder = str(Path(cache.cache_dir(cache_dir)).resolve())
    advance = progress or (lambda what: None)
    recorder = recorder or Recorder()

    # 1. every distinct reference, once
    references: dict[tuple, Reference] = {}
    users: dict[tuple, list[Case]] = {}
    for case in cases:
        for needed in _references_of(case):
            references.setdefault(needed.key, needed)
            users.setdefault(needed.key, []).append(case)
    ref_keys = list(references)
    ref_out: dict[tuple, Any] = {}
    with recorder.stage("references"):
        for index, outcome in executor.map(_reference_task, [(references[k], renderers, use_cache, folder)
                                                              for k in ref_keys],
                                           labels=[f"reference {references[k].scene.name}" for k in ref_keys]):
            key = ref_keys[index]
            if not isinstance(outcome, TaskFailure):
                image, mask, info, work = outcome
                outcome = (image, mask, info)
                recorder.add_cases(work, users[key])
            ref_out[key] = outcome
            advance(f"reference {references[key].scene.name}")

    # 2. timed cases alone (or side by side, marked), 3. untimed cases side by side
    results: dict[str, CaseResult] = {}
    parallel = executor.parallel
    reuse = case_cache and use_cache and renderers_given is None
    keys: dict[str, str] = {}
    for timed in (True, False):
        batch = [c for c in cases if c.timed == timed]
        exclusive = timed and (timing == "exclusive" or not parallel)
        runnable, args = [], []
        with recorder.stage("timed cases" if timed else "untimed cases"):
            for case in batch:
                ref = ref_out[case.reference.key]
                if isinstance(ref, TaskFailure):
                    results[case.id] = CaseResult(case, error=f"reference failed: {ref.message}", attempts=0)
                    continue
                image_true, mask_true, info = ref
                given = None
                if isinstance(case, AgreementCase):      # the image is the other truth, rendered in stage 1
                    truth = ref_out[case.truth.key]
                    if isinstance(truth, TaskFailure):
                        results[case.id] = CaseResult(case, reference=info, error=f"reference failed: {truth.message}",
                                                      attempts=0, reference_image=image_true)
                        continue
                    given = truth[0]
                if reuse and case_cache_module.cacheable(case):
                    start = time.perf_counter()
                    keys[case.id] = case_cache_module.case_key(case, info, exclusive=exclusive)
                    stored = case_cache_module.load(folder, keys[case.id])
                    if stored is not None:
                        results[case.id] = CaseResult(case, reference=info, reference_image=image_true, attempts=0,
                                                      cached=True, **stored)
                        recorder.add_cases({"cached cases": time.perf_counter() - start}, [case])
                        advance(case.id)
                        continue
                runnable.append(case)
                args.append((case, image_true, mask_true, renderers, exclusive, _exposures(info), given))
            for index, outcome in executor.map(_case_task, args, labels=[c.id for c in runnable],
                                               exclusive=exclusive):
                case = runnable[index]
                image_true, _, info = ref_out[case.reference.key]
                if isinstance(outcome, TaskFailure):
                    results[case.id] = CaseResult(case, reference=info, error=outcome.message,
                                                  attempts=outcome.attempts, reference_image=image_true)
                else:
                    recorder.add_cases(outcome.pop("work"), [case])
                    if case.id in keys:
                        case_cache_module.store(folder, keys[case.id], outcome)
                    results[case.id] = CaseResult(case, reference=info, reference_image=image_true, **outcome)
                    if isinstance(case, AgreementCase):
                        results[case.id].truth = dict(ref_out[case.truth.key][2])
                advance(case.id)
    return [results[c.id] for c in cases]


def run_parts(parts: Sequence[Sequence[Case]], **options) -> list[list[CaseResult]]:
    """Run several lists of cases (the report's, each sweep's) in one :func:`run_cases` (a parallel
    executor keeps every worker busy, a reference they share renders once); each list's results
    back, in order. ``options`` as :func:`run_cases`."""
    results = run_cases([case for part in parts for case in part], **options)
    out, offset = [], 0
    for part in parts:
        out.append(results[offset:offset + len(part)])
        offset += len(part)
    return out


def failed(results: Sequence[CaseResult]) -> list[CaseResult]:
    """The results whose case failed."""
    return [r for r in results if not r.ok]

