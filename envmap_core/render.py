"""The cube-map renderer: rasterized surfaces shaded from a cube map with the seed's lookups.

``render(scene, method=..., ss=1, fresnel="exact")`` rasterizes the scene's triangles
(:mod:`envmap_core.raster`), then shades each sample of the sub-pixel grid in one drjit kernel,
in **world** space, and averages the ``ss x ss`` samples of each pixel.

Methods (:data:`METHODS`)
-------------------------
``constant_eye`` (seed II.B)
    E = -forward of the camera for every pixel (the seed's E = (0, 0, -1) in camera space);
    R = 2 (N.E) N - E looked up from the environment's centre. A flat mirror shows one colour.
``per_pixel_eye`` (seed II.D)
    E = normalize(O - P) with P reconstructed from the depth buffer by the camera's
    unprojection; R looked up from the environment's centre.
``box_projected`` (seed III, "pure vector")
    R as ``per_pixel_eye``; the lookup direction is from the box centre to where P + t R leaves
    the environment box ``center +- half_size``. For a ``distant`` environment it is R itself,
    so the method equals ``per_pixel_eye``.

Refraction (seed IV.A) uses the method's E too: I = -E, Heckbert's formula with
eta = 1 / ior entering and eta = ior (normal flipped) leaving; total internal reflection
reflects. The refracted ray goes straight to the environment (one interface) through the same
lookup as the reflection. Fresnel (:data:`FRESNEL_MODES`) weighs reflection against
refraction: ``exact`` (Mitsuba's unpolarised dielectric formula), ``schlick``, or ``none``
(refraction alone).

Materials, one-sided like Mitsuba's
-----------------------------------
A surface is seen from its front when the interpolated shading normal faces the eye
(``N . E_view > 0`` for the true per-pixel view vector, as Mitsuba's ``cos_theta(wi) > 0`` in the
shading frame). Mirror, texture and diffuse surfaces are black from behind; glass works from
both sides. Per object, ``K = c_refl K_reflection + c_refr K_glass + c_tex K_texture +
c_diff K_diffuse`` (seed IV.B); a mirror is ``c_refl = 1``, glass ``c_refr = 1``, and so on.
``K_glass = F L(R) + (1 - F) L(T)``; ``K_texture`` is the unlit image at uv (bilinear, texel
centres at (i + 0.5) / N, row 0 at v = 0, clamped: Mitsuba's ``bitmap``); ``K_diffuse`` is the
seed's Phong terms of :class:`~envmap_core.scene.Diffuse` (a mix's diffuse part: ka = 0, kd = 1,
ks = 0).

Background: a sample no object covers shows the environment along its view ray: for a box,
in the direction from the box centre to the ray's exit from the box; for ``distant``, the view
direction (what a ray tracer sees directly).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import drjit as dr
import numpy as np

from .backend import backend
from .camera import CameraFrame, camera_frame
from .cubemap import CubeMap
from .environment import environment_cubemap
from .geometry import scene_mesh
from .image_io import read_image
from .raster import DeviceMesh, GBuffer, rasterize, sample_grid, sample_rays, upload_mesh
from .scene import Camera, Diffuse, Glass, Mirror, Mix, Scene, Texture, resolve_path
from .shading import FRESNEL_MODES, box_project, fresnel, phong, reflect, refract, texture_bilinear

__all__ = ["METHODS", "FRESNEL_MODES", "RenderResult", "Renderer", "render", "check_method"]

METHODS = ("constant_eye", "per_pixel_eye", "box_projected")


@dataclass(frozen=True)
class RenderResult:
    """One rendered frame.

    image: float32 [H, W, 3], linear RGB; mask: bool [H, W], pixels with at least one sample on
    an object; coverage: float32 [H, W], the fraction of the pixel's samples on objects;
    timings: seconds per stage ("setup", "raster", "shade", "readback", "total").
    """
    image: np.ndarray
    mask: np.ndarray
    coverage: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)
    method: str = "per_pixel_eye"
    ss: int = 1
    fresnel: str = "exact"


def check_method(method: str, fresnel_mode: str = "exact", ss: int = 1) -> None:
    """Raise ValueError naming a bad ``method``, ``fresnel_mode`` or ``ss`` and the valid values."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r} (expected one of {', '.join(METHODS)})")
    if fresnel_mode not in FRESNEL_MODES:
        raise ValueError(f"unknown fresnel mode {fresnel_mode!r} (expected one of {', '.join(FRESNEL_MODES)})")
    if isinstance(ss, bool) or not isinstance(ss, (int, np.integer)) or ss < 1:
        raise ValueError(f"ss must be an integer >= 1, got {ss!r}")


def render(scene: Scene, method: str = "per_pixel_eye", ss: int = 1, fresnel: str = "exact",
           cubemap: CubeMap | None = None) -> RenderResult:
    """Render ``scene`` with a cube-map ``method``.

    Parameters
    ----------
    scene : Scene
        The scene (its camera, environment, objects and lights).
    method : {"constant_eye", "per_pixel_eye", "box_projected"}
        The lookup (module docstring).
    ss : int
        Sub-pixel grid: ``ss x ss`` point samples per pixel at the pixel centres of the image
        ``ss`` times larger, averaged (:func:`envmap_core.camera.downsample`'s grid).
    fresnel : {"none", "schlick", "exact"}
        Reflection against refraction on glass.
    cubemap : CubeMap, optional
        The environment to look up instead of the scene's own (e.g. a probe captured at a
        point); the background and the box geometry still come from ``scene.environment``.

    Returns
    -------
    RenderResult
        ``timings["setup"]`` holds the scene preparation (mesh and texture upload).

    Raises
    ------
    ValueError
        For an unknown method or fresnel mode, or a bad ``ss``.
    """
    check_method(method, fresnel, ss)
    start = time.perf_counter()
    renderer = Renderer(scene, cubemap=cubemap)
    setup = time.perf_counter() - start
    result = renderer.render(method, ss=ss, fresnel=fresnel)
    result.timings["setup"] = setup
    result.timings["total"] += setup
    return result


@dataclass(frozen=True)
class _Materials:
    """Per-object shading parameters on the device (arrays over the objects)."""
    reflection: object   # B.Float weights c_i
    refraction: object
    texture: object
    diffuse: object
    ior: object
    albedo: object       # B.Array3f
    ka: object
    kd: object
    ks: object
    shininess: object
    textures: tuple      # (object index, texels B.Float, width, height) per textured object
    uses: frozenset      # the sources any object uses


class Renderer:
    """A scene prepared for many frames: geometry, materials, textures and cube map on the device.

    ``Renderer(scene).render(method)`` gives the same result as ``render(scene, method)``;
    keeping the renderer avoids the upload per frame (the benchmark times frames this way).
    """

    def __init__(self, scene: Scene, cubemap: CubeMap | None = None):
        B = backend()
        self.scene = scene
        self.cubemap = cubemap if cubemap is not None else environment_cubemap(scene)
        mesh, object_id = scene_mesh(scene)
        self.mesh: DeviceMesh = upload_mesh(mesh, object_id)
        self.materials = _upload_materials(scene)
        env = scene.environment
        self._box = env.kind == "box"
        self._center = B.Array3f(*(dr.opaque(B.Float, float(c)) for c in env.center))
        self._half_size = dr.opaque(B.Float, float(env.half_size))
        self._lights = [(B.Array3f(*(dr.opaque(B.Float, float(c)) for c in light.direction)),
                         B.Array3f(*(dr.opaque(B.Float, float(c)) for c in light.irradiance)))
                        for light in scene.lights]

    def gbuffer(self, ss: int = 1, camera: Camera | None = None) -> GBuffer:
        """The evaluated G-buffer of the sample grid (``W ss x H ss``)."""
        return rasterize(self.mesh, camera_frame(camera or self.scene.camera), ss)

    def render(self, method: str = "per_pixel_eye", ss: int = 1, fresnel: str = "exact",
               camera: Camera | None = None) -> RenderResult:
        """One frame (see :func:`render`); ``camera`` replaces the scene's camera."""
        check_method(method, fresnel, ss)
        ss = int(ss)
        timings = {}
        start = time.perf_counter()
        frame = camera_frame(camera or self.scene.camera)
        gbuffer = rasterize(self.mesh, frame, ss, evaluate=False)
        dr.sync_thread()
        timings["raster"] = time.perf_counter() - start
        mark = time.perf_counter()
        radiance = self._shade(gbuffer, frame, ss, method, fresnel)
        image, coverage = _downsample(radiance, backend().Float(gbuffer.mask), frame, ss)
        dr.eval(image, coverage)
        dr.sync_thread()
        timings["shade"] = time.perf_counter() - mark
        mark = time.perf_counter()
        height, width = frame.height, frame.width
        image_np = np.stack([channel.numpy() for channel in (image.x, image.y, image.z)], axis=-1)
        image_np = image_np.reshape(height, width, 3)
        coverage_np = np.array(coverage.numpy(), dtype=np.float32).reshape(height, width)
        timings["readback"] = time.perf_counter() - mark
        timings["setup"] = 0.0
        timings["total"] = time.perf_counter() - start
        return RenderResult(image_np, coverage_np > 0, coverage_np, timings, method, ss, fresnel)

    # -- shading -----------------------------------------------------------------------------

    def _lookup_direction(self, p_world, direction, method):
        """Where the cube map is looked up for a ray leaving p_world in ``direction``."""
        if method == "box_projected" and self._box:
            return box_project(p_world, direction, self._center, self._half_size)
        return direction

    def _shade(self, gbuffer: GBuffer, frame: CameraFrame, ss: int, method: str, fresnel_mode: str):
        """B.Array3f radiance of every sample."""
        B = backend()
        m = self.materials
        view = sample_grid(frame, ss)
        _, d = sample_rays(view, gbuffer.width * gbuffer.height)
        covered = gbuffer.mask
        origin = view.origin
        # the surface point from the depth buffer (the camera's unprojection) and the eye vectors
        p_world = dr.fma(d, gbuffer.depth, origin)
        view_dir = dr.normalize(d)
        e_view = -view_dir
        if method == "constant_eye":
            e = -view.forward
        else:
            e = dr.normalize(origin - p_world)
            e = dr.select(covered, e, e_view)
        n = gbuffer.n_world
        front = dr.dot(n, e_view) > 0
        n_side = dr.select(front, n, -n)
        r = reflect(e, n_side)
        # per-object weights
        obj = gbuffer.object_id

        def per_object(values):
            return dr.gather(type(values), values, obj, active=covered)

        c_refl = dr.select(front, per_object(m.reflection), 0.0)
        c_refr = per_object(m.refraction) if "refraction" in m.uses else None
        # background: the environment along the view ray
        if self._box:
            background = box_project(origin, view_dir, self._center, self._half_size)
        else:
            background = view_dir
        weight_r = c_refl
        if c_refr is not None:
            ior = per_object(m.ior)
            ior = dr.select(covered, ior, 1.5)
            cos_i = dr.abs(dr.dot(n, e))
            f = fresnel(dr.select(front, cos_i, -cos_i), ior, fresnel_mode)
            t, _ = refract(-e, n_side, dr.select(front, dr.rcp(ior), ior))
            weight_r = weight_r + c_refr * f
        lookup = dr.select(covered, self._lookup_direction(p_world, r, method), background)
        radiance = dr.select(covered, weight_r, 1.0) * self.cubemap.sample_dr(lookup)
        if c_refr is not None:
            transmitted = self.cubemap.sample_dr(self._lookup_direction(p_world, t, method))
            radiance += dr.select(covered, c_refr * (1 - f), 0.0) * transmitted
        if "texture" in m.uses:
            c_tex = dr.select(front, per_object(m.texture), 0.0)
            texel = B.Array3f(0)
            for index, texels, width, height in m.textures:
                mine = covered & (obj == index)
                texel = dr.select(mine, texture_bilinear(texels, width, height, gbuffer.uv, active=mine), texel)
            radiance += c_tex * texel
        if "diffuse" in m.uses:
            c_diff = dr.select(front, per_object(m.diffuse), 0.0)
            lit = phong(n, r, per_object(m.albedo), per_object(m.ka), per_object(m.kd), per_object(m.ks),
                        dr.select(covered, per_object(m.shininess), 1.0), self._lights)
            radiance += c_diff * lit
        return radiance


def _downsample(radiance, covered, frame: CameraFrame, ss: int):
    """Per-pixel means (B.Array3f, B.Float) of the ``ss x ss`` samples of each pixel."""
    if ss == 1:
        return radiance, covered
    B = backend()
    dr.eval(radiance, covered)
    pixel = dr.arange(B.UInt32, frame.width * frame.height)
    width = dr.opaque(B.UInt32, frame.width)
    row = pixel // width
    column = pixel - row * width
    first = (row * ss) * (width * ss) + column * ss
    total = B.Array3f(0)
    count = B.Float(0)
    for a in range(ss):
        for b in range(ss):
            index = first + a * (width * ss) + b
            total += dr.gather(B.Array3f, radiance, index)
            count += dr.gather(B.Float, covered, index)
    scale = 1.0 / (ss * ss)
    return total * scale, count * scale


def _upload_materials(scene: Scene) -> _Materials:
    B = backend()
    rows = []
    textures = []
    cache = {}
    for index, obj in enumerate(scene.objects):
        material = obj.material
        row = dict(reflection=0.0, refraction=0.0, texture=0.0, diffuse=0.0, ior=1.5,
                   albedo=(0.0, 0.0, 0.0), ka=0.0, kd=1.0, ks=0.0, shininess=1.0)
        image = None
        if isinstance(material, Mirror):
            row["reflection"] = 1.0
        elif isinstance(material, Glass):
            row.update(refraction=1.0, ior=material.ior)
        elif isinstance(material, Texture):
            row["texture"] = 1.0
            image = material.image
        elif isinstance(material, Diffuse):
            row.update(diffuse=1.0, albedo=material.albedo, ka=material.ka, kd=material.kd, ks=material.ks,
                       shininess=material.shininess)
        elif isinstance(material, Mix):
            row.update(reflection=material.reflection, refraction=material.refraction,
                       texture=material.texture, diffuse=material.diffuse)
            if material.ior is not None:
                row["ior"] = material.ior
            if material.albedo is not None:
                row["albedo"] = material.albedo
            image = material.image if material.texture > 0 else None
        else:
            raise ValueError(f"{scene.name}: objects[{index}]: unsupported material {type(material).__name__}")
        if image is not None:
            path = resolve_path(scene.path, image)
            if path not in cache:
                pixels = read_image(path)
                cache[path] = (B.Float(np.ascontiguousarray(pixels.ravel())), pixels.shape[1], pixels.shape[0])
            texels, width, height = cache[path]
            textures.append((index, texels, dr.opaque(B.Int32, width), dr.opaque(B.Int32, height)))
        rows.append(row)

    def column(name):
        return B.Float(np.array([row[name] for row in rows], np.float32))

    albedo = np.array([row["albedo"] for row in rows], np.float32).reshape(-1, 3)
    uses = frozenset(name for name in ("reflection", "refraction", "texture", "diffuse")
                     if any(row[name] > 0 for row in rows))
    return _Materials(column("reflection"), column("refraction"), column("texture"), column("diffuse"),
                      column("ior"), B.Array3f(*(B.Float(albedo[:, k].copy()) for k in range(3))),
                      column("ka"), column("kd"), column("ks"), column("shininess"), tuple(textures), uses)
