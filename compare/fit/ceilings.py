"""The report's ceilings: per scene, each method with fit inputs as configured, fitted, and its texel ceiling.

For every method the report measures that has fittable inputs (:data:`compare.fit.fit.FITTABLE`) and
renders the scene (a row of the report), a row: its masked PSNR as configured and with its inputs
fitted (:func:`compare.fit.fit.fit_method`, :data:`REPORT_STEPS` Adam steps, :data:`DIFFERENCE_STEPS`
for distance_map's reference point, whose gradient is central differences), both scored at the
report's settings, and, for a method whose lookups read the environment's cube map itself
(:data:`compare.fit.texels.TEXEL_METHODS`), its texel ceiling (:func:`compare.fit.texels.fit_texels`,
:data:`~compare.fit.texels.TEXEL_STEPS` iterations), scored from the training and the held-out camera.
Every fit renders at the quick settings whatever the report's (:func:`quick_settings`): a step at the
full settings renders 16 times the samples (measured on room_furniture: 0.6 s an Adam step of
box_projected, 0.85 s of glossy_box, about 20 minutes for the report's fits), and the texel ceiling is
scored there too (its held-out truths are renders of their own). The fitted gain reads the
configuration's share of a method's error; what stays between the texel ceiling's held-out score and
the truth is the representation's.

Every fit is kept by content (:mod:`compare.fit.cache`): a rerun with nothing changed reads the
documents back and fits nothing. The rows are plain data (``metrics.json``'s ``ceilings``). Measured on
2 shared cores over the 16 shipped scenes (32 rows, 16 texel ceilings), every truth already rendered:
the quick report's fits 106 s, the full report's 203 s (its fitted points scored at 192 px, 4 x 4);
nothing changed, 0 s. The first run also renders the held-out truths (the quick report's fits took
191 s then, with a slower prior since replaced). Those figures predate distance_map's rows (one per scene it
renders, all 16): at :data:`DIFFERENCE_STEPS` each adds about 2 s a step on room_furniture, the probes'
captures.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from typing import Any

from envmap_core.methods import MethodSpec
from envmap_core.scene import Scene

from compare.engine.selection import QUICK, ReportSettings, method_variants, resized
from compare.errors import InputError
from compare.fit import cache
from compare.fit.fit import CENTRAL_DIFFERENCES, FITTABLE, RATE, fit_case, fit_document, fit_method
from compare.fit.texels import HELD_OUT_DEG, SMOOTHNESS, TEXEL_METHODS, TEXEL_STEPS, fit_texels, texel_document

__all__ = ["REPORT_STEPS", "DIFFERENCE_STEPS", "quick_settings", "scene_ceilings"]

#: Adam steps of the report's fits: few, so that the report stays quick (the ``fit`` command's are 250).
REPORT_STEPS = {"full": 60, "quick": 20}
#: Adam steps of the report's fits by central differences (distance_map's reference point): a step renders
#: 7 frames, each capturing its probes (room_furniture at the quick settings: about 2 s a step).
DIFFERENCE_STEPS = {"full": 8, "quick": 4}


def quick_settings(settings: ReportSettings) -> ReportSettings:
    """The settings the report's fits render at: the report's own when quick, else the quick width and
    sub-pixel grid (:data:`compare.engine.selection.QUICK`) with the report's truth."""
    if settings.quick:
        return settings
    return dataclasses.replace(settings, width=QUICK.width, ss=QUICK.ss, quick=True)


def _psnr(scores: dict | None) -> float | None:
    value = None if scores is None else scores.get("psnr_masked")
    return float(value) if value is not None and math.isfinite(value) else None


def _cached(kind: str, scene: Scene, method: MethodSpec, settings: ReportSettings, options: dict,
            fit_cache: str | os.PathLike | None, make) -> tuple[dict, bool]:
    """(the fit's document, whether it was read back): from ``fit_cache`` where it holds one, else made
    (``make()``) and kept there."""
    key = cache.fit_key(kind, scene, method, settings, options) if fit_cache is not None else None
    stored = cache.load(fit_cache, key) if key is not None else None
    if stored is not None:
        return stored, True
    document = make()
    if key is not None and not document.get("errors"):
        cache.store(fit_cache, key, document)
    return document, False


def _inputs_row(scene: Scene, method: MethodSpec, settings: ReportSettings, steps: int, options: dict) -> dict:
    descent = quick_settings(settings)
    fit_options = {"steps": steps, "rate": RATE, "descent": [descent.width, descent.ss]}
    document, cached = _cached("inputs", scene, method, settings, fit_options, options["fit_cache"],
                               lambda: _inputs_document(scene, method, settings, steps, options))
    if "error" in document:
        return {"error": document["error"], "cached": cached}
    return {"configured": _psnr(document["before"]["scores"]), "fitted": _psnr(document["after"]["scores"]),
            "inputs": list(document["after"]["params"]), "fitted_params": document["after"]["params"],
            "gradient": document["settings"].get("gradient"),
            "steps": steps, "descent": document["settings"]["descent"], "seconds": document["seconds"], "cached": cached}


def _inputs_document(scene, method, settings, steps, options) -> dict:
    try:
        result = fit_method(scene, method, settings, steps=steps, use_cache=options["use_cache"],
                            cache_dir=options["cache_dir"], case_cache=options["case_cache"],
                            descent=quick_settings(settings))
    except InputError as error:
        return {"error": str(error), "errors": [str(error)]}
    document = fit_document(result)
    document["errors"] = [p.error for p in (result.before, result.after, result.default) if p and p.error]
    return document


def _texels_row(scene: Scene, method: MethodSpec, settings: ReportSettings, options: dict) -> dict:
    chosen = quick_settings(settings)
    texel_options = {"steps": TEXEL_STEPS, "smoothness": SMOOTHNESS, "degrees": HELD_OUT_DEG}
    document, cached = _cached("texels", resized(scene, chosen.width), method, chosen, texel_options,
                               options["fit_cache"], lambda: _texels_document(scene, method, chosen, options))
    if "error" in document:
        return {"error": document["error"], "cached": cached}
    scores = document["scores"]
    return {view: {which: _psnr(scores[view][which]) for which in ("configured", "texels")}
            for view in ("training", "held_out")} | {
        "width": document["settings"]["width"], "ss": document["settings"]["ss"], "steps": TEXEL_STEPS,
        "smoothness": SMOOTHNESS, "degrees": HELD_OUT_DEG, "negative_texels": document["settings"]["negative_texels"],
        "seconds": document["seconds"], "cached": cached}


def _texels_document(scene, method, settings, options) -> dict:
    try:
        return texel_document(fit_texels(scene, method, settings, use_cache=options["use_cache"],
                                         cache_dir=options["cache_dir"], case_cache=options["case_cache"]))
    except InputError as error:
        return {"error": str(error), "errors": [str(error)]}


def scene_ceilings(scene: Scene, settings: ReportSettings, *, use_cache: bool = True,
                   cache_dir: str | os.PathLike | None = None, case_cache: bool = False,
                   fit_cache: str | os.PathLike | None = None) -> dict[str, Any]:
    """The ceiling rows of ``scene`` (resized to ``settings.width`` here) at the report's ``settings``.

    Parameters
    ----------
    scene : Scene
    settings : ReportSettings
        The report's: its methods (as configured) and its quick or full settings.
    use_cache, cache_dir, case_cache
        The ground-truth cache and the case cache (:func:`compare.engine.run.run_cases`).
    fit_cache : path, optional
        The folder that keeps the fits (the ground-truth cache's, :mod:`compare.fit.cache`); None: no
        fit is kept or read back.

    Returns
    -------
    dict
        ``scene``, ``rows`` (per method: ``method``, ``label``, ``configured`` and ``fitted`` masked
        PSNR with ``fitted_params``, or ``fit: None`` for a method with texels only, and ``texels``:
        ``training`` and ``held_out``, each ``configured`` and ``texels``, with their settings; a fit
        that could not run has its ``error``) and ``seconds`` (this call's).
    """
    started = time.perf_counter()
    scene = resized(scene, settings.width)
    options = {"use_cache": use_cache, "cache_dir": cache_dir, "case_cache": case_cache, "fit_cache": fit_cache}
    speed = "quick" if settings.quick else "full"
    rows = []
    # the report's rows of the scene (its method variants), once per method
    for method in dict.fromkeys(m for m, _ in method_variants(scene, settings.chosen_methods())):
        if method.name not in FITTABLE or fit_case(scene, method, settings) is None:
            continue
        steps = (DIFFERENCE_STEPS if FITTABLE[method.name].gradient_rule == CENTRAL_DIFFERENCES
                 else REPORT_STEPS)[speed]
        fit = _inputs_row(scene, method, settings, steps, options)
        texels = _texels_row(scene, method, settings, options) if method.name in TEXEL_METHODS else None
        rows.append({"method": method.name, "label": method.label, "params": method.param_dict(),
                     "fit": fit, "texels": texels})
    return {"scene": scene.name, "rows": rows, "seconds": time.perf_counter() - started}
