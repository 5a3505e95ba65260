"""The proxy box: the box a box-projected lookup assumes, a method's own input.

Engines place it apart from the room (Unity's reflection-probe box, Babylon's ``boundingBoxPosition``
/ ``boundingBoxSize``); here it defaults to the environment's own box, the room the truth renders.
A method that box-projects declares :data:`PROXY_PARAMS`:

``proxy_center``
    ``"x,y,z"``, world; ``"environment"`` (the default): the environment box's centre.
``proxy_half_size``
    ``"h"`` (a cube) or ``"hx,hy,hz"`` (per axis), positive; ``"environment"`` (the default): the
    environment box's.

With both at their defaults the lookup is the environment's (:meth:`EnvironmentLookup.box_direction
<envmap_core.render.EnvironmentLookup.box_direction>`: its box, or at infinity for a distant
environment), bit for bit; with either given it is the box ``proxy_center +- proxy_half_size`` (the
other part from the environment's box), on a distant environment too. The method's ``prepare``
uploads the box once (a :class:`ProxyBox` in its state's ``proxy``, :func:`prepare_proxy`) and its
hooks look up through :func:`box_direction`. Inside :func:`envmap_core.backend.differentiable` the
box's arrays are AD arrays: a loss of the frame differentiates back to them (``compare.fit``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import drjit as dr

from ..backend import backend
from ..shading import box_project
from .registry import MethodError, Param, ShadingInputs

__all__ = ["ENVIRONMENT_BOX", "PROXY_PARAMS", "ProxyBox", "ProxyState", "proxy_values", "format_vector",
           "proxy_box", "prepare_proxy", "box_direction"]

#: The value of a proxy parameter that takes the environment's own box.
ENVIRONMENT_BOX = "environment"

PROXY_PARAMS = (
    Param("proxy_center", ENVIRONMENT_BOX, "centre of the box the lookup assumes, world x,y,z "
          "(environment: the environment box's)"),
    Param("proxy_half_size", ENVIRONMENT_BOX, "half size of the box the lookup assumes: h (a cube) or hx,hy,hz "
          "(environment: the environment box's)"),
)


@dataclass(frozen=True)
class ProxyBox:
    """The box a box-projected lookup assumes, on the device: ``center`` (B.Array3f, world) and
    ``half_size`` (B.Array3f, half the edge length along x, y, z), one lane each."""
    center: Any
    half_size: Any


@dataclass(frozen=True)
class ProxyState:
    """A box-projected method's prepared state (``box_projected``'s): its proxy box, None for the
    environment's own lookup."""
    proxy: ProxyBox | None


def _numbers(name: str, text: str, counts: tuple[int, ...], positive: bool) -> tuple[float, ...]:
    """The comma-separated finite numbers of ``text`` (as many as one of ``counts``); MethodError naming ``name``."""
    expected = " or ".join({1: "h", 3: "x,y,z" if not positive else "hx,hy,hz"}[n] for n in counts)
    try:
        values = tuple(float(part) for part in str(text).split(","))
    except ValueError:
        values = ()
    if len(values) not in counts or not all(map(math.isfinite, values)) or (positive and min(values) <= 0):
        kind = "positive finite numbers" if positive else "finite numbers"
        raise MethodError(f"{name}: expected {ENVIRONMENT_BOX!r} or {expected} ({kind}), got {str(text)[:40]!r}")
    return values * 3 if len(values) == 1 else values


def proxy_values(params: Mapping[str, Any], environment) -> tuple[tuple[float, float, float],
                                                                     tuple[float, float, float]] | None:
    """The proxy box of a method's resolved ``params`` as numbers: ``(center, half_size)``, each
    (x, y, z), world; None when both parameters are ``"environment"`` (the environment's own lookup).

    ``environment`` is the scene's :class:`~envmap_core.scene.Environment` (the part not given).

    Raises
    ------
    MethodError
        A value that is neither ``"environment"`` nor the numbers it takes (one line naming the parameter).
    """
    center_text = params.get("proxy_center", ENVIRONMENT_BOX)
    half_text = params.get("proxy_half_size", ENVIRONMENT_BOX)
    if center_text == ENVIRONMENT_BOX and half_text == ENVIRONMENT_BOX:
        return None
    center = (tuple(float(c) for c in environment.center) if center_text == ENVIRONMENT_BOX
              else _numbers("proxy_center", center_text, (3,), positive=False))
    half = ((float(environment.half_size),) * 3 if half_text == ENVIRONMENT_BOX
            else _numbers("proxy_half_size", half_text, (1, 3), positive=True))
    return center, half


def format_vector(values) -> str:
    """Numbers as a proxy parameter's value: ``"0.3,0,-1.25"`` (``repr`` of each: parsed back exactly)."""
    return ",".join(repr(float(v)).removesuffix(".0") for v in values)


def proxy_box(renderer, params: Mapping[str, Any]) -> ProxyBox | None:
    """The proxy box of ``params`` uploaded (opaque: one kernel whatever its values), or None
    (:func:`proxy_values`)."""
    values = proxy_values(params, renderer.scene.environment)
    if values is None:
        return None
    B = backend()
    center, half = (B.Array3f(*(dr.opaque(B.Float, v) for v in vector)) for vector in values)
    return ProxyBox(center, half)


def prepare_proxy(renderer, params, *, method: str = "box_projected") -> ProxyState:
    """A box-projected method's prepare: its proxy box (:func:`proxy_box`); MethodError naming ``method``."""
    try:
        return ProxyState(proxy_box(renderer, params))
    except MethodError as error:
        raise MethodError(f"{method}: {error}") from None


def box_direction(inputs: ShadingInputs, p_world, dir_world):
    """The lookup direction of a ray from ``p_world`` along ``dir_world``: box-projected in the
    method's proxy box when its prepared state holds one (``state.proxy``, a :class:`ProxyBox`),
    else the environment's (box-projected in its box; ``dir_world`` for a distant environment)."""
    proxy = getattr(inputs.state, "proxy", None)
    if isinstance(proxy, ProxyBox):
        return box_project(p_world, dir_world, proxy.center, proxy.half_size)
    return inputs.environment.box_direction(p_world, dir_world)
