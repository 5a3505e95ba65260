"""The path-traced reference of the rough scenes: Mitsuba's path tracer with its low-discrepancy sampler.

The reference is the mean of two seeds' renders with ``ldsampler`` (a scrambled (0, 2)-sequence per
pixel), its floor from their spread (:func:`compare.scoring.metrics.noise_floor_psnr`). That floor is
only honest if the two seeds' renders are independent, unbiased estimates of the same pixel integral.
The tests check it against the independent sampler, which shares none of the sequence's code: the
measured distance between the two means must be the one both floors predict.
"""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from compare.engine import run, selection
from compare.engine.cases import PathReference
from compare.errors import InputError
from compare.scoring import metrics
from compare.truth import cache, groundtruth
from envmap_core.scene import load_scene

SCENES = Path(__file__).resolve().parent.parent / "scenes"


def _scene(name: str, width: int):
    return selection.resized(load_scene(SCENES / f"{name}.toml"), width)


def _floor_db(images, mask, display):
    return metrics.noise_floor_psnr(images, mask=mask, display=display)


def test01_ldsampler_floor_predicts_its_distance_to_the_independent_sampler(tmp_path):
    """Independent check: the ldsampler reference (2 seeds x 256 spp) and the independent sampler's
    (2 seeds x 1024 spp, other seeds) differ by what their two floors predict, 1/MSE adding up,
    within 1.5 dB. A floor that overstates the sequence's accuracy (seeds that do not rescramble, so
    the two renders agree more than either agrees with the integral; or a biased sequence) makes the
    measured distance fall well below the prediction."""
    scene = _scene("rough_floor", 48)
    ld = [groundtruth.render(scene, integrator="path", sampler="ldsampler", spp=256, seed=s) for s in (7, 8)]
    ind = [groundtruth.render(scene, integrator="path", spp=1024, seed=s) for s in (20, 21)]
    display = scene.display
    floor_ld, floor_ind = _floor_db(ld, None, display), _floor_db(ind, None, display)
    predicted = -10 * math.log10(10 ** (-floor_ld / 10) + 10 ** (-floor_ind / 10))
    measured = metrics.psnr(np.mean(ld, axis=0), np.mean(ind, axis=0), display=display)
    assert abs(measured - predicted) < 1.5, (measured, predicted, floor_ld, floor_ind)
    assert not np.array_equal(ld[0], ld[1])                   # the seed rescrambles the sequence


def test02_ldsampler_beats_the_independent_sampler_at_equal_samples():
    """Why the reference uses it: on the rough floor at 48 px and 256 spp the sequence's floor is 4.6 dB
    above the independent sampler's (measured: 45.6 against 41.0 dB; at 192 px 1,024 sequence samples
    reach 54.6 dB where 4,096 independent ones reach 51.9). Fails if the sampler setting does not reach
    Mitsuba (both renders independent: the same floor)."""
    scene = _scene("rough_floor", 48)
    ld = [groundtruth.render(scene, integrator="path", sampler="ldsampler", spp=256, seed=s) for s in (1, 2)]
    ind = [groundtruth.render(scene, integrator="path", spp=256, seed=s) for s in (1, 2)]
    assert _floor_db(ld, None, scene.display) > _floor_db(ind, None, scene.display) + 3.0


def test03_report_references_use_the_sequence_and_say_so(tmp_path):
    """The rough scenes' reference in both report settings is the ldsampler one, its info names the
    sampler, and the cache keeps it apart from an independent render of the same count and seeds."""
    scene = _scene("rough_spheres", 24)
    for settings in (selection.FULL, selection.QUICK):
        ref = selection.reference(scene, settings, ss=1)
        assert isinstance(ref, PathReference) and ref.sampler == "ldsampler"
        groundtruth.check_spp(ref.spp, ref.sampler)
    ref = PathReference(scene, 16, (1, 2))
    _, _, info = run.render_reference(ref, cache_dir=tmp_path)
    assert info["sampler"] == "ldsampler" and info["spp"] == 16
    other = PathReference(scene, 16, (1, 2), sampler="independent")
    assert other.key != ref.key
    _, _, other_info = run.render_reference(other, cache_dir=tmp_path)
    assert not other_info["cached"] and other_info["key"] != info["key"]


@pytest.mark.parametrize("spp", [8, 32, 512, 3, 1])
def test04_ldsampler_takes_powers_of_four_only(spp):
    """Mitsuba rounds any other count up, with a warning, and renders more samples than asked: refused
    with one line naming the count, by the renderer and by the reference's type."""
    scene = _scene("rough_spheres", 24)
    with pytest.raises(InputError, match=f"spp {spp} .*power of four"):
        groundtruth.resolve_settings(scene, integrator="path", spp=spp, sampler="ldsampler")
    with pytest.raises(ValueError, match="power of four"):
        PathReference(scene, spp, (1, 2))
    groundtruth.resolve_settings(scene, integrator="path", spp=spp)           # independent: any count


def test05_sampler_settings_refused_where_they_mean_nothing():
    scene = _scene("flat_mirror", 24)
    with pytest.raises(InputError, match="sampler 'ldsampler' is for the path integrator"):
        groundtruth.resolve_settings(scene, sampler="ldsampler")
    with pytest.raises(InputError, match="unknown sampler 'sobol'"):
        groundtruth.resolve_settings(scene, integrator="path", sampler="sobol")
    assert groundtruth.resolve_settings(scene)["sampler"] is None             # no stray key difference
