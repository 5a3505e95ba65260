"""The engine's data: references, cases and results, each kind its own small frozen dataclass.

References (``Reference`` = ``GridReference | PixelIntegral | PathReference | CyclesReference``)
-------------------------------------------------------------------------------------------------
:class:`GridReference`
    Mitsuba's deterministic integrator on a fixed ``ss x ss`` sub-pixel grid (noise-free), with
    its own error optionally measured as its distance to the same integrator at twice the grid.
:class:`PixelIntegral`
    The mean of the deterministic integrator's stratified renders, one per jitter seed: an
    unbiased estimate of the pixel integral (what path tracing converges to), its own error from
    the seeds' spread.
:class:`PathReference`
    Mitsuba's path tracer at ``spp`` per seed, the mean over ``seeds``, its own error from their
    spread: the truth of a scene the deterministic integrator cannot render (rough mirrors).
:class:`CyclesReference`
    The second truth: Blender's Cycles on the scene's glTF export (:mod:`compare.truth.cycles`) at
    ``spp`` per seed, the mean over ``seeds``, its own error from their spread.

Cases (``Case`` = ``MethodCase | PathCase | ImageCase | AgreementCase``)
------------------------------------------------------------------------
:class:`MethodCase`
    A cube-map method with its parameters and Fresnel mode on ``ss x ss`` sub-pixels; timed
    with ``frames`` warm frames after a cold one, or untimed (``frames = 0``).
:class:`PathCase`
    Mitsuba's path tracer at ``spp`` with ``seed``; timed (one render after a warm-up) or not.
:class:`ImageCase`
    An image given as it is (another renderer's, at the scene's camera), scored only; never timed.
:class:`AgreementCase`
    Two truths of one scene: a Mitsuba reference scored against a :class:`CyclesReference`; never timed.

Each type checks its fields when it is built (``ValueError`` naming the field), so a reference
or case that means nothing cannot exist. The cases are built by :mod:`compare.engine.plans`
only; the report, the sweeps and the check present the :class:`CaseResult` objects.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Any, ClassVar, Union

import numpy as np

from envmap_core.methods import MethodSpec
from envmap_core.scene import Scene, scene_digest

from compare.engine.timing import ENGINE_FRAMES, MIN_FRAMES
from compare.errors import InputError
from compare.truth import groundtruth

__all__ = ["GridReference", "PixelIntegral", "PathReference", "CyclesReference", "Reference", "MethodCase",
           "PathCase", "ImageCase", "AgreementCase", "Case", "CaseResult"]

GEOMETRIES = ("mesh", "analytic")


def _check_ss(ss, what: str = "ss", largest: int | None = groundtruth.MAX_SS):
    """ValueError unless ``ss`` is an integer in [1, largest] (no upper bound for None)."""
    if isinstance(ss, bool) or not isinstance(ss, numbers.Integral) or ss < 1 or (largest and ss > largest):
        bounds = f"in [1, {largest}]" if largest else ">= 1"
        raise ValueError(f"{what} must be an integer {bounds}, got {ss!r}")


def _check_seeds(seeds, what: str):
    if len(seeds) < 2 or len(set(seeds)) != len(seeds) or not all(isinstance(s, numbers.Integral) for s in seeds):
        raise ValueError(f"{what}: give at least two distinct integer seeds (their spread is the "
                         f"reference's own error), got {list(seeds)}")


def _check_deterministic(geometry: str, paths: str):
    if geometry not in GEOMETRIES:
        raise ValueError(f"geometry must be one of {', '.join(GEOMETRIES)}, got {geometry!r}")
    if paths not in groundtruth.PATHS:
        raise ValueError(f"paths must be one of {', '.join(groundtruth.PATHS)}, got {paths!r}")


# ---------------------------------------------------------------------------- references

@dataclass(frozen=True)
class GridReference:
    """Mitsuba's deterministic integrator on ``scene`` at ``ss x ss`` fixed sub-pixels.

    ``geometry``: ``"mesh"`` (the renderer's triangles) or ``"analytic"`` (Mitsuba's spheres);
    ``paths``: which light paths count (:data:`compare.truth.groundtruth.PATHS`: ``"all"``, or the
    two-transmission truths that split a refraction method's error by its cause); ``floor``:
    also render it at twice the grid, its distance to that is its own error
    (``info["noise_floor_psnr"]``). The object mask the scores use is the cube-map renderer's
    coverage on the same grid.
    """
    scene: Scene
    ss: int
    geometry: str = "mesh"
    paths: str = "all"
    floor: bool = False
    integrator: ClassVar[str] = "deterministic"

    def __post_init__(self):
        _check_ss(self.ss)
        _check_deterministic(self.geometry, self.paths)

    @property
    def key(self) -> tuple:
        """What makes two references the same image (one render per run)."""
        return (scene_digest(self.scene), "grid", self.ss, self.geometry, self.paths, self.floor)


@dataclass(frozen=True)
class PixelIntegral:
    """The pixel integral: the mean of the deterministic integrator's stratified renders on ``ss x ss``
    jittered sub-pixels, one per seed of ``seeds`` (at least two; their spread is its own error).

    ``geometry`` and ``paths`` as :class:`GridReference`; the object mask is the cube-map
    renderer's coverage on the ``ss`` grid.
    """
    scene: Scene
    ss: int
    seeds: tuple[int, ...]
    geometry: str = "mesh"
    paths: str = "all"
    integrator: ClassVar[str] = "deterministic"

    def __post_init__(self):
        object.__setattr__(self, "seeds", tuple(self.seeds))
        _check_ss(self.ss)
        _check_seeds(self.seeds, "seeds")
        _check_deterministic(self.geometry, self.paths)

    @property
    def key(self) -> tuple:
        return (scene_digest(self.scene), "pixel", self.ss, self.seeds, self.geometry, self.paths)


@dataclass(frozen=True)
class PathReference:
    """Mitsuba's path tracer on ``scene`` at ``spp`` samples per pixel for each seed of ``seeds``
    (at least two), their mean; their spread is its own error.

    The path tracer integrates each pixel's area over the scene's triangles with every light
    path, drawing its numbers from ``sampler`` (:data:`compare.truth.groundtruth.SAMPLERS`; the
    default, Mitsuba's scrambled low-discrepancy sequence, reaches a given floor with a quarter of
    the independent sampler's samples or fewer, and its seeds' spread still states its error:
    tests/test_path_reference.py). ``mask_ss`` is only the sub-pixel grid of the object mask the
    scores use (the cube-map renderer's coverage; the methods' grid).
    """
    scene: Scene
    spp: int
    seeds: tuple[int, ...]
    mask_ss: int = 1
    sampler: str = "ldsampler"
    integrator: ClassVar[str] = "path"

    def __post_init__(self):
        object.__setattr__(self, "seeds", tuple(self.seeds))
        if isinstance(self.spp, bool) or not isinstance(self.spp, int) or self.spp < 1:
            raise ValueError(f"spp must be an integer >= 1, got {self.spp!r}")
        if self.sampler not in groundtruth.SAMPLERS:
            raise ValueError(f"sampler must be one of {', '.join(groundtruth.SAMPLERS)}, got {self.sampler!r}")
        try:
            groundtruth.check_spp(self.spp, self.sampler)
        except InputError as error:
            raise ValueError(str(error)) from None
        _check_seeds(self.seeds, "seeds")
        _check_ss(self.mask_ss, "mask_ss", largest=None)

    @property
    def key(self) -> tuple:
        return (scene_digest(self.scene), "path", self.spp, self.seeds, self.mask_ss, self.sampler)


@dataclass(frozen=True)
class CyclesReference:
    """Blender's Cycles on ``scene`` (its glTF export, :mod:`compare.truth.cycles`) at ``spp`` samples
    per pixel for each seed of ``seeds`` (at least two), their mean; their spread is its own error.
    ``mask_ss``: the sub-pixel grid of the object mask the scores use (the cube-map renderer's
    coverage), as :class:`PathReference`."""
    scene: Scene
    spp: int
    seeds: tuple[int, ...]
    mask_ss: int = 1
    integrator: ClassVar[str] = "cycles"

    def __post_init__(self):
        object.__setattr__(self, "seeds", tuple(self.seeds))
        if isinstance(self.spp, bool) or not isinstance(self.spp, int) or self.spp < 1:
            raise ValueError(f"spp must be an integer >= 1, got {self.spp!r}")
        _check_seeds(self.seeds, "seeds")
        if any(seed < 0 for seed in self.seeds):
            raise ValueError(f"seeds must be >= 0 (Cycles' seeds), got {list(self.seeds)}")
        _check_ss(self.mask_ss, "mask_ss", largest=None)

    @property
    def key(self) -> tuple:
        return (scene_digest(self.scene), "cycles", self.spp, self.seeds, self.mask_ss)


Reference = Union[GridReference, PixelIntegral, PathReference, CyclesReference]


# ---------------------------------------------------------------------------- cases

@dataclass(frozen=True)
class MethodCase:
    """A cube-map image to make and score: ``method`` with ``fresnel`` (None: the renderer's default)
    on ``ss x ss`` sub-pixels of ``scene``, scored against ``reference``.

    ``frames``: 0 (untimed) or the warm frames (>= :data:`compare.engine.timing.MIN_FRAMES`, an
    engine's >= :data:`~compare.engine.timing.ENGINE_FRAMES`) timed after the method's prepare and a
    cold frame; ``flip_map`` returns the FLIP error map too;
    ``tag`` is free for the plan (a sweep point, a calibration view).
    """
    id: str
    scene: Scene
    reference: Reference
    method: MethodSpec
    fresnel: str | None = None
    ss: int = 1
    frames: int = 0
    flip_map: bool = False
    tag: Any = None

    def __post_init__(self):
        if not isinstance(self.method, MethodSpec):
            raise ValueError(f"{self.id}: method must be a MethodSpec, got {self.method!r}")
        _check_ss(self.ss, largest=None)
        least = self.min_frames
        if self.frames and self.frames < least:
            raise ValueError(f"frames must be 0 (untimed) or >= {least} for a warm median, got {self.frames}")

    @property
    def engine(self) -> bool:
        """The method is an engine (renders whole frames itself)."""
        return self.method.method.is_engine

    @property
    def min_frames(self) -> int:
        """The fewest warm frames of a timed case: MIN_FRAMES, or ENGINE_FRAMES for an engine."""
        return ENGINE_FRAMES if self.engine else MIN_FRAMES

    @property
    def timed(self) -> bool:
        return self.frames > 0


@dataclass(frozen=True)
class PathCase:
    """A path-traced image to make and score: Mitsuba's path tracer on ``scene`` at ``spp`` with
    ``seed``, scored against ``reference``; ``timed``: one render timed after an untimed warm-up.
    ``flip_map`` and ``tag`` as :class:`MethodCase`."""
    id: str
    scene: Scene
    reference: Reference
    spp: int
    seed: int
    timed: bool = True
    flip_map: bool = False
    tag: Any = None

    def __post_init__(self):
        if isinstance(self.spp, bool) or not isinstance(self.spp, int) or self.spp < 1:
            raise ValueError(f"{self.id}: spp must be an integer >= 1, got {self.spp!r}")


@dataclass(frozen=True, eq=False)     # eq=False: the image is an array
class ImageCase:
    """An image some other renderer made at the scene's camera (Unity, Blender, a web engine), scored
    against ``reference`` with the object mask of the reference's grid; never timed.

    ``image``: float32 [H, W, 3] linear RGB, H x W the scene camera's resolution (checked here);
    ``label`` names it in the results; ``flip_map`` and ``tag`` as :class:`MethodCase`.
    """
    id: str
    scene: Scene
    reference: Reference
    image: np.ndarray
    label: str = "image"
    flip_map: bool = False
    tag: Any = None
    timed: ClassVar[bool] = False

    def __post_init__(self):
        image = np.asarray(self.image, np.float32)
        width, height = self.scene.camera.resolution
        if image.shape != (height, width, 3):
            raise ValueError(f"{self.id}: image must be [H, W, 3] = [{height}, {width}, 3] (the scene's camera), "
                             f"got {list(image.shape)}")
        image.flags.writeable = False
        object.__setattr__(self, "image", image)


@dataclass(frozen=True)
class AgreementCase:
    """Two truths of one scene: ``truth`` (a Mitsuba reference, rendered as every reference is) scored
    as the image against ``reference`` (a :class:`CyclesReference`) on that reference's object mask;
    never timed. ``flip_map`` and ``tag`` as :class:`MethodCase`."""
    id: str
    scene: Scene
    reference: CyclesReference
    truth: Reference
    flip_map: bool = False
    tag: Any = None
    timed: ClassVar[bool] = False

    def __post_init__(self):
        if not isinstance(self.reference, CyclesReference):
            raise ValueError(f"{self.id}: reference must be a CyclesReference, got {type(self.reference).__name__}")
        if isinstance(self.truth, CyclesReference):
            raise ValueError(f"{self.id}: truth must be a Mitsuba reference, got a CyclesReference")
        if self.truth.scene.camera.resolution != self.reference.scene.camera.resolution:
            raise ValueError(f"{self.id}: the two truths' cameras differ in resolution")


Case = Union[MethodCase, PathCase, ImageCase, AgreementCase]


# ---------------------------------------------------------------------------- results

@dataclass
class CaseResult:
    """What a case gave: plain data (numpy arrays, dicts, strings).

    image : float32 [H, W, 3] linear, or None for a failed case.
    mask : bool [H, W], the object mask the scores use (the cube-map render's coverage; for a
        path case, the reference's mask).
    scores : :func:`compare.scoring.metrics.score`'s dict (NaN where an image had NaN or Inf).
    timing : for a timed case ``seconds`` (the warm median, or the path render); for a cube-map case
        also ``prepare_s`` (the method's ``prepare`` hook: a bake, a capture, a thickness cast, timed
        with envmap_core's process-wide caches cleared, so the same whatever ran before),
        ``cold_s`` (the first frame after it: kernel compilation, no prepare), ``warm_s``,
        ``setup_s`` (the renderer's set-up: mesh and texture upload); and ``exclusive`` (nothing
        else of the run ran meanwhile); else ``{}``.
    reference : the reference's identity (integrator, ss, cache key, hit, seconds, variant).
    reference_image : the reference itself, float32 [H, W, 3] (one array shared by its cases).
    flip : the FLIP error map, float32 [H, W], when the case asked for it.
    nonfinite, nonfinite_reference : how many NaN/Inf values the image and the reference held.
    error : the one-line error of a case that failed twice, else None.
    attempts : how often it ran.
    cached : read back from the case cache (:mod:`compare.engine.case_cache`), not made in this run.
    truth : an agreement case's other truth's info (the Mitsuba reference scored as its image), else {}.
    """
    case: Case
    image: np.ndarray | None = None
    mask: np.ndarray | None = None
    scores: dict[str, float] = field(default_factory=dict)
    timing: dict[str, Any] = field(default_factory=dict)
    reference: dict[str, Any] = field(default_factory=dict)
    nonfinite: int = 0
    nonfinite_reference: int = 0
    flip: np.ndarray | None = None
    error: str | None = None
    attempts: int = 1
    reference_image: np.ndarray | None = None
    cached: bool = False
    truth: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.error is None

    @property
    def seconds(self) -> float:
        return self.timing.get("seconds", math.nan)
