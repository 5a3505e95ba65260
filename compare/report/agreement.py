"""The two truths' agreement: per scene, Mitsuba's truth against Cycles', both floors, a flag and its cause.

A scene's line (:func:`scene_agreement`) holds the masked PSNR, FLIP (and, for an HDR scene, HDR-FLIP
and the EV error) of Mitsuba's truth scored against Cycles' (the agreement case of
:func:`compare.engine.plans.agreement_case`), the two truths' floors (each from its own seeds'
spread) and the floor they meet at when both are right (:func:`compare.scoring.metrics.combined_floor`).
The scene is *flagged* when the two part by more than that allows
(:func:`compare.scoring.metrics.truths_agree` is False). A flagged scene's restricted comparisons
(:func:`compare.engine.plans.restrictions`: the background alone, each object alone, then the
scene at max_depth 2, 3, ...) name the likely cause: the first of them that disagrees too, or,
where all agree, the light that travels between objects or scatters more often than they reached. A comparison without an object mask (the
background alone) is judged on the whole image.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

from compare.engine import CaseResult
from compare.scoring import metrics

__all__ = ["comparison", "scene_agreement", "UNEXPLAINED", "HDR_CAVEAT", "OPEN_GLASS", "ROUGH_GGX", "flagged_scenes"]

UNEXPLAINED = ("the light between objects or after more scatterings than the restricted comparisons reached: "
               "every one of them agrees")
_SCORES = ("psnr", "psnr_masked", "flip_masked", "hdr_flip_masked", "ev_error_masked")


def _finite(value) -> float | None:
    return float(value) if value is not None and math.isfinite(value) else None


def comparison(result: CaseResult) -> dict[str, Any]:
    """One agreement case's numbers: its scores, the floors (``mitsuba``, ``cycles``, ``combined``),
    ``agrees`` (None where not measurable) and what Cycles took (``seconds``, ``spp``, ``seeds``,
    ``blender``); ``identical``: the two images are equal where judged (an infinite PSNR, which JSON
    holds as null: a restriction that shows nothing, black in both or clipped alike); ``error`` for a
    failed case."""
    cycles_info = dict(result.reference)
    out: dict[str, Any] = {"id": result.case.id, "restriction": result.case.tag[2],
                           "spp": cycles_info.get("spp"), "seeds": cycles_info.get("seeds"),
                           "blender": cycles_info.get("blender"), "bounces": cycles_info.get("bounces"),
                           "max_depth": cycles_info.get("max_depth"),
                           "seconds": cycles_info.get("seconds"), "cached": cycles_info.get("cached")}
    if not result.ok:
        return {**out, "error": result.error, "agrees": None}
    masked = bool(result.mask is not None and result.mask.any())
    raw = (result.truth.get("noise_floor_psnr"), cycles_info.get("noise_floor_psnr"))   # inf: noise-free
    floors = {"mitsuba": _finite(raw[0]), "cycles": _finite(raw[1])}
    combined = metrics.combined_floor(*raw)
    judged = result.scores.get("psnr_masked" if masked else "psnr")
    return {**out, **{k: result.scores.get(k) for k in _SCORES}, "masked": masked, "judged_on":
            "psnr_masked" if masked else "psnr", "floors": {**floors, "combined": _finite(combined)},
            "agrees": metrics.truths_agree(judged, raw), "identical": judged is not None and math.isinf(judged),
            "mitsuba": {k: result.truth.get(k) for k in ("integrator", "ss", "spp", "seeds", "jitter", "sampler",
                                                           "max_depth")}}


OPEN_GLASS = ("declared: the glass {names} is an open sheet, where Mitsuba's dielectric scales the radiance a ray "
              "carries across it by eta^2 and Cycles' Glass BSDF does not (through a closed object the factors "
              "cancel)")
ROUGH_GGX = ("declared: the rough mirror {name!r} is shadowed by Smith's height-correlated term in Cycles and the "
             "separable one in Mitsuba, which is never brighter, and darker where a direction is grazing (about "
             "0.8 % at a view cosine of 0.08 and roughness 0.25); the restricted comparison finds the difference "
             "in that object")
HDR_CAVEAT = ("; or the references' own noise, which two seeds' spread understates where the light arrives "
              "through rare paths (an environment brighter than 1: a sun): more samples on either side tell")


def scene_agreement(results: Sequence[CaseResult], restrictions: Sequence[Any] = (), *,
                    hdr: bool = False, open_glass: Sequence[str] = (), rough_mirrors: Sequence[str] = (),
                    objects: Sequence[str] = ()) -> dict[str, Any]:
    """A scene's agreement line from its agreement results (the scene's own, tag ``(..., None)``, and
    its restricted ones, tagged with the restriction's name) and the restrictions run
    (:class:`compare.engine.plans.Restriction`, in the order a cause is sought): the scene's
    :func:`comparison`, ``flagged``, ``cause`` (None unless flagged; with ``hdr``, an environment
    brighter than 1, it also names the references' noise, :data:`HDR_CAVEAT`), ``restrictions`` (each
    one's comparison) and ``declared``: the objects whose difference the two translations declare, which
    the flag then names first and which fails no ``report --strict``:

    - ``open_glass``, the glass objects that are open sheets (:func:`compare.truth.cycles.open_glass`,
      :data:`OPEN_GLASS`): declared whenever the scene is flagged;
    - ``rough_mirrors``, the rough mirrors (:func:`compare.truth.cycles.rough_mirrors`, :data:`ROUGH_GGX`):
      declared only where the restricted comparisons find the difference in one of them, the first to
      disagree being that object alone, or, in a scene of that one object (``objects``, the scene's object
      names), the background agreeing.
    """
    main = next((r for r in results if r.case.tag[2] is None), None)
    if main is None:
        return {"measured": None, "flagged": False, "cause": None, "restrictions": [], "declared": []}
    measured = comparison(main)
    flagged = measured["agrees"] is False
    by_name = {r.case.tag[2]: comparison(r) for r in results if r.case.tag[2] is not None}
    ordered = [by_name[x.name] for x in restrictions if x.name in by_name]
    cause, declared = None, []
    if flagged:
        first = next((x for x in restrictions if (by_name.get(x.name) or {}).get("agrees") is False), None)
        cause = first.cause if first is not None else None
        if cause is None:
            cause = (UNEXPLAINED if ordered and all(c.get("agrees") for c in ordered)
                     else "not found: the restricted comparisons did not run or could not be judged")
        if hdr:
            cause += HDR_CAVEAT
        rough = _rough_culprit(first, ordered, rough_mirrors, objects)
        if rough is not None:
            cause = ROUGH_GGX.format(name=rough) + "; the restricted comparisons: " + cause
            declared.append(rough)
        if open_glass:
            cause = OPEN_GLASS.format(names=", ".join(map(repr, open_glass))) + "; the restricted comparisons: " + cause
            declared[:0] = list(open_glass)
    return {"measured": measured, "flagged": flagged, "cause": cause, "restrictions": ordered,
            "declared": declared}


def _rough_culprit(first, ordered: Sequence[dict], rough_mirrors: Sequence[str], objects: Sequence[str]) -> str | None:
    """The rough mirror the restricted comparisons find the difference in, or None (see scene_agreement)."""
    if len(objects) == 1:
        background = next((c for c in ordered if c.get("restriction") == "background"), None)
        found = background is not None and background.get("agrees") is True
        return objects[0] if found and objects[0] in rough_mirrors else None
    return first.object if first is not None and first.object in rough_mirrors else None


def flagged_scenes(results: Sequence[CaseResult]) -> list[str]:
    """The names of the scenes whose own agreement case says the two truths disagree."""
    return [r.case.tag[1] for r in results if r.case.tag[2] is None and comparison(r)["agrees"] is False]
