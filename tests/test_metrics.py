"""Metrics: golden values with their origin, the scored-image convention, masks, bad input."""

import math

import numpy as np
import pytest
from skimage.metrics import structural_similarity

from compare.scoring import metrics
from envmap_core.image_io import linear_to_srgb, srgb_to_linear


@pytest.fixture
def rng():
    return np.random.default_rng(20240505)


def _image(rng, shape=(48, 64)):
    return rng.random((*shape, 3), dtype=np.float32) * 0.9


def _display_offset(image_linear, offset):
    """A linear image whose sRGB encoding is that of ``image_linear`` plus ``offset``."""
    return srgb_to_linear(np.clip(linear_to_srgb(image_linear) + offset, 0.0, 1.0))


def test01_identical_images(rng):
    # by definition: MSE 0 -> inf dB, SSIM 1, FLIP 0, relMSE 0
    image = _image(rng)
    mask = np.zeros(image.shape[:2], bool)
    mask[10:40, 10:50] = True
    scores = metrics.score(image, image, mask=mask)
    for suffix in ("", "_masked"):
        assert scores["psnr" + suffix] == math.inf
        assert scores["ssim" + suffix] == pytest.approx(1.0, abs=1e-12)
        assert scores["flip" + suffix] == 0.0
        assert scores["relmse" + suffix] == 0.0


def test02_psnr_of_a_constant_offset(rng):
    # by hand: a constant offset of 0.1 in the scored (sRGB) image gives MSE 0.01 -> 20 dB
    true = np.full((32, 32, 3), 0.2, np.float32)
    test = _display_offset(true, 0.1)
    assert metrics.psnr(true, test) == pytest.approx(20.0, abs=1e-3)
    # and 0.01 -> 40 dB, masked over any subset
    test = _display_offset(true, 0.01)
    mask = np.zeros((32, 32), bool)
    mask[3:7, 20:30] = True
    assert metrics.psnr(true, test, mask=mask) == pytest.approx(40.0, abs=1e-2)


def test03_psnr_scores_clipped_srgb(rng):
    # the convention: values above 1 clip to white, so 2 vs 5 is a perfect match ...
    true = np.full((16, 16, 3), 2.0, np.float32)
    assert metrics.psnr(true, true * 2.5) == math.inf
    # ... which relMSE on linear values catches: (5 - 2)^2 / (4 + 0.01) by hand
    assert metrics.relmse(true, true * 2.5) == pytest.approx(9.0 / 4.01, rel=1e-6)
    assert metrics.is_hdr(true) and not metrics.is_hdr(true / 4)


def test04_masked_psnr_only_sees_the_mask(rng):
    true = _image(rng)
    test = true.copy()
    mask = np.zeros(true.shape[:2], bool)
    mask[:, :32] = True
    test[:, 32:] = 0.0                     # damage outside the mask only
    assert metrics.psnr(true, test, mask=mask) == math.inf
    assert metrics.psnr(true, test) < 20


# SSIM with Wang et al.'s constants for data_range 1: C1 = (0.01)^2, C2 = (0.03)^2
C1, C2 = 0.01 ** 2, 0.03 ** 2


def _display(values):
    """A linear image whose scored (sRGB-encoded) values are ``values``."""
    return srgb_to_linear(np.asarray(values, np.float32))


def test05_ssim_closed_forms(rng):
    # constant images a and b (scored values): every window has sigma 0, so SSIM is the luminance
    # term alone, l = (2ab + C1) / (a^2 + b^2 + C1), by hand from Wang et al. (2004), eq. 13
    for a, b in ((0.4, 0.5), (0.2, 0.9), (0.7, 0.7)):
        true, test = _display(np.full((16, 20, 3), a)), _display(np.full((16, 20, 3), b))
        expected = (2 * a * b + C1) / (a * a + b * b + C1)
        assert metrics.ssim(true, test) == pytest.approx(expected, abs=2e-6)
    # one pixel raised by d on a constant a: at that pixel the window (11 x 11 gaussian, sigma 1.5,
    # weights normalised) has centre weight w0, means a and a + w0 d, variances 0 and w0 (1 - w0) d^2
    # (population covariance), covariance 0
    taps = np.exp(-np.arange(-5, 6) ** 2 / (2 * 1.5 ** 2))
    w0 = 1.0 / taps.sum() ** 2
    a, d = 0.4, 0.3
    values = np.full((21, 21, 3), a)
    values[10, 10] = a + d
    mu = a + w0 * d
    expected = (2 * a * mu + C1) / (a * a + mu * mu + C1) * C2 / (w0 * (1 - w0) * d * d + C2)
    ssim_map = metrics.ssim_map(_display(np.full((21, 21, 3), a)), _display(values))
    assert ssim_map[10, 10] == pytest.approx([expected] * 3, abs=2e-5)
    assert expected < 0.8                           # far from 1: the window and sigma matter
    # a textured image against itself plus a constant offset c: contrast and structure terms are 1,
    # so each window scores 1 - c^2 / (mu^2 + (mu + c)^2 + C1), between its values at the extreme means
    texture = rng.uniform(0.2, 0.6, (32, 32, 3))
    c = 0.1
    score = metrics.ssim(_display(texture), _display(texture + c))

    def luminance(mu):
        return 1 - c * c / (mu * mu + (mu + c) ** 2 + C1)
    assert luminance(0.2) - 1e-5 <= score <= luminance(0.6) + 1e-5
    assert score < 0.99


def test06_masked_ssim_drops_a_5px_border(rng):
    # the masked mean is the mean of skimage's map over the mask eroded by 5 px
    true, test = _image(rng), _image(rng)
    test = 0.5 * true + 0.5 * test
    mask = np.zeros(true.shape[:2], bool)
    mask[8:40, 12:52] = True
    _, full = structural_similarity(linear_to_srgb(true).astype(np.float64),
                                    linear_to_srgb(test).astype(np.float64), full=True,
                                    gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
                                    channel_axis=-1, data_range=1.0)
    expected = full[13:35, 17:47].mean()
    assert metrics.ssim(true, test, mask=mask) == pytest.approx(expected, abs=1e-9)
    # a mask thinner than 11 px erodes to nothing
    thin = np.zeros_like(mask)
    thin[20:30, :] = True
    assert math.isnan(metrics.ssim(true, test, mask=thin))


_XYZ = np.array([[10135552 / 24577794, 8788810 / 24577794, 4435075 / 24577794],   # linear sRGB -> XYZ (D65)
                 [2613072 / 12288897, 8788810 / 12288897, 887015 / 12288897],
                 [1425312 / 73733382, 8788810 / 73733382, 70074185 / 73733382]])


def _hunt_lab(rgb):
    """CIELAB relative to D65 white, a* and b* Hunt-adjusted (times 0.01 L*): FLIP's colour space."""
    xyz = _XYZ @ np.asarray(rgb, float) / (_XYZ @ np.ones(3))
    delta = 6 / 29
    f = np.where(xyz > delta ** 3, np.cbrt(xyz), xyz / (3 * delta ** 2) + 4 / 29)
    lightness = 116 * f[1] - 16
    return np.array([lightness, 0.01 * lightness * 500 * (f[0] - f[1]), 0.01 * lightness * 200 * (f[1] - f[2])])


def _flip_of_constants(rgb_true, rgb_test, qc=0.7, pc=0.4, pt=0.95):
    """LDR-FLIP of two constant images, from Andersson et al. (2020), sec. 4: the CSF filters keep a
    constant, the feature pipeline finds no edges or points, so FLIP is the colour error: HyAB
    distance ^ qc, remapped by (pc, pt) against the green-blue distance cmax."""
    def hyab(p, q):
        return abs(p[0] - q[0]) + math.hypot(p[1] - q[1], p[2] - q[2])
    error = hyab(_hunt_lab(rgb_true), _hunt_lab(rgb_test)) ** qc
    cmax = hyab(_hunt_lab([0.0, 1.0, 0.0]), _hunt_lab([0.0, 0.0, 1.0])) ** qc
    if error < pc * cmax:
        return pt / (pc * cmax) * error
    return pt + (error - pc * cmax) / (cmax - pc * cmax) * (1 - pt)


@pytest.mark.parametrize("rgb_true, rgb_test", [
    ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),       # green against blue: cmax itself, FLIP's maximum 1
    ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),       # black against white
    ((0.3, 0.3, 0.3), (0.31, 0.31, 0.31)),    # a small grey step, below pc cmax (the linear part)
    ((0.2, 0.2, 0.2), (0.25, 0.2, 0.2)),
    ((0.5, 0.1, 0.9), (0.1, 0.8, 0.3)),
])
def test07_flip_of_constant_images_by_hand(rgb_true, rgb_test):
    # linear RGB in, as the renderers make it; FLIP computes in float32 and normalises its CSF kernels
    # in float32 (a constant comes back within ~1e-6), hence the tolerance
    true = np.full((24, 24, 3), rgb_true, np.float32)
    test = np.full((24, 24, 3), rgb_test, np.float32)
    expected = _flip_of_constants(rgb_true, rgb_test)
    error = metrics.flip_map(true, test)
    assert error.shape == true.shape[:2] and error.dtype == np.float32
    assert np.ptp(error) < 1e-6                     # the same value everywhere, borders included
    assert metrics.flip(true, test) == pytest.approx(expected, rel=2e-3)
    mask = np.zeros(true.shape[:2], bool)
    mask[5:20, 3:9] = True
    assert metrics.flip(true, test, mask=mask) == pytest.approx(expected, rel=2e-3)


def test08_metrics_order_errors(rng):
    # more noise: lower PSNR and SSIM, higher FLIP and relMSE
    true = _image(rng)
    small = np.clip(true + rng.normal(0, 0.02, true.shape), 0, 1).astype(np.float32)
    large = np.clip(true + rng.normal(0, 0.2, true.shape), 0, 1).astype(np.float32)
    a, b = metrics.score(true, small, mask=None), metrics.score(true, large, mask=None)
    assert a["psnr"] > b["psnr"] and a["ssim"] > b["ssim"]
    assert a["flip"] < b["flip"] and a["relmse"] < b["relmse"]
    assert all(math.isnan(a[f"{name}_masked"]) for name in metrics.METRIC_NAMES)


def test09_score_agrees_with_the_single_metrics(rng):
    # HDR images (up to 2.7), so that HDR-FLIP is computed, over the reference's own range
    true, test = _image(rng) * 3.0, _image(rng) * 3.0
    mask = np.zeros(true.shape[:2], bool)
    mask[4:44, 6:60] = True
    scores = metrics.score(true, test, mask=mask, hdr_exposures=metrics.hdr_flip_exposures(true))
    for name in metrics.METRIC_NAMES:
        single = getattr(metrics, name)
        assert scores[name] == pytest.approx(single(true, test), rel=1e-9, abs=1e-12)
        assert scores[f"{name}_masked"] == pytest.approx(single(true, test, mask=mask), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("metric", ["psnr", "ssim", "flip", "relmse", "score"])
def test10_bad_input_raises_value_error(rng, metric):
    function = getattr(metrics, metric)
    kwargs = {"mask": None} if metric == "score" else {}
    true = _image(rng)
    with pytest.raises(ValueError, match="shape mismatch"):
        function(true, true[:, :-1], **kwargs)
    for value, word in ((np.nan, "NaN"), (np.inf, "Inf")):
        test = true.copy()
        test[3, 4, 1] = value
        with pytest.raises(ValueError, match=f"image_test: .*{word}"):
            function(true, test, **kwargs)
        with pytest.raises(ValueError, match="image_true: "):
            function(test, true, **kwargs)
    with pytest.raises(ValueError, match=r"shape \[H, W, 3\]"):
        function(true[..., 0], true[..., 0], **kwargs)
    with pytest.raises(ValueError, match="mask: expected shape"):
        function(true, true, mask=np.ones((3, 3), bool))


def test11_tiny_images():
    # SSIM needs its 11 x 11 window; the other metrics and FLIP accept small images
    true = np.full((8, 8, 3), 0.5, np.float32)
    with pytest.raises(ValueError, match="at least 11 x 11"):
        metrics.ssim(true, true)
    assert metrics.flip(true, true * 0.5) > 0
    assert metrics.psnr(true, true) == math.inf


def test12_directions_follow_the_metrics_definitions(rng):
    """Independent: each metric's own value on a perfect and a worse image (identical images score
    PSNR inf, SSIM 1, FLIP 0, relMSE 0). Bug caught: a direction table that disagrees with the
    metric (a claim or a threshold read the wrong way round), or a masked name it does not know."""
    true = rng.random((16, 16, 3), dtype=np.float32) * 1.5          # above 1: HDR-FLIP is computed
    worse = np.clip(true + 0.1 * rng.standard_normal(true.shape).astype(np.float32), 0.0, 1.5)
    for name in metrics.METRIC_NAMES:
        perfect, degraded = getattr(metrics, name)(true, true), getattr(metrics, name)(true, worse)
        for key in (name, f"{name}_masked"):
            assert metrics.better(key, perfect, degraded), key
            assert not metrics.better(key, degraded, perfect), key
            assert metrics.higher_is_better(key) == (perfect > degraded), key
    assert not metrics.better("psnr", math.nan, 30.0)
    with pytest.raises(ValueError, match="unknown metric 'mse'"):
        metrics.higher_is_better("mse")


# ---------------------------------------------------------------------------- HDR-FLIP

def _flip_exposure_range(image_true):
    """FLIP's computeExposures (NVlabs/flip FLIP.h) transcribed: ACES coefficients with FLIP's 0.6
    pre-exposure cancellation, t = 0.85, x_max the larger root of (a - t d) x^2 + (b - t e) x + (c - t f),
    start = log2(x_max / Y_max), stop = log2(x_max / Y_median) (the element at size // 2 after sorting),
    and max(2, ceil(stop - start)) exposures."""
    a, b, c, d, e, f = 0.6 * 0.6 * 2.51, 0.6 * 0.03, 0.0, 0.6 * 0.6 * 2.43, 0.6 * 0.59, 0.14
    t = 0.85
    qa, qb, qc = a - t * d, b - t * e, c - t * f
    x_max = max((-qb + s * math.sqrt(qb * qb - 4 * qa * qc)) / (2 * qa) for s in (1, -1))
    luminance = (image_true.astype(np.float64) @ [0.2126, 0.7152, 0.0722]).ravel()
    median = np.sort(luminance)[luminance.size // 2]
    start, stop = math.log2(x_max / luminance.max()), math.log2(x_max / median)
    return start, stop, int(max(2, math.ceil(stop - start)))


def _bright_discs(rng, size=64):
    """A sky-like image with two bright discs (radiance up to 8), linear."""
    image = (rng.random((size, size, 3)) * 0.4 + 0.1).astype(np.float32)
    y, x = np.mgrid[:size, :size]
    image[(x - 20) ** 2 + (y - 22) ** 2 < 30] = 8.0
    image[(x - 44) ** 2 + (y - 40) ** 2 < 20] = (3.0, 2.5, 2.0)
    return image


def test13_hdr_flip_range_is_flips_own_from_the_reference(rng):
    """Independent: FLIP's range formula transcribed from its C++ source, and FLIP's own HDR mode left to
    choose the range itself. Bug caught: the range taken from the test image, or from a tone-mapped or
    clipped reference, or HDR-FLIP not using the range it records."""
    true = _bright_discs(rng)
    test = true.copy()
    test[true > 1] *= 0.8
    exposures = metrics.hdr_flip_exposures(true)
    start, stop, count = _flip_exposure_range(true)
    assert (exposures.start, exposures.stop) == pytest.approx((start, stop), abs=1e-4)
    assert exposures.count == count
    import flip_evaluator
    _, mean, used = flip_evaluator.evaluate(true, test, "HDR")      # FLIP picks the range from the reference
    assert (used["startExposure"], used["stopExposure"]) == pytest.approx((exposures.start, exposures.stop))
    assert metrics.hdr_flip(true, test, exposures=exposures) == pytest.approx(mean, rel=1e-5)
    # the test image never moves the range: another one scored against the same reference gets the same
    brighter = true * 3.0
    assert metrics.hdr_flip_exposures(true) == exposures
    assert metrics.hdr_flip(true, brighter, exposures=exposures) == pytest.approx(
        float(flip_evaluator.evaluate(true, brighter, "HDR", parameters=exposures.parameters())[1]), rel=1e-5)
    # an LDR reference (max <= 1), or one whose median luminance is 0: no HDR-FLIP
    assert metrics.hdr_flip_exposures(np.clip(true, 0, 1)) is None
    dark = np.zeros_like(true)
    dark[:8] = 5.0
    assert metrics.hdr_flip_exposures(dark) is None
    assert math.isnan(metrics.hdr_flip(np.clip(true, 0, 1), test))
    scores = metrics.score(np.clip(true, 0, 1), test, mask=None)
    assert math.isnan(scores["hdr_flip"]) and math.isnan(scores["hdr_flip_masked"])
    with pytest.raises(ValueError, match="start <= stop"):
        metrics.HdrFlipExposures(2.0, 1.0, 3)


def test14_dimmed_highlights_move_hdr_flip_and_not_the_clipped_scores(rng):
    """Independent: the clipped scores of two images that agree wherever they are below 1 must be equal
    (both clip to white); HDR-FLIP's per-exposure LDR-FLIP sees the highlights at its low exposures.
    Bug caught: HDR-FLIP computed on the clipped or displayed images."""
    true = _bright_discs(rng)
    dimmed = np.where(true > 1, np.maximum(1.0, true / 2), true).astype(np.float32)
    mask = np.zeros(true.shape[:2], bool)
    mask[8:56, 8:56] = True
    exposures = metrics.hdr_flip_exposures(true)
    same = metrics.score(true, true, mask=mask, hdr_exposures=exposures)
    moved = metrics.score(true, dimmed, mask=mask, hdr_exposures=exposures)
    for name in ("psnr_masked", "ssim_masked", "flip_masked"):
        assert moved[name] == same[name]
    assert moved["hdr_flip_masked"] - same["hdr_flip_masked"] > 0.02
    assert moved["relmse_masked"] > 0


def test15_the_display_transform_sets_the_clipped_scores(rng):
    """Independent: the scores of the displayed images computed by hand (display_image, then the
    metric on sRGB values). Bug caught: a scene's [display] ignored by a metric."""
    from compare.scoring.display import display_image
    from envmap_core.scene import Display
    true = _bright_discs(rng)
    test = np.where(true > 1, true / 2, true).astype(np.float32)
    shown = Display(exposure=-2.0, tonemap="aces")
    psnr = metrics.psnr(true, test, display=shown)
    mse = float(((display_image(true, shown).astype(np.float64) - display_image(test, shown)) ** 2).mean())
    assert psnr == pytest.approx(10 * math.log10(1 / mse), rel=1e-9)
    # tone mapped at -2 EV the discs differ; clipped they do not
    assert math.isfinite(psnr) and metrics.psnr(true, test) > psnr
    scores = metrics.score(true, test, mask=None, display=shown)
    assert scores["psnr"] == pytest.approx(psnr) and scores["flip"] == pytest.approx(metrics.flip(true, test, display=shown))
    assert "ACES" in metrics.describe_scored_images(shown)


def test16_ev_error_counts_stops_of_light_on_unclipped_values():
    """Independent: means of luminance worked out by hand (Rec. 709 weights 0.2126, 0.7152, 0.0722).
    Bugs caught: the log of a mean taken as the mean of logs, a natural log, clipping to [0, 1] before
    the mean (the highlight case gives 0), the weights mixed up (the colour case), the mask ignored."""
    grey = np.full((16, 16, 3), 0.5, np.float32)
    assert metrics.ev_error(grey, grey * 0.5) == pytest.approx(1.0, abs=1e-12)       # half the light: 1 stop
    assert metrics.ev_error(grey, grey * 4.0) == pytest.approx(2.0, abs=1e-12)       # four times: 2 stops
    # a highlight of 100 on a tenth of the pixels, 0.5 elsewhere, dimmed by 10 %: means 10.45 and 9.45
    true = np.full((20, 20, 3), 0.5, np.float32)
    true[:2] = 100.0
    dimmed = true.copy()
    dimmed[:2] = 90.0
    assert metrics.ev_error(true, dimmed) == pytest.approx(abs(math.log2(9.45 / 10.45)), rel=1e-6)   # 0.1451
    # equal luminance in another colour: pure red 1 against pure green 0.2126 / 0.7152
    red = np.zeros((4, 4, 3), np.float32)
    red[..., 0] = 1.0
    green = np.zeros((4, 4, 3), np.float32)
    green[..., 1] = 0.2126 / 0.7152
    assert metrics.ev_error(red, green) == pytest.approx(0.0, abs=1e-6)
    # the mask: only its pixels count
    mask = np.zeros((20, 20), bool)
    mask[5:] = True
    outside = true.copy()
    outside[:5] = 7.0
    assert metrics.ev_error(true, outside, mask=mask) == 0.0
    scores = metrics.score(true, dimmed, mask=mask)
    assert scores["ev_error_masked"] == 0.0 and scores["ev_error"] == pytest.approx(0.1451, abs=1e-4)
    # edges: a black test image is infinitely far; a black reference has no ratio; an empty mask none
    assert metrics.ev_error(grey, np.zeros_like(grey)) == math.inf
    assert math.isnan(metrics.ev_error(np.zeros_like(grey), grey))
    assert math.isnan(metrics.ev_error(grey, grey, mask=np.zeros((16, 16), bool)))


def test17_ssim_map_is_skimages_to_the_bit(rng):
    """Independent: scikit-image's own structural_similarity (full map, Wang et al. settings) of the scored
    images. Bug caught: the transcription of its steps drifting (another order of operations, a filter
    across channels, sample covariance, other constants), or the reference's kept moments taken from another
    display transform."""
    from compare.scoring.display import display_image
    from envmap_core.scene import Display
    for shape, shown in (((48, 64), None), ((11, 13), None), ((40, 40), Display(exposure=-1.0, tonemap="aces"))):
        true = (rng.random((*shape, 3)) * 1.5).astype(np.float32)
        test = np.clip(true + rng.normal(0.0, 0.1, true.shape), 0.0, None).astype(np.float32)
        _, expected = structural_similarity(display_image(true, shown).astype(np.float64),
                                            display_image(test, shown).astype(np.float64), full=True,
                                            gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
                                            channel_axis=-1, data_range=1.0)
        assert np.array_equal(metrics.ssim_map(true, test, display=shown), expected)
        mask = np.ones(shape, bool)
        assert metrics.score(true, test, mask=mask, display=shown)["ssim"] == float(expected[5:-5, 5:-5].mean())


def test18_hdr_flip_range_is_what_flip_picks_with_its_own_count(rng):
    """Independent: FLIP's HDR mode left to pick start, stop and the number of exposures itself
    (flip_evaluator.evaluate(reference, reference, "HDR")). Bug caught: the range asked for with a fixed
    count and the count not FLIP's rule on its start and stop (float32 ceil), or start and stop moved by it."""
    import flip_evaluator
    sun = _bright_discs(rng)
    sun[30:33, 30:33] = 5000.0                              # a sun: a range of many stops
    narrow = (rng.random((32, 32, 3)) * 0.5 + 0.9).astype(np.float32)    # just above 1: FLIP's least count, 2
    for true in (_bright_discs(rng), sun, narrow):
        _, _, picked = flip_evaluator.evaluate(true, true, "HDR", applyMagma=False)
        exposures = metrics.hdr_flip_exposures(true)
        assert (exposures.start, exposures.stop, exposures.count) == (
            picked["startExposure"], picked["stopExposure"], picked["numExposures"])
    assert metrics.hdr_flip_exposures(sun).count > 10 and metrics.hdr_flip_exposures(narrow).count == 2


def test19_a_reference_is_known_by_its_values(rng):
    """Independent: the scores of a fresh copy of each reference against scores by hand (PSNR from the
    scored images, FLIP from flip_evaluator on them). Bug caught: a reference's kept arrays found by the
    array's identity, or kept as the caller's array, so a reference changed in place after it was scored
    (or another reference in the same memory) scores as the old one."""
    import flip_evaluator
    from compare.scoring.display import display_image
    true, test = _image(rng), _image(rng)
    mask = np.ones(true.shape[:2], bool)
    first = metrics.score(true, test, mask=mask)
    true *= 0.5                                                 # the same array, other values
    second = metrics.score(true, test, mask=mask)
    scored_true, scored_test = display_image(true), display_image(test)
    mse = float(((scored_true.astype(np.float64) - scored_test) ** 2).mean())
    assert second["psnr"] == pytest.approx(10 * math.log10(1 / mse), rel=1e-12) and second["psnr"] != first["psnr"]
    error, _, _ = flip_evaluator.evaluate(scored_true, scored_test, "LDR", applyMagma=False)
    assert second["flip"] == float(np.mean(error, dtype=np.float64))
    # a copy (as a worker receives it) finds the same arrays and scores the same
    assert metrics.score(true.copy(), test, mask=mask) == second
    assert not metrics.reference_display(true).flags.writeable
