"""Ray-traced ground truth: a scene rendered by Mitsuba 3 with true mirror and dielectric BSDFs.

Two integrators, on the scene that :func:`compare.truth.translate.scene_dict` translates:

``"deterministic"`` (the default)
    A specular-chain integrator in Python on Mitsuba's own BSDFs, vectorised in drjit. Camera
    rays come from Mitsuba's sensor through the fixed ``ss x ss`` sub-pixel grid of
    :func:`envmap_core.camera.screen_samples` (the pixel centres of the ``ss``-times-larger
    image), so the image is the box-filtered mean of those samples, exactly as the cube-map
    renderer's supersampling. At each hit it

    1. adds the emission of what the ray hit: an environment wall, a textured or ambient
       object (area emitters), or, for a miss, the ``envmap`` of a distant environment;
    2. on surfaces with a diffuse lobe, adds the light of each ``directional`` emitter
       (``bsdf.eval`` times irradiance) where a shadow ray towards it is unoccluded by an
       object: the physical truth, with shadows, which the cube-map renderer does not draw.
       The environment's walls cast no shadow (they enclose everything), and glass blocks
       the light as in Mitsuba's ``path`` (a delta light through a delta interface is a
       caustic neither integrator follows);
    3. calls ``bsdf.sample`` once per component ``c`` (``BSDFContext.component = c``, delta
       lobes only): a mirror gives one branch, a dielectric two (reflection with weight R,
       transmission with weight (1 - R) eta^2, both exact, pdf 1), and keeps every branch
       whose throughput exceeds ``eps``.

    It loops to ``max_depth`` segments with Mitsuba's meaning (1 = visible emitters only).
    There is no randomness: the same input gives the same bits (sums are taken in a fixed
    order on the host).

    ``jitter`` (a seed) moves each sample to a uniformly random point of its sub-pixel cell
    (stratified sampling, numpy's generator seeded by ``jitter`` and the row band): the image is
    then an unbiased estimate of the pixel's box integral, the value Mitsuba's ``path`` converges
    to, where the fixed grid is a biased one on edges and fine texture (its samples repeat the same
    offsets in every pixel). Two seeds' renders differ by the estimate's own error, which is
    what the report's pixel-integral reference states as its noise floor.

    ``paths`` chooses which of those paths count (:data:`PATHS`):

    ``"all"`` (the default)
        Every branch above: the truth.
    ``"two_transmissions"``
        What a two-interface refraction method (:mod:`envmap_core.methods.refraction`) draws,
        so that a method's error against it is its exit approximation alone. It keeps exactly:

        (a) the emission the camera ray hits directly (the background, textured and ambient
            objects);
        (b) the paths whose first two scattering events are both delta *transmissions*
            (refract in, refract out, on whatever dielectric surfaces the ray meets), with the
            emission of what the ray hits after the second one (the environment, or an
            emitting object) and nothing beyond it;
        (c) the one delta reflection at the first surface the camera ray hits (the entry
            reflection ``F1 L(R)``, which every cube-map method draws too), with the emission
            of what it hits and nothing beyond.

        Every other branch is dropped: internal reflections (total or partial), a reflection
        after a transmission, second bounces, the directional lights, and the third
        transmission of a ray that meets glass again. The weights stay Mitsuba's exact ones:
        ``(1 - R1) (1 - R2)`` through glass in air, ``R1`` for the entry reflection. On one
        convex object in a distant environment (b) is exactly refract-in, refract-out; on a
        concave one (the teapot) a ray may leave and meet the glass again, and that path is
        cut there (black), where a two-interface method looks the environment up.
    ``"two_transmissions_only"``
        (a) and (b) without (c): refract in, refract out, nothing else -- the transmitted
        light alone (a cube-map render still shows the entry reflection on top of it).

``"path"``
    Mitsuba's ``path`` integrator with ``spp`` samples per pixel (box filter), ``max_depth`` as
    above and ``rr_depth = max_depth`` (no Russian roulette), with one of two samplers
    (:data:`SAMPLERS`):

    ``"independent"`` (the default)
        Independent uniform random numbers, what a user's path tracer draws; rendered in passes
        of at most ~4M samples (each its own seed, :func:`pass_seed`) and averaged.
    ``"ldsampler"``
        Mitsuba's low-discrepancy sampler: per pixel a (0, 2)-sequence, randomly scrambled and
        permuted by the seed (Kollig and Keller 2002). Each seed's render is an unbiased estimate
        of the same pixel integral, and two seeds' renders are independent, so their spread still
        states the error; for the rough reflections here it is far smaller than the independent
        sampler's at the same count (rough_floor at 192 px: 1,024 samples reach a 54.6 dB floor
        where 4,096 independent ones reach 51.9). ``spp`` must be a power of four (the sequence's
        square grid: :func:`check_spp`), and the render is one ``mi.render`` call (one wavefront of
        at most 2^32 samples on LLVM), so that each pixel's sequence is never restarted by a new seed.

A rough mirror (``roughness > 0``, Mitsuba's ``roughconductor``) has no delta lobe: only ``path``
renders it (``deterministic`` refuses such scenes with an :class:`InputError` rather than
showing them black); the case engine's path-traced reference (:func:`compare.engine.selection.reference`)
is the mean of two seeds at many samples and states its own noise from their spread.

Both model no more than the scene needs: the emitters are the environment, the textured and
ambient objects and the directional lights (only present when a diffuse material uses them),
and ``max_depth`` defaults to :func:`default_max_depth`: the scene's ``[groundtruth] max_depth``
when it declares a restricted path set, else from its specular chains.

Notes
-----
On diffuse surfaces ``path`` also gathers the environment's and the other objects' light
(indirect illumination), which the scene model's Diffuse (``albedo * (ka + kd E cos / pi)``)
leaves out; ``deterministic`` follows the model (directional lights with shadows, plus
``ka``). Compare the two on scenes without diffuse materials.
"""

from __future__ import annotations

from typing import Callable

import drjit as dr
import mitsuba as mi
import numpy as np

from envmap_core.camera import camera_frame, downsample, screen_samples
from envmap_core.scene import Diffuse, Mix, Scene, is_rough, reflects, refracts

from compare.errors import InputError
from compare.truth.translate import DISTANT_MODES, ENV_WALL_PREFIX, GEOMETRIES, scene_dict
from compare.truth.variants import select_variant, use_variant

__all__ = ["render", "trace_rays", "default_max_depth", "pass_seed", "pass_counts", "MAX_SEED", "resolve_settings",
           "SAMPLERS", "check_spp",
           "rough_objects", "INTEGRATORS", "PATHS", "MAX_SS", "DEFAULT_SS", "DEFAULT_SPP", "DEFAULT_EPS",
           "MIRROR_BOUNCES", "GLASS_BOUNCES"]

INTEGRATORS = ("deterministic", "path")
PATHS = ("all", "two_transmissions", "two_transmissions_only")   # path sets the deterministic integrator follows
SAMPLERS = ("independent", "ldsampler")   # the path integrator's samplers (module docstring)
_REFLECTED = 3                         # two_transmissions: the stage of a path reflected at the first hit
MAX_SS = 64               # the largest sub-pixel grid the deterministic integrator takes
DEFAULT_SS = 6            # sub-pixel grid of the deterministic integrator: >= 49.9 dB against path at 4096 spp
DEFAULT_SPP = 1024        # samples per pixel of the path integrator
DEFAULT_EPS = 1e-5        # branches of smaller throughput are dropped
MIRROR_BOUNCES = 5        # specular bounces followed in scenes with mirrors only
GLASS_BOUNCES = 10        # ... with glass (two interfaces per pass, internal reflections)
MAX_SEED = (1 << 32) - 1  # the path integrator's seeds: Mitsuba's samplers take 32 bits
_RAYS_PER_PASS = 1 << 21  # camera rays traced at once (bounds memory)
_SAMPLES_PER_PASS = 1 << 22


def default_max_depth(scene: Scene) -> int:
    """Mitsuba ``max_depth`` (segments) of the scene's truth.

    The scene's ``[groundtruth] max_depth`` when it declares one (a restricted path set); else, from
    its materials, 1 (visible emitters) + the specular bounces they can chain (:data:`MIRROR_BOUNCES`
    with mirrors or reflective mixes, :data:`GLASS_BOUNCES` with glass or refractive mixes, 0
    otherwise) + 1 for the light sample on diffuse surfaces.
    """
    if scene.groundtruth.max_depth is not None:
        return scene.groundtruth.max_depth
    materials = [obj.material for obj in scene.objects]
    glass, mirror = any(map(refracts, materials)), any(map(reflects, materials))
    lit = any(isinstance(m, Diffuse) or (isinstance(m, Mix) and m.diffuse > 0) for m in materials)
    bounces = GLASS_BOUNCES if glass else MIRROR_BOUNCES if mirror else 0
    return 1 + bounces + int(lit)


def rough_objects(scene: Scene) -> list[tuple[int, str, float]]:
    """(index, name, roughness) of every object whose material is a mirror with roughness > 0."""
    return [(i, obj.name, obj.material.roughness) for i, obj in enumerate(scene.objects)
            if is_rough(obj.material)]


def _refuse_rough(scene: Scene) -> None:
    """InputError for a scene the deterministic integrator would render wrong (a rough mirror is black)."""
    rough = rough_objects(scene)
    if rough:
        index, name, roughness = rough[0]
        raise InputError(f"{scene.path.name}: objects[{index}] ({name!r}) has roughness {roughness:g}: the "
                         "deterministic integrator follows delta lobes only; use integrator 'path' "
                         "(at many samples per pixel)")


def render(scene: Scene, *, integrator: str = "deterministic", ss: int | None = None,
           spp: int | None = None, seed: int = 0, max_depth: int | None = None,
           geometry: str = "mesh", distant: str = "auto", variant: str | None = None,
           eps: float = DEFAULT_EPS, paths: str = "all", jitter: int | None = None,
           sampler: str = "independent", progress: Callable[[float], None] | None = None) -> np.ndarray:
    """Render the scene's ground truth with Mitsuba.

    Parameters
    ----------
    scene : Scene
        A validated scene.
    integrator : {"deterministic", "path"}, keyword-only
        See the module docstring.
    ss : int, keyword-only
        Sub-pixel grid of ``deterministic`` (``ss x ss`` samples per pixel); default
        :data:`DEFAULT_SS`. Not used by ``path``.
    spp : int, keyword-only
        Samples per pixel of ``path``; default :data:`DEFAULT_SPP`. Not used by ``deterministic``.
    seed : int, keyword-only
        The ``path`` sampler's seed (``deterministic`` uses no random numbers).
    max_depth : int, keyword-only
        Segments per path (1 = visible emitters only); default :func:`default_max_depth`.
    geometry : {"mesh", "analytic"}, keyword-only
        See :func:`compare.truth.translate.scene_dict`.
    distant : {"auto", "box", "envmap"}, keyword-only
        Representation of a distant environment (:func:`compare.truth.translate.scene_dict`).
    variant : str, keyword-only
        Mitsuba variant (:func:`compare.truth.variants.select_variant`); default ``llvm_ad_rgb``.
    eps : float, keyword-only
        ``deterministic`` drops branches whose throughput is at most ``eps``.
    paths : {"all", "two_transmissions", "two_transmissions_only"}, keyword-only
        The paths ``deterministic`` follows (module docstring); ``path`` follows all.
    jitter : int, keyword-only
        ``deterministic``: the seed of the stratified jitter within each sub-pixel cell (module
        docstring); None (the default): the cells' centres, the fixed grid.
    sampler : {"independent", "ldsampler"}, keyword-only
        The ``path`` integrator's sampler (module docstring); not used by ``deterministic``.
    progress : callable, keyword-only
        Called with the fraction done, in [0, 1].

    Returns
    -------
    np.ndarray
        float32 [H, W, 3], linear radiance, row 0 at the top.

    Raises
    ------
    InputError
        For an unknown integrator, geometry or variant, a setting out of range or given to the
        integrator that does not use it, a scene with no exact Mitsuba translation, or a rough
        mirror given to the deterministic integrator.
    """
    settings = resolve_settings(scene, integrator=integrator, ss=ss, spp=spp, seed=seed, max_depth=max_depth,
                                geometry=geometry, distant=distant, variant=variant, eps=eps, paths=paths,
                                jitter=jitter, sampler=sampler)
    use_variant(settings["variant"], integrator=integrator)
    mi_scene = mi.load_dict(scene_dict(scene, geometry=geometry, distant=distant, max_depth=settings["max_depth"],
                                       spp=settings["spp"] or 1, seed=settings["seed"] or 0,
                                       sampler=settings["sampler"] or "independent"))
    if integrator == "path":
        if settings["sampler"] == "ldsampler":
            return _render_sequence(mi_scene, settings["spp"], settings["seed"], progress)
        return _render_path(mi_scene, settings["spp"], settings["seed"], progress)
    return _render_deterministic(scene, mi_scene, settings["ss"], settings["max_depth"], settings["eps"],
                                 settings["paths"], progress, settings["jitter"])


def trace_rays(scene: Scene, origins: np.ndarray, directions: np.ndarray, *, max_depth: int | None = None,
               geometry: str = "mesh", distant: str = "auto", hide=(), variant: str | None = None,
               eps: float = DEFAULT_EPS, paths: str = "all") -> np.ndarray:
    """Radiance along given rays with the deterministic integrator (no camera).

    Parameters
    ----------
    scene : Scene
        A validated scene (its camera is not used).
    origins, directions : np.ndarray
        float [N, 3] each, world space; directions need not be unit length.
    max_depth, geometry, distant, variant, eps, paths : keyword-only
        As for :func:`render`.
    hide : iterable of str, keyword-only
        Names of objects to leave out of the scene.

    Returns
    -------
    np.ndarray
        float32 [N, 3], linear radiance arriving at each origin along its direction.
    """
    origins = np.asarray(origins, np.float64).reshape(-1, 3)
    directions = np.asarray(directions, np.float64).reshape(-1, 3)
    if origins.shape != directions.shape:
        raise ValueError(f"origins {origins.shape} and directions {directions.shape} differ in shape")
    _refuse_rough(scene)
    if max_depth is None:
        max_depth = default_max_depth(scene)
    _check_paths(paths)
    use_variant(variant)
    mi_scene = mi.load_dict(scene_dict(scene, geometry=geometry, distant=distant, hide=hide,
                                       max_depth=max_depth))
    tracer = _Tracer(mi_scene, max_depth, eps, paths)
    directions = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    result = np.zeros((len(origins), 3), np.float64)
    for start in range(0, len(origins), _RAYS_PER_PASS):
        stop = min(start + _RAYS_PER_PASS, len(origins))
        ray = mi.Ray3f(_vector(mi.Point3f, origins[start:stop]), _vector(mi.Vector3f, directions[start:stop]))
        result[start:stop] = tracer.trace(ray)
    return result.astype(np.float32)


# --------------------------------------------------------------------------- settings

def resolve_settings(scene: Scene, *, integrator: str = "deterministic", ss: int | None = None,
                     spp: int | None = None, seed: int = 0, max_depth: int | None = None,
                     geometry: str = "mesh", distant: str = "auto", variant: str | None = None,
                     eps: float = DEFAULT_EPS, paths: str = "all", jitter: int | None = None,
                     sampler: str = "independent") -> dict:
    """The settings :func:`render` will use, every default filled in (a cache key's input).

    Settings an integrator does not use are None (``spp``, ``seed`` and ``sampler`` for ``deterministic``,
    ``ss``, ``eps``, ``paths`` and ``jitter`` for ``path``), so they do not tell two equal renders apart.

    Raises
    ------
    InputError
        As :func:`render`.
    """
    if integrator not in INTEGRATORS:
        raise InputError(f"unknown integrator {integrator!r} (expected one of {', '.join(INTEGRATORS)})")
    if geometry not in GEOMETRIES:
        raise InputError(f"unknown geometry {geometry!r} (expected one of {', '.join(GEOMETRIES)})")
    if distant not in DISTANT_MODES:
        raise InputError(f"unknown distant mode {distant!r} (expected one of {', '.join(DISTANT_MODES)})")
    if integrator == "deterministic":
        if spp is not None:
            raise InputError("--spp is for the path integrator; the deterministic one takes --ss")
        _refuse_rough(scene)
        ss = DEFAULT_SS if ss is None else ss
        if isinstance(ss, bool) or not isinstance(ss, int) or not 1 <= ss <= MAX_SS:
            raise InputError(f"ss must be an integer in [1, {MAX_SS}], got {ss!r}")
        if not (isinstance(eps, (int, float)) and 0 <= eps < 1):
            raise InputError(f"eps must be in [0, 1), got {eps!r}")
        _check_paths(paths)
        if sampler != "independent":
            raise InputError(f"sampler {sampler!r} is for the path integrator; the deterministic one samples "
                             f"a fixed or jittered grid")
        sampler = None
        if jitter is not None and (isinstance(jitter, bool) or not isinstance(jitter, int) or jitter < 0):
            raise InputError(f"jitter must be None or a non-negative integer seed, got {jitter!r}")
        seed = None
    else:
        if ss is not None:
            raise InputError("--ss is for the deterministic integrator; the path one takes --spp")
        spp = DEFAULT_SPP if spp is None else spp
        if isinstance(spp, bool) or not isinstance(spp, int) or spp < 1:
            raise InputError(f"spp must be a positive integer, got {spp!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
            raise InputError(f"seed must be an integer in [0, {MAX_SEED}] (Mitsuba's samplers take 32 bits), "
                             f"got {seed!r}")
        if paths != "all":
            raise InputError(f"paths {paths!r} is for the deterministic integrator; the path one follows all paths")
        if jitter is not None:
            raise InputError("jitter is for the deterministic integrator; the path one samples at random anyway")
        if sampler not in SAMPLERS:
            raise InputError(f"unknown sampler {sampler!r} (expected one of {', '.join(SAMPLERS)})")
        check_spp(spp, sampler)
        if sampler == "ldsampler":
            _check_wavefront(scene, spp)
        eps = None
        paths = None
    max_depth = default_max_depth(scene) if max_depth is None else max_depth
    if isinstance(max_depth, bool) or not isinstance(max_depth, int) or max_depth < 1:
        raise InputError(f"max_depth must be a positive integer, got {max_depth!r}")
    variant = select_variant(variant, integrator=integrator)
    return {"integrator": integrator, "ss": ss, "spp": spp, "seed": seed, "max_depth": max_depth,
            "geometry": geometry, "distant": distant, "variant": variant,
            "eps": None if eps is None else float(eps), "paths": paths, "jitter": jitter, "sampler": sampler}


def check_spp(spp: int, sampler: str) -> None:
    """Refuse a sample count ``sampler`` cannot take as it is (:class:`InputError`): ``ldsampler``'s
    sequence fills a square power-of-two grid, so it takes 4, 16, 64, 256, 1024, ... (Mitsuba would
    round any other count up, with a warning, and render more samples than asked)."""
    if sampler == "ldsampler" and (spp < 4 or spp & (spp - 1) or (spp.bit_length() - 1) % 2):
        raise InputError(f"spp {spp} with the ldsampler must be a power of four (4, 16, 64, 256, 1024, ...)")


def _check_wavefront(scene: Scene, spp: int) -> None:
    """Mitsuba's LLVM backend renders one call as one wavefront of at most 2^32 samples."""
    width, height = scene.camera.resolution
    if width * height * spp > 0xFFFFFFFF:
        raise InputError(f"spp {spp} at {width}x{height} is more than the 2^32 samples one ldsampler render takes")


def _check_paths(paths) -> None:
    if paths not in PATHS:
        raise InputError(f"unknown paths {paths!r} (expected one of {', '.join(PATHS)})")


# --------------------------------------------------------------------------- path

def pass_seed(seed: int, index: int) -> int:
    """Mitsuba's seed for pass ``index`` of a render seeded ``seed``: distinct and reproducible, and a
    32-bit value (Mitsuba's ``sample_tea_32`` takes no more), so that every seed up to :data:`MAX_SEED` renders.
    Below seed 4294 it is ``seed * 1_000_003 + index`` unchanged, the shipped references' streams."""
    return (seed * 1_000_003 + index) % (1 << 32)


def pass_counts(width: int, height: int, spp: int) -> tuple[int, ...]:
    """Samples per pixel of each pass of a ``width x height`` path-traced render at ``spp``: as many
    full passes of at most ~4M samples as fit, then the remainder. Mitsuba compiles a kernel per pass
    size, so rendering each distinct count once (one pass each) warms every kernel the render uses
    (measured: after a 1-spp warm-up the first 256-spp render at 192^2 ran 11-15 % slower than the next)."""
    per_pass = max(1, min(spp, _SAMPLES_PER_PASS // (width * height)))
    full, remainder = divmod(spp, per_pass)
    return (per_pass,) * full + ((remainder,) if remainder else ())


def _render_path(mi_scene, spp: int, seed: int, progress) -> np.ndarray:
    """Mitsuba's own integrator, averaged over the passes of :func:`pass_counts`."""
    width, height = mi_scene.sensors()[0].film().crop_size()
    total = np.zeros((height, width, 3), np.float64)
    done = 0
    for index, count in enumerate(pass_counts(width, height, spp)):
        image = mi.render(mi_scene, spp=count, seed=pass_seed(seed, index))
        total += np.asarray(image, np.float64)[..., :3] * count
        done += count
        if progress is not None:
            progress(done / spp)
    return (total / spp).astype(np.float32)


def _render_sequence(mi_scene, spp: int, seed: int, progress) -> np.ndarray:
    """One ``mi.render`` call of ``spp`` samples, so that each pixel's low-discrepancy sequence runs
    whole (passes with seeds of their own would each restart it)."""
    image = np.asarray(mi.render(mi_scene, spp=spp, seed=seed), np.float32)[..., :3]
    if progress is not None:
        progress(1.0)
    return np.ascontiguousarray(image)


# --------------------------------------------------------------------------- deterministic

def _render_deterministic(scene: Scene, mi_scene, ss: int, max_depth: int, eps: float, paths: str,
                          progress, jitter: int | None = None) -> np.ndarray:
    """The specular-chain integrator over the ss x ss sub-pixel grid (its cells' centres, or with
    ``jitter`` a random point of each cell), in row bands."""
    frame = camera_frame(scene.camera)
    width, height = frame.width, frame.height
    sensor = mi_scene.sensors()[0]
    tracer = _Tracer(mi_scene, max_depth, eps, paths)
    # screen coordinates of the sub-pixel grid, row 0 at the top
    p_screen = screen_samples(frame, ss)
    radiance = np.zeros((height * ss, width * ss, 3), np.float64)
    rows_per_pass = max(1, _RAYS_PER_PASS // (width * ss))
    for start in range(0, height * ss, rows_per_pass):
        stop = min(start + rows_per_pass, height * ss)
        block = p_screen[start:stop].reshape(-1, 2)
        if jitter is not None:
            rng = np.random.default_rng([jitter, start])
            block = block + (rng.random(block.shape) - 0.5) / ss
        # film coordinates in [0, 1]^2, as Mitsuba's sensor takes them
        film = mi.Point2f(mi.Float(block[:, 0] / width), mi.Float(block[:, 1] / height))
        ray, _ = sensor.sample_ray(time=0.0, sample1=0.5, sample2=film, sample3=mi.Point2f(0.5, 0.5))
        radiance[start:stop] = tracer.trace(mi.Ray3f(ray.o, ray.d)).reshape(stop - start, width * ss, 3)
        if progress is not None:
            progress(stop / (height * ss))
    return downsample(radiance, ss).astype(np.float32)


class _Tracer:
    """The specular-chain integrator on one loaded Mitsuba scene (``paths``: see the module docstring)."""

    def __init__(self, mi_scene, max_depth: int, eps: float, paths: str = "all"):
        self.scene = mi_scene
        self.max_depth = max_depth
        self.eps = eps
        self.restricted = paths != "all"
        self.entry_reflection = paths == "two_transmissions"
        shapes = mi_scene.shapes()
        # environment walls do not cast shadows: they enclose everything
        self.wall_ids = [self._shape_id(s) for s in shapes if s.id().startswith(ENV_WALL_PREFIX)]
        self.lights = [e for e in mi_scene.emitters() if mi.has_flag(e.flags(), mi.EmitterFlags.DeltaDirection)]
        bsdfs = [s.bsdf() for s in shapes]
        self.components = max([b.component_count() for b in bsdfs if b is not None] + [1])
        self.lit = any(any(mi.has_flag(b.flags(c), mi.BSDFFlags.Smooth) for c in range(b.component_count()))
                       for b in bsdfs if b is not None) and bool(self.lights)

    @staticmethod
    def _shape_id(shape) -> int:
        return int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shape))[0])

    def trace(self, ray) -> np.ndarray:
        """float64 [N, 3]: radiance along each of the N rays (a vectorised mi.Ray3f)."""
        count = dr.width(ray.o)
        result = np.zeros((count, 3), np.float64)
        origin = mi.UInt32(np.arange(count, dtype=np.uint32))   # which input ray a branch serves
        throughput = mi.Color3f(1.0)
        # restricted paths: 0 = camera ray, 1 / 2 = one / two transmissions, _REFLECTED = reflected
        # at the first hit; 2 and _REFLECTED count what they hit next and branch no further
        stage = dr.zeros(mi.UInt32, count)
        restricted = self.restricted
        for depth in range(1, self.max_depth + 1):
            si = self.scene.ray_intersect(ray)
            # one kernel for the intersection; everything below reads its stored result
            dr.eval(si)
            # 1. emission of what the ray hit (for a miss: the distant environment, if any);
            #    restricted: seen directly, after two transmissions or after the entry reflection
            emission = throughput * si.emitter(self.scene).eval(si)
            if restricted and depth > 1:
                emission = dr.select(stage >= 2, emission, 0.0)
            contributions = [emission]
            last = depth == self.max_depth
            valid = si.is_valid()
            bsdf = si.bsdf(ray)
            # 2. directional lights on diffuse lobes, with shadow rays (not a transmission)
            if self.lit and not last and not restricted:
                contributions += [throughput * self._direct(si, bsdf, light, valid) for light in self.lights]
            # 3. one branch per delta component (restricted: transmissions up to two, the entry reflection)
            branches = []
            for component in ([] if last else range(self.components)):
                ctx = mi.BSDFContext(mi.TransportMode.Radiance, int(mi.BSDFFlags.Delta), component)
                bs, weight = bsdf.sample(ctx, si, 0.5, mi.Point2f(0.5, 0.5), valid)
                weight = throughput * weight
                keep = valid & (bs.pdf > 0) & (dr.max(weight) > self.eps)
                next_stage = stage
                if restricted:
                    transmitted = mi.has_flag(bs.sampled_type, mi.BSDFFlags.DeltaTransmission)
                    reflected = mi.has_flag(bs.sampled_type, mi.BSDFFlags.DeltaReflection) & (stage == 0)
                    if not self.entry_reflection:
                        reflected = dr.zeros(mi.Bool, dr.width(stage))
                    keep &= (stage < 2) & (transmitted | reflected)
                    next_stage = dr.select(reflected, _REFLECTED, stage + 1)
                branches.append((keep, si.spawn_ray(si.to_world(bs.wo)), weight, next_stage))
            dr.eval(contributions, [(keep, next_ray.o, next_ray.d, weight, n)
                                    for keep, next_ray, weight, n in branches])
            for value in contributions:
                _accumulate(result, origin, value)
            if last:
                break
            ray, throughput, origin, stage = _compact(branches, origin)
            if ray is None:
                break
        return result

    def _direct(self, si, bsdf, light, valid):
        """Reflected light of one directional emitter at the hits, zero where shadowed."""
        ds, irradiance = light.sample_direction(si, mi.Point2f(0.5, 0.5), valid)
        ctx = mi.BSDFContext(mi.TransportMode.Radiance, int(mi.BSDFFlags.Smooth))
        value = bsdf.eval(ctx, si, si.to_local(ds.d), valid)
        lit = valid & (dr.max(value) > 0)
        blocker = self.scene.ray_intersect(si.spawn_ray(ds.d), lit)
        blocked = blocker.is_valid()
        if self.wall_ids:
            ids = dr.reinterpret_array(mi.UInt32, blocker.shape)
            for wall in self.wall_ids:
                blocked &= ids != wall
        return dr.select(lit & ~blocked, value * irradiance, 0.0)


def _accumulate(result: np.ndarray, origin, value) -> None:
    """result[origin[i]] += value[i], summed in a fixed order on the host (same bits every run)."""
    # component by component: flat drjit arrays convert to numpy without a copy loop
    value = np.stack([np.asarray(value[k], np.float64) for k in range(3)])     # [3, N]
    index = np.asarray(origin, np.int64)
    nonzero = np.flatnonzero(value.any(axis=0))
    if nonzero.size == 0:
        return
    for k in range(3):
        result[:, k] += np.bincount(index[nonzero], weights=value[k, nonzero], minlength=len(result))


def _compact(branches, origin):
    """The kept branches as one ray batch: (mi.Ray3f, throughput, origin, stage), or four Nones."""
    parts = []
    for keep, ray, weight, stage in branches:
        index = np.flatnonzero(np.asarray(keep))
        if index.size:
            parts.append((mi.UInt32(index.astype(np.uint32)), ray, weight, stage))
    if not parts:
        return None, None, None, None

    def gathered(kind, get):
        values = [dr.gather(kind, get(ray, weight, n), idx) for idx, ray, weight, n in parts]
        return values[0] if len(values) == 1 else _concat(kind, values)

    o = gathered(mi.Point3f, lambda r, w, n: r.o)
    d = gathered(mi.Vector3f, lambda r, w, n: r.d)
    throughput = gathered(mi.Color3f, lambda r, w, n: w)
    origin = gathered(mi.UInt32, lambda r, w, n: origin)
    stage = gathered(mi.UInt32, lambda r, w, n: n)
    return mi.Ray3f(o, d), throughput, origin, stage


def _concat(kind, values):
    """Concatenate drjit arrays of one type (3-vectors component-wise)."""
    if kind is mi.UInt32:
        return mi.UInt32(np.concatenate([np.asarray(v) for v in values]))
    return kind(*(mi.Float(np.concatenate([np.asarray(v[k]) for v in values])) for k in range(3)))


def _vector(kind, array: np.ndarray):
    return kind(*(mi.Float(np.ascontiguousarray(array[:, k], np.float32)) for k in range(3)))
