"""The page of a fit for the viewer (``fit --out DIR``): the truth, the method as configured and as fitted.

:func:`write_fit_page` (a fit of a method's inputs, :func:`compare.fit.fit.fit_method`) and
:func:`write_texels_page` (the texel ceiling, :func:`compare.fit.texels.fit_texels`) write, beside the
fit's JSON::

    index.html      the images in the report's viewer (compare/templates/viewer.html: switching, zoom,
                    exposure), the scores before and after, the fitted values and the fit's settings
    reference.png  before.png  after.png  (default.png)      the inputs fit: the truth, the method as
                    configured, as fitted (and at its defaults, where it was configured otherwise)
    training/  held_out/      the texel ceiling, per view: reference.png, configured.png, texels.png
    <image>.flip.png  <image>.absdiff.png  flip.colorbar.png  absdiff.colorbar.png  (linear.js)
                    the error maps and the linear images, as :func:`compare.pages.write_viewer` writes them

Every file is written atomically, the images first and ``index.html`` last.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from envmap_core.files import write_text

from compare import pages
from compare.scoring import metrics

__all__ = ["POINTS", "write_fit_page", "write_texels_page"]

#: The points of an inputs fit, as the page names them: (the document's key, the button's prefix).
POINTS = (("before", "as configured"), ("after", "fitted"), ("default", "defaults"))
_COLUMNS = (("psnr_masked", "masked PSNR (dB) ↑", 2), ("ssim_masked", "masked SSIM ↑", 4),
            ("flip_masked", "masked FLIP ↓", 4))


def _reference_label(reference: Mapping[str, Any]) -> str:
    return f"truth ({reference.get('integrator', 'Mitsuba')})"


def _render(folder: Path, *, title: str, heading: str, lede: str, json_name: str, sections, values, settings) -> Path:
    html = pages.render_page("compare.fit", "fit.html", title=title, heading=heading, lede=lede, json_name=json_name,
                             sections=sections, values=values, settings=settings, columns=_COLUMNS,
                             script=pages.viewer_script(),
                             data=json.dumps(pages.json_safe({s["name"]: s["entry"] for s in sections}))
                             .replace("</", "<\\/"))
    index = folder / "index.html"
    write_text(index, html)
    return index


def write_fit_page(folder: str | os.PathLike, document: dict, truth: np.ndarray,
                   images: Mapping[str, tuple[np.ndarray | None, np.ndarray | None]], *, display) -> Path:
    """Write the page of an inputs fit (module docstring) into ``folder`` (made already); ``index.html`` back.

    ``document`` is :func:`compare.fit.fit.fit_document`'s; ``truth`` the reference the points were
    scored against (linear float [H, W, 3]); ``images`` maps each point of :data:`POINTS` the result
    holds to its (image float [H, W, 3], FLIP map float [H, W]), None for a failed case; ``display`` the
    scene's display transform.
    """
    folder = Path(folder)
    views, rows = [], []
    for key, prefix in POINTS:
        point = document.get(key)
        if point is None:
            continue
        image, flip = images.get(key, (None, None))
        label = f"{prefix}: {point['label']}"
        if image is not None and flip is not None:
            views.append(pages.ViewerImage(key, label, image, flip, point["scores"]))
        rows.append({"label": label, "scores": point["scores"], "error": point["error"], "params": point["params"]})
    entry, linear = pages.write_viewer(folder, truth, views, display=display,
                                       reference_label=_reference_label(document["reference"]))
    settings = document["settings"]
    names = list(document["after"]["params"])
    values = [{"name": name, "before": document["before"]["params"][name], "after": document["after"]["params"][name],
               "default": None if document["default"] is None else document["default"]["params"][name]}
              for name in names]
    losses = document["losses"]
    lede = (f"{document['method']}'s inputs ({', '.join(names)}) fitted to the truth: {settings['steps']} steps of "
            f"{settings['optimizer']}, at {settings['descent']['width']} px, {settings['descent']['ss']}×"
            f"{settings['descent']['ss']} samples; the loss: {settings['loss']}"
            + (f", {losses[0]:.4g} at the first step, {min(losses):.4g} at its lowest" if losses else "")
            + f". Scored at {settings['width']} px as the report scores ({'QUICK' if settings['quick'] else 'FULL'}).")
    section = {"name": document["scene"], "title": document["scene"], "prefix": "", "linear": linear,
               "entry": entry, "rows": rows, "hdr": metrics.is_hdr(truth)}
    return _render(folder, title=f"{document['method']} on {document['scene']}: fitted",
                   heading=f"{document['method']} on {document['scene']}: as configured and fitted", lede=lede,
                   json_name="fit.json", sections=[section], values=values, settings=settings)


def write_texels_page(folder: str | os.PathLike, document: dict,
                      views: Mapping[str, tuple[np.ndarray, Mapping[str, tuple[np.ndarray | None, np.ndarray | None]]]],
                      *, display) -> Path:
    """Write the page of a texel ceiling (module docstring) into ``folder`` (made already); ``index.html`` back.

    ``document`` is :func:`compare.fit.texels.texel_document`'s; ``views`` maps ``"training"`` and
    ``"held_out"`` to (that view's truth, linear float [H, W, 3], ``{"configured": (image, flip),
    "texels": (image, flip)}``, None for a failed case); ``display`` the scene's display transform.
    """
    folder = Path(folder)
    titles = {"training": "the training view (the scene's camera, fitted to)",
              "held_out": f"the held-out view (the camera orbited {document['camera']['degrees']:g} degrees about "
                          f"the target, not fitted to)"}
    sections = []
    for view, (truth, images) in views.items():
        shown, rows = [], []
        for key, prefix in (("configured", "as configured"), ("texels", "texel ceiling")):
            image, flip = images.get(key, (None, None))
            label = f"{prefix}: {document['label']}"
            scores = document["scores"][view][key]
            if image is not None and flip is not None:
                shown.append(pages.ViewerImage(key, label, image, flip, scores))
            rows.append({"label": label, "scores": scores, "error": None, "params": {}})
        entry, linear = pages.write_viewer(folder, truth, shown, display=display, prefix=f"{view}/",
                                           reference_label=_reference_label(document["reference"]))
        sections.append({"name": f"{document['scene']}-{view}", "title": titles[view], "prefix": f"{view}/",
                         "linear": linear, "entry": entry, "rows": rows, "hdr": metrics.is_hdr(truth)})
    settings = document["settings"]
    lede = (f"{document['method']}'s cube map fitted texel by texel, its lookup fixed: {settings['steps']} iterations "
            f"of {settings['solver']}, smoothness {settings['smoothness']:g} ({settings['prior']}); the loss: "
            f"{settings['loss']}. {settings['negative_texels']} of {settings['texels']} texel values negative. "
            f"The fitted map: texels.exr.")
    return _render(folder, title=f"{document['method']} on {document['scene']}: texel ceiling",
                   heading=f"{document['method']} on {document['scene']}: the texel ceiling", lede=lede,
                   json_name="texels.json", sections=sections, values=[], settings=settings)
