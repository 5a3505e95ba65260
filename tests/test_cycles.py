"""The second truth: Blender's Cycles on the scene's glTF export (compare.truth.cycles), against Mitsuba.

Cycles shares none of the Mitsuba translation's code: it reads the glTF export with Blender's own
importer, its camera, its BSDFs and its sampler are Blender's. Mitsuba's side here is the
deterministic integrator's stratified renders (the pixel integral, :func:`groundtruth.render` with
``jitter``), or its path tracer for rough mirrors. What each test would catch is in its docstring.
"""

import dataclasses
import json
import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from envmap_core.render import Renderer
from envmap_core.scene import load_scene

from compare.engine.selection import resized
from compare.errors import InputError
from compare.scoring import metrics
from compare.truth import cycles, groundtruth

pytestmark = pytest.mark.usefixtures("blender")


def _scene(scenes_dir, name, width, **truth):
    scene = resized(load_scene(scenes_dir / f"{name}.toml"), width)
    if truth:
        scene = dataclasses.replace(scene, groundtruth=dataclasses.replace(scene.groundtruth, **truth))
    return scene


def _mitsuba(scene, ss=4, seeds=(0, 1)):
    """The pixel integral (two stratified renders) and its floor on ``mask``."""
    return [groundtruth.render(scene, ss=ss, jitter=seed) for seed in seeds]


def _cycles(scene, spp, seeds=(0, 1), **options):
    return [cycles.render(scene, spp=spp, seed=seed, **options) for seed in seeds]


def _agreement(scene, mitsuba, blender, mask):
    """(PSNR of the two means on ``mask``, the floor they meet at when both are right)."""
    floors = [metrics.noise_floor_psnr(images, mask=mask, display=scene.display) for images in (mitsuba, blender)]
    psnr = metrics.psnr(np.mean(mitsuba, 0), np.mean(blender, 0), mask=mask, display=scene.display)
    return psnr, metrics.combined_floor(*floors)


def _mask(scene, ss=4):
    return Renderer(scene).render("per_pixel_eye", ss=ss).mask


def test01_environment_alone_agrees(scenes_dir):
    """The background alone (sphere_distant without its sphere: the lat-long sky over a checker ground,
    Mitsuba's ``envmap``) at >= 45 dB over the whole image. Fails when the world's axes (glTF's +Y up
    against Blender's +Z up), Mitsuba's lat-long addressing (rows on the poles, u from -Z), the camera's
    projection or its fov axis are wrong."""
    scene = dataclasses.replace(_scene(scenes_dir, "sphere_distant", 48), objects=())
    psnr, floor = _agreement(scene, _mitsuba(scene), _cycles(scene, 32), None)
    assert psnr >= 45.0, (psnr, floor)


def test02_mirror_ball_agrees(scenes_dir):
    """A roughness-0 mirror sphere (sphere_distant) at >= 45 dB masked. Fails when the mirror is not
    Fresnel-free (a Principled or a dielectric-Fresnel surface), one-sided the wrong way, or its normals
    (the export's vertex normals, Blender's custom normals) are off."""
    scene = _scene(scenes_dir, "sphere_distant", 48)
    mask = _mask(scene)
    psnr, floor = _agreement(scene, _mitsuba(scene), _cycles(scene, 64), mask)
    assert psnr >= 45.0, (psnr, floor)


def test03_a_flipped_axis_of_the_export_fails(scenes_dir, tmp_path):
    """The same mirror ball with the export's x axis flipped (every node's matrix mirrored, the camera
    with it; the environment not): the background and the reflection come out mirrored and the score
    falls far below 45 dB. Fails when the comparison cannot see an axis convention at all (a symmetric
    scene, or a world lookup that ignores direction)."""
    scene = _scene(scenes_dir, "sphere_distant", 48)
    mask = _mask(scene)
    images = []
    for seed in (0, 1):
        folder = tmp_path / f"seed{seed}"
        job = cycles.write_job(scene, folder, spp=64, seed=seed)
        gltf = Path(json.loads(job.read_text())["gltf"])
        document = json.loads(gltf.read_text())
        flip = np.diag([-1.0, 1.0, 1.0, 1.0])
        for node in document["nodes"]:
            if "matrix" in node:
                node["matrix"] = (flip @ np.asarray(node["matrix"]).reshape(4, 4).T).T.reshape(-1).tolist()
        gltf.write_text(json.dumps(document))
        images.append(cycles.run_job(job, scene))
    mitsuba = _mitsuba(scene)
    good, _ = _agreement(scene, mitsuba, _cycles(scene, 64), None)
    flipped = metrics.psnr(np.mean(mitsuba, 0), np.mean(images, 0), mask=None, display=scene.display)
    assert good >= 45.0 and flipped < 30.0, (good, flipped)


def test04_bounce_mapping_on_both_sides_of_the_boundary(scenes_dir):
    """Mitsuba's max_depth D is Cycles' D - 2 bounces: a glass sphere at D = 3 (refract in, refract out,
    the environment) agrees with Cycles at 1 bounce; at D = 2 (the exit is cut: the sphere's inside
    black) with 0 bounces; and Cycles at 1 bounce does not agree with Mitsuba at D = 2. Fails with the
    mapping off by one either way (D - 1 renders one more scattering than Mitsuba)."""
    agree, cross = {}, None
    renders = {}
    for depth in (2, 3):
        scene = _scene(scenes_dir, "glass_sphere", 40, max_depth=depth)
        mask = _mask(scene)
        renders[depth] = (scene, mask, _mitsuba(scene), _cycles(scene, 64))
        assert cycles.blender_bounces(depth) == depth - 2
        agree[depth] = _agreement(scene, renders[depth][2], renders[depth][3], mask)
    scene, mask, mitsuba_2, _ = renders[2]
    cross = metrics.psnr(np.mean(mitsuba_2, 0), np.mean(renders[3][3], 0), mask=mask, display=scene.display)
    for depth, (psnr, floor) in agree.items():
        assert psnr >= min(floor - metrics.FLOOR_MARGIN_DB, 40.0), (depth, psnr, floor)
    assert cross < 20.0, cross


def test05_a_killed_blender_is_one_line_naming_the_signal(scenes_dir):
    """Blender killed mid-render (SIGKILL from outside, as the kernel's OOM killer would): one
    CyclesError line naming the signal, no traceback of Blender's, the caller alive. Fails when a
    crash escapes as a hang, an unreadable file or a Python traceback."""
    scene = _scene(scenes_dir, "glass_sphere", 64)
    killer = threading.Thread(target=_kill_blender_soon, daemon=True)
    killer.start()
    with pytest.raises(cycles.CyclesError) as caught:
        cycles.render(scene, spp=100000, seed=0)
    message = str(caught.value)
    assert "SIGKILL" in message and "\n" not in message, message


def _kill_blender_soon():
    for _ in range(200):
        time.sleep(0.1)
        found = subprocess.run(["pgrep", "-f", str(cycles.JOB_SCRIPT)], capture_output=True, text=True).stdout.split()
        if found:
            time.sleep(1.0)
            for pid in found:
                subprocess.run(["kill", "-KILL", pid])
            return


def test06_bad_settings_and_scenes_are_one_line(scenes_dir):
    """spp 0 and a mix (no glTF material) are refused with one line naming the key, before Blender starts."""
    scene = _scene(scenes_dir, "sphere_distant", 16)
    with pytest.raises(InputError, match="spp"):
        cycles.render(scene, spp=0)
    mix = load_scene(scenes_dir / "mix_logo.toml")
    assert "objects[0].material.type" in cycles.unsupported(mix)
    with pytest.raises(InputError, match="mix"):
        cycles.render(mix, spp=1)


def test07_the_cache_serves_the_same_bits_and_a_new_seed_misses(scenes_dir, tmp_path):
    """A second call is a hit with the stored image; another seed is a miss with another image (the
    seed reaches Cycles). Fails when the key leaves out the seed, or the entry is not what was rendered."""
    scene = _scene(scenes_dir, "sphere_distant", 24)
    first = cycles.render_cached(scene, spp=8, seed=0, cache_dir=tmp_path)
    again = cycles.render_cached(scene, spp=8, seed=0, cache_dir=tmp_path)
    other = cycles.render_cached(scene, spp=8, seed=1, cache_dir=tmp_path)
    assert not first.hit and again.hit and not other.hit
    assert np.array_equal(first.image, again.image) and not np.array_equal(first.image, other.image)


def test08_combined_floor_against_synthetic_noise(rng):
    """Two truths with independent Gaussian noise (sd 0.01 and 0.02 on the same image, two seeds each):
    the PSNR between their means (the display's sRGB-encoded images, as every score) matches
    :func:`combined_floor` of their floors within 0.3 dB. Fails when the variances do not add (the
    larger floor alone, or their mean, misses by 1 dB or more here)."""
    truth = rng.uniform(0.2, 0.8, (128, 128, 3)).astype(np.float32)
    a = [np.clip(truth + rng.normal(0, 0.01, truth.shape), 0, 1).astype(np.float32) for _ in range(2)]
    b = [np.clip(truth + rng.normal(0, 0.02, truth.shape), 0, 1).astype(np.float32) for _ in range(2)]
    floors = [metrics.noise_floor_psnr(x, mask=None) for x in (a, b)]
    measured = metrics.psnr(np.mean(a, 0), np.mean(b, 0), mask=None)
    assert abs(measured - metrics.combined_floor(*floors)) < 0.3
    assert abs(measured - min(floors)) > 0.9 and abs(measured - sum(floors) / 2) > 0.9
    assert metrics.truths_agree(measured, floors) is True
    assert metrics.truths_agree(measured - 5.0, floors) is False


@pytest.mark.slow
def test09_glass_ball_agrees(scenes_dir):
    """The glass ball (glass_sphere, ior 1.5, its labelled grid at infinity as far walls) at >= 45 dB
    masked against the pixel integral, at 128 px with 256 spp x 2 seeds: Cycles' Glass BSDF (Fresnel,
    refraction, total internal reflection) and the bounce mapping at the scene's own depth. Fails with
    a wrong ior, a one-sided glass, a missing internal bounce or the far walls misplaced."""
    scene = _scene(scenes_dir, "glass_sphere", 128)
    mask = _mask(scene)
    psnr, floor = _agreement(scene, _mitsuba(scene, ss=8), _cycles(scene, 256), mask)
    assert psnr >= 45.0, (psnr, floor)


@pytest.mark.slow
def test10_a_translation_difference_is_flagged_with_its_cause(scenes_dir, tmp_path):
    """Cycles given the glass sphere at ior 1.6 where Mitsuba renders 1.5 (what a translator that lost
    the ior would do), with the restricted comparisons paired the same way: the scene is flagged, the
    background alone agrees, and the cause is the first depth at which they part, the light after one
    scattering (the entry's Fresnel reflection and the refraction). Fails when the flag misses a 0.1
    ior error, or the cause search takes the wrong restriction (the cause is the first restriction that
    disagrees: here max_depth 3, refract in and out, where the entry's reflection alone, 4 % against
    5.3 %, stays inside the floors at max_depth 2)."""
    from compare.engine import plans
    from compare.engine.cases import AgreementCase, CyclesReference, PixelIntegral
    from compare.engine.run import run_cases
    from compare.report import agreement

    right = _scene(scenes_dir, "glass_sphere", 32)
    glass = dataclasses.replace(right.objects[0].material, ior=1.6)
    wrong = dataclasses.replace(right, objects=(dataclasses.replace(right.objects[0], material=glass),))
    pairs = [(None, right, wrong)] + [(r.name, r.scene, w.scene) for r, w in
                                       zip(plans.restrictions(right), plans.restrictions(wrong))]
    cases = [AgreementCase(f"glass/{name}", a, CyclesReference(b, 64, (0, 1), mask_ss=2), PixelIntegral(a, 4, (0, 1)),
                           tag=(plans.AGREEMENT, "glass", name)) for name, a, b in pairs]
    results = run_cases(cases, cache_dir=tmp_path)
    line = agreement.scene_agreement(results, plans.restrictions(right))
    by_name = {c["restriction"]: c for c in line["restrictions"]}
    assert line["flagged"] and by_name["background"]["agrees"] is True, line
    first = next(r for r in plans.restrictions(right) if by_name[r.name]["agrees"] is False)
    assert first.name in ("max_depth 2", "max_depth 3") and line["cause"] == first.cause, line["cause"]
    # the same results with the glass declared an open sheet: the cause names the declared difference first
    declared = agreement.scene_agreement(results, plans.restrictions(right), open_glass=["sphere"])
    assert declared["cause"].startswith("declared: the glass 'sphere' is an open sheet") and \
        declared["declared"] == ["sphere"]


@pytest.mark.slow
def test11_the_report_carries_the_agreement_line(tmp_path):
    """``report --quick`` on flat_mirror: metrics.json's scene entry has the agreement (Mitsuba against
    Cycles, both floors, agreeing), the page shows the line, ``--no-cycles`` leaves it out, and
    ``--against-cycles`` scores each method against Cycles too, with the ranking. Fails when the
    agreement case is not planned, not scored or not presented, or the methods' second scores are lost."""
    from compare import cli
    scene = Path(__file__).resolve().parent.parent / "scenes" / "flat_mirror.toml"
    args = ["report", str(scene), "--quick", "--no-sweeps", "--method", "per_pixel_eye", "--cache", str(tmp_path / "c")]
    assert cli.main([*args, "--out", str(tmp_path / "with"), "--strict"]) in (0, 1)
    document = json.loads((tmp_path / "with" / "metrics.json").read_text())
    line = document["scenes"][0]["agreement"]
    assert line["flagged"] is False and line["measured"]["agrees"] is True, line
    assert line["measured"]["floors"]["mitsuba"] and line["measured"]["floors"]["cycles"]
    assert 'data-agreement="measured"' in (tmp_path / "with" / "index.html").read_text()
    assert cli.main([*args, "--out", str(tmp_path / "without"), "--no-cycles"]) in (0, 1)
    assert json.loads((tmp_path / "without" / "metrics.json").read_text())["scenes"][0]["agreement"] is None
    # --against-cycles: the methods against Cycles too, and their ranking there (two methods: a ranking)
    two = [*args, "--method", "constant_eye", "--out", str(tmp_path / "against"), "--against-cycles"]
    assert cli.main(two) in (0, 1)
    entry = json.loads((tmp_path / "against" / "metrics.json").read_text())["scenes"][0]
    scores = {m["label"]: (m["psnr_masked"], m["cycles"]["psnr_masked"]) for m in entry["methods"]}
    assert set(scores) == {"per_pixel_eye", "constant_eye"}
    # the two truths agree far above both methods' errors: each scores the same against either (to 0.2 dB),
    # and the order holds (per_pixel_eye 5 dB ahead)
    assert all(abs(a - b) < 0.2 for a, b in scores.values()), scores
    assert scores["per_pixel_eye"][1] > scores["constant_eye"][1] + 3.0, scores
    assert entry["cycles_ranking"]["flips"] == [] and entry["cycles_ranking"]["cycles"][0] == "per_pixel_eye"


@pytest.mark.slow
def test12_an_open_glass_sheet_differs_by_eta_squared(scenes_dir, tmp_path):
    """The back half of glass_sphere's sphere alone (an open shell: the camera ray crosses it once into
    "glass" and never out): Mitsuba's dielectric scales the radiance it carries across by eta^2 and Cycles'
    Glass BSDF does not, so where light came through the sheet Mitsuba is 1.5^2 = 2.25 times brighter (the
    upper quartile of the masked ratio, within 0.1), while the closed sphere agrees (test09). ``open_glass``
    names the shell and not the closed sphere. Fails when either renderer's transmission changes its
    radiance scaling, or the detection of an open mesh breaks."""
    from envmap_core import mesh as meshes
    sphere = meshes.sphere(48)
    keep = sphere.triangles[sphere.positions[sphere.triangles].mean(1)[:, 2] < 0.0]
    path = tmp_path / "shell.obj"
    lines = [f"v {p[0]:.9g} {p[1]:.9g} {p[2]:.9g}" for p in sphere.positions]
    lines += [f"vn {n[0]:.9g} {n[1]:.9g} {n[2]:.9g}" for n in sphere.normals]
    lines += ["f " + " ".join(f"{i + 1}//{i + 1}" for i in t) for t in keep]
    path.write_text("\n".join(lines) + "\n")
    closed = _scene(scenes_dir, "glass_sphere", 48)
    shell = dataclasses.replace(closed, objects=(dataclasses.replace(closed.objects[0], shape="mesh", path=str(path),
                                                                     tessellation=None),))
    assert cycles.open_glass(shell) == ["sphere"] and cycles.open_glass(closed) == []
    mask = _mask(shell)
    mitsuba = np.mean(_mitsuba(shell), 0)
    blender = np.mean(_cycles(shell, 128), 0)
    ratio = mitsuba[mask].sum(-1) / np.maximum(blender[mask].sum(-1), 1e-6)
    assert abs(np.quantile(ratio, 0.9) - 2.25) < 0.1 and abs(np.median(ratio) - 1.0) < 0.1, np.quantile(ratio, [0.5, 0.9])
