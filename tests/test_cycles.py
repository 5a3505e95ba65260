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


_NORMALS_PROBE = """
import json, sys
import bpy
import numpy as np
from compare.truth import cycles_job
job = json.load(open(sys.argv[1]))
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=job["gltf"])
imported = {}
for obj in bpy.data.objects:
    if obj.type == "MESH":
        values = np.empty(3 * len(obj.data.loops))
        obj.data.corner_normals.foreach_get("vector", values)
        imported[obj.name] = values.reshape(-1, 3)
cycles_job._exact_normals(job["gltf"])
out = {}
for name, custom in imported.items():
    mesh = bpy.data.objects[name].data
    exact = np.empty(3 * len(mesh.loops))
    mesh.attributes["EXACT_NORMAL"].data.foreach_get("vector", exact)
    corners = np.empty(len(mesh.loops), np.int64)
    mesh.loops.foreach_get("vertex_index", corners)
    positions = np.empty(3 * len(mesh.vertices))
    mesh.vertices.foreach_get("co", positions)
    out[name] = {"exact": exact.reshape(-1, 3).tolist(), "custom": custom.tolist(),
                 "positions": positions.reshape(-1, 3)[corners].tolist()}
print("PROBE" + json.dumps(out))
sys.stdout.flush()
import os
os._exit(0)
"""


def _angles_deg(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    cos = (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def test13_cycles_shades_with_the_exact_normals_of_the_export(scenes_dir, tmp_path):
    """Inside Blender, after its glTF importer: sphere_distant's sphere (centred at the origin) gets, per
    corner, the normal the job's ``EXACT_NORMAL`` attribute holds, which is the sphere's own normal (its
    position, normalised: an analytic value that shares no code with the export or the job) to float32
    precision, while the importer's custom normals are quantized (off by more than 0.005 deg somewhere).
    Fails when the attribute maps Blender's corners to the wrong export vertices, or glTF's axes are
    converted the wrong way (the positions then match no vertex and the job stops)."""
    scene = _scene(scenes_dir, "sphere_distant", 16)
    job = cycles.write_job(scene, tmp_path, spp=1, seed=0)
    done = subprocess.run([sys.executable, "-c", _NORMALS_PROBE, str(job)], capture_output=True, text=True,
                          timeout=300)
    line = next((x for x in done.stdout.splitlines() if x.startswith("PROBE")), None)
    assert line is not None, done.stderr[-2000:]
    sphere = json.loads(line[len("PROBE"):])["sphere"]
    centre = np.mean(sphere["positions"], 0)
    assert np.abs(centre).max() < 1e-3, centre
    analytic = np.asarray(sphere["positions"]) - centre
    exact, custom = _angles_deg(sphere["exact"], analytic), _angles_deg(sphere["custom"], analytic)
    assert exact.max() < 1e-4, exact.max()
    assert custom.max() > 5e-3, custom.max()


@pytest.mark.slow
def test14_the_mirror_ball_agrees_within_both_floors(scenes_dir):
    """sphere_distant's mirror ball at 128 px, masked, with the floors the report judges by (the pixel
    integral at 32 x 32 jittered, two seeds; Cycles at 256 spp, two seeds): the two truths agree
    (:func:`metrics.truths_agree`). Their error lies on the silhouette, where a smooth-shaded mesh's mirror
    direction can dip below its triangle: Mitsuba shades with the normal as given (the ray goes on, into
    the sphere's unlit inside), Cycles' default "bump map correction" bends the normal toward the face's
    until it reflects above; the job turns that off. Fails with the correction on (71.2 dB against floors
    that meet at 79.6: 5 dB below their margin; off: 76.0 against 76.4), or with normals that move the
    sphere's reflection (a wrong interpolation)."""
    scene = _scene(scenes_dir, "sphere_distant", 128)
    mask = _mask(scene)
    psnr, floor = _agreement(scene, _mitsuba(scene, ss=32), _cycles(scene, 256), mask)
    assert metrics.truths_agree(psnr, [floor]), (psnr, floor)


def test15_a_textured_object_agrees(scenes_dir):
    """room_furniture's textured pillar alone in its room, at 64 px, masked: Cycles (the texture given as
    linear float texels, 512 spp) agrees with the pixel integral (16 x 16) within both floors: 58.0 dB
    against floors that meet at 58.2. Fails when the 8-bit sRGB image reaches Cycles as it is: Cycles
    filters the bytes and decodes after (Mitsuba and a GPU decode first), about 1.5 % darker on the
    pillar's texels: 47.4 dB, 8 dB below the margin."""
    scene = _scene(scenes_dir, "room_furniture", 64)
    pillar = next(o for o in scene.objects if o.name == "pillar")
    scene = dataclasses.replace(scene, objects=(pillar,))
    mask = _mask(scene)
    psnr, floor = _agreement(scene, _mitsuba(scene, ss=16), _cycles(scene, 512), mask)
    assert metrics.truths_agree(psnr, [floor]), (psnr, floor)


def _fake_agreement(name, restriction, psnr):
    """An agreement case's result as scene_agreement reads it: both floors 60 dB (together 57), the given
    masked PSNR (so it agrees at 55 and disagrees at 40)."""
    from types import SimpleNamespace
    from compare.engine import plans
    case = SimpleNamespace(id=f"{name}/{restriction}", tag=(plans.AGREEMENT, name, restriction))
    return SimpleNamespace(case=case, ok=True, error=None, mask=np.ones((2, 2), bool),
                           reference={"noise_floor_psnr": 60.0, "spp": 8, "seeds": [0, 1]},
                           truth={"noise_floor_psnr": 60.0}, scores={"psnr_masked": psnr, "psnr": psnr})


def test16_a_rough_mirror_is_declared_only_where_the_restrictions_find_it(scenes_dir):
    """sun_glossy's restrictions (background, the sphere alone, the floor alone, ...) with made-up scores:
    the floor (a rough mirror) alone disagreeing declares the GGX shadowing difference; the sphere (also
    rough) alone disagreeing declares the sphere; the background disagreeing declares nothing, though the
    scene's mirrors are rough; every restriction agreeing declares nothing; a flagged one-object rough scene
    whose background agrees declares its object, and one whose background disagrees does not. Fails when a rough scene's every flag is excused (a real
    translation bug in a rough scene would then pass --strict), or none is."""
    from compare.engine import plans
    from compare.report import agreement
    scene = load_scene(scenes_dir / "sun_glossy.toml")
    rough, names = cycles.rough_mirrors(scene), [o.name for o in scene.objects]
    assert rough == ["sphere", "floor"]
    restrictions = plans.restrictions(scene)

    def line(disagreeing, objects=names, rs=restrictions):
        results = [_fake_agreement(scene.name, None, 40.0)]
        results += [_fake_agreement(scene.name, r.name, 40.0 if r.name == disagreeing else 55.0) for r in rs]
        return agreement.scene_agreement(results, rs, rough_mirrors=rough, objects=objects)

    floor = line("object floor")
    assert floor["flagged"] and floor["declared"] == ["floor"] and floor["cause"].startswith(
        "declared: the rough mirror 'floor'"), floor["cause"]
    assert line("object sphere")["declared"] == ["sphere"]
    background = line("background")
    assert background["flagged"] and background["declared"] == [] and background["cause"].startswith(
        "the environment or the camera")
    assert line(None)["declared"] == [] and line(None)["cause"] == agreement.UNEXPLAINED
    alone = dataclasses.replace(scene, objects=scene.objects[1:])
    single = plans.restrictions(alone)
    assert [r.name for r in single] == ["background"]          # max_depth 2: no depth ladder below it
    assert line(None, objects=["floor"], rs=single)["declared"] == ["floor"]
    assert line("background", objects=["floor"], rs=single)["declared"] == []


def _ggx_albedo_ratio(alpha, cos_o, rng, n=2_000_000):
    """Independent numpy integration (no code shared with either renderer): the directional albedo of a
    white GGX mirror (F = 1) at view cosine ``cos_o``, under Smith's height-correlated shadowing over the
    separable one. Half vectors drawn from D(h) cos(h); the estimator of the albedo is
    G (wo . h) / (cos_o cos_h)."""
    xi1, xi2 = rng.random(n), rng.random(n)
    tan2 = alpha ** 2 * xi1 / (1.0 - xi1)
    cos_h = 1.0 / np.sqrt(1.0 + tan2)
    sin_h, phi = np.sqrt(1.0 - cos_h ** 2), 2.0 * np.pi * xi2
    h = np.stack([sin_h * np.cos(phi), sin_h * np.sin(phi), cos_h], -1)
    wo = np.array([math.sqrt(1.0 - cos_o ** 2), 0.0, cos_o])
    wo_h = h @ wo
    cos_i = (2.0 * wo_h[:, None] * h - wo)[:, 2]
    base = np.where((cos_i > 0) & (wo_h > 0), wo_h / (cos_o * cos_h), 0.0)

    def lam(cos):
        cos = np.clip(cos, 1e-9, 1.0)
        return (np.sqrt(1.0 + alpha ** 2 * (1.0 - cos ** 2) / cos ** 2) - 1.0) / 2.0
    li, lo = lam(cos_i), lam(cos_o)
    return (base / (1.0 + li + lo)).mean() / (base / ((1.0 + li) * (1.0 + lo))).mean()


@pytest.mark.slow
def test17_the_rough_mirror_difference_is_smiths_two_forms(scenes_dir, tmp_path, rng):
    """The declared difference of :func:`cycles.rough_mirrors`, measured: sun_glossy's floor (roughness
    0.25, alpha 0.0625) alone under a white environment (0.5), 96 px. Per image row, Cycles' mean over
    Mitsuba's (its path tracer) matches the ratio of the two shadowing forms' albedos at that row's view
    cosine (a numpy integration, :func:`_ggx_albedo_ratio`) within 0.0015, and is above 1.004 on the
    most grazing row. Fails when either renderer changes its shadowing (the declaration would then be
    wrong), or the white mirror is not Fresnel-free on either side."""
    from envmap_core.camera import camera_frame, unproject
    from envmap_core.image_io import write_image
    scene = _scene(scenes_dir, "sun_glossy", 96)
    white = tmp_path / "white.exr"
    write_image(white, np.full((64, 128, 3), 0.5, np.float32))
    environment = dataclasses.replace(scene.environment, procedural=None, sky=None, equirect=str(white))
    scene = dataclasses.replace(scene, environment=environment,
                                objects=tuple(o for o in scene.objects if o.name == "floor"))
    mask = _mask(scene)
    mitsuba = np.mean([groundtruth.render(scene, integrator="path", spp=1024, seed=s, sampler="ldsampler")
                       for s in (0, 1)], 0)
    blender = np.mean(_cycles(scene, 1024), 0)
    frame = camera_frame(scene.camera)
    luminance = np.array([0.2126, 0.7152, 0.0722])
    rows = [row for row in range(mask.shape[0]) if mask[row].all()][::3]
    assert len(rows) >= 4, rows
    measured, predicted = [], []
    for row in rows:
        direction = unproject(frame, np.array([[frame.width / 2, row + 0.5]]), np.ones(())) @ frame.rotation
        cos_o = float(-direction[0, 1] / np.linalg.norm(direction[0]))       # the floor's normal is +y
        measured.append(float((blender[row] @ luminance).sum() / (mitsuba[row] @ luminance).sum()))
        predicted.append(_ggx_albedo_ratio(0.25 ** 2, cos_o, rng))
    assert np.max(np.abs(np.subtract(measured, predicted))) < 0.0015, (rows, measured, predicted)
    assert measured[0] > 1.004, measured


def test18_a_restriction_that_shows_nothing_is_identical_not_missing():
    """sun_glossy's background alone is black in both truths (its camera sees only the ground below the
    sky's horizon): an infinite PSNR, which metrics.json holds as null. The comparison says ``identical``
    (so the page does not print it as a missing score) and agrees; a finite score is not identical.
    Fails when an infinite PSNR is read as missing or as a disagreement."""
    from compare.report import agreement
    black = agreement.comparison(_fake_agreement("sun_glossy", "background", math.inf))
    assert black["identical"] is True and black["agrees"] is True
    measured = agreement.comparison(_fake_agreement("sun_glossy", "background", 55.0))
    assert measured["identical"] is False and measured["agrees"] is True
    assert agreement.comparison(_fake_agreement("sun_glossy", "background", 40.0))["agrees"] is False
