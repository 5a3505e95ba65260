"""The cube-map renderer: rasterized surfaces shaded from a cube map with the seed's lookups.

``render(scene, method=..., ss=1, fresnel="exact")`` rasterizes the scene's triangles
(:mod:`envmap_core.raster`), then shades each sample of the sub-pixel grid in one drjit kernel,
in **world** space, and averages the ``ss x ss`` samples of each pixel. The kernel branches on
coverage (a symbolic ``dr.if_stmt``): the G-buffer's resolve and the method's hooks run for the
covered samples, the background lookup for the others, so a packet of samples that no object
covers does only the background's work.

Methods
-------
A method is a registered :class:`~envmap_core.methods.Method` (:mod:`envmap_core.methods`): the
seed's ``constant_eye``, ``per_pixel_eye`` and ``box_projected`` and every method registered since.
It chooses the eye vector E, the radiance seen along a ray (the lookup) and, optionally, how a
mirror reflects and how glass transmits; the renderer does the rest (materials, Fresnel,
background, supersampling). ``render(scene, method, params=...)`` takes the method's parameters.

Refraction (seed IV.A), unless the method models it: the method's E, I = -E, Heckbert's formula
with eta = 1 / ior entering and eta = ior (normal flipped) leaving; total internal reflection
reflects. The refracted ray goes straight to the environment (one interface) through the method's
lookup, like the reflection. Fresnel (:data:`FRESNEL_MODES`) weighs reflection against
refraction: ``exact`` (Mitsuba's unpolarised dielectric formula), ``schlick``, or ``none``
(refraction alone).

Materials, one-sided like Mitsuba's
-----------------------------------
A surface is seen from its front when the interpolated shading normal faces the eye
(``N . E_view > 0`` for the true per-pixel view vector, as Mitsuba's ``cos_theta(wi) > 0`` in the
shading frame). Mirror, texture and diffuse surfaces are black from behind; glass works from
both sides. Per object, ``K = c_refl K_reflection + c_refr K_glass + c_tex K_texture +
c_diff K_diffuse`` (seed IV.B); a mirror is ``c_refl = 1``, glass ``c_refr = 1``, and so on. A
mirror's ``roughness`` is the per-object column ``Renderer.materials.roughness`` (0 for every other
material); the renderer's own reflection is the perfect mirror's, so only a method whose
``reflection`` hook reads that column (:mod:`envmap_core.methods.glossy`) renders it rough.
``K_glass = F L(R) + (1 - F) L(T)``; ``K_texture`` is the unlit image at uv (bilinear, texel
centres at (i + 0.5) / N, row 0 at v = 0, clamped: Mitsuba's ``bitmap``); ``K_diffuse`` is the
seed's Phong terms of :class:`~envmap_core.scene.Diffuse` (a mix's diffuse part: ka = 0, kd = 1,
ks = 0).

Background: a sample no object covers shows the environment along its view ray: for a box,
in the direction from the box centre to the ray's exit from the box; for ``distant``, the view
direction (what a ray tracer sees directly).

Engines: a method with a ``frame`` hook (:attr:`~envmap_core.methods.Method.is_engine`) renders the
whole frame itself; :meth:`Renderer.render` calls it on the scene (with its camera replaced when a
``camera`` is given) and returns its image as a :class:`RenderResult` like any other, its own
timing dict in ``RenderResult.engine``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import drjit as dr
import numpy as np

from . import ggx as _ggx
from . import methods as _methods
from . import prefilter as _prefilter
from . import thickness as _thickness
from .backend import backend
from .camera import CameraFrame, camera_frame
from .cubemap import CubeMap
from .environment import environment_cubemap
from .geometry import scene_mesh
from .image_io import read_image
from .methods import Method, MethodSpec, ShadingInputs
from .raster import DeviceMesh, GBuffer, Visibility, rasterize, resolve, sample_rays, upload_mesh, visibility
from .scene import Camera, Diffuse, Glass, Mirror, Mix, Scene, Texture, resolve_path
from .shading import FRESNEL_MODES, box_project, fresnel, phong, reflect, refract, texture_bilinear

__all__ = ["METHODS", "FRESNEL_MODES", "EnvironmentLookup", "RenderResult", "Renderer", "render", "check_method",
           "clear_prepare_caches"]

#: The seed's methods (every registered one: :func:`envmap_core.methods.names`).
METHODS = _methods.BUILT_IN


@dataclass(frozen=True)
class RenderResult:
    """One rendered frame.

    image: float32 [H, W, 3], linear RGB; mask: bool [H, W], pixels with at least one sample on
    an object; coverage: float32 [H, W], the fraction of the pixel's samples on objects;
    timings: seconds per stage ("setup", "prepare", "raster", "shade", "readback", "total"; an
    engine's: "setup", "prepare", "frame", "total"); params: the method's resolved parameters;
    engine: an engine's own timing dict (its stages and ``device``), empty for a drjit method.
    """
    image: np.ndarray
    mask: np.ndarray
    coverage: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)
    method: str = "per_pixel_eye"
    ss: int = 1
    fresnel: str = "exact"
    params: dict = field(default_factory=dict)
    engine: dict = field(default_factory=dict)


def check_method(method: str | Method | MethodSpec, fresnel_mode: str = "exact", ss: int = 1,
                 params: dict | None = None) -> MethodSpec:
    """The method's :class:`~envmap_core.methods.MethodSpec`; ValueError (MethodError) naming a bad
    ``method``, parameter, ``fresnel_mode`` or ``ss`` and the valid values."""
    chosen = _methods.spec(method, params)
    if fresnel_mode not in FRESNEL_MODES:
        raise ValueError(f"unknown fresnel mode {fresnel_mode!r} (expected one of {', '.join(FRESNEL_MODES)})")
    if isinstance(ss, bool) or not isinstance(ss, (int, np.integer)) or ss < 1:
        raise ValueError(f"ss must be an integer >= 1, got {ss!r}")
    return chosen


def render(scene: Scene, method: str | Method | MethodSpec = "per_pixel_eye", ss: int = 1,
           fresnel: str = "exact", cubemap: CubeMap | None = None, params: dict | None = None) -> RenderResult:
    """Render ``scene`` with a cube-map ``method``.

    Parameters
    ----------
    scene : Scene
        The scene (its camera, environment, objects and lights).
    method : str, Method or MethodSpec
        A registered method's name (:func:`envmap_core.methods.names`), a Method, or a spec
        with its parameters.
    ss : int
        Sub-pixel grid: ``ss x ss`` point samples per pixel at the pixel centres of the image
        ``ss`` times larger, averaged (:func:`envmap_core.camera.downsample`'s grid).
    fresnel : {"none", "schlick", "exact"}
        Reflection against refraction on glass.
    cubemap : CubeMap, optional
        The environment to look up instead of the scene's own (e.g. a probe captured at a
        point); the background and the box geometry still come from ``scene.environment``.
    params : dict, optional
        The method's parameters (validated; the others take their defaults).

    Returns
    -------
    RenderResult
        ``timings["setup"]`` holds the scene preparation (mesh and texture upload).

    Raises
    ------
    ValueError
        For an unknown method, parameter or fresnel mode, or a bad ``ss``
        (:class:`~envmap_core.methods.MethodError` for the method's).
    """
    chosen = check_method(method, fresnel, ss, params)
    start = time.perf_counter()
    renderer = Renderer(scene, cubemap=cubemap)
    setup = time.perf_counter() - start
    result = renderer.render(chosen, ss=ss, fresnel=fresnel)
    result.timings["setup"] = setup
    result.timings["total"] += setup
    return result


@dataclass(frozen=True)
class EnvironmentLookup:
    """The environment as the methods look it up: the cube map and, for a box, its geometry on the
    device (the scene file's description of it is :class:`envmap_core.scene.Environment`).

    ``kind`` is ``"box"`` or ``"distant"``; ``center`` (B.Array3f) and ``half_size`` (B.Float)
    are the box's (world space; unused for distant).
    """
    cubemap: CubeMap
    kind: str
    center: object
    half_size: object

    @property
    def is_box(self) -> bool:
        return self.kind == "box"

    def sample(self, dir_world):
        """B.Array3f radiance of the cube map in the world directions ``dir_world`` (seamless bilinear)."""
        return self.cubemap.sample_dr(dir_world)

    def box_direction(self, p_world, dir_world):
        """The lookup direction of a ray from ``p_world``: box-projected for a box, ``dir_world`` for distant."""
        if self.is_box:
            return box_project(p_world, dir_world, self.center, self.half_size)
        return dir_world

    def radiance(self, p_world, dir_world):
        """B.Array3f: the environment seen from ``p_world`` along ``dir_world`` (the cube map in
        :meth:`box_direction`); a frame's background is this from the eye along the view ray."""
        return self.sample(self.box_direction(p_world, dir_world))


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
    roughness: object    # perceptual roughness of the reflection (GGX alpha = roughness^2; 0 = perfect mirror)
    textures: tuple      # (object index, texels B.Float, width, height) per textured object
    uses: frozenset      # the sources any object uses


class Renderer:
    """A scene prepared for many frames: geometry, materials, textures and cube map on the device.

    ``Renderer(scene).render(method)`` gives the same result as ``render(scene, method)``;
    keeping the renderer avoids the upload per frame (the benchmark times frames this way), and
    keeps what each method prepared (``prepare``) for the next frame.
    """

    def __init__(self, scene: Scene, cubemap: CubeMap | None = None):
        B = backend()
        self.scene = scene
        self.cubemap = cubemap if cubemap is not None else environment_cubemap(scene)
        mesh, object_id = scene_mesh(scene)
        self.mesh_host = mesh
        self.object_id_host = object_id
        self.mesh: DeviceMesh = upload_mesh(mesh, object_id)
        self.materials = _upload_materials(scene)
        env = scene.environment
        self.environment = EnvironmentLookup(
            self.cubemap, env.kind, B.Array3f(*(dr.opaque(B.Float, float(c)) for c in env.center)),
            dr.opaque(B.Float, float(env.half_size)))
        self._lights = [(B.Array3f(*(dr.opaque(B.Float, float(c)) for c in light.direction)),
                         B.Array3f(*(dr.opaque(B.Float, float(c)) for c in light.irradiance)))
                        for light in scene.lights]
        self._prepared: dict[MethodSpec, object] = {}
        self._meshes: dict[frozenset, DeviceMesh] = {frozenset(): self.mesh}

    def object_indices(self, names) -> frozenset:
        """The indices in ``scene.objects`` of the objects named ``names`` (ValueError for an unknown name)."""
        if isinstance(names, str):
            names = (names,)
        index = {obj.name: i for i, obj in enumerate(self.scene.objects)}
        unknown = sorted(set(names) - set(index))
        if unknown:
            raise ValueError(f"hide: no object named {', '.join(map(repr, unknown))} (the scene has "
                             f"{', '.join(index)})")
        return frozenset(index[name] for name in names)

    def device_mesh(self, hide=()) -> DeviceMesh:
        """The scene's triangles without those of the objects named in ``hide`` (uploaded once per set).

        Object ids stay those of the whole scene, so the materials apply unchanged.
        """
        hidden = self.object_indices(hide)
        if hidden not in self._meshes:
            keep = ~np.isin(self.object_id_host, sorted(hidden))
            triangles, object_id = self.mesh_host.triangles[keep], self.object_id_host[keep]
            if not len(triangles):   # drjit cannot gather from an empty array: one zero-area triangle
                triangles, object_id = np.zeros((1, 3), np.int32), np.array([min(hidden)], np.int32)
            mesh = dataclasses.replace(self.mesh_host, triangles=np.ascontiguousarray(triangles, np.int32))
            self._meshes[hidden] = upload_mesh(mesh, object_id)
        return self._meshes[hidden]

    def gbuffer(self, ss: int = 1, camera: Camera | None = None, hide=()) -> GBuffer:
        """The evaluated G-buffer of the sample grid (``W ss x H ss``), without the objects in ``hide``."""
        return rasterize(self.device_mesh(hide), camera_frame(camera or self.scene.camera), ss)

    def prepared(self, chosen: MethodSpec):
        """What the method's ``prepare`` made for this scene and these parameters (made once)."""
        if chosen not in self._prepared:
            method = chosen.method
            self._prepared[chosen] = (method.prepare(self, chosen.param_dict())
                                      if method.prepare is not None else None)
        return self._prepared[chosen]

    def per_object(self, values, object_id, covered):
        """``values`` (a drjit array over the objects) gathered for every sample's object."""
        return dr.gather(type(values), values, object_id, active=covered)

    def render(self, method: str | Method | MethodSpec = "per_pixel_eye", ss: int = 1, fresnel: str = "exact",
               camera: Camera | None = None, params: dict | None = None, hide=()) -> RenderResult:
        """One frame (see :func:`render`); ``camera`` replaces the scene's camera, and the objects
        named in ``hide`` are left out (a reflection probe of an object is captured without it)."""
        chosen = check_method(method, fresnel, ss, params)
        ss = int(ss)
        if chosen.method.is_engine:
            return self._engine_frame(chosen, ss, fresnel, camera, hide)
        mesh = self.device_mesh(hide)
        timings = {}
        start = time.perf_counter()
        frame, image, coverage = self._frame_arrays(chosen, ss, fresnel, camera, mesh, timings)
        mark = time.perf_counter()
        dr.eval(image, coverage)
        dr.sync_thread()
        timings["shade"] += time.perf_counter() - mark
        mark = time.perf_counter()
        height, width = frame.height, frame.width
        image_np = np.stack([channel.numpy() for channel in (image.x, image.y, image.z)], axis=-1)
        image_np = image_np.reshape(height, width, 3)
        coverage_np = np.array(coverage.numpy(), dtype=np.float32).reshape(height, width)
        timings["readback"] = time.perf_counter() - mark
        timings["setup"] = 0.0
        timings["total"] = time.perf_counter() - start
        return RenderResult(image_np, coverage_np > 0, coverage_np, timings, chosen.name, ss, fresnel,
                            chosen.param_dict())

    def render_arrays(self, method: str | Method | MethodSpec = "per_pixel_eye", ss: int = 1,
                      fresnel: str = "exact", camera: Camera | None = None, params: dict | None = None, hide=()):
        """One frame of a drjit method (see :meth:`render`) as unevaluated drjit arrays, no readback.

        Returns ``(image, coverage)``: B.Array3f linear RGB and B.Float coverage of the ``W x H``
        pixels, row-major (row 0 the top). Inside :func:`envmap_core.backend.differentiable` (and
        with a renderer built there) they are AD arrays: a loss of them differentiates back to an
        input of the method's prepared state on which ``dr.enable_grad`` was called.
        """
        chosen = check_method(method, fresnel, ss, params)
        if chosen.method.is_engine:
            raise ValueError(f"{chosen.name}: an engine renders whole frames outside drjit (no drjit arrays)")
        _, image, coverage = self._frame_arrays(chosen, int(ss), fresnel, camera, self.device_mesh(hide), {})
        return image, coverage

    def _frame_arrays(self, chosen: MethodSpec, ss: int, fresnel: str, camera: Camera | None, mesh: DeviceMesh,
                      timings: dict):
        """(frame, image B.Array3f, coverage B.Float) of one frame of ``mesh``, unevaluated; ``timings``
        gets the seconds of "prepare", "raster" and the shading's tracing ("shade")."""
        start = time.perf_counter()
        state = self.prepared(chosen)
        timings["prepare"] = time.perf_counter() - start
        mark = time.perf_counter()
        frame = camera_frame(camera or self.scene.camera)
        visible, backfaces = self._rasterize(chosen, frame, ss, mesh)
        dr.sync_thread()
        timings["raster"] = time.perf_counter() - mark
        mark = time.perf_counter()
        radiance = self._shade(mesh, visible, backfaces, chosen, state, fresnel)
        image, coverage = _downsample(radiance, backend().Float(visible.mask), frame, ss)
        timings["shade"] = time.perf_counter() - mark
        return frame, image, coverage

    def _engine_frame(self, chosen: MethodSpec, ss: int, fresnel: str, camera: Camera | None, hide) -> RenderResult:
        """One frame of an engine method (its ``frame`` hook), checked: shapes, dtype, mask."""
        if hide:
            raise ValueError(f"{chosen.name}: an engine renders the whole scene (hide is not supported)")
        start = time.perf_counter()
        state = self.prepared(chosen)
        prepare = time.perf_counter() - start
        scene = self.scene if camera is None else dataclasses.replace(self.scene, camera=camera)
        mark = time.perf_counter()
        image, mask, engine = chosen.method.frame(scene, chosen.param_dict(), ss, state)
        seconds = time.perf_counter() - mark
        width, height = scene.camera.resolution
        image = np.asarray(image, np.float32)
        if image.shape != (height, width, 3):
            raise ValueError(f"{chosen.name}: the engine returned an image of shape {image.shape}, expected "
                             f"{(height, width, 3)} (H, W, RGB)")
        if mask is None:
            coverage = self._coverage(scene.camera, ss)
        else:
            mask = np.asarray(mask, bool)
            if mask.shape != (height, width):
                raise ValueError(f"{chosen.name}: the engine returned a mask of shape {mask.shape}, "
                                 f"expected {(height, width)}")
            coverage = mask.astype(np.float32)
        timings = {"setup": 0.0, "prepare": prepare, "frame": seconds, "total": time.perf_counter() - start}
        return RenderResult(image, coverage > 0, coverage, timings, chosen.name, ss, fresnel, chosen.param_dict(),
                            dict(engine or {}))

    def _coverage(self, camera: Camera, ss: int) -> np.ndarray:
        """float32 [H, W]: the fraction of each pixel's ``ss x ss`` samples on an object (the rasterizer's)."""
        frame = camera_frame(camera)
        covered = backend().Float(visibility(self.mesh, frame, ss).mask)
        _, coverage = _downsample(backend().Array3f(covered, covered, covered), covered, frame, ss)
        dr.eval(coverage)
        return np.array(coverage.numpy(), np.float32).reshape(frame.height, frame.width)

    def shading_inputs(self, method: str | Method | MethodSpec = "per_pixel_eye", ss: int = 1,
                       fresnel: str = "exact", camera: Camera | None = None,
                       params: dict | None = None) -> ShadingInputs:
        """The :class:`~envmap_core.methods.ShadingInputs` a frame's hooks see (for diagnostics and
        tests: a method's intermediate quantities, e.g. where total internal reflection happens)."""
        chosen = check_method(method, fresnel, ss, params)
        state = self.prepared(chosen)
        frame = camera_frame(camera or self.scene.camera)
        visible, backfaces = self._rasterize(chosen, frame, int(ss))
        return self._inputs(visible, resolve(self.mesh, visible), backfaces, chosen, state, fresnel)

    def _rasterize(self, chosen: MethodSpec, frame: CameraFrame, ss: int, mesh: DeviceMesh | None = None):
        """The :class:`~envmap_core.raster.Visibility` of ``mesh`` (default: the whole scene) and, when
        the method needs it, the G-buffer of the back faces (traced, not evaluated)."""
        mesh = mesh or self.mesh
        visible = visibility(mesh, frame, ss)
        backfaces = None
        if "backfaces" in chosen.method.needs:
            backfaces = rasterize(mesh, frame, ss, evaluate=False, cull="front")
        return visible, backfaces

    # -- shading -----------------------------------------------------------------------------

    def _inputs(self, visible: Visibility, gbuffer: GBuffer, backfaces, chosen: MethodSpec, state,
                fresnel_mode: str = "exact") -> ShadingInputs:
        """The :class:`~envmap_core.methods.ShadingInputs` of every sample of ``visible`` (``gbuffer``
        its resolve)."""
        view = visible.view
        _, d = sample_rays(view, gbuffer.width * gbuffer.height)
        covered = gbuffer.mask
        origin = view.origin
        # the surface point from the depth buffer (the camera's unprojection) and the true view
        p_world = dr.fma(d, gbuffer.depth, origin)
        view_dir = dr.normalize(d)
        e_view = dr.select(covered, dr.normalize(origin - p_world), -view_dir)
        n = gbuffer.n_world
        front = dr.dot(n, -view_dir) > 0
        inputs = ShadingInputs(
            p_world=p_world, n_world=dr.select(front, n, -n), e_view=e_view, origin_world=origin,
            forward_world=view.forward, covered=covered, front=front, object_id=gbuffer.object_id,
            gbuffer=gbuffer, environment=self.environment, renderer=self, params=chosen.param_dict(),
            state=state, backfaces=backfaces, frame=visible.frame, fresnel=fresnel_mode)
        return inputs

    def _shade(self, mesh: DeviceMesh, visible: Visibility, backfaces, chosen: MethodSpec, state,
               fresnel_mode: str):
        """B.Array3f radiance of every sample: a symbolic branch on coverage, the surfaces'
        shading (:meth:`_shade_surface`, the G-buffer resolved inside it) on covered samples and
        the background elsewhere. A packet of samples all on one side runs only that side."""
        def surface():
            return (self._shade_surface(visible, resolve(mesh, visible), backfaces, chosen, state, fresnel_mode),)

        def background():
            return (self._background(visible),)

        # symbolic unless drjit's SymbolicConditionals flag is off (then both sides run everywhere)
        radiance, = dr.if_stmt(args=(), cond=visible.mask, true_fn=surface, false_fn=background, label="shade")
        return radiance

    def _background(self, visible: Visibility):
        """B.Array3f: the environment along every sample's view ray, from the eye."""
        view = visible.view
        _, d = sample_rays(view, visible.width * visible.height)
        return self.environment.radiance(view.origin, dr.normalize(d))

    def _shade_surface(self, visible: Visibility, gbuffer: GBuffer, backfaces, chosen: MethodSpec, state,
                       fresnel_mode: str):
        """B.Array3f radiance of the covered samples (the others' values are left to the caller)."""
        B = backend()
        m = self.materials
        method = chosen.method
        inputs = self._inputs(visible, gbuffer, backfaces, chosen, state, fresnel_mode)
        covered, front, n, n_side = inputs.covered, inputs.front, gbuffer.n_world, inputs.n_world
        p_world = inputs.p_world
        e = dr.select(covered, method.eye(inputs), inputs.e_view)
        r = reflect(e, n_side)

        def per_object(values):
            return self.per_object(values, gbuffer.object_id, covered)

        c_refl = dr.select(front, per_object(m.reflection), 0.0)
        weight_r = c_refl
        c_refr = per_object(m.refraction) if "refraction" in m.uses else None
        if c_refr is not None:
            ior = dr.select(covered, per_object(m.ior), 1.5)
            cos_i = dr.abs(dr.dot(n, e))
            f = fresnel(dr.select(front, cos_i, -cos_i), ior, fresnel_mode)
            weight_r = weight_r + c_refr * f
        # the reflection
        if method.reflection is not None:
            reflected = method.reflection(inputs, e, r)
        else:
            reflected = method.radiance(inputs, p_world, r)
        radiance = weight_r * reflected
        if c_refr is not None:
            if method.transmission is not None:
                transmitted = method.transmission(inputs, e, ior)
            else:
                t, _ = refract(-e, n_side, dr.select(front, dr.rcp(ior), ior))
                transmitted = method.radiance(inputs, p_world, t)
            radiance += dr.select(covered, c_refr * (1 - f), 0.0) * transmitted
        if "texture" in m.uses:
            c_tex = dr.select(front, per_object(m.texture), 0.0)
            texel = B.Array3f(0)
            for index, texels, width, height in m.textures:
                mine = covered & (gbuffer.object_id == index)
                texel = dr.select(mine, texture_bilinear(texels, width, height, gbuffer.uv, active=mine), texel)
            radiance += c_tex * texel
        if "diffuse" in m.uses:
            c_diff = dr.select(front, per_object(m.diffuse), 0.0)
            lit = phong(n, r, per_object(m.albedo), per_object(m.ka), per_object(m.kd), per_object(m.ks),
                        dr.select(covered, per_object(m.shininess), 1.0), self._lights)
            radiance += c_diff * lit
        return radiance


def clear_prepare_caches() -> None:
    """Forget what the methods' ``prepare`` hooks keep process-wide, so that the next ``prepare`` does
    its whole work: the prefiltered chains and their source mip chains (:func:`envmap_core.prefilter.prefilter`),
    the DFG table (:func:`envmap_core.ggx.dfg_table`) and the per-vertex thickness
    (:func:`envmap_core.thickness.vertex_thickness`). A prepare timed after it takes the same time
    whatever ran before in the process. Each :class:`Renderer` keeps its own prepared states, and
    drjit's kernel cache is kept (a later bake compiles nothing)."""
    _prefilter.clear_cache()
    _ggx.dfg_table.cache_clear()
    _thickness.clear_cache()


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
                   albedo=(0.0, 0.0, 0.0), ka=0.0, kd=1.0, ks=0.0, shininess=1.0, roughness=0.0)
        image = None
        if isinstance(material, Mirror):
            row.update(reflection=1.0, roughness=material.roughness)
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
                      column("ka"), column("kd"), column("ks"), column("shininess"), column("roughness"),
                      tuple(textures), uses)
