"""render(): the three lookups, refraction, mixing, background, sub-pixel grid, determinism."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from envmap_core.camera import camera_frame, downsample, pixel_rays
from envmap_core.cubemap import CubeMap, face_uv_to_direction
from envmap_core.environment import environment_cubemap
from envmap_core.render import FRESNEL_MODES, METHODS, Renderer, render
from envmap_core.scene import (Camera, Diffuse, DirectionalLight, Environment, Glass, Mirror, Mix, Object, Scene,
                               Texture, load_scene, with_overrides)

SCENES = Path(__file__).resolve().parent.parent / "scenes"


def _scene(objects, *, environment=None, camera=None, lights=()):
    camera = camera or Camera(origin=(0.0, 0.4, 4.0), target=(0.0, 0.0, 0.0), resolution=(64, 64))
    environment = environment or Environment(kind="box", procedural="grid", half_size=10.0, face_size=64)
    return Scene(camera, environment, tuple(objects), tuple(lights), path=SCENES / "test.toml")


def _smooth_cubemap(n=64) -> CubeMap:
    """A cube map whose texels are 0.5 + 0.5 d (no edges, so lookups compare smoothly)."""
    centres = (np.arange(n) + 0.5) / n
    v, u = np.meshgrid(centres, centres, indexing="ij")
    faces = np.stack([0.5 + 0.5 * face_uv_to_direction(f, u, v) for f in range(6)])
    return CubeMap.from_faces(faces.astype(np.float32))


def _small(name, size=64, **overrides):
    scene = load_scene(SCENES / f"{name}.toml")
    return with_overrides(scene, {"camera.resolution": [size, size], **overrides})


def test01_public_names():
    assert METHODS == ("constant_eye", "per_pixel_eye", "box_projected")
    assert FRESNEL_MODES == ("none", "schlick", "exact")
    import envmap_core
    assert envmap_core.render is render


def test02_bad_arguments_name_the_valid_values():
    scene = _scene([Object(name="s", shape="sphere", material=Mirror(), tessellation=8)])
    with pytest.raises(ValueError, match=r"'box'.*constant_eye, per_pixel_eye, box_projected"):
        render(scene, method="box")
    with pytest.raises(ValueError, match=r"'fast'.*none, schlick, exact"):
        render(scene, fresnel="fast")
    with pytest.raises(ValueError, match="ss"):
        render(scene, ss=0)


def test03_flat_mirror_constant_eye_shows_one_colour():
    scene = _small("flat_mirror")
    plane = {}
    for method in METHODS:
        result = render(scene, method=method)
        interior = result.coverage == 1
        assert interior.sum() > 500
        plane[method] = result.image[interior]
    spread = {m: float(np.ptp(v, axis=0).max()) for m, v in plane.items()}
    assert spread["constant_eye"] < 1e-6
    assert spread["per_pixel_eye"] > 0.05 and spread["box_projected"] > 0.05


def test04_all_three_lookups_agree_when_the_box_is_huge():
    # a far, narrow camera makes the eye vector constant to < 1e-4 rad; half_size 1e4 removes parallax
    camera = Camera(origin=(0.0, 0.0, 2000.0), target=(0.0, 0.0, 0.0), fov=0.07, resolution=(64, 64))
    environment = Environment(kind="box", procedural="grid", half_size=1e4, face_size=64)
    scene = _scene([Object(name="s", shape="sphere", material=Mirror(), tessellation=48)],
                   environment=environment, camera=camera)
    cubemap = _smooth_cubemap()
    images = {m: render(scene, method=m, cubemap=cubemap) for m in METHODS}
    mask = images["per_pixel_eye"].mask
    assert mask.sum() > 1500
    for method in ("constant_eye", "box_projected"):
        assert np.abs(images[method].image - images["per_pixel_eye"].image)[mask].max() < 1e-3, method


def test05_box_projected_is_per_pixel_eye_for_a_distant_environment():
    environment = Environment(kind="distant", procedural="grid", face_size=64)
    scene = _scene([Object(name="s", shape="sphere", material=Mirror(), tessellation=24, position=(0.5, 0, 0))],
                   environment=environment)
    a = render(scene, method="box_projected").image
    b = render(scene, method="per_pixel_eye").image
    assert np.array_equal(a, b)


def test06_box_projected_matches_an_independent_reflection():
    # a mirror sphere off-centre in a small box: the lookup direction goes to the exit point of P + t R
    environment = Environment(kind="box", procedural="gradient", half_size=2.0, face_size=64)
    camera = Camera(origin=(0.0, 0.5, 1.5), target=(0.6, -0.5, -0.5), resolution=(48, 48))
    scene = _scene([Object(name="s", shape="sphere", material=Mirror(), tessellation=48, position=(0.6, -0.8, -0.6),
                           scale=0.5)], environment=environment, camera=camera)
    renderer = Renderer(scene)
    result = renderer.render("box_projected")
    g = renderer.gbuffer().to_numpy()
    inside = (result.coverage == 1) & (np.einsum("ijk,ijk->ij", g["n_world"],
                                                 camera_frame(camera).origin - g["p_world"]) > 0)
    p, n = g["p_world"][inside].astype(np.float64), g["n_world"][inside].astype(np.float64)
    e = camera_frame(camera).origin - p
    e /= np.linalg.norm(e, axis=-1, keepdims=True)
    r = 2 * (n * e).sum(-1, keepdims=True) * n - e
    t = np.min(np.where(r > 0, (2.0 - p) / np.where(r == 0, 1, r), (-2.0 - p) / np.where(r == 0, 1, r)), axis=-1)
    expected = renderer.cubemap.sample(p + t[:, None] * r)
    assert np.abs(result.image[inside] - expected).max() < 2e-3


def test07_background_is_the_direct_view_of_the_environment():
    camera = Camera(origin=(0.3, 0.2, 0.5), target=(1.0, 0.6, -2.0), fov=70.0, resolution=(40, 30))
    nothing = Object(name="s", shape="sphere", material=Mirror(), tessellation=8, position=(0, 0, 50))
    for kind in ("box", "distant"):
        environment = Environment(kind=kind, procedural="grid", half_size=3.0, center=(0.5, 0.0, 0.0), face_size=64)
        scene = _scene([nothing], environment=environment, camera=camera)
        result = render(scene)
        assert not result.mask.any()
        origin, direction = pixel_rays(camera_frame(camera))
        if kind == "box":
            c = np.array(environment.center)
            eye = camera_frame(camera).origin
            t = np.min(np.where(direction > 0, (c + 3.0 - eye) / direction, (c - 3.0 - eye) / direction), axis=-1)
            direction = eye + t[..., None] * direction - c
        expected = environment_cubemap(scene).sample(direction)
        assert np.abs(result.image - expected).max() < 2e-3, kind


def test08_a_mix_with_one_weight_one_reproduces_that_source():
    lights = (DirectionalLight(direction=(-0.3, -1.0, -0.5), irradiance=(2.0, 1.5, 1.0)),)
    logo = "assets/logo.png"
    pairs = [
        (Mirror(), Mix(reflection=1.0)),
        (Glass(ior=1.3), Mix(refraction=1.0, ior=1.3)),
        (Texture(image=logo), Mix(texture=1.0, image=logo)),
        (Diffuse(albedo=(0.7, 0.5, 0.2)), Mix(diffuse=1.0, albedo=(0.7, 0.5, 0.2))),
    ]
    for pure, mix in pairs:
        images = []
        for material in (pure, mix):
            scene = _scene([Object(name="b", shape="box", material=material, rotation=(20.0, 35.0, 0.0))],
                           lights=lights if "diffuse" in (type(pure).__name__.lower(),) else ())
            images.append(render(scene).image)
        assert np.array_equal(images[0], images[1]), type(pure).__name__


def test09_mix_is_the_weighted_sum_of_its_sources():
    logo = "assets/logo.png"
    parts = {}
    for name, material in (("reflection", Mirror()), ("texture", Texture(image=logo))):
        parts[name] = render(_scene([Object(name="b", shape="box", material=material, rotation=(20, 35, 0))])).image
    mixed = render(_scene([Object(name="b", shape="box", rotation=(20, 35, 0),
                                  material=Mix(reflection=0.25, texture=0.75, image=logo))]))
    expected = 0.25 * parts["reflection"] + 0.75 * parts["texture"]
    assert np.abs(mixed.image - expected)[mixed.mask].max() < 1e-5


def test10_glass_of_index_one_is_invisible():
    environment = Environment(kind="distant", procedural="grid", face_size=64)
    empty = render(_scene([Object(name="s", shape="sphere", material=Mirror(), tessellation=8, position=(0, 0, 50))],
                          environment=environment)).image
    for mode in FRESNEL_MODES:
        glass = render(_scene([Object(name="s", shape="sphere", material=Glass(ior=1.0), tessellation=32)],
                              environment=environment), method="per_pixel_eye", fresnel=mode)
        assert glass.mask.sum() > 500
        assert np.abs(glass.image - empty).max() < 2e-3, mode


def test11_fresnel_modes_change_the_glass():
    scene = _small("glass_sphere", 48)
    images = {mode: render(scene, fresnel=mode).image for mode in FRESNEL_MODES}
    assert not np.array_equal(images["none"], images["exact"])
    assert np.abs(images["schlick"] - images["exact"]).mean() < np.abs(images["none"] - images["exact"]).mean()


def test12_one_sided_surfaces_are_black_from_behind():
    camera = Camera(origin=(0.0, -2.0, 0.01), target=(0.0, 0.0, 0.0), up=(0.0, 0.0, -1.0), resolution=(32, 32))
    for material in (Mirror(), Texture(image="assets/logo.png")):
        scene = _scene([Object(name="p", shape="plane", material=material, tessellation=1)], camera=camera)
        result = render(scene)
        covered = result.coverage == 1
        assert covered.sum() > 100
        assert np.all(result.image[covered] == 0), type(material).__name__
    glass = render(_scene([Object(name="p", shape="plane", material=Glass(), tessellation=1)], camera=camera))
    assert glass.image[glass.coverage == 1].max() > 0.1


def test13_texture_is_upright_on_a_wall():
    # plane() rotated +90 degrees about x faces +z with the image upright (mesh.plane's docstring)
    import imageio.v3 as iio
    camera = Camera(origin=(0.0, 0.0, 3.0), target=(0.0, 0.0, 0.0), fov=30.0, resolution=(48, 48))
    scene = _scene([Object(name="wall", shape="plane", material=Texture(image="assets/logo.png"), tessellation=1,
                           rotation=(90.0, 0.0, 0.0))], camera=camera)
    ours = render(scene).image
    logo = iio.imread(SCENES / "assets" / "logo.png")[..., :3].astype(np.float64) / 255
    # the card spans the middle of the image; compare its quadrant means with the logo's (sRGB ~ order preserved)
    covered = render(scene).coverage == 1
    rows, cols = np.nonzero(covered)
    card = ours[rows.min():rows.max() + 1, cols.min():cols.max() + 1]
    h, w = card.shape[:2]
    ours_q = [card[:h // 2, :w // 2].mean((0, 1)), card[:h // 2, w // 2:].mean((0, 1)), card[h // 2:, :w // 2].mean((0, 1))]
    s = logo.shape[0] // 2
    logo_q = [logo[:s, :s].mean((0, 1)), logo[:s, s:].mean((0, 1)), logo[s:, :s].mean((0, 1))]
    assert np.argmax([q[1] - q[0] for q in ours_q]) == np.argmax([q[1] - q[0] for q in logo_q])
    assert np.argmax([q[0] - q[1] for q in ours_q]) == np.argmax([q[0] - q[1] for q in logo_q])


def test14_sub_pixel_grid_averages_the_larger_image():
    scene = _scene([Object(name="s", shape="sphere", material=Glass(), tessellation=16)],
                   camera=Camera(origin=(0.0, 0.4, 4.0), target=(0.0, 0.0, 0.0), resolution=(24, 20)))
    grid = render(scene, ss=3)
    large_scene = dataclasses.replace(scene, camera=dataclasses.replace(scene.camera, resolution=(72, 60)))
    large = render(large_scene)
    assert np.abs(grid.image - downsample(large.image, 3)).max() < 1e-5
    assert np.array_equal(grid.coverage, downsample(large.coverage, 3))
    assert grid.image.shape == (20, 24, 3) and grid.mask.shape == (20, 24)


def test15_two_renders_give_identical_bits():
    scene = _small("teapot_mirror", 64)
    a, b = render(scene, method="box_projected", ss=2), render(scene, method="box_projected", ss=2)
    assert np.array_equal(a.image, b.image) and np.array_equal(a.mask, b.mask)
    assert set(a.timings) >= {"setup", "raster", "shade", "readback", "total"}


def test16_camera_inside_a_glass_box_covers_every_pixel():
    camera = Camera(origin=(0.1, 0.2, 0.3), target=(1.0, 0.0, -1.0), fov=90.0, resolution=(48, 48))
    scene = _scene([Object(name="room", shape="box", material=Glass(), scale=1.5)], camera=camera)
    result = render(scene)
    assert result.mask.all()
    assert np.isfinite(result.image).all() and result.image.max() > 0.05


@pytest.mark.parametrize("name", sorted(p.stem for p in SCENES.glob("*.toml")))
def test17_every_shipped_scene_method_and_fresnel_is_finite(name):
    scene = _small(name, 48)
    for method in METHODS:
        for mode in FRESNEL_MODES:
            result = render(scene, method=method, fresnel=mode, ss=2)
            assert np.isfinite(result.image).all(), (method, mode)
            assert result.image.min() >= 0
            assert result.image.shape == (48, 48, 3)
