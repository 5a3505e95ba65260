"""The seed's three lookups (sections II.B, II.D and III of the student report).

``constant_eye``
    E = -forward of the camera for every sample (the seed's E = (0, 0, -1) in camera space);
    R = 2 (N.E) N - E looked up from the environment's centre. A flat mirror shows one colour.
``per_pixel_eye``
    E = normalize(O - P), with P from the depth buffer; R looked up from the environment's centre.
``box_projected`` ("pure vector")
    R as ``per_pixel_eye``; the lookup direction is from the box centre to where P + t R leaves
    the environment box ``center +- half_size``. For a ``distant`` environment it is R itself,
    so the method equals ``per_pixel_eye``.

Glass refracts once (Heckbert) with the same E and looks the refracted ray up the same way.
"""

from __future__ import annotations

from .registry import Method, ShadingInputs, distant_radiance, register

__all__ = ["CONSTANT_EYE", "PER_PIXEL_EYE", "BOX_PROJECTED", "constant_eye", "box_radiance"]


def constant_eye(inputs: ShadingInputs):
    """The seed's constant eye vector: minus the camera's forward axis, the same for every sample."""
    return -inputs.forward_world


def box_radiance(inputs: ShadingInputs, p_world, dir_world):
    """The environment box seen from ``p_world`` along ``dir_world`` (distant environment: at infinity)."""
    return inputs.environment.radiance(p_world, dir_world)


CONSTANT_EYE = register(Method(
    name="constant_eye", family="lookups",
    description="one eye vector for the whole frame (-forward), lookup from the environment's centre",
    eye=constant_eye, radiance=distant_radiance))

PER_PIXEL_EYE = register(Method(
    name="per_pixel_eye", family="lookups",
    description="per-pixel eye vector normalize(O - P), lookup from the environment's centre",
    radiance=distant_radiance))

BOX_PROJECTED = register(Method(
    name="box_projected", family="lookups", needs=frozenset({"box"}),
    description="per-pixel eye vector, lookup box-projected from the surface point (the seed's pure vector)",
    radiance=box_radiance))
