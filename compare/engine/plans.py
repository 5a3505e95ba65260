"""Plans: the cases of the report, of a sweep and of the check, from what each declares.

The only place that builds cases and references (:mod:`compare.engine.cases`): the report, the
sweeps and the check say what they measure (scenes and settings; a sweep's points and lines; the
check's views), these functions return the case list, :func:`compare.engine.run.run_cases` runs
it, and they present the results. A case's ``tag`` carries what its presenter needs to file the
result (documented per plan).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from envmap_core.methods import MethodSpec
from envmap_core.environment import environment_cubemap
from envmap_core.scene import Scene

from compare.engine import timing
from compare.engine.cases import AgreementCase, Case, CyclesReference, GridReference, ImageCase, MethodCase, PathCase
from compare.engine.selection import (FULL, QUICK, ReportSettings, pixel_reference, reference, scene_has_glass,
                                      method_variants, variant_slug)
from compare.scoring import metrics
from compare.truth import cycles
from compare.truth.groundtruth import default_max_depth

__all__ = ["TWO_TRANSMISSIONS", "AGREEMENT", "CYCLES", "report_cases", "agreement_case", "cycles_reference",
           "hdr_environment", "Restriction", "restrictions", "method_cases", "image_case", "PlannedPoint", "sweep_cases", "CheckView",
           "check_cases"]

TWO_TRANSMISSIONS = "two_transmissions"     # the second truth of glass scenes (compare.truth.groundtruth.PATHS)
AGREEMENT = "agreement"                     # Mitsuba's truth against Cycles' (compare.truth.cycles)
CYCLES = "cycles"                           # a method's image against Cycles' truth (report --against-cycles)


# ---------------------------------------------------------------------------- the report

def report_cases(scenes: Sequence[Scene], settings: ReportSettings) -> list[Case]:
    """The report's cases: per scene, every method variant (timed, with its FLIP map) and every rung
    of the path-tracing ladder (timed); the methods scored against the scene's :func:`reference` on
    their own grid (with its floor), the ladder against :func:`pixel_reference`; for a scene with
    glass, every method variant also against the two-transmission truth (untimed).

    With ``settings.cycles_spp``, every scene Cycles can render (:func:`compare.truth.cycles.unsupported`)
    also gets its :func:`agreement_case`: the ladder's truth (the pixel integral, or a rough scene's
    path-traced reference) against Cycles'.

    With ``settings.against_cycles`` too, every method variant is also scored against that Cycles truth
    (untimed).

    Tags: ``("method", scene name, method, fresnel)``, ``(TWO_TRANSMISSIONS, scene name, method,
    fresnel)``, ``("path", scene name, spp)``, ``(AGREEMENT, scene name, None)`` and ``(CYCLES, scene
    name, method, fresnel)``.
    """
    cases: list[Case] = []
    methods = settings.chosen_methods()
    for scene in scenes:
        cases += method_cases([scene], settings, flip_map=True)
        if scene_has_glass(scene):
            # the same images against the two-transmission truth: splits a refraction method's error into
            # its approximated exit and the internal reflections no two-interface method models
            second = GridReference(scene, settings.ss, paths=TWO_TRANSMISSIONS)
            for method, fresnel in method_variants(scene, methods):
                cases.append(MethodCase(f"{scene.name}/{variant_slug(method, fresnel)} vs {TWO_TRANSMISSIONS}",
                                        scene, second, method, fresnel=fresnel, ss=settings.ss,
                                        tag=(TWO_TRANSMISSIONS, scene.name, method, fresnel)))
        pixel = pixel_reference(scene, settings)
        for k, spp in enumerate(settings.ladder_spp):
            cases.append(PathCase(f"{scene.name}/path_{spp}spp", scene, pixel, spp, settings.seed + k,
                                  flip_map=True, tag=("path", scene.name, spp)))
        if settings.cycles_spp and cycles.unsupported(scene) is None:
            cases.append(agreement_case(scene, settings))
            if settings.against_cycles:
                # the same images against the second truth (untimed): does a method's ranking hold there?
                truth = cycles_reference(scene, settings)
                for method, fresnel in method_variants(scene, methods):
                    cases.append(MethodCase(f"{scene.name}/{variant_slug(method, fresnel)} vs {CYCLES}", scene, truth,
                                            method, fresnel=fresnel, ss=settings.ss,
                                            tag=(CYCLES, scene.name, method, fresnel)))
    return cases


def hdr_environment(scene: Scene) -> bool:
    """True when the scene's environment holds values above 1 (a sun): light that arrives through rare
    paths, whose error two seeds' spread understates."""
    return metrics.is_hdr(environment_cubemap(scene).faces)


def cycles_reference(scene: Scene, settings: ReportSettings) -> CyclesReference:
    """The scene's Cycles truth at ``settings``: ``settings.cycles_spp`` per seed of ``settings.cycles_seeds``
    (``settings.cycles_hdr_spp`` where the environment is brighter than 1: a sun), its object mask on the
    methods' grid."""
    spp = settings.cycles_hdr_spp if settings.cycles_hdr_spp and hdr_environment(scene) else settings.cycles_spp
    return CyclesReference(scene, spp, settings.cycles_seeds, mask_ss=settings.ss)


def agreement_case(scene: Scene, settings: ReportSettings, restriction: "Restriction | None" = None) -> AgreementCase:
    """Mitsuba's truth of ``scene`` (its :func:`pixel_reference`: unbiased, with its floor from its seeds)
    scored against Cycles' (``settings.cycles_spp`` per seed of ``settings.cycles_seeds``;
    ``settings.cycles_hdr_spp`` where the environment is brighter than 1), both on the methods' object mask. ``restriction``: on that restricted scene instead (:func:`restrictions`).
    Tag: ``(AGREEMENT, scene name, restriction name or None)``."""
    target = scene if restriction is None else restriction.scene
    label = "" if restriction is None else f" ({restriction.name})"
    return AgreementCase(f"{scene.name}/mitsuba vs cycles{label}", target, cycles_reference(target, settings),
                         pixel_reference(target, settings),
                         tag=(AGREEMENT, scene.name, None if restriction is None else restriction.name))


@dataclass(frozen=True)
class Restriction:
    """A restricted comparison of the two truths: ``scene`` with part of it left out. ``name`` says
    which part (``"background"``, ``"object <name>"``, ``"max_depth <d>"``); ``cause``, what a
    disagreement there points at; ``object``, the one object an object restriction keeps (else None)."""
    name: str
    scene: Scene
    cause: str
    object: str | None = None


MAX_DEPTH_STEPS = 4     # the depth ladder of restrictions(): at most this many depths, from 2 up


def restrictions(scene: Scene) -> list[Restriction]:
    """The restricted comparisons that find where two truths of ``scene`` part, in the order a cause is
    sought: the environment alone (no objects: the camera, the axes, the environment's lookup); each
    object alone, at the scene's depth (its translation: mesh, material, export), where there are
    several; then the scene at ``max_depth`` 2, 3, ... (at most :data:`MAX_DEPTH_STEPS` depths below the
    scene's own): the first depth at which they part says after how many scatterings the light differs.
    Where every restricted comparison agrees, the cause lies in what they leave out: the light that
    travels between objects or scatters more often than the ladder reached."""
    out = [Restriction("background", dataclasses.replace(scene, objects=()),
                       "the environment or the camera: the background alone disagrees (axes, the environment's "
                       "lookup, the camera's projection)")]
    if len(scene.objects) > 1:
        for obj in scene.objects:
            out.append(Restriction(f"object {obj.name}", dataclasses.replace(scene, objects=(obj,)),
                                   f"the object {obj.name!r} (its mesh, material or export): it alone disagrees",
                                   object=obj.name))
    depth = default_max_depth(scene)
    for d in range(2, min(depth, 2 + MAX_DEPTH_STEPS)):
        below = "the camera's first hit" if d == 2 else f"max_depth {d - 1}"
        out.append(Restriction(f"max_depth {d}", dataclasses.replace(
            scene, groundtruth=dataclasses.replace(scene.groundtruth, max_depth=d)),
            f"the light after {d - 1} scattering{'s' if d > 2 else ''}: the two agree up to {below} and part at "
            f"max_depth {d} (a BSDF, or where a path meets a surface {d - 1} times)"))
    return out


def method_cases(scenes: Sequence[Scene], settings: ReportSettings, *, flip_map: bool = False) -> list[MethodCase]:
    """Every method variant of every scene (:func:`method_variants` of ``settings.chosen_methods()``),
    timed with ``settings.frames`` warm frames (0: untimed; an engine with
    :data:`~compare.engine.timing.ENGINE_FRAMES`, a few seconds each on an emulated GPU), scored against the scene's
    :func:`reference` on the methods' own grid, with its floor; ``flip_map`` returns the FLIP maps.

    Tags: ``("method", scene name, method, fresnel)``.
    """
    cases = []
    methods = settings.chosen_methods()
    for scene in scenes:
        truth = reference(scene, settings, floor=True)
        for method, fresnel in method_variants(scene, methods):
            frames = timing.ENGINE_FRAMES if settings.frames and method.method.is_engine else settings.frames
            cases.append(MethodCase(f"{scene.name}/{variant_slug(method, fresnel)}", scene, truth, method,
                                    fresnel=fresnel, ss=settings.ss, frames=frames, flip_map=flip_map,
                                    tag=("method", scene.name, method, fresnel)))
    return cases


def image_case(scene: Scene, image: np.ndarray, settings: ReportSettings, *, label: str = "image") -> ImageCase:
    """An image another renderer made at ``scene``'s camera, scored as the report scores a method: against
    the scene's :func:`reference` at ``settings`` (the methods' grid ``settings.ss``, with its floor; a
    rough scene's path-traced seeds), with that grid's object mask and the FLIP map. The scene is not
    resized: the image has the scene's resolution.

    Tag: ``("image", scene name, label)``.
    """
    return ImageCase(f"{scene.name}/{label}", scene, reference(scene, settings, floor=True), image, label=label,
                     flip_map=True, tag=("image", scene.name, label))


# ---------------------------------------------------------------------------- a sweep

@dataclass(frozen=True)
class PlannedPoint:
    """One point of a sweep as the engine needs it.

    index: the point's index (in the case ids); scene: what the methods render; truth_scene: what
    the reference renders (the point's scene, or the sweep's base scene); lines: (method with the
    point's parameters applied, Fresnel mode or None, tag) of every curve, in order.
    """
    index: int
    scene: Scene
    truth_scene: Scene
    lines: tuple[tuple[MethodSpec, str | None, Any], ...]


def sweep_cases(name: str, points: Sequence[PlannedPoint], *, ss: int, geometry: str = "mesh",
                quick: bool = False) -> list[Case]:
    """A sweep's cases: every line at every point, untimed, on the ``ss x ss`` grid, each scored against
    the report's choice of truth for its point's ``truth_scene`` (:func:`reference` at the report's
    quick or full settings: a rough scene's path-traced seeds) on the same grid with ``geometry``,
    with its floor (a fixed grid's distance to itself at twice the grid, a path-traced one's seed
    spread). A reference shared by several points renders once. Each case's tag is its line's."""
    settings = QUICK if quick else FULL
    cases: list[Case] = []
    for point in points:
        truth = reference(point.truth_scene, settings, ss=ss, geometry=geometry, floor=True)
        for line, (method, fresnel, tag) in enumerate(point.lines):
            cases.append(MethodCase(f"sweep {name}/{point.index}/{line}", point.scene, truth, method,
                                    fresnel=fresnel, ss=ss, tag=tag))
    return cases


# ---------------------------------------------------------------------------- the check

@dataclass(frozen=True)
class CheckView:
    """One view the check measures: ``scene`` (a scene file's scene, its camera turned by a sub-pixel
    shift), ``base`` (the same scene unturned: it chooses the method variants) and ``view`` (the
    view's index; 0 is the view the check renders)."""
    base: Scene
    scene: Scene
    view: int


def check_cases(views: Sequence[CheckView], settings: ReportSettings, methods: Sequence[MethodSpec], *,
                key: Callable[[Scene, MethodSpec, str | None], Any], repeats: int = 1) -> list[Case]:
    """The check's cases: every (method, Fresnel mode) of each view's base scene, untimed, scored
    against the view's :func:`reference` at ``settings`` (the report's enumeration); the view-0
    cases once more ``repeats - 1`` times (their spread shows whether the renderer is deterministic).

    ``key(base, method, fresnel)`` names the case (an object with an ``id``); tags are ``(key, view)``,
    a repeat's ``(key, -1)``.
    """
    cases: list[Case] = []
    for view in views:
        truth = reference(view.scene, settings)
        for method, fresnel in method_variants(view.base, methods):
            name = key(view.base, method, fresnel)
            cases.append(MethodCase(f"check {name.id} view {view.view}", view.scene, truth, method,
                                    fresnel=fresnel, ss=settings.ss, tag=(name, view.view)))
    repeated = [dataclasses.replace(c, id=f"{c.id} repeat {k}", tag=(c.tag[0], -1))
                for c in cases if c.tag[1] == 0 for k in range(1, repeats)]
    return cases + repeated
