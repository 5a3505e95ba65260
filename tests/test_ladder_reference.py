"""The report's two references and their floors (own error estimates).

The methods are scored against the deterministic integrator on their own fixed grid, its floor its
distance to itself at twice the grid; the path-tracing ladder against the pixel integral, the mean of
the deterministic integrator's stratified (jittered) renders, its floor from their spread. The
stratified estimate and its floor are validated against Mitsuba's own path tracer, which shares none
of their sampling code.
"""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from compare import engine
from compare.engine import plans, selection
from compare.errors import InputError
from compare.scoring import metrics
from compare.truth import groundtruth
from envmap_core import methods as registry
from envmap_core.render import Renderer
from envmap_core.scene import load_scene

SCENES = Path(__file__).resolve().parent.parent / "scenes"


def _scene(name: str, width: int):
    return selection.resized(load_scene(SCENES / f"{name}.toml"), width)


def _mask(scene, ss):
    return Renderer(scene).render("per_pixel_eye", ss=ss).mask


def test01_report_cases_name_both_references():
    scene = _scene("flat_mirror", 32)
    settings = dataclasses.replace(selection.QUICK, width=32, methods=None)
    cases = plans.report_cases([scene], settings)
    ladder = {c.reference for c in cases if isinstance(c, engine.PathCase)}
    grid = {c.reference for c in cases if isinstance(c, engine.MethodCase)
            and isinstance(c.reference, engine.GridReference) and c.reference.paths == "all"}
    assert ladder == {engine.PixelIntegral(scene, 16, (0, 1))}
    assert grid == {engine.GridReference(scene, 2, floor=True)}
    assert selection.FULL.pixel_ss == 16 and selection.FULL.pixel_seeds == (0, 1)
    # without a pixel grid the ladder shares the methods' reference, floor and all
    cases = plans.report_cases([scene], dataclasses.replace(settings, pixel_ss=None))
    assert {c.reference for c in cases if getattr(c.reference, "paths", None) == "all"} == \
        {engine.GridReference(scene, 2, floor=True)}
    # the second truth: the ladder's reference against Cycles (its own reference kind)
    agreement = [c for c in cases if isinstance(c, engine.AgreementCase)]
    assert len(agreement) == 1 and agreement[0].truth == engine.GridReference(scene, 2, floor=True)
    # a rough scene's path-traced reference is a pixel integral already, with its seeds' floor
    rough = _scene("rough_floor", 32)
    references = {c.reference for c in plans.report_cases([rough], settings) if not isinstance(c, engine.AgreementCase)}
    assert references == {engine.PathReference(rough, settings.reference_spp, settings.reference_seeds, mask_ss=2)}


def test02_jitter_is_reproducible_and_stays_in_its_cells():
    scene = _scene("flat_mirror", 16)
    fixed = groundtruth.render(scene, ss=2)
    first, again, other = (groundtruth.render(scene, ss=2, jitter=j) for j in (0, 0, 1))
    assert np.array_equal(first, again)                           # seeded: the same bits
    assert not np.array_equal(first, other) and not np.array_equal(first, fixed)
    # one sample per pixel (ss 1) jittered anywhere in the pixel stays closer to the pixel's own
    # ss 8 mean than to its neighbour's: the jitter never leaves its cell
    one = groundtruth.render(scene, ss=1, jitter=3)
    fine = groundtruth.render(scene, ss=8)
    assert np.abs(one - fine).mean() < np.abs(one[:, 1:] - fine[:, :-1]).mean()
    settings = groundtruth.resolve_settings(scene, ss=2, jitter=5)
    assert settings["jitter"] == 5 and groundtruth.resolve_settings(scene, ss=2)["jitter"] is None


@pytest.mark.parametrize("kwargs, message", [
    (dict(ss=2, jitter=-1), "jitter must be None or a non-negative integer seed, got -1"),
    (dict(ss=2, jitter=True), "jitter must be None or a non-negative integer seed, got True"),
    (dict(integrator="path", spp=4, jitter=1), "jitter is for the deterministic integrator"),
])
def test03_bad_jitter_is_one_line(kwargs, message):
    with pytest.raises(InputError, match=message):
        groundtruth.resolve_settings(_scene("flat_mirror", 16), **kwargs)


def test04_engine_states_each_floor_as_measured_independently(tmp_path):
    scene = _scene("flat_mirror", 24)
    grid, pixel = engine.GridReference(scene, 2, floor=True), engine.PixelIntegral(scene, 4, (0, 1))
    cases = [engine.MethodCase("grid", scene, grid, registry.spec("per_pixel_eye"), ss=2),
             engine.PathCase("pixel", scene, pixel, 4, 0, timed=False)]
    by_id = {r.case.id: r for r in engine.run_cases(cases, cache_dir=tmp_path)}
    info = by_id["grid"].reference
    coarse, finer = groundtruth.render(scene, ss=2), groundtruth.render(scene, ss=4)
    assert info["noise_floor_psnr"] == pytest.approx(metrics.psnr(finer, coarse, mask=_mask(scene, 2)), abs=1e-9)
    assert info["floor"] == "its distance to the same integrator at 4x4"
    info = by_id["pixel"].reference
    renders = [groundtruth.render(scene, ss=4, jitter=j) for j in (0, 1)]
    assert info["noise_floor_psnr"] == pytest.approx(metrics.noise_floor_psnr(renders, mask=_mask(scene, 4)), abs=1e-9)
    assert info["jitter"] == [0, 1] and info["floor"] == "from the spread of 2 jitter seeds"
    assert np.allclose(by_id["pixel"].reference_image, np.mean(renders, 0), atol=1e-6)
    # without floor=True a grid reference states none (the check and the sweeps do not ask for it)
    plain = engine.run_cases([dataclasses.replace(cases[0], reference=engine.GridReference(scene, 2))], cache_dir=tmp_path)
    assert "noise_floor_psnr" not in plain[0].reference


@pytest.mark.slow
def test05_stratified_reference_converges_to_the_path_tracer_and_its_floor_is_its_error():
    # independent: Mitsuba's path integrator at 8192 spp x 2 seeds (its own floor from its seeds).
    # The fixed 8x8 grid aliases alike in every pixel (a bias no sample count removes); the stratified
    # renders' mean is unbiased, and its distance to the path tracer is what the two floors predict
    # (flat_mirror, 32 px: fixed 46.0 dB, stratified 49.5 dB, predicted 49.9 dB)
    scene = _scene("flat_mirror", 32)
    mask = _mask(scene, 4)
    paths = [groundtruth.render(scene, integrator="path", spp=8192, seed=s) for s in (5, 6)]
    path = np.mean(paths, 0)
    fixed = groundtruth.render(scene, ss=8)
    jittered = [groundtruth.render(scene, ss=8, jitter=j) for j in (0, 1)]
    stratified = metrics.psnr(path, np.mean(jittered, 0), mask=mask)
    assert stratified > metrics.psnr(path, fixed, mask=mask) + 2.0
    floors = [metrics.noise_floor_psnr(jittered, mask=mask), metrics.noise_floor_psnr(paths, mask=mask)]
    predicted = -10 * math.log10(sum(10 ** (-f / 10) for f in floors))
    assert stratified == pytest.approx(predicted, abs=1.5), (stratified, floors)


SUN_THROUGH_GLASS = {"sun_glass"}     # see test06


@pytest.mark.slow
def test06_every_shipped_ladder_keeps_rising_against_the_pixel_integral(tmp_path):
    # the quick report's ladder seeds and pixel-integral reference, at 48 px: from 16 to 256 spp the
    # path tracer's error falls 16-fold (12 dB); against the pixel integral every deterministic scene's
    # ladder shows at least 8 dB of it (against the methods' fixed 2x2 grid flat_mirror showed 4.0 dB and
    # sphere_distant lost 0.9 dB). Rough scenes (path-traced references, minutes) are left to the report.
    # sun_glass is named apart: the sun seen through a glass ball is a specular chain to a near-delta
    # emitter that next-event estimation cannot sample, so the path tracer finds it by chance (fireflies)
    # and its ladder gained 1.2 dB from 16 to 256 spp here; its report states that ladder as it is.
    settings = dataclasses.replace(selection.QUICK, width=48)
    shipped = [s for s in selection.load_scenes(selection.scene_files(scenes_dir=SCENES), 48)
               if not selection.has_rough_surfaces(s)]
    scenes = [s for s in shipped if s.name not in SUN_THROUGH_GLASS]
    assert {s.name for s in shipped} - {s.name for s in scenes} == SUN_THROUGH_GLASS    # no scene drops silently
    assert len(scenes) >= 10
    cases = [engine.PathCase(f"{s.name}/{spp}", s, selection.pixel_reference(s, settings), spp, settings.seed + k + 1,
                             timed=False) for s in scenes for k, spp in enumerate((16, 256))]
    scores = {r.case.id: r.scores["psnr_masked"] for r in engine.run_cases(cases, cache_dir=tmp_path)}
    gains = {s.name: scores[f"{s.name}/256"] - scores[f"{s.name}/16"] for s in scenes}
    assert min(gains.values()) >= 8.0, gains
