"""The one translator from the scene model to a Mitsuba 3 scene dictionary.

:func:`scene_dict` returns a plain nested dict for ``mi.load_dict``, laid out like Mitsuba's
``mitsuba.util.cornell_box()``. It renders exactly what the cube-map renderer sees:

- the camera through :mod:`envmap_core.camera`'s conventions, which are Mitsuba's own
  (``perspective``, horizontal fov, ``look_at``, ``box`` pixel filter);
- the world-space triangles, vertex normals and uvs of :func:`envmap_core.geometry.object_meshes`,
  passed as Python-built ``mi.Mesh`` objects (shading uses the interpolated vertex normals);
- a ``box`` environment as six inward-facing emissive ``rectangle`` walls whose radiance is the
  face image of :func:`envmap_core.environment.environment_cubemap`, placed so that a ray from
  the box centre in direction d meets the texel ``CubeMap.sample(d)`` returns. Each wall carries
  its face padded with the 1-texel seamless border of the cube map and extends one texel past
  the cube's edge, so Mitsuba's bilinear lookup reproduces the cube map's seamless bilinear
  filtering exactly, borders included (the extensions lie behind the neighbouring walls);
- a ``distant`` environment either as Mitsuba's ``envmap`` emitter fed
  :func:`~envmap_core.environment.environment_equirect` (``distant = "envmap"``), or as the same
  six walls pushed far away around the camera (``distant = "box"``). ``"auto"`` takes the walls
  for cube-face sources (faces, cross, grid, gradient), whose truth *is* the cube map, and the
  ``envmap`` for lat-long sources (equirect, sky), whose truth is the lat-long image.

Materials
---------
============  =================================================================================
mirror        ``conductor``, ``material = "none"`` (Fresnel 1); with ``roughness`` r > 0
              ``roughconductor``, ``material = "none"``, ``distribution = "ggx"``,
              ``alpha = r^2`` (the same white conductor, GGX with Smith G; visible-normal sampling)
glass         ``dielectric``, ``int_ior = ior``, ``ext_ior = 1`` (Mitsuba's defaults are bk7/air)
texture       ``area`` emitter, radiance = the image at the mesh's uv; a black ``diffuse`` BSDF
diffuse       ``diffuse``, reflectance ``kd * albedo``, lit by ``directional`` emitters; ``ka > 0``
              adds an area emitter of radiance ``ka * albedo``. ``ks > 0`` has no exact Mitsuba
              counterpart and raises :class:`~compare.errors.InputError`.
mix           the seed's ``K = sum c_i K_i`` made physical: an area emitter of radiance
              ``c_tex * T`` plus nested ``blendbsdf``s of a conductor, a dielectric and a diffuse
              BSDF whose reflectances (and transmittance) are scaled so that the blend is
              exactly ``c_refl * conductor + c_refr * dielectric + c_diff * diffuse``.
============  =================================================================================

Surfaces are one-sided, as Mitsuba's: conductors, diffuse BSDFs and area emitters are black
from the back; dielectrics work from both sides.
"""

from __future__ import annotations

import hashlib
import math

import mitsuba as mi
import numpy as np

from envmap_core.cubemap import CubeMap
from envmap_core.environment import box_walls, environment_cubemap, environment_equirect
from envmap_core.geometry import object_meshes
from envmap_core.image_io import read_image
from envmap_core.scene import Diffuse, Glass, Mirror, Mix, Scene, Texture, resolve_path

from compare.errors import InputError

__all__ = ["scene_dict", "object_material", "object_keys", "GEOMETRIES", "DISTANT_MODES", "FAR_BOX_SCALE",
           "ENV_WALL_PREFIX", "OBJECT_PREFIX", "lat_long_source", "scene_extent"]

GEOMETRIES = ("mesh", "analytic")
DISTANT_MODES = ("auto", "box", "envmap")
FAR_BOX_SCALE = 1.0e6        # far-box half size, in units of the scene's extent
ENV_WALL_PREFIX = "env-"     # ids of the environment's walls: env-px, env-nx, ...
OBJECT_PREFIX = "object-"    # ids of the scene's objects: object-<name> (see object_keys)
_KEY_CHARACTERS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-")
_FACE_IDS = ("px", "nx", "py", "ny", "pz", "nz")


def scene_dict(scene: Scene, *, geometry: str = "mesh", distant: str = "auto", hide=(),
               max_depth: int = 6, spp: int = 1, seed: int = 0, sampler: str = "independent") -> dict:
    """The Mitsuba scene dictionary of ``scene`` (call ``mi.set_variant`` first).

    Parameters
    ----------
    scene : Scene
        A validated scene.
    geometry : {"mesh", "analytic"}, keyword-only
        ``"mesh"``: the very triangles of :func:`envmap_core.geometry.object_meshes`.
        ``"analytic"``: Mitsuba's own ``sphere`` and ``rectangle`` for ``sphere`` and ``plane``
        objects (to measure tessellation error); other shapes stay meshes.
    distant : {"auto", "box", "envmap"}, keyword-only
        How a ``distant`` environment is represented (module docstring); ignored for ``box``.
    hide : iterable of str, keyword-only
        Names of objects to leave out.
    max_depth, spp, seed : int, keyword-only
        The ``path`` integrator's depth (``rr_depth`` is set to the same) and the sampler's
        sample count and seed.
    sampler : {"independent", "ldsampler"}, keyword-only
        Mitsuba's sampler plugin (:data:`compare.truth.groundtruth.SAMPLERS`).

    Returns
    -------
    dict
        Keys ``type``, ``integrator``, ``sensor``, the environment (``env-px`` ... ``env-nz``
        walls, or ``env-distant``), ``light-<i>`` directional emitters and
        ``object-<name>`` shapes (:func:`object_keys`).

    Raises
    ------
    InputError
        For an unknown option, a hidden name that is not an object, or a material with no
        exact Mitsuba counterpart (``diffuse`` with ``ks > 0``).
    """
    if geometry not in GEOMETRIES:
        raise InputError(f"unknown geometry {geometry!r} (expected one of {', '.join(GEOMETRIES)})")
    if distant not in DISTANT_MODES:
        raise InputError(f"unknown distant mode {distant!r} (expected one of {', '.join(DISTANT_MODES)})")
    hide = set(hide)
    unknown = hide - {obj.name for obj in scene.objects}
    if unknown:
        raise InputError(f"hide: no object named {', '.join(sorted(map(repr, unknown)))}")
    camera = scene.camera
    width, height = camera.resolution
    result = {
        "type": "scene",
        # -------------------- Integrator --------------------
        "integrator": {"type": "path", "max_depth": int(max_depth), "rr_depth": int(max_depth)},
        # -------------------- Sensor --------------------
        "sensor": {
            "type": "perspective",
            "fov": float(camera.fov),
            "fov_axis": "x",
            "near_clip": float(camera.near_clip),
            "far_clip": _far_clip(scene, distant),
            "to_world": mi.ScalarTransform4f().look_at(origin=list(camera.origin),
                                                       target=list(camera.target),
                                                       up=list(camera.up)),
            "film": {
                "type": "hdrfilm",
                "width": int(width),
                "height": int(height),
                "rfilter": {"type": "box"},
                "pixel_format": "rgb",
            },
            "sampler": {"type": sampler, "sample_count": int(spp), "seed": int(seed)},
        },
    }
    # -------------------- Environment --------------------
    result.update(_environment(scene, distant))
    # -------------------- Lights --------------------
    for i, light in enumerate(scene.lights):
        result[f"light-{i}"] = {
            "type": "directional",
            "direction": list(light.direction),
            "irradiance": _rgb(light.irradiance),
        }
    # -------------------- Objects --------------------
    keys = object_keys(scene)
    for i, (obj, mesh) in enumerate(zip(scene.objects, object_meshes(scene))):
        if obj.name in hide:
            continue
        bsdf, emitter = object_material(scene, i, geometry=geometry)
        shape = _analytic_shape(obj, mesh) if geometry == "analytic" else None
        if shape is None:
            result[keys[i]] = _mesh(keys[i], mesh, bsdf, emitter)
        else:
            shape["bsdf"] = bsdf
            if emitter is not None:
                shape["emitter"] = emitter
            result[keys[i]] = shape
    return result


def object_keys(scene: Scene) -> tuple[str, ...]:
    """The Mitsuba key (and XML id) of each object, in ``scene.objects`` order.

    A name made only of ASCII letters, digits, ``_`` and ``-`` gives ``object-<name>``. Any other
    name -- Mitsuba reserves ``.`` as the delimiter of object paths, and the XML export writes
    ``meshes/<key>.ply`` -- gives ``object-<name with every other character as _>-<the first 8 hex
    digits of the name's UTF-8 SHA-1>``, so ``"pane.v2"`` and ``"pane/v2"`` stay apart; a key that
    is still taken gets ``-2``, ``-3``, ... Scene names stay free; this tuple is the way back from a
    key to its object (``keys.index(key)``).

    Returns
    -------
    tuple of str
        One distinct key per object.
    """
    keys: list[str] = []
    for obj in scene.objects:
        key = OBJECT_PREFIX + obj.name
        if not obj.name or not set(obj.name) <= _KEY_CHARACTERS:
            safe = "".join(c if c in _KEY_CHARACTERS else "_" for c in obj.name)
            key = f"{OBJECT_PREFIX}{safe}-{hashlib.sha1(obj.name.encode('utf-8')).hexdigest()[:8]}"
        unique, n = key, 1
        while unique in keys:
            n += 1
            unique = f"{key}-{n}"
        keys.append(unique)
    return tuple(keys)


# --------------------------------------------------------------------------- environment

def _environment(scene: Scene, distant: str) -> dict:
    """The environment's entries: six emissive walls, or one ``envmap`` emitter."""
    env = scene.environment
    if env.kind == "box":
        return _walls(environment_cubemap(scene), np.asarray(env.center, float), env.half_size)
    if distant == "envmap" or (distant == "auto" and lat_long_source(env)):
        return {"env-distant": {
            "type": "envmap",
            "bitmap": mi.Bitmap(np.ascontiguousarray(environment_equirect(scene), dtype=np.float32)),
        }}
    # far away around the camera: parallax below 1e-6 radians per unit of the scene's extent
    centre = np.asarray(scene.camera.origin, float)
    return _walls(environment_cubemap(scene), centre, FAR_BOX_SCALE * scene_extent(scene, centre))


def _far_clip(scene: Scene, distant: str) -> float:
    """Mitsuba's far plane: 1e9, or beyond the farthest corner of the environment's walls when they lie
    farther (the ``path`` integrator clips its rays there; a far box of a scene larger than 1e3 would
    vanish)."""
    env, origin = scene.environment, np.asarray(scene.camera.origin, float)
    reach = scene_extent(scene, origin)                 # the objects
    if env.kind == "box":
        reach = max(reach, np.linalg.norm(np.asarray(env.center, float) - origin) + math.sqrt(3) * env.half_size)
    elif distant == "box" or (distant == "auto" and not lat_long_source(env)):
        reach = math.sqrt(3) * FAR_BOX_SCALE * reach
    return max(1.0e9, 2.0 * float(reach))


def lat_long_source(env) -> bool:
    """True for a distant environment whose truth is a lat-long image (an equirect, the sky): the
    ``"auto"`` mode draws it as Mitsuba's ``envmap``; a cube-face source as far walls."""
    return env.source[0] == "equirect" or env.source == ("procedural", "sky")


def _walls(cubemap: CubeMap, centre: np.ndarray, half_size: float) -> dict:
    """Six inward-facing rectangles ``centre +- half_size`` emitting the padded cube faces
    (:func:`envmap_core.environment.box_walls`: the rectangle's uv is ((x+1)/2, (y+1)/2) over its
    object space [-1, 1]^2 and a bitmap's row 0 is v = 0; its normal, the object +z, points into the box).
    """
    padded = cubemap.padded_faces
    walls = {}
    for f, (name, matrix) in enumerate(zip(_FACE_IDS, box_walls(centre, half_size, cubemap.face_size))):
        walls[ENV_WALL_PREFIX + name] = {
            "type": "rectangle",
            "to_world": mi.ScalarTransform4f(np.round(matrix, 12).tolist()),
            "bsdf": _black(),
            "emitter": {"type": "area", "radiance": _bitmap(padded[f])},
        }
    return walls


def scene_extent(scene: Scene, centre: np.ndarray) -> float:
    """The largest distance from ``centre`` to a vertex of the scene, at least 1."""
    distances = [np.max(np.linalg.norm(m.positions - centre, axis=1)) for m in object_meshes(scene)]
    return float(max([1.0, *distances]))


# --------------------------------------------------------------------------- materials

def object_material(scene: Scene, index: int, *, geometry: str = "mesh") -> tuple[dict, dict | None]:
    """(BSDF dict, area emitter dict or None) of ``scene.objects[index]``, as :func:`scene_dict` gives it.

    Raises
    ------
    InputError
        One line naming the file and key, for a material with no exact Mitsuba counterpart.
    """
    obj = scene.objects[index]
    analytic_sphere = geometry == "analytic" and obj.shape == "sphere" and _uniform_scale(obj) is not None
    return _material(obj.material, scene, analytic_sphere=analytic_sphere,
                     where=f"{scene.path.name}: objects[{index}].material")


def _material(material, scene: Scene, *, analytic_sphere: bool = False,
              where: str = "ground truth") -> tuple[dict, dict | None]:
    """(BSDF dict, area emitter dict or None) of a scene material; ``where`` starts an error message."""
    if isinstance(material, Mirror):
        if material.roughness > 0:
            return _rough_conductor(material.roughness), None
        return _conductor(1.0), None
    if isinstance(material, Glass):
        return _dielectric(material.ior, 1.0), None
    if isinstance(material, Texture):
        return _black(), _image_emitter(scene, material.image, 1.0, analytic_sphere)
    if isinstance(material, Diffuse):
        if material.ks > 0:
            raise InputError(f"{where}.ks: the ground truth has no exact Mitsuba counterpart of ks = "
                             f"{material.ks:g} > 0 (Phong highlights); set ks = 0")
        albedo = np.asarray(material.albedo, float)
        emitter = ({"type": "area", "radiance": _rgb(material.ka * albedo)} if material.ka > 0 else None)
        return _diffuse(material.kd * albedo), emitter
    if isinstance(material, Mix):
        parts = []
        if material.reflection > 0:
            parts.append((material.reflection, lambda w: _conductor(w)))
        if material.refraction > 0:
            parts.append((material.refraction, lambda w: _dielectric(material.ior, w)))
        if material.diffuse > 0:
            parts.append((material.diffuse, lambda w: _diffuse(w * np.asarray(material.albedo, float))))
        emitter = (_image_emitter(scene, material.image, material.texture, analytic_sphere)
                   if material.texture > 0 else None)
        return (_blend(parts) if parts else _black()), emitter
    raise InputError(f"no Mitsuba translation for material {type(material).__name__}")


def _blend(parts) -> dict:
    """``sum_i w_i B_i`` as nested ``blendbsdf``s; ``parts`` = [(w_i, make_i)], make_i(scale) -> B_i.

    blendbsdf(weight a, X, Y) = (1 - a) X + a Y. With W = sum w_i, rest = W - w_0:
    a = rest / W, X = make_0(W), Y = the blend of the rest with weights w_i W / rest, so every
    scale stays <= 1.
    """
    (w0, make0), rest = parts[0], parts[1:]
    if not rest:
        return make0(w0)
    total = sum(w for w, _ in parts)
    rest_total = total - w0
    return {
        "type": "blendbsdf",
        "weight": rest_total / total,
        "bsdf_0": make0(total),
        "bsdf_1": _blend([(w * total / rest_total, make) for w, make in rest]),
    }


def _conductor(scale: float) -> dict:
    bsdf = {"type": "conductor", "material": "none"}
    if scale != 1.0:
        bsdf["specular_reflectance"] = _rgb(scale)
    return bsdf


def _rough_conductor(roughness: float) -> dict:
    """The white GGX conductor of perceptual ``roughness`` (alpha = roughness^2, envmap_core.ggx)."""
    return {"type": "roughconductor", "material": "none", "distribution": "ggx",
            "alpha": float(roughness) ** 2}


def _dielectric(ior: float, scale: float) -> dict:
    bsdf = {"type": "dielectric", "int_ior": float(ior), "ext_ior": 1.0}
    if scale != 1.0:
        bsdf["specular_reflectance"] = _rgb(scale)
        bsdf["specular_transmittance"] = _rgb(scale)
    return bsdf


def _diffuse(reflectance) -> dict:
    return {"type": "diffuse", "reflectance": _rgb(reflectance)}


def _black() -> dict:
    """A BSDF that reflects nothing (for emitters that only emit)."""
    return _diffuse(0.0)


def _image_emitter(scene: Scene, image: str, scale: float, analytic_sphere: bool) -> dict:
    """An area emitter whose radiance is ``scale`` times the image at the surface's uv."""
    pixels = read_image(resolve_path(scene.path, image)) * np.float32(scale)
    texture = _bitmap(pixels)
    if analytic_sphere:
        # Mitsuba's sphere runs u the other way round the pole axis than envmap_core's mesh
        texture["to_uv"] = mi.ScalarTransform3f().translate([1.0, 0.0]).scale([-1.0, 1.0])
    return {"type": "area", "radiance": texture}


def _bitmap(pixels: np.ndarray) -> dict:
    """A linear float texture, row 0 at v = 0, bilinear, clamped at the borders."""
    return {
        "type": "bitmap",
        "bitmap": mi.Bitmap(np.ascontiguousarray(pixels, dtype=np.float32)),
        "raw": True,
        "filter_type": "bilinear",
        "wrap_mode": "clamp",
    }


def _rgb(value) -> dict:
    return {"type": "rgb", "value": [float(x) for x in np.broadcast_to(np.asarray(value, float), (3,))]}


# --------------------------------------------------------------------------- geometry

def _mesh(name: str, mesh, bsdf: dict, emitter: dict | None):
    """A Python-built ``mi.Mesh`` of a world-space mesh (vertex normals and uvs, to_world identity)."""
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    if emitter is not None:
        props["emitter"] = mi.load_dict(emitter)
    props["face_normals"] = False
    shape = mi.Mesh(name, vertex_count=len(mesh.positions), face_count=len(mesh.triangles), props=props,
                    has_vertex_normals=True, has_vertex_texcoords=True)
    params = mi.traverse(shape)
    params["vertex_positions"] = _buffer(mesh.positions, np.float32)
    params["vertex_normals"] = _buffer(mesh.normals, np.float32)
    params["vertex_texcoords"] = _buffer(mesh.uvs, np.float32)
    params["faces"] = _buffer(mesh.triangles, np.uint32)
    params.update()
    return shape


def _buffer(array: np.ndarray, dtype):
    flat = np.ascontiguousarray(np.asarray(array).ravel(), dtype=dtype)
    if mi.variant().startswith("scalar"):
        return flat
    return (mi.UInt32 if dtype == np.uint32 else mi.Float)(flat)


def _uniform_scale(obj) -> float | None:
    scale = np.broadcast_to(np.asarray(obj.scale, float), (3,))
    return float(scale[0]) if np.all(scale == scale[0]) and scale[0] > 0 else None


def _analytic_shape(obj, mesh) -> dict | None:
    """Mitsuba's own sphere or rectangle for a sphere or plane object, else None (stays a mesh)."""
    if obj.shape == "sphere":
        radius = _uniform_scale(obj)
        if radius is None:
            raise InputError(f"geometry 'analytic': sphere {obj.name!r} needs a positive uniform scale")
        # envmap_core's sphere has its poles on object +-y; Mitsuba's on local +-z
        to_world = (mi.ScalarTransform4f().translate(list(obj.position))
                    .rotate([0, 0, 1], obj.rotation[2]).rotate([0, 1, 0], obj.rotation[1])
                    .rotate([1, 0, 0], obj.rotation[0]).scale(radius).rotate([1, 0, 0], -90.0))
        return {"type": "sphere", "to_world": to_world}
    if obj.shape == "plane":
        # the rectangle's object (x, y) has uv ((x+1)/2, (y+1)/2): match the mesh's corners by uv
        corners = [mesh.positions[np.argmin(np.abs(mesh.uvs - uv).sum(axis=1))].astype(float)
                   for uv in ((0, 0), (1, 0), (0, 1))]
        p00, p10, p01 = corners
        normal = mesh.normals[0].astype(float)
        matrix = np.eye(4)
        matrix[:3, 0] = (p10 - p00) / 2
        matrix[:3, 1] = (p01 - p00) / 2
        matrix[:3, 2] = normal
        matrix[:3, 3] = (p10 + p01) / 2
        # Mitsuba's rectangle takes its normal from the third column, whatever the handedness
        return {"type": "rectangle", "to_world": mi.ScalarTransform4f(matrix.tolist())}
    return None
