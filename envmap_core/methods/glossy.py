"""Glossy reflection as engines do it: a GGX-prefiltered cube map and the split sum.

A rough mirror (scene ``roughness`` r > 0, GGX ``alpha = r^2``, Fresnel 1) reflects

    L_o = integral L(l) f(v, l) (n.l) dl  ~  P(d, r) * (f0 A(n.v, r) + B(n.v, r)),   f0 = 1,

Karis' split sum: ``P`` is the prefiltered chain of :func:`envmap_core.prefilter.prefilter`
(the GGX lobe under n = v = R, trilinear across levels, the roughness -> level ``mapping`` of
the bake and the lookup inverse to each other), ``A``, ``B`` the DFG table of
:func:`envmap_core.ggx.dfg_table`. The lookup direction ``d`` is the mirror direction R pulled
towards the normal as the lobe widens (the off-specular peak), ``d = mix(R, N, w)`` (not
normalised: a cube lookup needs none), with the pull ``w`` of the ``dominant`` parameter
(:func:`dominant_pull`, alpha = r^2, s = 1 - alpha):

=========  ===========================  ====================================================
dominant   pull ``w``                   source
=========  ===========================  ====================================================
none       ``0``                        the mirror direction R
alpha      ``alpha``                    this toolkit's own choice (the default), no engine's
filament   ``alpha^2``                  Filament, ``shaders/src/surface_light_indirect.fs``
frostbite  ``1 - s (sqrt(s) + alpha)``  Lagarde and de Rousiers 2014, Listing 22
=========  ===========================  ====================================================

``filament``: ``getReflectedVector(pixel, n)`` returns ``getSpecularDominantDirection(n, r,
pixel.roughness)`` = ``mix(r, n, roughness * roughness)``, and ``pixel.roughness`` is already
alpha: ``getRoughnessPixelParams`` (``shaders/src/surface_shading_lit.fs``) sets it to
``perceptualRoughnessToRoughness(perceptualRoughness)`` = ``perceptualRoughness^2``
(``shaders/src/common_material.fs``). So Filament's pull is alpha^2 = r^4 (0.0625 at r = 0.5,
where ``alpha`` pulls 0.25).
``frostbite``: "Moving Frostbite to Physically Based Rendering" v3, Listing 22 (p. 69),
``getSpecularDominantDir(N, R, roughness)``: ``smoothness = saturate(1 - roughness)``,
``lerpFactor = smoothness * (sqrt(smoothness) + roughness)``, ``lerp(N, R, lerpFactor)``, with
``roughness`` the GGX alpha (the notes' ``evaluateIBLSpecular`` passes ``roughness`` there and to
the DFG table, ``linearRoughness`` only to the mip level). At r = 0.5 the pull is 0.163.

The default stays ``alpha``, measured against the path-traced truth at the report's quick
settings (masked PSNR; per roughness in ``reports/README.md``, "Glossy dominant direction"):
on ``rough_spheres`` alpha 29.34 dB, frostbite 28.93, filament 27.65, none 25.17; on
``rough_floor`` (roughness 0.3, a room close by) ``glossy_box`` scores none 23.83, filament
23.79, frostbite 23.32, alpha 22.55. No choice is better on both scenes, and alpha's lead on
the spheres (1.7 dB over filament) is larger than its loss on the floor (1.2 dB).

``mapping = knots``
    The roughness -> level mapping as free knots (``level_knots``): the level read, over the last level
    L, at roughness 0, 0.25, 0.5, 0.75 and 1, piecewise linear between (:func:`knot_level_dr`), on the
    chain baked for the ``linear`` mapping (level l holds roughness l / L; the default knots are that
    mapping's own). The knots enter the trilinear lookup's level, so a loss of the frame differentiates
    back to them (``compare.fit`` fits them).

``glossy``
    ``d`` looked up from the environment's centre (environment at infinity).
``glossy_box``
    ``d`` box-projected from the surface point (the seed's "pure vector" applied to the
    dominant direction): the glossy counterpart of ``box_projected``, with its proxy box
    parameters ``proxy_center`` and ``proxy_half_size`` (:mod:`envmap_core.methods.proxy`).

At roughness 0 both are today's mirror lookups bit for bit (``per_pixel_eye`` and
``box_projected``): level 0 of the chain is the cube map, every pull is exactly 0 at alpha = 0
and the albedo is exactly 1. With ``levels = 1`` the chain is level 0 alone: every roughness reads
the sharp cube map along ``d``, times the albedo (a darkened mirror, no blur; the
``prefilter_levels`` sweep's first point). Roughness comes per object from
``Renderer.materials.roughness``; materials other than a mirror have roughness 0.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import drjit as dr
import numpy as np

from ..backend import backend
from ..ggx import DfgTable, dfg_device
from ..prefilter import MAPPINGS, PrefilteredCubeMap, prefilter
from .lookups import box_radiance
from .proxy import PROXY_PARAMS, ProxyBox, box_direction, prepare_proxy
from .registry import Method, MethodError, Param, ShadingInputs, distant_radiance, register

__all__ = ["GLOSSY", "GLOSSY_BOX", "DOMINANT_FORMS", "KNOTS", "KNOT_ROUGHNESS", "GLOSSY_MAPPINGS", "dominant_pull",
           "dominant_direction_dr", "parse_knots", "knot_level_dr", "GlossyState", "prepare_glossy", "prepare_glossy_box",
           "glossy_reflection", "glossy_box_reflection"]

DOMINANT_FORMS = ("none", "alpha", "filament", "frostbite")
KNOTS = "knots"                                 # the mapping of free knots (``level_knots``)
KNOT_ROUGHNESS = (0.0, 0.25, 0.5, 0.75, 1.0)    # the roughness of each knot
GLOSSY_MAPPINGS = MAPPINGS + (KNOTS,)

_PARAMS = (
    Param("mapping", "filament", "roughness -> chain level: linear r L, filament r (2 - r) L, "
          "unity r (1.7 - 0.7 r) L (the bake uses the inverse); knots: level_knots, on linear's bake",
          choices=GLOSSY_MAPPINGS),
    Param("level_knots", "0,0.25,0.5,0.75,1", "with mapping knots: the level read, over the last level L, at "
          "roughness 0, 0.25, 0.5, 0.75, 1 (5 numbers in [0, 1], non-decreasing; piecewise linear between)"),
    Param("levels", 5, "levels of the prefiltered chain (level l has faces of N >> l texels; "
          "5 on a 256 cube map ends at 16, as Filament's cmgen; 1: the sharp cube map times the albedo, "
          "no blur)", minimum=1, maximum=14),
    Param("samples", 128, "GGX importance samples per texel of the bake (filtered importance sampling)",
          minimum=1, maximum=4096),
    Param("filter_k", 4.0, "K of the bake's filtered importance sampling, lod = log4(K Omega_s / Omega_p) "
          "(Filament: 4; 1: each sample's own solid angle)", minimum=0.0625, maximum=64.0),
    Param("dominant", "alpha", "lookup direction mix(R, N, w): none w = 0 (R), alpha w = alpha (this toolkit's), "
          "filament w = alpha^2, frostbite w = 1 - s (sqrt(s) + alpha), s = 1 - alpha", choices=DOMINANT_FORMS),
)


def dominant_pull(alpha, form: str):
    """The pull ``w`` of the lookup direction ``mix(R, N, w)`` towards the normal (module docstring).

    ``alpha`` is the GGX alpha in [0, 1]: a number, numpy or drjit array; the result has its
    type and is exactly 0 at alpha = 0 for every form.
    """
    if form == "none":
        return alpha * 0.0
    if form == "alpha":
        return alpha
    if form == "filament":
        return alpha * alpha
    if form == "frostbite":
        s = 1.0 - alpha
        return 1.0 - s * (s ** 0.5 + alpha)
    raise ValueError(f"unknown dominant direction {form!r} (expected one of {', '.join(DOMINANT_FORMS)})")


def dominant_direction_dr(n_world, r_world, alpha, form: str):
    """B.Array3f lookup direction ``R + w (N - R)`` (not normalised) of unit normals and mirror
    directions (B.Array3f, world) at GGX ``alpha`` (B.Float); ``R`` itself for ``"none"``."""
    if form == "none":
        return r_world
    return dr.fma(n_world - r_world, dominant_pull(alpha, form), r_world)


def parse_knots(text) -> tuple[float, ...]:
    """The 5 knots of ``level_knots`` (``"0,0.4,0.7,0.9,1"``): finite, in [0, 1], non-decreasing; MethodError
    in one line naming the parameter."""
    try:
        values = tuple(float(part) for part in str(text).split(","))
    except ValueError:
        values = ()
    if len(values) != len(KNOT_ROUGHNESS) or not all(0.0 <= v <= 1.0 for v in values) \
            or any(b < a for a, b in zip(values, values[1:])):
        raise MethodError(f"level_knots: expected {len(KNOT_ROUGHNESS)} comma-separated numbers in [0, 1], "
                          f"non-decreasing, got {str(text)[:40]!r}")
    return values


def knot_level_dr(roughness, knots):
    """The level over the last (B.Float in [0, 1]) that a perceptual roughness (B.Float, clipped to [0, 1])
    reads under ``knots`` (B.Float [5], at :data:`KNOT_ROUGHNESS`): piecewise linear, differentiable in the
    knots (a gather and a blend)."""
    B = backend()
    segments = len(KNOT_ROUGHNESS) - 1
    s = dr.clip(roughness, 0.0, 1.0) * float(segments)
    index = dr.minimum(B.UInt32(s), segments - 1)
    t = s - B.Float(index)
    low, high = dr.gather(B.Float, knots, index), dr.gather(B.Float, knots, index + 1)
    return dr.fma(high - low, t, low)


@dataclass(frozen=True)
class GlossyState:
    """What :func:`prepare_glossy` makes once per scene and parameters: the chain and the DFG table
    (and for ``glossy_box``, :func:`prepare_glossy_box`, its proxy box, None for the environment's;
    with ``mapping = knots`` the knots, B.Float [5], opaque: inside
    :func:`envmap_core.backend.differentiable` a loss of the frame differentiates back to them)."""
    chain: PrefilteredCubeMap
    dfg: DfgTable
    proxy: ProxyBox | None = None
    knots: Any = None


def prepare_glossy(renderer, params) -> GlossyState:
    """Bake the prefiltered chain of the renderer's cube map (cached per cube map) and upload the DFG table
    (and the knots of ``mapping = knots``, whose chain is linear's bake)."""
    try:
        knots = parse_knots(params["level_knots"])
    except MethodError as error:
        raise MethodError(f"glossy: {error}") from None
    try:
        chain = prefilter(renderer.cubemap, levels=params["levels"],
                          mapping="linear" if params["mapping"] == KNOTS else params["mapping"],
                          samples=params["samples"], filter_k=params["filter_k"])
    except ValueError as error:
        raise MethodError(f"glossy: {error}") from None
    if params["mapping"] != KNOTS:
        return GlossyState(chain, dfg_device())
    device_knots = backend().Float(np.array(knots, np.float32))
    dr.make_opaque(device_knots)
    return GlossyState(chain, dfg_device(), knots=device_knots)


def prepare_glossy_box(renderer, params) -> GlossyState:
    """:func:`prepare_glossy` and the proxy box of the parameters (:func:`~envmap_core.methods.proxy.prepare_proxy`)."""
    proxy = prepare_proxy(renderer, params, method="glossy_box").proxy
    return dataclasses.replace(prepare_glossy(renderer, params), proxy=proxy)


def _split_sum(inputs: ShadingInputs, e_world, r_world, project: bool):
    """Prefiltered radiance along the (dominant, optionally box-projected) direction times the albedo."""
    renderer, state = inputs.renderer, inputs.state
    roughness = renderer.per_object(renderer.materials.roughness, inputs.object_id, inputs.covered)
    alpha = roughness * roughness
    n = inputs.n_world
    d = dominant_direction_dr(n, r_world, alpha, inputs.params["dominant"])
    if project:
        d = box_direction(inputs, inputs.p_world, d)
    if state.knots is None:
        prefiltered = state.chain.sample_dr(d, roughness)
    else:
        prefiltered = state.chain.chain.sample_dr(d, knot_level_dr(roughness, state.knots) * float(state.chain.max_level))
    n_dot_v = dr.clip(dr.dot(n, e_world), 1e-4, 1.0)
    # f0 A + B with f0 = 1; exactly 1 for a perfect mirror
    albedo = dr.select(alpha > 0, state.dfg.albedo_dr(n_dot_v, roughness), 1.0)
    return prefiltered * albedo


def glossy_reflection(inputs: ShadingInputs, e_world, r_world):
    """The split sum with the environment at infinity (``reflection`` hook of ``glossy``)."""
    return _split_sum(inputs, e_world, r_world, project=False)


def glossy_box_reflection(inputs: ShadingInputs, e_world, r_world):
    """The split sum with the lookup direction box-projected (``reflection`` hook of ``glossy_box``)."""
    return _split_sum(inputs, e_world, r_world, project=True)


GLOSSY = register(Method(
    name="glossy", family="glossy", materials=("mirror",), needs=frozenset({"prefiltered"}),
    description="GGX-prefiltered cube map and split sum (Karis 2013, Filament): rough mirrors, "
                "lookup from the environment's centre",
    radiance=distant_radiance, reflection=glossy_reflection, prepare=prepare_glossy, params=_PARAMS))

GLOSSY_BOX = register(Method(
    name="glossy_box", family="glossy", materials=("mirror",), needs=frozenset({"prefiltered", "box"}),
    description="GGX-prefiltered cube map and split sum with the dominant direction box-projected "
                "from the surface point",
    radiance=box_radiance, reflection=glossy_box_reflection, prepare=prepare_glossy_box,
    params=_PARAMS + PROXY_PARAMS))
