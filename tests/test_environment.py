"""Environment sources: every kind of image source gives the same cube map for the same content."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from envmap_core.cubemap import FACE_NAMES, CubeMap, procedural_gradient, write_cross
from envmap_core.environment import environment_cubemap, environment_equirect
from envmap_core.image_io import write_image
from envmap_core.scene import parse_scene

REPO = Path(__file__).resolve().parent.parent


def scene_with(tmp_path, **environment):
    data = {"schema": 1, "camera": {}, "environment": environment,
            "objects": [{"name": "ball", "shape": "sphere", "material": {"type": "mirror"}}]}
    return parse_scene(data, tmp_path / "scene.toml")


def test01_faces_cross_and_procedural_sources_agree(tmp_path):
    reference = procedural_gradient(16)
    for name, face in zip(FACE_NAMES, reference.faces):
        write_image(tmp_path / f"room_{name}.exr", face)
    write_cross(tmp_path / "room_cross.exr", reference)
    faces = environment_cubemap(scene_with(tmp_path, faces="room_{face}.exr", face_size=16))
    cross = environment_cubemap(scene_with(tmp_path, cross="room_cross.exr", face_size=16))
    procedural = environment_cubemap(scene_with(tmp_path, procedural="gradient", face_size=16))
    assert np.array_equal(faces.faces, reference.faces)
    assert np.array_equal(cross.faces, reference.faces)
    assert np.array_equal(procedural.faces, reference.faces)


def test02_face_size_reduces_by_box_averaging(tmp_path):
    big = procedural_gradient(32)
    write_cross(tmp_path / "cross.exr", big)
    small = environment_cubemap(scene_with(tmp_path, cross="cross.exr", face_size=8))
    expected = big.faces.reshape(6, 8, 4, 8, 4, 3).mean(axis=(2, 4))
    assert small.face_size == 8
    assert np.abs(small.faces - expected).max() < 1e-6
    odd = environment_cubemap(scene_with(tmp_path, cross="cross.exr", face_size=12))
    assert odd.face_size == 12 and np.isfinite(odd.faces).all()


def test03_equirect_source_is_passed_through_for_distant_environments(tmp_path, rng):
    equirect = rng.uniform(0.0, 1.0, (16, 32, 3)).astype(np.float32)
    write_image(tmp_path / "sky.exr", equirect)
    scene = scene_with(tmp_path, kind="distant", equirect="sky.exr", face_size=8)
    assert np.array_equal(environment_equirect(scene), equirect)
    assert environment_cubemap(scene).face_size == 8


def test04_face_sources_unwrap_to_a_lat_long_image(tmp_path):
    scene = scene_with(tmp_path, kind="distant", procedural="gradient", face_size=16)
    equirect = environment_equirect(scene)
    assert equirect.shape == (32, 64, 3)
    cubemap = environment_cubemap(scene)
    assert isinstance(cubemap, CubeMap)
    # the equator column at u = 0.25 looks along +X: the centre of the +X face
    assert np.allclose(equirect[15:17, 15:17].mean((0, 1)), cubemap.sample(np.array([1.0, 0, 0])), atol=0.05)


@pytest.mark.slow
def test05_sky_is_baked_from_mitsuba_sunsky(tmp_path):
    scene = scene_with(tmp_path, kind="distant", procedural="sky",
                       sky={"sun_direction": [0.0, 1.0, -1.0], "resolution": [64, 32]}, face_size=16)
    equirect = environment_equirect(scene)
    assert equirect.shape == (32, 64, 3) and np.isfinite(equirect).all()
    assert equirect[:15].mean() > 0.01 and equirect[17:].max() == 0.0   # sky above, nothing below the horizon
    sun_row, sun_col = np.unravel_index(equirect[..., 0].argmax(), equirect.shape[:2])
    # 45 deg up: row v (H - 1) = 31 / 4; towards -Z: u = 0, column 0 or, wrapped, 63
    assert abs(sun_row - 31 / 4) <= 1
    assert sun_col <= 1 or sun_col >= 62


def test06_sky_bakes_under_any_mitsuba_variant_and_leaves_it_set():
    # the bake is vectorised: a process on scalar_rgb (Mitsuba's path tracer on one variant, then the
    # cube-map renderer) bakes under a JIT variant and keeps its own; each case in a fresh process,
    # since the variant is process-wide
    code = ("import mitsuba as mi\nfrom envmap_core.scene import Sky\nfrom envmap_core.sky import bake_sky\n"
            "{pre}\nimage = bake_sky(Sky(resolution=(32, 16)))\nprint(mi.variant(), image.shape, round(float(image.sum()), 3))")
    lines = []
    for pre in ("", "mi.set_variant('scalar_rgb')", "mi.set_variant('llvm_ad_rgb')"):
        done = subprocess.run([sys.executable, "-c", code.format(pre=pre)], capture_output=True, text=True, cwd=REPO)
        assert done.returncode == 0, done.stderr
        lines.append(done.stdout.split())
    assert [line[0] for line in lines] == ["llvm_ad_rgb", "scalar_rgb", "llvm_ad_rgb"]
    assert len({line[-1] for line in lines}) == 1                   # the same image under each
