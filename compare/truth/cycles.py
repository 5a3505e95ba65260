"""Blender Cycles: a second truth, rendered from the scene's glTF export in a process of its own.

Every score the project publishes is a distance to Mitsuba's picture of our own translation. This
module renders the same scene with a path tracer that shares none of that code path: Blender's
Cycles (``bpy``, Blender as a Python module: ``pip install .[cycles]``), fed by the scene's glTF 2.0
export (:func:`compare.engines.gltf.export_gltf`, read by Blender's own importer) and the
environment it does not hold (the linear faces and lat-long image of :mod:`envmap_core.environment`,
the scene's inputs). What the render does inside Blender, and which Cycles closures stand for
Mitsuba's BSDFs, is :mod:`compare.truth.cycles_job`'s docstring.

- :func:`render`: one seed's image, float32 [H, W, 3] linear, the scene camera's size. The job runs
  ``python -P cycles_job.py JOB.json`` with this interpreter, so a crash of Blender is one
  :class:`CyclesError` naming the signal and the last lines Blender printed, never the caller's end.
- :func:`render_cached`: the same through the ground-truth cache (:func:`compare.truth.cache.cached_render`),
  keyed by the scene's digest, the settings, Blender's version and the source of every module that
  decides the pixels (this one, the job script, the glTF export and envmap_core's scene, camera,
  geometry and environment).
- :func:`blender_bounces`: Mitsuba's ``max_depth`` counts path segments (1: only what the camera
  sees, 2: one bounce to an emitter). Cycles' bounce limit B lets a path scatter B + 1 times and still
  count the emitter its last ray meets or its last light sample reaches (B = 0 is direct light: the
  environment in a mirror, the sun through a rough lobe), so the same paths are ``max_depth - 2``
  bounces. Measured: sun_glossy (max_depth 2) at 96 px agrees at 45.5 dB with B = 0 and 18.9 dB with
  B = 1 (the floor lit by the sphere's highlight, a path Mitsuba leaves out); tests/test_cycles.py
  renders both sides of the boundary. ``max_depth = 1`` has no Cycles counterpart where anything
  scatters (:func:`unsupported`); where nothing does, B = 0 follows the same paths.
- :func:`open_glass`: the glass objects through which the two truths differ by design (an open sheet:
  Mitsuba scales transmitted radiance by eta^2, Cycles does not);
- :func:`rough_mirrors`: the rough mirrors, whose GGX lobes the two truths shadow by two forms of Smith's
  term (height-correlated in Cycles, separable in Mitsuba): a declared difference, at grazing angles;
- :func:`unsupported`: what this truth cannot render, as one line (a scene glTF cannot express, a
  scene with directional lights, which the export does not carry).

Settings (fixed): Cycles on the CPU, the box pixel filter one pixel wide, no clamping, no denoising,
no adaptive sampling, no glossy filter; ``spp`` samples of Cycles' default sampling pattern per
seed. Two seeds' renders are independent estimates of the pixel integrals: their spread is this
truth's own error, as for Mitsuba's path-traced references.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from envmap_core.environment import box_walls, environment_cubemap, environment_equirect
from envmap_core.geometry import object_meshes
from envmap_core.image_io import ImageError, read_image, write_image
from envmap_core.scene import Glass, Mirror, Scene, Texture, resolve_path, scene_digest

from compare.engines.gltf import check_expressible, export_gltf
from compare.errors import InputError
from compare.truth import cache, groundtruth
from compare.truth.translate import FAR_BOX_SCALE, lat_long_source, scene_extent

__all__ = ["EXTRA", "JOB_SCRIPT", "FORMAT", "DEFAULT_TIMEOUT_S", "CyclesUnavailable", "CyclesError", "available",
           "blender_version", "blender_bounces", "unsupported", "open_glass", "rough_mirrors", "write_job", "run_job", "render", "render_cached",
           "cache_key"]

EXTRA = "cycles"                                    # pip install .[cycles]
JOB_SCRIPT = Path(__file__).with_name("cycles_job.py")
FORMAT = 1                                          # bump when the meaning of a Cycles entry changes
DEFAULT_TIMEOUT_S = 3600.0
_STDERR_LINES = 3
# the modules whose code decides the Cycles truth's pixels (besides the job script)
_CYCLES_MODULES = ("compare.truth.cycles", "compare.engines.gltf", "envmap_core.scene", "envmap_core.camera",
                   "envmap_core.geometry", "envmap_core.mesh", "envmap_core.cubemap", "envmap_core.environment",
                   "envmap_core.sky", "envmap_core.image_io", "envmap_core.thickness")


class CyclesUnavailable(RuntimeError):
    """Blender (``bpy``) is not installed; the message says how to install it."""


class CyclesError(RuntimeError):
    """A Cycles render failed (Blender crashed, timed out or wrote no image); one line."""


def blender_version() -> str | None:
    """The installed ``bpy`` distribution's version (read without importing Blender), or None."""
    try:
        return importlib.metadata.version("bpy")
    except importlib.metadata.PackageNotFoundError:
        return None


def available() -> str | None:
    """None when Cycles can render here, else one line saying why not and how to install it."""
    if importlib.util.find_spec("bpy") is None:
        return (f"Blender's Cycles is not installed (the optional extra: pip install 'envmap-compare[{EXTRA}]', "
                f"which ./run installs; bpy 4.2 needs CPython 3.11)")
    return None


def blender_bounces(max_depth: int) -> int:
    """Cycles' bounce limit that follows the same paths as Mitsuba's ``max_depth`` (module docstring):
    ``max(max_depth - 2, 0)``."""
    if isinstance(max_depth, bool) or not isinstance(max_depth, int) or max_depth < 1:
        raise ValueError(f"max_depth must be an integer >= 1, got {max_depth!r}")
    return max(max_depth - 2, 0)


def unsupported(scene: Scene) -> str | None:
    """Why Cycles cannot render ``scene`` as this module translates it (one line), or None."""
    try:
        check_expressible(scene)
    except InputError as error:
        return str(error)
    if scene.lights:
        return f"{scene.path.name}: lights: directional lights are not part of the glTF export"
    if groundtruth.default_max_depth(scene) == 1 and any(isinstance(o.material, (Mirror, Glass)) for o in scene.objects):
        return (f"{scene.path.name}: groundtruth.max_depth: 1 (emitters seen directly) has no Cycles bounce limit "
                f"(0 bounces still reflect once)")
    return None


def open_glass(scene: Scene) -> list[str]:
    """The names of the scene's glass objects whose mesh is open: an edge with one face only, once vertices
    at the same position (rounded to 1e-6) are welded (Newell's teapot, a shell, a single pane).

    Through such a sheet the two truths differ by design. Mitsuba's ``dielectric`` scales the radiance a
    ray carries across the interface by eta^2 (the solid angle's compression), and Cycles' Glass BSDF does
    not. Through a closed object every entry has its exit and the factors cancel; through an open sheet a
    path may cross it into the glass and never back out. Measured: the back half of glass_sphere's sphere
    alone, at 64 px, is 2.21-2.24 times brighter in Mitsuba on its upper quartile of pixels (1.5^2 = 2.25),
    and the closed sphere agrees at 47.9 dB.
    """
    names = []
    for obj, mesh in zip(scene.objects, object_meshes(scene)):
        if not isinstance(obj.material, Glass) or not len(mesh.triangles):
            continue
        _, weld = np.unique(np.round(mesh.positions / 1.0e-6).astype(np.int64), axis=0, return_inverse=True)
        corners = weld.reshape(-1)[mesh.triangles]
        edges = np.sort(np.concatenate([corners[:, [0, 1]], corners[:, [1, 2]], corners[:, [2, 0]]]), axis=1)
        edges = edges[edges[:, 0] != edges[:, 1]]
        _, counts = np.unique(edges, axis=0, return_counts=True)
        if (counts == 1).any():
            names.append(obj.name)
    return names


def rough_mirrors(scene: Scene) -> list[str]:
    """The names of the scene's rough mirrors (roughness above 0), where the two truths' GGX lobes differ by
    design in their shadowing-masking term.

    Cycles' Glossy BSDF uses Smith's height-correlated form ``1 / (1 + L(i) + L(o))``, Mitsuba's
    ``roughconductor`` the separable ``G1(i) G1(o) = 1 / ((1 + L(i)) (1 + L(o)))``, which is never larger:
    the same albedo where both directions are steep, Cycles brighter where one is grazing. Measured on
    sun_glossy's floor (roughness 0.25) alone under a white environment, 96 px: the ratio of Cycles' row
    means to Mitsuba's is 1.0079 at a view cosine of 0.081 and 1.0013 at 0.171, where a numpy integration
    of the two forms (tests/test_cycles.py, which shares no code with either) predicts 1.0076 and 1.0011.
    """
    return [obj.name for obj in scene.objects if isinstance(obj.material, Mirror) and obj.material.roughness > 0.0]


def _surface(scene: Scene, index: int) -> dict:
    material = scene.objects[index].material
    if isinstance(material, Mirror):
        return {"type": "mirror", "roughness": float(material.roughness)}
    if isinstance(material, Glass):
        return {"type": "glass", "ior": float(material.ior)}
    if isinstance(material, Texture):
        return {"type": "texture"}                        # its image: written by write_job
    raise InputError(f"{scene.path.name}: objects[{index}].material.type: {material.type!r} has no Cycles surface")


def write_job(scene: Scene, folder: str | os.PathLike, *, spp: int, seed: int, max_depth: int | None = None,
              threads: int | None = None) -> Path:
    """Write the scene's glTF export, its environment and the job file into ``folder``; the job's path.

    The environment, as the Mitsuba translation draws it (:func:`compare.truth.translate.scene_dict`):
    a ``box`` environment's six walls (the padded linear faces, float32 EXR, on
    :func:`envmap_core.environment.box_walls`); a distant lat-long source (an equirect, the sky) as the
    world, the very image Mitsuba's ``envmap`` reads; a distant cube-face source as the six walls far
    away around the camera (:data:`compare.truth.translate.FAR_BOX_SCALE` times the scene's extent).
    """
    reason = unsupported(scene)
    if reason is not None:
        raise InputError(reason)
    folder = Path(folder)
    exported = export_gltf(scene, folder / "gltf")
    env = scene.environment
    walls, world = [], {"type": "black"}
    reach = scene_extent(scene, np.asarray(scene.camera.origin, float))
    if env.kind == "box" or not lat_long_source(env):
        cubemap = environment_cubemap(scene)
        if env.kind == "box":
            centre, half_size = np.asarray(env.center, float), float(env.half_size)
            reach = max(reach, float(np.linalg.norm(centre - np.asarray(scene.camera.origin))) +
                        math.sqrt(3.0) * half_size)
        else:
            centre = np.asarray(scene.camera.origin, float)
            half_size = FAR_BOX_SCALE * reach
            reach = math.sqrt(3.0) * half_size
        for face, matrix in enumerate(box_walls(centre, half_size, cubemap.face_size)):
            image = folder / f"wall_{face}.exr"
            write_image(image, cubemap.padded_faces[face])
            walls.append({"matrix": matrix.tolist(), "image": str(image)})
    else:
        image = folder / "world.exr"
        write_image(image, environment_equirect(scene))
        world = {"type": "equirect", "image": str(image)}
    depth = groundtruth.default_max_depth(scene) if max_depth is None else max_depth
    objects = {obj.name: _surface(scene, i) for i, obj in enumerate(scene.objects)}
    for index, obj in enumerate(scene.objects):
        if isinstance(obj.material, Texture):
            # linear float texels: Cycles keeps an 8-bit sRGB image as bytes and decodes after its bilinear
            # filter, where Mitsuba (and a GPU's sRGB texture) decodes before: 1.5 % darker on room_furniture's
            # pillar, 12 dB below the floors. The decode is the standard curve, which Blender's own matches.
            image = folder / f"texture_{index}.exr"
            try:
                write_image(image, read_image(resolve_path(scene.path, obj.material.image)))
            except ImageError as error:
                raise InputError(f"{scene.path.name}: objects[{index}].material.image: {error}") from None
            objects[obj.name]["image"] = str(image)
    job = {"gltf": str(exported.gltf),
           "objects": objects,
           "walls": walls, "world": world, "resolution": list(scene.camera.resolution),
           "spp": int(spp), "seed": int(seed), "bounces": blender_bounces(depth),
           "clip_end": max(1.0e9, 2.0 * reach), "threads": threads, "output": str(folder / "cycles.exr")}
    path = folder / "job.json"
    path.write_text(json.dumps(job, indent=1) + "\n", encoding="utf-8")
    return path


def _check(spp: int, seed: int) -> None:
    if isinstance(spp, bool) or not isinstance(spp, int) or spp < 1:
        raise InputError(f"cycles: spp must be an integer >= 1, got {spp!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InputError(f"cycles: seed must be an integer >= 0, got {seed!r}")


def _describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def _tail(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip() and not line.startswith("Fra:")]
    return " | ".join(lines[-_STDERR_LINES:]) or "no output"


def render(scene: Scene, *, spp: int, seed: int = 0, max_depth: int | None = None, threads: int | None = None,
           timeout_s: float = DEFAULT_TIMEOUT_S) -> np.ndarray:
    """One Cycles render of ``scene``: float32 [H, W, 3] linear radiance, row 0 at the top.

    Parameters
    ----------
    scene : Scene
        A validated scene Cycles can render (:func:`unsupported` is None).
    spp, seed : int, keyword-only
        Samples per pixel and Cycles' seed (two seeds: independent renders).
    max_depth : int, keyword-only
        Mitsuba's segments per path (default :func:`compare.truth.groundtruth.default_max_depth`), as
        Cycles bounces (:func:`blender_bounces`).
    threads : int, keyword-only
        Cycles' render threads (None: one per core).
    timeout_s : float, keyword-only
        A render that takes longer is stopped (a :class:`CyclesError`).

    Raises
    ------
    CyclesUnavailable
        Blender is not installed.
    CyclesError
        Blender crashed, timed out, failed or wrote no image of the camera's size (one line).
    InputError
        A scene Cycles cannot render, or bad settings.
    """
    _check(spp, seed)
    reason = available()
    if reason is not None:
        raise CyclesUnavailable(reason)
    with tempfile.TemporaryDirectory(prefix="envmap-cycles-") as work:
        job = write_job(scene, work, spp=spp, seed=seed, max_depth=max_depth, threads=threads)
        return run_job(job, scene, timeout_s=timeout_s)


def run_job(job: str | os.PathLike, scene: Scene, *, timeout_s: float = DEFAULT_TIMEOUT_S) -> np.ndarray:
    """Run a job file (:func:`write_job`) in Blender: its image, float32 [H, W, 3] (``scene``: the camera's
    size, and the file named in messages). Raises :class:`CyclesError` as :func:`render`."""
    job = Path(job)
    output = Path(json.loads(job.read_text(encoding="utf-8"))["output"])
    output.unlink(missing_ok=True)
    try:
        # -P: the script's folder stays off sys.path (this module's name, cycles, is Blender's add-on's)
        done = subprocess.run([sys.executable, "-P", str(JOB_SCRIPT), str(job)], capture_output=True, text=True,
                              timeout=timeout_s, cwd=job.parent, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise CyclesError(f"{scene.path.name}: the Cycles render took longer than {timeout_s:g} s") from None
    if done.returncode != 0 or not output.is_file():
        raise CyclesError(f"{scene.path.name}: Blender {_describe_exit(done.returncode)} "
                          f"({'no image written' if not output.is_file() else 'after writing its image'}); "
                          f"its last lines: {_tail(done.stdout + done.stderr)}")
    try:
        image = read_image(output)
    except ImageError as error:
        raise CyclesError(f"{scene.path.name}: Cycles' image cannot be read ({error})") from None
    width, height = scene.camera.resolution
    if image.shape != (height, width, 3):
        raise CyclesError(f"{scene.path.name}: Cycles wrote a {image.shape[1]}x{image.shape[0]} image, "
                          f"the camera is {width}x{height}")
    return np.ascontiguousarray(image, np.float32)


def _settings(scene: Scene, spp: int, seed: int, max_depth: int | None) -> dict:
    depth = groundtruth.default_max_depth(scene) if max_depth is None else max_depth
    return {"renderer": "cycles", "spp": spp, "seed": seed, "max_depth": depth, "bounces": blender_bounces(depth),
            "blender": blender_version()}


def cache_key(scene: Scene, settings: dict) -> str:
    """Hex SHA-256 of the scene's digest, the settings (Blender's version among them), :data:`FORMAT`
    and the source of every module that decides the pixels (the job script's included)."""
    payload = {"format": FORMAT, "scene": scene_digest(scene), "settings": settings,
               "code": cache.source_digest(_CYCLES_MODULES, (JOB_SCRIPT,))}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def render_cached(scene: Scene, *, spp: int, seed: int = 0, max_depth: int | None = None,
                  cache_dir: str | os.PathLike | None = None, use_cache: bool = True,
                  threads: int | None = None) -> cache.CachedRender:
    """:func:`render`, served from the ground-truth cache when a valid entry exists (module docstring)."""
    _check(spp, seed)
    settings = _settings(scene, spp, seed, max_depth)

    def make():
        start = time.perf_counter()
        image = render(scene, spp=spp, seed=seed, max_depth=max_depth, threads=threads)
        return image, time.perf_counter() - start

    return cache.cached_render(scene, cache_key(scene, settings), settings, make, cache=cache_dir,
                               use_cache=use_cache, versions={"blender": settings["blender"]})
