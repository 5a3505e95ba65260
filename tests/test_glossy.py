"""Rough mirrors: the scene key, the prefiltered chain, the DFG table, the glossy methods, the references.

What each test is checked against, sharing none of the code under test:

- roughness 0: today's mirror (the perfect-mirror lookups and Mitsuba's ``conductor``), bit for bit;
- the chain: its own definition (level 0 is the cube map; normalised weights keep a constant
  constant; an integer level is that level's bilinear lookup) and continuity across face edges;
- the DFG table: an independent numpy product quadrature (Gauss-Legendre in the half-vector
  angle after the substitution tan(theta_h) = alpha tan(beta), and in phi) written here;
- the Mitsuba mapping (roughconductor, ggx, alpha = roughness^2): Mitsuba's path tracer on a
  sphere in a constant white environment (a furnace), whose radiance is the directional albedo
  E(n.v, alpha) of the same independent quadrature;
- the exact prefiltered image: Mitsuba's path tracer, at its own noise floor.
"""

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from compare import engine
from compare.engine import selection
from compare.errors import InputError
from compare.scoring.metrics import psnr
from compare.truth import groundtruth
from compare.truth.translate import OBJECT_PREFIX, scene_dict
from compare.truth.variants import use_variant
from oracles.glossy_reference import noise_floor_psnr, render_exact_prefiltered
from envmap_core.backend import backend, to_device, to_numpy
from envmap_core.cubemap import CubeMap, face_uv_to_direction
from envmap_core.ggx import dfg_table
from envmap_core.image_io import write_image
from envmap_core.methods import MethodError
from envmap_core.methods.glossy import DOMINANT_FORMS, dominant_direction_dr, dominant_pull
from envmap_core.prefilter import (MAPPINGS, box_mip_chain, level_of_roughness, max_levels, prefilter,
                                   roughness_of_level)
from envmap_core.render import Renderer
from envmap_core.scene import Mirror, SceneError, load_scene, parse_scene, with_overrides


def make_scene(tmp_path, objects, environment=None, resolution=(32, 32), camera=None):
    data = {"schema": 1,
            "camera": {"resolution": list(resolution), "origin": [0.0, 0.0, 4.0], "target": [0.0, 0.0, 0.0],
                       "fov": 35.0, **(camera or {})},
            "environment": environment or {"kind": "distant", "procedural": "gradient", "face_size": 32},
            "objects": objects}
    return parse_scene(data, tmp_path / "scene.toml")


def ball(roughness=None, **extra):
    material = {"type": "mirror"} if roughness is None else {"type": "mirror", "roughness": roughness}
    return {"name": extra.pop("name", "ball"), "shape": "sphere", "tessellation": 24, "material": material, **extra}


def smooth_cubemap(n: int) -> CubeMap:
    """A smooth colour ramp of the direction (no checker): 0.5 + 0.4 d, per texel centre."""
    face, row, col = np.meshgrid(np.arange(6), np.arange(n), np.arange(n), indexing="ij")
    d = face_uv_to_direction(face, (col + 0.5) / n, (row + 0.5) / n)
    return CubeMap((0.5 + 0.4 * d).astype(np.float32))


# --------------------------------------------------------------------------- independent quadrature

def independent_dfg(n_dot_v: float, roughness: float, nodes: int = 300) -> tuple[float, float]:
    """(A, B) of the split sum by Gauss-Legendre in (beta, phi), tan(theta_h) = alpha tan(beta).

    With that substitution D(h) dh = sin(beta) cos(beta) / (pi cos(theta_h)) dbeta dphi, and
    integral f (n.l) dl = integral D(h) G1(v) G1(l) (v.h) / (n.v) dh (F = 1, Mitsuba's separable
    Smith G); A weighs it with 1 - Fc, B with Fc = (1 - v.h)^5.
    """
    alpha = roughness * roughness
    xb, wb = np.polynomial.legendre.leggauss(nodes)
    beta, wb = (xb + 1) * np.pi / 4, wb * np.pi / 4
    xp, wp = np.polynomial.legendre.leggauss(nodes)
    phi, wp = (xp + 1) * np.pi / 2, wp * np.pi / 2          # [0, pi]; the integrand is even in phi
    b, p = np.meshgrid(beta, phi, indexing="ij")
    weight = np.outer(wb, wp) * 2
    theta = np.arctan(alpha * np.tan(b))
    h = np.stack([np.sin(theta) * np.cos(p), np.sin(theta) * np.sin(p), np.cos(theta)], -1)
    v = np.array([math.sqrt(1 - n_dot_v ** 2), 0.0, n_dot_v])
    v_dot_h = h @ v
    n_dot_l = 2 * v_dot_h * h[..., 2] - n_dot_v

    def g1(c):
        c2 = np.clip(c * c, 1e-30, 1.0)
        return 2 / (1 + np.sqrt(1 + alpha ** 2 * (1 - c2) / c2))

    ok = (n_dot_l > 0) & (v_dot_h > 0)
    f = np.where(ok, np.sin(b) * np.cos(b) / (np.pi * np.cos(theta)) * g1(n_dot_v) * g1(np.where(ok, n_dot_l, 1.0))
                 * v_dot_h / n_dot_v, 0.0)
    fc = (1 - np.clip(v_dot_h, 0, 1)) ** 5
    return float(np.sum(weight * f * (1 - fc))), float(np.sum(weight * f * fc))


# --------------------------------------------------------------------------- scene model and translation

def test01_roughness_zero_is_todays_mirror(tmp_path):
    """Checked against today's mirror: the scene model, Mitsuba's conductor, and the renderer's lookups."""
    plain = make_scene(tmp_path, [ball()])
    zero = make_scene(tmp_path, [ball(0.0)])
    assert plain == zero and plain.objects[0].material == Mirror()
    use_variant(None)
    assert scene_dict(zero, geometry="analytic")[OBJECT_PREFIX + "ball"]["bsdf"] == {"type": "conductor", "material": "none"}
    rough = scene_dict(make_scene(tmp_path, [ball(0.5)]), geometry="analytic")[OBJECT_PREFIX + "ball"]["bsdf"]
    assert rough == {"type": "roughconductor", "material": "none", "distribution": "ggx", "alpha": 0.25}


@pytest.mark.parametrize("environment, mirror_method, glossy_method", [
    ({"kind": "distant", "procedural": "gradient", "face_size": 32}, "per_pixel_eye", "glossy"),
    ({"kind": "box", "procedural": "grid", "half_size": 3.0, "center": [0.4, 0.2, 0.0], "face_size": 32},
     "box_projected", "glossy_box"),
])
def test02_glossy_methods_at_roughness_zero_equal_the_mirror_lookups_bit_for_bit(tmp_path, environment,
                                                                                 mirror_method, glossy_method):
    """Checked against the perfect-mirror lookups (which share no prefilter or DFG code)."""
    objects = [ball(0.0, name="smooth", position=[-0.6, 0.0, 0.0], scale=0.5),
               ball(0.5, name="rough", position=[0.6, 0.0, 0.0], scale=0.5)]
    scene = make_scene(tmp_path, objects, environment)
    renderer = Renderer(scene)
    mirror = renderer.render(mirror_method, ss=2)
    for dominant in DOMINANT_FORMS:
        glossy = renderer.render(glossy_method, ss=2, params={"dominant": dominant, "levels": 4})
        smooth = renderer.gbuffer(2).to_numpy()["object_id"] == 0
        left = smooth.reshape(32, 2, 32, 2).all(axis=(1, 3))
        assert left.sum() > 50
        assert np.array_equal(glossy.image[left], mirror.image[left])
        assert not np.array_equal(glossy.image, mirror.image)     # the rough ball is not a mirror
    alone = make_scene(tmp_path, [ball(0.0)], environment)
    assert np.array_equal(Renderer(alone).render(glossy_method, ss=2).image,
                          Renderer(alone).render(mirror_method, ss=2).image)


def test03_roughness_outside_unit_interval_is_one_line_and_exit_2(tmp_path, capsys):
    for value in (-0.1, 1.5, "rough"):
        with pytest.raises(SceneError) as error:
            make_scene(tmp_path, [ball(value)])
        message = str(error.value)
        assert "\n" not in message and message.startswith("scene.toml: objects[0].material.roughness: ")
    path = tmp_path / "bad.toml"
    path.write_text('schema = 1\n[camera]\n[environment]\nprocedural = "grid"\n'
                    '[[objects]]\nname = "a"\nshape = "sphere"\nmaterial = { type = "mirror", roughness = 1.5 }\n')
    for argv in (["scene", "check", str(path)], ["render", str(path), "-o", str(tmp_path / "out.png")]):
        done = subprocess.run([sys.executable, "-m", "compare.cli", *argv], capture_output=True, text=True)
        assert done.returncode == 2
        assert done.stderr.count("\n") == 1 and "objects[0].material.roughness: must be in [0, 1], got 1.5" in done.stderr


def test04_deterministic_reference_refuses_rough_mirrors(tmp_path):
    scene = make_scene(tmp_path, [ball(0.3)])
    with pytest.raises(InputError, match=r"objects\[0\] \('ball'\) has roughness 0.3: .* use integrator 'path'"):
        groundtruth.resolve_settings(scene, integrator="deterministic")
    assert groundtruth.resolve_settings(scene, integrator="path")["spp"] == groundtruth.DEFAULT_SPP


# --------------------------------------------------------------------------- the prefiltered chain

def test05_level_zero_is_the_cube_map():
    cubemap = smooth_cubemap(16)
    chain = prefilter(cubemap, levels=4, samples=8, use_cache=False)
    assert chain.chain.levels[0] is cubemap
    assert [c.face_size for c in chain.chain.levels] == [16, 8, 4, 2]
    d = np.random.default_rng(5).normal(size=(2000, 3))
    assert np.array_equal(chain.sample(d, np.zeros(2000)), cubemap.sample(d))


@pytest.mark.parametrize("mapping", MAPPINGS)
def test06_constant_environment_stays_constant_at_every_level(mapping, rng):
    """The filter's weights sum to 1: a constant environment is the same constant at every level."""
    value = np.array([0.3, 1.7, 42.0], np.float32)
    cubemap = CubeMap(np.broadcast_to(value, (6, 16, 16, 3)))
    chain = prefilter(cubemap, levels=max_levels(16), mapping=mapping, samples=16, use_cache=False)
    for level in chain.chain.levels:
        np.testing.assert_allclose(level.faces, np.broadcast_to(value, level.faces.shape), rtol=2e-6)
    d = rng.normal(size=(500, 3))
    np.testing.assert_allclose(chain.sample(d, rng.random(500)), np.broadcast_to(value, (500, 3)), rtol=2e-6)


def test07_every_level_is_seamless_across_face_edges(rng):
    """Directions a hair apart on either side of a cube edge read (nearly) the same value at every level."""
    cubemap = smooth_cubemap(32)
    chain = prefilter(cubemap, levels=5, samples=32, use_cache=False).chain
    # points on the 12 edges of the cube, nudged to either side of the edge
    t = rng.uniform(-0.9, 0.9, size=200)
    edges = []
    for a, b, c in ((0, 1, 2), (0, 2, 1), (1, 2, 0)):
        for sa in (-1, 1):
            for sb in (-1, 1):
                p = np.zeros((200, 3))
                p[:, a], p[:, b], p[:, c] = sa, sb, t
                edges.append((p, a, b, sa, sb))
    for level in range(chain.max_level + 1):
        for p, a, b, sa, sb in edges:
            one, two = p.copy(), p.copy()
            one[:, a] -= sa * 1e-6
            two[:, b] -= sb * 1e-6
            jump = np.abs(chain.sample(one, level) - chain.sample(two, level)).max()
            assert jump < 1e-4, (level, a, b, jump)


def test08_trilinear_between_levels():
    cubemap = smooth_cubemap(16)
    chain = prefilter(cubemap, levels=4, samples=8, use_cache=False).chain
    d = np.random.default_rng(8).normal(size=(300, 3))
    for level in range(4):
        assert np.array_equal(chain.sample(d, level), chain.levels[level].sample(d))
    halfway = chain.sample(d, 1.5)
    np.testing.assert_allclose(halfway, 0.5 * (chain.levels[1].sample(d) + chain.levels[2].sample(d)), atol=1e-6)


def test09_bake_and_lookup_mappings_are_inverses():
    for mapping in MAPPINGS:
        levels = np.arange(8)
        roughness = roughness_of_level(levels, 7, mapping)
        np.testing.assert_allclose(level_of_roughness(roughness, 7, mapping), levels, atol=1e-12)
        assert roughness[0] == 0 and roughness[-1] == pytest.approx(1.0)
        assert np.all(np.diff(roughness) > 0)
        chain = prefilter(smooth_cubemap(8), levels=4, mapping=mapping, samples=4, use_cache=False)
        np.testing.assert_allclose(chain.roughness, roughness_of_level(np.arange(4), 3, mapping))
    # the formulas, at r = 0.5 on L = 4 levels past the first
    assert level_of_roughness(0.5, 4, "linear") == 2.0
    assert level_of_roughness(0.5, 4, "filament") == 3.0          # L r (2 - r)
    assert level_of_roughness(0.5, 4, "unity") == pytest.approx(2.7)   # L r (1.7 - 0.7 r)


def test10_bad_chain_parameters_are_one_line_method_errors(tmp_path):
    renderer = Renderer(make_scene(tmp_path, [ball(0.4)]))         # a 32-texel cube map: at most 6 levels
    with pytest.raises(MethodError, match=r"^glossy: levels must be an integer in \[1, 6\] for a 32-texel cube map, "
                                          r"got 9$"):
        renderer.render("glossy", params={"levels": 9})
    with pytest.raises(MethodError, match="mapping"):
        renderer.render("glossy", params={"mapping": "karis"})
    with pytest.raises(ValueError, match="samples must be"):
        prefilter(smooth_cubemap(8), levels=2, samples=0)


def test11_box_mip_chain_averages():
    cubemap = smooth_cubemap(8)
    chain = box_mip_chain(cubemap)
    assert [c.face_size for c in chain.levels] == [8, 4, 2, 1]
    np.testing.assert_allclose(chain.levels[1].faces[2, 0, 0], cubemap.faces[2, :2, :2].mean(axis=(0, 1)), rtol=1e-6)


# --------------------------------------------------------------------------- the DFG table

def test12_dfg_table_matches_an_independent_quadrature():
    """Against :func:`independent_dfg` (numpy Gauss-Legendre, written in this file) to 1e-3."""
    table = dfg_table()
    rows, columns = table.rows, table.columns
    worst = 0.0
    for row in (1, 2, 5, 12, rows - 1):
        for column in (0, 3, columns // 2, columns - 1):
            expected = independent_dfg((column + 0.5) / columns, row / (rows - 1))
            worst = max(worst, float(np.abs(table.values[row, column] - expected).max()))
    assert worst < 1e-3, worst
    # a perfect mirror reflects everything: A + B = 1 on the roughness-0 row
    np.testing.assert_allclose(table.values[0].sum(-1), 1.0, atol=1e-6)
    # bilinear lookups at the nodes return the nodes
    nv = (np.arange(columns) + 0.5) / columns
    row = rows // 2
    np.testing.assert_allclose(table.lookup(nv, np.full(columns, row / (rows - 1))), table.values[row], atol=1e-6)


# --------------------------------------------------------------------------- against Mitsuba

def furnace_scene(tmp_path, roughness):
    write_image(tmp_path / "white.exr", np.ones((8, 16, 3), np.float32))
    return make_scene(tmp_path, [ball(roughness, tessellation=48)],
                      {"kind": "distant", "equirect": "white.exr", "face_size": 16},
                      resolution=(40, 40), camera={"fov": 32.0})


def test13_furnace_pins_the_mitsuba_mapping_alpha_is_roughness_squared(tmp_path):
    """Mitsuba's path tracer on a sphere of roughness 0.7 in a white furnace shows the directional
    albedo E(n.v, alpha = 0.49) of the independent quadrature, not E(n.v, alpha = 0.7); the glossy
    method (chain + DFG table) shows the same."""
    roughness = 0.7
    scene = furnace_scene(tmp_path, roughness)
    truth = groundtruth.render(scene, integrator="path", spp=128, seed=3)
    gbuffer = Renderer(scene).gbuffer(1).to_numpy()
    view = np.asarray(scene.camera.origin) - gbuffer["p_world"]
    n_dot_v = np.sum(gbuffer["n_world"] * view, -1) / np.linalg.norm(view, axis=-1)
    inside = gbuffer["mask"].astype(bool) & (n_dot_v > 0.25)
    # the interior, away from the silhouette (the path tracer's pixels integrate their area)
    interior = inside & np.roll(inside, 1, 0) & np.roll(inside, -1, 0) & np.roll(inside, 1, 1) & np.roll(inside, -1, 1)
    grid = np.linspace(0.2, 1.0, 17)

    def albedo(r):
        table = np.array([sum(independent_dfg(c, r, 200)) for c in grid])
        return np.interp(n_dot_v[interior], grid, table)

    measured = truth[interior].mean(-1)
    right, wrong = albedo(roughness), albedo(math.sqrt(roughness))   # alpha = r^2 against alpha = r
    assert interior.sum() > 400
    assert abs(np.mean(measured - right)) < 4e-3, np.mean(measured - right)
    assert np.sqrt(np.mean((measured - right) ** 2)) < 0.06          # the path tracer's noise at 128 spp
    assert np.mean(measured - wrong) > 0.03, np.mean(measured - wrong)
    glossy = Renderer(scene).render("glossy").image[interior].mean(-1)
    assert abs(np.mean(glossy - right)) < 3e-3 and np.abs(glossy - right).max() < 0.01


def test14_exact_prefiltered_image_matches_the_path_tracer_at_its_noise_floor(tmp_path):
    """The exact image ("brdf") of a rough sphere under a smooth environment against Mitsuba's path
    tracer: within 1.5 dB of the reference's own noise floor (two seeds); the glossy method below
    it but within 11 dB of it (a black image, the mirror lookup or a dropped albedo fail)."""
    write_image(tmp_path / "sky.exr", _smooth_equirect(64, 32))
    scene = make_scene(tmp_path, [ball(0.4, tessellation=48)],
                       {"kind": "distant", "equirect": "sky.exr", "face_size": 32}, resolution=(48, 48),
                       camera={"fov": 32.0})
    # Mitsuba's path tracer with the independent sampler, 256 spp per seed (floor 45.5 dB). Against the
    # report's sampler at 4096 spp (floor 71.4 dB) the exact image scores 55.7 dB: its own residual, far
    # below this test's tolerance; the 256-spp low-discrepancy truth (floor 57.7) already sees it (53.8)
    truth = engine.PathReference(scene, 256, selection.QUICK.reference_seeds, sampler="independent")
    image_true, mask, info = engine.render_reference(truth, use_cache=False)
    exact = render_exact_prefiltered(scene, samples=256, ss=4)
    score = psnr(image_true, exact.image, mask=mask)
    assert exact.noise_floor_psnr > info["noise_floor_psnr"] + 10
    assert score > info["noise_floor_psnr"] - 1.5, (score, info["noise_floor_psnr"])
    glossy = psnr(image_true, Renderer(scene).render("glossy", ss=4).image, mask=mask)
    # the split sum costs something, not everything: measured 36.7 dB against the exact image's 44.9
    # (34.2-37.0 for the four dominant choices); the sharp mirror lookup scores 25.8, the split sum
    # without its albedo (x 1 / 0.9) 28.8, an all-black image 3.6
    assert score - 11.0 < glossy < score, (glossy, score)


def _smooth_equirect(width, height):
    v, u = np.meshgrid((np.arange(height)) / (height - 1), (np.arange(width) + 0.5) / width, indexing="ij")
    theta, phi = np.pi * v, 2 * np.pi * u
    d = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)], -1)
    return (0.45 + 0.35 * d * [1.0, 1.0, -1.0] + 0.1 * np.cos(3 * phi)[..., None]).astype(np.float32)


def test15_noise_floor_of_two_seeds():
    rng = np.random.default_rng(15)
    truth = np.full((40, 40, 3), 0.4, np.float32)
    images = [truth + rng.normal(0, 0.01, truth.shape).astype(np.float32) for _ in range(2)]
    floor = noise_floor_psnr(images)
    mean = (images[0] + images[1]) / 2
    assert floor == pytest.approx(psnr(truth, mean), abs=0.3)
    with pytest.raises(ValueError, match="at least 2"):      # compare.scoring.metrics' contract: a caller's error
        noise_floor_psnr(images[:1])
    with pytest.raises(ValueError, match="distinct integer seeds"):
        engine.PathReference(None, spp=16, seeds=(1, 1))


def test16_shipped_glossy_scenes_load(scenes_dir):
    spheres = load_scene(scenes_dir / "rough_spheres.toml")
    assert [o.material.roughness for o in spheres.objects] == [0.05, 0.2, 0.4, 0.6, 0.8]
    floor = load_scene(scenes_dir / "rough_floor.toml")
    assert floor.environment.kind == "box" and floor.objects[0].material.roughness == 0.3
    base = load_scene(scenes_dir / "sweeps" / "base" / "rough_sphere.toml")
    assert with_overrides(base, {"objects[0].material.roughness": 1.0}).objects[0].material.roughness == 1.0


# --------------------------------------------------------------------------- the lookup direction, levels = 1

def test17_dominant_directions_match_the_cited_listings(rng):
    """Each ``dominant`` choice against a numpy evaluation of its cited formula, written here from
    the listings: GLSL ``mix(x, y, a) = x (1 - a) + y a`` (HLSL ``lerp``); Filament's
    ``mix(r, n, roughness * roughness)`` with ``roughness`` = alpha; Frostbite's
    ``lerp(N, R, s (sqrt(s) + alpha))``, ``s = saturate(1 - alpha)``; on seeded random normals,
    views and roughness. A pull of alpha for Filament's alpha^2 (the old label), or a lerp with its
    ends swapped, fails it."""
    count = 4000
    n = rng.normal(size=(count, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    v = rng.normal(size=(count, 3))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    v = np.where(np.sum(v * n, -1, keepdims=True) < 0, -v, v)       # the eye's side
    r = 2 * np.sum(n * v, -1, keepdims=True) * n - v
    alpha = rng.uniform(0.0, 1.0, count) ** 2

    def mix(x, y, a):
        return x * (1 - a[:, None]) + y * a[:, None]

    s = np.clip(1 - alpha, 0, 1)
    expected = {"none": r, "alpha": mix(r, n, alpha), "filament": mix(r, n, alpha * alpha),
                "frostbite": mix(n, r, s * (np.sqrt(s) + alpha))}
    assert set(expected) == set(DOMINANT_FORMS)
    B = backend()
    n_dr, r_dr = (B.Array3f(*(to_device(a[:, k]) for k in range(3))) for a in (n, r))
    for form, want in expected.items():
        got = dominant_direction_dr(n_dr, r_dr, to_device(alpha), form)
        np.testing.assert_allclose(np.stack([to_numpy(c) for c in (got.x, got.y, got.z)], -1), want, atol=3e-6,
                                   err_msg=form)
    # the pulls at roughness 0.5 (alpha 0.25), and none at roughness 0
    assert dominant_pull(0.25, "alpha") == 0.25 and dominant_pull(0.25, "filament") == 0.0625
    assert dominant_pull(0.25, "frostbite") == pytest.approx(1 - 0.75 * (math.sqrt(0.75) + 0.25), abs=1e-15)
    assert all(dominant_pull(0.0, form) == 0.0 for form in DOMINANT_FORMS)


def test18_a_bad_dominant_choice_is_a_one_line_method_error(tmp_path):
    renderer = Renderer(make_scene(tmp_path, [ball(0.4)]))
    choices = "one of none, alpha, filament, frostbite"
    with pytest.raises(MethodError, match=rf"^glossy: dominant: 'filamnet' is not {choices} "
                                          r"\(did you mean 'filament'\?\)$"):
        renderer.render("glossy", params={"dominant": "filamnet"})
    with pytest.raises(MethodError, match=rf"^glossy_box: dominant: expected {choices}, got True$"):
        renderer.render("glossy_box", params={"dominant": True})          # the old bool
    with pytest.raises(ValueError, match="unknown dominant direction 'karis'"):
        dominant_pull(0.3, "karis")


def test19_one_level_is_the_sharp_lookup_times_the_albedo(tmp_path):
    """``levels = 1`` is documented, not refused (the prefilter_levels sweep starts there): the chain
    is the cube map alone, so a rough ball shows the mirror lookup (per_pixel_eye, no prefilter
    code) times the DFG albedo, looked up here with the table's numpy bilinear lookup. A chain that
    blurred level 0, or an albedo of 1 at levels = 1, fails it."""
    roughness = 0.5
    scene = make_scene(tmp_path, [ball(roughness)])
    renderer = Renderer(scene)
    mirror = renderer.render("per_pixel_eye").image
    one = renderer.render("glossy", params={"levels": 1, "dominant": "none"}).image
    gbuffer = renderer.gbuffer(1).to_numpy()
    covered = gbuffer["mask"].astype(bool)
    view = np.asarray(scene.camera.origin) - gbuffer["p_world"]
    n_dot_v = np.sum(gbuffer["n_world"] * view, -1) / np.linalg.norm(view, axis=-1)
    albedo = dfg_table().lookup(np.clip(n_dot_v[covered], 1e-4, 1.0), roughness).sum(-1)
    assert covered.sum() > 200 and albedo.max() < 0.95
    np.testing.assert_allclose(one[covered], mirror[covered] * albedo[:, None], rtol=2e-5, atol=1e-6)
    np.testing.assert_array_equal(one[~covered], mirror[~covered])
    blurred = renderer.render("glossy", params={"levels": 2, "dominant": "none"}).image
    assert np.abs(blurred[covered] - one[covered]).max() > 0.01
