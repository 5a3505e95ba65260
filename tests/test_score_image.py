"""Images from anywhere: ``envmap-compare score SCENE IMAGE.exr`` (compare.api.score_image, an ImageCase).

The independent thing compared with is the report's own row: ``compare.evaluate`` builds the report's
method cases (compare.engine.plans.method_cases) and scores the cube-map renderer's image itself; an
EXR of that same method written by ``envmap-compare render`` and scored through ``score`` must give
its masked PSNR, SSIM and FLIP (the plausible bugs: a different reference grid, a mask from another
grid, an image flipped or gamma-encoded on its way through the file, FULL and QUICK confused).
"""

import dataclasses
import json
import math
import re
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

import compare
from compare import cli, pages
from compare.engines.page import write_score_page
from compare.engine.cases import ImageCase
from compare.engine.selection import FULL, QUICK, reference
from envmap_core.cubemap import FACE_NAMES, face_axes
from envmap_core.image_io import linear_to_srgb, read_image, srgb8, write_image
from envmap_core.scene import load_scene

REPO = Path(__file__).resolve().parent.parent
SCENE = REPO / "scenes" / "flat_mirror.toml"


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """per_pixel_eye on flat_mirror at the report's quick grid (ss 2), as ``render`` writes it."""
    folder = tmp_path_factory.mktemp("score")
    assert cli.main(["render", str(SCENE), "--method", "per_pixel_eye", "--ss", str(QUICK.ss),
                     "-o", str(folder / "mine.exr")]) == 0
    return folder


def test01_score_reproduces_the_report_row(rendered, capsys):
    """The scores of the rendered EXR through ``score --quick --json`` equal the report's row of the same
    method at the same settings (compare.evaluate at QUICK, the scene at its own resolution): masked PSNR
    to 0.01 dB, SSIM and FLIP to 1e-4."""
    capsys.readouterr()
    assert cli.main(["score", str(SCENE), str(rendered / "mine.exr"), "--quick", "--json", "--label", "mine"]) == 0
    scored = json.loads(capsys.readouterr().out)
    (row,) = compare.evaluate([SCENE], ["per_pixel_eye"], dataclasses.replace(QUICK, width=None), timed=False).table()
    assert scored["label"] == "mine" and scored["settings"] == "QUICK"
    assert abs(scored["scores"]["psnr_masked"] - row["psnr_masked"]) < 0.01
    assert abs(scored["scores"]["psnr"] - row["psnr"]) < 0.01
    assert abs(scored["scores"]["ssim_masked"] - row["ssim_masked"]) < 1e-4
    assert abs(scored["scores"]["flip_masked"] - row["flip_masked"]) < 1e-4
    assert scored["floor_psnr_masked"] == pytest.approx(row["floor_psnr_masked"], abs=1e-9)
    assert 5 < row["psnr_masked"] < 60            # a real error, not an identical pair


def test02_the_page_shows_image_reference_and_error_maps(rendered, capsys):
    """``--out DIR`` writes DIR/index.html referencing the image, the reference and both error maps (all
    written, pixel-aligned with the scene's camera), with the report's viewer script, and scores.json
    holding what --json printed."""
    out = rendered / "page"
    assert cli.main(["score", str(SCENE), str(rendered / "mine.exr"), "--quick", "--out", str(out)]) == 0
    html = (out / "index.html").read_text()
    for name in ("image.png", "reference.png", "image.flip.png", "image.absdiff.png", "flip.colorbar.png",
                 "absdiff.colorbar.png"):
        assert (out / name).is_file() and name in html, name
    assert "Viewer.prototype.show" in html        # the report's viewer, inlined
    assert not (out / "linear.js").exists() and '<script src="linear.js">' not in html    # an LDR reference: PNGs
    document = json.loads((out / "scores.json").read_text())
    assert document["scene"] == "flat_mirror" and document["label"] == "mine"
    assert math.isfinite(document["scores"]["psnr_masked"])


@pytest.mark.parametrize("problem", ["missing", "resolution", "nan", "png"])
def test03_bad_images_are_refused_in_one_line(problem, rendered, tmp_path, capsys):
    """A missing file, another resolution, NaN/Inf pixels or an 8-bit PNG: exit 2, one line naming the file."""
    width, height = load_scene(SCENE).camera.resolution
    path = tmp_path / ("bad.png" if problem == "png" else "bad.exr")
    if problem == "resolution":
        write_image(path, np.zeros((height // 2, width, 3), np.float32))
    elif problem == "nan":
        image = np.zeros((height, width, 3), np.float32)
        image[3, 4, 1] = np.nan
        write_image(path, image)
    elif problem == "png":
        write_image(path, np.zeros((height, width, 3), np.float32))
    capsys.readouterr()
    assert cli.main(["score", str(SCENE), str(path), "--quick"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err, err
    if problem == "resolution":
        assert f"{width}x{height // 2} px" in err and f"renders {width}x{height}" in err


def test04_an_image_case_checks_its_image():
    """An ImageCase of the wrong shape cannot exist (ValueError naming the case)."""
    scene = load_scene(SCENE)
    truth = reference(scene, QUICK)
    with pytest.raises(ValueError, match="flat_mirror/x: image must be"):
        ImageCase("flat_mirror/x", scene, truth, np.zeros((4, 4, 3), np.float32))


# ---------------------------------------------------------------------------- scenes/README.md's conventions

README = (REPO / "scenes" / "README.md").read_text()


def _section() -> str:
    start = README.index("## Scoring an outside renderer")
    return README[start:README.index("\n## ", start + 1)]


def test05_readme_cube_face_table_is_the_renderers():
    """The README's (sc, tc) per face, parsed from its text, are envmap_core.cubemap.face_axes' S and T
    (independent: the module's own table). Fails when the table is edited in one place only."""
    axis = {"rx": [1, 0, 0], "ry": [0, 1, 0], "rz": [0, 0, 1]}
    found = re.findall(r"([+-][XYZ]) `\((-?r[xyz]), (-?r[xyz])\)`", _section())
    assert [name for name, _, _ in found] == ["+X", "-X", "+Y", "-Y", "+Z", "-Z"]
    for face, (_, sc, tc) in enumerate(found):
        s_axis, t_axis, _ = face_axes(face)
        for text, expected in ((sc, s_axis), (tc, t_axis)):
            sign = -1 if text.startswith("-") else 1
            np.testing.assert_array_equal(sign * np.array(axis[text.lstrip("-")]), expected, err_msg=FACE_NAMES[face])


def test06_readme_states_the_truths_sub_pixel_grids():
    """The README's ss per setting is the report's (FULL.ss, QUICK.ss)."""
    assert f"`ss` = {FULL.ss} full, {QUICK.ss} `--quick`" in _section()


@pytest.mark.parametrize("bug", ["rows bottom-up", "sRGB-encoded", "no sub-pixel grid"])
def test07_an_image_off_convention_scores_worse(bug, rendered, tmp_path):
    """The conventions matter to the score: the same per_pixel_eye image with its rows bottom-up (OpenGL's
    readback order), sRGB-encoded, or rendered at one sample per pixel instead of the truth's ss x ss box
    filter scores a lower masked PSNR than the image that follows them (row 0 = top, linear, ss 2)."""
    good = read_image(rendered / "mine.exr")
    if bug == "rows bottom-up":
        bad = good[::-1]
    elif bug == "sRGB-encoded":
        bad = linear_to_srgb(np.clip(good, 0, 1)).astype(np.float32)
    else:
        assert cli.main(["render", str(SCENE), "--method", "per_pixel_eye", "--ss", "1",
                         "-o", str(tmp_path / "ss1.exr")]) == 0
        bad = read_image(tmp_path / "ss1.exr")
    score = {name: compare.score_image(SCENE, image, QUICK).table()[0]["psnr_masked"]
             for name, image in (("good", good), ("bad", bad))}
    assert score["bad"] < score["good"] - 0.05, score


def test08_an_hdr_reference_ships_its_linear_images(rendered, tmp_path):
    """The score page of an HDR reference (the flat_mirror reference times 4: values above 1) writes
    linear.js, which the page loads, holding both images; decoded (compare.pages.decode_linear), each one's
    8-bit codes are its PNG's (independent: the PNGs imageio reads back) and its highlights keep their
    values to 2^-7. An LDR reference's page (test02's) has none. Plausible bugs: the script tag or the
    file missing, the images swapped, the reference's highlights clipped on their way into the page."""
    result = compare.score_image(SCENE, read_image(rendered / "mine.exr"), QUICK).results[0]
    bright = dataclasses.replace(result, reference_image=result.reference_image * 4)
    assert float(bright.reference_image.max()) > 1
    index = write_score_page(bright, tmp_path / "page", settings="QUICK")
    html = index.read_text()
    assert '<script src="linear.js"></script>' in html and "envmapDisplay" in html
    assert "HDR-FLIP ↓" in html and "EV error ↓" in html            # the highlight-seeing scores' columns
    script = (index.parent / "linear.js").read_text()
    for key, png, image in (("reference", "reference.png", bright.reference_image), ("image", "image.png", bright.image)):
        text = re.search(rf'\["{key}"\] = "([^"]+)"', script).group(1)
        decoded = pages.decode_linear(text, image.shape[:2])
        assert np.array_equal(srgb8(decoded), iio.imread(index.parent / png)[..., :3]), key
        bright_pixels = image > 1
        assert np.all(np.abs(decoded[bright_pixels] / image[bright_pixels] - 1) <= 2.0 ** -7), key
