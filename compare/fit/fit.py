"""The fit: a method's continuous inputs descended to the truth, scored before and after.

Pipeline
--------
1. The case of the method on the scene at the report's settings (:func:`compare.engine.plans.method_cases`,
   the renderer's default Fresnel mode, ``exact``) and its reference, rendered as the engine renders it
   (:func:`compare.engine.run.render_reference`: the truth image and its object mask).
2. The renderer built inside :func:`envmap_core.backend.differentiable`; each step makes the method's
   parameters from the current vector ``x``, enables gradients on the inputs the method's ``prepare``
   uploaded (its state), renders the frame (:meth:`envmap_core.render.Renderer.render_arrays`), and
   back-propagates the loss to them; Adam with a cosine schedule moves ``x`` (:mod:`compare.fit.adam`),
   with one second moment per group of parameters (the centre's three, the half sizes' three): a
   direction the image hardly constrains then moves little, where Adam's own per-parameter scaling
   gives it full-length steps of its noise. The fit's result is the ``x`` of the lowest loss it met,
   the start's included, and the configuration's where the start is not it (a distant environment's
   ``"environment"`` proxy is the lookup at infinity, the descent starts from its box): a fit never
   ends worse than it began. The descent runs on one drjit
   thread (:func:`one_thread`): the backward pass accumulates gradients with atomic adds, in thread
   order, so with two threads their last bits differed run to run and Adam's path with them
   (room_offset's test fit ended at 35.6, 29.3 or 27.6 dB in three runs); on one thread it repeats.
3. The method as configured, as fitted (and at its defaults, where it was configured otherwise)
   scored by the case engine (:func:`compare.engine.run.run_cases`): the report's own scores, with
   their FLIP maps and renders kept for the fit's page (:mod:`compare.fit.page`, ``fit --out DIR``).

The loss
--------
The mean squared error of *linear* RGB over the reference's object mask (the pixels ``psnr_masked``
averages), the renderer's own output against the truth's, over the values the scene's display shows:
a value where the display transform is flat at the truth (a highlight clipped white: a sun, a bright
window) weighs :data:`DISPLAY_FLOOR` (:func:`display_weights`, a central difference of
:mod:`compare.scoring.display`'s own transform in numpy). Not the display space the picture metrics
score itself (clipped to [0, 1], tone-mapped, sRGB-encoded): a second copy of that transform in drjit
is a bug waiting for the first to change, and clipping stops the gradient wherever a value exceeds 1.
Unweighted, the highlights rule a fit whose scores never see them: glossy_box on rough_spheres (a sun
in a distant sky) fell from 29.27 to 24.77 dB at the quick settings, 20 steps, its linear error lower
(weighted, 28.15 dB: the linear loss still weighs the bright values a display shows more than sRGB
does, and a fit's score may fall below its start's where the two disagree; weighting by the display's
squared slope, the displayed error linearised, gave 25.62 dB there and lost elsewhere, glass_pane's
box_projected 19.00 -> 17.11 dB). On the shipped rooms (8-bit photographs, every value in [0, 1]) every
value is shown and the loss differs from the scores' only by sRGB's weighting of dark errors; the
scores before and after are the project's own.

Fittable inputs
---------------
``box_projected``, ``glossy_box``
    The proxy box (:mod:`envmap_core.methods.proxy`): ``x = (cx, cy, cz, ln hx, ln hy, ln hz)``,
    its centre (learning rate ``rate`` times the mean starting half size, world units) and its half
    sizes per axis (in log units, learning rate ``rate``: always positive, steps relative to the
    size). A configured ``"environment"`` starts from the environment's box. Rounded to
    :data:`DIGITS` decimals.
``refract_thin``
    The pane's ``thickness`` (:mod:`envmap_core.methods.refraction`, the box model's slab): ``x =
    (ln thickness,)``, learning rate :data:`THICKNESS_RATE` times ``rate`` (log units: the default 0.005
    is a hundredth of a glass object's own thickness, several e-foldings away). Rounded to
    :data:`SIGNIFICANT` significant digits.

``glossy``
    The roughness -> level mapping as free knots (``mapping = knots``, ``level_knots``:
    :mod:`envmap_core.methods.glossy`): ``x`` the 5 knots (the level over the last at roughness 0,
    0.25, 0.5, 0.75, 1), learning rate :data:`KNOT_RATE` times ``rate``, kept a mapping after each step
    (clipped to [0, 1], then non-decreasing). The knots enter the trilinear lookup's level, so the
    gradient is drjit's (pinned against central differences, tests/test_fit.py). A configured named
    mapping starts from its own knots on the knots' chain (``linear``'s bake), the configuration a
    candidate of its own. On rough_spheres (quick, 8 steps from the linear knots) the loss falls and
    masked relMSE with it (0.72 -> 0.027), masked PSNR does not (27.83 -> 27.05 dB): the sharpest
    sphere's sun rules the linear loss.
``distance_map``
    The reference point of its probes (:mod:`envmap_core.methods.distance`): ``x = (offset_x, offset_y,
    offset_z)``, in bounding radii, learning rate :data:`OFFSET_RATE` times ``rate``, kept inside the
    parameters' ranges. Moving it moves the probes, which the method's ``prepare`` captures and reads
    back (a render per probe), so no gradient reaches it through the frame: the descent's gradient is
    **central differences** (:data:`CENTRAL_DIFFERENCES`, half step :data:`OFFSET_STEP`; 7 plain frames a
    step, each capturing its probes), the same Adam and schedule otherwise; the JSON's
    ``settings.gradient`` says which gradient a fit used. On room_furniture at the quick settings, offset_x
    0.3 as configured, 10 steps: 31.41 -> 34.03 dB (the default point 32.72 dB: the centre is not the best
    point), about 2 s a step.

The fitted values are rounded before they are scored (the values the JSON gives, ``--param``
ready).
The cube map's texels themselves, the lookup fixed, are :mod:`compare.fit.texels`' (the texel ceiling).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import drjit as dr
import numpy as np

from envmap_core import methods as registry
from envmap_core.backend import backend, differentiable
from envmap_core.files import write_text
from envmap_core.methods import MethodError, MethodSpec
from envmap_core.methods import glossy
from envmap_core.methods.proxy import ProxyBox, format_vector, proxy_values
from envmap_core.prefilter import level_of_roughness
from envmap_core.render import Renderer
from envmap_core.scene import Display, Scene

from compare import pages
from compare.engine import plans
from compare.engine.run import render_reference, run_cases
from compare.engine.selection import ReportSettings, resized
from compare.errors import InputError
from compare.fit import page
from compare.fit.adam import adam_start, adam_step, cosine_rate
from compare.scoring import display as display_transform

__all__ = ["one_thread", "LOSS", "DISPLAY_FLOOR", "display_weights", "DIGITS", "SIGNIFICANT", "FRESNEL", "STEPS", "RATE",
           "THICKNESS_RATE", "KNOT_RATE", "OFFSET_RATE", "OFFSET_STEP", "AUTOMATIC", "CENTRAL_DIFFERENCES", "ProxyInputs",
           "ThicknessInputs", "OffsetInputs", "KnotInputs", "FITTABLE", "fittable", "fit_case", "FitPoint", "FitResult", "fit_method",
           "fit_document", "format_fit", "out_folder", "write_fit"]

LOSS = ("masked MSE of linear RGB (the reference's object mask) over the values the display shows (a value the "
        "display transform clips at the truth weighs 1e-3)")
DISPLAY_FLOOR = 1e-3    # the weight of a value the display does not show (clipped), of a shown one's
DIGITS = 5          # decimals of the fitted values (world units)
SIGNIFICANT = 5     # significant digits of a fitted thickness
FRESNEL = "exact"   # the renderer's default Fresnel mode: the variant fitted and scored
STEPS = 250         # Adam steps
RATE = 0.06         # Adam's first learning rate (per parameter: see the module docstring)
THICKNESS_RATE = 4.0    # a log thickness's learning rate, in units of RATE
OFFSET_RATE = 1.0       # a reference point offset's learning rate (bounding radii), in units of RATE
KNOT_RATE = 0.5         # a level knot's learning rate (levels over the last), in units of RATE
OFFSET_STEP = 0.02      # the central differences' half step of a reference point offset (bounding radii)
AUTOMATIC = "automatic differentiation (drjit, reverse mode through the renderer's frame)"
CENTRAL_DIFFERENCES = ("central differences (two renders per input, the probes captured anew each; no "
                       "gradient reaches the probes' capture)")


# ---------------------------------------------------------------------------- fittable inputs

@dataclass(frozen=True)
class ProxyInputs:
    """The proxy box of a box-projected lookup as the fit's vector ``x``, float64 [6]:
    ``(cx, cy, cz, ln hx, ln hy, ln hz)`` (world units)."""
    names: tuple[str, ...] = ("proxy_center", "proxy_half_size")
    groups: tuple[int, ...] = (0, 0, 0, 1, 1, 1)     # Adam's second-moment groups: the centre, the half sizes
    gradient_rule: str = AUTOMATIC

    def start(self, method: MethodSpec, scene: Scene) -> np.ndarray:
        """``x`` of the configured parameters (``"environment"``: the environment's box)."""
        values = proxy_values(method.param_dict(), scene.environment)
        if values is None:
            env = scene.environment
            values = (tuple(env.center), (env.half_size,) * 3)
        center, half = values
        return np.concatenate([np.asarray(center, np.float64), np.log(np.asarray(half, np.float64))])

    def values(self, x: np.ndarray) -> dict[str, list[float]]:
        """The parameters' numbers at ``x``, rounded to :data:`DIGITS` decimals."""
        return {"proxy_center": [round(float(v), DIGITS) for v in x[:3]],
                "proxy_half_size": [round(float(v), DIGITS) for v in np.exp(x[3:])]}

    def params(self, x: np.ndarray, *, exact: bool = False) -> dict[str, str]:
        """The parameters' values at ``x`` (rounded, or ``exact``: as the fit renders them)."""
        if exact:
            return {"proxy_center": format_vector(x[:3]), "proxy_half_size": format_vector(np.exp(x[3:]))}
        return {name: format_vector(values) for name, values in self.values(x).items()}

    def leaves(self, state) -> tuple:
        """The device arrays of the method's prepared state that ``x`` sets: (centre, half sizes)."""
        proxy = getattr(state, "proxy", None)
        if not isinstance(proxy, ProxyBox):
            raise TypeError("the method's prepared state holds no proxy box")
        return proxy.center, proxy.half_size

    def gradient(self, x: np.ndarray, grads) -> np.ndarray:
        """d loss / d x from the gradients of :meth:`leaves` (the chain rule through ``h = exp(ln h)``)."""
        center, half = (np.asarray(np.array(g), np.float64).reshape(3) for g in grads)
        return np.concatenate([center, half * np.exp(x[3:])])

    def rates(self, x0: np.ndarray, rate: float) -> np.ndarray:
        """Each parameter's first learning rate: the centre's in world units (``rate`` times the mean
        starting half size), the log half sizes' ``rate``."""
        scale = float(np.mean(np.exp(x0[3:])))
        return np.concatenate([np.full(3, rate * scale), np.full(3, rate)])


@dataclass(frozen=True)
class ThicknessInputs:
    """A two-interface model's ``thickness`` as the fit's vector ``x``, float64 [1]: ``(ln thickness,)``
    (world units). Its methods' interface is :class:`ProxyInputs`'."""
    names: tuple[str, ...] = ("thickness",)
    groups: tuple[int, ...] = (0,)
    gradient_rule: str = AUTOMATIC

    def start(self, method: MethodSpec, scene: Scene) -> np.ndarray:
        """``x`` of the configured thickness (which must be given: > 0)."""
        thickness = float(method.param_dict()["thickness"])
        if thickness <= 0:
            raise MethodError(f"thickness: the fit starts from a given thickness (> 0), got {thickness!r}")
        return np.array([math.log(thickness)])

    def values(self, x: np.ndarray) -> dict[str, list[float]]:
        """The thickness at ``x``, rounded to :data:`SIGNIFICANT` significant digits."""
        return {"thickness": [float(f"{math.exp(float(x[0])):.{SIGNIFICANT}g}")]}

    def params(self, x: np.ndarray, *, exact: bool = False) -> dict[str, str]:
        """The parameter's value at ``x`` (rounded, or ``exact``: as the fit renders it)."""
        value = math.exp(float(x[0])) if exact else self.values(x)["thickness"][0]
        return {"thickness": repr(float(value))}

    def leaves(self, state) -> tuple:
        """The device array of the method's prepared state that ``x`` sets: the given thickness."""
        thickness = getattr(state, "thickness", None)
        if thickness is None:
            raise TypeError("the method's prepared state holds no given thickness")
        return (thickness,)

    def gradient(self, x: np.ndarray, grads) -> np.ndarray:
        """d loss / d x (the chain rule through ``t = exp(ln t)``)."""
        return np.array([float(np.asarray(np.array(grads[0]), np.float64).reshape(-1)[0]) * math.exp(float(x[0]))])

    def rates(self, x0: np.ndarray, rate: float) -> np.ndarray:
        """The first learning rate of the log thickness: :data:`THICKNESS_RATE` times ``rate``."""
        return np.array([THICKNESS_RATE * rate])


@dataclass(frozen=True)
class OffsetInputs:
    """``distance_map``'s reference point as the fit's vector ``x``, float64 [3]: ``(offset_x, offset_y,
    offset_z)``, the point's offset from each probed object's bounding-box centre in bounding radii
    (:func:`envmap_core.methods.distance.reference_point`). No gradient reaches it through the frame (the
    probes are captured and read back in ``prepare``): its gradient is :data:`CENTRAL_DIFFERENCES`'
    (:func:`_descend_by_differences`)."""
    names: tuple[str, ...] = ("offset_x", "offset_y", "offset_z")
    groups: tuple[int, ...] = (0, 0, 0)
    gradient_rule: str = CENTRAL_DIFFERENCES
    step: float = OFFSET_STEP

    def start(self, method: MethodSpec, scene: Scene) -> np.ndarray:
        """``x`` of the configured offsets."""
        params = method.param_dict()
        return np.array([float(params[name]) for name in self.names])

    def values(self, x: np.ndarray) -> dict[str, list[float]]:
        """The offsets at ``x``, rounded to :data:`DIGITS` decimals (bounding radii)."""
        return {name: [round(float(v), DIGITS)] for name, v in zip(self.names, x)}

    def params(self, x: np.ndarray, *, exact: bool = False) -> dict[str, str]:
        """The parameters' values at ``x`` (rounded, or ``exact``: as the fit renders them)."""
        return {name: repr(float(v) if exact else round(float(v), DIGITS)) for name, v in zip(self.names, x)}

    def bounds(self, method: MethodSpec) -> tuple[np.ndarray, np.ndarray]:
        """The offsets' declared ranges (each Param's minimum and maximum): the descent stays inside."""
        declared = {p.name: p for p in method.method.params}
        return (np.array([declared[name].minimum for name in self.names], np.float64),
                np.array([declared[name].maximum for name in self.names], np.float64))

    def rates(self, x0: np.ndarray, rate: float) -> np.ndarray:
        """The first learning rate of each offset: :data:`OFFSET_RATE` times ``rate`` (bounding radii)."""
        return np.full(3, OFFSET_RATE * rate)


@dataclass(frozen=True)
class KnotInputs:
    """``glossy``'s roughness -> level mapping as free knots (:data:`envmap_core.methods.glossy.KNOTS`): the
    fit's vector ``x``, float64 [5], the level read over the last at roughness 0, 0.25, 0.5, 0.75, 1. A
    configured named mapping (``filament``, ...) starts from its own knots (its level at those roughnesses),
    on the ``knots`` mapping's chain (``linear``'s bake): the configuration is then a candidate of its own."""
    names: tuple[str, ...] = ("mapping", "level_knots")
    groups: tuple[int, ...] = (0, 0, 0, 0, 0)
    gradient_rule: str = AUTOMATIC

    def start(self, method: MethodSpec, scene: Scene) -> np.ndarray:
        """``x`` of the configured knots, or of the configured mapping's level at the knots' roughness."""
        params = method.param_dict()
        if params["mapping"] == glossy.KNOTS:
            return np.array(glossy.parse_knots(params["level_knots"]), np.float64)
        return np.array([level_of_roughness(r, 1.0, params["mapping"]) for r in glossy.KNOT_ROUGHNESS], np.float64)

    def values(self, x: np.ndarray) -> dict[str, list[float]]:
        """The knots at ``x``, rounded to :data:`DIGITS` decimals."""
        return {"level_knots": [round(float(v), DIGITS) for v in x]}

    def params(self, x: np.ndarray, *, exact: bool = False) -> dict[str, str]:
        """The parameters' values at ``x`` (rounded, or ``exact``: as the fit renders them)."""
        return {"mapping": glossy.KNOTS, "level_knots": format_vector(x if exact else self.values(x)["level_knots"])}

    def leaves(self, state) -> tuple:
        """The device array of the method's prepared state that ``x`` sets: the knots."""
        knots = getattr(state, "knots", None)
        if knots is None:
            raise TypeError("the method's prepared state holds no knots")
        return (knots,)

    def gradient(self, x: np.ndarray, grads) -> np.ndarray:
        """d loss / d x: the knots' own gradient."""
        return np.asarray(np.array(grads[0]), np.float64).reshape(-1)

    def rates(self, x0: np.ndarray, rate: float) -> np.ndarray:
        """Each knot's first learning rate: :data:`KNOT_RATE` times ``rate`` (levels over the last)."""
        return np.full(len(x0), KNOT_RATE * rate)

    def project(self, x: np.ndarray) -> np.ndarray:
        """``x`` made a valid mapping after a step: clipped to [0, 1], then non-decreasing (a running maximum)."""
        return np.maximum.accumulate(np.clip(x, 0.0, 1.0))


PROXY = ProxyInputs()
THICKNESS = ThicknessInputs()
OFFSET = OffsetInputs()
KNOT = KnotInputs()

#: The methods the fit knows the inputs of.
FITTABLE = {"box_projected": PROXY, "glossy_box": PROXY, "refract_thin": THICKNESS, "distance_map": OFFSET,
            "glossy": KNOT}


def fittable(method: MethodSpec) -> ProxyInputs | ThicknessInputs | OffsetInputs | KnotInputs:
    """The fittable inputs of ``method``; InputError for a method the fit does not know."""
    if method.name not in FITTABLE:
        raise InputError(f"fit: --method {method.name}: no fittable inputs (the fit knows "
                         f"{', '.join(FITTABLE)})")
    return FITTABLE[method.name]


# ---------------------------------------------------------------------------- results

@dataclass(frozen=True)
class FitPoint:
    """A method's parameters at one end of the fit and its scores there.

    method : the MethodSpec scored; values : the fitted inputs' numbers (``{"proxy_center": [x, y, z],
    ...}``); scores : :func:`compare.scoring.metrics.score`'s dict (``psnr_masked``, ...); error :
    the case's one-line error where it failed, else None; image : its linear render, float32 [H, W, 3],
    and flip : its FLIP error map, float32 [H, W] (the page's; None where the case failed).
    """
    method: MethodSpec
    values: dict[str, list[float]]
    scores: dict[str, float]
    error: str | None = None
    image: np.ndarray | None = dataclasses.field(default=None, compare=False, repr=False)
    flip: np.ndarray | None = dataclasses.field(default=None, compare=False, repr=False)

    def to_dict(self, names) -> dict[str, Any]:
        params = self.method.param_dict()
        return {"label": self.method.label, "params": {name: params[name] for name in names},
                "values": self.values, "scores": self.scores, "error": self.error}


@dataclass(frozen=True)
class FitResult:
    """A fit: the method as configured (``before``), as fitted (``after``) and at its defaults
    (``default``, None where it was configured so), the loss per step (float, :data:`LOSS`), the
    reference's identity (``reference``: its info), the settings, the fit's seconds and the truth the
    points were scored against (``truth``, linear float32 [H, W, 3], and the scene's ``display``: the page's)."""
    scene: str
    names: tuple[str, ...]
    before: FitPoint
    after: FitPoint
    default: FitPoint | None
    losses: tuple[float, ...]
    reference: dict[str, Any]
    settings: dict[str, Any]
    seconds: float
    truth: np.ndarray | None = dataclasses.field(default=None, compare=False, repr=False)
    display: Display | None = None


# ---------------------------------------------------------------------------- the fit

def fit_case(scene: Scene, method: MethodSpec, settings: ReportSettings):
    """The untimed case of ``method`` on ``scene`` (already resized) at ``settings`` with the fitted Fresnel
    mode (:data:`FRESNEL`, or None for a scene without glass), as the report plans it
    (:func:`compare.engine.plans.method_cases`); None where the method does not render the scene."""
    scored = dataclasses.replace(settings, methods=(method,), frames=0)
    return next((c for c in plans.method_cases([scene], scored) if c.fresnel in (None, FRESNEL)), None)


def _check_options(steps, rate) -> None:
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise InputError(f"fit: --steps: expected an integer >= 0, got {steps!r}")
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate <= 0:
        raise InputError(f"fit: --rate: expected a positive finite number, got {rate!r}")


def display_weights(truth: np.ndarray, mask: np.ndarray, display=None) -> np.ndarray:
    """Each pixel value's weight in the fits' loss (:data:`LOSS`).

    Parameters
    ----------
    truth : np.ndarray, float [H, W, 3]
        Linear RGB.
    mask : np.ndarray, bool [H, W]
        The pixels the loss counts.
    display : envmap_core.scene.Display, optional
        The scene's display transform (:func:`compare.scoring.display.display_image`; None: its default).

    Returns
    -------
    np.ndarray, float64 [H W, 3]
        1 for a masked value the display shows (the displayed value's slope at the truth, a central
        difference of the transform with step ``1e-3 + 1e-2 |t|``, above a millionth of the largest
        slope), :data:`DISPLAY_FLOOR` where the transform is flat there (clipped), 0 outside the mask.
    """
    t = np.asarray(truth, np.float64).reshape(-1, 3)
    step = 1e-3 + 1e-2 * np.abs(t)
    slope = np.empty_like(t)
    for k in range(3):
        plus, minus = t.copy(), t.copy()
        plus[:, k] += step[:, k]
        minus[:, k] -= step[:, k]
        shown = [display_transform.display_image(v[None], display)[0, :, k].astype(np.float64) for v in (plus, minus)]
        slope[:, k] = (shown[0] - shown[1]) / (2 * step[:, k])
    inside = np.asarray(mask, bool).reshape(-1)
    weight = np.zeros_like(t)
    if inside.any():
        shows = np.abs(slope[inside]) > 1e-6 * float(np.abs(slope[inside]).max())
        weight[inside] = np.where(shows, 1.0, DISPLAY_FLOOR)
    return weight


def _device_truth(truth: np.ndarray, weights: np.ndarray):
    """The truth and the loss's weights (:func:`display_weights`), B.Array3f over the pixels, row-major."""
    B = backend()
    rgb = np.ascontiguousarray(truth.reshape(-1, 3).astype(np.float32))
    w = np.ascontiguousarray(np.asarray(weights).reshape(-1, 3).astype(np.float32))
    return (B.Array3f(*(B.Float(rgb[:, k].copy()) for k in range(3))),
            B.Array3f(*(B.Float(w[:, k].copy()) for k in range(3))))


@contextlib.contextmanager
def one_thread():
    """drjit's LLVM backend on one thread inside the block (its thread count restored after): a
    backward pass then sums its gradients in one order, and a fit repeats bit for bit."""
    before = dr.thread_count()
    dr.set_thread_count(1)
    try:
        yield
    finally:
        dr.set_thread_count(before)


def _descend_by_differences(scene: Scene, method: MethodSpec, inputs: OffsetInputs, truth: np.ndarray,
                            mask: np.ndarray, ss: int, steps: int, rate: float,
                            progress: Callable[[int, float], None] | None):
    """:func:`_descend` for inputs no gradient reaches: Adam on the central differences of the loss, ``(L(x + h
    e_k) - L(x - h e_k)) / 2 h`` with ``h = inputs.step``, each a plain frame (its probes captured anew:
    ``1 + 2 len(x)`` frames a step, on a renderer of its own, whose captures go with it), ``x`` kept inside
    the inputs' declared ranges. The same (x, losses) as :func:`_descend`."""
    x = inputs.start(method, scene)
    rates, groups = inputs.rates(x, rate), inputs.groups
    low, high = inputs.bounds(method)
    state = adam_start(len(x))
    count = 3.0 * float(mask.sum())
    weight = display_weights(truth, mask, scene.display)
    truth_rgb = np.asarray(truth, np.float64).reshape(-1, 3)

    def loss_of(renderer, spec):
        image = renderer.render(spec, ss=ss, fresnel=FRESNEL).image
        return float(np.sum(weight * np.square(np.asarray(image, np.float64).reshape(-1, 3) - truth_rgb)) / count)

    def spec_at(point):
        return registry.spec(method, inputs.params(point, exact=True))

    losses, best = [], (math.inf, x)
    if spec_at(x) != method:
        best = (loss_of(Renderer(scene), method), None)
    for step in range(steps):
        renderer = Renderer(scene)
        losses.append(loss_of(renderer, spec_at(x)))
        best = min(best, (losses[-1], x), key=lambda pair: pair[0])
        steps_k = np.eye(len(x)) * inputs.step
        gradient = np.array([(loss_of(renderer, spec_at(x + e)) - loss_of(renderer, spec_at(x - e))) / (2 * inputs.step)
                             for e in steps_k])
        x, state = adam_step(x, gradient, state, rates * cosine_rate(step, steps), groups=groups)
        x = np.clip(x, low, high)
        if progress is not None:
            progress(step, losses[-1])
    return best[1], losses


def _descend(scene: Scene, method: MethodSpec, inputs: ProxyInputs | ThicknessInputs | OffsetInputs,
             truth: np.ndarray, mask: np.ndarray, ss: int, steps: int, rate: float,
             progress: Callable[[int, float], None] | None):
    """Adam on ``inputs`` of ``method``: (the x of the lowest loss met, None where that is the configuration
    itself; the loss at each step)."""
    if inputs.gradient_rule == CENTRAL_DIFFERENCES:
        return _descend_by_differences(scene, method, inputs, truth, mask, ss, steps, rate, progress)
    x = inputs.start(method, scene)
    rates, groups = inputs.rates(x, rate), inputs.groups
    state = adam_start(len(x))
    count = 3.0 * float(mask.sum())
    losses, best = [], (math.inf, x)
    with differentiable(), one_thread():
        renderer = Renderer(scene)
        truth_dr, weight = _device_truth(truth, display_weights(truth, mask, scene.display))

        def loss_of(spec):
            image, _ = renderer.render_arrays(spec, ss=ss, fresnel=FRESNEL)
            return dr.sum(dr.sum(weight * dr.square(image - truth_dr))) / count

        if registry.spec(method, inputs.params(x, exact=True)) != method:
            # the start is not the configuration (a distant environment's "environment" proxy is the lookup at
            # infinity, the start its box): the configuration is a candidate of its own, met first
            best = (float(dr.detach(loss_of(method))[0]), None)
        for step in range(steps):
            current = registry.spec(method, inputs.params(x, exact=True))
            leaves = inputs.leaves(renderer.prepared(current))
            dr.enable_grad(*leaves)
            loss = loss_of(current)
            dr.backward(loss, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)    # an input the image ignores
            gradient = inputs.gradient(x, [dr.grad(leaf) for leaf in leaves])
            dr.disable_grad(*leaves)
            losses.append(float(dr.detach(loss)[0]))
            best = min(best, (losses[-1], x), key=lambda pair: pair[0])
            x, state = adam_step(x, gradient, state, rates * cosine_rate(step, steps), groups=groups)
            if hasattr(inputs, "project"):          # inputs with constraints (the knots' order)
                x = inputs.project(x)
            if progress is not None:
                progress(step, losses[-1])
    return best[1], losses


def fit_method(scene: Scene, method: MethodSpec, settings: ReportSettings, *, steps: int = STEPS,
               rate: float = RATE, use_cache: bool = True, cache_dir: str | os.PathLike | None = None,
               case_cache: bool = False, descent: ReportSettings | None = None,
               progress: Callable[[int, float], None] | None = None) -> FitResult:
    """Fit ``method``'s inputs (:data:`FITTABLE`) on ``scene`` to its truth at ``settings``.

    Parameters
    ----------
    scene : Scene
        The scene (resized to ``settings.width`` here).
    method : MethodSpec
        The method as configured: the fit starts from its parameters.
    settings : ReportSettings
        The report's settings (:data:`~compare.engine.selection.QUICK` or ``FULL``): the width, the
        sub-pixel grid and the reference the method is fitted to and scored against.
    steps : int
        Adam steps (0: score the configuration only).
    rate : float
        The first learning rate (:meth:`ProxyInputs.rates`); the schedule decays it
        (:func:`compare.fit.adam.cosine_rate`).
    use_cache, cache_dir, case_cache
        The ground-truth cache and the case cache (:func:`compare.engine.run.run_cases`).
    descent : ReportSettings, optional
        The settings the descent renders at and fits to (default ``settings``; the report's full fits
        descend at the quick width and grid, a sixteenth of the samples); the scores are at ``settings``.
    progress : callable, optional
        Called with (step, loss) after each step.

    Returns
    -------
    FitResult

    Raises
    ------
    InputError
        A method without fittable inputs, a bad parameter value, ``steps`` or ``rate``, or a method
        that does not render the scene (one line).
    """
    inputs = fittable(method)
    _check_options(steps, rate)
    scene = resized(scene, settings.width)
    try:
        inputs.start(method, scene)
    except MethodError as error:
        raise InputError(f"fit: {method.name}: {error}") from None
    started = time.perf_counter()
    scored = dataclasses.replace(settings, methods=(method,), frames=0)
    descent = settings if descent is None else descent
    fitted_scene = resized(scene, descent.width)
    case = fit_case(fitted_scene, method, descent)
    if case is None:
        raise InputError(f"fit: {method.name} does not render {scene.name}")
    truth, mask, info = render_reference(case.reference, use_cache=use_cache, cache_dir=cache_dir)
    x0 = inputs.start(method, scene)
    x, losses = _descend(fitted_scene, method, inputs, truth, mask, case.ss, steps, rate, progress)
    fitted, x = (method, x0) if x is None else (registry.spec(method, inputs.params(x)), x)
    default = registry.spec(method.name, {k: v for k, v in method.param_dict().items() if k not in inputs.names})
    points = {"before": (method, x0), "after": (fitted, x), "default": (default, inputs.start(default, scene))}
    if default == method:
        del points["default"]
    specs = tuple(dict.fromkeys(spec for spec, _ in points.values()))
    cases = [c for c in plans.method_cases([scene], dataclasses.replace(scored, methods=specs), flip_map=True)
             if c.fresnel in (None, FRESNEL)]
    results = {c.method: r for c, r in zip(cases, run_cases(cases, use_cache=use_cache, cache_dir=cache_dir,
                                                            case_cache=case_cache))}
    made = {name: FitPoint(spec, inputs.values(values), dict(results[spec].scores), results[spec].error,
                           results[spec].image, results[spec].flip)
            for name, (spec, values) in points.items()}
    truth_scored = next((r.reference_image for r in results.values() if r.reference_image is not None), None)
    fit_settings = {"quick": settings.quick, "width": scene.camera.resolution[0], "ss": settings.ss,
                    "descent": {"width": fitted_scene.camera.resolution[0], "ss": case.ss}, "fresnel": FRESNEL,
                    "steps": steps, "rate": rate, "loss": LOSS, "gradient": inputs.gradient_rule,
                    "optimizer": "adam (one second moment per group: " + _GROUPS[inputs.names] + "), cosine "
                                 "schedule to 2% of the rate, the lowest loss's x"}
    return FitResult(scene.name, inputs.names, made["before"], made["after"], made.get("default"), tuple(losses),
                     {k: v for k, v in info.items() if k != "hdr_flip_exposures"}, fit_settings,
                     time.perf_counter() - started, truth_scored, scene.display)


_GROUPS = {PROXY.names: "the centre, the half sizes", THICKNESS.names: "the thickness",
           OFFSET.names: "the reference point's offsets", KNOT.names: "the level knots"}


# ---------------------------------------------------------------------------- output

def fit_document(result: FitResult) -> dict[str, Any]:
    """The fit as JSON-ready data (NaN and infinities as None): ``scene``, ``method``, ``settings``,
    ``before``, ``after`` and ``default`` (each ``label``, ``params``, ``values``, ``scores``, ``error``),
    ``losses`` (per step), ``reference`` and ``seconds``."""
    names = result.names
    return pages.json_safe({
        "scene": result.scene, "method": result.before.method.name, "settings": result.settings,
        "before": result.before.to_dict(names), "after": result.after.to_dict(names),
        "default": None if result.default is None else result.default.to_dict(names),
        "losses": list(result.losses), "reference": result.reference, "seconds": result.seconds})


def out_folder(out_dir: str | os.PathLike) -> Path:
    """``--out DIR`` made if missing (InputError, one line, where it cannot be)."""
    folder = Path(out_dir)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InputError(f"fit: --out {out_dir}: cannot make the folder ({error.strerror})") from None
    return folder


def write_fit(result: FitResult, out_dir: str | os.PathLike) -> Path:
    """Write the fit's page (:func:`compare.fit.page.write_fit_page`: its images, then ``index.html``; where
    the result holds its images) and :func:`fit_document` to ``out_dir/fit.json``, last, every file
    atomically (the folder made); the JSON's path back."""
    folder = out_folder(out_dir)
    document = fit_document(result)
    if result.truth is not None:
        points = {name: point for name, point in (("before", result.before), ("after", result.after),
                                                   ("default", result.default)) if point is not None}
        page.write_fit_page(folder, document, result.truth, {name: (p.image, p.flip) for name, p in points.items()},
                            display=result.display)
    path = folder / "fit.json"
    write_text(path, json.dumps(document, indent=2, allow_nan=False) + "\n")
    return path


def format_fit(result: FitResult) -> str:
    """One line: the masked PSNR before and after (and at the defaults), each fitted input before -> after."""
    def db(point):
        value = point.scores.get("psnr_masked", math.nan)
        return "failed" if point.error else f"{value:.2f}"

    settings = result.settings
    line = (f"fit: {result.before.method.name} on {result.scene} ({'QUICK' if settings['quick'] else 'FULL'}, "
            f"{settings['steps']} steps, {result.seconds:.1f} s): masked PSNR {db(result.before)} -> "
            f"{db(result.after)} dB" + (f" (defaults {db(result.default)})" if result.default else ""))
    before, after = result.before.method.param_dict(), result.after.method.param_dict()
    return line + "".join(f"; {name} {before[name]} -> {after[name]}" for name in result.names)
