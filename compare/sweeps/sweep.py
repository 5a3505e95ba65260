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
    methods = ["constant_eye", "per_pixel_eye", "box_projected"]   # or tables with parameters:
                                            # { name = "distance_map", linear_steps = 8 }
    fresnel = ["exact"]                     # optional, only for scenes with refraction

    [failure]                               # what counts as broken
    metric = "psnr"                         # psnr | ssim | flip | hdr_flip | relmse | ev_error
    masked = true                           # score the object's pixels only
    threshold = 30.0                        # psnr, ssim: fails below; the others: fails above
                                            # (hdr_flip: NaN, so failed, where the reference stays below 1)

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

A method's parameter is swept with ``parameter = "params.NAME"``: the scene stays the base scene,
every listed method must declare ``NAME``, and each value is validated by the method's declared
range (``relative_to`` does not apply).

A range is inclusive of both ends (``numpy.linspace`` / ``numpy.geomspace``); ``num`` points.
When the swept field is an integer (``environment.face_size``, ``objects[0].tessellation``), range
values are rounded to integers and repeats dropped. Values must be strictly monotonic, in the
order that makes things harder: a method's *breaking point* is the first value, in file order,
at which it fails (e.g. a room shrinking from 1e4 to 1.5 object radii).

Every reference states its own error, its *floor* (a fixed grid's masked PSNR against the same
integrator at twice the grid; a path-traced reference's seed spread), per point on the page, in
``sweeps.json`` and the CSV. A score within :data:`compare.scoring.metrics.FLOOR_MARGIN_DB` of it reads
"≥ floor", and a PSNR threshold that close to the lowest floor leaves the breaking point *not
resolved* (said beside it): the reference cannot tell a pass from a failure there. The shipped
sweeps' grids are chosen so that none is (at 192 px a 2x2 grid gave floors of 29.5-32.2 dB, too
low for the distance-map sweeps' 28-35 dB thresholds; they use 4x4, floors 38.5-42.9 dB).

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
from typing import Any, Sequence

import numpy as np

from envmap_core import methods as registry
from envmap_core.methods import MethodError, MethodSpec
from envmap_core.render import FRESNEL_MODES
from envmap_core import validate
from envmap_core.scene import Scene, SceneError, has_glass, load_scene, scene_to_dict, with_overrides
from envmap_core.validate import (KeyPath, KeyPathError, boolean, check_keys, choice, integer, number, read_toml, show,
                                  string)

from compare import engine
from compare.engine import plans
from compare.errors import InputError
from compare.scoring import metrics

__all__ = ["SCHEMA", "METRICS", "Failure", "GroundTruth", "RenderSettings", "Sweep", "SweepPoint",
           "load_sweep", "load_sweeps", "parse_sweep", "known_methods", "known_fresnel_modes", "sweep_cases", "sweep_result",
           "SweepResult", "breaking_point", "line_label", "PARAMS_PREFIX"]

SCHEMA = 1
METRICS = ("psnr", "ssim", "flip", "hdr_flip", "relmse", "ev_error")   # hdr_flip: NaN (failed) below 1
SCALES = ("linear", "log")
AXES = ("linear", "log", "points")
MAX_POINTS = 1000
_LARGEST_INT = 2 ** 53          # integers beyond this are not numbers a scene can use
_ROOT_KEYS = ("schema", "description", "scene", "parameter", "relative_to", "label", "values", "methods",
              "fresnel", "failure", "groundtruth", "render", "quick", "axis")
_RANGE_KEYS = ("start", "stop", "num", "scale")


PARAMS_PREFIX = "params."


def known_methods() -> tuple[str, ...]:
    """The registered cube-map methods (:func:`envmap_core.methods.names`)."""
    return registry.names()


def known_fresnel_modes() -> tuple[str, ...]:
    """The cube-map renderer's Fresnel modes (``envmap_core.render.FRESNEL_MODES``)."""
    return tuple(FRESNEL_MODES)


# --------------------------------------------------------------------------- the model

@dataclass(frozen=True)
class Failure:
    """When a method counts as broken at a point: its ``metric`` is worse than ``threshold``."""
    metric: str = "psnr"        # one of METRICS
    threshold: float = 30.0     # psnr in dB; ev_error in EV; ssim, flip, hdr_flip, relmse unitless
    masked: bool = True         # score the object's pixels (the renderer's mask) only

    @property
    def key(self) -> str:
        """The name of the score in :func:`compare.scoring.metrics.score`'s dict, e.g. ``"psnr_masked"``."""
        return f"{self.metric}_masked" if self.masked else self.metric

    @property
    def higher_is_better(self) -> bool:
        return metrics.higher_is_better(self.metric)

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
    scene_value: float | int    # what the parameter is set to in the scene (or the method)
    scene: Scene
    params: tuple[tuple[str, Any], ...] = ()   # method parameters set at this point (params.NAME sweeps)


@dataclass(frozen=True)
class Sweep:
    """A validated sweep file."""
    path: Path                          # the sweep file
    scene: Scene                        # the base scene
    parameter: str                      # key path into the scene
    values: tuple[float | int, ...]     # strictly monotonic, easy to hard
    methods: tuple[MethodSpec, ...]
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
    def lines(self) -> tuple[tuple[MethodSpec, str | None], ...]:
        """(method spec, fresnel mode or None) of every curve, in file order."""
        modes = self.fresnel or (None,)
        return tuple((method, mode) for method in self.methods for mode in modes)

    @property
    def method_parameter(self) -> str | None:
        """NAME of a ``params.NAME`` sweep, else None."""
        return self.parameter[len(PARAMS_PREFIX):] if self.parameter.startswith(PARAMS_PREFIX) else None

    def line_at(self, method: MethodSpec, point: "SweepPoint") -> MethodSpec:
        """The method with the point's swept parameter applied."""
        return registry.spec(method, dict(point.params)) if point.params else method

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
        value = (self.methods[0].param_dict()[self.method_parameter] if self.method_parameter
                 else _get_by_key_path(scene_to_dict(self.scene), self.parameter))
        overrides = {} if settings.resolution is None else {"camera.resolution": list(settings.resolution)}
        return SweepPoint(-1, value, value, with_overrides(self.scene, overrides))

    def _point(self, index: int, settings: RenderSettings) -> SweepPoint:
        value = self.values[index]
        overrides = {} if settings.resolution is None else {"camera.resolution": list(settings.resolution)}
        if self.method_parameter:
            return SweepPoint(index, value, value, with_overrides(self.scene, overrides),
                              ((self.method_parameter, value),))
        scene_value = _scene_value(value, self._reference)
        overrides[self.parameter] = scene_value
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


def load_sweeps(paths: Sequence[str | Path | Sweep]) -> list[Sweep]:
    """Load and validate every sweep (every point's scene included); names must differ (they name the files)."""
    sweeps = [p if isinstance(p, Sweep) else load_sweep(p) for p in paths]
    seen: dict[str, Path] = {}
    for sweep in sweeps:
        if sweep.name in seen:
            raise InputError(f"{sweep.path}: a sweep named {sweep.name!r} is already given ({seen[sweep.name]}); "
                             f"sweep names must differ")
        seen[sweep.name] = sweep.path
    return sweeps


def parse_sweep(data: dict[str, Any], path: str | Path = "sweep.toml") -> Sweep:
    """Validate a sweep given as the dict ``tomllib`` reads; ``path`` names it and anchors ``scene``."""
    path = Path(path)
    try:
        return _parse_root(data, KeyPath(path.name), path)
    except KeyPathError as error:
        raise InputError(str(error)) from None


def _parse_root(data: dict[str, Any], where: KeyPath, path: Path) -> Sweep:
    check_keys(data, _ROOT_KEYS, where)
    if "schema" not in data:
        where.fail(f"missing key 'schema' (this version reads schema = {SCHEMA})")
    if data["schema"] != SCHEMA or isinstance(data["schema"], bool):
        (where / "schema").fail(f"unsupported schema {show(data['schema'])} (this version reads {SCHEMA})")
    for key in ("scene", "parameter", "values", "methods", "failure"):
        if key not in data:
            where.fail(f"missing key '{key}'" if key != "failure" else "missing table [failure]")
    description = _text(data, "description", where)
    label = _text(data, "label", where)

    # the base scene, relative to the sweep file
    scene_name = data["scene"]
    if not isinstance(scene_name, str) or not scene_name or "\0" in scene_name:
        (where / "scene").fail(f"expected a path to a scene file, got {show(scene_name)}")
    scene_path = path.parent / scene_name
    if scene_path.is_dir():
        (where / "scene").fail(f"{scene_name!r} is a directory, not a scene file")
    try:
        scene = load_scene(scene_path)
    except SceneError as error:
        (where / "scene").fail(str(error))

    # the parameter and its reference value
    methods = _method_specs(data, where)
    plain = scene_to_dict(scene)
    relative_to = None
    parameter = data["parameter"]
    if isinstance(parameter, str) and parameter.startswith(PARAMS_PREFIX):
        current = _method_parameter(parameter[len(PARAMS_PREFIX):], methods, where / "parameter")
        if "relative_to" in data:
            (where / "relative_to").fail("does not apply to a method parameter (params.NAME)")
    else:
        parameter = _key_path(data, "parameter", plain, where)
        current = _get_by_key_path(plain, parameter)
        if isinstance(current, bool) or not isinstance(current, (int, float)):
            (where / "parameter").fail(f"{parameter} is not a number in {scene.path.name} (it is {show(current)})")
        if "relative_to" in data:
            relative_to = _key_path(data, "relative_to", plain, where)
            reference = _get_by_key_path(plain, relative_to)
            if isinstance(reference, bool) or not isinstance(reference, (int, float)) or reference == 0:
                (where / "relative_to").fail(f"{relative_to} must be a non-zero number in {scene.path.name}, "
                                             f"got {show(reference)}")

    values, scale = _values(data["values"], isinstance(current, int), where / "values")
    if "axis" in data:
        choice(data["axis"], AXES, where / "axis")
        if data["axis"] == "log" and min(values) <= 0:
            (where / "axis").fail("a log axis needs values > 0")
        scale = data["axis"]
    fresnel = ()
    if "fresnel" in data:
        if not has_glass(scene):
            (where / "fresnel").fail(f"only used with a glass or refracting mix material; {scene.path.name} has none")
        fresnel = _names(data, "fresnel", known_fresnel_modes(), where)
    failure = _failure(validate.table(data, "failure", where), where / "failure")
    groundtruth = _groundtruth(validate.table(data, "groundtruth", where, required=False), where / "groundtruth")
    render = _settings(validate.table(data, "render", where, required=False), where / "render", _RENDER_DEFAULT)
    quick = _settings(validate.table(data, "quick", where, required=False), where / "quick", _QUICK_DEFAULT)

    sweep = Sweep(path=path, scene=scene, parameter=parameter, values=values, methods=methods,
                  failure=failure, groundtruth=groundtruth, render=render, quick=quick, fresnel=fresnel, relative_to=relative_to,
                  label=label, description=description, scale=scale)
    # every point, at both settings, must give a valid scene (and valid method parameters)
    for settings in (render, quick):
        for index in range(len(values)):
            try:
                point = sweep._point(index, settings)
                for method in methods:
                    sweep.line_at(method, point)
            except SceneError as error:
                (where / "values" / index).fail(f"{show(values[index])} gives an invalid scene: {error}")
            except MethodError as error:
                (where / "values" / index).fail(f"{show(values[index])} is not a valid parameter: {error}")
    return sweep


# --------------------------------------------------------------------------- running

def line_label(method: MethodSpec | str, fresnel: str | None) -> str:
    """A curve's name: ``"per_pixel_eye"`` or ``"per_pixel_eye, fresnel schlick"`` (with the method's
    non-default parameters, ``"distance_map (layers=2)"``)."""
    name = method.label if isinstance(method, MethodSpec) else method
    return name if fresnel is None else f"{name}, fresnel {fresnel}"


@dataclass(frozen=True)
class SweepResult:
    """Scores of every line at every point.

    ``rows``: one dict per (point, line) with ``index``, ``value``, ``scene_value``, ``method``,
    ``fresnel``, ``label``, every score of :func:`compare.scoring.metrics.score`, ``failed`` (bool),
    ``nonfinite`` (NaN/Inf values in the method's image), ``nonfinite_reference`` and ``seconds``
    (the method's render, s), ``reference_integrator``, ``reference_floor_psnr_masked`` (the
    reference's own error as a masked PSNR; None where not measured), ``reference_floor`` (how it was
    measured) and ``at_floor`` (:func:`compare.scoring.metrics.at_floor`: the masked PSNR is the reference's,
    not the method's). ``breaking`` maps each line's label to its breaking point (the first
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


def sweep_cases(sweep: Sweep, *, quick: bool = False) -> list[engine.Case]:
    """The engine's cases of ``sweep`` (:func:`compare.engine.plans.sweep_cases`): every line at every
    point, untimed, each scored against the reference its ``[groundtruth]`` table names, with that
    reference's floor. Each case's tag is ``(point, method, fresnel)``."""
    settings = sweep.settings(quick)
    base = sweep.base_point(quick)
    points = [plans.PlannedPoint(point.index, point.scene, sweep.groundtruth.scene_at(point, base),
                                 tuple((sweep.line_at(method, point), mode, (point, method, mode))
                                       for method, mode in sweep.lines))
              for point in sweep.points(quick)]
    return plans.sweep_cases(sweep.name, points, ss=settings.ss, geometry=sweep.groundtruth.geometry, quick=quick)


def sweep_result(sweep: Sweep, results: Sequence[engine.CaseResult], *, quick: bool = False) -> SweepResult:
    """Rows and breaking points from the engine's results of :func:`sweep_cases` (same order).

    A failed case (its error is kept in the row) and a non-finite image are not scored: their
    scores are NaN and they count as failed.
    """
    rows, reference_seconds, seen = [], 0.0, set()
    for result in results:
        point, method, mode = result.case.tag
        if result.reference.get("key") not in seen:
            seen.add(result.reference.get("key"))
            reference_seconds += 0.0 if result.reference.get("cached") else result.reference.get("seconds") or 0.0
        scores = dict(result.scores)
        if not result.ok or not scores:
            scores = metrics.nan_scores()
        bad = result.nonfinite > 0 or result.nonfinite_reference > 0 or not result.ok
        floor = result.reference.get("noise_floor_psnr")
        rows.append(dict(index=point.index, value=point.value, scene_value=point.scene_value, method=method.name,
                         params=dict(result.case.method.params), fresnel=mode, label=line_label(method, mode),
                         **scores, failed=bad or sweep.failure.fails(scores[sweep.failure.key]),
                         nonfinite=result.nonfinite, nonfinite_reference=result.nonfinite_reference,
                         mask_pixels=int(np.sum(result.mask)) if result.mask is not None else 0,
                         reference_integrator=result.reference.get("integrator"),
                         reference_floor_psnr_masked=floor, reference_floor=result.reference.get("floor"),
                         at_floor=metrics.at_floor(scores["psnr_masked"], floor), error=result.error))
    result = SweepResult(sweep, quick, tuple(rows), {}, reference_seconds)
    breaking = {label: breaking_point(*result.curve(label), sweep.failure) for label in result.labels}
    return dataclasses.replace(result, breaking=breaking)


def _nonfinite(image) -> int:
    return int(np.size(image) - np.count_nonzero(np.isfinite(image)))


# --------------------------------------------------------------------------- field parsers

def _text(data: dict, key: str, where: KeyPath) -> str:
    return string(data[key], where / key, empty=True) if key in data else ""


_KEY_PATH = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\[\d+\])*(\.[A-Za-z_][A-Za-z0-9_]*(\[\d+\])*)*")
_KEY_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")


def _key_path(data: dict, key: str, plain: dict, where: KeyPath) -> str:
    value, where = data[key], where / key
    if not isinstance(value, str) or not _KEY_PATH.fullmatch(value):
        where.fail(f"expected a key path like 'objects[0].position[0]', got {show(value)}")
    if value.startswith("schema") or value.split(".")[0] in ("description",):
        where.fail(f"{value} cannot be swept")
    try:
        _get_by_key_path(plain, value)
    except LookupError:
        where.fail(f"no such key {value!r} in the base scene")
    return value


def _get_by_key_path(plain: dict, key_path: str):
    node = plain
    for name, index in _KEY_STEP.findall(key_path):
        try:
            node = node[name] if name else node[int(index)]
        except (KeyError, IndexError, TypeError):
            raise LookupError(key_path) from None
    return node


def _number(value, where: KeyPath) -> int | float:
    """A finite number, an integer no larger than a scene can use."""
    value = number(value, where)
    if isinstance(value, int) and abs(value) > _LARGEST_INT:
        where.fail(f"too large, got {show(value)}")
    return value


def _values(spec, integral: bool, where: KeyPath) -> tuple[tuple, str]:
    """The swept values (list or range table; rounded to integers when ``integral``) and the curve's x-axis scale."""
    if isinstance(spec, list):
        if not spec:
            where.fail("expected at least one value")
        if len(spec) > MAX_POINTS:
            where.fail(f"at most {MAX_POINTS} values, got {len(spec)}")
        values = tuple(_number(v, where / i) for i, v in enumerate(spec))
        scale = "log" if len(values) > 2 and min(values) > 0 and max(values) / min(values) >= 30 else "linear"
    elif isinstance(spec, dict):
        check_keys(spec, _RANGE_KEYS, where)
        for key in ("start", "stop", "num"):
            if key not in spec:
                where.fail(f"a range needs start, stop and num (missing '{key}')")
        start = _number(spec["start"], where / "start")
        stop = _number(spec["stop"], where / "stop")
        num = integer(spec["num"], where / "num", lo=1, hi=MAX_POINTS)
        scale = choice(spec.get("scale", "linear"), SCALES, where / "scale")
        if scale == "log":
            if start <= 0 or stop <= 0:
                where.fail(f"a log range needs start and stop > 0, got {start:g} and {stop:g}")
            points = np.geomspace(start, stop, num)
        else:
            points = np.linspace(start, stop, num)
        if integral:
            values = tuple(dict.fromkeys(int(round(p)) for p in points))
        else:
            values = tuple(float(f"{p:.12g}") for p in points)   # 0.3, not 0.30000000000000004
    else:
        where.fail(f"expected a list of numbers or a range table {{start, stop, num}}, got {show(spec)}")
    steps = [b - a for a, b in zip(values, values[1:])]
    if not (all(s > 0 for s in steps) or all(s < 0 for s in steps)):
        where.fail("must be strictly increasing or strictly decreasing")
    return values, scale


def _names(data: dict, key: str, known: tuple[str, ...], where: KeyPath) -> tuple[str, ...]:
    names, where = data[key], where / key
    if isinstance(names, str):
        names = [names]
    if not isinstance(names, list) or not names:
        where.fail(f"expected a non-empty list of names, got {show(names)}")
    for i, name in enumerate(names):
        if name not in known:
            close = difflib.get_close_matches(str(name), known, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            (where / i).fail(f"unknown {key.rstrip('s')} {show(name)}{hint}; expected one of {', '.join(known)}")
    if len(set(names)) != len(names):
        where.fail("names must not repeat")
    return tuple(names)


def _method_specs(data: dict, where: KeyPath) -> tuple[MethodSpec, ...]:
    """``methods``: names, or tables ``{ name = "...", <parameter> = value, ... }``, each validated."""
    entries, where = data["methods"], where / "methods"
    if isinstance(entries, (str, dict)):
        entries = [entries]
    if not isinstance(entries, list) or not entries:
        where.fail(f"expected a non-empty list of method names or tables, got {show(entries)}")
    specs = []
    for i, entry in enumerate(entries):
        params = {}
        if isinstance(entry, dict):
            params = dict(entry)
            if "name" not in params:
                (where / i).fail("a method table needs name = \"<method>\"")
            name = params.pop("name")
            at = where / i / "name"
        else:
            name, at = entry, where / i
        if not isinstance(name, str):
            at.fail(f"expected a method name, got {show(name)}")
        try:
            method = registry.get(name)
        except MethodError as error:
            at.fail(str(error))
        for key, value in params.items():          # each parameter named by its key path
            try:
                method.param(key).validate(value)
            except MethodError as error:
                (where / i / key).fail(str(error).removeprefix(f"{key}: ").removeprefix(f"method {method.name} "))
        specs.append(registry.spec(method, params))
    if len(set(specs)) != len(specs):
        where.fail("methods must not repeat")
    return tuple(specs)


def _method_parameter(name: str, methods: Sequence[MethodSpec], where: KeyPath):
    """The base value of the swept method parameter ``name`` (every method must declare it)."""
    for i, method in enumerate(methods):
        if name not in method.param_dict():
            try:
                method.method.param(name)
            except MethodError as error:
                where.fail(str(error))
    current = methods[0].param_dict()[name]
    if isinstance(current, bool) or not isinstance(current, (int, float)):
        where.fail(f"params.{name} is not a number (it is {show(current)})")
    return current


def _failure(table: dict, where: KeyPath) -> Failure:
    check_keys(table, ("metric", "masked", "threshold"), where, required=("threshold",))
    metric = choice(table.get("metric", Failure.metric), METRICS, where / "metric")
    masked = boolean(table.get("masked", Failure.masked), where / "masked")
    threshold = float(_number(table["threshold"], where / "threshold"))
    if metric in ("ssim", "flip", "hdr_flip") and not 0 <= threshold <= 1:
        (where / "threshold").fail(f"a {metric} threshold must be in [0, 1], got {threshold:g}")
    if metric in ("relmse", "ev_error") and threshold < 0:
        (where / "threshold").fail(f"a {metric} threshold must be >= 0, got {threshold:g}")
    return Failure(metric=metric, threshold=threshold, masked=masked)


def _groundtruth(table: dict, where: KeyPath) -> GroundTruth:
    check_keys(table, ("scene", "geometry"), where)
    values = {}
    for key, options in (("scene", GROUNDTRUTH_SCENES), ("geometry", GROUNDTRUTH_GEOMETRIES)):
        if key in table:
            values[key] = choice(table[key], options, where / key)
    return GroundTruth(**values)


def _settings(table: dict, where: KeyPath, default: RenderSettings) -> RenderSettings:
    quick = where.key == "quick"
    check_keys(table, ("resolution", "ss") + (("points",) if quick else ()), where)
    values = {}
    if "resolution" in table:
        resolution = table["resolution"]
        if not isinstance(resolution, list) or len(resolution) != 2:
            (where / "resolution").fail(f"expected [width, height], got {show(resolution)}")
        values["resolution"] = tuple(integer(v, where / "resolution", lo=16, hi=4096) for v in resolution)
    if "ss" in table:
        values["ss"] = integer(table["ss"], where / "ss", lo=1, hi=16)
    if "points" in table:
        values["points"] = integer(table["points"], where / "points", lo=1, hi=MAX_POINTS)
    return dataclasses.replace(default, **values)
