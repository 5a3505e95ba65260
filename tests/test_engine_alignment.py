"""Alignment before numbers: each web engine agrees with our cube-map renderer where both must.

Independent thing compared with: the cube-map renderer (envmap_core), which follows the OpenGL
cube-face table pinned by tests/test_cubemap.py, against three.js's and Babylon.js's own samplers fed
the exported faces. An environment seen directly (background only) must agree at >= 45 dB; a
roughness-0 mirror ball under a distant environment at >= 30 dB masked against ``per_pixel_eye``
(the engines prefilter and approximate the DFG; both methods reflect about the same normals). The
plausible bugs: a face handed to an engine flipped, the faces in a mirrored order, a mirrored axis
(three's CubeTexture is mirrored in x against the OpenGL table), gamma or tone mapping in the
readback, rows read bottom-up. A glass ball of matched index (ior 1) must show the environment straight
through, inside its rim, at >= 45 dB (the glass engines' refraction lookups). The corruption tests alter the
export (one face flipped, the x axis mirrored) and assert the scores fall below the thresholds: the
thresholds catch what they guard.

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


GLASS_DB = 45.0
MATCHED_GLASS = scene_toml(
    {"type": "glass", "ior": 1.0},
    description="alignment: a glass ball of the surrounding medium's index (ior 1: no refraction) under a smooth "
                "distant environment",
    camera={"origin": [0.3, 0.4, 4.0], "target": [0.0, 0.0, 0.0], "fov": 45.0}, resolution=(64, 64),
    environment={"kind": "distant", "procedural": "gradient", "face_size": 256}, name="sphere", tessellation=64)


@pytest.fixture(scope="module")
def matched_glass(tmp_path_factory):
    return _scene(tmp_path_factory, MATCHED_GLASS, "alignment_matched_glass")


def _inside_glass(scene, method: str) -> float:
    """Masked PSNR of ``method`` against per_pixel_eye without Fresnel, on the ball's mask eroded by 8 px."""
    from scipy import ndimage
    renderer = Renderer(scene)
    ours = renderer.render("per_pixel_eye", ss=2, fresnel="none")
    theirs = renderer.render(method, ss=2)
    inner = ndimage.binary_erosion(ours.mask, iterations=8)
    assert inner.sum() > 200, inner.sum()
    return metrics.psnr(ours.image, theirs.image, mask=inner)


@pytest.mark.parametrize("method", ["babylon_refraction", "three_transmission"])
def test04_glass_of_matched_index_shows_the_environment_straight_through(matched_glass, method):
    """A ball of glass at ior 1 bends nothing: inside it (the mask eroded by 8 px: away from the rim, where
    both engines keep Schlick's (1 - cos)^5 term at F0 = 0) each engine's transmitted image is the
    environment along the view ray, per_pixel_eye with no Fresnel, at >= 45 dB. Measured: Babylon 61.7
    dB, three 50.2 dB (its screen-space transmission resamples the rendered background); on the whole
    mask, rim included, 29.7 and 32.4 dB. Bugs caught: a refraction texture of another orientation than
    the background's (Babylon samples the cube along the refracted ray), the glass's thickness or ior
    mis-exported (three offsets the lookup along the refracted ray by the thickness)."""
    masked = _inside_glass(matched_glass, method)
    assert masked >= GLASS_DB, f"{method}: matched-index glass {masked:.1f} dB inside < {GLASS_DB} dB"


@pytest.mark.slow
@pytest.mark.parametrize("method", ["babylon_refraction", "three_transmission"])
def test05_a_mirrored_export_fails_the_glass_alignment(matched_glass, corrupted_export, method):
    """test04's threshold catches the environment mirrored in x in the export (what the engines read):
    measured 15.3 dB inside for both engines, against 61.7 and 50.2 uncorrupted."""
    corrupted_export(_mirror_x)
    masked = _inside_glass(matched_glass, method)
    assert masked < GLASS_DB, f"{method}: the mirrored export still scores {masked:.1f} dB inside"


def test06_the_pages_reach_nothing_but_the_loopback_server():
    """The engines' browser fetches from its own 127.0.0.1 server and from nothing else: the same server
    named ``localhost`` and any outside host fail to resolve (Chromium's host-resolver rules), and the
    page's pixels reach the server by POST. Compared with the session's own server. Bugs caught: the
    network restriction dropped (requests leave the machine), the readback route refusing a post."""
    session = browser.session()
    port = session.origin.rsplit(":", 1)[1]
    fetch = ("async url => { try { const r = await fetch(url, {mode: 'no-cors'}); return r.type; }"
             " catch (error) { return 'failed'; } }")
    page = session.page("three")
    assert page.evaluate(fetch, f"{session.origin}/web/three.html") == "basic"
    for url in (f"http://localhost:{port}/web/three.html", "http://example.com/", "http://93.184.216.34/"):
        assert page.evaluate(fetch, url) == "failed", url
    posted = page.evaluate("async url => (await fetch(url, {method: 'POST', body: new Blob([new Float32Array(6)])})).status",
                           f"{session.origin}/readback/test06")
    assert posted == 204
