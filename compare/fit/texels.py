"""The texel ceiling: a method's cube map fitted texel by texel to the truth, its lookup fixed, scored
from a camera the fit did not use.

What it measures
----------------
A cube-map method looks one cube map up once per sample, in the direction its rule chooses. Fit the
map's texels themselves to the truth, the rule fixed, and the score is the best that any single cube
map can do with this method on this scene: what stays is the representation's error (a lookup per
sample, at infinity or in a box, where the truth has parallax), what goes was the content's (the
map the scene file gives). ``per_pixel_eye`` on ``flat_mirror`` cannot be ``box_projected``: one
map at infinity cannot hold what a box shows from every point of the mirror.

The held-out view
-----------------
The map has ``6 N^2`` texels per channel (393 216 at N = 256) against a training view's few thousand
masked pixels, and on a mirror each pixel looks up its own direction: an unregularised fit paints
the training image into the map. Measured on ``flat_mirror`` with ``per_pixel_eye`` at the quick
settings (Adam, 60 steps, no prior): 14.0 -> 42.1 dB on the training view, a map that no other camera
sees so (19.1 dB from the held-out one). The fit therefore sees the scene's own camera (the
*training view*) and is scored from a *held-out view*: the camera orbited :data:`HELD_OUT_DEG`
degrees about the vertical axis through its target (the camera's ``up``, right-handed: seen from
above, counter-clockwise), the target kept (:func:`held_out_view`). Both are scored against the truth
rendered at that camera, as the report scores a method (:func:`compare.engine.plans.method_cases`,
:func:`compare.engine.plans.image_case`). The held-out score counts only what a map learned from one
view holds for another; the training score beside it shows how much was memorised. The held-out
view must keep the object: its object mask at least :data:`MIN_HELD_OUT_COVERAGE` of the training
view's (else InputError).

The fit
-------
With the lookup fixed each pixel is a fixed blend of texels (the bilinear weights of the directions
its samples look up, times its material's weights), so the image is affine in the texels, ``A x + b``,
and the loss plus the prior below is a quadratic. The loss is the proxy fit's (:data:`compare.fit.fit.LOSS`):
the masked squared error of linear RGB over the values the scene's display shows, a value where the
display transform is flat at the truth (a highlight clipped white) weighing
:data:`~compare.fit.fit.DISPLAY_FLOOR` (:func:`compare.fit.fit.display_weights`). The texel fit sets
every value the image shows, and plain linear MSE lets the highlights rule it: on
sphere_distant (a sun in a distant sky, 53.9 dB as configured) a linear fit scored 30.5 dB on its own
training view, chasing the reflection of a sun displayed white either way; over the shown values,
58.7 dB. (Weighting each value by the square of the display's slope instead, the displayed image's
squared error linearised at the truth, stalls on LDR scenes: flat_mirror per_pixel_eye, held-out,
15.6 dB against 19.0 dB in 20 iterations, its weights spread over two decades.) Conjugate gradients
(Hestenes and Stiefel 1952) on its normal equations minimise it in the fewest renders: each iteration
renders the search direction once and back-propagates it once (drjit's reverse mode through the
renderer's own frame gives ``A^T W A p``), with no learning rate to
tune and a loss that only goes down (an Adam fit on a Monte-Carlo estimate, Mitsuba 3 issue #420,
rises again after a few hundred iterations). The result is the map of the lowest loss met, the
environment's own included. The texels are not constrained to be positive: the
ceiling is over every cube map, the physical ones among them (``negative_texels`` counts the others).

The smoothness prior
--------------------
:data:`SMOOTHNESS` times ``sum |d_a - d_b|^2`` over the pairs of neighbouring texels (:func:`texel_pairs`:
right and lower neighbours within each face, and across each of the cube's 12 seams a face's edge
texel and the neighbour face's, as the seamless filter pairs them, :func:`envmap_core.cubemap.padding_taps`),
where ``d = x - x_environment`` is the fit's *correction* of the environment's map, divided like the
squared error by the number of masked pixel values: the weight of one pair's squared difference
against one pixel's squared error. A correction that must be smooth cannot paint single pixels into
the map. The prior is on the correction, not the texels: a prior on the texels blurs the room's own
detail (``box_projected`` on ``flat_mirror``, exact at 85.3 dB, fell to 30.9 dB under it), where the
correction's is 0 at the start, so that the fit never ends worse than it began (in its loss, on the
training view).
The weight was chosen on the held-out scores of four LDR cases at the quick settings, 20 iterations,
weights 0.03 / 0.3 / 3 (the held-out view as configured in brackets): flat_mirror per_pixel_eye
19.26 / 18.97 / 16.94 (14.29), teapot_mirror per_pixel_eye 13.29 / 13.96 / 14.32 (13.32),
teapot_mirror box_projected 20.16 / 20.56 / 20.42 (20.03), room_furniture box_projected
29.44 / 29.25 / 28.35 (26.43) dB.

Methods
-------
:data:`TEXEL_METHODS`: those whose every lookup reads the environment's cube map itself (not a
prefiltered chain, nor a probe captured in the scene).

References
----------
M. R. Hestenes, E. Stiefel, "Methods of Conjugate Gradients for Solving Linear Systems", J. Res. NBS 49
(1952): the method applied to the normal equations (CGLS).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import drjit as dr
import numpy as np
from scipy import sparse

from envmap_core import methods as registry
from envmap_core.backend import backend, differentiable
from envmap_core.cubemap import CubeMap, bilinear_dr, direction_to_face_uv_dr
from envmap_core.cubemap import padding_taps as cubemap_padding_taps
from envmap_core.environment import environment_cubemap
from envmap_core.files import write_text
from envmap_core.image_io import write_image
from envmap_core.methods import MethodError, MethodSpec
from envmap_core.render import Renderer
from envmap_core.scene import Display, Scene, SceneError, with_overrides

from compare import pages
from compare.engine import plans
from compare.engine.run import render_reference, run_cases
from compare.engine.selection import ReportSettings, resized
from compare.errors import InputError
from compare.fit import page
from compare.fit.fit import FRESNEL, LOSS, display_weights, fit_case, one_thread, out_folder

__all__ = ["TEXEL_METHODS", "HELD_OUT_DEG", "MIN_HELD_OUT_COVERAGE", "SMOOTHNESS", "TEXEL_STEPS", "SOLVER",
           "held_out_view", "texel_pairs", "padding_taps",
           "pad_faces_dr", "difference_energy", "TexelCeiling", "solve_texels", "fit_texels", "texel_document", "format_texels", "write_texels"]

#: The methods whose every lookup reads the environment's cube map itself.
TEXEL_METHODS = ("constant_eye", "per_pixel_eye", "box_projected")
HELD_OUT_DEG = 8.0              # the held-out camera: orbited this far about the vertical through its target
MIN_HELD_OUT_COVERAGE = 0.5     # its object mask, at least this fraction of the training view's
SMOOTHNESS = 0.3                # the prior's weight (module docstring)
TEXEL_STEPS = 20                # conjugate-gradient iterations (one render and one backward pass each)
SOLVER = ("conjugate gradients on the normal equations (CGLS), from the environment's map, the lowest "
          "loss's map")


# ---------------------------------------------------------------------------- the held-out view

def held_out_view(scene: Scene, degrees: float = HELD_OUT_DEG) -> Scene:
    """``scene`` seen from its camera orbited ``degrees`` about the axis through the camera's target along
    its ``up`` (right-handed), the target, up, field of view and resolution kept.

    Raises
    ------
    InputError
        Where the orbited camera is no valid camera (one line naming the scene).
    """
    camera = scene.camera
    axis = np.asarray(camera.up, np.float64)
    axis /= np.linalg.norm(axis)
    target = np.asarray(camera.target, np.float64)
    arm = np.asarray(camera.origin, np.float64) - target
    angle = math.radians(degrees)
    # Rodrigues' rotation of the arm from the target to the eye
    turned = (arm * math.cos(angle) + np.cross(axis, arm) * math.sin(angle)
              + axis * float(axis @ arm) * (1.0 - math.cos(angle)))
    try:
        return with_overrides(scene, {"camera.origin": [float(v) for v in target + turned]})
    except SceneError as error:
        raise InputError(f"texels: {scene.name}: the held-out camera: {error}") from None


# ---------------------------------------------------------------------------- the cube map's texels

def _index_limit(face_size: int) -> None:
    """The fit's size limit: fewer than 2^24 texels per channel (the host copies, the prior's sparse
    Laplacian and the device's gather indices grow with them)."""
    if 6 * face_size * face_size >= 2 ** 24:
        raise InputError(f"texels: face_size {face_size}: too large for the texel fit (at most 1672)")


def padding_taps(face_size: int) -> np.ndarray:
    """The cube map's seamless padding as taps (:func:`envmap_core.cubemap.padding_taps`: int64
    [6, N+2, N+2, 3], indices into the faces raveled over (face, row, column), a padded texel the mean
    of its 3), for a map the fit can index (InputError for ``6 N^2 >= 2^24`` texels)."""
    n = int(face_size)
    _index_limit(n)
    return cubemap_padding_taps(n)


def pad_faces_dr(faces, face_size: int):
    """The padded faces (:func:`padding_taps`) of RGB ``faces`` (B.Float ``[6, N, N, 3]`` raveled) on drjit
    arrays: B.Float ``[6, N+2, N+2, 3]`` raveled, differentiable (inside
    :func:`envmap_core.backend.differentiable` a loss of a lookup reaches the faces)."""
    B = backend()
    taps = padding_taps(face_size).reshape(-1, 3)
    channel = np.arange(3, dtype=np.int64)
    total = 0
    for k in range(3):
        index = (taps[:, k, None] * 3 + channel[None, :]).ravel().astype(np.uint32)
        total = total + dr.gather(B.Float, faces, B.UInt32(index))
    return total * (1.0 / 3.0)


@functools.cache
def texel_pairs(face_size: int) -> np.ndarray:
    """The pairs of neighbouring texels the smoothness prior couples: int64 [P, 2], indices into the faces
    raveled over (face, row, column), each pair once (smaller index first).

    Within each face every texel and its right and lower neighbour, ``12 N (N - 1)`` pairs; across
    the cube's 12 seams, each edge texel of a face and the texel of the neighbouring face that the
    seamless padding puts beside it (:func:`padding_taps`), ``12 N`` pairs.
    """
    n = int(face_size)
    index = np.arange(6 * n * n, dtype=np.int64).reshape(6, n, n)
    within = [np.stack([index[:, :, :-1].ravel(), index[:, :, 1:].ravel()], axis=1),
              np.stack([index[:, :-1, :].ravel(), index[:, 1:, :].ravel()], axis=1)]
    border = padding_taps(n)[..., 0]
    edges = [(index[:, 0, :], border[:, 0, 1:-1]), (index[:, -1, :], border[:, -1, 1:-1]),
             (index[:, :, 0], border[:, 1:-1, 0]), (index[:, :, -1], border[:, 1:-1, -1])]
    seams = np.concatenate([np.stack([edge.ravel(), neighbour.ravel()], axis=1) for edge, neighbour in edges])
    seams = np.unique(np.sort(seams, axis=1), axis=0)
    pairs = np.concatenate(within + [seams])
    pairs.flags.writeable = False
    return pairs


@functools.cache
def _laplacian(face_size: int) -> sparse.csr_matrix:
    """``D^T D`` (float64 [T, T] sparse, T = 6 N^2), D the difference of each pair of :func:`texel_pairs`:
    the graph Laplacian of the texels' neighbourhood."""
    pairs = texel_pairs(face_size)
    rows = np.arange(len(pairs))
    difference = sparse.csr_matrix((np.r_[np.ones(len(pairs)), -np.ones(len(pairs))],
                                    (np.r_[rows, rows], np.r_[pairs[:, 0], pairs[:, 1]])),
                                   shape=(len(pairs), 6 * face_size * face_size))
    return (difference.T @ difference).tocsr()


def difference_energy(values: np.ndarray, face_size: int) -> tuple[float, np.ndarray]:
    """``sum |v_a - v_b|^2`` over the pairs of :func:`texel_pairs` of ``values`` (float64 [6 N N, C], the
    texels raveled over (face, row, column)) and ``D^T D v``, half its gradient (float64 [6 N N, C])."""
    half = _laplacian(int(face_size)) @ values
    return float(np.sum(values * half)), half


class _FittedCubeMap:
    """The cube map the fit renders: the renderer's environment lookup (``sample_dr``) on padded faces
    made on the device from the texels being fitted (``texture``, set before each frame)."""

    def __init__(self, face_size: int):
        self.face_size = face_size
        self.channels = 3
        self.texture = None

    def sample_dr(self, d, filter: str = "bilinear"):
        face, u, v = direction_to_face_uv_dr(d)
        return backend().Array3f(*bilinear_dr(self.texture, face, u, v, self.face_size, 3))


# ---------------------------------------------------------------------------- results

@dataclass(frozen=True, eq=False)
class TexelCeiling:
    """A texel fit and its scores.

    method : the MethodSpec (its rule, fixed); scores : ``{"training": {...}, "held_out": {...}}``, each
    ``{"configured": scores, "texels": scores}`` (:func:`compare.scoring.metrics.score`'s dicts);
    errors : the one-line errors of cases that failed; losses : the loss at the start and after each
    iteration; faces : the fitted map, float32 [6, N, N, 3]; camera : the held-out camera (``origin``,
    ``target``, ``degrees``); reference : the training truth's info; settings; seconds; views : per view
    (``"training"``, ``"held_out"``) its truth (linear float32 [H, W, 3]) and ``{"configured": (image,
    flip), "texels": (image, flip)}`` (the renders and their FLIP maps, None for a failed case: the page's);
    display : the scene's display transform.
    """
    scene: str
    method: MethodSpec
    scores: dict[str, dict[str, dict[str, float]]]
    errors: tuple[str, ...]
    losses: tuple[float, ...]
    faces: np.ndarray
    camera: dict[str, Any]
    reference: dict[str, Any]
    settings: dict[str, Any]
    seconds: float
    views: dict[str, tuple[np.ndarray, dict[str, tuple]]] | None = None
    display: Display | None = None


# ---------------------------------------------------------------------------- the fit

def _check_options(method: MethodSpec, steps, smoothness) -> None:
    if method.name not in TEXEL_METHODS:
        raise InputError(f"fit: --texels: --method {method.name}: its lookups do not read the environment's "
                         f"cube map itself (the texel fit knows {', '.join(TEXEL_METHODS)})")
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise InputError(f"fit: --steps: expected an integer >= 0, got {steps!r}")
    if isinstance(smoothness, bool) or not isinstance(smoothness, (int, float)) or not math.isfinite(smoothness) \
            or smoothness < 0:
        raise InputError(f"fit: --smoothness: expected a finite number >= 0, got {smoothness!r}")


def _device3(values: np.ndarray):
    """float [pixels, 3] as a B.Array3f (float32)."""
    B = backend()
    values = np.asarray(values, np.float32)
    return B.Array3f(*(B.Float(np.ascontiguousarray(values[:, k])) for k in range(3)))


def _host3(image) -> np.ndarray:
    """A B.Array3f as float64 [pixels, 3]."""
    return np.stack([np.array(image.x), np.array(image.y), np.array(image.z)], axis=-1).astype(np.float64)


def solve_texels(scene: Scene, method: MethodSpec, faces: np.ndarray, truth: np.ndarray, weights: np.ndarray, *,
                 ss: int, steps: int = TEXEL_STEPS, smoothness: float = SMOOTHNESS,
                 progress: Callable[[int, float], None] | None = None) -> tuple[np.ndarray, list[float]]:
    """The texels of ``method`` on ``scene``'s camera fitted to ``truth`` (module docstring, *The fit*).

    Parameters
    ----------
    scene : Scene
        The scene at the resolution of ``truth``.
    method : MethodSpec
        Its lookup, fixed.
    faces : np.ndarray, float [6, N, N, 3]
        The map the fit starts from and whose correction the prior smooths (the environment's).
    truth : np.ndarray, float32 [H, W, 3]
        Linear RGB.
    weights : np.ndarray, float [H, W] or [H W, 3]
        Each pixel value's weight in the loss (:func:`display_weights`; a bool mask: 1 on its pixels);
        the loss is ``sum w (image - truth)^2`` over the number of weighted values.
    ss, steps, smoothness
        The sub-pixel grid, the conjugate-gradient iterations and the prior's weight.
    progress : callable, optional
        Called with (iteration, loss) after each iteration.

    Returns
    -------
    (np.ndarray, list of float)
        The faces of the lowest loss met, float64 [6, N, N, 3], and the loss at the start and after each
        iteration.
    """
    shape = np.shape(faces)
    x0 = np.asarray(faces, np.float64).reshape(-1, 3)
    weight = float(smoothness)
    n = shape[1]
    w = np.asarray(weights, np.float64)
    w = np.repeat(w.reshape(-1, 1), 3, axis=1) if w.size == truth.size // 3 else w.reshape(-1, 3)
    count = float(np.count_nonzero(w))
    target = truth.reshape(-1, 3).astype(np.float64)
    with differentiable(), one_thread():
        B = backend()
        fitted = _FittedCubeMap(n)
        renderer = Renderer(scene, cubemap=fitted)

        def frame(texels: np.ndarray, against: np.ndarray | None):
            """The image of ``texels`` (float64 [pixels, 3]) and, with ``against``, A^T W (image - against)."""
            faces = B.Float(np.ascontiguousarray(texels.ravel(), np.float32))
            dr.enable_grad(faces)
            fitted.texture = pad_faces_dr(faces, n)
            image, _ = renderer.render_arrays(method, ss=ss, fresnel=FRESNEL)
            values = _host3(image)
            if against is None:
                return values, None
            dr.backward(dr.sum(dr.dot(image, _device3(w * (values - against)))),
                        flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
            return values, np.array(dr.grad(faces), np.float64).reshape(-1, 3)

        # the image is A x + b: b the image of a black map
        offset, _ = frame(np.zeros_like(x0), None)
        image, gradient = frame(x0, target)
        x, residual = x0.copy(), image - target
        r = -gradient / count                          # minus half the loss's gradient (the correction is 0)
        p, rr = r.copy(), float(np.sum(r * r))
        losses = [float(np.sum(w * residual ** 2)) / count]
        best, prior = (losses[0], x.copy()), 0.0          # the prior's energy at x (0: no correction yet)
        for step in range(steps):
            if rr <= 0.0:
                break
            a_p, ata_p = frame(p, offset)
            a_p -= offset
            energy, dtd_p = difference_energy(p, n)
            curvature = (float(np.sum(w * a_p ** 2)) + weight * energy) / count
            if not curvature > 0.0:
                break
            alpha = rr / curvature
            # the prior's energy of the correction x - x0 after the step, from D^T D p (no second product)
            prior += 2 * alpha * float(np.sum((x - x0) * dtd_p)) + alpha * alpha * energy
            x += alpha * p
            residual += alpha * a_p
            r -= alpha * (ata_p + weight * dtd_p) / count
            rr, previous = float(np.sum(r * r)), rr
            p = r + (rr / previous) * p
            losses.append((float(np.sum(w * residual ** 2)) + weight * prior) / count)
            if losses[-1] < best[0]:
                best = (losses[-1], x.copy())
            if progress is not None:
                progress(step, losses[-1])
    return best[1].reshape(shape), losses


def fit_texels(scene: Scene, method: MethodSpec, settings: ReportSettings, *, steps: int = TEXEL_STEPS,
               smoothness: float = SMOOTHNESS, degrees: float = HELD_OUT_DEG, use_cache: bool = True,
               cache_dir: str | os.PathLike | None = None, case_cache: bool = False,
               progress: Callable[[int, float], None] | None = None) -> TexelCeiling:
    """The texel ceiling of ``method`` on ``scene`` at ``settings`` (module docstring).

    Parameters
    ----------
    scene : Scene
        The scene (resized to ``settings.width`` here): its camera is the training view.
    method : MethodSpec
        One of :data:`TEXEL_METHODS`, as configured (its lookup rule, fixed).
    settings : ReportSettings
        The width, the sub-pixel grid and the reference, as the report's.
    steps : int
        Conjugate-gradient iterations (0: the environment's own map, scored from both views).
    smoothness : float
        The prior's weight (:data:`SMOOTHNESS`).
    degrees : float
        The held-out camera's orbit (:func:`held_out_view`).
    use_cache, cache_dir, case_cache
        The ground-truth cache and the case cache (:func:`compare.engine.run.run_cases`).
    progress : callable, optional
        Called with (iteration, loss) after each iteration.

    Returns
    -------
    TexelCeiling

    Raises
    ------
    InputError
        A method outside :data:`TEXEL_METHODS`, a bad parameter, ``steps`` or ``smoothness``, a method
        that does not render the scene, or a held-out view that loses the object (one line).
    """
    _check_options(method, steps, smoothness)
    started = time.perf_counter()
    scene = resized(scene, settings.width)
    held = held_out_view(scene, degrees)
    try:
        Renderer(scene).prepared(method)
    except MethodError as error:
        raise InputError(f"fit: {method.name}: {error}") from None
    case, held_case = fit_case(scene, method, settings), fit_case(held, method, settings)
    if case is None or held_case is None:
        raise InputError(f"fit: {method.name} does not render {scene.name}")
    truth, mask, info = render_reference(case.reference, use_cache=use_cache, cache_dir=cache_dir)
    _, held_mask, _ = render_reference(held_case.reference, use_cache=use_cache, cache_dir=cache_dir)
    if held_mask.sum() < MIN_HELD_OUT_COVERAGE * mask.sum():
        raise InputError(f"texels: {scene.name}: the held-out camera ({degrees:g} degrees about the target) sees "
                         f"{int(held_mask.sum())} object pixels, fewer than {MIN_HELD_OUT_COVERAGE:.0%} of the "
                         f"training view's {int(mask.sum())}")
    environment = environment_cubemap(scene)
    if environment.channels != 3:
        raise InputError(f"texels: {scene.name}: the environment has {environment.channels} channels, not RGB")
    _index_limit(environment.face_size)
    x, losses = solve_texels(scene, method, environment.faces, truth, display_weights(truth, mask, scene.display),
                             ss=case.ss, steps=steps, smoothness=smoothness, progress=progress)
    faces = x.astype(np.float32)
    fitted = CubeMap(faces)

    # the four scores: as configured and with the fitted map, from both cameras, as the report scores
    def image(view: Scene) -> np.ndarray:
        return Renderer(view, cubemap=fitted).render(method, ss=case.ss, fresnel=FRESNEL).image

    cases = [dataclasses.replace(case, flip_map=True), plans.image_case(scene, image(scene), settings, label="texels"),
             dataclasses.replace(held_case, id=f"{held_case.id} (held-out view)", flip_map=True),
             plans.image_case(held, image(held), settings, label="texels (held-out view)")]
    results = run_cases(cases, use_cache=use_cache, cache_dir=cache_dir, case_cache=case_cache)
    scores = {view: {"configured": dict(results[k].scores), "texels": dict(results[k + 1].scores)}
              for view, k in (("training", 0), ("held_out", 2))}
    errors = tuple(f"{r.case.id}: {r.error}" for r in results if not r.ok)
    views = {view: (results[k].reference_image, {"configured": (results[k].image, results[k].flip),
                                                 "texels": (results[k + 1].image, results[k + 1].flip)})
             for view, k in (("training", 0), ("held_out", 2)) if results[k].reference_image is not None}
    camera = {"origin": list(held.camera.origin), "target": list(held.camera.target), "degrees": degrees,
              "rule": "the scene's camera orbited about the vertical (its up) through its target"}
    fit_settings = {"quick": settings.quick, "width": scene.camera.resolution[0], "ss": case.ss,
                    "fresnel": FRESNEL, "steps": steps, "smoothness": smoothness, "loss": LOSS,
                    "prior": "smoothness of the correction of the environment's map across neighbouring texels "
                             "and the cube's seams", "solver": SOLVER,
                    "negative_texels": int(np.count_nonzero(faces < 0)), "texels": int(faces.size)}
    return TexelCeiling(scene.name, method, scores, errors, tuple(losses), faces, camera,
                        {k: v for k, v in info.items() if k != "hdr_flip_exposures"}, fit_settings,
                        time.perf_counter() - started, views, scene.display)


# ---------------------------------------------------------------------------- output

def texel_document(result: TexelCeiling) -> dict[str, Any]:
    """The texel fit as JSON-ready data (NaN and infinities as None): ``scene``, ``method``, ``label``,
    ``params``, ``scores`` (``training`` and ``held_out``, each ``configured`` and ``texels``), ``errors``,
    ``camera`` (the held-out one), ``settings``, ``losses``, ``reference`` and ``seconds``."""
    return pages.json_safe({
        "scene": result.scene, "method": result.method.name, "label": result.method.label,
        "params": result.method.param_dict(), "scores": result.scores, "errors": list(result.errors),
        "camera": result.camera, "settings": result.settings, "losses": list(result.losses),
        "reference": result.reference, "seconds": result.seconds})


def write_texels(result: TexelCeiling, out_dir: str | os.PathLike) -> Path:
    """Write the fitted map as a horizontal cross (:meth:`envmap_core.cubemap.CubeMap.to_cross`, linear
    float) to ``out_dir/texels.exr``, the fit's page (:func:`compare.fit.page.write_texels_page`, where the
    result holds its images) and :func:`texel_document` to ``out_dir/texels.json``, last, every file
    atomically (the folder made); the JSON's path back."""
    folder = out_folder(out_dir)
    write_image(folder / "texels.exr", CubeMap(result.faces).to_cross())
    document = texel_document(result)
    if result.views:
        page.write_texels_page(folder, document, result.views, display=result.display)
    path = folder / "texels.json"
    write_text(path, json.dumps(document, indent=2, allow_nan=False) + "\n")
    return path


def format_texels(result: TexelCeiling) -> str:
    """One line: the masked PSNR as configured -> with the fitted map, from the training and the held-out view."""
    def db(view, which):
        value = result.scores[view][which].get("psnr_masked", math.nan)
        return f"{value:.2f}" if math.isfinite(value) else "failed"

    s = result.settings
    return (f"texels: {result.method.name} on {result.scene} ({'QUICK' if s['quick'] else 'FULL'}, {s['steps']} "
            f"iterations, smoothness {s['smoothness']:g}, {result.seconds:.1f} s): masked PSNR on the training view "
            f"{db('training', 'configured')} -> {db('training', 'texels')} dB, on the held-out view "
            f"({result.camera['degrees']:g} degrees about the target) {db('held_out', 'configured')} -> "
            f"{db('held_out', 'texels')} dB")
