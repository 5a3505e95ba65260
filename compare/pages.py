"""HTML pages from Jinja2 templates: the report's and the sweep page's own (``compare/report/templates``,
``compare/sweeps/templates``) extend the shared ``base.html`` and ``report.css`` (``compare/templates``).

The viewers of the pages show linear images at any exposure: :func:`linear_script` writes a page's
linear images (:func:`encode_linear`) as a script file the page loads with ``<script src>`` (a page
opened from ``file://`` may load scripts beside it, but not ``fetch()`` them); the page's
``display.js`` decodes them and applies the display transform.

Files kept by content: the pages' images (:func:`write_png`, :func:`write_error_map`,
:func:`write_error_figure`, :func:`write_colorbar`), linear scripts (:func:`write_linear`) and charts
(:func:`keep`, the charts' modules) are written only when what decides them changed since they were written
(:func:`write_unless_current`): their inputs, and the code and libraries that draw them
(:func:`drawing_code`). A rerun of the report with nothing changed writes its HTML, JSON and CSV again,
and no image. The key and each file's size and modification time are kept in a stamp beside the first
file (``.<name>.key``); a file replaced, touched or removed since is written again.

Autoescaping is on: every value a template prints is HTML-escaped unless marked ``safe`` (the
inline CSS, JS and the JSON data block, which the caller makes safe to embed). Number formats are
filters, so a template reads like the page: ``{{ e.seconds | ms }}``, ``{{ e.psnr | f(2) }}``.
"""

from __future__ import annotations

import base64
import functools
import hashlib
import importlib.metadata
import importlib.util
import json
import math
import os
import zlib
from importlib import resources
from pathlib import Path

import jinja2

from dataclasses import dataclass

import numpy as np

from envmap_core.files import write_text
from envmap_core.image_io import srgb8, write_image

from compare.errors import InputError
from compare.scoring import display as display_transform
from compare.scoring import errormaps, metrics

__all__ = ["render_page", "asset", "page_folder", "ms", "fixed", "number", "json_safe",
           "LINEAR_FORMAT", "LINEAR_FORMAT_DOC", "encode_linear", "decode_linear", "linear_script", "viewer_script",
           "ViewerImage", "write_viewer", "write_unless_current", "drawing_code", "content_key", "keep", "write_png",
           "write_error_map", "write_error_figure", "write_colorbar", "write_linear"]


def ms(seconds) -> str:
    """``12.3 ms`` below a second, ``1.23 s`` above; ``–`` for None or NaN."""
    if seconds is None or (isinstance(seconds, float) and not math.isfinite(seconds)):
        return "–"
    return f"{seconds * 1e3:.1f} ms" if seconds < 1 else f"{seconds:.2f} s"


def fixed(value, digits: int = 2) -> str:
    """``digits`` decimals; ``–`` for None, NaN and infinities."""
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def number(value, digits: int = 3) -> str:
    """``digits`` significant digits for floats (``—`` for None, ``n/a`` for NaN); others as they are."""
    if value is None:
        return "—"
    if isinstance(value, float) and math.isnan(value):
        return "n/a"
    return f"{value:.{digits}g}" if isinstance(value, float) else str(value)


def json_safe(value):
    """``value`` ready for ``json.dumps(..., allow_nan=False)``: NaN and ±Inf (empty masks, identical
    images) as None (JSON has no such numbers), numpy scalars as Python numbers, tuples as lists, dict
    keys as strings; nested dicts and lists converted throughout."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return json_safe(value.item())
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


@functools.cache
def _environment(package: str) -> jinja2.Environment:
    loader = jinja2.ChoiceLoader([jinja2.PackageLoader(package, "templates"),
                                  jinja2.PackageLoader("compare", "templates")])
    env = jinja2.Environment(loader=loader,
                             autoescape=jinja2.select_autoescape(["html"], default=True),
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True)
    env.filters.update(ms=ms, f=fixed, number=number, g=lambda v: f"{v:g}")
    return env


def asset(name: str, package: str = "compare") -> str:
    """The text of ``<package>/templates/<name>`` (the CSS and JS inlined into the pages)."""
    return resources.files(package).joinpath("templates", name).read_text(encoding="utf-8")


def viewer_script() -> str:
    """The JavaScript of the pages' image viewer (``templates/viewer.html``), to inline: the display
    transform (``compare/templates/display.js``), then the viewer (``compare/report/templates/report.js``)."""
    return asset("display.js") + "\n" + asset("report.js", "compare.report")


def render_page(package: str, template: str, **context) -> str:
    """``template`` of ``<package>/templates`` rendered with ``context`` (plus ``style``, the shared CSS)."""
    context.setdefault("style", asset("report.css"))
    return _environment(package).get_template(template).render(**context)


def page_folder(out_dir, what: str) -> Path:
    """``out_dir`` (and its parents) created for a page; InputError in one line naming it and ``what`` it is
    for ("the report folder") when it cannot be."""
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InputError(f"{out_dir}: cannot create {what} ({error.strerror or error})") from None
    return out_dir


# ---------------------------------------------------------------------------- linear images for the viewer

LINEAR_FORMAT = "half12-zlib-base64"
LINEAR_FORMAT_DOC = """\
One linear RGB image [H, W, 3], row 0 at the top, for the viewers (``display.js`` decodes it):

1. values clipped to [0, 65280] (negative ones show as black under every tone map; NaN as 0, as in
   the PNG; 65280 is the largest half float with 7 mantissa bits), rounded to IEEE half floats with
   7 of their 10 mantissa bits (relative step 2^-7 or finer, below an 8-bit sRGB step of 2^-6.8 or
   more), as 12-bit codes: the half's bits >> 3;
2. each value nudged by one code towards the float where rounding moved it into another 8-bit sRGB
   code: at 0 EV with the clip tone map the page shows exactly the PNG's bytes;
3. two planes of H*W*3 bytes: the codes' low 8 bits, then their high 4 bits;
4. zlib (RFC 1950) at level 9, then base64.
"""
_HALF_MAX = 65504.0
_DROPPED_BITS = 3          # of the half's 10 mantissa bits


def _codes_to_float(codes: np.ndarray) -> np.ndarray:
    return (codes.astype(np.uint16) << _DROPPED_BITS).view(np.float16).astype(np.float32)


def encode_linear(image_linear) -> str:
    """The page's text of a linear image, :data:`LINEAR_FORMAT` (its steps: ``LINEAR_FORMAT_DOC``).

    Parameters
    ----------
    image_linear : array_like, float [H, W, 3]
        Linear RGB, row 0 at the top.

    Returns
    -------
    str
        base64 (ASCII) of the zlib stream of the two byte planes.
    """
    image = np.asarray(image_linear, dtype=np.float32)
    if image.ndim != 3 or image.shape[-1] != 3:
        raise ValueError(f"expected a linear image of shape [H, W, 3], got {image.shape}")
    image = np.clip(np.nan_to_num(image, nan=0.0, posinf=_HALF_MAX), 0.0, _HALF_MAX)
    # round to the 12-bit grid (the half's code is monotonic in the value: round the code)
    half = image.astype(np.float16).view(np.uint16).astype(np.int32)
    codes = np.minimum((half + (1 << _DROPPED_BITS - 1)) >> _DROPPED_BITS, 0x7BFF >> _DROPPED_BITS)
    # one code towards the value where rounding crossed into another 8-bit code
    moved = srgb8(_codes_to_float(codes)) != srgb8(image)
    step = np.where(_codes_to_float(codes) > image, -1, 1)
    codes = np.where(moved, codes + step, codes)
    planes = np.concatenate([(codes & 0xFF).astype(np.uint8).ravel(), (codes >> 8).astype(np.uint8).ravel()])
    return base64.b64encode(zlib.compress(planes.tobytes(), 9)).decode("ascii")


def decode_linear(text: str, shape: tuple[int, int]) -> np.ndarray:
    """The linear image of :func:`encode_linear`'s ``text``: float32 [H, W, 3] for ``shape`` (H, W)."""
    planes = np.frombuffer(zlib.decompress(base64.b64decode(text)), dtype=np.uint8)
    count = shape[0] * shape[1] * 3
    codes = planes[:count].astype(np.uint16) | (planes[count:].astype(np.uint16) << 8)
    return _codes_to_float(codes).reshape(shape[0], shape[1], 3)


def linear_script(images) -> str:
    """The script file (JavaScript) that hands a page's linear images to its viewers.

    ``images`` maps each image's key (the viewer item's ``linear``) to its linear float [H, W, 3]
    image; the script adds them, :func:`encode_linear`'d, to ``window.envmapLinear``.
    """
    lines = ["// linear images of the page's viewers (" + LINEAR_FORMAT + ", compare/pages.py)",
             "window.envmapLinear = window.envmapLinear || {};"]
    lines += [f"window.envmapLinear[{json.dumps(key)}] = \"{encode_linear(image)}\";" for key, image in images.items()]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- files kept by content

def _stamp_path(path: str) -> str:
    folder, name = os.path.split(os.path.abspath(path))
    return os.path.join(folder, f".{name}.key")


def _file_state(path: str) -> list[int] | None:
    try:
        status = os.stat(path)
    except OSError:
        return None
    return [status.st_size, status.st_mtime_ns]


def write_unless_current(paths, key: str, write) -> bool:
    """Call ``write()``, which writes every file of ``paths``, unless they hold what ``key`` names.

    ``key`` names the files' content (a digest of everything that decides it, the caller's). The
    files are current when the stamp beside the first one (``.<name>.key``) holds ``key`` and the
    size and modification time each file had when it was written: a file another writer replaced,
    touched or removed since is not. Returns whether ``write`` ran. The stamp is written after
    ``write`` returns, atomically; an error leaves the previous stamp, which then no longer matches
    a file ``write`` replaced.
    """
    paths = [os.fspath(p) for p in paths]
    if not paths:
        raise ValueError("write_unless_current needs at least one path")
    stamp = _stamp_path(paths[0])
    try:
        with open(stamp, encoding="utf-8") as file:
            recorded = json.load(file)
    except (OSError, ValueError):
        recorded = None
    states = [_file_state(p) for p in paths]
    if (isinstance(recorded, dict) and recorded.get("key") == key and None not in states
            and recorded.get("files") == states):
        return False
    write()
    states = [_file_state(p) for p in paths]
    if None in states:
        raise FileNotFoundError(f"{paths[states.index(None)]}: the writer did not write it")
    write_text(stamp, json.dumps({"key": key, "files": states}) + "\n")
    return True


#: the modules whose code draws the pages' images and charts (their sources are in every key)
DRAWING_MODULES = ("envmap_core.image_io", "compare.pages", "compare.scoring.errormaps", "compare.report.charts",
                   "compare.sweeps.page")
_DRAWING_LIBRARIES = ("numpy", "matplotlib", "imageio", "pillow")


@functools.cache
def drawing_code() -> str:
    """SHA-256 of the source of :data:`DRAWING_MODULES` and the versions of the libraries they draw with."""
    digest = hashlib.sha256()
    for name in DRAWING_MODULES:
        digest.update(Path(importlib.util.find_spec(name).origin).read_bytes())
    for library in _DRAWING_LIBRARIES:
        try:
            digest.update(f"{library} {importlib.metadata.version(library)}".encode())
        except importlib.metadata.PackageNotFoundError:
            digest.update(f"{library} absent".encode())
    return digest.hexdigest()


def _key_json(value):
    if isinstance(value, np.ndarray):
        raise TypeError("arrays are keyed by content_key itself")
    if hasattr(value, "to_dict"):
        return value.to_dict()
    return repr(value)


def content_key(*parts) -> str:
    """SHA-256 naming a drawn file's content: :func:`drawing_code` and ``parts``, each a numpy array (by
    dtype, shape and bytes) or plain data (lists, dicts, numbers, strings; an object with ``to_dict``)."""
    digest = hashlib.sha256(drawing_code().encode())
    for part in parts:
        if isinstance(part, np.ndarray):
            array = np.ascontiguousarray(part)
            digest.update(f"array {array.dtype.str} {array.shape}".encode())
            digest.update(array.tobytes())
        else:
            digest.update(b"data ")
            digest.update(json.dumps(part, sort_keys=True, default=_key_json).encode())
    return digest.hexdigest()


def keep(paths, parts, write) -> bool:
    """Call ``write()``, which writes ``paths``, unless they were written from the same ``parts``
    (:func:`content_key`) by the same code; returns whether it ran."""
    return write_unless_current(paths, content_key(*parts), write)


def write_png(path, image) -> None:
    """:func:`envmap_core.image_io.write_image` of a PNG, kept by content."""
    image = np.asarray(image, dtype=np.float32)
    keep([path], ("png", image), lambda: write_image(path, image))


def write_error_map(path, values, *, kind: str, vmax: float = 1.0) -> None:
    """:func:`compare.scoring.errormaps.write_map`, kept by content."""
    values = np.asarray(values, np.float64)
    keep([path], ("map", kind, float(vmax), values), lambda: errormaps.write_map(path, values, kind=kind, vmax=vmax))


def write_error_figure(path, values, *, kind: str, vmax: float = 1.0) -> None:
    """:func:`compare.scoring.errormaps.write_figure` (untitled), kept by content."""
    values = np.asarray(values, np.float64)
    keep([path], ("figure", kind, float(vmax), values),
         lambda: errormaps.write_figure(path, values, kind=kind, vmax=vmax))


def write_colorbar(path, *, kind: str, vmax: float = 1.0) -> None:
    """:func:`compare.scoring.errormaps.write_colorbar`, kept by content."""
    keep([path], ("colorbar", kind, float(vmax)), lambda: errormaps.write_colorbar(path, kind=kind, vmax=vmax))


def write_linear(path, images) -> None:
    """``path``: the :func:`linear_script` of ``images`` (key -> linear float [H, W, 3]), kept by content."""
    images = {key: np.asarray(image, np.float32) for key, image in images.items()}
    parts = ["linear", list(images)] + list(images.values())
    keep([path], parts, lambda: write_text(path, linear_script(images)))


# ---------------------------------------------------------------------------- a viewer's files

@dataclass(frozen=True, eq=False)
class ViewerImage:
    """One image a viewer shows beside its reference.

    key : its files' stem (``<key>.png``, ``<key>.flip.png``, ``<key>.absdiff.png``), file-name safe;
    label : its button's name; image : linear RGB, float [H, W, 3]; flip : FLIP's error map against the
    reference, float [H, W] in [0, 1]; scores : :func:`compare.scoring.metrics.score`'s dict (the viewer
    shows ``psnr_masked`` and ``flip_masked``).
    """
    key: str
    label: str
    image: np.ndarray
    flip: np.ndarray
    scores: dict


def write_viewer(folder, image_true, images, *, display, reference_label: str, prefix: str = "") -> tuple[dict, bool]:
    """Write the files of one viewer (``templates/viewer.html``) into ``folder / prefix``.

    ``reference.png`` and per image ``<key>.png`` (8-bit sRGB, :func:`envmap_core.image_io.write_image`),
    ``<key>.flip.png`` and ``<key>.absdiff.png`` (:mod:`compare.scoring.errormaps`: FLIP on its fixed
    scale, |difference| on one scale for the viewer), ``flip.colorbar.png``, ``absdiff.colorbar.png`` and,
    for an HDR reference or a display other than the default (0 EV, clip), ``linear.js``
    (:func:`linear_script`, each image keyed by its page path less ``.png``). Every file atomically.

    Parameters
    ----------
    folder : path
        The page's folder (made already).
    image_true : np.ndarray, float [H, W, 3]
        The reference, linear RGB.
    images : sequence of ViewerImage
    display : envmap_core.scene.Display
        The scene's display transform (the viewer's "as scored").
    reference_label : str
        The reference's button.
    prefix : str
        The viewer's folder relative to the page (``""`` or ``"name/"``: the viewer macro's ``prefix``).

    Returns
    -------
    (dict, bool)
        The viewer's entry of the page's data (``items``, ``width``, ``height``, ``display``: what
        ``report.js`` reads) and whether it ships linear images (the viewer macro's ``linear``).
    """
    target = Path(folder) / prefix
    target.mkdir(parents=True, exist_ok=True)
    diffs = [errormaps.abs_difference(image_true, view.image) for view in images]
    vmax = errormaps.absdiff_scale(diffs)
    write_png(target / "reference.png", image_true)
    for view, diff in zip(images, diffs):
        write_png(target / f"{view.key}.png", view.image)
        write_error_map(target / f"{view.key}.flip.png", view.flip, kind="flip")
        write_error_map(target / f"{view.key}.absdiff.png", diff, kind="absdiff", vmax=vmax)
    write_colorbar(target / "flip.colorbar.png", kind="flip")
    write_colorbar(target / "absdiff.colorbar.png", kind="absdiff", vmax=vmax)
    # the linear images for an HDR reference or a scene displayed otherwise than the PNGs (0 EV, clip)
    linear = metrics.is_hdr(image_true) or not display.is_default
    if linear:
        write_linear(target / "linear.js", {f"{prefix}reference": image_true,
                                            **{f"{prefix}{view.key}": view.image for view in images}})
    items = [{"label": reference_label, "src": f"{prefix}reference.png", "flip": None, "absdiff": None,
              "kind": "reference", "figure": None, "linear": f"{prefix}reference" if linear else None}]
    items += [{"label": view.label, "src": f"{prefix}{view.key}.png", "flip": f"{prefix}{view.key}.flip.png",
               "absdiff": f"{prefix}{view.key}.absdiff.png", "kind": "method",
               "psnr_masked": view.scores.get("psnr_masked"), "flip_masked": view.scores.get("flip_masked"),
               "figure": None, "linear": f"{prefix}{view.key}" if linear else None} for view in images]
    height, width = np.asarray(image_true).shape[:2]
    return {"items": items, "width": width, "height": height, "display": display_transform.to_dict(display)}, linear
