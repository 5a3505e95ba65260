"""Parameter sweeps: one scene parameter varied over a range, every method scored at every point.

Sweep files
-----------
A sweep file is TOML (``schema = 1``) in ``scenes/sweeps/``::

    schema = 1
    description = "Mirror sphere moved from the probe centre towards the +X wall"
    scene = "offset_base.toml"              # base scene, relative to this file
    parameter = "objects[0].position[0]"    # one key path into the scene (scene.with_overrides)
    relative_to = "environment.half_size"   # optional: values are multiples of this base-scene value
    label = "offset / half_size"            # optional: the curve's x-axis label
    axis = "linear"                         # optional: "linear", "log" or "points" (evenly spaced, labelled)
    values = { start = 0.0, stop = 0.9, num = 10, scale = "linear" }   # or a list [0.0, 0.1, ...]
    methods = ["constant_eye", "per_pixel_eye", "box_projected"]
    fresnel = ["exact"]                     # optional, only for scenes with refraction

    [failure]                               # what counts as broken
    metric = "psnr"                         # psnr | ssim | flip | relmse
    masked = true                           # score the object's pixels only
    threshold = 30.0                        # psnr, ssim: fails below; flip, relmse: fails above

    [groundtruth]                           # the reference (all optional)
    scene = "each"                          # "each": at every point; "base": once, from the base scene
    geometry = "mesh"                       # "mesh": the same triangles; "analytic": true spheres

    [render]                                # the sweep's own settings (all optional)
    resolution = [192, 192]                 # replaces camera.resolution
    ss = 2                                  # sub-pixel grid (ss x ss) of the reference and the methods

    [quick]                                 # settings of ``--quick`` (all optional)
    points = 3                              # evenly spaced, first and last included
    resolution = [48, 48]
    ss = 1

A range is inclusive of both ends (``numpy.linspace`` / ``numpy.geomspace``); ``num`` points.
When the swept field is an integer (``environment.face_size``, ``objects[0].tessellation``), range
values are rounded to integers and repeats dropped. Values must be strictly monotonic, in the
order that makes things harder: a method's *breaking point* is the first value, in file order,
at which it fails (e.g. a room shrinking from 1e4 to 1.5 object radii).

Every point is validated when the file is loaded: the parameter's value at each point is applied
to the base scene with :func:`envmap_core.scene.with_overrides`, so an out-of-range value is
reported before anything renders. Errors are :class:`~compare.errors.InputError` with one line
``file: key: what``; a broken base scene is reported as ``file: scene: <the scene's own error>``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from envmap_core.scene import (Glass, Mix, Scene, SceneError, load_scene, read_toml, scene_to_dict,
                               with_overrides)

from .errors import InputError

__all__ = ["SCHEMA", "METRICS", "HIGHER_IS_BETTER", "Failure", "GroundTruth", "RenderSettings", "Sweep", "SweepPoint",
           "load_sweep", "parse_sweep", "known_methods", "known_fresnel_modes", "SweepBackend", "default_backend",
           "SweepResult", "run_sweep", "breaking_point", "line_label"]

SCHEMA = 1
METRICS = ("psnr", "ssim", "flip", "relmse")
HIGHER_IS_BETTER = {"psnr": True, "ssim": True, "flip": False, "relmse": False}
SCALES = ("linear", "log")
AXES = ("linear", "log", "points")
MAX_POINTS = 1000
_LARGEST_INT = 2 ** 53          # integers beyond this are not numbers a scene can use
_ROOT_KEYS = ("schema", "description", "scene", "parameter", "relative_to", "label", "values", "methods",
              "fresnel", "failure", "groundtruth", "render", "quick", "axis")
_RANGE_KEYS = ("start", "stop", "num", "scale")


def known_methods() -> tuple[str, ...]:
    """The cube-map renderer's methods (``envmap_core.render.METHODS``)."""
    from envmap_core.render import METHODS
    return tuple(METHODS)


def known_fresnel_modes() -> tuple[str, ...]:
    """The cube-map renderer's Fresnel modes (``envmap_core.render.FRESNEL_MODES``)."""
    from envmap_core.render import FRESNEL_MODES
    return tuple(FRESNEL_MODES)


# --------------------------------------------------------------------------- the model

@dataclass(frozen=True)
class Failure:
    """When a method counts as broken at a point: its ``metric`` is worse than ``threshold``."""
    metric: str = "psnr"        # one of METRICS
    threshold: float = 30.0     # psnr in dB; ssim, flip, relmse unitless
    masked: bool = True         # score the object's pixels (the renderer's mask) only

    @property
    def key(self) -> str:
        """The name of the score in :func:`compare.metrics.score`'s dict, e.g. ``"psnr_masked"``."""
        return f"{self.metric}_masked" if self.masked else self.metric

    @property
    def higher_is_better(self) -> bool:
        return HIGHER_IS_BETTER[self.metric]

    def fails(self, value: float) -> bool:
        """True when ``value`` is worse than the threshold; NaN (nothing to score) fails too."""
        if math.isnan(value):
            return True
        return value < self.threshold if self.higher_is_better else value > self.threshold

    def describe(self) -> str:
        """E.g. ``"masked psnr < 30"``."""
        return f"{'masked ' if self.masked else ''}{self.metric} {'<' if self.higher_is_better else '>'} " \
               f"{self.threshold:g}"


@dataclass(frozen=True)
class GroundTruth:
    """How a sweep's reference is rendered."""
    scene: str = "each"         # "each": the swept scene at every point; "base": the base scene, once
    geometry: str = "mesh"      # "mesh": the renderer's triangles; "analytic": Mitsuba's exact spheres

    def scene_at(self, point: "SweepPoint", base: "SweepPoint") -> Scene:
        """The scene the reference renders for ``point`` (``base``: the base scene at the same settings)."""
        return point.scene if self.scene == "each" else base.scene


GROUNDTRUTH_SCENES = ("each", "base")
GROUNDTRUTH_GEOMETRIES = ("mesh", "analytic")


@dataclass(frozen=True)
class RenderSettings:
    """Resolution and supersampling of a sweep (full run or ``--quick``)."""
    resolution: tuple[int, int] | None = None   # width, height; None keeps the scene's camera.resolution
    ss: int = 2                                 # sub-pixel grid of the reference and the methods alike
    points: int | None = None                   # quick only: how many of the values


_RENDER_DEFAULT = RenderSettings()
_QUICK_DEFAULT = RenderSettings(resolution=(48, 48), ss=1, points=3)


@dataclass(frozen=True)
class SweepPoint:
    """One point of a sweep: the value shown on the curve and the scene rendered there."""
    index: int
    value: float | int          # as written in the sweep file (relative when relative_to is given)
    scene_value: float | int    # what the parameter is set to in the scene
    scene: Scene


@dataclass(frozen=True)
class Sweep:
    """A validated sweep file."""
    path: Path                          # the sweep file
    scene: Scene                        # the base scene
    parameter: str                      # key path into the scene
    values: tuple[float | int, ...]     # strictly monotonic, easy to hard
    methods: tuple[str, ...]
    failure: Failure
    render: RenderSettings = _RENDER_DEFAULT
    quick: RenderSettings = _QUICK_DEFAULT
    fresnel: tuple[str, ...] = ()       # empty: the renderer's default
    groundtruth: GroundTruth = GroundTruth()
    relative_to: str | None = None
    label: str = ""
    description: str = ""
    scale: str = "linear"               # x axis of the curve: one of AXES

    @property
    def name(self) -> str:
        return self.path.stem

    @property
    def axis_label(self) -> str:
        return self.label or (f"{self.parameter} / {self.relative_to}" if self.relative_to else self.parameter)

    @property
    def lines(self) -> tuple[tuple[str, str | None], ...]:
        """(method, fresnel mode or None) of every curve, in file order."""
        modes = self.fresnel or (None,)
        return tuple((method, mode) for method in self.methods for mode in modes)

    def settings(self, quick: bool = False) -> RenderSettings:
        return self.quick if quick else self.render

    def points(self, quick: bool = False) -> list[SweepPoint]:
        """The sweep's points with their scenes (resolution replaced per the settings)."""
        settings = self.settings(quick)
        indices = _quick_indices(len(self.values), settings.points) if quick else range(len(self.values))
        return [self._point(i, settings) for i in indices]

    def base_point(self, quick: bool = False) -> SweepPoint:
        """The base scene at the run's settings (index -1, the parameter at its base value)."""
        settings = self.settings(quick)
        value = _get_by_key_path(scene_to_dict(self.scene), self.parameter)
        overrides = {} if settings.resolution is None else {"camera.resolution": list(settings.resolution)}
        return SweepPoint(-1, value, value, with_overrides(self.scene, overrides))

    def _point(self, index: int, settings: RenderSettings) -> SweepPoint:
        value = self.values[index]
        scene_value = _scene_value(value, self._reference)
        overrides = {self.parameter: scene_value}
        if settings.resolution is not None:
            overrides["camera.resolution"] = list(settings.resolution)
        return SweepPoint(index, value, scene_value, with_overrides(self.scene, overrides))

    @property
    def _reference(self):
        return None if self.relative_to is None else _get_by_key_path(scene_to_dict(self.scene), self.relative_to)


def _scene_value(value, reference):
    if reference is None:
        return value
    product = value * reference
    return int(round(product)) if isinstance(value, int) and isinstance(reference, int) else float(product)


def _quick_indices(count: int, points: int | None) -> list[int]:
    points = min(count, points or 3)
    return sorted({int(round(i)) for i in np.linspace(0, count - 1, points)})


# --------------------------------------------------------------------------- loading

def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file, its base scene and every point's scene.

    Raises
    ------
    InputError
        One line ``file: key: what`` for any problem with the sweep file or its base scene.
    """
    path = Path(path)
    return parse_sweep(read_toml(path, error=InputError, kind="sweep file"), path)


def parse_sweep(data: dict[str, Any], path: str | Path = "sweep.toml") -> Sweep:
    """Validate a sweep given as the dict ``tomllib`` reads; ``path`` names it and anchors ``scene``."""
    path = Path(path)
    file = path.name

    def fail(key: str, message: str):
        raise InputError(f"{file}: {key}: {message}" if key else f"{file}: {message}")

    _check_keys(data, _ROOT_KEYS, "", fail)
    if "schema" not in data:
        fail("", f"missing key 'schema' (this version reads schema = {SCHEMA})")
    if data["schema"] != SCHEMA or isinstance(data["schema"], bool):
        fail("schema", f"unsupported schema {_show(data['schema'])} (this version reads {SCHEMA})")
    for key in ("scene", "parameter", "values", "methods", "failure"):
        if key not in data:
            fail("", f"missing key '{key}'" if key != "failure" else "missing table [failure]")
    description = _text(data, "description", fail)
    label = _text(data, "label", fail)

    # the base scene, relative to the sweep file
    scene_name = data["scene"]
    if not isinstance(scene_name, str) or not scene_name or "\0" in scene_name:
        fail("scene", f"expected a path to a scene file, got {_show(scene_name)}")
    scene_path = path.parent / scene_name
    if scene_path.is_dir():
        fail("scene", f"{scene_name!r} is a directory, not a scene file")
    try:
        scene = load_scene(scene_path)
    except SceneError as error:
        fail("scene", str(error))

    # the parameter and its reference value
    plain = scene_to_dict(scene)
    parameter = _key_path(data, "parameter", plain, fail)
    current = _get_by_key_path(plain, parameter)
    if isinstance(current, bool) or not isinstance(current, (int, float)):
        fail("parameter", f"{parameter} is not a number in {scene.path.name} (it is {_show(current)})")
    relative_to = None
    if "relative_to" in data:
        relative_to = _key_path(data, "relative_to", plain, fail)
        reference = _get_by_key_path(plain, relative_to)
        if isinstance(reference, bool) or not isinstance(reference, (int, float)) or reference == 0:
            fail("relative_to", f"{relative_to} must be a non-zero number in {scene.path.name}, "
                                f"got {_show(reference)}")

    values, scale = _values(data["values"], isinstance(current, int), fail)
    if "axis" in data:
        if data["axis"] not in AXES:
            fail("axis", f"expected one of {', '.join(map(repr, AXES))}, got {_show(data['axis'])}")
        if data["axis"] == "log" and min(values) <= 0:
            fail("axis", "a log axis needs values > 0")
        scale = data["axis"]
    methods = _names(data, "methods", known_methods(), fail)
    fresnel = ()
    if "fresnel" in data:
        if not _refracts(scene):
            fail("fresnel", f"only used with a glass or refracting mix material; {scene.path.name} has none")
        fresnel = _names(data, "fresnel", known_fresnel_modes(), fail)
    failure = _failure(_table(data, "failure", fail), fail)
    groundtruth = _groundtruth(_table(data, "groundtruth", fail, required=False), fail)
    render = _settings(_table(data, "render", fail, required=False), "render", _RENDER_DEFAULT, fail)
    quick = _settings(_table(data, "quick", fail, required=False), "quick", _QUICK_DEFAULT, fail)

    sweep = Sweep(path=path, scene=scene, parameter=parameter, values=values, methods=methods,
                  failure=failure, groundtruth=groundtruth, render=render, quick=quick, fresnel=fresnel, relative_to=relative_to,
                  label=label, description=description, scale=scale)
    # every point, at both settings, must give a valid scene
    for settings in (render, quick):
        for index in range(len(values)):
            try:
                sweep._point(index, settings)
            except SceneError as error:
                fail(f"values[{index}]", f"{_show(values[index])} gives an invalid scene: {error}")
    return sweep


# --------------------------------------------------------------------------- running

@dataclass(frozen=True)
class SweepBackend:
    """The renderers a sweep calls; :func:`default_backend` binds the project's own (tests substitute others).

    ``render(scene, lines, ss)`` returns one ``(image, mask)`` per ``(method, fresnel)`` line: image
    float32 [H, W, 3] linear, mask bool [H, W]. ``reference(scene, ss, geometry, use_cache)`` returns
    the ground truth float32 [H, W, 3] linear.
    """
    render: Callable[[Scene, Sequence[tuple[str, str | None]], int], list[tuple[np.ndarray, np.ndarray]]]
    reference: Callable[[Scene, int, str, bool], np.ndarray]


def default_backend() -> SweepBackend:
    """The cube-map renderer (one :class:`envmap_core.render.Renderer` per point, every line) and the
    deterministic Mitsuba ground truth through the ground-truth cache (:mod:`compare.cache`)."""
    from envmap_core.render import Renderer

    def render(scene, lines, ss):
        renderer = Renderer(scene)
        results = [renderer.render(method, ss=ss, fresnel=mode or "exact") for method, mode in lines]
        return [(r.image, r.mask) for r in results]

    def reference(scene, ss, geometry, use_cache):
        from .cache import render_cached
        return render_cached(scene, use_cache=use_cache, integrator="deterministic", ss=ss,
                             geometry=geometry).image

    return SweepBackend(render, reference)


def line_label(method: str, fresnel: str | None) -> str:
    """A curve's name: ``"per_pixel_eye"`` or ``"per_pixel_eye, fresnel schlick"``."""
    return method if fresnel is None else f"{method}, fresnel {fresnel}"


@dataclass(frozen=True)
class SweepResult:
    """Scores of every line at every point.

    ``rows``: one dict per (point, line) with ``index``, ``value``, ``scene_value``, ``method``,
    ``fresnel``, ``label``, every score of :func:`compare.metrics.score`, ``failed`` (bool),
    ``nonfinite`` (NaN/Inf values in the method's image), ``nonfinite_reference`` and ``seconds``
    (the method's render, s). ``breaking`` maps each line's label to its breaking point (the first
    value, in sweep order, at which it fails) or None when it never fails.
    """
    sweep: Sweep
    quick: bool
    rows: tuple[dict, ...]
    breaking: dict[str, float | int | None]
    reference_seconds: float

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(line_label(m, f) for m, f in self.sweep.lines)

    def curve(self, label: str, key: str | None = None) -> tuple[list, list]:
        """(values, scores) of one line, in sweep order; ``key`` defaults to the failure metric."""
        key = key or self.sweep.failure.key
        rows = [r for r in self.rows if r["label"] == label]
        return [r["value"] for r in rows], [r[key] for r in rows]


def breaking_point(values: Sequence, scores: Sequence[float], failure: Failure):
    """The first value (in the given order) whose score fails, or None."""
    return next((v for v, s in zip(values, scores) if failure.fails(s)), None)


def run_sweep(sweep: Sweep, *, quick: bool = False, backend: SweepBackend | None = None, use_cache: bool = True,
              progress: Callable[[str], None] | None = None) -> SweepResult:
    """Render the reference and every line at every point, score, and find the breaking points.

    Parameters
    ----------
    sweep : Sweep
        A loaded sweep (:func:`load_sweep`).
    quick : bool, keyword-only
        Use the sweep's ``[quick]`` settings (few points, small images).
    backend : SweepBackend, keyword-only
        The renderers (default :func:`default_backend`).
    use_cache : bool, keyword-only
        Read and write the ground-truth cache.
    progress : callable, keyword-only
        Called with a short description after each point.

    Returns
    -------
    SweepResult

    Notes
    -----
    Every image is checked for NaN and Inf. A non-finite image is not scored: its scores are NaN,
    it counts as failed, and ``nonfinite`` says how many values were bad.
    """
    import time

    from . import metrics

    backend = backend or default_backend()
    settings = sweep.settings(quick)
    points = sweep.points(quick)
    base = sweep.base_point(quick)
    geometry = sweep.groundtruth.geometry
    rows, references, reference_seconds = [], {}, 0.0
    for point in points:
        reference_scene = sweep.groundtruth.scene_at(point, base)
        if id(reference_scene) not in references or sweep.groundtruth.scene == "each":
            start = time.perf_counter()
            references = {id(reference_scene): backend.reference(reference_scene, settings.ss, geometry, use_cache)}
            reference_seconds += time.perf_counter() - start
        image_true = references[id(reference_scene)]
        bad_true = _nonfinite(image_true)
        start = time.perf_counter()
        outputs = backend.render(point.scene, sweep.lines, settings.ss)
        seconds = (time.perf_counter() - start) / max(1, len(outputs))
        for (method, mode), (image_test, mask) in zip(sweep.lines, outputs):
            bad_test = _nonfinite(image_test)
            if bad_true or bad_test:
                scores = {name: math.nan for name in metrics.METRIC_NAMES}
                scores.update({f"{name}_masked": math.nan for name in metrics.METRIC_NAMES})
            else:
                scores = metrics.score(image_true, image_test, mask=mask)
            rows.append(dict(index=point.index, value=point.value, scene_value=point.scene_value, method=method,
                             fresnel=mode, label=line_label(method, mode), **scores,
                             failed=bad_true > 0 or bad_test > 0 or sweep.failure.fails(scores[sweep.failure.key]),
                             nonfinite=bad_test, nonfinite_reference=bad_true, mask_pixels=int(np.sum(mask)),
                             seconds=seconds))
        if progress is not None:
            progress(f"{sweep.name} {point.value:g}")
    result = SweepResult(sweep, quick, tuple(rows), {}, reference_seconds)
    breaking = {label: breaking_point(*result.curve(label), sweep.failure) for label in result.labels}
    return dataclasses.replace(result, breaking=breaking)


def _nonfinite(image) -> int:
    return int(np.size(image) - np.count_nonzero(np.isfinite(image)))


# --------------------------------------------------------------------------- field parsers

def _check_keys(table: dict, known, prefix: str, fail):
    for key in table:
        if key not in known:
            close = difflib.get_close_matches(str(key), known, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else f" (expected one of {', '.join(known)})"
            fail(f"{prefix}.{key}" if prefix else str(key), f"unknown key{hint}")


def _table(data: dict, key: str, fail, *, required=True) -> dict:
    if key not in data:
        if required:
            fail("", f"missing table [{key}]")
        return {}
    if not isinstance(data[key], dict):
        fail(key, f"expected a table, got {_show(data[key])}")
    return data[key]


def _text(data: dict, key: str, fail) -> str:
    if key not in data:
        return ""
    if not isinstance(data[key], str):
        fail(key, f"expected a string, got {_show(data[key])}")
    return data[key]


_KEY_PATH = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\[\d+\])*(\.[A-Za-z_][A-Za-z0-9_]*(\[\d+\])*)*")
_KEY_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")


def _key_path(data: dict, key: str, plain: dict, fail) -> str:
    value = data[key]
    if not isinstance(value, str) or not _KEY_PATH.fullmatch(value):
        fail(key, f"expected a key path like 'objects[0].position[0]', got {_show(value)}")
    if value.startswith("schema") or value.split(".")[0] in ("description",):
        fail(key, f"{value} cannot be swept")
    try:
        _get_by_key_path(plain, value)
    except LookupError:
        fail(key, f"no such key {value!r} in the base scene")
    return value


def _get_by_key_path(plain: dict, key_path: str):
    node = plain
    for name, index in _KEY_STEP.findall(key_path):
        try:
            node = node[name] if name else node[int(index)]
        except (KeyError, IndexError, TypeError):
            raise LookupError(key_path) from None
    return node


def _number(value, key: str, fail) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        fail(key, f"expected a number, got {_show(value)}")
    if isinstance(value, int) and abs(value) > _LARGEST_INT:
        fail(key, f"too large, got {_show(value)}")
    if not math.isfinite(value):
        fail(key, f"must be finite, got {value}")
    return value


def _integer(value, key: str, fail, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        fail(key, f"expected an integer, got {_show(value)}")
    if not lo <= value <= hi:
        fail(key, f"must be in [{lo}, {hi}], got {_show(value)}")
    return value


def _values(spec, integer: bool, fail) -> tuple[tuple, str]:
    """The swept values (list or range table) and the curve's x-axis scale."""
    if isinstance(spec, list):
        if not spec:
            fail("values", "expected at least one value")
        if len(spec) > MAX_POINTS:
            fail("values", f"at most {MAX_POINTS} values, got {len(spec)}")
        values = tuple(_number(v, f"values[{i}]", fail) for i, v in enumerate(spec))
        scale = "log" if len(values) > 2 and min(values) > 0 and max(values) / min(values) >= 30 else "linear"
    elif isinstance(spec, dict):
        _check_keys(spec, _RANGE_KEYS, "values", fail)
        for key in ("start", "stop", "num"):
            if key not in spec:
                fail("values", f"a range needs start, stop and num (missing '{key}')")
        start = _number(spec["start"], "values.start", fail)
        stop = _number(spec["stop"], "values.stop", fail)
        num = _integer(spec["num"], "values.num", fail, 1, MAX_POINTS)
        scale = spec.get("scale", "linear")
        if scale not in SCALES:
            fail("values.scale", f"expected one of {', '.join(map(repr, SCALES))}, got {_show(scale)}")
        if scale == "log":
            if start <= 0 or stop <= 0:
                fail("values", f"a log range needs start and stop > 0, got {start:g} and {stop:g}")
            points = np.geomspace(start, stop, num)
        else:
            points = np.linspace(start, stop, num)
        if integer:
            values = tuple(dict.fromkeys(int(round(p)) for p in points))
        else:
            values = tuple(float(f"{p:.12g}") for p in points)   # 0.3, not 0.30000000000000004
    else:
        fail("values", f"expected a list of numbers or a range table {{start, stop, num}}, got {_show(spec)}")
    steps = [b - a for a, b in zip(values, values[1:])]
    if not (all(s > 0 for s in steps) or all(s < 0 for s in steps)):
        fail("values", "must be strictly increasing or strictly decreasing")
    return values, scale


def _names(data: dict, key: str, known: tuple[str, ...], fail) -> tuple[str, ...]:
    names = data[key]
    if isinstance(names, str):
        names = [names]
    if not isinstance(names, list) or not names:
        fail(key, f"expected a non-empty list of names, got {_show(names)}")
    for i, name in enumerate(names):
        if name not in known:
            close = difflib.get_close_matches(str(name), known, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            fail(f"{key}[{i}]", f"unknown {key.rstrip('s')} {_show(name)}{hint}; expected one of {', '.join(known)}")
    if len(set(names)) != len(names):
        fail(key, "names must not repeat")
    return tuple(names)


def _failure(table: dict, fail) -> Failure:
    _check_keys(table, ("metric", "masked", "threshold"), "failure", fail)
    if "threshold" not in table:
        fail("failure", "missing key 'threshold'")
    metric = table.get("metric", Failure.metric)
    if metric not in METRICS:
        fail("failure.metric", f"expected one of {', '.join(map(repr, METRICS))}, got {_show(metric)}")
    masked = table.get("masked", Failure.masked)
    if not isinstance(masked, bool):
        fail("failure.masked", f"expected true or false, got {_show(masked)}")
    threshold = float(_number(table["threshold"], "failure.threshold", fail))
    if metric in ("ssim", "flip") and not 0 <= threshold <= 1:
        fail("failure.threshold", f"a {metric} threshold must be in [0, 1], got {threshold:g}")
    if metric == "relmse" and threshold < 0:
        fail("failure.threshold", f"a relmse threshold must be >= 0, got {threshold:g}")
    return Failure(metric=metric, threshold=threshold, masked=masked)


def _groundtruth(table: dict, fail) -> GroundTruth:
    _check_keys(table, ("scene", "geometry"), "groundtruth", fail)
    values = {}
    for key, options in (("scene", GROUNDTRUTH_SCENES), ("geometry", GROUNDTRUTH_GEOMETRIES)):
        if key in table:
            if table[key] not in options:
                fail(f"groundtruth.{key}", f"expected one of {', '.join(map(repr, options))}, "
                                           f"got {_show(table[key])}")
            values[key] = table[key]
    return GroundTruth(**values)


def _settings(table: dict, prefix: str, default: RenderSettings, fail) -> RenderSettings:
    known = ("resolution", "ss") + (("points",) if prefix == "quick" else ())
    _check_keys(table, known, prefix, fail)
    values = {}
    if "resolution" in table:
        resolution = table["resolution"]
        if not isinstance(resolution, list) or len(resolution) != 2:
            fail(f"{prefix}.resolution", f"expected [width, height], got {_show(resolution)}")
        values["resolution"] = tuple(_integer(v, f"{prefix}.resolution", fail, 16, 4096) for v in resolution)
    if "ss" in table:
        values["ss"] = _integer(table["ss"], f"{prefix}.ss", fail, 1, 16)
    if "points" in table:
        values["points"] = _integer(table["points"], f"{prefix}.points", fail, 1, MAX_POINTS)
    return dataclasses.replace(default, **values)


def _refracts(scene: Scene) -> bool:
    return any(isinstance(o.material, Glass) or (isinstance(o.material, Mix) and o.material.refraction > 0)
               for o in scene.objects)


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
