"""three.js and Babylon.js as engines: their own image-based lighting, in headless Chromium.

Each method here is an engine (:attr:`envmap_core.methods.Method.is_engine`): its ``prepare`` exports the
scene (:func:`export`: the glTF and the linear environment faces with their sidecar), its ``frame``
asks the engine's page (``web/three.html``, ``web/babylon.html``, driven through
:mod:`compare.engines.browser`) to render the exported scene with our camera, with no tone mapping, into
a float target ``ss`` times the scene's resolution: the pixel centres of that image are the sub-pixel
grid of the cube-map renderer (:mod:`envmap_core.camera`), and its ``ss x ss`` blocks are averaged here
(:func:`envmap_core.camera.downsample`). The mask is the cube-map renderer's coverage.

========================  ===========  ==============================================================
method                    engine       technique
========================  ===========  ==============================================================
``three_standard``        three.js     ``MeshStandardMaterial``, ``scene.environment`` = PMREM of the
                                       cube map: three's IBL, environment at infinity
``three_probe``           three.js     a ``CubeCamera`` capture from the object's centre (the other
                                       objects and the room), then PMREM: three's dynamic probe
``three_transmission``    three.js     ``MeshPhysicalMaterial`` transmission / ior / thickness on glass:
                                       three's screen-space transmission
``babylon_pbr``           Babylon.js   ``PBRMaterial`` with the prefiltered environment
``babylon_local``         Babylon.js   the cube texture with ``boundingBoxPosition`` / ``boundingBoxSize``:
                                       Babylon's parallax-corrected ("local") cube map
``babylon_refraction``    Babylon.js   ``PBRMaterial`` sub-surface refraction on glass
========================  ===========  ==============================================================

Cube-face orientation (measured; pinned by ``tests/test_engine_alignment.py``)
------------------------------------------------------------------------------
Our faces follow the OpenGL table (:mod:`envmap_core.cubemap`). three.js's ``CubeTexture`` is
mirrored in x against it (three samples a ``CubeTexture`` with ``flipEnvMap = -1``): it is handed
``[mirror(-X), mirror(+X), mirror(+Y), mirror(-Y), mirror(+Z), mirror(-Z)]`` (mirror = columns
reversed; :func:`three_faces`). Babylon's orientation: :func:`babylon_faces`.

Timing
------
The frames run on whatever WebGL2 Chromium has; headless here that is SwiftShader, a CPU emulation
of a GPU: ``timing["device"]`` says so (:data:`envmap_core.methods.EMULATED_DEVICE`) and the report
keeps such seconds out of its equal-time comparisons.

- ``prepare`` (the case's ``prepare_s``): the scene exported (once per scene in a process) and the
  environment's faces written in the engine's orientation as raw float32 (once per environment).
- a frame (the seconds :func:`compare.engine.timing.time_frames` measures around it) is one
  ``window.envmapRender(job)`` and what Python does with its pixels: on the page, the scene's load
  the first time the page meets it (three: the glTF per scene and technique, the faces fetched,
  uploaded and PMREM-filtered once per environment; Babylon: a world per scene, technique and
  environment, its faces fetched, uploaded and prefiltered), the render into the float target, the
  float readback (``readPixels``, where SwiftShader runs the queued GL work, shader compilation
  included) and the pixels POSTed as raw bytes to the loopback server; in Python, the rows flipped
  and the ``ss x ss`` blocks averaged. So the cold frame holds the load, the compilation and (three's
  probe) the capture; a warm frame the render, the readback and the transfer.
- the first frame of a process also starts the browser (its ``setup_s``, paid once) and the first
  frame on each page opens it (the engine's modules loaded).

A frame's own stages are in its ``timing`` dict (the case's ``timing["engine"]``, the last warm
frame's): ``setup_s``, ``call_s`` (the page call, the transfer included), ``page_load_s``,
``page_capture_s`` (three's probe), ``page_render_s`` (render and readback), ``page_post_s`` (the
transfer), ``downsample_s``, ``device``, ``renderer``.
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from envmap_core.camera import camera_frame, downsample
from envmap_core.cubemap import CubeMap
from envmap_core.files import write_atomic
from envmap_core.methods import Method, Param
from envmap_core.scene import Glass, Mirror, Scene

from compare.engines import browser
from compare.engines.export import Exported, export_root, export_scene, unsupported

__all__ = ["THREE_STANDARD", "THREE_PROBE", "THREE_TRANSMISSION", "BABYLON_PBR", "BABYLON_LOCAL",
           "BABYLON_REFRACTION", "METHODS", "three_faces", "babylon_faces", "camera_job", "material_job"]



# ---------------------------------------------------------------------------- conventions

def _mirror(face: np.ndarray) -> np.ndarray:
    return face[:, ::-1]


def three_faces(cubemap: CubeMap) -> np.ndarray:
    """float32 [6, N, N, 4]: our faces as three.js's ``CubeTexture`` takes them (RGBA, alpha 1).

    three samples a ``CubeTexture`` mirrored in x against the OpenGL table (``flipEnvMap``): face
    k of three's is our face with +X and -X swapped, its columns reversed.
    """
    f = np.asarray(cubemap.faces, np.float32)[..., :3]
    order = [1, 0, 2, 3, 4, 5]
    return _rgba(np.stack([_mirror(f[k]) for k in order]))


def babylon_faces(cubemap: CubeMap) -> np.ndarray:
    """float32 [6, N, N, 4]: our faces as Babylon.js's ``RawCubeTexture`` takes them in a right-handed
    scene (RGBA, alpha 1): slot k holds :data:`BABYLON_ORIENTATION` [k]."""
    f = np.asarray(cubemap.faces, np.float32)[..., :3]
    flips = {"columns": lambda face: face[:, ::-1], "rows": lambda face: face[::-1]}
    return _rgba(np.stack([flips[flip](f[ours]) for ours, flip in BABYLON_ORIENTATION]))


#: Per slot of Babylon's cube texture (``scene.useRightHandedSystem = true``): (our face, what is
#: reversed). Measured by rendering a cube map whose texels encode (slot, u, v) as the background
#: into a float target and reading back which slot and texel each view direction sampled: our +Z and -Z
#: trade slots, the side faces are mirrored in u, the +Y and -Y faces in v.
BABYLON_ORIENTATION = ((0, "columns"), (1, "columns"), (2, "rows"), (3, "rows"), (5, "columns"), (4, "columns"))


def _rgba(faces: np.ndarray) -> np.ndarray:
    alpha = np.ones(faces.shape[:-1] + (1,), np.float32)
    return np.ascontiguousarray(np.concatenate([faces, alpha], axis=-1), np.float32)


def camera_job(scene: Scene, ss: int) -> dict[str, Any]:
    """Our camera as both pages take it: look-at vectors, the *vertical* field of view (degrees) of the
    ``W ss x H ss`` image (three's and Babylon's default axis; ours is horizontal), near and far."""
    frame = camera_frame(scene.camera)
    width, height = scene.camera.resolution
    fov_y = 2 * math.degrees(math.atan(math.tan(math.radians(scene.camera.fov) / 2) * height / width))
    env = scene.environment
    reach = float(np.linalg.norm(np.subtract(scene.camera.origin, env.center)) + 2 * math.sqrt(3) * env.half_size)
    return {"origin": [float(v) for v in scene.camera.origin], "target": [float(v) for v in scene.camera.target],
            "up": [float(v) for v in scene.camera.up], "fov_y": fov_y, "near": float(frame.near_clip),
            "far": max(reach, 100.0), "width": width * ss, "height": height * ss}


def material_job(scene: Scene) -> dict[str, dict[str, Any]]:
    """Per object name (the glTF node's), what the techniques need beyond the glTF's materials:
    ``kind`` (mirror, glass, texture), ``roughness`` (mirrors), ``ior`` (glass)."""
    out = {}
    for obj in scene.objects:
        material = obj.material
        entry = {"kind": material.type, "roughness": 0.0, "ior": 1.5}
        if isinstance(material, Mirror):
            entry["roughness"] = float(material.roughness)
        elif isinstance(material, Glass):
            entry["ior"] = float(material.ior)
        out[obj.name] = entry
    return out


# ---------------------------------------------------------------------------- a frame

@dataclass(frozen=True)
class _Prepared:
    """What an engine method's ``prepare`` made: the exported scene and its environment's faces in the
    engine's orientation, written once as raw float32 RGBA (``faces``, the page fetches it)."""
    exported: Exported
    key: str              # the environment's identity (the page keeps one texture per key)
    faces: Path           # float32 [6, N, N, 4] in the engine's orientation, raw little-endian bytes
    face_size: int


def _prepare_for(page: str, orient):
    def prepare(renderer, params) -> _Prepared:
        exported = export_scene(renderer.scene, export_root())
        data = orient(exported.cubemap).astype("<f4").tobytes()
        key = hashlib.sha1(data).hexdigest()[:16]
        path = exported.folder / f"{page}_faces_{key}.f32"      # named by its content: written once
        if not path.is_file():
            write_atomic(path, lambda temporary: Path(temporary).write_bytes(data))
        return _Prepared(exported, key, path, exported.cubemap.face_size)
    return prepare


def _frame_for(page: str, technique: str):
    def frame(scene: Scene, params: dict, ss: int, state: _Prepared):
        started = browser.is_started()
        session = browser.session()
        setup = 0.0 if started else session.setup_s
        camera = camera_job(scene, ss)
        env = scene.environment
        job = {"technique": technique, "width": camera["width"], "height": camera["height"], "camera": camera,
               "environment": {"key": state.key, "size": state.face_size, "url": session.scene_url(state.faces)},
               "scene": session.scene_url(state.exported.gltf), "materials": material_job(scene),
               "params": dict(params), "box": {"center": [float(c) for c in env.center],
                                               "half_size": float(env.half_size), "kind": env.kind}}
        mark = time.perf_counter()
        rgba, out = session.render(page, job, camera["width"], camera["height"])
        call = time.perf_counter() - mark
        mark = time.perf_counter()
        image = downsample(rgba[..., :3], ss)
        timing = {"setup_s": setup, "call_s": call, **{f"page_{k}": v for k, v in out["timing"].items()},
                  "downsample_s": time.perf_counter() - mark, "device": session.device(page),
                  "renderer": session.renderer(page)}
        return image, None, timing
    return frame


_PAGES = {"three": ("three.js r187", three_faces), "babylon": ("Babylon.js 9.28", babylon_faces)}


def _engine(page: str, technique: str, materials: tuple[str, ...], description: str, params=(),
            needs=frozenset()) -> Method:
    """The method ``<page>_<technique>``: ``technique`` of the ``page`` engine (three.js or Babylon.js),
    its faces in that engine's orientation, in headless Chromium."""
    engine, orient = _PAGES[page]
    return Method(name=f"{page}_{technique}", family="web engines",
                  description=f"{engine}: {description}, headless Chromium", materials=materials,
                  params=tuple(params), needs=frozenset(needs), prepare=_prepare_for(page, orient),
                  frame=_frame_for(page, technique), unavailable=browser.unavailable, unsupported=unsupported)


THREE_STANDARD = _engine("three", "standard", ("mirror",), "MeshStandardMaterial with scene.environment = PMREM of "
                         "the cube map (three's IBL, environment at infinity)")
THREE_PROBE = _engine("three", "probe", ("mirror",), "a CubeCamera capture from each mirror's centre (other objects "
                      "and the room), then PMREM (three's dynamic reflection probe)",
                      params=(Param("probe_size", 256, "the CubeCamera's face size, texels", minimum=8, maximum=2048),))
THREE_TRANSMISSION = _engine("three", "transmission", ("glass",), "MeshPhysicalMaterial transmission / ior / "
                             "thickness on glass (three's screen-space transmission)")
BABYLON_PBR = _engine("babylon", "pbr", ("mirror",), "PBRMaterial with the prefiltered environment")
BABYLON_LOCAL = _engine("babylon", "local", ("mirror",), "the cube texture with boundingBoxPosition / "
                        "boundingBoxSize (Babylon's parallax-corrected local cube map)", needs={"box"})
BABYLON_REFRACTION = _engine("babylon", "refraction", ("glass",), "PBRMaterial sub-surface refraction on glass")

#: The shipped engines, registered as a user's plug-in is (the ``envmap_compare.methods`` entry point).
METHODS = (THREE_STANDARD, THREE_PROBE, THREE_TRANSMISSION, BABYLON_PBR, BABYLON_LOCAL, BABYLON_REFRACTION)
