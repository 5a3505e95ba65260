"""Metrics: golden values with their origin, the scored-image convention, masks, bad input."""

import math

import numpy as np
import pytest
from skimage.metrics import structural_similarity

from compare import metrics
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


def test05_ssim_matches_skimage(rng):
    # whole-image SSIM is skimage's with Wang et al. 2004 settings on the scored images
    true, test = _image(rng), _image(rng)
    test = 0.7 * true + 0.3 * test
    expected = structural_similarity(linear_to_srgb(true).astype(np.float64),
                                     linear_to_srgb(test).astype(np.float64),
                                     gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
                                     channel_axis=-1, data_range=1.0)
    assert metrics.ssim(true, test) == pytest.approx(expected, abs=1e-9)
    assert metrics.score(true, test, mask=None)["ssim"] == pytest.approx(expected, abs=1e-9)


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


def test07_flip_matches_flip_evaluator(rng):
    import flip_evaluator
    true, test = _image(rng), _image(rng)
    _, expected, _ = flip_evaluator.evaluate(linear_to_srgb(true), linear_to_srgb(test), "LDR")
    assert metrics.flip(true, test) == pytest.approx(expected, abs=1e-6)
    error = metrics.flip_map(true, test)
    assert error.shape == true.shape[:2] and error.dtype == np.float32
    mask = np.zeros(true.shape[:2], bool)
    mask[5:20, 30:60] = True
    assert metrics.flip(true, test, mask=mask) == pytest.approx(error[mask].mean(), abs=1e-6)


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
    true, test = _image(rng), _image(rng)
    mask = np.zeros(true.shape[:2], bool)
    mask[4:44, 6:60] = True
    scores = metrics.score(true, test, mask=mask)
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
