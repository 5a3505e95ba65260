"""Image metrics of a test image against a reference: PSNR, SSIM, LDR-FLIP, HDR-FLIP, relMSE and the EV error.

Scored images
-------------
Every renderer in this project produces *linear* RGB, float32 ``[H, W, 3]``. The picture metrics
PSNR, SSIM and (LDR-)FLIP score what a viewer of an 8-bit display sees, so both images are first
brought to one convention, :func:`to_display`: the scene's display transform
(:mod:`compare.scoring.display`, ``[display]`` in the scene file)::

    linear x 2^exposure -> tone mapper (clip, aces, agx, khronos_pbr_neutral) -> clip to [0, 1]
    -> sRGB-encoded (IEC 61966-2-1); data_range = 1

The default, 0 EV and ``clip``, is :data:`SCORED_IMAGES`: linear values clipped to [0, 1], then
sRGB-encoded. With it, radiance above 1 (a bright sky, a sun) counts as white in both images: two
different over-exposed values score as equal. :func:`describe_scored_images` names the transform
that produced a number.

Three metrics see highlights whatever the display:

- :func:`relmse` is computed on the *linear* values without clipping;
- :func:`ev_error` is how many stops (EV) the test image's mean luminance is off the reference's,
  ``|log2(mean Y_test / mean Y_ref)|`` on the linear, unclipped images (Y: Rec. 709 luminance,
  :data:`LUMINANCE`). Where a sun's reflection carries most of the light, it measures that
  reflection's energy: a highlight 10 % too dim moves it by about ``-log2(0.9) = 0.15`` EV whether
  the highlight has the right shape or not, while the clipped scores see white in both images and
  HDR-FLIP, already near its maximum on a misplaced highlight, moves by thousandths. It is 0 for
  two images of equal mean, NaN where the reference's mean is 0, and infinite for a black test
  image against a lit reference;
- :func:`hdr_flip` is FLIP's own HDR mode (``flip_evaluator.evaluate(..., "HDR")``, Andersson et al.
  2021) on the linear images: LDR-FLIP at every exposure of a range (tone mapped with FLIP's ACES
  fit), the per-pixel maximum. FLIP picks the range from the *reference*: with ``t = 0.85`` and
  ``x_max`` the input where FLIP's tone curve reaches t, ``start = log2(x_max / Y_max)`` and
  ``stop = log2(x_max / Y_median)`` (Y: the reference's luminance), ``max(2, ceil(stop - start))``
  exposures. :func:`hdr_flip_exposures` asks FLIP for that range once per reference; every image
  scored against the reference then gets the same range (the maintainers' rule, NVlabs/flip #42: "use
  the same cstart and cstop for all test images that you are comparing to the same reference"), so
  no test image moves its own range. It is computed for a reference whose maximum exceeds 1
  (:func:`is_hdr`) only; elsewhere the HDR-FLIP scores are NaN (not computed).

Masks
-----
``mask`` is bool ``[H, W]``, True on the pixels of interest (the reflective or refractive object).
Masked PSNR and relMSE average over the masked pixels; masked FLIP and HDR-FLIP are the means of
their error maps over the mask; masked SSIM is the mean of the SSIM map over the mask *eroded by 5 pixels*
(``SSIM_BORDER``): the SSIM window (11 x 11 gaussian, sigma 1.5) of a pixel within 5 px of the
mask's edge straddles the background, and the image's own 5-px border is dropped as scikit-image
drops it for the whole-image mean. An empty (eroded) mask gives NaN.

Shared work
-----------
Every score of a test image against one reference needs the same arrays of the reference alone: its
scored image, SSIM's gaussian-weighted mean and mean square of it, its linear values. They are computed
once per reference image (and display transform) and kept for the last few references
(:func:`reference_display`; keyed by the image's values, so a reference that reaches a worker as a
copy is recognised too), and each test image is brought to the display once per :func:`score`. SSIM is
therefore computed here, step for step as ``skimage.metrics.structural_similarity`` computes its map
(the same filters, in the same order, on the same float64 values: the maps are equal to the bit,
which ``tests/test_metrics.py`` checks), with the reference's two moments kept.

Errors
------
A shape mismatch, a non-3-channel image, NaN or Inf values, an image smaller than the SSIM window
or a mask of the wrong shape raise :class:`ValueError` saying which. FLIP is only ever called with
validated, finite, C-contiguous float32 arrays (in [0, 1] for LDR, >= 0 for HDR, with start <= stop):
its Python wrapper calls ``sys.exit`` on bad input.

References
----------
Z. Wang, A. C. Bovik, H. R. Sheikh, E. P. Simoncelli, "Image quality assessment: from error
visibility to structural similarity", IEEE TIP 13(4), 2004.
P. Andersson et al., "FLIP: A Difference Evaluator for Alternating Images", HPG 2020.
P. Andersson, J. Nilsson, P. Shirley, T. Akenine-Moller, "Visualizing Errors in Rendered High Dynamic
Range Images", Eurographics 2021 (HDR-FLIP).
F. Rousselle, C. Knaus, M. Zwicker, "Adaptive sampling and reconstruction using greedy error
minimization", SIGGRAPH Asia 2011 (relMSE with eps = 0.01).
"""

from __future__ import annotations

import hashlib
import math
import os
import threading
from collections import OrderedDict
from dataclasses import dataclass
from functools import cached_property

# FLIP runs on OpenMP threads (the libgomp that flip-evaluator ships), whose default is to spin while
# they wait at the end of each of FLIP's parallel loops: on a machine whose cores are busy (other
# processes, a run's other workers) a spinning thread holds the core that the thread it waits for
# needs. Measured with 5 to 7 processes running on 2 cores: a 192 x 192 LDR-FLIP 184 ms (spinning)
# against 88 ms (waiting passively, the same as one thread). The threads split the pixels and each
# pixel's arithmetic is the same either way: no value changes. It must be set before libgomp loads,
# i.e. before flip_evaluator is imported; a policy set by the user is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import flip_evaluator  # noqa: E402  (after the OpenMP setting above)
import numpy as np  # noqa: E402
from scipy import ndimage  # noqa: E402

from envmap_core.scene import Display  # noqa: E402

from compare.scoring import display as display_transform  # noqa: E402

__all__ = ["HIGHER_IS_BETTER", "higher_is_better", "better", "noise_floor_psnr", "FLOOR_MARGIN_DB", "at_floor",
           "combined_floor", "truths_agree", "SCORED_IMAGES", "SSIM_BORDER", "RELMSE_EPS", "METRIC_NAMES", "to_display", "is_hdr",
           "psnr", "ssim", "ssim_map", "flip", "flip_map", "relmse", "LUMINANCE", "ev_error", "score", "score_and_flip_map"]
__all__ += ["nan_scores", "HdrFlipExposures", "hdr_flip_exposures", "hdr_flip_map", "hdr_flip",
            "describe_scored_images", "reference_display"]

SCORED_IMAGES = "linear RGB clipped to [0, 1], then sRGB-encoded; data_range 1"
SSIM_BORDER = 5           # px removed from the mask for masked SSIM (the SSIM window's radius)
RELMSE_EPS = 0.01         # relMSE denominator offset (Rousselle et al. 2011)
LUMINANCE = (0.2126, 0.7152, 0.0722)   # Rec. 709 / sRGB luminance of linear RGB (ITU-R BT.709-6, item 3.2)
METRIC_NAMES = ("psnr", "ssim", "flip", "hdr_flip", "relmse", "ev_error")
# skimage's structural_similarity(gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1.0)
# (Wang et al. 2004): its gaussian window truncated at 3.5 sigma, its K1 and K2
_SSIM_SIGMA, _SSIM_TRUNCATE, _SSIM_K1, _SSIM_K2, _SSIM_DATA_RANGE = 1.5, 3.5, 0.01, 0.03, 1.0
_SSIM_WINDOW = 11         # 2 * int(3.5 * 1.5 + 0.5) + 1: skimage's window for sigma 1.5
_REFERENCES_KEPT = 4      # references whose own arrays are kept (:func:`_reference`)


# ---------------------------------------------------------------------------- directions

# every metric -> True when a higher score is better (PSNR, SSIM), False when lower is (FLIP, HDR-FLIP, relMSE,
# the EV error)
HIGHER_IS_BETTER = {"psnr": True, "ssim": True, "flip": False, "hdr_flip": False, "relmse": False,
                    "ev_error": False}


def higher_is_better(metric: str) -> bool:
    """True when a higher score of ``metric`` is better; ``metric`` is a name of :data:`METRIC_NAMES`
    or its masked score's (``"psnr_masked"``). ValueError for any other name."""
    family = metric.removesuffix("_masked")
    if family not in HIGHER_IS_BETTER:
        raise ValueError(f"unknown metric {metric!r} (expected one of {', '.join(METRIC_NAMES)}, "
                         f"optionally with '_masked')")
    return HIGHER_IS_BETTER[family]


def better(metric: str, a: float, b: float) -> bool:
    """True when score ``a`` is strictly better than ``b`` on ``metric`` (:func:`higher_is_better`);
    False when either is NaN."""
    return a > b if higher_is_better(metric) else a < b


# ---------------------------------------------------------------------------- checks

def _check_image(image, what: str) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[-1] != 3:
        raise ValueError(f"{what}: expected an image of shape [H, W, 3], got {image.shape}")
    if not np.issubdtype(image.dtype, np.number) or np.issubdtype(image.dtype, np.complexfloating):
        raise ValueError(f"{what}: expected real numbers, got dtype {image.dtype}")
    bad = ~np.isfinite(image)
    if bad.any():
        nan, inf = int(np.isnan(image).sum()), int(np.isinf(image).sum())
        raise ValueError(f"{what}: {nan} NaN and {inf} Inf values")
    return image.astype(np.float32, copy=False)


def _check_pair(image_true, image_test, mask):
    image_true = _check_image(image_true, "image_true")
    image_test = _check_image(image_test, "image_test")
    if image_true.shape != image_test.shape:
        raise ValueError(f"shape mismatch: image_true {image_true.shape}, image_test {image_test.shape}")
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != image_true.shape[:2]:
            raise ValueError(f"mask: expected shape {image_true.shape[:2]}, got {mask.shape}")
        if mask.dtype != np.bool_:
            raise ValueError(f"mask: expected dtype bool, got {mask.dtype}")
    return image_true, image_test, mask


def to_display(image_linear, display: Display | None = None) -> np.ndarray:
    """The scored image: float32 [H, W, 3] linear -> the display transform (default: clipped to [0, 1])
    -> sRGB-encoded, C-contiguous (:func:`compare.scoring.display.display_image`)."""
    return display_transform.display_image(image_linear, display)


def describe_scored_images(display: Display | None = None) -> str:
    """What the picture metrics scored under ``display`` (None: the default, :data:`SCORED_IMAGES`)."""
    return display_transform.describe(display)


def is_hdr(image_true) -> bool:
    """True when the reference has linear values above 1 (clipped in the scored images)."""
    return bool(np.max(image_true) > 1.0)


# ---------------------------------------------------------------------------- the reference's own arrays

def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


class _Shown:
    """A reference under one display transform: its scored image and SSIM's moments of it, each computed
    on first use (read-only arrays)."""

    def __init__(self, linear: np.ndarray, display: Display):
        self._linear, self._display = linear, display

    @cached_property
    def scored(self) -> np.ndarray:
        """float32 [H, W, 3]: :func:`to_display` of the reference."""
        return _read_only(to_display(self._linear, self._display))

    @cached_property
    def scored64(self) -> np.ndarray:
        """float64 [H, W, 3]: the scored reference as SSIM and PSNR compute with it."""
        return _read_only(self.scored.astype(np.float64))

    @cached_property
    def ssim_moments(self) -> tuple[np.ndarray, np.ndarray]:
        """SSIM's gaussian-weighted mean and mean square of the scored reference, float64 [H, W, 3] each."""
        x = self.scored64
        return _read_only(_ssim_filter(x)), _read_only(_ssim_filter(x * x))


class _Reference:
    """What every score against one reference image needs of the reference alone (module docstring,
    "Shared work"), from a private, read-only copy of its validated float32 [H, W, 3] linear values."""

    def __init__(self, image_true: np.ndarray):
        self.linear = _read_only(np.array(image_true, np.float32))     # a copy: the caller's array may change
        self._shown: dict[Display, _Shown] = {}

    def shown(self, display: Display | None) -> _Shown:
        """The reference under ``display`` (None: the default)."""
        display = display or display_transform.DEFAULT_DISPLAY
        if display not in self._shown:
            self._shown[display] = _Shown(self.linear, display)
        return self._shown[display]

    @cached_property
    def linear64(self) -> np.ndarray:
        return _read_only(self.linear.astype(np.float64))

    @cached_property
    def relmse_denominator(self) -> np.ndarray:
        """float64 [H, W, 3]: ``true^2 + RELMSE_EPS``."""
        return _read_only(self.linear64 ** 2 + RELMSE_EPS)

    @cached_property
    def mean_luminance(self) -> float:
        return _mean_luminance(self.linear, None)


_references: OrderedDict[tuple, _Reference] = OrderedDict()
_references_lock = threading.Lock()


def _reference(image_true: np.ndarray) -> _Reference:
    """The :class:`_Reference` of the validated float32 [H, W, 3] ``image_true``: one object for equal
    values (found by a digest of them, so a copy is found too), the last :data:`_REFERENCES_KEPT` kept."""
    values = np.ascontiguousarray(image_true)
    key = (values.shape, values.dtype.str, hashlib.sha1(values, usedforsecurity=False).digest())
    with _references_lock:
        if key in _references:
            _references.move_to_end(key)
            return _references[key]
    made = _Reference(values)
    with _references_lock:
        made = _references.setdefault(key, made)
        while len(_references) > _REFERENCES_KEPT:
            _references.popitem(last=False)
    return made


def reference_display(image_true, display: Display | None = None) -> np.ndarray:
    """:func:`to_display` of a reference image (float [H, W, 3] linear), float32 [H, W, 3], read-only:
    computed once per reference image and display transform (the last few references kept), as every
    score against it uses it. ValueError for another shape; NaN and Inf values are displayed as
    :func:`to_display` displays them."""
    image = np.asarray(image_true, np.float32)
    if image.ndim != 3 or image.shape[-1] != 3:
        raise ValueError(f"image_true: expected an image of shape [H, W, 3], got {image.shape}")
    return _reference(image).shown(display).scored


# ---------------------------------------------------------------------------- PSNR

def psnr(image_true, image_test, *, mask=None, display: Display | None = None) -> float:
    """Peak signal-to-noise ratio, dB, of the scored images (peak 1).

    Parameters
    ----------
    image_true, image_test : array_like, float [H, W, 3]
        Linear RGB, reference and test.
    mask : bool [H, W], optional
        Average the squared error over these pixels only (all three channels).
    display : Display, optional
        The display transform of the scored images (default: clip to [0, 1]).

    Returns
    -------
    float
        ``10 log10(1 / MSE)``; ``inf`` for identical scored images, NaN for an empty mask.
    """
    image_true, image_test, mask = _check_pair(image_true, image_test, mask)
    squared = (_reference(image_true).shown(display).scored64 - to_display(image_test, display)) ** 2
    if mask is not None:
        if not mask.any():
            return math.nan
        squared = squared[mask]
    mse = float(squared.mean())
    return math.inf if mse == 0.0 else 10.0 * math.log10(1.0 / mse)


# ---------------------------------------------------------------------------- SSIM

def _ssim_filter(values: np.ndarray) -> np.ndarray:
    """SSIM's window over each channel of float64 [H, W, 3] apart: skimage's gaussian (sigma 1.5,
    truncated at 3.5 sigma: 11 taps), edges reflected; per channel the same filter as skimage's."""
    return ndimage.gaussian_filter(values, sigma=(_SSIM_SIGMA, _SSIM_SIGMA, 0.0), truncate=_SSIM_TRUNCATE,
                                   mode="reflect")


def _check_ssim_size(shape) -> None:
    if min(shape[:2]) < _SSIM_WINDOW:
        raise ValueError(f"SSIM needs images of at least {_SSIM_WINDOW} x {_SSIM_WINDOW} pixels, "
                         f"got {shape[1]} x {shape[0]}")


def _ssim_full(shown: _Shown, scored_test: np.ndarray) -> np.ndarray:
    """The SSIM map, float64 [H, W, 3], of a test image's scored values (float32 [H, W, 3]) against a
    reference under one display: ``skimage.metrics.structural_similarity(..., full=True)`` with the module's
    options, its steps in its order on all three channels at once, the reference's moments kept."""
    x, y = shown.scored64, scored_test.astype(np.float64)
    ux, uxx = shown.ssim_moments
    uy, uyy, uxy = _ssim_filter(y), _ssim_filter(y * y), _ssim_filter(x * y)
    # population covariance (skimage's cov_norm is 1.0)
    vx, vy, vxy = uxx - ux * ux, uyy - uy * uy, uxy - ux * uy
    c1, c2 = (_SSIM_K1 * _SSIM_DATA_RANGE) ** 2, (_SSIM_K2 * _SSIM_DATA_RANGE) ** 2
    a1, a2, b1, b2 = 2 * ux * uy + c1, 2 * vxy + c2, ux ** 2 + uy ** 2 + c1, vx + vy + c2
    return (a1 * a2) / (b1 * b2)


def ssim_map(image_true, image_test, *, display: Display | None = None) -> np.ndarray:
    """The SSIM map, float64 [H, W, 3] (one per channel), of the scored images (``display``, default
    clip), Wang et al. 2004 settings: equal to ``skimage.metrics.structural_similarity``'s full map
    (``gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1, channel_axis=-1``)."""
    image_true, image_test, _ = _check_pair(image_true, image_test, None)
    _check_ssim_size(image_true.shape)
    return _ssim_full(_reference(image_true).shown(display), to_display(image_test, display))


def _ssim_region(mask: np.ndarray | None, shape) -> np.ndarray:
    """Pixels averaged for SSIM: the image (or the mask) minus a SSIM_BORDER-px border, bool [H, W]."""
    region = np.ones(shape, bool) if mask is None else mask
    # border_value 0: the image's own edge erodes too, as skimage crops it for the whole-image mean
    return ndimage.binary_erosion(region, structure=np.ones((3, 3), bool), iterations=SSIM_BORDER,
                                  border_value=0)


def ssim(image_true, image_test, *, mask=None, display: Display | None = None) -> float:
    """Mean SSIM of the scored images (gaussian window sigma 1.5, population covariance, data_range 1).

    Parameters
    ----------
    image_true, image_test : array_like, float [H, W, 3]
        Linear RGB, reference and test; at least 11 x 11 pixels.
    mask : bool [H, W], optional
        Average the SSIM map over the mask eroded by ``SSIM_BORDER`` (5) pixels.
    display : Display, optional
        The display transform of the scored images (default: clip to [0, 1]).

    Returns
    -------
    float
        In [-1, 1]; 1 for identical images, NaN when the eroded mask is empty. Without a mask it
        equals ``skimage.metrics.structural_similarity`` of the scored images.
    """
    image_true, image_test, mask = _check_pair(image_true, image_test, mask)
    full = ssim_map(image_true, image_test, display=display)
    region = _ssim_region(mask, full.shape[:2])
    if not region.any():
        return math.nan
    return float(full[region].mean(dtype=np.float64))


# ---------------------------------------------------------------------------- FLIP

def flip_map(image_true, image_test, *, display: Display | None = None) -> np.ndarray:
    """FLIP's per-pixel error, float32 [H, W] in [0, 1], of the scored images (LDR-FLIP, 67 ppd;
    ``display`` as :func:`to_display`)."""
    image_true, image_test, _ = _check_pair(image_true, image_test, None)
    return _flip_error(_reference(image_true).shown(display), to_display(image_test, display))


def _flip_error(shown: _Shown, scored_test: np.ndarray) -> np.ndarray:
    """FLIP's error map, float32 [H, W], of a test image's scored values against a reference under one display."""
    # validated, finite, contiguous float32 in [0, 1]: nothing that reaches FLIP's sys.exit; copies of its
    # own (it takes writable arrays, and the reference's are kept)
    error, _, _ = flip_evaluator.evaluate(np.array(shown.scored), np.array(scored_test, np.float32), "LDR",
                                          applyMagma=False, computeMeanError=False)
    return np.asarray(error, np.float32).reshape(scored_test.shape[:2])


def flip(image_true, image_test, *, mask=None, display: Display | None = None) -> float:
    """Mean FLIP error (LDR) of the scored images: 0 identical, 1 maximal.

    Parameters
    ----------
    image_true, image_test : array_like, float [H, W, 3]
        Linear RGB, reference and test.
    mask : bool [H, W], optional
        Average FLIP's error map over these pixels only.
    display : Display, optional
        The display transform of the scored images (default: clip to [0, 1]).
    """
    image_true, image_test, mask = _check_pair(image_true, image_test, mask)
    error = flip_map(image_true, image_test, display=display)
    if mask is not None:
        if not mask.any():
            return math.nan
        error = error[mask]
    return float(error.mean(dtype=np.float64))


# ---------------------------------------------------------------------------- HDR-FLIP

@dataclass(frozen=True)
class HdrFlipExposures:
    """The exposure range of HDR-FLIP for one reference, as FLIP computed it from that reference.

    ``start`` and ``stop`` are exposure compensations (EV, FLIP's c_start and c_stop), ``count`` the
    number of exposures evaluated between them (inclusive).
    """
    start: float
    stop: float
    count: int

    def __post_init__(self):
        if not (math.isfinite(self.start) and math.isfinite(self.stop)) or self.start > self.stop:
            raise ValueError(f"HDR-FLIP exposures: need finite start <= stop, got {self.start}, {self.stop}")
        if isinstance(self.count, bool) or not isinstance(self.count, int) or self.count < 2:
            raise ValueError(f"HDR-FLIP exposures: count must be an integer >= 2, got {self.count!r}")

    def to_dict(self) -> dict:
        """``{"start", "stop", "count"}``: what ``metrics.json`` and a reference's info record."""
        return {"start": self.start, "stop": self.stop, "count": self.count}

    def parameters(self) -> dict:
        """The ``parameters`` dict of ``flip_evaluator.evaluate`` that fixes this range."""
        return {"startExposure": self.start, "stopExposure": self.stop, "numExposures": self.count}


def _hdr_input(image: np.ndarray) -> np.ndarray:
    """FLIP's HDR input: linear, >= 0 (a renderer's tiny negative values count as 0), contiguous float32."""
    return np.ascontiguousarray(np.maximum(image, 0.0), dtype=np.float32)


def hdr_flip_exposures(image_true) -> HdrFlipExposures | None:
    """The exposure range FLIP's HDR mode picks for the reference ``image_true`` (float [H, W, 3]
    linear), or None where HDR-FLIP is not computed: a reference whose maximum is at most 1
    (:func:`is_hdr`), or whose median luminance is 0 (FLIP's stop exposure would be infinite).

    FLIP computes it: ``flip_evaluator.evaluate(image_true, image_true, "HDR")`` returns the range it
    used in its parameters. It is asked for 2 exposures (its least), since only the range is read:
    FLIP computes start and stop from the reference whatever the count, and the count it would pick
    itself is its rule on them, ``max(2, ceil(stop - start))`` in float32 (``FLIP::evaluate`` in
    NVlabs/flip ``FLIP.h``), applied here to its start and stop.
    """
    image_true = _check_image(image_true, "image_true")
    if not is_hdr(image_true):
        return None
    luminance = image_true.astype(np.float64) @ np.array(LUMINANCE)    # FLIP's weights too, for the guard
    if not np.median(np.maximum(luminance, 0.0)) > 0.0:
        return None
    reference = _hdr_input(image_true)
    _, _, parameters = flip_evaluator.evaluate(reference, reference, "HDR", applyMagma=False,
                                               computeMeanError=False, parameters={"numExposures": 2})
    start, stop = np.float32(parameters["startExposure"]), np.float32(parameters["stopExposure"])
    return HdrFlipExposures(float(start), float(stop), int(max(np.float32(2.0), np.ceil(stop - start))))


def hdr_flip_map(image_true, image_test, exposures: HdrFlipExposures) -> np.ndarray:
    """HDR-FLIP's per-pixel error, float32 [H, W] in [0, 1], of the *linear* images over the
    reference's exposure range ``exposures`` (:func:`hdr_flip_exposures`; 67 ppd, FLIP's ACES)."""
    image_true, image_test, _ = _check_pair(image_true, image_test, None)
    error, _, _ = flip_evaluator.evaluate(_hdr_input(image_true), _hdr_input(image_test), "HDR",
                                          applyMagma=False, computeMeanError=False,
                                          parameters=exposures.parameters())
    return np.asarray(error, np.float32).reshape(image_true.shape[:2])


def hdr_flip(image_true, image_test, *, exposures: HdrFlipExposures | None = None, mask=None) -> float:
    """Mean HDR-FLIP error of the linear images: 0 identical, 1 maximal.

    Parameters
    ----------
    image_true, image_test : array_like, float [H, W, 3]
        Linear RGB, reference and test.
    exposures : HdrFlipExposures, optional
        The reference's range; default :func:`hdr_flip_exposures` of ``image_true`` (pass it to
        score several images against one reference). NaN where that is None (an LDR reference).
    mask : bool [H, W], optional
        Average the error map over these pixels only.
    """
    image_true, image_test, mask = _check_pair(image_true, image_test, mask)
    exposures = exposures or hdr_flip_exposures(image_true)
    if exposures is None:
        return math.nan
    error = hdr_flip_map(image_true, image_test, exposures)
    if mask is not None:
        if not mask.any():
            return math.nan
        error = error[mask]
    return float(error.mean(dtype=np.float64))


# ---------------------------------------------------------------------------- relMSE

def relmse(image_true, image_test, *, mask=None) -> float:
    """Relative MSE on *linear, unclipped* values: mean of ``(test - true)^2 / (true^2 + 0.01)``.

    Parameters
    ----------
    image_true, image_test : array_like, float [H, W, 3]
        Linear RGB, reference and test.
    mask : bool [H, W], optional
        Average over these pixels only (all three channels).

    Notes
    -----
    ``RELMSE_EPS = 0.01`` keeps dark pixels from dominating (Rousselle et al. 2011). 0 for
    identical images; NaN for an empty mask.
    """
    image_true, image_test, mask = _check_pair(image_true, image_test, mask)
    relative = _relative_squared(_reference(image_true), image_test)
    if mask is not None:
        if not mask.any():
            return math.nan
        relative = relative[mask]
    return float(relative.mean())


def _relative_squared(reference: _Reference, image_test: np.ndarray) -> np.ndarray:
    """float64 [H, W, 3]: ``(test - true)^2 / (true^2 + RELMSE_EPS)``."""
    return (image_test - reference.linear64) ** 2 / reference.relmse_denominator


# ---------------------------------------------------------------------------- the EV error

def _ev_error(mean_true: float, mean_test: float) -> float:
    if not mean_true > 0.0:
        return math.nan
    if not mean_test > 0.0:
        return math.inf
    return abs(math.log2(mean_test / mean_true))


def _mean_luminance(image: np.ndarray, region: np.ndarray | None) -> float:
    """Mean Rec. 709 luminance (float64) of linear RGB, negative values counted as 0."""
    pixels = (image if region is None else image[region]).reshape(-1, 3)
    return float(np.maximum(pixels.astype(np.float64), 0.0).mean(axis=0) @ np.array(LUMINANCE)) if pixels.size \
        else math.nan


def ev_error(image_true, image_test, *, mask=None) -> float:
    """How many stops the test image's mean luminance is off the reference's, on *linear, unclipped* values.

    Parameters
    ----------
    image_true, image_test : array_like, float [H, W, 3]
        Linear RGB, reference and test.
    mask : bool [H, W], optional
        Average over these pixels only.

    Returns
    -------
    float
        ``|log2(mean Y_test / mean Y_ref)|`` (EV, >= 0), Y the Rec. 709 luminance (:data:`LUMINANCE`) of
        the values clamped at 0: 0 for equal means, 1 for an image half (or twice) as bright. NaN
        where the reference's mean is 0 or the mask is empty; ``inf`` for a black test image against
        a lit reference.

    Notes
    -----
    It is blind to *where* the light is (a highlight in the wrong place with the right energy
    scores 0) and sees *how much* there is, which no clipped score does: read it beside HDR-FLIP.
    """
    image_true, image_test, mask = _check_pair(image_true, image_test, mask)
    if mask is not None and not mask.any():
        return math.nan
    return _ev_error(_mean_luminance(image_true, mask), _mean_luminance(image_test, mask))


# ---------------------------------------------------------------------------- all of them

def noise_floor_psnr(images, *, mask=None, display: Display | None = None) -> float:
    """The masked PSNR a perfect method would score against the mean of ``images``, k independent
    renders of one noisy reference (path tracing with k seeds).

    Each render errs with variance s^2, so two differ by 2 s^2 and their mean errs by s^2 / k:
    ``floor = PSNR(images[0], images[1]) + 10 log10(2 k)`` (on the scored images, like :func:`psnr`;
    with more than two renders, the mean squared difference of consecutive pairs). A score within a
    few dB of the floor says the reference, not the method, limits it.
    """
    images = [np.asarray(i, np.float32) for i in images]
    if len(images) < 2:
        raise ValueError(f"a noise floor needs at least 2 independent renders, got {len(images)}")
    pairs = [psnr(a, b, mask=mask, display=display) for a, b in zip(images, images[1:])]
    finite = [p for p in pairs if math.isfinite(p)]
    if not finite:
        return math.inf
    mse = np.mean([10.0 ** (-p / 10.0) for p in finite])
    return float(-10.0 * math.log10(mse) + 10.0 * math.log10(2 * len(images)))


FLOOR_MARGIN_DB = 3.0   # a masked PSNR this close to its reference's floor (or above it) reads "≥ floor"


def at_floor(psnr_masked, floor) -> bool:
    """True when a masked PSNR is within :data:`FLOOR_MARGIN_DB` of its reference's own error (or
    above it): the reference, not what it scores, limits the number, which is then only a lower
    bound ("≥ floor"). False for a missing or non-finite floor or score."""
    if psnr_masked is None or floor is None or not math.isfinite(floor) or math.isnan(psnr_masked):
        return False
    return psnr_masked >= floor - FLOOR_MARGIN_DB


def combined_floor(*floors) -> float:
    """The PSNR at which two independent noisy truths of one image meet when both are right, from their
    floors (each the PSNR a perfect image scores against it, :func:`noise_floor_psnr`): each errs with
    its own variance, and the variances of independent errors add: ``-10 log10(sum 10^(-floor / 10))``.
    NaN where a floor is missing or NaN (an infinite floor adds nothing)."""
    values = [float(f) for f in floors if f is not None]
    if not floors or len(values) != len(floors) or any(math.isnan(f) for f in values):
        return math.nan
    mse = sum(10.0 ** (-f / 10.0) for f in values if math.isfinite(f))
    return math.inf if mse == 0.0 else -10.0 * math.log10(mse)


def truths_agree(psnr, floors) -> bool | None:
    """True when two truths' PSNR against each other is within :data:`FLOOR_MARGIN_DB` of (or above) the
    :func:`combined_floor` of their ``floors``: they differ by no more than their own noise. None where
    the score or a floor is missing."""
    floor = combined_floor(*floors)
    if psnr is None or math.isnan(floor) or math.isnan(psnr):
        return None
    return bool(psnr >= floor - FLOOR_MARGIN_DB)


def score(image_true, image_test, *, mask, display: Display | None = None,
          hdr_exposures: HdrFlipExposures | None = None) -> dict[str, float]:
    """Every metric, whole image and masked: the scores of :func:`score_and_flip_map`."""
    return score_and_flip_map(image_true, image_test, mask=mask, display=display, hdr_exposures=hdr_exposures)[0]


def score_and_flip_map(image_true, image_test, *, mask, display: Display | None = None,
                       hdr_exposures: HdrFlipExposures | None = None) -> tuple[dict[str, float], np.ndarray]:
    """Every metric, whole image and masked, and FLIP's error map.

    Parameters
    ----------
    image_true, image_test : array_like, float [H, W, 3]
        Linear RGB, reference and test.
    mask : bool [H, W] or None
        The object mask; None gives NaN for the masked values.
    display : Display, optional
        The scene's display transform for PSNR, SSIM and LDR-FLIP (default: clip to [0, 1]).
    hdr_exposures : HdrFlipExposures, optional
        The reference's HDR-FLIP range (:func:`hdr_flip_exposures`, computed once per reference by
        the caller); None: no HDR-FLIP (NaN), as for an LDR reference.

    Returns
    -------
    scores : dict
        ``{"psnr", "ssim", "flip", "hdr_flip", "relmse", "ev_error"}`` and each with ``_masked``, floats. FLIP,
        HDR-FLIP and SSIM maps are computed once each.
    flip_map : np.ndarray, float32 [H, W]
        FLIP's error map (:func:`flip_map`, LDR), for error images.
    """
    image_true, image_test, mask = _check_pair(image_true, image_test, mask)
    _check_ssim_size(image_true.shape)
    # the reference's own arrays, once per reference; the test image's scored values, once
    reference = _reference(image_true)
    shown, scored_test = reference.shown(display), to_display(image_test, display)
    full_ssim = _ssim_full(shown, scored_test)
    error = _flip_error(shown, scored_test)
    hdr_error = None if hdr_exposures is None else hdr_flip_map(image_true, image_test, hdr_exposures)
    squared = (shown.scored64 - scored_test) ** 2
    relative = _relative_squared(reference, image_test)

    def _psnr(values):
        mse = float(values.mean())
        return math.inf if mse == 0.0 else 10.0 * math.log10(1.0 / mse)

    def _mean(values):
        return float(values.mean(dtype=np.float64)) if values.size else math.nan

    shape = image_true.shape[:2]
    scores = {"psnr": _psnr(squared), "ssim": _mean(full_ssim[_ssim_region(None, shape)]),
              "flip": _mean(error), "hdr_flip": math.nan if hdr_error is None else _mean(hdr_error),
              "relmse": _mean(relative),
              "ev_error": _ev_error(reference.mean_luminance, _mean_luminance(image_test, None))}
    if mask is None or not mask.any():
        scores.update(nan_scores(masked_only=True))
        return scores, error
    region = _ssim_region(mask, shape)
    scores.update({"psnr_masked": _psnr(squared[mask]), "ssim_masked": _mean(full_ssim[region]),
                   "flip_masked": _mean(error[mask]),
                   "hdr_flip_masked": math.nan if hdr_error is None else _mean(hdr_error[mask]),
                   "relmse_masked": _mean(relative[mask]),
                   "ev_error_masked": _ev_error(_mean_luminance(image_true, mask), _mean_luminance(image_test, mask))})
    return scores, error


# ---------------------------------------------------------------------------- unscored images

def nan_scores(*, masked_only: bool = False) -> dict[str, float]:
    """NaN for every score of :func:`score` (``psnr`` ... ``relmse_masked``), or only the masked ones:
    the scores of an image that cannot be scored (NaN or Inf in it or its reference, a failed
    render, an empty mask)."""
    names = [] if masked_only else list(METRIC_NAMES)
    return {name: math.nan for name in names + [f"{name}_masked" for name in METRIC_NAMES]}
