"""Scene files: TOML (``schema = 1``) parsed into frozen, validated dataclasses.

Both renderers read a scene only through this module, so that the cube-map
renderer and the Mitsuba ground truth see the same camera, environment, objects
and lights. The vocabulary is documented for users in ``scenes/README.md``.

Every default is declared once, as the default of its dataclass field; a scene
file names only what it uses. Parsing is strict: an unknown key, a wrong type,
a value out of range, a contradiction (an image given to a material that does
not use it), a missing or unreadable image, or NaN/Inf pixels in an image all
raise :class:`SceneError`, whose one-line message names the file and the key
path, e.g. ``flat_mirror.toml: objects[1].materal: unknown key (did you mean
'material'?)``.

Validation also covers what the renderers will compute, in float32 (both the
cube-map renderer and Mitsuba's ``llvm_ad_rgb`` do): every number fits float32,
the world coordinates of the objects' transformed bounds, the camera and the
environment box stay within :data:`MAX_COORDINATE`, every length that must be
resolved (an object's size, the camera's distance to its target, the box's half
size, the near plane) is at least :data:`MIN_LENGTH` and, but for the near plane,
at least :data:`RELATIVE_PRECISION` of the coordinates it sits at (float32 keeps
7 digits: a sphere of radius 1e-3 at x = 1e6 would collapse), directions have a
length in [:data:`MIN_LENGTH`, :data:`MAX_COORDINATE`], radiances (image texels,
irradiance) are at most :data:`MAX_RADIANCE`, and an OBJ file is read and checked.
A scene that loads therefore renders with finite pixels in both renderers.

Units: lengths in world units, angles in degrees, colours linear RGB. World
space is right-handed with +Y up (Mitsuba's and OpenGL's convention).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .image_io import ImageError, check_finite, read_image
from .mesh import load_obj, rotation_matrix, teapot_bounds
from .resources import teapot_path
from .shading import FRESNEL_MODES
from . import validate
from .validate import KeyPath, KeyPathError, first_line, read_toml, show

__all__ = [
    "SCHEMA", "SceneError", "Camera", "Sky", "Environment", "Mirror", "Glass", "Texture", "Diffuse",
    "Mix", "Material", "Object", "DirectionalLight", "GroundTruth", "MAX_DEPTH", "Display", "TONEMAPS", "EXPOSURE_RANGE",
    "Scene", "load_scene", "parse_scene",
    "Expect", "EXPECT_METRICS", "scene_to_dict", "dump_scene", "with_overrides", "scene_digest", "resolve_path",
    "ENVIRONMENT_KINDS", "SHAPES", "DEFAULT_TESSELLATION", "PROCEDURAL_SOURCES", "MIX_SOURCES",
    "FLOAT32_MAX", "MAX_COORDINATE", "MIN_LENGTH", "RELATIVE_PRECISION", "MAX_RADIANCE", "IOR_RANGE",
    "FOV_RANGE", "MAX_SHININESS", "object_bounds", "reflects", "refracts", "is_rough", "has_glass",
    "has_rough_surfaces",
]

SCHEMA = 1
ENVIRONMENT_KINDS = ("box", "distant")
SHAPES = ("sphere", "plane", "box", "teapot", "mesh")
PROCEDURAL_SOURCES = ("grid", "gradient", "sky")
MIX_SOURCES = ("reflection", "refraction", "texture", "diffuse")
_ENV_SOURCES = ("faces", "cross", "equirect", "procedural")
DEFAULT_TESSELLATION = {"sphere": 64, "plane": 1, "teapot": 16}   # per shape that takes one

# What the float32 renderers can compute (module docstring); each bound leaves float32 room to spare,
# so that squares and products of coordinates (dot products, edge functions, ray-triangle tests) stay finite.
FLOAT32_MAX = float(np.finfo(np.float32).max)   # 3.4e38: every number of a scene file
MAX_COORDINATE = 1e9          # world units: |x| of every object bound, camera point and box corner
MIN_LENGTH = 1e-12            # world units: the smallest length that is resolved (its cube is a float32)
RELATIVE_PRECISION = 1e-6     # float32 keeps 7 digits: lengths >= this times the largest coordinate
MAX_RADIANCE = 1e20           # image texels and irradiance
IOR_RANGE = (1e-3, 1e3)       # glass; Fresnel's eta and eta^2 stay finite in float32
FOV_RANGE = (1e-3, 179.999)   # degrees: the focal length W / (2 tan(fov / 2)) stays finite and non-zero
MAX_SHININESS = 1e6
MAX_DEPTH = 1024              # [groundtruth] max_depth: path segments of Mitsuba's integrators
# [display] tone mappers (each defined in compare.scoring.display) and the exposure range, EV
TONEMAPS = ("clip", "aces", "agx", "khronos_pbr_neutral")
EXPOSURE_RANGE = (-20.0, 20.0)


class SceneError(ValueError):
    """A scene file is invalid; the message is one line naming the file and the key path."""


# --------------------------------------------------------------------------- value parsers
# Each parser takes (value, where) and returns the checked value or fails at ``where``
# (:meth:`KeyPath.fail`); the generic checks are :mod:`envmap_core.validate`'s.

def _number(value, where):
    return float(validate.number(value, where))


def _real(lo=-math.inf, hi=math.inf, *, lo_open=False, hi_open=False):
    def parse(value, where):
        return float(validate.number(value, where, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open))
    return parse


def _integer(lo=-math.inf, hi=math.inf):
    def parse(value, where):
        return validate.integer(value, where, lo=lo, hi=hi)
    return parse


def _vector(n, element=_number):
    def parse(value, where):
        if not isinstance(value, list) or len(value) != n:
            where.fail(f"expected a list of {n} numbers, got {show(value)}")
        return tuple(element(v, where) for v in value)
    return parse


def _colour(value, where):
    """A linear RGB colour: one number (grey) or three, each >= 0."""
    rgb = (_number(value, where),) * 3 if not isinstance(value, list) else _vector(3)(value, where)
    if min(rgb) < 0:
        where.fail(f"colour components must be >= 0, got {list(rgb)}")
    return rgb


def _albedo(value, where):
    """A reflectance: a colour with components <= 1 (a surface reflects at most the light it receives)."""
    rgb = _colour(value, where)
    if max(rgb) > 1:
        where.fail(f"an albedo reflects at most all light: components must be <= 1, got {list(rgb)}")
    return rgb


def _radiance(value, where):
    rgb = _colour(value, where)
    if max(rgb) > MAX_RADIANCE:
        where.fail(f"colour components must be <= {MAX_RADIANCE:g}, got {list(rgb)}")
    return rgb


def _scale(value, where):
    """A uniform scale (one number) or one per axis; never zero."""
    xyz = (_number(value, where),) * 3 if not isinstance(value, list) else _vector(3)(value, where)
    if 0.0 in xyz:
        where.fail("scale must be non-zero")
    return xyz[0] if len(set(xyz)) == 1 and not isinstance(value, list) else xyz


def _unit_direction(value, where):
    d = _vector(3)(value, where)
    length = math.hypot(*d)
    if length < MIN_LENGTH:
        where.fail("direction must be non-zero" + (f" (length {length:g} < {MIN_LENGTH:g})" if length else ""))
    if length > MAX_COORDINATE:
        where.fail(f"direction must have a length <= {MAX_COORDINATE:g}, got {length:g}")
    return d


def _choice(*options):
    def parse(value, where):
        return validate.choice(value, options, where)
    return parse


_string = validate.string


def _spec(default=dataclasses.MISSING, parse: Callable = _number, **kwargs):
    """A dataclass field with its single default and its parser."""
    if isinstance(default, (list, dict)):
        raise TypeError("use tuples for defaults")
    return field(default=default, metadata={"parse": parse}, **kwargs)


# --------------------------------------------------------------------------- the scene model

@dataclass(frozen=True)
class Camera:
    """A perspective pinhole camera (Mitsuba's ``perspective`` sensor; see :mod:`envmap_core.camera`)."""
    origin: tuple[float, float, float] = _spec((0.0, 1.0, 6.0), _vector(3))   # eye position, world
    target: tuple[float, float, float] = _spec((0.0, 0.5, 0.0), _vector(3))   # looked-at point, world
    up: tuple[float, float, float] = _spec((0.0, 1.0, 0.0), _unit_direction)  # approximate up, world
    fov: float = _spec(40.0, _real(*FOV_RANGE))                             # horizontal, degrees
    resolution: tuple[int, int] = _spec((512, 512), _vector(2, _integer(1, 16384)))  # width, height
    near_clip: float = _spec(0.01, _real(MIN_LENGTH, MAX_COORDINATE))        # Mitsuba's default


@dataclass(frozen=True)
class Sky:
    """Parameters of Mitsuba's ``sunsky`` emitter, baked into an equirect for ``procedural = "sky"``."""
    sun_direction: tuple[float, float, float] = _spec((0.3, 0.6, -0.75), _unit_direction)  # towards the sun
    turbidity: float = _spec(3.0, _real(1, 10))
    resolution: tuple[int, int] = _spec((512, 256), _vector(2, _integer(8, 8192)))  # equirect width, height


@dataclass(frozen=True)
class Environment:
    """What surrounds the scene: exactly one image source, shown as a box or at infinity.

    ``kind = "box"``: six emissive walls of the axis-aligned cube ``center +- half_size``
    (the seed's distance d); ``"distant"``: the same directions at infinity.
    """
    kind: str = _spec("box", _choice(*ENVIRONMENT_KINDS))
    center: tuple[float, float, float] = _spec((0.0, 0.0, 0.0), _vector(3))
    half_size: float = _spec(100.0, _real(MIN_LENGTH, MAX_COORDINATE))
    faces: str | None = _spec(None, _string)        # image pattern with {face} in px nx py ny pz nz
    cross: str | None = _spec(None, _string)        # horizontal-cross image
    equirect: str | None = _spec(None, _string)     # Mitsuba lat-long image
    procedural: str | None = _spec(None, _choice(*PROCEDURAL_SOURCES))
    face_size: int = _spec(256, _integer(1, 8192))  # cube-map face resolution, texels
    sky: Sky | None = _spec(None, None)             # only with procedural = "sky"

    @property
    def source(self) -> tuple[str, str]:
        """(kind of source, its value), e.g. ("faces", "assets/room/{face}.png")."""
        return next((name, getattr(self, name)) for name in _ENV_SOURCES if getattr(self, name))


@dataclass(frozen=True)
class Mirror:
    """A white conductor (Fresnel 1): a perfect mirror at ``roughness = 0`` (Mitsuba: ``conductor``,
    ``material = "none"``), else GGX of ``alpha = roughness^2`` (``roughconductor``, ``distribution = "ggx"``).

    ``roughness`` is perceptual roughness, as engines take it (:mod:`envmap_core.ggx`).
    """
    type: str = field(default="mirror", init=False)
    roughness: float = _spec(0.0, _real(0, 1))


@dataclass(frozen=True)
class Glass:
    """A smooth dielectric of index ``ior`` in vacuum (outside index exactly 1)."""
    type: str = field(default="glass", init=False)
    ior: float = _spec(1.5, _real(*IOR_RANGE))


@dataclass(frozen=True)
class Texture:
    """An unlit image: radiance = the texel at the surface's uv (row 0 = v 0)."""
    type: str = field(default="texture", init=False)
    image: str = _spec(parse=_string)


@dataclass(frozen=True)
class Diffuse:
    """The seed's Phong terms over a Lambertian albedo, lit by the scene's directional lights.

    Radiance = albedo * (ka + kd * sum_l E_l max(0, n.l) / pi) + ks * sum_l E_l max(0, r.l)^shininess.
    """
    type: str = field(default="diffuse", init=False)
    albedo: tuple[float, float, float] = _spec((0.5, 0.5, 0.5), _albedo)
    ka: float = _spec(0.0, _real(0, 1))
    kd: float = _spec(1.0, _real(0, 1))
    ks: float = _spec(0.0, _real(0, 1))
    shininess: float = _spec(32.0, _real(0, MAX_SHININESS, lo_open=True))


@dataclass(frozen=True)
class Mix:
    """The seed's IV.B: K = sum c_i K_i over reflection, refraction, texture and diffuse (sum c_i = 1)."""
    type: str = field(default="mix", init=False)
    reflection: float = _spec(0.0, _real(0, 1))
    refraction: float = _spec(0.0, _real(0, 1))
    texture: float = _spec(0.0, _real(0, 1))
    diffuse: float = _spec(0.0, _real(0, 1))
    ior: float | None = _spec(None, _real(*IOR_RANGE))                      # refraction's index
    image: str | None = _spec(None, _string)                                 # texture's image
    albedo: tuple[float, float, float] | None = _spec(None, _albedo)        # diffuse's albedo

    @property
    def weights(self) -> dict[str, float]:
        """The non-zero weights, by source name."""
        return {name: getattr(self, name) for name in MIX_SOURCES if getattr(self, name) > 0}


Material = Mirror | Glass | Texture | Diffuse | Mix
_MATERIALS = {cls.__dataclass_fields__["type"].default: cls for cls in (Mirror, Glass, Texture, Diffuse, Mix)}


@dataclass(frozen=True)
class Object:
    """A triangle mesh placed in the world: p_world = position + Rz Ry Rx (scale * p_object)."""
    name: str = _spec(parse=_string)
    shape: str = _spec(parse=_choice(*SHAPES))
    material: Material = _spec(parse=None)
    tessellation: int | None = _spec(None, _integer(1, 4096))   # DEFAULT_TESSELLATION[shape] when absent
    path: str | None = _spec(None, _string)                     # OBJ file, shape = "mesh" only
    position: tuple[float, float, float] = _spec((0.0, 0.0, 0.0), _vector(3))
    rotation: tuple[float, float, float] = _spec((0.0, 0.0, 0.0), _vector(3))  # degrees about x, y, z
    scale: float | tuple[float, float, float] = _spec(1.0, _scale)


@dataclass(frozen=True)
class DirectionalLight:
    """A light at infinity (Mitsuba ``directional``): ``direction`` is the way the light travels."""
    type: str = field(default="directional", init=False)
    direction: tuple[float, float, float] = _spec((0.0, -1.0, 0.0), _unit_direction)
    irradiance: tuple[float, float, float] = _spec((1.0, 1.0, 1.0), _radiance)


@dataclass(frozen=True)
class GroundTruth:
    """How Mitsuba renders the scene's truth (``[groundtruth]``); the cube-map renderer ignores it.

    ``max_depth``: path segments, Mitsuba's meaning (1 = emitters seen directly, 2 = one bounce to
    an emitter, ...); ``None`` takes ``compare.truth.groundtruth.default_max_depth`` from the materials. A
    smaller value declares a restricted path set as the scene's truth (every reference and the
    path-tracing ladder follow it), e.g. 2: no object seen in another.
    """
    max_depth: int | None = _spec(None, _integer(1, MAX_DEPTH))

    @property
    def is_default(self) -> bool:
        return self.max_depth is None


@dataclass(frozen=True)
class Display:
    """How the scored images are shown (``[display]``): linear radiance times ``2^exposure``, then the
    tone mapper ``tonemap`` (:data:`TONEMAPS`; ``"clip"`` clips to [0, 1]), then sRGB-encoded.

    Only the picture metrics (PSNR, SSIM, LDR-FLIP) and the report's viewer read it; it changes no
    render (left out of :func:`scene_digest`). The tone mappers: ``compare.scoring.display``.
    """
    exposure: float = _spec(0.0, _real(*EXPOSURE_RANGE))     # EV: stops, the radiance is scaled by 2^exposure
    tonemap: str = _spec("clip", _choice(*TONEMAPS))

    @property
    def is_default(self) -> bool:
        return self == Display()


# the scores a claim may name (compare.scoring.metrics: whole image and inside the object mask; a test pins
# the two lists equal); for FLIP, HDR-FLIP, relMSE and the EV error lower is better
EXPECT_METRICS = ("psnr", "psnr_masked", "ssim", "ssim_masked", "flip", "flip_masked", "hdr_flip", "hdr_flip_masked",
                  "relmse", "relmse_masked", "ev_error", "ev_error_masked")
EXPECT_TRUTHS = ("all", "two_transmissions")     # the reference a claim is scored against


@dataclass(frozen=True)
class Expect:
    """A claim about the scene's scores, checked by the report (``[[expect]]``).

    Either a comparison, ``better`` beats ``than`` by at least ``by`` on ``metric`` (dB for PSNR;
    for FLIP and relMSE "beats" means lower), or a bound, ``method`` scores ``at_least`` /
    ``at_most`` on ``metric``. Method names are checked against the registry when the report runs.
    """
    metric: str = _spec(parse=_choice(*EXPECT_METRICS))
    better: str | None = _spec(None, _string)
    than: str | None = _spec(None, _string)
    by: float | None = _spec(None, _real(0))                 # comparison only; default 0
    method: str | None = _spec(None, _string)
    at_least: float | None = _spec(None, _number)
    at_most: float | None = _spec(None, _number)
    fresnel: str | None = _spec(None, _choice(*FRESNEL_MODES))       # glass scenes; none: every mode
    than_fresnel: str | None = _spec(None, _choice(*FRESNEL_MODES))  # ``than``'s mode; default ``fresnel``
    truth: str = _spec("all", _choice(*EXPECT_TRUTHS))

    @property
    def methods(self) -> tuple[str, ...]:
        """The method names the claim reads."""
        return (self.method,) if self.method else (self.better, self.than)


@dataclass(frozen=True)
class Scene:
    """A whole scene; ``path`` is the file it came from (relative paths resolve against its folder)."""
    camera: Camera
    environment: Environment
    objects: tuple[Object, ...]
    lights: tuple[DirectionalLight, ...] = ()
    description: str = ""
    path: Path = field(default=Path("scene.toml"), compare=False)
    expect: tuple[Expect, ...] = ()       # claims checked by the report; they change no render
    groundtruth: GroundTruth = GroundTruth()   # the truth's settings (Mitsuba only)
    display: Display = Display()          # how the scored images are shown; changes no render

    @property
    def name(self) -> str:
        return self.path.stem

    @property
    def base_dir(self) -> Path:
        return self.path.parent


# --------------------------------------------------------------------------- what a scene holds

def reflects(material: Material) -> bool:
    """True for a mirror and a mix with a reflection weight: the material shows the mirror direction."""
    return isinstance(material, Mirror) or (isinstance(material, Mix) and material.reflection > 0)


def refracts(material: Material) -> bool:
    """True for glass and a mix with a refraction weight: the material shows the refracted direction."""
    return isinstance(material, Glass) or (isinstance(material, Mix) and material.refraction > 0)


def is_rough(material: Material) -> bool:
    """True for a mirror with ``roughness > 0``: no delta lobe (only a path tracer renders it)."""
    return isinstance(material, Mirror) and material.roughness > 0


def has_glass(scene: Scene) -> bool:
    """True when an object refracts (:func:`refracts`): the Fresnel modes matter."""
    return any(refracts(o.material) for o in scene.objects)


def has_rough_surfaces(scene: Scene) -> bool:
    """True when an object is a rough mirror (:func:`is_rough`): the deterministic integrator cannot render it."""
    return any(is_rough(o.material) for o in scene.objects)


# --------------------------------------------------------------------------- parsing

def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene file.

    Raises
    ------
    SceneError
        One line naming the file and the key path, for any problem with the file.
    """
    return parse_scene(read_toml(path, error=SceneError), path)


def parse_scene(data: dict[str, Any], path: str | Path = "scene.toml") -> Scene:
    """Validate a scene given as the dict that ``tomllib`` reads; ``path`` names it in errors."""
    path = Path(path)
    where = KeyPath(path.name, "")
    try:
        return _parse_root(data, where, path)
    except KeyPathError as error:
        raise SceneError(str(error)) from None


def _parse_root(data, where: KeyPath, path: Path) -> Scene:
    validate.check_keys(data, ("schema", "description", "camera", "environment", "objects", "lights", "expect",
                       "groundtruth", "display"), where)
    if "schema" not in data:
        where.fail(f"missing key 'schema' (this version reads schema = {SCHEMA})")
    if data["schema"] != SCHEMA:
        (where / "schema").fail(f"unsupported schema {show(data['schema'])} (this version reads {SCHEMA})")
    camera = _parse_dataclass(Camera, validate.table(data, "camera", where), where / "camera")
    environment = _parse_environment(validate.table(data, "environment", where), where / "environment", path)
    objects = tuple(_parse_object(table, where / "objects" / i, path)
                    for i, table in enumerate(_array_of_tables(data, "objects", where, required=True)))
    _check_unique_names(objects, where)
    lights = tuple(_parse_light(table, where / "lights" / i)
                   for i, table in enumerate(_array_of_tables(data, "lights", where, required=False)))
    description = _string(data["description"], where / "description") if "description" in data else ""
    groundtruth = _parse_dataclass(GroundTruth, validate.table(data, "groundtruth", where, required=False),
                                   where / "groundtruth")
    display = _parse_dataclass(Display, validate.table(data, "display", where, required=False), where / "display")
    scene = Scene(camera, environment, objects, lights, description, path, groundtruth=groundtruth, display=display)
    _check_float32(scene, where)          # first: the arithmetic below stays finite in float64
    _check_camera(scene.camera, where / "camera")
    _check_lights_used(scene, where)
    _check_renderable(scene, where)
    expect = tuple(_parse_expect(table, where / "expect" / i, scene)
                   for i, table in enumerate(_array_of_tables(data, "expect", where, required=False)))
    return dataclasses.replace(scene, expect=expect)


def _parse_expect(table: dict, where: KeyPath, scene: Scene) -> Expect:
    expect = _parse_dataclass(Expect, table, where)
    comparison = [k for k in ("better", "than", "by", "than_fresnel") if getattr(expect, k) is not None]
    bound = [k for k in ("method", "at_least", "at_most") if getattr(expect, k) is not None]
    if comparison and bound:
        (where / bound[0]).fail(f"not with '{comparison[0]}': a claim is either better/than/by or "
                                "method/at_least/at_most")
    if not comparison and not bound:
        where.fail("missing keys: give better and than (and by), or method and at_least or at_most")
    if comparison:
        for key in ("better", "than"):
            if getattr(expect, key) is None:
                where.fail(f"missing key '{key}'")
    else:
        if expect.method is None:
            where.fail("missing key 'method'")
        if expect.at_least is None and expect.at_most is None:
            where.fail("missing key 'at_least' or 'at_most'")
        if expect.at_least is not None and expect.at_most is not None and expect.at_least > expect.at_most:
            (where / "at_most").fail(f"below at_least ({expect.at_most:g} < {expect.at_least:g})")
    if not has_glass(scene):
        for key in ("fresnel", "than_fresnel"):
            if getattr(expect, key) is not None:
                (where / key).fail("only on a scene with glass (Fresnel modes are measured there only)")
        if expect.truth != "all":
            (where / "truth").fail(f"{expect.truth!r} only on a scene with glass")
    if expect.truth == "two_transmissions" and not expect.metric.endswith("_masked"):
        (where / "metric").fail("the two-transmission truth is scored inside the mask only (a *_masked metric)")
    return expect


def _array_of_tables(data, key, where, *, required) -> list[dict]:
    if required and not data.get(key):
        where.fail(f"missing [[{key}]]: a scene needs at least one")
    return validate.array_of_tables(data, key, where)


def _parse_dataclass(cls, table: dict, where: KeyPath, *, parsed=None):
    """Build ``cls`` from ``table`` with each field's parser; absent keys take the field's default.

    ``parsed`` holds fields already parsed by the caller (nested tables).
    """
    parsed = parsed or {}
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init and f.name not in parsed}
    validate.check_keys(table, tuple(fields) + tuple(parsed), where)
    values = dict(parsed)
    for name, f in fields.items():
        if name in table:
            values[name] = f.metadata["parse"](table[name], where / name)
        elif f.default is dataclasses.MISSING:
            where.fail(f"missing key '{name}'")
    return cls(**values)


def _check_camera(camera: Camera, where: KeyPath):
    forward = np.subtract(camera.target, camera.origin)
    if np.linalg.norm(forward) < 1e-12:
        (where / "target").fail("target coincides with origin")
    if np.linalg.norm(np.cross(forward / np.linalg.norm(forward), camera.up)) < 1e-6 * np.linalg.norm(camera.up):
        (where / "up").fail("up is parallel to the viewing direction")


def _parse_environment(table: dict, where: KeyPath, path: Path) -> Environment:
    env = _parse_dataclass(Environment, table, where, parsed={"sky": None})
    given = [name for name in _ENV_SOURCES if getattr(env, name) is not None]
    if len(given) != 1:
        where.fail(f"give exactly one image source of {', '.join(_ENV_SOURCES)}"
                   + (f" (got {', '.join(given)})" if given else ""))
    if "sky" in table:
        if env.procedural != "sky":
            (where / "sky").fail('only used with procedural = "sky"')
        sky = _parse_dataclass(Sky, validate.table(table, "sky", where), where / "sky")
        env = dataclasses.replace(env, sky=sky)
    elif env.procedural == "sky":
        env = dataclasses.replace(env, sky=Sky())
    if env.faces is not None:
        if "{face}" not in env.faces:
            (where / "faces").fail("pattern must contain {face}")
        for face in ("px", "nx", "py", "ny", "pz", "nz"):
            _check_image(path, env.faces.replace("{face}", face), where / "faces")
    for name in ("cross", "equirect"):
        if getattr(env, name) is not None:
            _check_image(path, getattr(env, name), where / name)
    return env


def _parse_object(table: dict, where: KeyPath, path: Path) -> Object:
    validate.check_keys(table, tuple(f.name for f in dataclasses.fields(Object)), where)
    material = _parse_material(table.get("material"), where / "material", path)
    obj = _parse_dataclass(Object, table, where, parsed={"material": material})
    if obj.tessellation is None and obj.shape in DEFAULT_TESSELLATION:
        obj = dataclasses.replace(obj, tessellation=DEFAULT_TESSELLATION[obj.shape])
    if obj.shape == "mesh":
        if obj.path is None:
            where.fail('shape "mesh" needs path = "file.obj"')
        resolved = resolve_path(path, obj.path)
        if not resolved.is_file():
            (where / "path").fail(f"no such file {obj.path!r}")
        _obj_bounds(resolved, where / "path", obj.path)     # read once here: a bad file is refused at load
    elif obj.path is not None:
        (where / "path").fail(f'only used with shape = "mesh", not {obj.shape!r}')
    if obj.tessellation is not None and obj.shape in ("box", "mesh"):
        (where / "tessellation").fail(f"not used by shape {obj.shape!r}")
    if obj.shape == "sphere" and obj.tessellation < 2:
        (where / "tessellation").fail(f"a sphere needs at least 2, got {obj.tessellation}")
    return obj


def _parse_material(table, where: KeyPath, path: Path) -> Material:
    if table is None:
        where.fail("missing key (e.g. material = { type = \"mirror\" })")
    if not isinstance(table, dict):
        where.fail(f"expected a table, got {show(table)}")
    kind = table.get("type")
    if kind not in _MATERIALS:
        (where / "type").fail(f"expected one of {', '.join(map(repr, _MATERIALS))}, got {show(kind)}")
    material = _parse_dataclass(_MATERIALS[kind], {k: v for k, v in table.items() if k != "type"}, where)
    if isinstance(material, Mix):
        material = _check_mix(material, where)
    for key in ("image",):
        if getattr(material, key, None) is not None:
            _check_image(path, material.image, where / key)
    return material


def _check_mix(mix: Mix, where: KeyPath) -> Mix:
    total = sum(getattr(mix, name) for name in MIX_SOURCES)
    if abs(total - 1.0) > 1e-6:
        where.fail(f"weights {', '.join(MIX_SOURCES)} must sum to 1, got {total:.9g}")
    needs = {"ior": "refraction", "image": "texture", "albedo": "diffuse"}
    for key, source in needs.items():
        used = getattr(mix, source) > 0
        if getattr(mix, key) is not None and not used:
            (where / key).fail(f"given but the {source} weight is 0")
    if mix.texture > 0 and mix.image is None:
        where.fail("the texture weight needs image = \"file\"")
    defaults = {"ior": Glass().ior, "albedo": Diffuse().albedo}   # the same defaults as the pure materials
    return dataclasses.replace(mix, **{key: value for key, value in defaults.items()
                                       if getattr(mix, key) is None and getattr(mix, needs[key]) > 0})


def _parse_light(table: dict, where: KeyPath) -> DirectionalLight:
    if table.get("type", "directional") != "directional":
        (where / "type").fail(f"expected 'directional', got {show(table.get('type'))}")
    return _parse_dataclass(DirectionalLight, {k: v for k, v in table.items() if k != "type"}, where)


def _check_unique_names(objects, where: KeyPath):
    seen = set()
    for i, obj in enumerate(objects):
        if obj.name in seen:
            (where / "objects" / i / "name").fail(f"duplicate object name {obj.name!r}")
        seen.add(obj.name)


def _check_lights_used(scene: Scene, where: KeyPath):
    lit = any(isinstance(o.material, Diffuse) or (isinstance(o.material, Mix) and o.material.diffuse > 0)
              for o in scene.objects)
    if scene.lights and not lit:
        (where / "lights").fail("no diffuse material uses these lights")


def resolve_path(scene_path: str | Path, relative: str) -> Path:
    """A path from a scene file, resolved against the scene file's folder."""
    return (Path(scene_path).parent / relative).resolve()


def _check_image(scene_path: Path, relative: str, where: KeyPath):
    resolved = resolve_path(scene_path, relative)
    if not resolved.is_file():
        where.fail(f"no such image {relative!r}")
    stat = resolved.stat()
    problem = _image_problem(resolved, stat.st_mtime_ns, stat.st_size)
    if problem is not None:
        where.fail(problem.replace(str(resolved), relative).replace("{image}", relative))


@functools.lru_cache(maxsize=256)
def _image_problem(path: Path, mtime_ns: int, size: int) -> str | None:
    """What is wrong with an image file ("{image}" standing for its name), or None; cached per file version."""
    try:
        pixels = read_image(path)
        check_finite(pixels, "{image}")
    except ImageError as error:
        return first_line(error)
    largest = float(np.abs(pixels).max()) if pixels.size else 0.0
    if largest > MAX_RADIANCE:
        return f"{{image}}: pixel values must be <= {MAX_RADIANCE:g}, got {largest:g}"
    return None


# --------------------------------------------------------------------------- what the renderers compute

MAX_TRIANGLES = 1 << 24       # the renderers' index spaces and memory are sized for this many


def _check_float32(scene: Scene, where: KeyPath):
    """Every number of the scene within float32 range (both renderers compute in float32)."""
    def visit(value, at: KeyPath):
        if dataclasses.is_dataclass(value):
            for f in dataclasses.fields(value):
                visit(getattr(value, f.name), at / f.name)
        elif isinstance(value, tuple):
            for v in value:
                visit(v, at)
        elif isinstance(value, float) and abs(value) > FLOAT32_MAX:
            at.fail(f"must fit float32 (|x| <= {FLOAT32_MAX:.3g}), got {value:g}")
    visit(scene.camera, where / "camera")
    visit(scene.environment, where / "environment")
    for i, obj in enumerate(scene.objects):
        visit(obj, where / "objects" / i)
    for i, light in enumerate(scene.lights):
        visit(light, where / "lights" / i)


def _check_renderable(scene: Scene, where: KeyPath):
    """World coordinates within MAX_COORDINATE; each resolved length above MIN_LENGTH and above the
    float32 precision of the coordinates it sits at; a triangle budget (module docstring)."""
    camera, env = scene.camera, scene.environment

    def coordinates(value: float, at: KeyPath):
        if value > MAX_COORDINATE:
            at.fail(f"world coordinates reach {value:.3g}, beyond the {MAX_COORDINATE:g} the float32 renderers "
                    "resolve (scale the scene down)")

    def resolved(length: float, at_coordinate: float, at: KeyPath, what: str):
        floor = max(MIN_LENGTH, RELATIVE_PRECISION * at_coordinate)
        if length < floor:
            at.fail(f"{what} is {length:.3g}, below {floor:.3g}, which float32 resolves at coordinates of "
                    f"{at_coordinate:.3g} ({RELATIVE_PRECISION:g} of them)")
    # the camera
    reach = max(map(abs, camera.origin + camera.target))
    for key in ("origin", "target"):
        coordinates(max(map(abs, getattr(camera, key))), where / "camera" / key)
    resolved(float(np.linalg.norm(np.subtract(camera.target, camera.origin))), reach, where / "camera" / "target",
             "the distance from origin to target")
    # the objects' transformed bounds
    for i, obj in enumerate(scene.objects):
        lo, hi = object_bounds(obj, scene.path)
        at = where / "objects" / i
        reach = float(np.abs([lo, hi]).max())
        coordinates(reach, at / ("position" if max(map(abs, obj.position)) > MAX_COORDINATE else "scale"))
        resolved(float(np.max(hi - lo)), reach, at / "scale", "the object's size")
    # the environment box
    if env.kind == "box":
        centre = max(map(abs, env.center))
        coordinates(centre + env.half_size,
                    where / "environment" / ("center" if centre > MAX_COORDINATE else "half_size"))
        resolved(env.half_size, centre, where / "environment" / "half_size", "half_size")
    counts = [_triangle_count(obj, scene.path) for obj in scene.objects]
    if sum(counts) > MAX_TRIANGLES:
        i = int(np.argmax(counts))
        key = "tessellation" if scene.objects[i].tessellation is not None else "path"
        (where / "objects" / i / key).fail(f"the scene has {sum(counts)} triangles, more than the {MAX_TRIANGLES} "
                                           "the renderers are sized for")


_UNIT_BOUNDS = {"sphere": ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)), "box": ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)),
                "plane": ((-1.0, 0.0, -1.0), (1.0, 0.0, 1.0))}


def object_bounds(obj: Object, scene_path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """World-space bounding box (lo, hi: float64 [3]) of an object's transformed mesh.

    The box of the 8 transformed corners of the object-space bounding box (so it may be larger
    than the mesh's own for a rotated object); the teapot's is that of its vertices at
    tessellation 8 (within a few per cent of every tessellation).
    """
    if obj.shape == "teapot":
        lo, hi, _ = teapot_bounds(teapot_path())
    elif obj.shape == "mesh":
        lo, hi = _obj_bounds(resolve_path(scene_path, obj.path))
    else:
        lo, hi = (np.array(b) for b in _UNIT_BOUNDS[obj.shape])
    corners = np.array([[(lo, hi)[k >> axis & 1][axis] for axis in range(3)] for k in range(8)])
    scale = np.broadcast_to(np.asarray(obj.scale, np.float64), (3,))
    p_world = np.asarray(obj.position, np.float64) + (corners * scale) @ rotation_matrix(obj.rotation).T
    return p_world.min(0), p_world.max(0)


def _obj_bounds(path: Path, where: KeyPath | None = None, relative: str | None = None):
    """Object-space bounds of an OBJ file (read through the cache); a bad file fails ``where``."""
    try:
        stat = path.stat()
        return _obj_summary(path, stat.st_mtime_ns, stat.st_size)[:2]
    except (OSError, ValueError) as error:
        if where is None:
            raise
        where.fail(first_line(error).replace(str(path), relative or path.name))


@functools.lru_cache(maxsize=64)
def _obj_summary(path: Path, mtime_ns: int, size: int) -> tuple[np.ndarray, np.ndarray, int]:
    mesh = load_obj(path)
    positions = mesh.positions.astype(np.float64)
    return positions.min(0), positions.max(0), mesh.triangle_count


def _triangle_count(obj: Object, scene_path: Path) -> int:
    n = obj.tessellation
    if obj.shape == "sphere":
        return 4 * n * n - 4 * n
    if obj.shape == "plane":
        return 2 * n * n
    if obj.shape == "teapot":
        return teapot_bounds(teapot_path())[2] * 2 * n * n
    if obj.shape == "box":
        return 12
    resolved_path = resolve_path(scene_path, obj.path)
    stat = resolved_path.stat()
    return _obj_summary(resolved_path, stat.st_mtime_ns, stat.st_size)[2]


# --------------------------------------------------------------------------- dumping and overrides

def scene_to_dict(scene: Scene) -> dict[str, Any]:
    """The fully resolved scene (every default filled in) as a TOML-ready dict; ``parse_scene`` inverts it."""
    def plain(value):
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                    if getattr(value, f.name) is not None}
        if isinstance(value, tuple):
            return [plain(v) for v in value]
        return value
    data = {"schema": SCHEMA}
    if scene.description:
        data["description"] = scene.description
    data["camera"] = plain(scene.camera)
    data["environment"] = plain(scene.environment)
    data["objects"] = [plain(o) for o in scene.objects]
    if scene.lights:
        data["lights"] = [plain(light) for light in scene.lights]
    if not scene.groundtruth.is_default:
        data["groundtruth"] = plain(scene.groundtruth)
    if not scene.display.is_default:
        data["display"] = plain(scene.display)
    if scene.expect:
        data["expect"] = [plain(claim) for claim in scene.expect]
    return data


def dump_scene(scene: Scene) -> str:
    """The fully resolved scene as TOML text (``load_scene`` reads it back to an equal scene)."""
    data = scene_to_dict(scene)
    lines = [f"{key} = {_toml_value(value)}" for key, value in data.items() if not isinstance(value, (dict, list))]
    for key, value in data.items():
        tables = [value] if isinstance(value, dict) else value if isinstance(value, list) else []
        for table in tables:
            lines += ["", f"[{key}]" if isinstance(value, dict) else f"[[{key}]]"]
            lines += [f"{k} = {_toml_value(v)}" for k, v in table.items() if not isinstance(v, dict)]
            for k, v in table.items():
                if isinstance(v, dict):
                    lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


def _toml_value(value) -> str:
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    return str(value)


_KEY_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")


def with_overrides(scene: Scene, overrides: dict[str, Any]) -> Scene:
    """A copy of ``scene`` with values replaced by key path, e.g. ``{"objects[0].position[0]": 1.5}``.

    The result is validated like a scene file; a key path that does not exist raises SceneError.
    """
    data = scene_to_dict(scene)
    for key_path, value in overrides.items():
        _set_by_key_path(data, key_path, value, scene.path.name)
    return parse_scene(data, scene.path)


def _set_by_key_path(data, key_path: str, value, file: str):
    steps = [(name, int(index) if index else None) for name, index in _KEY_STEP.findall(key_path)]
    if not steps or "".join(m.group(0) for m in _KEY_STEP.finditer(key_path)).replace(".", "") != \
            key_path.replace(".", ""):
        raise SceneError(f"{file}: {key_path}: not a key path")
    node = data
    for depth, (name, index) in enumerate(steps):
        key = name or index
        last = depth == len(steps) - 1
        try:
            if last:
                if isinstance(node, dict) or (isinstance(node, list) and key < len(node)):
                    node[key] = value
                    return
                raise KeyError(key)
            node = node[key]
        except (KeyError, IndexError, TypeError):
            raise SceneError(f"{file}: {key_path}: no such key") from None


def scene_digest(scene: Scene) -> str:
    """SHA-256 of the resolved scene and the bytes of every file it references (for caches).

    The claims (``expect``) and the display transform (``display``) change no render and are left out, so
    editing them keeps every cache entry.
    """
    digest = hashlib.sha256(dump_scene(dataclasses.replace(scene, expect=(), display=Display())).encode())
    for relative in _referenced_files(scene):
        digest.update(relative.encode())
        digest.update(_file_digest(resolve_path(scene.path, relative)))
    return digest.hexdigest()


def _referenced_files(scene: Scene) -> list[str]:
    env = scene.environment
    files = [env.faces.replace("{face}", f) for f in ("px", "nx", "py", "ny", "pz", "nz")] if env.faces else []
    files += [name for name in (env.cross, env.equirect) if name]
    for obj in scene.objects:
        files += [name for name in (obj.path, getattr(obj.material, "image", None)) if name]
    return files


@functools.lru_cache(maxsize=256)
def _file_digest_cached(path: Path, mtime_ns: int, size: int) -> bytes:
    return hashlib.sha256(path.read_bytes()).digest()


def _file_digest(path: Path) -> bytes:
    stat = path.stat()
    return _file_digest_cached(path, stat.st_mtime_ns, stat.st_size)
