"""The main job: the accuracy report of a set of scenes with its stability sweeps, in one engine run;
and the sweeps alone.

:func:`write_report` loads and validates every scene and sweep file before anything renders, asks
the engine for the report's cases (:func:`compare.engine.plans.report_cases`) and every sweep's
(:func:`compare.sweeps.sweep.sweep_cases`), runs them all in one :func:`compare.engine.run.run_parts`
(so that a parallel executor keeps every worker busy), then hands each part's results to its
presenter: :func:`compare.sweeps.page.write_sweep_report` for ``sweeps/`` and
:func:`compare.report.write.write_pages` for the page. A :class:`compare.engine.profile.Recorder`
follows the whole report (the engine's stages, the sweeps' pages, the report's pages), by phase and
by scene or sweep; its profile is in the page, ``metrics.json`` and the outcome. :func:`run_sweeps`
is the same run for sweeps only (the ``sweep`` command). It is the only module that knows both the
report and the sweeps.

Layout of ``out_dir``: see :mod:`compare.report.write`; the sweeps' page and files are in ``sweeps/``.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import time
from dataclasses import dataclass
from typing import Sequence

from envmap_core.scene import Scene

from compare import engine, report
from compare.engine import plans, timing
from compare.fit import ceilings
from compare.engine.executors import Executor
from compare.engine.profile import Part, Recorder
from compare.engine.progress import progress_bar
from compare.engine.selection import FULL, ReportSettings, available_methods, load_scenes
from compare.errors import InputError
from compare.report import agreement, claims
from compare.sweeps import sweep
from compare.sweeps import page as sweep_report
from compare.truth import cache as truth_cache
from compare.truth import cycles

__all__ = ["write_report", "run_sweeps", "SweepsOutcome"]


@dataclass(frozen=True)
class SweepsOutcome:
    """What :func:`run_sweeps` gave: every sweep's result (in order) and the one-line errors
    (``case id: error``) of the cases that failed twice (their rows are kept, unscored)."""
    results: tuple[sweep.SweepResult, ...]
    failed: tuple[str, ...]


def _run(parts, *, executor, renderers, use_cache, cache_dir, timing_policy, progress, recorder=None,
         case_cache=False):
    """Every part's cases in one engine run, with a progress bar; each part's results back."""
    everything = [c for part in parts for c in part]
    with progress_bar(everything, show=progress) as advance:
        return engine.run_parts(parts, executor=executor, renderers=renderers, use_cache=use_cache,
                                cache_dir=cache_dir, timing=timing_policy, progress=advance, recorder=recorder,
                                case_cache=case_cache)


def _recorder(scenes, report_cases, sweeps, sweep_groups, started: float) -> Recorder:
    """The report's recorder: a report case is for its scene (its tag's), a sweep case for its sweep."""
    parts = {c.id: Part("scene", c.tag[1]) for c in report_cases}
    parts.update((c.id, Part("sweep", s.name)) for s, group in zip(sweeps, sweep_groups) for c in group)
    order = [Part("scene", s.name) for s in scenes] + [Part("sweep", s.name) for s in sweeps]
    # the restricted agreement cases, planned after the first results, are for their scene (their tag's)
    return Recorder(lambda case: parts.get(case.id) or (Part("scene", case.tag[1]) if case.tag[0] == plans.AGREEMENT
                                                        else None), parts=order, started=started)


def _failed(parts) -> tuple[str, ...]:
    return tuple(f"{r.case.id}: {r.error}" for part in parts for r in part if not r.ok)


def run_sweeps(sweeps: Sequence[str | os.PathLike | sweep.Sweep], *, quick: bool = False,
               use_cache: bool = True, cache_dir: str | os.PathLike | None = None,
               executor: Executor | None = None, renderers: engine.Renderers | None = None,
               progress: bool | None = None) -> SweepsOutcome:
    """Run ``sweeps`` (files, validated with every point before anything renders, or loaded sweeps)
    in one engine run; ``quick``: their ``[quick]`` settings. Other parameters as :func:`write_report`.

    Raises
    ------
    InputError
        For an invalid sweep file or two sweeps of one name.
    """
    loaded = sweep.load_sweeps(sweeps)
    groups = [sweep.sweep_cases(s, quick=quick) for s in loaded]
    parts = _run(groups, executor=executor, renderers=renderers, use_cache=use_cache, cache_dir=cache_dir,
                 timing_policy="exclusive", progress=progress)
    return SweepsOutcome(tuple(sweep.sweep_result(s, part, quick=quick) for s, part in zip(loaded, parts)),
                         _failed(parts))


def write_report(scenes: Sequence[str | os.PathLike | Scene], out_dir: str | os.PathLike, *,
                 settings: ReportSettings = FULL, use_cache: bool = True, cache_dir: str | os.PathLike | None = None,
                 executor: Executor | None = None,
                 renderers: engine.Renderers | None = None, progress: bool | None = None,
                 sweep_paths: Sequence[str | os.PathLike | sweep.Sweep] = (),
                 require_every_method: bool = False, reuse_cases: bool = False,
                 require_cycles: bool = False) -> report.ReportOutcome:
    """Write the report of ``scenes`` (and ``sweep_paths``) into ``out_dir``.

    Parameters
    ----------
    scenes : sequence of path or Scene
        Scene files (see :func:`compare.engine.selection.scene_files`), or scenes built in code.
    out_dir : path
        Created if missing; files of an earlier report there are replaced.
    settings : ReportSettings
        :data:`~compare.engine.selection.FULL` or :data:`~compare.engine.selection.QUICK`, or your own (its
        ``methods`` choose what is measured).
    use_cache : bool
        Read and write the ground-truth cache (a rerun after an interruption skips the references
        already rendered).
    cache_dir : path, optional
        The ground-truth cache folder (default ``$ENVMAP_CACHE`` or ``.cache/groundtruth``; see
        :func:`compare.engine.run.run_cases`).
    executor : Executor, optional
        Where the cases run (default: serially in this process; :mod:`compare.engine.executors`).
    renderers : engine.Renderers, optional
        The renderers (default :func:`compare.engine.run.default_renderers`).
    progress : bool, optional
        Show a tqdm bar on stderr (finished cases); default: when stderr is a terminal.
    sweep_paths : sequence of path or Sweep
        Sweep files (see :func:`compare.engine.selection.sweep_files`), run with their ``[quick]`` settings
        when ``settings.quick``; written into ``out_dir / "sweeps"``.
    require_every_method : bool
        A method that cannot run on this machine (the web engines without Chromium or their npm
        packages, :func:`compare.engine.selection.available_methods`) stops the run (InputError)
        instead of being left out with a note at the top of the page (the command line sets it in
        CI, ``CI=true``).
    reuse_cases : bool
        Read back the cases whose inputs and code did not change since a run that stored them (the case
        cache, :mod:`compare.engine.case_cache`; with ``use_cache``), and store the others: a rerun with
        nothing changed renders nothing, one after an edited scene renders that scene's cases. Their
        timings are those measured then (marked ``cached``). The ``report`` command sets it unless
        ``--no-cache``.
    require_cycles : bool
        With ``settings.cycles_spp``, a missing Blender (:func:`compare.truth.cycles.available`) stops
        the run (InputError) instead of one line at the top of the page and no agreement lines (the
        command line sets it in CI, ``CI=true``).

    Returns
    -------
    ReportOutcome
        ``index`` (the page), ``failed`` (the one-line errors of cases that failed twice; the
        rest of the report is written all the same), ``false_claims`` (the scenes' claims that
        did not hold, one line each) and ``profile`` (where the wall time went,
        :class:`compare.engine.profile.Profile`, from this call's start to the last pages).

    Raises
    ------
    SceneError
        For an invalid scene file (all are loaded before anything is rendered), or a claim
        (``[[expect]]``) naming a method that is not registered.
    InputError
        For an invalid sweep file (all are loaded, every point validated, before anything is
        rendered or written), two scenes or sweeps of one name, when ``out_dir`` cannot be created,
        or with ``require_every_method`` when a method cannot run here.
    """
    clock = time.perf_counter()          # the profile's start
    if settings.frames < timing.MIN_FRAMES:
        raise InputError(f"frames must be >= {timing.MIN_FRAMES}, got {settings.frames}")
    kept, notes = available_methods(settings.chosen_methods())
    if notes and require_every_method:
        raise InputError(f"{notes[0]} (every method is required here)")
    settings = dataclasses.replace(settings, methods=kept)
    notes = list(notes)
    missing = cycles.available() if settings.cycles_spp else None
    if missing is not None:
        if require_cycles:
            raise InputError(f"{missing} (the second truth is required here)")
        notes.append(f"{missing}: the report goes on without the second truth (no Mitsuba-against-Cycles lines)")
        settings = dataclasses.replace(settings, cycles_spp=None)
    loaded = load_scenes(scenes, settings.width)
    claims.check_method_names(loaded)      # a claim naming an unknown method stops here, before rendering
    sweeps = sweep.load_sweeps(sweep_paths)
    out_dir = report.prepare_folder(out_dir)
    groups = [plans.report_cases(loaded, settings)] + [sweep.sweep_cases(s, quick=settings.quick) for s in sweeps]
    recorder = _recorder(loaded, groups[0], sweeps, groups[1:], clock)
    started = datetime.datetime.now(datetime.timezone.utc)
    parts = _run(groups, executor=executor, renderers=renderers, use_cache=use_cache, cache_dir=cache_dir,
                 timing_policy=settings.timing, progress=progress, recorder=recorder, case_cache=reuse_cases)
    agreements = _agreements(loaded, settings, parts, executor=executor, renderers=renderers, use_cache=use_cache,
                             cache_dir=cache_dir, progress=progress, recorder=recorder)
    executor_info = {"kind": "serial", "workers": 1} if executor is None else executor.describe()
    if executor is not None:
        executor_info["peak_memory_bytes"] = executor.peak_memory()
    sweep_results, summaries = [], []
    if sweeps:
        with recorder.stage("sweep pages"):
            for s, part in zip(sweeps, parts[1:]):
                with recorder.timed("images and pages", [Part("sweep", s.name)]):
                    sweep_results.append(sweep.sweep_result(s, part, quick=settings.quick))
            # one page for all: its time split equally among the sweeps
            with recorder.timed("images and pages", [Part("sweep", s.name) for s in sweeps]):
                sweep_report.write_sweep_report(sweep_results, out_dir / "sweeps", report_link="../index.html")
                summaries = sweep_report.summaries(sweep_results)
    ceiling_tables = _ceilings(loaded, settings, recorder, use_cache=use_cache, cache_dir=cache_dir,
                               reuse_cases=reuse_cases, renderers=renderers)
    return report.write_pages(loaded, parts[0], out_dir, settings=settings, started=started,
                              executor=executor_info, sweeps=summaries,
                              failed=list(_failed(parts)), notes=notes, recorder=recorder, ceilings=ceiling_tables,
                              agreements=agreements)


def _agreements(scenes, settings, parts, **run) -> dict[str, dict]:
    """Each scene's agreement line (:func:`compare.report.agreement.scene_agreement`); a flagged scene's
    restricted comparisons run here, in a second engine run (appended to the report's results, so that
    their failures are listed with the rest), to name the cause. A scene the second truth does not
    render gets ``skipped``: why."""
    if not settings.cycles_spp:
        return {}
    results = [r for r in parts[0] if r.case.tag[0] == plans.AGREEMENT]
    by_name = {scene.name: scene for scene in scenes}
    restrictions = {name: plans.restrictions(by_name[name]) for name in agreement.flagged_scenes(results)}
    extra = [plans.agreement_case(by_name[name], settings, r) for name, rs in restrictions.items() for r in rs]
    if extra:
        more = _run([extra], timing_policy=settings.timing, **run)[0]
        parts[0] = list(parts[0]) + more
        results += more
    out = {}
    for scene in scenes:
        reason = cycles.unsupported(scene)
        if reason is not None:
            out[scene.name] = {"skipped": reason}
            continue
        out[scene.name] = agreement.scene_agreement([r for r in results if r.case.tag[1] == scene.name],
                                                    restrictions.get(scene.name, ()),
                                                    hdr=plans.hdr_environment(scene),
                                                    open_glass=cycles.open_glass(scene),
                                                    rough_mirrors=cycles.rough_mirrors(scene),
                                                    objects=[o.name for o in scene.objects])
    return out


def _ceilings(scenes, settings, recorder: Recorder, *, use_cache, cache_dir, reuse_cases, renderers) -> list[dict]:
    """Each scene's ceilings (:func:`compare.fit.ceilings.scene_ceilings`), in this process, the stage ``fits``;
    the fits kept by content where the cases are (``reuse_cases``). None with stand-in renderers: a fit
    renders with the project's own."""
    if renderers is not None:
        return []
    fit_cache = truth_cache.cache_dir(cache_dir) if use_cache and reuse_cases else None
    tables = []
    with recorder.stage("fits"):
        for scene in scenes:
            with recorder.timed("fits", [Part("scene", scene.name)]):
                tables.append(ceilings.scene_ceilings(scene, settings, use_cache=use_cache, cache_dir=cache_dir,
                                                      case_cache=reuse_cases, fit_cache=fit_cache))
    return tables
