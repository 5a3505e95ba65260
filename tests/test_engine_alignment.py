"""Alignment before numbers: each web engine agrees with our cube-map renderer where both must.

Independent thing compared with: the cube-map renderer (envmap_core), which follows the OpenGL
cube-face table pinned by tests/test_cubemap.py, against three.js's and Babylon.js's own samplers fed
the exported faces. An environment seen directly (background only) must agree at >= 45 dB; a
roughness-0 mirror ball under a distant environment at >= 30 dB masked against ``per_pixel_eye``
(the engines prefilter and approximate the DFG; both methods reflect about the same normals). The
plausible bugs: a face handed to an engine flipped, the faces in a mirrored order, a mirrored axis
(three's CubeTexture is mirrored in x against the OpenGL table), gamma or tone mapping in the
readback, rows read bottom-up. The last tests corrupt the export (one face flipped, the x axis
mirrored) and assert the scores fall below the thresholds: the thresholds catch what they guard.

Needs headless Chromium, Playwright and the pinned engines (``npm ci`` in compare/engines/web, as
``./run`` does); skipped without them, except in CI (CI=true), where they are installed.
"""
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from compare.engines import browser, export, gltf, webgl
from compare.scoring import metrics
from envmap_core import methods as registry
from envmap_core.image_io import read_image, write_image
from envmap_core.render import Renderer
from envmap_core.scene import load_scene
from small_scenes import scene_toml

pytestmark = pytest.mark.browser

BACKGROUND_DB = 45.0
MIRROR_DB = 30.0

BACKGROUND = scene_toml(
    description="alignment: the orientation test card at infinity, seen past a tiny sphere behind the camera",
    camera={"origin": [0.0, 0.0, 0.0], "target": [0.6, 0.3, -1.0], "fov": 100.0}, resolution=(48, 32),
    environment={"kind": "distant", "procedural": "grid", "face_size": 64}, name="hidden",
    position=[0.0, 0.0, 5.0], scale=0.01)

MIRROR_BALL = scene_toml(
    description="alignment: a roughness-0 mirror ball under a smooth distant environment",
    camera={"origin": [0.3, 0.4, 4.0], "target": [0.0, 0.0, 0.0], "fov": 45.0}, resolution=(64, 64),
    environment={"kind": "distant", "procedural": "gradient", "face_size": 256}, name="sphere", tessellation=64)


@pytest.fixture(scope="module", autouse=True)
def engines():
    reason = browser.unavailable()
    if reason is not None:
        if os.environ.get("CI", "").lower() in ("true", "1", "yes"):
            pytest.fail(f"web engines unavailable in CI: {reason}")
        pytest.skip(f"web engines unavailable: {reason}")
    before = set(registry.names())           # the entry point has registered them (loading them into the registry)
    added = [m.name for m in webgl.METHODS if m.name not in before]
    for method in webgl.METHODS:
        if method.name in added:
            registry.register(method)
    yield
    for name in added:                       # the other tests see the registry as it was, the same objects
        registry.unregister(name)


def _scene(tmp_path_factory, text: str, name: str):
    path = tmp_path_factory.mktemp("alignment") / f"{name}.toml"
    path.write_text(text)
    return load_scene(path)


@pytest.fixture(scope="module")
def background(tmp_path_factory):
    return _scene(tmp_path_factory, BACKGROUND, "alignment_background")


@pytest.fixture(scope="module")
def mirror_ball(tmp_path_factory):
    return _scene(tmp_path_factory, MIRROR_BALL, "alignment_mirror_ball")


def _scores(scene, method: str, ss: int) -> tuple[float, float]:
    renderer = Renderer(scene)
    ours = renderer.render("per_pixel_eye", ss=ss)
    theirs = renderer.render(method, ss=ss)
    assert theirs.engine["device"], theirs.engine
    return metrics.psnr(ours.image, theirs.image), metrics.psnr(ours.image, theirs.image, mask=ours.mask)


@pytest.mark.parametrize("method", [m.name for m in webgl.METHODS])
def test01_background_agrees_with_the_cube_map_renderer(background, method):
    """Every engine's background: the exported faces seen directly, >= 45 dB."""
    psnr, _ = _scores(background, method, ss=1)
    assert psnr >= BACKGROUND_DB, f"{method}: background {psnr:.1f} dB < {BACKGROUND_DB} dB"


@pytest.mark.parametrize("method", ["three_standard", "babylon_pbr"])
def test02_mirror_ball_agrees_with_per_pixel_eye(mirror_ball, method):
    """A roughness-0 mirror ball under a distant environment, >= 30 dB masked against per_pixel_eye."""
    _, masked = _scores(mirror_ball, method, ss=2)
    assert masked >= MIRROR_DB, f"{method}: mirror ball {masked:.1f} dB masked < {MIRROR_DB} dB"


# ---------------------------------------------------------------------------- the test of the test

def _flip_one_face(folder: Path, scene: str):
    """-Z (the face the background view looks into) upside down: a face handed over flipped."""
    path = folder / scene / "env_nz.exr"
    write_image(path, read_image(path)[::-1].copy())


def _mirror_x(folder: Path, scene: str):
    """The environment mirrored in x (d -> (-x, y, z)): +X and -X trade places, the other faces' u reverses."""
    faces = {name: read_image(folder / scene / f"env_{name}.exr") for name in ("px", "nx", "py", "ny", "pz", "nz")}
    faces["px"], faces["nx"] = faces["nx"], faces["px"]
    for name in ("py", "ny", "pz", "nz"):
        faces[name] = faces[name][:, ::-1].copy()
    for name, image in faces.items():
        write_image(folder / scene / f"env_{name}.exr", image)


@pytest.fixture
def corrupted_export(monkeypatch):
    """Install a corruption of the written export (what the engines then read)."""
    real = gltf.export_gltf

    def install(corrupt):
        def corrupted(scene, folder):
            written = real(scene, folder)
            corrupt(Path(folder), scene.name)
            return written
        monkeypatch.setattr(gltf, "export_gltf", corrupted)
        export._export.cache_clear()
    yield install
    export._export.cache_clear()


@pytest.mark.slow
@pytest.mark.parametrize("corrupt", [_flip_one_face, _mirror_x], ids=["flipped_face", "mirrored_axis"])
@pytest.mark.parametrize("method", ["three_standard", "babylon_pbr"])
def test03_a_corrupted_export_fails_the_alignment(background, mirror_ball, corrupted_export, corrupt, method):
    """A flipped face or a mirrored axis in the export drops the scores below the thresholds above."""
    corrupted_export(corrupt)
    psnr, _ = _scores(background, method, ss=1)
    assert psnr < BACKGROUND_DB, f"{method} with {corrupt.__name__}: background still {psnr:.1f} dB"
    if corrupt is _mirror_x:       # the ball reflects mostly +Z and the sides: a flipped -Z face barely shows in it
        _, masked = _scores(mirror_ball, method, ss=2)
        assert masked < MIRROR_DB, f"{method} with {corrupt.__name__}: mirror ball still {masked:.1f} dB"
