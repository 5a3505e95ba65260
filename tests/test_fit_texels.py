"""The texel ceiling: the cube map's texels fitted with the lookup fixed, scored from a held-out camera.

What each test is checked against, sharing none of the code under test:

- the fit's differentiable padding against the cube map's own (numpy) padding of random faces;
- the smoothness prior's seams against texel directions computed here from the face table of the
  conventions (``u = (sc/|ma| + 1)/2``, ...), not the cube map module's;
- the held-out camera against the orbit's geometry: the target and the distance kept, the angle
  between the arms and their height along ``up``;
- the conjugate-gradient solver against numpy's dense solve of the same normal equations, the
  matrix built column by column from renders of one-texel maps by the plain renderer;
- the ceiling against the scene file: flat_mirror's room is a box, so box_projected renders it
  exactly, and no single map at infinity (per_pixel_eye's) can.
"""

import dataclasses
import json
import math

import numpy as np
import pytest

from compare import cli
from compare.engine.selection import QUICK
from compare.errors import InputError
from compare.fit.texels import (HELD_OUT_DEG, difference_energy, fit_texels, held_out_view, pad_faces_dr,
                                padding_taps, solve_texels, texel_pairs)
from envmap_core import methods as registry
from envmap_core.backend import backend
from envmap_core.cubemap import CubeMap
from envmap_core.image_io import read_image
from envmap_core.render import Renderer
from envmap_core.scene import load_scene
from small_scenes import make_scene

from conftest import SCENES

# the conventions' face table: face -> (major axis, its sign, sc = sign_s * r[axis_s], tc = sign_t * r[axis_t])
FACE_TABLE = {0: (0, +1, (-1, 2), (-1, 1)), 1: (0, -1, (+1, 2), (-1, 1)), 2: (1, +1, (+1, 0), (+1, 2)),
              3: (1, -1, (+1, 0), (-1, 2)), 4: (2, +1, (+1, 0), (-1, 1)), 5: (2, -1, (-1, 0), (-1, 1))}


def table_direction(face: int, row: int, col: int, n: int) -> np.ndarray:
    """The unit direction of texel (row, col) of an n-texel face, inverted from the face table by hand."""
    axis, sign, (sign_s, axis_s), (sign_t, axis_t) = FACE_TABLE[face]
    u, v = (col + 0.5) / n, (row + 0.5) / n
    d = np.zeros(3)
    d[axis] = sign
    d[axis_s] = sign_s * (2 * u - 1)     # sc = sign_s * r[axis_s] with |ma| = 1
    d[axis_t] = sign_t * (2 * v - 1)
    return d / np.linalg.norm(d)


def unravel(index: int, n: int) -> tuple[int, int, int]:
    return index // (n * n), (index // n) % n, index % n


@pytest.mark.parametrize("n", [1, 2, 5, 16])
def test01_the_fits_padding_is_the_cube_maps(n, rng):
    """The padding the fit renders through (drjit gathers of :func:`padding_taps`) against the cube map's
    own numpy padding of random faces, border corners included. The plausible bug: a corner's three taps
    summed in another order than the cube map's padding, or a channel offset."""
    faces = rng.uniform(0.0, 2.0, (6, n, n, 3)).astype(np.float32)
    padded = np.array(pad_faces_dr(backend().Float(faces.ravel()), n)).reshape(6, n + 2, n + 2, 3)
    np.testing.assert_allclose(padded, CubeMap(faces).padded_faces, rtol=1e-6, atol=1e-7)


def test02_the_seam_pairs_join_texels_that_neighbour_on_the_sphere():
    """Every pair of :func:`texel_pairs` across two faces joins texels whose directions, by the face table
    written here, are less than 1.5 texels apart (at N = 8 a texel spans 14 degrees at a face's centre);
    there are 12 N of them (12 edges of N texels), and each edge texel has exactly one partner on another
    face (a corner texel, two). The plausible bug: a seam paired with the wrong edge or reversed (the
    partner then lies across the face, up to 90 degrees away)."""
    n = 8
    pairs = texel_pairs(n)
    faces = pairs // (n * n)
    seams = pairs[faces[:, 0] != faces[:, 1]]
    assert len(pairs) == 12 * n * (n - 1) + 12 * n and len(seams) == 12 * n
    spacing = 2 * math.atan(1 / n)                  # the angle of a texel at a face's centre
    for a, b in seams:
        angle = math.acos(np.clip(table_direction(*unravel(a, n), n) @ table_direction(*unravel(b, n), n), -1, 1))
        assert angle < 1.5 * spacing, (unravel(a, n), unravel(b, n), math.degrees(angle))
    partners = np.bincount(seams.ravel(), minlength=6 * n * n)
    rows, cols = np.unravel_index(np.arange(6 * n * n) % (n * n), (n, n))
    on_edge = (rows == 0) | (rows == n - 1) | (cols == 0) | (cols == n - 1)
    corner = ((rows == 0) | (rows == n - 1)) & ((cols == 0) | (cols == n - 1))
    assert (partners[~on_edge] == 0).all() and (partners[on_edge & ~corner] == 1).all() and (partners[corner] == 2).all()


def test03_the_seam_term_reaches_the_neighbour_faces_edge_texel():
    """A correction on one face's edge texel (+X, row 3, column 0; red only): the prior's gradient reaches
    its three neighbours on its face and one texel of another face, whose direction by the face table
    written here is within 1.5 texels of it. The plausible bug: a prior within faces only (the seams
    free to tear), or a gradient scattered to the wrong texel."""
    n = 8
    source = 0 * n * n + 3 * n + 0
    values = np.zeros((6 * n * n, 3))
    values[source, 0] = 1.0
    energy, half_gradient = difference_energy(values, n)
    assert energy == pytest.approx(4.0)             # four neighbours, one unit apart each
    reached = [int(i) for i in np.flatnonzero(half_gradient[:, 0]) if i != source]
    assert np.all(half_gradient[:, 1:] == 0)
    other = [i for i in reached if i // (n * n) != 0]
    assert len(reached) == 4 and len(other) == 1
    angle = math.acos(table_direction(*unravel(source, n), n) @ table_direction(*unravel(other[0], n), n))
    assert angle < 1.5 * 2 * math.atan(1 / n)
    assert half_gradient[other[0], 0] == pytest.approx(-1.0)


def test04_the_held_out_camera_orbits_the_target():
    """flat_mirror's camera orbited HELD_OUT_DEG about the vertical through its target: the target, up and
    the distance to it kept, the arm turned by that angle about up (its height along up unchanged), the
    object still in view. The plausible bug: the eye rotated about the origin, or about its own axis."""
    scene = load_scene(SCENES / "flat_mirror.toml")
    held = held_out_view(scene)
    up = np.asarray(scene.camera.up) / np.linalg.norm(scene.camera.up)
    arm, turned = (np.subtract(c.origin, c.target) for c in (scene.camera, held.camera))
    assert held.camera.target == scene.camera.target and held.camera.up == scene.camera.up
    assert np.linalg.norm(turned) == pytest.approx(np.linalg.norm(arm))
    assert turned @ up == pytest.approx(arm @ up)
    flat, flat_turned = arm - (arm @ up) * up, turned - (turned @ up) * up
    cosine = flat @ flat_turned / (np.linalg.norm(flat) * np.linalg.norm(flat_turned))
    assert math.degrees(math.acos(cosine)) == pytest.approx(HELD_OUT_DEG)
    assert np.cross(flat, flat_turned) @ up > 0            # counter-clockwise seen from above
    masks = [Renderer(s).render("per_pixel_eye").mask.sum() for s in (scene, held)]
    assert masks[1] > 0.9 * masks[0]


def test05_conjugate_gradients_reach_the_normal_equations_solution(tmp_path, rng):
    """On a 16-pixel mirror ball in a 3-texel cube map, the fitted map after 60 iterations against numpy's
    dense solve of (A^T W A + w D^T D) d = A^T W (t - A x0 - b), A built column by column from the plain
    renderer's images of one-texel maps (the image is affine in the texels: every column is the image
    of a unit texel less the image of a black map), D from the prior's pairs. The plausible bug: a wrong
    step length or direction update (the solve stalls or wanders), or a gradient that is not A^T W r."""
    n = 3
    env = {"kind": "box", "procedural": "gradient", "half_size": 2.0, "face_size": n}
    scene = make_scene(tmp_path, [{"name": "ball", "shape": "sphere", "tessellation": 12, "scale": 0.8,
                                   "material": {"type": "mirror"}}], env, resolution=(16, 16))
    method = registry.spec("per_pixel_eye")
    x0 = rng.uniform(0.2, 1.0, (6, n, n, 3))
    truth = rng.uniform(0.0, 1.0, (16, 16, 3)).astype(np.float32)
    offset_image = Renderer(scene, cubemap=CubeMap(np.zeros((6, n, n, 3)))).render(method, ss=2)
    mask = offset_image.mask
    columns = []
    for k in range(6 * n * n):
        unit = np.zeros((6 * n * n, 3))
        unit[k] = 1.0
        image = Renderer(scene, cubemap=CubeMap(unit.reshape(6, n, n, 3))).render(method, ss=2).image
        columns.append((image - offset_image.image)[..., 0][mask])     # the same weights in every channel
    a = np.stack(columns, axis=1).astype(np.float64)
    pairs = texel_pairs(n)
    d = np.zeros((len(pairs), 6 * n * n))
    d[np.arange(len(pairs)), pairs[:, 0]], d[np.arange(len(pairs)), pairs[:, 1]] = 1.0, -1.0
    weight = 0.3
    target = truth[mask].astype(np.float64) - offset_image.image[mask] - a @ x0.reshape(-1, 3)
    correction = np.linalg.solve(a.T @ a + weight * d.T @ d, a.T @ target)
    fitted, losses = solve_texels(scene, method, x0, truth, mask, ss=2, steps=60, smoothness=weight)
    np.testing.assert_allclose(fitted.reshape(-1, 3), x0.reshape(-1, 3) + correction, atol=1e-5)
    assert losses[-1] < losses[0] and all(b <= a_ + 1e-7 for a_, b in zip(losses, losses[1:]))


@pytest.mark.parametrize("argv,expected", [
    (["--method", "glossy_box", "--texels"], "--method glossy_box: its lookups do not read"),
    (["--method", "box_projected", "--texels", "--rate", "0.1"], "--rate: not with --texels"),
    (["--method", "box_projected", "--smoothness", "1"], "--smoothness: only with --texels"),
    (["--method", "per_pixel_eye", "--texels", "--smoothness", "-1"], "--smoothness: expected a finite number >= 0"),
    (["--method", "per_pixel_eye", "--texels", "--steps", "-2"], "--steps: expected an integer >= 0"),
])
def test06_bad_texel_input_is_one_line_and_exit_2(argv, expected, capsys):
    """Each mistake is one line naming the option, exit 2, before anything renders."""
    assert cli.main(["fit", str(SCENES / "flat_mirror.toml"), *argv]) == 2
    err = capsys.readouterr().err
    assert expected in err and err.count("\n") == 1, err


def test07_flat_mirror_one_map_at_infinity_stays_below_the_box(groundtruth_cache):
    """flat_mirror at 64 px (10 iterations; about 5 s with its references): per_pixel_eye's texel ceiling, from the held-out camera, stays below
    box_projected's score there (the room is a box: its lookup is the truth's up to the grid), and
    above per_pixel_eye as configured (the fit learns something that transfers); on the training view
    the fitted map scores above the held-out view (what it memorised: the held-out view keeps that out
    of the ceiling). The plausible bug: a held-out view that is the training view, or truths rendered at
    the wrong camera (the ceiling would pass the box)."""
    settings = dataclasses.replace(QUICK, width=64)
    scene = load_scene(SCENES / "flat_mirror.toml")
    ceiling = fit_texels(scene, registry.spec("per_pixel_eye"), settings, steps=10, cache_dir=groundtruth_cache)
    box = fit_texels(scene, registry.spec("box_projected"), settings, steps=0, cache_dir=groundtruth_cache)
    held = {name: s["psnr_masked"] for name, s in ceiling.scores["held_out"].items()}
    training = {name: s["psnr_masked"] for name, s in ceiling.scores["training"].items()}
    box_held = box.scores["held_out"]["configured"]["psnr_masked"]
    assert not ceiling.errors and not box.errors
    assert held["texels"] < box_held - 20, (held, box_held)
    assert held["texels"] > held["configured"] + 2, held
    assert training["texels"] > held["texels"] + 2, (training, held)


def test08_the_texels_command_prints_and_writes(tmp_path, capsys, groundtruth_cache):
    """``fit --texels --json --out DIR`` on flat_mirror (quick, 2 iterations): the printed JSON is the file's,
    with finite scores from both views and the held-out camera named, and the fitted map is written as a
    horizontal cross of the environment's size, and the page shows both views' images and error maps. The
    plausible bug: NaN in the JSON, a map of another size, or a view's images missing from the page."""
    out = tmp_path / "texels"
    rc = cli.main(["fit", str(SCENES / "flat_mirror.toml"), "--method", "per_pixel_eye", "--texels", "--quick",
                   "--steps", "2", "--json", "--out", str(out), "--cache", str(groundtruth_cache)])
    document = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert json.loads((out / "texels.json").read_text()) == document
    for view in ("training", "held_out"):
        for which in ("configured", "texels"):
            assert math.isfinite(document["scores"][view][which]["psnr_masked"])
    assert document["camera"]["degrees"] == HELD_OUT_DEG and len(document["losses"]) == 3
    n = load_scene(SCENES / "flat_mirror.toml").environment.face_size
    assert read_image(out / "texels.exr").shape == (3 * n, 4 * n, 3)
    # the page: per view the truth, the configured and the texels' renders with their error maps
    html = (out / "index.html").read_text()
    for view in ("training", "held_out"):
        shapes = {read_image(out / view / f"{key}.png").shape for key in ("reference", "configured", "texels")}
        assert len(shapes) == 1, shapes
        for key in ("configured", "texels"):
            assert (out / view / f"{key}.flip.png").is_file() and (out / view / f"{key}.absdiff.png").is_file()
            assert f'"{view}/{key}.png"' in html


def test09_the_padding_taps_refuse_a_map_too_large_to_index():
    """The texel fit's size limit: a map of 2^24 texels or more is refused in one line."""
    with pytest.raises(InputError, match="face_size 1673: too large"):
        padding_taps(1673)
