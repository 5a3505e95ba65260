"""Fitting a method's inputs to the truth: the proxy box of the box-projected lookups, its gradients, the fit.

What each test is checked against, sharing none of the code under test:

- the lookup's gradients (drjit's forward mode through the renderer's own lookup) against central
  finite differences of the plain renderer's lookup, on a cube map that bilinear filtering
  reproduces exactly (affine in each face's uv), away from face edges and wall changes;
- a per-axis proxy box against the slab method written here in numpy;
- the default proxy against the environment's own lookup (today's renderer), bit for bit, and the
  differentiable renderer against the plain one;
- the fit against the scene file: room_offset's room is centred at the origin, and a proxy moved
  0.3 units off comes back to it, scoring as the environment's own box does;
- Adam against the analytic minimum of a quadratic;
- refract_thin's fitted thickness against the scene file: glass_slab's slab is 0.4 thick;
- the loss's weights against the display's clip worked by hand.
"""

import dataclasses
import json
import math

import drjit as dr
import imageio.v3 as iio
import numpy as np
import pytest

from compare import cli
from compare.engine import plans
from compare.engine.run import run_cases
from compare.engine.selection import QUICK, resized
from compare.fit import CENTRAL_DIFFERENCES, DISPLAY_FLOOR, FITTABLE, RATE, SMOOTHNESS, STEPS, TEXEL_STEPS, display_weights, fit_method
from compare.fit.adam import adam_start, adam_step, cosine_rate
from envmap_core import methods as registry
from envmap_core.backend import backend, differentiable, to_device
from envmap_core.cubemap import CubeMap, direction_to_face_uv
from envmap_core.methods import MethodError
from envmap_core.methods.lookups import box_radiance
from envmap_core.methods.proxy import box_direction
from envmap_core.render import Renderer
from envmap_core.scene import Display, load_scene
from small_scenes import leftovers, make_scene

from conftest import SCENES

N_FACE = 32
ENV = {"kind": "box", "procedural": "gradient", "center": [0.2, -0.1, 0.3], "half_size": 2.0, "face_size": N_FACE}
BALL = {"name": "ball", "shape": "sphere", "tessellation": 16, "scale": 0.5, "material": {"type": "mirror"}}
PROXY = {"proxy_center": "0.35,-0.2,0.1", "proxy_half_size": "1.8,2.2,2.5"}


def affine_cubemap(rng) -> CubeMap:
    """Faces whose texels are ``a + b u + c v`` per face and channel at the texel centres: bilinear
    filtering gives exactly that function of (u, v) away from the faces' 1-texel borders."""
    centres = (np.arange(N_FACE) + 0.5) / N_FACE
    v, u = np.meshgrid(centres, centres, indexing="ij")
    a, b, c = (rng.uniform(0.2, 1.0, (6, 1, 1, 3)) for _ in range(3))
    return CubeMap(a + b * u[None, :, :, None] + c * v[None, :, :, None])


def rays(rng, count=400):
    """Origins inside the room (within half its half size of the centre) and unit directions, numpy [N, 3]."""
    p = np.asarray(ENV["center"]) + rng.uniform(-1.0, 1.0, (count, 3))
    d = rng.normal(size=(count, 3))
    return p, d / np.linalg.norm(d, axis=1, keepdims=True)


def device3(values):
    return backend().Array3f(*(to_device(values[:, k]) for k in range(3)))


def as_numpy(value) -> np.ndarray:
    return np.array(value).T if np.array(value).ndim == 2 else np.array(value)


def perturbed(k: int, h: float) -> dict[str, str]:
    """PROXY with parameter k of (cx, cy, cz, hx, hy, hz) moved by h."""
    values = [float(v) for v in PROXY["proxy_center"].split(",")] + \
             [float(v) for v in PROXY["proxy_half_size"].split(",")]
    values[k] += h
    return {"proxy_center": ",".join(map(repr, values[:3])), "proxy_half_size": ",".join(map(repr, values[3:]))}


def test01_lookup_gradients_match_central_differences(tmp_path, rng):
    """d/d(centre, half sizes) of the box-projected lookup (a weighted sum of its RGB, per ray), by drjit's
    forward mode through the renderer's own hook, against central differences of the plain renderer's.
    The plausible bug: a lookup that drops a parameter's path (the centre only through the walls, not
    through ``exit - centre``; a half size of the wrong axis), or a type conversion that detaches it."""
    scene = make_scene(tmp_path, [BALL], ENV)
    cubemap = affine_cubemap(rng)
    p_np, d_np = rays(rng)
    weights_np = rng.uniform(0.5, 1.5, (1, 3)).repeat(len(p_np), 0)
    h = 2e-3

    # central differences on plain arrays, and where each ray looks (face, uv, wall) at every perturbation
    plain = Renderer(scene, cubemap=cubemap)
    p, d, weights = device3(p_np), device3(d_np), device3(weights_np)
    fd, keep = [], np.ones(len(p_np), bool)
    for k in range(6):
        values = []
        for sign in (1, -1):
            inputs = plain.shading_inputs(registry.spec("box_projected", perturbed(k, sign * h)))
            values.append(as_numpy(dr.dot(box_radiance(inputs, p, d), weights)))
            proxy = inputs.state.proxy
            direction = as_numpy(box_direction(inputs, p, d))
            face, u, v = direction_to_face_uv(direction)
            wall = np.argmax(np.abs(direction) / as_numpy(proxy.half_size).reshape(1, 3), axis=1)
            inside = np.minimum(np.minimum(u, v), 1 - np.maximum(u, v)) > 1.5 / N_FACE
            if k == 0 and sign == 1:
                face0, wall0 = face, wall
            keep &= inside & (face == face0) & (wall == wall0)
        fd.append((values[0] - values[1]) / (2 * h))
    fd = np.stack(fd)
    assert keep.mean() > 0.5, "too few rays away from face edges and wall changes"

    # forward-mode derivatives through the same hook on AD arrays
    with differentiable():
        renderer = Renderer(scene, cubemap=cubemap)
        inputs = renderer.shading_inputs(registry.spec("box_projected", PROXY))
        proxy = inputs.state.proxy
        p, d, weights = device3(p_np), device3(d_np), device3(weights_np)
        dr.enable_grad(proxy.center, proxy.half_size)
        ad = []
        for leaf in (proxy.center, proxy.half_size):
            for k in range(3):
                value = dr.dot(box_radiance(inputs, p, d), weights)
                dr.forward_from(leaf[k])
                ad.append(np.array(dr.grad(value)))
                dr.clear_grad(proxy.center)
                dr.clear_grad(proxy.half_size)
    ad = np.stack(ad)
    assert np.abs(ad[:, keep]).max() > 0.05        # the lookup does depend on the box
    np.testing.assert_allclose(ad[:, keep], fd[:, keep], rtol=1e-2, atol=2e-3)


def test02_a_per_axis_proxy_box_projects_as_the_slab_method(tmp_path, rng):
    """The lookup direction in a box of half sizes (hx, hy, hz) against the slab method in numpy: the
    nearest exit along the ray, minus the centre. The plausible bug: one half size used for every axis,
    or the axes' half sizes permuted."""
    scene = make_scene(tmp_path, [BALL], ENV)
    p_np, d_np = rays(rng)
    inputs = Renderer(scene).shading_inputs(registry.spec("box_projected", PROXY))
    got = as_numpy(box_direction(inputs, device3(p_np), device3(d_np)))
    centre = np.array([0.35, -0.2, 0.1])
    half = np.array([1.8, 2.2, 2.5])
    walls = np.where(d_np >= 0, centre + half, centre - half)
    t = np.min((walls - p_np) / d_np, axis=1, keepdims=True)
    np.testing.assert_allclose(got, p_np + t * d_np - centre, atol=1e-5)


@pytest.mark.parametrize("method,material", [("box_projected", {"type": "mirror"}),
                                             ("glossy_box", {"type": "mirror", "roughness": 0.4})])
def test03_the_default_proxy_is_the_environments_lookup(tmp_path, method, material):
    """With the proxy parameters at "environment", and given as the environment's own numbers, the image
    is today's (the environment's lookup), bit for bit; inside ``differentiable()`` the renderer makes the
    same image on AD arrays. The plausible bug: the default path changed (a baseline that moves), or a
    differentiable renderer that reads other arrays (a cache of the plain backend's texels)."""
    scene = make_scene(tmp_path, [dict(BALL, material=material)], dict(ENV, face_size=16), resolution=(24, 24))
    renderer = Renderer(scene)
    spec = registry.spec(method)
    assert renderer.prepared(spec).proxy is None
    default = renderer.render(spec, ss=2).image
    explicit = renderer.render(method, ss=2, params={"proxy_center": "0.2,-0.1,0.3", "proxy_half_size": "2"}).image
    np.testing.assert_array_equal(explicit, default)
    moved = renderer.render(method, ss=2, params={"proxy_center": "0.5,-0.1,0.3"}).image
    assert np.abs(moved - default).max() > 1e-3
    with differentiable():
        image, coverage = Renderer(scene).render_arrays(spec, ss=2)
        assert type(image).__module__.endswith(".ad")
        np.testing.assert_array_equal(as_numpy(image).reshape(default.shape), default)


def test04_fit_recovers_room_offsets_centre(groundtruth_cache):
    """room_offset's proxy centre set 0.3 units off the room's centre (the scene file: the origin): the fit
    brings it back to within 0.05 units and to within 0.5 dB of the environment's own box, scored by the
    case engine. The plausible bug: a gradient of the wrong sign or scale, a loss on other pixels than the
    mask, or the schedule stopping the fit before it arrives."""
    scene = load_scene(SCENES / "room_offset.toml")
    configured = registry.spec("box_projected", {"proxy_center": "0.3,0,0"})
    result = fit_method(scene, configured, QUICK, cache_dir=groundtruth_cache)
    centre = np.array(result.after.values["proxy_center"])
    assert np.linalg.norm(centre - np.array(scene.environment.center)) < 0.05, centre
    after, default = result.after.scores["psnr_masked"], result.default.scores["psnr_masked"]
    assert after > default - 0.5, (after, default)
    assert result.before.scores["psnr_masked"] < default - 5       # the offset proxy was far worse
    assert result.losses[-1] < 0.1 * result.losses[0]


def test04b_a_fit_repeats_bit_for_bit(groundtruth_cache):
    """Two fits of the same case end at the same values with the same losses, with drjit set to two
    threads around them: the descent's own single thread is what makes the gradients' atomic sums
    repeat (without it, room_offset's test fit ended at 35.6, 29.3 or 27.6 dB in three runs)."""
    scene = load_scene(SCENES / "room_offset.toml")
    configured = registry.spec("box_projected", {"proxy_center": "0.3,0,0"})
    before = dr.thread_count()
    dr.set_thread_count(2)
    try:
        first, second = (fit_method(scene, configured, QUICK, steps=40, cache_dir=groundtruth_cache)
                         for _ in range(2))
    finally:
        dr.set_thread_count(before)
    assert first.losses == second.losses
    assert first.after.values == second.after.values


def test05_the_fit_command_prints_and_writes_its_json(tmp_path, capsys, groundtruth_cache):
    """``fit --json --out DIR``: the printed JSON is the file's (written whole, no temporary left), with
    psnr_masked before and after and the fitted values as ``--param`` values that parse back. The
    plausible bug: NaN in the JSON, or the file and the output disagreeing."""
    out = tmp_path / "fit"
    rc = cli.main(["fit", str(SCENES / "room_offset.toml"), "--method", "box_projected", "--param",
                   "proxy_center=0.3,0,0", "--quick", "--steps", "4", "--json", "--out", str(out),
                   "--cache", str(groundtruth_cache)])
    printed = capsys.readouterr().out
    assert rc == 0
    document = json.loads(printed)
    assert json.loads((out / "fit.json").read_text()) == document
    assert not leftovers(out)          # no temporary left (a stamp of a kept image is no temporary)
    for end in ("before", "after"):
        assert math.isfinite(document[end]["scores"]["psnr_masked"])
    assert document["before"]["params"]["proxy_center"] == "0.3,0,0"
    assert len(document["losses"]) == 4
    fitted = registry.spec("box_projected", document["after"]["params"]).param_dict()
    assert [float(v) for v in fitted["proxy_center"].split(",")] == document["after"]["values"]["proxy_center"]


def test05b_the_fit_command_writes_its_page(tmp_path, capsys, groundtruth_cache):
    """``fit --out DIR`` writes the page for the viewer: index.html naming the fitted values, the truth and
    the method as configured, fitted and at its defaults as PNGs of the scene's size that decode, each with
    its error maps, and the fitted image differing from the configured one (the fit moved the centre 0.3
    units). Compared with the fit's own JSON and the images read back by imageio. The plausible bug: the
    page showing one image twice (the configured render for the fitted one), a missing error map, or
    the fitted values left out of the page."""
    out = tmp_path / "fit"
    rc = cli.main(["fit", str(SCENES / "room_offset.toml"), "--method", "box_projected", "--param",
                   "proxy_center=0.3,0,0", "--quick", "--steps", "4", "--out", str(out),
                   "--cache", str(groundtruth_cache)])
    capsys.readouterr()
    assert rc == 0
    document = json.loads((out / "fit.json").read_text())
    html = (out / "index.html").read_text()
    for name, value in document["after"]["params"].items():
        assert value in html and name in html
    width = resized(load_scene(SCENES / "room_offset.toml"), QUICK.width).camera.resolution
    images = {}
    for key in ("reference", "before", "after", "default"):
        images[key] = iio.imread(out / f"{key}.png")
        assert images[key].shape == (width[1], width[0], 3), key
        assert f'"{key}.png"' in html
        if key != "reference":
            for kind in ("flip", "absdiff"):
                assert iio.imread(out / f"{key}.{kind}.png").shape[:2] == (width[1], width[0])
    for bar in ("flip.colorbar.png", "absdiff.colorbar.png"):
        assert iio.imread(out / bar).ndim == 3
    assert np.any(images["after"] != images["before"])
    assert not leftovers(out)


@pytest.mark.parametrize("argv,expected", [
    (["--method", "box_projected", "--param", "proxy_center=1,2"], "proxy_center: expected 'environment' or x,y,z"),
    (["--method", "box_projected", "--param", "proxy_half_size=0"], "proxy_half_size: expected 'environment' or h"),
    (["--method", "glossy_box", "--param", "proxy_center=a,b,c"], "glossy_box: proxy_center:"),
    (["--method", "per_pixel_eye"], "--method per_pixel_eye: no fittable inputs"),
    (["--method", "box_projected", "--steps", "-1"], "--steps: expected an integer >= 0"),
    (["--method", "box_projected", "--rate", "0"], "--rate: expected a positive finite number"),
])
def test06_bad_fit_input_is_one_line_and_exit_2(argv, expected, capsys):
    """Each mistake is one line naming the parameter or option, exit 2, before anything renders."""
    assert cli.main(["fit", str(SCENES / "room_offset.toml"), *argv]) == 2
    err = capsys.readouterr().err
    assert expected in err and err.count("\n") == 1, err


def test07_a_bad_proxy_value_fails_a_render_in_one_line(tmp_path):
    """The renderer refuses a malformed proxy value with one line naming the method and the parameter."""
    scene = make_scene(tmp_path, [BALL], ENV)
    with pytest.raises(MethodError, match=r"^box_projected: proxy_half_size: .*got '1,2'$"):
        Renderer(scene).render("box_projected", params={"proxy_half_size": "1,2"})


def test08_the_help_states_the_fits_defaults():
    """``fit --help`` names the defaults the library uses (the help's numbers are a copy)."""
    text = " ".join(cli.build_parser()._subparsers._group_actions[0].choices["fit"].format_help().split())
    assert f"Adam steps (default {STEPS};" in text and f"(default {RATE};" in text
    assert f"conjugate-gradient iterations (default {TEXEL_STEPS})" in text and f"(default {SMOOTHNESS:g})" in text


def test09_adam_with_its_schedule_finds_a_quadratics_minimum():
    """Against the analytic minimum of sum(s_i (x_i - m_i)^2) with scales 1e-3 .. 1e3 (Adam's steps do
    not depend on the gradient's scale); the schedule runs from 1 to its final factor."""
    minimum, scales = np.array([0.3, -2.0, 5.0]), np.array([1e-3, 1.0, 1e3])
    x, state = np.zeros(3), adam_start(3)
    for step in range(300):
        x, state = adam_step(x, 2 * scales * (x - minimum), state, 0.2 * cosine_rate(step, 300))
    np.testing.assert_allclose(x, minimum, atol=1e-2)
    assert cosine_rate(0, 300) == 1.0 and cosine_rate(299, 300) == pytest.approx(0.02)


def test10_grouped_second_moments_keep_a_flat_direction_still(rng):
    """Two parameters in one group, the first on a quadratic, the second's gradient only noise 1000 times
    smaller (a direction the image hardly constrains): Adam's per-parameter scaling walks the second as far
    as the first moves, the group's shared moment leaves it within a hundredth of that. The plausible bug:
    groups ignored, or the moment shared across groups."""
    noise = rng.choice([-1e-6, 1e-6], size=200)
    ends = {}
    for groups in (None, (0, 0)):
        x, state = np.array([1.0, 0.0]), adam_start(2)
        for step in range(200):
            x, state = adam_step(x, np.array([2e-3 * x[0], noise[step]]), state, 0.05, groups=groups)
        ends[groups] = x
    assert abs(ends[None][1]) > 0.1 and abs(ends[(0, 0)][1]) < 1e-2
    assert abs(ends[(0, 0)][0]) < 0.05


def test11_refract_thins_thickness_comes_to_the_slabs(groundtruth_cache):
    """glass_slab's slab is 0.4 thick (the scene file: scale[2] = 0.2, half the thickness); refract_thin (the
    box model's slab behind the surface) starts at HDRP's 0.005 and its fitted thickness comes within 0.1 of
    0.4, scoring better than it began. The plausible bug: the thickness not reaching the frame as the
    prepared state's leaf (the fit would not move), or a gradient through the log of the wrong sign."""
    scene = load_scene(SCENES / "glass_slab.toml")
    result = fit_method(scene, registry.spec("refract_thin"), QUICK, steps=60, cache_dir=groundtruth_cache)
    (thickness,) = result.after.values["thickness"]
    assert abs(thickness - 2 * scene.objects[0].scale[2]) < 0.1, thickness
    assert result.after.scores["psnr_masked"] > result.before.scores["psnr_masked"] + 0.5
    assert result.default is None                   # configured at its default, 0.005


def test12_an_input_the_image_ignores_stays(groundtruth_cache):
    """glass_sphere's environment is distant: a slab's exit point moves the lookup of no ray at infinity, so
    refract_thin's image does not depend on its thickness; the fit says so by leaving it, instead of
    failing on a gradient that reaches nothing. The plausible bug: drjit's "does not depend" error."""
    result = fit_method(load_scene(SCENES / "glass_sphere.toml"), registry.spec("refract_thin"), QUICK, steps=3,
                        cache_dir=groundtruth_cache)
    assert result.after.values["thickness"] == [0.005]


def test13_a_fit_descends_at_one_setting_and_is_scored_at_another(groundtruth_cache):
    """room_offset's offset proxy fitted at the quick settings (the descent, 96 px) and scored at 128 px: the
    centre comes back as it does at one setting, and the scores are those of the 128-px case (the before
    point's is the configured method's at 128 px, scored by the case engine here). The plausible bug:
    scores at the descent's width, or the descent's truth rendered at the scoring width."""
    scene = load_scene(SCENES / "room_offset.toml")
    configured = registry.spec("box_projected", {"proxy_center": "0.3,0,0"})
    wide = dataclasses.replace(QUICK, width=128, quick=False)
    result = fit_method(scene, configured, wide, steps=60, descent=QUICK, cache_dir=groundtruth_cache)
    assert result.settings["width"] == 128 and result.settings["descent"] == {"width": 96, "ss": QUICK.ss}
    assert np.linalg.norm(np.array(result.after.values["proxy_center"]) - scene.environment.center) < 0.1
    scored_settings = dataclasses.replace(wide, methods=(configured,), frames=0)
    (case,) = plans.method_cases([resized(scene, 128)], scored_settings)
    (scored,) = run_cases([case], cache_dir=groundtruth_cache)
    assert result.before.scores["psnr_masked"] == pytest.approx(scored.scores["psnr_masked"], abs=1e-9)


def test14_a_fit_never_ends_below_its_configuration(groundtruth_cache):
    """sphere_distant's environment is distant: box_projected's default proxy ("environment") is the lookup at
    infinity, and the descent starts from the environment's box, which is not it; the configuration is a
    candidate of its own, so the fit ends at it or below its loss, and here at it (53.9 dB, the sun's sky at
    infinity, is what a box of half size 100 cannot beat). The plausible bug: the start taken for the
    configuration (the fitted box scored 49.45 dB, below the method as configured)."""
    configured = registry.spec("box_projected")
    result = fit_method(load_scene(SCENES / "sphere_distant.toml"), configured, QUICK, steps=10,
                        cache_dir=groundtruth_cache)
    assert result.after.method == configured
    assert result.after.scores["psnr_masked"] == result.before.scores["psnr_masked"]


def test15_a_value_the_display_clips_hardly_counts():
    """The loss's weights against the clip by hand: under the default display (linear clipped to [0, 1])
    a value of 2 is white whatever the fit does there and weighs DISPLAY_FLOOR, one of 0.5 weighs 1; at
    -2 EV the 2 is shown (0.5 after the exposure) and weighs 1; outside the mask, 0. The plausible bug: the
    highlights of a sun ruling the fit (weights that ignore the display)."""
    truth = np.array([[[0.5, 2.0, 0.0], [2.0, 2.0, 2.0]]], np.float32)
    mask = np.array([[True, False]])
    np.testing.assert_array_equal(display_weights(truth, mask), [[1.0, DISPLAY_FLOOR, 1.0], [0.0, 0.0, 0.0]])
    darker = Display(exposure=-2.0)
    np.testing.assert_array_equal(display_weights(truth, np.ones((1, 2), bool), darker), np.ones((2, 3)))


def test16_distance_maps_reference_point_comes_back_by_central_differences(groundtruth_cache):
    """room_furniture's distance_map with its reference point moved 0.3 bounding radii along x off the
    sphere's centre (the default, offset 0, where the probe sees the pillar and the table as the sphere
    does): the fit by central differences (no gradient reaches the probes' capture) moves it back towards
    the default and its score does not fall, scored by the case engine. Small probes (face_size 64) and 6
    steps keep it quick. The plausible bug: a difference of the wrong sign (the offset moving away), the
    probes of one offset reused for another (a zero gradient), or the fit reporting a worse point than its
    start."""
    scene = load_scene(SCENES / "room_furniture.toml")
    configured = registry.spec("distance_map", {"offset_x": "0.3", "face_size": "64"})
    result = fit_method(scene, configured, QUICK, steps=6, cache_dir=groundtruth_cache)
    assert result.settings["gradient"] == CENTRAL_DIFFERENCES
    assert len(result.losses) == 6 and len(set(result.losses)) > 1          # the point moved
    assert abs(result.after.values["offset_x"][0]) < 0.3 - 0.02, result.after.values
    assert result.after.scores["psnr_masked"] >= result.before.scores["psnr_masked"] - 1e-9
    assert result.default is not None and result.default.method.param_dict()["offset_x"] == 0.0


KNOTS = (0.05, 0.3, 0.55, 0.8, 0.95)      # inside [0, 1] by more than the differences' step


def knot_params(knots) -> dict[str, str]:
    return {"mapping": "knots", "level_knots": ",".join(map(repr, knots)), "samples": "16"}


def test17_level_knot_gradients_match_central_differences(tmp_path, rng):
    """d/d(knots) of a weighted sum of glossy's frame (two rough balls, roughness 0.3 and 0.8: knots 1 to 4
    reached) by drjit's reverse mode through the level interpolation and the trilinear lookup, against
    central differences of the plain renderer's frame. The plausible bug: the level cast to an integer
    before the blend (no gradient), a knot's gather of the wrong segment, or the knots uploaded as plain
    (detached) numbers."""
    balls = [dict(BALL, name=f"ball{k}", scale=0.35, position=[x, 0.0, 0.0],
                  material={"type": "mirror", "roughness": r}) for k, (x, r) in enumerate(((-0.45, 0.3), (0.45, 0.8)))]
    scene = make_scene(tmp_path, balls, ENV, resolution=(24, 12))
    h = 1e-2
    weights_np = rng.uniform(0.5, 1.5, (24 * 12, 3))

    def frame_sum(renderer, knots):
        image, _ = renderer.render_arrays(registry.spec("glossy", knot_params(knots)), ss=1, fresnel="exact")
        return image, dr.sum(dr.sum(device3(weights_np) * image))

    plain = Renderer(scene)
    fd = []
    for k in range(len(KNOTS)):
        values = []
        for sign in (1, -1):
            knots = list(KNOTS)
            knots[k] += sign * h
            values.append(float(frame_sum(plain, knots)[1][0]))
        fd.append((values[0] - values[1]) / (2 * h))
    with differentiable():
        renderer = Renderer(scene)
        spec = registry.spec("glossy", knot_params(KNOTS))
        (knots,) = FITTABLE["glossy"].leaves(renderer.prepared(spec))
        dr.enable_grad(knots)
        _, total = frame_sum(renderer, KNOTS)
        dr.backward(total)
        ad = np.array(dr.grad(knots), np.float64)
    fd = np.array(fd)
    assert np.abs(fd[1:]).max() > 1.0 and fd[0] == 0.0       # the frame depends on knots 1 to 4, not 0
    np.testing.assert_allclose(ad, fd, rtol=2e-2, atol=1e-2 * np.abs(fd).max())


def test18_a_knot_fit_on_rough_spheres_does_not_end_below_its_start(groundtruth_cache):
    """glossy on rough_spheres from its own linear knots (the ``knots`` mapping's defaults), 8 steps at the
    quick settings: the fitted knots stay a mapping (in [0, 1], non-decreasing), render, and end no worse
    than the start in the fit's loss and in the linear score beside it (masked relMSE, the case engine's).
    Not in masked PSNR: there the fit falls (measured 27.83 -> 27.05 dB, while masked relMSE falls
    0.72 -> 0.027): its first step raises the lowest knot (0 -> 0.016), blurring the sharpest sphere's
    sun, which dominates the linear loss and which the displayed, clipped picture hardly sees. The plausible bug: a step leaving the knots out of order (a
    MethodError on the fitted point) or the fit returning a point worse than its start."""
    scene = load_scene(SCENES / "rough_spheres.toml")
    result = fit_method(scene, registry.spec("glossy", {"mapping": "knots"}), QUICK, steps=8,
                        cache_dir=groundtruth_cache)
    knots = np.array(result.after.values["level_knots"])
    assert np.all(np.diff(knots) >= 0) and knots.min() >= 0 and knots.max() <= 1
    assert result.after.error is None and result.after.method.param_dict()["mapping"] == "knots"
    assert min(result.losses) <= result.losses[0]
    assert result.after.scores["relmse_masked"] <= result.before.scores["relmse_masked"], \
        (result.before.scores, result.after.scores)


def test19_bad_level_knots_are_one_line_naming_the_key(tmp_path):
    """Knots out of order, out of [0, 1] or too few: one line naming level_knots (the renderer's
    MethodError, which the command line turns into exit 2)."""
    scene = make_scene(tmp_path, [dict(BALL, material={"type": "mirror", "roughness": 0.3})], ENV)
    for text in ("0,0.5,0.4,1,1", "0,0.5,1", "0,0.2,0.4,0.6,1.5", "a,b,c,d,e"):
        with pytest.raises(MethodError, match="level_knots: expected 5 comma-separated numbers") as error:
            Renderer(scene).render(registry.spec("glossy", {"mapping": "knots", "level_knots": text}))
        assert "\n" not in str(error.value)
