"""The accuracy baseline's file: cases, levels and settings, read and written (``reports/thresholds.toml``).

Thresholds file
---------------
TOML, ``schema = 1``: ``[settings]`` (what was measured: width, method ``ss``, reference
integrator and ``ss``, variant, versions), ``[calibration]`` (how the margins were set, and the
noise figures), and one ``[[case]]`` per scene x method with a table per metric::

    [[case]]
    scene = "glass_sphere"
    method = "per_pixel_eye"
    fresnel = "exact"
    psnr_masked = { warn = 27.41, fail = 26.91, mean = 27.91, sigma = 0.012 }

The loader is strict: a TOML syntax error, an unknown key, a wrong type, a missing level, a warn
level on the wrong side of its fail level or a duplicate case raises
:class:`~compare.errors.InputError` whose one-line message names the file and the key path.

The file is written with tomlkit (:func:`write_thresholds`), keeping the comment block an existing
file starts with. The levels' meaning and how they are set: :mod:`compare.baseline.check`, :mod:`compare.baseline.calibration`.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping

import tomlkit

from envmap_core.files import write_text
from envmap_core import validate
from envmap_core.validate import KeyPath, KeyPathError, boolean, check_keys, read_toml, show, string

from compare.errors import InputError
from compare.scoring.metrics import HIGHER_IS_BETTER, higher_is_better

__all__ = [
    "SCHEMA", "METRICS", "HDR_METRICS", "WARN_SIGMAS", "FAIL_SIGMAS", "WARN_FLOOR", "FAIL_FLOOR", "DECIMALS",
    "PSNR_CAP", "OK", "BETTER", "WARN", "FAIL", "NOTE", "EXIT_CODES", "CaseKey", "Limit", "Entry", "Settings",
    "Calibration", "Thresholds", "parse_thresholds", "load_thresholds", "dump_thresholds", "write_thresholds",
    "SHIPPED_PACKAGE_DIR", "shipped_thresholds",
]

SCHEMA = 1
# the metrics the baseline holds; HDR_METRICS only for a case whose reference exceeds 1 (HDR-FLIP is not computed
# elsewhere; the EV error is, but there the clipped scores already see how much light an image has)
METRICS = ("psnr_masked", "ssim_masked", "flip_masked", "hdr_flip_masked", "ev_error_masked")
HDR_METRICS = ("hdr_flip_masked", "ev_error_masked")
WARN_SIGMAS = 2.0
FAIL_SIGMAS = 3.0
# the smallest margins (EV error: 0.03 / 0.06 EV, about 2 % / 4 % of the light)
WARN_FLOOR = {"psnr": 0.5, "ssim": 0.005, "flip": 0.005, "hdr_flip": 0.005, "relmse": 0.005, "ev_error": 0.03}
FAIL_FLOOR = {"psnr": 1.0, "ssim": 0.01, "flip": 0.01, "hdr_flip": 0.01, "relmse": 0.01, "ev_error": 0.06}
DECIMALS = {"psnr": 2, "ssim": 4, "flip": 4, "hdr_flip": 4, "relmse": 4, "ev_error": 3}   # levels are rounded to these
# dB: the PSNR of 8-bit quantization error, 10 log10(12 * 255^2); calibration samples above it count as it
PSNR_CAP = 10.0 * math.log10(12.0 * 255.0 ** 2)

OK, WARN, FAIL, NOTE = "ok", "warn", "fail", "note"
BETTER = "better"          # a row's status: passes, and beats the baseline by more than the warn margin (a note)
EXIT_CODES = {OK: 0, WARN: 1, FAIL: 2}                     # OpenImageIO idiff's


def _family(metric: str) -> str:
    return metric.removesuffix("_masked")


# ---------------------------------------------------------------------------- the model

@dataclass(frozen=True, order=True)
class CaseKey:
    """One rendered case: a scene (file stem), a method of ``envmap_core.render.METHODS``, and the
    Fresnel mode for scenes where it matters (None elsewhere)."""
    scene: str
    method: str
    fresnel: str | None = None

    @property
    def id(self) -> str:
        """``scene/method`` or ``scene/method/fresnel``: the name used in tables and messages."""
        return "/".join(part for part in (self.scene, self.method, self.fresnel) if part is not None)

    @property
    def slug(self) -> str:
        """The id as a file-name stem (``scene__method__fresnel``)."""
        return self.id.replace("/", "__")


@dataclass(frozen=True)
class Limit:
    """The warn and fail levels of one metric; ``mean`` and ``sigma`` are what they came from."""
    metric: str
    warn: float
    fail: float
    mean: float | None = None
    sigma: float | None = None

    @property
    def direction(self) -> str:
        """"min" (the levels are minimums: higher is better, :func:`compare.scoring.metrics.higher_is_better`)
        or "max"."""
        return "min" if higher_is_better(self.metric) else "max"

    def status(self, value: float) -> str:
        """OK, WARN or FAIL for ``value``; a value equal to a level passes it, NaN fails."""
        if math.isnan(value):
            return FAIL
        worse = (lambda level: value < level) if self.direction == "min" else (lambda level: value > level)
        return FAIL if worse(self.fail) else WARN if worse(self.warn) else OK

    def better(self, value: float) -> bool:
        """True when ``value`` lies beyond ``mean`` on the good side by more than the warn margin."""
        if self.mean is None or not math.isfinite(self.mean) or math.isnan(value):
            return False
        margin = abs(self.mean - self.warn)
        if _family(self.metric) == "psnr":
            value = min(value, PSNR_CAP)          # as the calibration counts it
        if self.direction == "min":
            return value > self.mean + margin
        return value < self.mean - margin


@dataclass(frozen=True)
class Entry:
    """The limits of one case, by metric name."""
    key: CaseKey
    limits: Mapping[str, Limit]


@dataclass(frozen=True)
class Settings:
    """What a set of values was measured at; two runs compare only when these agree."""
    width: int | None                    # render width, px, each scene's aspect kept (None: the scene's own)
    ss: int                              # cube-map methods' sub-pixel grid, ss x ss per pixel
    integrator: str                      # ground truth: "deterministic" | "path"
    groundtruth_ss: int                  # ground truth's sub-pixel grid (deterministic) or spp (path)
    quick: bool = True                   # the CLI's --quick settings
    variant: str = ""                    # Mitsuba variant of the ground truth
    versions: Mapping[str, str] = field(default_factory=dict)   # package -> version

    COMPARED = ("width", "ss", "integrator", "groundtruth_ss", "quick")

    def mismatches(self, other: "Settings") -> list[str]:
        """``key: this vs other`` for each compared setting that differs."""
        return [f"{name} {show(getattr(self, name))} vs {show(getattr(other, name))}"
                for name in self.COMPARED if getattr(self, name) != getattr(other, name)]


@dataclass(frozen=True)
class Calibration:
    """How the margins were set, and the noise measured (for the record; the check reads the levels)."""
    shifts_px: tuple[tuple[float, float], ...] = ()   # views scored (camera turned by x, y pixels)
    method_repeats: int = 0                  # renders per case
    method_max_abs_diff: float = 0.0         # largest |difference| between repeat renders of a case
    thread_counts: tuple[int, ...] = ()      # drjit LLVM thread counts every case was rendered at
    # path-traced references (rough scenes): the seed sets each such case was also scored against, the
    # random streams another variant or sampler would draw
    reference_seeds: tuple[tuple[int, ...], ...] = ()
    warn_sigmas: float = WARN_SIGMAS
    fail_sigmas: float = FAIL_SIGMAS
    warn_floor: Mapping[str, float] = field(default_factory=lambda: dict(WARN_FLOOR))
    fail_floor: Mapping[str, float] = field(default_factory=lambda: dict(FAIL_FLOOR))
    sigma_max: Mapping[str, float] = field(default_factory=dict)     # metric -> largest sigma of any case
    sigma_median: Mapping[str, float] = field(default_factory=dict)  # metric -> median sigma over cases


@dataclass(frozen=True)
class Thresholds:
    """A thresholds file: settings, calibration and one entry per case."""
    settings: Settings
    entries: tuple[Entry, ...]
    calibration: Calibration = field(default_factory=Calibration)
    path: Path | None = None

    def entry(self, key: CaseKey) -> Entry | None:
        return next((e for e in self.entries if e.key == key), None)


# ---------------------------------------------------------------------------- loading

def _keys(table: dict, required: Iterable[str], optional: Iterable[str], where: KeyPath):
    required = tuple(required)
    check_keys(table, required + tuple(optional), where, required=required)


def _number(value, where: KeyPath, *, finite=True, minimum=None) -> float:
    return float(validate.number(value, where, finite=finite, lo=-math.inf if minimum is None else minimum))


def _integer(value, where: KeyPath, *, minimum=1) -> int:
    return validate.integer(value, where, lo=minimum)


def _metric_table(table: dict, where: KeyPath) -> dict[str, float]:
    for key in table:
        if _family(key) not in WARN_FLOOR:
            (where / key).fail(f"unknown metric (expected one of {', '.join(WARN_FLOOR)})")
    return {key: _number(v, where / key, minimum=0.0) for key, v in table.items()}


def parse_thresholds(data: dict, path: str | Path = "thresholds.toml") -> Thresholds:
    """Build :class:`Thresholds` from parsed TOML ``data``; ``path`` names the file in messages.

    Raises
    ------
    InputError
        One line, ``<file>: <key path>: <what is wrong>``.
    """
    path = Path(path)
    try:
        return _parse_root(data, KeyPath(path.name), path)
    except KeyPathError as error:
        raise InputError(str(error)) from None


SHIPPED_PACKAGE_DIR = "shipped"     # compare/baseline/shipped/ in a wheel: pyproject.toml maps reports/ there
_CHECKOUT_THRESHOLDS = Path(__file__).resolve().parent.parent.parent / "reports" / "thresholds.toml"


def shipped_thresholds(*, for_writing: bool = False) -> Path:
    """The committed baseline, ``reports/thresholds.toml``, from any folder.

    In a source checkout (and an editable install) it is the repository's file, the one
    ``check --update`` rewrites; an installed wheel carries it as the read-only package data
    ``compare/baseline/shipped/thresholds.toml`` (found through :mod:`importlib.resources`).

    Raises
    ------
    InputError
        With ``for_writing`` outside a source checkout (the package's copy is not to be rewritten),
        or when neither file is there (a broken installation).
    """
    if _CHECKOUT_THRESHOLDS.is_file():
        return _CHECKOUT_THRESHOLDS
    installed = Path(str(importlib.resources.files(__package__) / SHIPPED_PACKAGE_DIR / "thresholds.toml"))
    if for_writing:
        raise InputError(f"{installed}: the installed package's baseline is not rewritten; name the file to "
                         f"write with --thresholds FILE")
    if installed.is_file():
        return installed
    raise InputError(f"the shipped baseline is missing (looked for {_CHECKOUT_THRESHOLDS} and {installed}): "
                     f"reinstall envmap-compare, or name one with --thresholds FILE")


def load_thresholds(path: str | Path) -> Thresholds:
    """Read and validate a thresholds file (see the module docstring); InputError on any problem."""
    path = Path(path)
    kind = "thresholds file (write one with `envmap-compare check --update`)"
    return parse_thresholds(read_toml(path, error=InputError, kind=kind), path)


def _parse_root(data: dict, where: KeyPath, path: Path) -> Thresholds:
    _keys(data, ("schema", "settings", "case"), ("calibration",), where)
    if data["schema"] != SCHEMA:
        (where / "schema").fail(f"unsupported schema {show(data['schema'])} (this version reads {SCHEMA})")
    settings = _parse_settings(validate.table(data, "settings", where), where / "settings")
    calibration = (_parse_calibration(validate.table(data, "calibration", where), where / "calibration")
                   if "calibration" in data else Calibration())
    cases = data["case"]
    if not isinstance(cases, list) or not all(isinstance(c, dict) for c in cases):
        (where / "case").fail("expected an array of tables [[case]]")
    entries, seen = [], set()
    for i, table in enumerate(cases):
        entry = _parse_case(table, where / "case" / i)
        if entry.key in seen:
            (where / "case" / i).fail(f"duplicate case {entry.key.id!r}")
        seen.add(entry.key)
        entries.append(entry)
    return Thresholds(settings, tuple(entries), calibration, path)


def _parse_settings(table: dict, where: KeyPath) -> Settings:
    _keys(table, ("ss", "integrator", "groundtruth_ss"), ("width", "quick", "variant", "versions"), where)
    width = _integer(table["width"], where / "width") if "width" in table else None
    versions = validate.table(table, "versions", where, required=False)
    return Settings(width=width, ss=_integer(table["ss"], where / "ss"),
                    integrator=string(table["integrator"], where / "integrator"),
                    groundtruth_ss=_integer(table["groundtruth_ss"], where / "groundtruth_ss"),
                    quick=boolean(table.get("quick", True), where / "quick"),
                    variant=string(table["variant"], where / "variant") if "variant" in table else "",
                    versions={k: string(v, where / "versions" / k) for k, v in versions.items()})


def _parse_calibration(table: dict, where: KeyPath) -> Calibration:
    names = [f.name for f in dataclasses.fields(Calibration)]
    _keys(table, (), names, where)
    values = {}
    for name, value in table.items():
        at = where / name
        if name == "shifts_px":
            if not isinstance(value, list) or not all(isinstance(v, list) and len(v) == 2 for v in value):
                at.fail(f"expected a list of [x, y] pixel offsets, got {show(value)}")
            values[name] = tuple((_number(v[0], at / i), _number(v[1], at / i)) for i, v in enumerate(value))
        elif name == "method_repeats":
            values[name] = _integer(value, at, minimum=0)
        elif name == "thread_counts":
            if not isinstance(value, list):
                at.fail(f"expected a list of thread counts, got {show(value)}")
            values[name] = tuple(_integer(v, at / i, minimum=1) for i, v in enumerate(value))
        elif name == "reference_seeds":
            if not isinstance(value, list) or not all(isinstance(v, list) and v for v in value):
                at.fail(f"expected a list of seed lists, got {show(value)}")
            values[name] = tuple(tuple(_integer(seed, at / i, minimum=0) for seed in v) for i, v in enumerate(value))
        elif name in ("method_max_abs_diff", "warn_sigmas", "fail_sigmas"):
            values[name] = _number(value, at, minimum=0.0)
        else:
            values[name] = _metric_table(validate.table(table, name, where), at)
    return Calibration(**values)


def _parse_case(table: dict, where: KeyPath) -> Entry:
    metrics = [key for key in table if key not in ("scene", "method", "fresnel")]
    for key in metrics:
        if _family(key) not in HIGHER_IS_BETTER:
            (where / key).fail(f"unknown key (expected scene, method, fresnel or a metric: {', '.join(METRICS)})")
    _keys(table, ("scene", "method"), ("fresnel", *metrics), where)
    if not metrics:
        where.fail(f"no metric: give at least one of {', '.join(METRICS)}")
    key = CaseKey(string(table["scene"], where / "scene"), string(table["method"], where / "method"),
                  string(table["fresnel"], where / "fresnel") if "fresnel" in table else None)
    return Entry(key, {metric: _parse_limit(metric, validate.table(table, metric, where), where / metric)
                       for metric in metrics})


def _parse_limit(metric: str, table: dict, where: KeyPath) -> Limit:
    _keys(table, ("warn", "fail"), ("mean", "sigma"), where)
    limit = Limit(metric, _number(table["warn"], where / "warn"), _number(table["fail"], where / "fail"),
                  _number(table["mean"], where / "mean", finite=False) if "mean" in table else None,
                  _number(table["sigma"], where / "sigma", minimum=0.0) if "sigma" in table else None)
    if limit.direction == "min" and limit.warn < limit.fail:
        (where / "warn").fail(f"a minimum's warn level must be >= its fail level, got {limit.warn:g} < {limit.fail:g}")
    if limit.direction == "max" and limit.warn > limit.fail:
        (where / "warn").fail(f"a maximum's warn level must be <= its fail level, got {limit.warn:g} > {limit.fail:g}")
    return limit


# ---------------------------------------------------------------------------- writing

_HEADER = """\
# Accuracy baseline of the cube-map methods against the ray-traced reference.
# Written by `envmap-compare check --update` (see reports/README.md); `envmap-compare check` compares
# a run at [settings] against it: below a minimum's (above a maximum's) warn level -> exit 1, fail
# level -> exit 2. Metrics inside the object mask: psnr_masked (dB) and ssim_masked are minimums,
# flip_masked, and for scenes whose reference exceeds 1 hdr_flip_masked and ev_error_masked (EV),
# maximums. mean and sigma: the calibration samples each pair of levels came from.
"""


def _inline(mapping: Mapping) -> "tomlkit.items.InlineTable":
    table = tomlkit.inline_table()
    table.update(mapping)
    return table


def _item(value, comment: str | None = None):
    item = tomlkit.item(value)
    if comment:
        item.comment(comment)
    return item


def dump_thresholds(thresholds: Thresholds, *, header: str | None = None) -> str:
    """The thresholds as TOML text (written with tomlkit); :func:`parse_thresholds` of it gives back
    equal thresholds. ``header`` replaces the leading comment block (default :data:`_HEADER`)."""
    s, c = thresholds.settings, thresholds.calibration
    doc = tomlkit.document()
    for line in (header or _HEADER).strip("\n").splitlines():
        doc.add(tomlkit.comment(line.removeprefix("#").removeprefix(" ")))
    doc.add(tomlkit.nl())
    doc.add("schema", SCHEMA)
    settings = tomlkit.table()
    settings.comment("what the values were measured at; a check at other settings is refused")
    settings.add("quick", s.quick)
    if s.width is not None:
        settings.add("width", _item(s.width, "px, every scene's aspect kept"))
    else:
        settings.add(tomlkit.comment("no width: every scene at its own resolution"))
    settings.add("ss", _item(s.ss, "cube-map methods: ss x ss sub-pixels"))
    settings.add("integrator", _item(s.integrator, "ground truth"))
    settings.add("groundtruth_ss", _item(s.groundtruth_ss, "ground truth's sub-pixel grid (deterministic) or spp (path)"))
    if s.variant:
        settings.add("variant", s.variant)
    if s.versions:
        settings.add("versions", _inline(dict(s.versions)))
    doc.add("settings", settings)
    calibration = tomlkit.table()
    calibration.comment("how the margins were set (see compare/check.py) and the noise measured")
    calibration.add("shifts_px", _item([[float(x), float(y)] for x, y in c.shifts_px],
                                       "views scored: camera turned by [x, y] px"))
    calibration.add("method_repeats", _item(c.method_repeats, "renders of each case by the cube-map method"))
    calibration.add("method_max_abs_diff", _item(float(c.method_max_abs_diff), "between those renders: deterministic"))
    if c.thread_counts:
        calibration.add("thread_counts", _item(list(c.thread_counts),
                                               "drjit LLVM threads each case (method and reference) was rendered at"))
    if c.reference_seeds:
        calibration.add("reference_seeds", _item([list(seeds) for seeds in c.reference_seeds],
                                                 "path-traced references: the seed sets each such case was scored against"))
    calibration.add("warn_sigmas", float(c.warn_sigmas))
    calibration.add("fail_sigmas", float(c.fail_sigmas))
    floor = _inline({k: float(v) for k, v in c.warn_floor.items()})
    floor.comment("smallest margins")
    calibration.add("warn_floor", floor)
    calibration.add("fail_floor", _inline({k: float(v) for k, v in c.fail_floor.items()}))
    if c.sigma_median:
        median = _inline({k: float(v) for k, v in c.sigma_median.items()})
        median.comment("over the cases")
        calibration.add("sigma_median", median)
    if c.sigma_max:
        calibration.add("sigma_max", _inline({k: float(v) for k, v in c.sigma_max.items()}))
    doc.add("calibration", calibration)
    cases = tomlkit.aot()
    for entry in sorted(thresholds.entries, key=lambda e: (e.key.scene, e.key.method, e.key.fresnel or "")):
        case = tomlkit.table()
        case.add("scene", entry.key.scene)
        case.add("method", entry.key.method)
        if entry.key.fresnel is not None:
            case.add("fresnel", entry.key.fresnel)
        for metric, limit in entry.limits.items():
            fields = {"warn": float(limit.warn), "fail": float(limit.fail)}
            if limit.mean is not None:
                fields["mean"] = float(limit.mean)
            if limit.sigma is not None:
                fields["sigma"] = float(limit.sigma)
            case.add(metric, _inline(fields))
        cases.append(case)
    doc.add("case", cases)
    return tomlkit.dumps(doc)


def _leading_comments(path: Path) -> str | None:
    """The comment block a thresholds file starts with (kept when the file is rewritten), or None."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError:
        return None
    block = []
    for line in lines:
        if not line.startswith("#"):
            break
        block.append(line)
    return "\n".join(block) + "\n" if block else None


def write_thresholds(thresholds: Thresholds, path: str | Path) -> None:
    """Write :func:`dump_thresholds` to ``path`` atomically: a temporary file beside it, then a rename."""
    path = Path(path)
    text = dump_thresholds(thresholds, header=_leading_comments(path))
    parse_thresholds(tomllib.loads(text), path)          # never write a file the loader would refuse
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, text)


