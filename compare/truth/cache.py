"""A disk cache of ground-truth renders.

An entry is keyed by the SHA-256 of the resolved scene (:func:`envmap_core.scene.scene_digest`,
which covers every file the scene references), the fully resolved integrator settings
(:func:`compare.truth.groundtruth.resolve_settings`), the versions of Mitsuba and drjit, and
:data:`FORMAT`. It is two files in the cache folder:

- ``<key>.exr``: the image, float32 linear RGB;
- ``<key>.json``: the sidecar, holding the settings, the scene digest, the image's shape, the
  SHA-256 of the EXR file's bytes, the render time in seconds and the software versions.

Both are written atomically (temporary file, then rename), the EXR first: an entry exists once
its sidecar does. An entry whose sidecar is unreadable, or whose EXR is missing, truncated,
altered (checksum), of the wrong shape or non-finite, is treated as a miss: rendered again and
overwritten, never served.

The folder is ``$ENVMAP_CACHE`` if set, else ``.cache/groundtruth`` under the current directory.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import json
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import drjit as dr
import mitsuba as mi
import numpy as np

from envmap_core.files import write_text
from envmap_core.image_io import ImageError, read_image, write_image
from envmap_core.scene import Scene, scene_digest

from compare.errors import InputError
from compare.truth import groundtruth

__all__ = ["FORMAT", "CACHE_ENV", "DEFAULT_CACHE_DIR", "CachedRender", "cache_dir", "cache_key", "code_digest",
           "render_cached", "cached_render", "source_digest"]

FORMAT = 1                                   # bump when the meaning of an entry changes
CACHE_ENV = "ENVMAP_CACHE"
DEFAULT_CACHE_DIR = Path(".cache") / "groundtruth"


@dataclass(frozen=True)
class CachedRender:
    """A ground-truth image and where it came from."""
    image: np.ndarray                        # float32 [H, W, 3], linear
    hit: bool                                # served from the cache
    key: str                                 # the entry's key (hex SHA-256)
    settings: dict                           # resolved render settings
    seconds: float                           # render time (of the original render, for a hit)
    path: Path | None = field(default=None)  # the EXR file, None with use_cache=False


def cache_dir(folder: str | os.PathLike | None = None) -> Path:
    """The cache folder: ``folder`` if given, else ``$ENVMAP_CACHE``, else ``./.cache/groundtruth``."""
    if folder is not None:
        return Path(folder)
    return Path(os.environ.get(CACHE_ENV) or DEFAULT_CACHE_DIR)


def cache_key(scene: Scene, settings: dict) -> str:
    """Hex SHA-256 of the scene digest, resolved settings, Mitsuba/drjit versions, :data:`FORMAT`
    and :func:`code_digest`, so that a change of the ground-truth code is a miss, never a stale hit."""
    payload = {"format": FORMAT, "scene": scene_digest(scene), "settings": settings,
               "mitsuba": mi.__version__, "drjit": dr.__version__, "code": code_digest()}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


# the modules whose code decides what the ground truth renders for a scene
_GROUNDTRUTH_MODULES = ("compare.truth.groundtruth", "compare.truth.translate", "compare.truth.variants",
                        "envmap_core.scene", "envmap_core.camera", "envmap_core.geometry",
                        "envmap_core.mesh", "envmap_core.cubemap", "envmap_core.environment",
                        "envmap_core.sky", "envmap_core.image_io")


@functools.cache
def code_digest() -> str:
    """Hex SHA-256 of the source of every module that decides the ground truth's pixels."""
    return source_digest(_GROUNDTRUTH_MODULES)


def source_digest(modules, files=()) -> str:
    """Hex SHA-256 of the source of the named ``modules`` (imported) and of ``files`` (paths, read as
    they are: a script that runs in another process)."""
    digest = hashlib.sha256()
    for name in modules:
        digest.update(name.encode())
        digest.update(Path(importlib.import_module(name).__file__).read_bytes())
    for path in files:
        digest.update(Path(path).name.encode())
        digest.update(Path(path).read_bytes())
    return digest.hexdigest()


def render_cached(scene: Scene, *, cache: str | os.PathLike | None = None, use_cache: bool = True,
                  progress: Callable[[float], None] | None = None, **settings) -> CachedRender:
    """:func:`compare.truth.groundtruth.render`, served from the cache when a valid entry exists.

    Parameters
    ----------
    scene : Scene
        A validated scene.
    cache : path, keyword-only
        The cache folder (default :func:`cache_dir`).
    use_cache : bool, keyword-only
        False renders without reading or writing the cache (``--no-cache``).
    progress : callable, keyword-only
        Passed to :func:`~compare.truth.groundtruth.render` on a miss.
    **settings
        ``integrator``, ``ss``, ``spp``, ``seed``, ``max_depth``, ``geometry``, ``distant``,
        ``variant``, ``eps``, ``paths``: as :func:`~compare.truth.groundtruth.render`.

    Returns
    -------
    CachedRender

    Raises
    ------
    InputError
        Bad settings (as :func:`~compare.truth.groundtruth.render`) or a cache folder that cannot be
        written.
    """
    resolved = groundtruth.resolve_settings(scene, **settings)
    return cached_render(scene, cache_key(scene, resolved), resolved, lambda: _render(scene, resolved, progress),
                         cache=cache, use_cache=use_cache)


def cached_render(scene: Scene, key: str, settings: dict, render: Callable[[], tuple[np.ndarray, float]], *,
                  cache: str | os.PathLike | None = None, use_cache: bool = True,
                  versions: dict | None = None) -> CachedRender:
    """The cache's one door: the entry ``key`` if it is valid, else ``render()`` (the image and its
    seconds), stored under ``key`` with ``settings`` and ``versions`` (added to the sidecar's). Every
    truth renders through it: Mitsuba's (:func:`render_cached`) and Cycles' (:mod:`compare.truth.cycles`).
    """
    if not use_cache:
        image, seconds = render()
        return CachedRender(image, False, key, settings, seconds)
    folder = cache_dir(cache)
    exr, sidecar = folder / f"{key}.exr", folder / f"{key}.json"
    entry = _load(exr, sidecar, key, scene)
    if entry is not None:
        image, info = entry
        return CachedRender(image, True, key, settings, float(info.get("seconds", 0.0)), exr)
    image, seconds = render()
    _store(folder, exr, sidecar, key, scene, settings, image, seconds, versions or {})
    return CachedRender(image, False, key, settings, seconds, exr)


def _render(scene: Scene, settings: dict, progress) -> tuple[np.ndarray, float]:
    arguments = {name: value for name, value in settings.items() if value is not None}
    start = time.perf_counter()
    image = groundtruth.render(scene, progress=progress, **arguments)
    return image, time.perf_counter() - start


def _load(exr: Path, sidecar: Path, key: str, scene: Scene) -> tuple[np.ndarray, dict] | None:
    """The entry's image and sidecar if the entry is complete and intact, else None."""
    try:
        info = json.loads(sidecar.read_text())
        data = exr.read_bytes()
    except (OSError, ValueError):
        return None
    if not isinstance(info, dict) or info.get("key") != key or info.get("format") != FORMAT:
        return None
    if hashlib.sha256(data).hexdigest() != info.get("exr_sha256"):
        return None
    width, height = scene.camera.resolution
    try:
        image = read_image(exr)
    except ImageError:
        return None
    if image.shape != (height, width, 3) or list(image.shape) != info.get("shape") \
            or not np.isfinite(image).all():
        return None
    return image, info


def _store(folder: Path, exr: Path, sidecar: Path, key: str, scene: Scene, settings: dict,
           image: np.ndarray, seconds: float, versions: dict) -> None:
    """Write the EXR, then the sidecar, each atomically."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InputError(f"{folder}: cannot create the cache folder ({error.strerror})") from None
    try:
        write_image(exr, image)
    except ImageError as error:
        raise InputError(f"cache: {error}") from None
    info = {
        "format": FORMAT,
        "key": key,
        "scene": scene.name,
        "scene_digest": scene_digest(scene),
        "settings": settings,
        "shape": list(image.shape),
        "exr_sha256": hashlib.sha256(exr.read_bytes()).hexdigest(),
        "seconds": round(seconds, 4),
        "versions": {"mitsuba": mi.__version__, "drjit": dr.__version__, "numpy": np.__version__,
                     "python": platform.python_version(), **versions},
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    try:
        write_text(sidecar, json.dumps(info, indent=1, sort_keys=True) + "\n")
    except OSError as error:
        raise InputError(f"{sidecar}: cannot write ({error.strerror})") from None
