"""Every scene that loads renders: a property over the scene schema.

Hypothesis draws scene dictionaries whose every value has a valid type, at ordinary and at extreme
values (0, -0.0, subnormals, 1e-300 ... 1.8e308, the boundaries of the documented ranges, any finite
float), then runs load -> cube-map render (a few pixels) -> ground truth (``ss = 1``; the path
tracer at 1 spp for rough mirrors). Either every
stage succeeds with finite pixels, or loading refuses the scene with one line naming the file
(the ground truth may also refuse a diffuse ``ks > 0`` in one line: it has no Mitsuba counterpart).
Warnings are errors (``filterwarnings = error``), so an overflow on the way fails too.
"""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from compare.engine.selection import has_rough_surfaces
from compare.errors import InputError
from compare.truth import groundtruth
from envmap_core.image_io import write_image
from envmap_core import methods as registry
from envmap_core.render import METHODS, render
from envmap_core.scene import FOV_RANGE, IOR_RANGE, SceneError, parse_scene
from envmap_core.shading import FRESNEL_MODES

EXTREMES = (0.0, -0.0, 5e-324, -1e-300, 1e-45, 1.2e-38, -1e-20, 1e-13, 1e-12, 1e-7, 1e-6, FOV_RANGE[0],
            IOR_RANGE[0], 0.999, 1.0, 179.999, 180.0, IOR_RANGE[1], 1e6, -1e9, 1e9, 1.0000001e9, 1e15, 1e20,
            3.4e38, -3.5e38, 1e300, 1.7976931348623157e308)


class _Draw:
    """Draws values inside one scene: ordinary ones in [lo, hi], and with probability ``wild`` (drawn
    once per scene: none, a few or many) an extreme or any finite float instead."""

    def __init__(self, draw):
        self.draw = draw
        self.wild = draw(st.sampled_from((0.0, 0.03, 0.1, 0.5)))

    def number(self, lo: float, hi: float) -> float:
        if self.wild and self.draw(st.floats(0.0, 1.0)) < self.wild:
            return self.draw(st.one_of(st.sampled_from(EXTREMES), st.floats(allow_nan=False, allow_infinity=False)))
        return self.draw(st.floats(min_value=lo, max_value=hi, allow_nan=False))

    def vector(self, lo: float, hi: float) -> list:
        return [self.number(lo, hi) for _ in range(3)]

    def colour(self, hi: float):
        return self.number(0.0, hi) if self.draw(st.booleans()) else self.vector(0.0, hi)

    def maybe(self, table: dict, key: str, make):
        if self.draw(st.booleans()):
            table[key] = make()


def _material(d: _Draw) -> dict:
    kind = d.draw(st.sampled_from(("mirror", "glass", "texture", "diffuse", "mix")))
    if kind == "glass":
        return {"type": "glass", "ior": d.number(1.0, 2.5)}
    if kind == "texture":
        return {"type": "texture", "image": "texture.exr"}
    if kind == "diffuse":
        return {"type": "diffuse", "albedo": d.colour(1.0), "ka": d.number(0.0, 1.0), "kd": d.number(0.0, 1.0),
                "ks": d.draw(st.sampled_from((0.0, 0.0, 0.0, 0.5))), "shininess": d.number(1.0, 100.0)}
    if kind == "mirror":
        return {"type": "mirror", "roughness": d.number(0.0, 1.0) if d.draw(st.booleans()) else 0.0}
    w = d.draw(st.lists(st.sampled_from((0.0, 1e-9, 0.25, 0.5, 1.0)), min_size=4, max_size=4).filter(any))
    names = ("reflection", "refraction", "texture", "diffuse")
    mix = {"type": "mix", **{n: v / sum(w) for n, v in zip(names, w)}}
    mix["diffuse"] = max(0.0, 1.0 - mix["reflection"] - mix["refraction"] - mix["texture"])
    if mix["refraction"] > 0:
        mix["ior"] = d.number(1.0, 2.5)
    if mix["texture"] > 0:
        mix["image"] = "texture.exr"
    if mix["diffuse"] > 0:
        mix["albedo"] = d.colour(1.0)
    return mix


def _object(d: _Draw, index: int) -> dict:
    shape = d.draw(st.sampled_from(("sphere", "plane", "box", "teapot")))
    obj = {"name": f"object{index}", "shape": shape, "material": _material(d)}
    if shape != "box":
        obj["tessellation"] = d.draw(st.integers(2 if shape == "sphere" else 1, 2 if shape == "teapot" else 5))
    d.maybe(obj, "position", lambda: d.vector(-3.0, 3.0))
    d.maybe(obj, "rotation", lambda: d.vector(-360.0, 360.0))
    d.maybe(obj, "scale", lambda: d.number(0.1, 2.0) if d.draw(st.booleans()) else d.vector(-2.0, 2.0))
    return obj


@st.composite
def scenes(draw):
    """A scene dictionary of valid types: tiny images, procedural environments, 1 or 2 objects."""
    d = _Draw(draw)
    camera = {"resolution": [draw(st.integers(1, 6)), draw(st.integers(1, 5))]}
    d.maybe(camera, "origin", lambda: d.vector(-6.0, 6.0))
    d.maybe(camera, "target", lambda: d.vector(-1.0, 1.0))
    d.maybe(camera, "up", lambda: d.vector(-1.0, 1.0))
    d.maybe(camera, "fov", lambda: d.number(10.0, 120.0))
    d.maybe(camera, "near_clip", lambda: d.number(1e-3, 0.5))
    source = draw(st.sampled_from(("grid", "gradient", "grid", "gradient", "sky")))
    environment = {"kind": draw(st.sampled_from(("box", "distant"))), "procedural": source,
                   "face_size": draw(st.integers(1, 8))}
    d.maybe(environment, "center", lambda: d.vector(-2.0, 2.0))
    d.maybe(environment, "half_size", lambda: d.number(2.0, 50.0))
    if source == "sky":
        environment["sky"] = {"sun_direction": d.vector(-1.0, 1.0), "turbidity": d.number(1.0, 10.0),
                              "resolution": [16, 8]}
    data = {"schema": 1, "camera": camera, "environment": environment,
            "objects": [_object(d, i) for i in range(draw(st.integers(1, 2)))]}
    lit = any(o["material"]["type"] == "diffuse" or o["material"].get("diffuse", 0) > 0 for o in data["objects"])
    if lit and draw(st.booleans()):
        data["lights"] = [{"direction": d.vector(-1.0, 1.0), "irradiance": d.colour(5.0)}
                          for _ in range(draw(st.integers(1, 2)))]
    return data


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("renderable")
    write_image(path / "texture.exr", np.random.default_rng(5).uniform(0, 1, (4, 6, 3)).astype(np.float32))
    return path


# The heavy methods at the drawn scenes' size (faces of 1 to 8 texels): probes of 8 texels, a 2-level chain
TINY_PARAMS = {"distance_map": {"face_size": 8}, "glossy": {"levels": 2, "samples": 8},
               "glossy_box": {"levels": 2, "samples": 8}}


def check_renderable(data: dict, folder: Path, method: str = "box_projected", fresnel: str = "exact", *,
                     truth: bool = True) -> str:
    """'refused', 'refused by the method', 'refused by the ground truth' or 'rendered' (without
    ``truth``: 'rendered' by the cube-map renderer alone); an assertion error for anything else."""
    try:
        scene = parse_scene(data, folder / "fuzz.toml")
    except SceneError as error:
        message = str(error)
        assert "\n" not in message and message.startswith("fuzz.toml: "), message
        return "refused"
    try:
        image = render(scene, method=registry.spec(method, TINY_PARAMS.get(method)), fresnel=fresnel).image
    except ValueError as error:          # MethodError too: e.g. a prefiltered chain longer than the faces allow
        message = str(error)
        # glossy_box shares glossy's bake and its messages
        assert "\n" not in message and message.startswith((f"{method}: ", f"{registry.get(method).family}: ")), \
            message
        return "refused by the method"
    assert image.shape == (*scene.camera.resolution[::-1], 3) and np.isfinite(image).all(), "cube map: NaN/Inf"
    if not truth:
        return "rendered"
    try:
        # rough mirrors: the path tracer (the deterministic integrator follows delta lobes only)
        truth = groundtruth.render(scene, integrator="path", spp=1) if has_rough_surfaces(scene) else \
            groundtruth.render(scene, ss=1)
    except InputError as error:
        assert "ks: the ground truth has no exact Mitsuba counterpart" in str(error), str(error)
        return "refused by the ground truth"
    assert truth.shape == image.shape and np.isfinite(truth).all(), "ground truth: NaN/Inf"
    return "rendered"


#: every registered cube-map method in every Fresnel mode; the engines (whole frames in Chromium, a few
#: seconds each on SwiftShader, one Fresnel of their own) are fuzzed apart, test05
PAIRS = [(method, fresnel) for method in registry.names() if not registry.get(method).is_engine
         for fresnel in FRESNEL_MODES]
ENGINES = [method for method in registry.names() if registry.get(method).is_engine]

_SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


@settings(max_examples=30, **_SETTINGS)
@given(data=scenes(), method=st.sampled_from(METHODS))
def test01_a_scene_is_refused_in_one_line_or_renders_finite(folder, data, method):
    """The seed's three methods, the ground truth too (test04: every method in every mode)."""
    check_renderable(data, folder, method)


@pytest.mark.slow
@settings(max_examples=300, **_SETTINGS)
@given(data=scenes(), pair=st.sampled_from(PAIRS))
def test02_many_more_scenes(folder, data, pair):
    """Any registered method in any Fresnel mode, with the ground truth."""
    check_renderable(data, folder, *pair)


@settings(max_examples=3, **_SETTINGS)
@given(data=scenes())
@pytest.mark.parametrize("method, fresnel", PAIRS)
def test04_every_method_in_every_fresnel_mode(folder, method, fresnel, data):
    """The property of test01 for each registered method x Fresnel mode pair (three drawn scenes
    each; the cube-map renderer alone: the ground truth does not depend on the method, test01
    covers it). Compared with: the scene schema's own verdict (refused in one line) and finiteness;
    fails on e.g. a method dividing by a zero thickness or normal, or a Fresnel mode left
    unhandled by a method's hook."""
    check_renderable(data, folder, method, fresnel, truth=False)


@pytest.mark.skipif(not ENGINES, reason="no engine registered")
@settings(max_examples=2, **_SETTINGS)
@given(data=scenes())
@pytest.mark.parametrize("method", ENGINES)
def test05_every_engine_renders_or_refuses_in_one_line(folder, method, data):
    """test04's property for each registered engine (the web engines through the entry point), two
    drawn scenes each: the glTF export and the engine's page take any valid scene or refuse it in
    one line naming the method. Fails on e.g. an export that writes a NaN normal or a page that
    throws on a scene without the material it shades."""
    check_renderable(data, folder, method, "exact", truth=False)


def test03_the_strategies_reach_both_verdicts(folder):
    # the property means something only if both branches are taken: tally a fixed sample
    verdicts = []

    @settings(max_examples=40, database=None, **_SETTINGS)
    @given(data=scenes())
    def collect(data):
        try:
            parse_scene(data, folder / "fuzz.toml")
            verdicts.append("loads")
        except SceneError:
            verdicts.append("refused")
    collect()
    assert verdicts.count("loads") >= 5 and verdicts.count("refused") >= 5, verdicts
