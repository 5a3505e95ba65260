"""Refraction through two interfaces: Wyman 2005 and the models real-time engines ship.

The renderer refracts glass once (Heckbert) unless a method models the exit; these do. Each
traces the view ray into the object (``T1 = refract(I, N, 1 / ior)`` at the visible point P1),
approximates where it leaves (P2) and the normal there (N2), refracts it out
(``T2 = refract(T1, -N2, ior)``) and looks T2 up through the method's ``lookup``. The
``transmission`` hook returns ``tau2 L(P2, T2)`` with ``tau2 = 1 - F(exit)`` in the frame's
Fresnel mode; the renderer applies the entry's ``1 - F``, so glass shows
``F1 L(R) + (1 - F1)(1 - F2) L(T2)``: both transmittances, no internal reflection.

Total internal reflection at the exit reflects: T2 is the mirror direction of T1 inside the
glass, looked up as it is with weight 1 (the light stays in the object and leaves somewhere,
roughly that way); :func:`tir_mask` says where it happened.

``wyman2005``
    Wyman, "An Approximate Image-Space Approach for Interactive Refraction" (SIGGRAPH 2005).
    A second raster pass with front faces culled gives the back faces' depth and normals;
    ``d_V`` is the view ray's length from P1 to the back face, ``d_N`` the per-vertex
    thickness along -N (:func:`envmap_core.thickness.vertex_thickness`, cast once per mesh)
    interpolated at P1. ``d = (theta_t / theta_i) d_V + (1 - theta_t / theta_i) d_N``,
    ``P2 = P1 + d T1``; P2 is projected to the sample grid and N2 read from the back-face
    buffer there (the back face under the view ray, or -N1, where that sample shows another
    object or none).
``refract_sphere``
    Unity HDRP's ``RefractionModelSphere``: a sphere of diameter ``thickness`` tangent at P1
    (centre ``C = P1 - N thickness / 2``); the chord along T1 gives P2, N2 = (P2 - C) / r.
``refract_box``
    HDRP's ``RefractionModelBox``: a slab of ``thickness`` behind P1; ``P2 = P1 + T1 thickness /
    (T1 . -N)`` and the ray leaves along the view direction (``T2 = I``), as through parallel faces.
``refract_thin``
    The box model at a small fixed thickness (HDRP uses 0.005 of its metre units): a thin pane.

The engine models' ``thickness`` defaults to the object's (:func:`envmap_core.thickness.object_thickness`:
a sphere's diameter, else the view axis through the object's bounding box); a given value must
be positive. ``lookup``: ``"box"`` box-projects T2 from P2 (a distant environment: T2 itself),
``"distant"`` looks T2 up from the environment's centre; the entry's reflection uses the same.

Samples that see glass from inside (its back) refract once on the way out, as the renderer's
default. At ``ior = 1`` every method returns the unbent view ray.
"""

from __future__ import annotations

import drjit as dr
import numpy as np

from ..backend import backend
from ..camera import downsample
from ..raster import sample_grid
from ..shading import box_exit_distance, fresnel, refract
from ..thickness import object_thickness, vertex_thickness
from .registry import Method, MethodError, Param, ShadingInputs, register, spec

__all__ = ["WYMAN2005", "REFRACT_SPHERE", "REFRACT_BOX", "REFRACT_THIN", "LOOKUPS", "TWO_INTERFACE",
           "sphere_exit", "box_exit", "wyman_exit", "exit_ray", "tir_mask"]

LOOKUPS = ("box", "distant")
HDRP_THIN = 0.005            # HDRP's thin-object thickness (metres there, world units here)
MIN_THICKNESS = 1e-6         # the smallest thickness a user may give (it must be > 0)
_MIN_COS = 1e-5              # HDRP's clamp of T1 . -N in the box model


# ---------------------------------------------------------------------------- the exit models

def sphere_exit(p_world, n_world, i_world, ior, thickness):
    """HDRP's sphere model: the ray leaves a sphere of diameter ``thickness`` tangent at ``p_world``.

    Parameters
    ----------
    p_world : B.Array3f
        The entry point P1, world.
    n_world : B.Array3f
        Unit outward normal at P1, on the incident side (``n . i <= 0``).
    i_world : B.Array3f
        Unit incident direction (towards the surface).
    ior : B.Float or float
        Index of refraction of the glass (outside: 1).
    thickness : B.Float or float
        The tangent sphere's diameter, > 0.

    Returns
    -------
    p2, t2, n2 : B.Array3f
        The exit point, the exit direction (unit) and the unit outward normal there.
    t1 : B.Array3f
        The direction inside the glass.
    tir : B.Bool
        Total internal reflection at the exit (t2 is then T1's mirror direction).
    """
    t1, _ = refract(i_world, n_world, dr.rcp(ior))
    # the chord of a sphere of radius r from a point on it along t1: -2 r (n . t1)
    chord = -thickness * dr.dot(n_world, t1)
    p2 = dr.fma(t1, chord, p_world)
    # (P2 - C) / r with C = P1 - N r: N - 2 (N . T1) T1, a unit vector (no world points subtracted)
    n2 = dr.normalize(dr.fma(t1, -2 * dr.dot(n_world, t1), n_world))
    t2, tir = refract(t1, -n2, ior)
    return p2, t2, n2, t1, tir


def box_exit(p_world, n_world, i_world, ior, thickness):
    """HDRP's box model: a slab of ``thickness`` behind ``p_world``, left along the view direction.

    Same parameters and results as :func:`sphere_exit`; ``n2 = -n_world`` (the far face,
    parallel to the near one), ``t2 = i_world`` and ``tir`` is always False.
    """
    B = backend()
    t1, _ = refract(i_world, n_world, dr.rcp(ior))
    distance = thickness / dr.maximum(-dr.dot(t1, n_world), _MIN_COS)
    p2 = dr.fma(t1, distance, p_world)
    tir = dr.zeros(B.Bool, dr.width(p2))
    return p2, B.Array3f(i_world), -n_world, t1, tir


def wyman_exit(inputs: ShadingInputs, i_world, ior):
    """Wyman 2005's exit point and normal from the back-face G-buffer (see the module docstring).

    Parameters
    ----------
    inputs : ShadingInputs
        With ``backfaces`` and the method's ``state`` (:func:`_prepare_wyman`).
    i_world : B.Array3f
        Unit incident direction at the visible point.
    ior : B.Float

    Returns
    -------
    As :func:`sphere_exit`.
    """
    B = backend()
    state = inputs.state
    front, back = inputs.gbuffer, inputs.backfaces
    p1, n1 = inputs.p_world, inputs.n_world
    t1, _ = refract(i_world, n1, dr.rcp(ior))
    # the angles of incidence and refraction; their ratio -> 1 / ior at normal incidence
    theta_i = dr.acos(dr.clip(-dr.dot(n1, i_world), 0.0, 1.0))
    theta_t = dr.acos(dr.clip(-dr.dot(n1, t1), 0.0, 1.0))
    ratio = dr.select(theta_i > 1e-4, theta_t / theta_i, dr.rcp(ior))
    # d_N: the per-vertex thickness interpolated at P1 (barycentrics of P1 in its triangle)
    d_n = _interpolate(state.vertex_thickness, inputs.renderer.mesh, front.triangle_id, p1, inputs.covered)
    d_n = dr.select(dr.isfinite(d_n), d_n, inputs.renderer.per_object(state.object_thickness, inputs.object_id,
                                                                        inputs.covered))
    # d_V: along the view ray to the nearest back face of the same object
    own_back = back.mask & (back.object_id == inputs.object_id) & (back.depth > front.depth)
    d_v = dr.select(own_back, dr.norm(back.p_world - p1), d_n)
    distance = dr.fma(ratio, d_v - d_n, d_n)
    p2 = dr.fma(t1, distance, p1)
    # N2: the back-face normal where P2 projects on the sample grid
    index, on_grid = _project_to_sample(inputs, p2)
    hit = on_grid & dr.gather(B.Bool, back.mask, index, active=on_grid)
    hit &= dr.gather(B.UInt32, back.object_id, index, active=hit) == inputs.object_id
    n2 = dr.gather(B.Array3f, back.n_world, index, active=hit)
    n2 = dr.select(hit, n2, dr.select(own_back, back.n_world, -n1))
    # the outward normal must face along T1 (an interpolated normal can lean the wrong way)
    n_out = dr.select(dr.dot(n2, t1) >= 0, n2, -n2)
    t2, tir = refract(t1, -n_out, ior)
    return p2, t2, n_out, t1, tir


def _interpolate(values, mesh, triangle_id, p_world, active):
    """B.Float: per-vertex ``values`` interpolated at ``p_world`` in triangle ``triangle_id``."""
    B = backend()
    corners = [dr.gather(B.UInt32, mesh.indices[k], triangle_id, active=active) for k in range(3)]
    a, b, c = (dr.gather(B.Array3f, mesh.positions, i, active=active) for i in corners)
    v0, v1, v2 = b - a, c - a, p_world - a
    d00, d01, d11 = dr.dot(v0, v0), dr.dot(v0, v1), dr.dot(v1, v1)
    d20, d21 = dr.dot(v2, v0), dr.dot(v2, v1)
    denominator = dr.fma(d00, d11, -d01 * d01)
    inv = dr.select(denominator != 0, dr.rcp(denominator), 0.0)
    v = dr.fma(d11, d20, -d01 * d21) * inv
    w = dr.fma(d00, d21, -d01 * d20) * inv
    u = 1 - v - w
    f = [dr.gather(B.Float, values, i, active=active) for i in corners]
    return dr.fma(f[0], u, dr.fma(f[1], v, f[2] * w))


def _project_to_sample(inputs: ShadingInputs, p_world):
    """(UInt32 sample index, Bool on the grid) of world points on the frame's sample grid."""
    B = backend()
    ss = inputs.gbuffer.width // inputs.frame.width
    view = sample_grid(inputs.frame, ss)
    # camera space, then the sample grid's screen coordinates (row 0 at the top)
    d = p_world - view.origin
    x_c, y_c, z_c = dr.dot(d, view.right), dr.dot(d, view.up), dr.dot(d, view.forward)
    scale = view.focal / z_c
    x = dr.floor(dr.fma(x_c, scale, view.half_width))
    y = dr.floor(dr.fma(-y_c, scale, view.half_height))
    on_grid = (z_c > view.near) & (x >= 0) & (y >= 0) & (x < view.width_f) & (y < B.Float(view.height))
    column = B.UInt32(dr.select(on_grid, x, 0.0))
    row = B.UInt32(dr.select(on_grid, y, 0.0))
    return row * B.UInt32(view.width) + column, on_grid


# ---------------------------------------------------------------------------- hooks

def _lookup(inputs: ShadingInputs, p_world, dir_world):
    """The method's lookup: box-projected from ``p_world`` (``lookup = "box"``) or at infinity."""
    environment = inputs.environment
    if inputs.params.get("lookup", "box") == "box":
        return environment.sample(environment.box_direction(p_world, dir_world))
    return environment.sample(dir_world)


def exit_ray(inputs: ShadingInputs, e_world, ior):
    """The method's exit (p2, t2, n2, t1, tir) for every sample that sees glass from its front.

    ``inputs.params`` decides the model (the method is ``inputs.state.method``); ``tir`` is
    False where the sample does not see a front face. In a box environment an exit point
    beyond the walls (the box model near grazing incidence) is pulled back to where the
    segment P1 P2 leaves the box: the light cannot come from behind the walls.
    """
    state = inputs.state
    i_world = -e_world
    if state.method == "wyman2005":
        p2, t2, n2, t1, tir = wyman_exit(inputs, i_world, ior)
    else:
        thickness = _thickness(inputs)
        model = sphere_exit if state.method == "refract_sphere" else box_exit
        p2, t2, n2, t1, tir = model(inputs.p_world, inputs.n_world, i_world, ior, thickness)
    environment = inputs.environment
    if environment.is_box:
        step = p2 - inputs.p_world
        reach = box_exit_distance(inputs.p_world, step, environment.center, environment.half_size)
        moved = dr.dot(step, step) > 0
        p2 = dr.select(moved, dr.fma(step, dr.minimum(reach, 1.0), inputs.p_world), p2)
    return p2, t2, n2, t1, tir & inputs.front & inputs.covered


def _thickness(inputs: ShadingInputs):
    """B.Float: the ``thickness`` parameter (uploaded by ``prepare``: ``state.thickness``), or each
    sample's object's (``object_thickness``)."""
    if inputs.state.thickness is not None:
        return inputs.state.thickness
    return inputs.renderer.per_object(inputs.state.object_thickness, inputs.object_id, inputs.covered)


def _transmission(inputs: ShadingInputs, e_world, ior):
    """tau2 L(P2, T2) from the front; from inside, one interface (the renderer's default)."""
    p2, t2, n2, t1, tir = exit_ray(inputs, e_world, ior)
    # Fresnel at the exit: the eye's side is inside the glass (n2 . -t1 < 0)
    f2 = fresnel(dr.dot(n2, -t1), ior, inputs.fresnel)
    tau2 = dr.select(tir, 1.0, 1.0 - f2)
    two = tau2 * _lookup(inputs, p2, t2)
    # seen from inside: the renderer's single interface leaving the glass
    t_out, _ = refract(-e_world, inputs.n_world, ior)
    one = _lookup(inputs, inputs.p_world, t_out)
    return dr.select(inputs.front, two, one)


class _State:
    """What ``prepare`` made: the method's name, per-object thickness, per-vertex thickness, and the
    ``thickness`` parameter where it is given (B.Float, one opaque lane; None: the object's). Inside
    :func:`envmap_core.backend.differentiable` it is an AD array: a loss of the frame differentiates
    back to it (``compare.fit``)."""

    def __init__(self, method: str, object_thickness, vertex_thickness=None, thickness=None):
        self.method = method
        self.object_thickness = object_thickness
        self.vertex_thickness = vertex_thickness
        self.thickness = thickness


def _prepare_model(name: str):
    def prepare(renderer, params):
        B = backend()
        given = float(params["thickness"])
        return _State(name, B.Float(object_thickness(renderer.scene)),
                      thickness=dr.opaque(B.Float, given) if given > 0 else None)
    return prepare


def _prepare_wyman(renderer, params):
    """The per-vertex thickness of every mesh (cast once; cached by the mesh's bytes)."""
    B = backend()
    mesh = renderer.mesh_host
    per_object = object_thickness(renderer.scene)
    d_n = vertex_thickness(mesh.positions, mesh.normals, mesh.triangles, renderer.object_id_host)
    return _State("wyman2005", B.Float(per_object), B.Float(np.ascontiguousarray(d_n, np.float32)))


# ---------------------------------------------------------------------------- registration

_LOOKUP = Param("lookup", "box", "the exit ray's lookup: box-projected from the exit point P2 (a distant "
                "environment: at infinity), or from the environment's centre", choices=LOOKUPS)


def _thickness_param(default: float, what: str) -> Param:
    return Param("thickness", default, what, minimum=MIN_THICKNESS)


WYMAN2005 = register(Method(
    name="wyman2005", family="refraction", materials=("glass",),
    needs=frozenset({"backfaces", "thickness", "box"}),
    description="two interfaces in image space (Wyman 2005): exit point from back-face depth and per-vertex "
                "thickness, exit normal from the back-face buffer",
    radiance=_lookup, transmission=_transmission, prepare=_prepare_wyman, params=(_LOOKUP,)))

REFRACT_SPHERE = register(Method(
    name="refract_sphere", family="refraction", materials=("glass",), needs=frozenset({"box"}),
    description="two interfaces through a tangent sphere of diameter = thickness (Unity HDRP's sphere model)",
    radiance=_lookup, transmission=_transmission, prepare=_prepare_model("refract_sphere"),
    params=(_thickness_param(0.0, "the tangent sphere's diameter (world units, > 0); default: the object's "
                                  "(a sphere's diameter, else the view axis through its bounding box)"), _LOOKUP)))

REFRACT_BOX = register(Method(
    name="refract_box", family="refraction", materials=("glass",), needs=frozenset({"box"}),
    description="two interfaces through a slab of the given thickness, leaving along the view direction "
                "(Unity HDRP's box model)",
    radiance=_lookup, transmission=_transmission, prepare=_prepare_model("refract_box"),
    params=(_thickness_param(0.0, "the slab's thickness along -N (world units, > 0); default: the object's "
                                  "(a sphere's diameter, else the view axis through its bounding box)"), _LOOKUP)))

REFRACT_THIN = register(Method(
    name="refract_thin", family="refraction", materials=("glass",), needs=frozenset({"box"}),
    description="the box model at a small fixed thickness: a thin pane (Unity HDRP's thin model)",
    radiance=_lookup, transmission=_transmission, prepare=_prepare_model("refract_thin"),
    params=(_thickness_param(HDRP_THIN, "the pane's thickness (world units, > 0; HDRP: 0.005)"), _LOOKUP)))

#: The methods of this family, in the order the report lists them.
TWO_INTERFACE = ("wyman2005", "refract_sphere", "refract_box", "refract_thin")


# ---------------------------------------------------------------------------- diagnostics

def tir_mask(renderer, method="wyman2005", *, ss: int = 1, params: dict | None = None,
             fresnel_mode: str = "exact", camera=None) -> np.ndarray:
    """Where the method's exit ray is totally internally reflected, for one frame.

    Parameters
    ----------
    renderer : envmap_core.render.Renderer
        The prepared scene.
    method : str, Method or MethodSpec
        One of :data:`TWO_INTERFACE` (with ``params``).
    ss : int, keyword-only
        Sub-pixel grid, as :meth:`~envmap_core.render.Renderer.render`.

    Returns
    -------
    np.ndarray
        float32 [H, W]: the fraction of each pixel's samples on glass seen from the front whose
        exit reflected (``> 0`` marks a TIR pixel; ``(mask > 0).sum()`` counts them).

    Raises
    ------
    MethodError
        For a method not of this family, or bad parameters.
    """
    chosen = spec(method, params)
    if chosen.name not in TWO_INTERFACE:
        raise MethodError(f"tir_mask: {chosen.name} is not a two-interface method (expected one of "
                          f"{', '.join(TWO_INTERFACE)})")
    inputs = renderer.shading_inputs(chosen, ss=ss, fresnel=fresnel_mode, camera=camera)
    B = backend()
    glass = inputs.covered & (renderer.per_object(renderer.materials.refraction, inputs.object_id,
                                                  inputs.covered) > 0)
    ior = dr.select(inputs.covered, renderer.per_object(renderer.materials.ior, inputs.object_id,
                                                        inputs.covered), 1.5)
    *_, tir = exit_ray(inputs, inputs.e_view, ior)
    flags = B.Float(tir & glass)
    frame = inputs.frame
    samples = np.asarray(flags.numpy(), np.float32).reshape(frame.height * ss, frame.width * ss)
    return downsample(samples, ss)
