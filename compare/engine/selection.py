"""What a run measures: the report's settings, the scene and sweep files, and each scene's method variants.

Shared by the report, the sweeps and the check (which runs at the report's settings), so that none
of them imports another.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from envmap_core import methods as registry
from envmap_core.methods import MethodSpec
from envmap_core.scene import Scene, has_rough_surfaces, load_scene, reflects, refracts, with_overrides
from envmap_core.scene import has_glass as scene_has_glass
from envmap_core.shading import FRESNEL_MODES

from compare.engine import timing
from compare.engine.cases import GridReference, PathReference, PixelIntegral, Reference
from compare.errors import InputError

__all__ = ["FRESNEL_MODES", "ReportSettings", "FULL", "QUICK", "scene_files", "sweep_files", "load_scenes",
           "scene_has_glass", "scene_materials", "has_rough_surfaces", "reference", "pixel_reference", "resized", "method_variants", "variant_slug",
           "available_methods"]


# ---------------------------------------------------------------------------- settings

@dataclass(frozen=True)
class ReportSettings:
    """How much work the report does; :data:`FULL` and :data:`QUICK` are the two used by the CLI."""
    width: int | None = None                                # render width, px (None: the scene's); aspect kept
    ss: int = 3                                             # sub-pixel grid of reference and methods
    ladder_spp: tuple[int, ...] = timing.LADDER_SPP         # path-tracing rungs
    frames: int = timing.MIN_FRAMES                         # warm frames per method (>= 5)
    seed: int = 0                                           # path tracing: rung k uses seed + k
    quick: bool = False
    methods: tuple[MethodSpec, ...] | None = None           # None: every registered method
    timing: str = "exclusive"                               # "exclusive" | "shared" (engine.TIMING_POLICIES)
    reference_spp: int = 1024                               # rough scenes: path-traced reference (ldsampler), spp per seed
    reference_seeds: tuple[int, ...] = (1000, 1001)         # its independent seeds (their spread: its error)
    # the ladder's reference, the pixel integral path tracing converges to: the deterministic integrator's
    # stratified renders on this finer grid, one per jitter seed, their mean (None: the methods' own grid)
    pixel_ss: int | None = 16
    pixel_seeds: tuple[int, ...] = (0, 1)
    # the second truth (Blender's Cycles, compare.truth.cycles): spp per seed, and its seeds; None: not rendered
    cycles_spp: int | None = None
    cycles_seeds: tuple[int, ...] = (0, 1)
    # ... and spp for a scene whose environment is brighter than 1 (a sun): its light arrives through rare
    # paths, whose error two seeds at cycles_spp underestimate (sun_glass at 96 px, 128 spp: 25.3 dB against
    # a 31.7 dB floor; 1024 spp: 30.5 against 32.4); None: cycles_spp
    cycles_hdr_spp: int | None = None
    # every method variant also scored against the Cycles truth (report --against-cycles): its ranking there
    against_cycles: bool = False

    def chosen_methods(self) -> tuple[MethodSpec, ...]:
        """The methods the report measures: ``methods``, or every registered one at its defaults."""
        if self.methods is not None:
            return tuple(self.methods)
        return tuple(registry.spec(name) for name in registry.names())

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["methods"] = [{"name": m.name, "params": dict(m.params), "label": m.label}
                          for m in self.chosen_methods()]
        return out


# full: 192 px wide (the shipped scenes are 256^2): the 1024-spp rung at 256^2 takes 40-85 s a scene on
# 2 cores, too slow for the 10-minute budget; ss 4 as the ground truth's default. The ladder's reference,
# stratified ss 16 x 2 seeds (at 192 px, floors 58-78 dB): flat_mirror gains 12.4 dB from 16 to 256 spp and
# 6.0 from 256 to 1024 against it, against the fixed ss 4 grid 3.1 and 0.2; against a fixed ss 16 grid
# 11.2 and 3.6 (fixed grids alias alike in every pixel)
FULL = ReportSettings(width=192, ss=4, cycles_spp=512, cycles_hdr_spp=2048)
QUICK = ReportSettings(width=96, ss=2, ladder_spp=timing.QUICK_LADDER_SPP, quick=True, cycles_spp=128,
                       cycles_hdr_spp=1024)



# ---------------------------------------------------------------------------- scenes

def scene_files(paths: Sequence[str | os.PathLike] = (), *, scenes_dir: str | os.PathLike = "scenes") -> list[Path]:
    """The scene files to report on: ``paths``, or every ``*.toml`` in ``scenes_dir``, sorted.

    Raises
    ------
    InputError
        When a path does not exist, or there are no scenes.
    """
    if paths:
        return _existing_files(paths, "scene file")
    files = sorted(Path(scenes_dir).glob("*.toml"))
    if not files:
        raise InputError(f"{scenes_dir}: no scene files (*.toml) found")
    return files


def sweep_files(paths: Sequence[str | os.PathLike] = (), *,
                sweeps_dir: str | os.PathLike = "scenes/sweeps") -> list[Path]:
    """The sweep files to run: ``paths``, or every ``*.toml`` directly in ``sweeps_dir`` (not in its
    subfolders, which hold the sweeps' base scenes), sorted; none when the folder does not exist.

    Raises
    ------
    InputError
        When a path is not a file.
    """
    if paths:
        return _existing_files(paths, "sweep file")
    return sorted(p for p in Path(sweeps_dir).glob("*.toml") if p.is_file())


def _existing_files(paths: Sequence[str | os.PathLike], kind: str) -> list[Path]:
    """``paths`` as Paths; InputError naming the first that is not a file."""
    files = [Path(p) for p in paths]
    for path in files:
        if not path.is_file():
            raise InputError(f"{path}: no such {kind}")
    return files


def scene_materials(scene: Scene) -> frozenset[str]:
    """Which of :data:`envmap_core.methods.MATERIALS` the scene's objects use ("mirror", "glass")."""
    materials = [o.material for o in scene.objects]
    return frozenset(kind for kind, shows in (("mirror", reflects), ("glass", refracts)) if any(map(shows, materials)))


def reference(scene: Scene, settings: ReportSettings, *, ss: int | None = None,
              geometry: str = "mesh", floor: bool = False) -> Reference:
    """The truth a scene's cases are scored against at ``settings``: the deterministic integrator on the
    methods' sub-pixel grid (a :class:`~compare.engine.cases.GridReference`: ``ss``, default
    ``settings.ss``; ``geometry``; ``floor``: with its distance to itself at twice the grid as its own
    error), or for a scene it cannot render (rough mirrors) the path tracer's mean over
    ``settings.reference_seeds`` at ``settings.reference_spp`` (a
    :class:`~compare.engine.cases.PathReference`, its mask on the methods' grid), with its own noise
    floor. The one path-traced truth of the product."""
    ss = settings.ss if ss is None else ss
    if has_rough_surfaces(scene):
        return PathReference(scene, settings.reference_spp, settings.reference_seeds, mask_ss=ss)
    return GridReference(scene, ss, geometry, floor=floor)


def pixel_reference(scene: Scene, settings: ReportSettings) -> Reference:
    """The path-tracing ladder's truth, the pixel integral path tracing converges to: the mean of the
    deterministic integrator's stratified renders at ``settings.pixel_ss`` with ``settings.pixel_seeds``
    (a :class:`~compare.engine.cases.PixelIntegral`, their spread its own error); for a rough scene,
    its path-traced :func:`reference`, already one; with no ``pixel_ss`` or fewer than two seeds, the
    grid-matched :func:`reference` with its floor."""
    if has_rough_surfaces(scene) or not settings.pixel_ss or len(settings.pixel_seeds) < 2:
        return reference(scene, settings, floor=True)
    return PixelIntegral(scene, settings.pixel_ss, tuple(settings.pixel_seeds))


def resized(scene: Scene, width: int | None) -> Scene:
    """``scene`` rendered ``width`` pixels wide, its aspect ratio kept (unchanged for None)."""
    if width is None or width == scene.camera.resolution[0]:
        return scene
    old_width, old_height = scene.camera.resolution
    height = max(1, round(old_height * width / old_width))
    return with_overrides(scene, {"camera.resolution": [width, height]})


def method_variants(scene: Scene, methods: Sequence[MethodSpec]) -> list[tuple[MethodSpec, str | None]]:
    """(method, Fresnel mode or None) of every image the cube-map renderer makes for the scene: the
    methods that change one of the scene's materials (all when it has none), and for a scene with
    glass every Fresnel mode (an engine, which weighs its own Fresnel, once, with None). A method that
    cannot render the scene (:meth:`~envmap_core.methods.Method.why_unsupported`) gets none."""
    materials = scene_materials(scene)
    methods = [m for m in methods if m.method.why_unsupported(scene) is None]
    chosen = [m for m in methods if materials & set(m.method.materials)] or list(methods)
    modes = FRESNEL_MODES if "glass" in materials else (None,)
    return [(method, mode) for method in chosen for mode in ((None,) if method.method.is_engine else modes)]


def variant_slug(method: MethodSpec, fresnel: str | None) -> str:
    """A method variant's file-name stem and case-id part: ``"box_projected"``, ``"per_pixel_eye.fresnel_schlick"``."""
    return method.slug if fresnel is None else f"{method.slug}.fresnel_{fresnel}"


def load_scenes(scenes: Sequence[str | os.PathLike | Scene], width: int | None = None) -> list[Scene]:
    """Scene files loaded (or Scenes taken as they are), each ``width`` pixels wide (:func:`resized`).

    Raises
    ------
    SceneError
        For an invalid scene file (every file is loaded before anything renders).
    InputError
        When two scenes share a name (it names their output folder and their cases).
    """
    loaded = [resized(s if isinstance(s, Scene) else load_scene(s), width) for s in scenes]
    seen: dict[str, Scene] = {}
    for scene in loaded:
        if scene.name in seen:
            raise InputError(f"{scene.path}: a scene named {scene.name!r} is already given "
                             f"({seen[scene.name].path}); scene names must differ")
        seen[scene.name] = scene
    return loaded


# ---------------------------------------------------------------------------- what can run here

def available_methods(methods: Sequence[MethodSpec]) -> tuple[tuple[MethodSpec, ...], list[str]]:
    """``methods`` without those that cannot run on this machine (their ``unavailable`` hook: the web
    engines without Chromium or their npm packages), and one line per reason saying which and why
    (``"engines unavailable (three_standard, ...): <reason>"``); the report and the check go on without
    them and say so."""
    missing: dict[str, list[str]] = {}
    kept = []
    for method in methods:
        reason = method.method.why_unavailable()
        if reason is None:
            kept.append(method)
        else:
            missing.setdefault(reason, []).append(method.name)
    return tuple(kept), [f"engines unavailable ({', '.join(names)}): {reason}" for reason, names in missing.items()]
