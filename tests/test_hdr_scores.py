"""Scores that see highlights, on the shipped sun scene: what HDR-FLIP measures and the clipped scores cannot.

The scene's reference is Mitsuba's path tracer at the report's quick settings (rendered once per
cache); the images are the cube-map renderer's, through the case engine as the report runs them.
"""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from compare import engine
from compare.baseline import calibration
from compare.baseline.thresholds import FAIL, OK
from compare.engine import plans
from compare.engine.selection import QUICK, load_scenes
from envmap_core import methods as registry

SCENE = Path(__file__).resolve().parent.parent / "scenes" / "sun_glossy.toml"
CLIPPED = ("psnr_masked", "ssim_masked", "flip_masked")


class _DimmedHighlights:
    """The cube-map renderer whose images have every value above 1 (in this scene: the sun's reflection;
    its sky stays below 0.6) scaled by ``factor``, kept at 1 or more; picklable, as engine.Renderers asks."""

    def __init__(self, factor):
        self.factor = factor

    def __call__(self, scene):
        return _Dimmed(engine.default_renderers().cubemap(scene), self.factor)


class _Dimmed:
    def __init__(self, renderer, factor):
        self.renderer, self.factor = renderer, factor

    def render(self, method, **options):
        result = self.renderer.render(method, **options)
        image = np.asarray(result.image, np.float32)
        image = np.where(image > 1.0, np.maximum(1.0, image * self.factor), image).astype(np.float32)
        return dataclasses.replace(result, image=image) if dataclasses.is_dataclass(result) else \
            type("Result", (), {"image": image, "mask": result.mask})()


def _scores(method, factor=None):
    scene, = load_scenes([SCENE], QUICK.width)
    settings = dataclasses.replace(QUICK, methods=(registry.spec(method),), frames=0)
    cases = plans.method_cases([scene], settings)
    renderers = None if factor is None else dataclasses.replace(engine.default_renderers(),
                                                                cubemap=_DimmedHighlights(factor))
    result, = engine.run_cases(cases, renderers=renderers)
    assert result.ok, result.error
    return result


@pytest.fixture(scope="module")
def glossy():
    return _scores("glossy")


def test01_halved_highlights_leave_clipped_psnr_and_move_hdr_flip(glossy):
    """Independent: two images equal wherever they are below 1 clip to the same picture, so the clipped
    scores must not move; FLIP's HDR mode over the reference's range sees the highlights at its low
    exposures. Measured at --quick: masked PSNR 13.28 dB both, masked HDR-FLIP 0.5490 -> 0.5254.
    Bug caught: HDR-FLIP computed on the clipped images, or its range taken from the test image."""
    halved = _scores("glossy", factor=0.5)
    assert glossy.reference["hdr_flip_exposures"] == halved.reference["hdr_flip_exposures"]
    assert glossy.reference["hdr_flip_exposures"]["start"] < -3.0      # the sun: far above white
    for name in CLIPPED:
        assert halved.scores[name] == glossy.scores[name], name
    assert abs(halved.scores["hdr_flip_masked"] - glossy.scores["hdr_flip_masked"]) >= 0.02


def test02_a_ten_percent_dimmer_sun_trips_the_ev_error_and_nothing_clipped(glossy):
    """Independent: the check's levels as the calibration sets them from the undimmed scores (one sample:
    the floors' margins), applied to the dimmed render. The clipped scores stay exactly where they were
    (the check passes them); HDR-FLIP, near its maximum on glossy's misplaced highlight, moves by 0.0009
    at --quick, inside its margin; the EV error (the sun's reflection carries most of the light) moves
    from 0.232 to 0.374 EV, past its fail level. Bug caught: the EV error computed on clipped values
    (it would not move), or its margins so wide a 10 % dimmer sun passes."""
    dimmed = _scores("glossy", factor=0.9)
    for name in CLIPPED:
        assert dimmed.scores[name] == glossy.scores[name], name
        assert calibration.limit_from_samples(name, [glossy.scores[name]]).status(dimmed.scores[name]) == OK
    moved = abs(dimmed.scores["hdr_flip_masked"] - glossy.scores["hdr_flip_masked"])
    assert 1e-4 < moved < 0.005
    limit = calibration.limit_from_samples("ev_error_masked", [glossy.scores["ev_error_masked"]])
    assert limit.status(dimmed.scores["ev_error_masked"]) == FAIL
    # the light glossy's image holds, against the truth's: about 85 % undimmed, 77 % dimmed
    assert 2 ** -glossy.scores["ev_error_masked"] == pytest.approx(0.85, abs=0.03)
    assert dimmed.scores["ev_error_masked"] - glossy.scores["ev_error_masked"] == pytest.approx(
        -math.log2(0.9), abs=0.03)
    assert math.isfinite(glossy.scores["hdr_flip"]) and math.isfinite(dimmed.scores["hdr_flip"])
