"""The page of an image from any renderer, scored against the scene's truth (``envmap-compare score``).

:func:`write_score_page` takes the engine's result of one :class:`~compare.engine.cases.ImageCase`
(:func:`compare.api.score_image`) and writes, into ``out_dir``::

    index.html        the image, the reference and the error maps in the report's viewer
                      (compare/report/templates/report.js: switching, zoom, exposure), and the scores
    image.png  reference.png            8-bit sRGB pictures of the two linear images
    linear.js         for an HDR reference or a scene's own display transform, the two linear images
                      (compare.pages.linear_script): the viewer's exposure and tone map act on them
    image.flip.png  image.absdiff.png   the error maps (compare.scoring.errormaps), pixel-aligned
    flip.colorbar.png  absdiff.colorbar.png
    scores.json       the scores, the reference's identity and floor, the settings' name

Every file is written atomically (PNG through :func:`envmap_core.image_io.write_image`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from envmap_core.files import write_text

from compare import pages
from compare.errors import InputError
from compare.scoring import metrics

__all__ = ["write_score_page", "score_document"]

_METRIC_COLUMNS = (("psnr", 2), ("ssim", 4), ("flip", 4), ("relmse", 4))
_HDR_COLUMNS = (("hdr_flip", 4), ("ev_error", 3))          # for an HDR reference (the report's too)


def score_document(result, *, settings: str) -> dict[str, Any]:
    """The plain-data summary of one scored image (``scores.json``): scene, label, every score,
    the reference's floor and identity, and the settings' name ("QUICK" or "FULL")."""
    case = result.case
    floor = result.reference.get("noise_floor_psnr")
    return {"scene": case.scene.name, "label": case.label, "settings": settings,
            "resolution": list(case.scene.camera.resolution), "scores": dict(result.scores),
            "floor_psnr_masked": floor, "at_floor": metrics.at_floor(result.scores.get("psnr_masked"), floor),
            "reference": {k: v for k, v in result.reference.items() if k != "noise_floor_psnr"},
            "error": result.error}


def write_score_page(result, out_dir: str | os.PathLike, *, settings: str) -> Path:
    """Write the page of one scored image (module docstring) into ``out_dir``; return ``index.html``.

    ``result`` is the engine's :class:`~compare.engine.cases.CaseResult` of an ImageCase with its
    reference image and FLIP map; ``settings`` names the settings it was scored at.

    Raises
    ------
    InputError
        When ``out_dir`` cannot be created.
    """
    out_dir = pages.page_folder(out_dir, "the page's folder")
    document = score_document(result, settings=settings)
    image_true = result.reference_image
    write_text(out_dir / "scores.json", json.dumps(pages.json_safe(document), indent=2, allow_nan=False) + "\n")
    view = pages.ViewerImage("image", document["label"], result.image, result.flip, document["scores"])
    entry, linear = pages.write_viewer(out_dir, image_true, [view], display=result.case.scene.display,
                                       reference_label=f"reference ({result.reference.get('integrator', 'Mitsuba')})")
    hdr = metrics.is_hdr(image_true)
    data = {document["scene"]: entry}
    html = pages.render_page(
        "compare.engines", "score.html", title=f"{document['label']} on {document['scene']}: scored",
        script=pages.viewer_script(), d=document, scene=result.case.scene,
        metric_columns=_METRIC_COLUMNS + (_HDR_COLUMNS if hdr else ()), ssim_border=metrics.SSIM_BORDER,
        reference_max=float(np.max(image_true)), hdr=hdr, linear=linear,
        data=json.dumps(pages.json_safe(data)).replace("</", "<\\/"))
    index = out_dir / "index.html"
    write_text(index, html)
    return index
