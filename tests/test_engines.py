"""Engines as methods: a renderer that draws the whole frame itself, through the same door as a drjit method.

The independent things compared with: a tiny Python command that writes a known image (it must come
back pixel for pixel), and the registry's own contract.
"""
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from compare import study
from compare.engine import plans, selection, timing
from compare.engines import command_engine, webgl
from envmap_core import methods as registry
from envmap_core.methods import EMULATED_DEVICE, Method, MethodError, Param
from envmap_core.render import Renderer
from envmap_core.scene import load_scene
from small_scenes import scene_toml

REPO = Path(__file__).resolve().parent.parent

SCENE = scene_toml(description="a mirror ball for the command engine", camera={"origin": [0.0, 0.0, 4.0]},
                   resolution=(32, 24), environment={"kind": "distant", "procedural": "gradient", "face_size": 16},
                   tessellation=16)

# the tiny renderer: writes a constant image of the size it is asked for (linear RGB EXR)
COMMAND = """import sys
import numpy as np
from envmap_core.image_io import write_image
gltf, out, width, height, grey = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
assert gltf.endswith(".gltf")
write_image(out, np.full((height, width, 3), grey, np.float32))
"""


@pytest.fixture
def constant_engine(tmp_path):
    script = tmp_path / "constant.py"
    script.write_text(COMMAND)
    method = command_engine("constant_grey", [sys.executable, str(script), "{gltf}", "{out}", "{width}", "{height}", "{grey}"],
                            materials=("mirror",), params=(Param("grey", 0.25, "the colour", minimum=0.0),),
                            device="test cpu", description="a constant image, from a Python command")
    registry.register(method, replace=True)
    yield method
    registry.unregister(method.name)


def test01_a_command_engine_renders_through_the_renderer(tmp_path, constant_engine):
    """The renderer calls the engine's frame hook: the command's image comes back at the scene's
    resolution, the ss x ss blocks averaged, the mask the rasterizer's. Fails when the hook is not
    called (a drjit image), the image is not downsampled, or the placeholders are not filled."""
    path = tmp_path / "ball.toml"
    path.write_text(SCENE)
    scene = load_scene(path)
    renderer = Renderer(scene)
    result = renderer.render("constant_grey", ss=2, params={"grey": 0.5})
    assert result.image.shape == (24, 32, 3)
    np.testing.assert_array_equal(result.image, np.float32(0.5))
    np.testing.assert_array_equal(result.mask, renderer.render("per_pixel_eye", ss=2).mask)
    assert result.engine["device"] == "test cpu" and result.engine["command_s"] > 0


def test02_a_command_engine_gets_a_report_row(tmp_path, constant_engine):
    """The report measures a user's engine like any method: a row with scores, a picture, a CSV line
    and a timing that names its device and counts the engine's few frames. Fails when the report
    drops engine rows, or times an engine with the drjit methods' frame count."""
    path = tmp_path / "ball.toml"
    path.write_text(SCENE)
    settings = selection.ReportSettings(width=32, ss=1, ladder_spp=(1, 4), quick=True, pixel_ss=None,
                                        methods=(registry.spec("constant_grey"), registry.spec("per_pixel_eye")))
    outcome = study.write_report([path], tmp_path / "report", settings=settings, progress=False)
    assert not outcome.failed, outcome.failed
    document = json.loads((tmp_path / "report" / "metrics.json").read_text())
    (scene,) = document["scenes"]
    row = next(m for m in scene["methods"] if m["method"] == "constant_grey")
    assert row["timing"]["device"] == "test cpu"
    assert row["timing"]["frames"] == timing.ENGINE_FRAMES
    assert (tmp_path / "report" / "ball" / "constant_grey.png").is_file()
    assert math.isfinite(row["psnr"])
    assert "constant_grey" in (tmp_path / "report" / "metrics.csv").read_text()


def test03_engine_methods_declare_no_shading_hooks():
    """An engine renders whole frames: a shading hook beside a frame hook is a contradiction."""
    with pytest.raises(MethodError, match="no shading hooks"):
        Method("bad_engine", "x", frame=lambda *a: None, reflection=lambda *a: None)
    engine = Method("good_engine", "x", frame=lambda *a: None)
    assert engine.is_engine and engine.to_dict()["engine"] is True
    assert not registry.get("per_pixel_eye").is_engine


def test04_engines_get_one_variant_per_glass_scene_and_none_where_unsupported(tmp_path):
    """An engine weighs its own Fresnel (one variant on glass, not one per mode), and a scene it cannot
    render (its ``unsupported`` hook) gets no case of it. Fails when the plan gives an engine three
    Fresnel variants, or a case on a scene its export refuses."""
    path = tmp_path / "glass.toml"
    path.write_text(SCENE.replace('"mirror"', '"glass"'))
    scene = load_scene(path)
    engine = Method("glass_engine", "x", frame=lambda *a: None, materials=("glass",))
    picky = Method("picky_engine", "x", frame=lambda *a: None, unsupported=lambda s: "not this one")
    for method in (engine, picky):
        registry.register(method, replace=True)
    try:
        variants = selection.method_variants(scene, [registry.spec("glass_engine"), registry.spec("per_pixel_eye"),
                                                     registry.spec("picky_engine")])
        assert [(m.name, f) for m, f in variants if m.name == "glass_engine"] == [("glass_engine", None)]
        assert len([1 for m, _ in variants if m.name == "per_pixel_eye"]) == 3
        assert not any(m.name == "picky_engine" for m, _ in variants)
        cases = plans.method_cases([scene], selection.ReportSettings(methods=(registry.spec("glass_engine"),)))
        assert [c.frames for c in cases] == [timing.ENGINE_FRAMES]
    finally:
        registry.unregister("glass_engine")
        registry.unregister("picky_engine")


def test05_unknown_placeholders_are_refused():
    with pytest.raises(MethodError, match=r"unknown placeholder \{colour\}"):
        command_engine("bad_command", "render {gltf} --colour {colour}")
    with pytest.raises(MethodError, match="empty"):
        command_engine("empty_command", "")


def test06_the_shipped_engines_register_through_the_plugin_door(capsys):
    """The web engines come in through the door a user's plug-in uses: the package's entry point
    (``envmap_compare.methods``, what ``pip install`` declares), so ``methods --json`` lists all six as
    engines; ``--plugin compare.engines.webgl:METHODS`` names the same objects. Fails when the entry
    point is dropped from pyproject.toml or names something else, or an engine lacks its
    ``unavailable`` hook (a machine without Chromium would fail its cases instead of a note)."""
    from importlib import metadata
    from compare import cli
    points = {e.name: e.value for e in metadata.entry_points(group=registry.ENTRY_POINT_GROUP)}
    assert points.get("web_engines") == "compare.engines.webgl:METHODS"
    assert cli.main(["methods", "--json"]) == 0
    listed = {m["name"]: m for m in json.loads(capsys.readouterr().out)}
    shipped = {"three_standard", "three_probe", "three_transmission", "babylon_pbr", "babylon_local",
               "babylon_refraction"}
    assert shipped <= set(listed) and all(listed[name]["engine"] for name in shipped)
    assert {m.name for m in webgl.METHODS} == shipped
    assert all(m.is_engine and m.unavailable is not None for m in webgl.METHODS)
    assert registry.load_method("compare.engines.webgl:METHODS").name in shipped


def test07_emulated_timings_stay_out_of_equal_time():
    """Seconds measured on SwiftShader are no GPU's: the timing says so."""
    assert timing.emulated({"device": EMULATED_DEVICE})
    assert not timing.emulated({"device": "NVIDIA H100"}) and not timing.emulated({})


def test08_an_engine_that_cannot_run_here_is_left_out_in_one_line(tmp_path, constant_engine, capsys):
    """A method whose ``unavailable`` hook names a reason (the web engines without Chromium): the report
    goes on without it and says why at the top; asked for every method (the CLI in CI) it stops, one
    line, before anything renders; the check warns that its entries are not checked (exit 1), instead
    of failing them or calling them stale. Fails when the report renders it anyway (a failed case), a
    missing engine goes unnoticed in CI, or the check counts its entries as failures."""
    import dataclasses
    from compare import cli
    from compare.baseline import calibration, check
    from compare.baseline import thresholds as baseline
    from compare.errors import InputError
    path = tmp_path / "ball.toml"
    path.write_text(SCENE)
    missing = dataclasses.replace(constant_engine, name="missing_engine", unavailable=lambda: "no browser here")
    registry.register(missing, replace=True)
    try:
        settings = selection.ReportSettings(width=32, ss=1, ladder_spp=(1, 4), quick=True, pixel_ss=None,
                                            methods=(registry.spec("missing_engine"), registry.spec("per_pixel_eye")))
        outcome = study.write_report([path], tmp_path / "report", settings=settings, progress=False)
        assert not outcome.failed, outcome.failed
        document = json.loads((tmp_path / "report" / "metrics.json").read_text())
        assert [m["method"] for m in document["scenes"][0]["methods"]] == ["per_pixel_eye"]
        assert document["notes"] == ["engines unavailable (missing_engine): no browser here"]
        with pytest.raises(InputError, match=r"^engines unavailable \(missing_engine\): no browser here \(every"):
            study.write_report([path], tmp_path / "strict", settings=settings, progress=False,
                               require_every_method=True)
        assert not (tmp_path / "strict").exists()
        # the check: a baseline naming both; the engine's entry is not run and not failed
        samples = {baseline.CaseKey("ball", "per_pixel_eye"): {"psnr_masked": [0.0], "ssim_masked": [0.0],
                                                              "flip_masked": [1.0]},
                   baseline.CaseKey("ball", "missing_engine"): {"psnr_masked": [99.0], "ssim_masked": [1.0],
                                                               "flip_masked": [0.0]}}
        run = check.run_settings(True)
        file = tmp_path / "thresholds.toml"
        baseline.write_thresholds(calibration.thresholds_from_samples(samples, run), file)
        code = cli.main(["check", "--quick", "--thresholds", str(file), "--cache", str(tmp_path / "cache"),
                         "--out", str(tmp_path / "check"), str(path)])
        out = capsys.readouterr().out
        assert code == 1, out
        assert "WARN: engines unavailable (missing_engine): no browser here; their entries are not checked" in out
        assert "missing_engine" not in out.replace("engines unavailable (missing_engine)", "")
    finally:
        registry.unregister("missing_engine")


def test09_a_pages_pixels_come_back_row_flipped_and_checked():
    """The bytes a page posts (float32 RGBA rows bottom-up, as WebGL reads them) come back [H, W, 4], row 0
    at the top, bit for bit; a post of the wrong size is refused in one line. Compared with numpy's own
    layout of the same values. Bugs caught: rows left bottom-up, a channel order or dtype mix-up, a
    short transfer accepted."""
    from compare.engines import browser
    rows_bottom_up = np.arange(3 * 2 * 4, dtype=np.float32).reshape(3, 2, 4) + 0.5
    pixels = browser.decode_pixels(rows_bottom_up.tobytes(), 2, 3)
    assert pixels.dtype == np.float32 and pixels.flags.c_contiguous
    np.testing.assert_array_equal(pixels, rows_bottom_up[::-1])
    with pytest.raises(browser.EngineError, match=r"posted 95 bytes, expected 24 float32 values"):
        browser.decode_pixels(rows_bottom_up.tobytes()[:-1], 2, 3)
