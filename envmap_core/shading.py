"""Shading functions of the cube-map renderer: pure functions on drjit arrays.

Every function takes and returns drjit arrays of the backend (``B.Array3f`` for vectors,
``B.Float`` for scalars per element, ``B.Bool`` for masks; plain Python floats broadcast), all
in **world** space, and composes into one kernel. :func:`on_numpy` turns any of them into a
function of numpy arrays (``[..., 3]`` vectors, ``[...]`` scalars), for tests and tools.

Vector conventions (the seed's): ``e`` points from the surface towards the eye, ``i = -e`` is
the incident direction (travelling towards the surface), ``n`` is a unit normal; all unit length.
"""

from __future__ import annotations

import functools

import drjit as dr
import numpy as np

from .backend import backend, to_numpy

__all__ = ["reflect", "refract", "fresnel", "fresnel_exact", "fresnel_schlick", "box_exit_distance",
           "box_project", "phong", "texture_bilinear", "on_numpy", "FRESNEL_MODES"]

FRESNEL_MODES = ("none", "schlick", "exact")


# --------------------------------------------------------------------------- reflection

def reflect(e, n):
    """The mirror direction ``R = 2 (n.e) n - e`` of ``e`` (towards the eye) about ``n``.

    Parameters
    ----------
    e, n : B.Array3f
        Unit vectors, world.

    Returns
    -------
    B.Array3f
        Unit vector, world: the direction the eye's ray leaves in.
    """
    return dr.fma(n, 2 * dr.dot(n, e), -e)


# --------------------------------------------------------------------------- refraction

def refract(i, n, eta):
    """Heckbert's refraction ``T = eta i - (eta (n.i) + sqrt(k)) n``, ``k = 1 - eta^2 (1 - (n.i)^2)``.

    Parameters
    ----------
    i : B.Array3f
        Unit incident direction (towards the surface), world.
    n : B.Array3f
        Unit normal on the incident side (``n.i <= 0``), world.
    eta : B.Float or float
        ``n_incident / n_transmitted`` (entering glass of index ior from vacuum: ``1 / ior``).

    Returns
    -------
    t : B.Array3f
        The unit transmitted direction; under total internal reflection (``k < 0``) the mirror
        direction ``reflect(-i, n)`` instead.
    tir : B.Bool
        Where total internal reflection happened.
    """
    cos_i = dr.dot(n, i)
    # k = 1 - eta^2 (1 - cos_i^2), written without the cancellation at eta = 1
    eta2 = eta * eta
    k = dr.fma(eta2, cos_i * cos_i, 1 - eta2)
    tir = k < 0
    t = dr.fma(i, eta, -n * dr.fma(eta, cos_i, dr.safe_sqrt(k)))
    t = dr.select(tir, reflect(-i, n), t)
    return dr.normalize(t), tir


# --------------------------------------------------------------------------- Fresnel

def fresnel_exact(cos_theta_i, eta):
    """Unpolarised Fresnel reflectance of a smooth dielectric interface, as Mitsuba 3 computes it.

    Parameters
    ----------
    cos_theta_i : B.Float
        Cosine between the outward normal and the direction towards the eye (``n.e``):
        >= 0 when the eye is outside, < 0 inside.
    eta : B.Float or float
        ``n_inside / n_outside`` (Mitsuba's ``int_ior / ext_ior``; glass in vacuum: ior).

    Returns
    -------
    B.Float
        Reflectance in [0, 1]; 1 under total internal reflection, 0 when eta = 1.

    References
    ----------
    mitsuba3 ``include/mitsuba/render/fresnel.h``, ``fresnel(cos_theta_i, eta)``.
    """
    outside = cos_theta_i >= 0
    rcp_eta = dr.rcp(eta)
    eta_it = dr.select(outside, eta, rcp_eta)
    eta_ti = dr.select(outside, rcp_eta, eta)
    cos_t_sqr = dr.fma(-dr.fma(-cos_theta_i, cos_theta_i, 1), eta_ti * eta_ti, 1)
    cos_i = dr.abs(cos_theta_i)
    cos_t = dr.safe_sqrt(cos_t_sqr)
    a_s = dr.fma(-eta_it, cos_t, cos_i) / dr.fma(eta_it, cos_t, cos_i)
    a_p = dr.fma(-eta_it, cos_i, cos_t) / dr.fma(eta_it, cos_i, cos_t)
    r = 0.5 * (a_s * a_s + a_p * a_p)
    matched = eta == 1
    # grazing: R -> 1; below 1e-30 the products above underflow to (flushed) subnormals and give 0/0
    grazing = cos_i < 1e-30
    r = dr.select(matched | grazing, dr.select(matched, 0.0, 1.0), r)
    return r


def fresnel_schlick(cos_theta_i, eta):
    """Schlick's approximation ``R0 + (1 - R0) (1 - cos)^5``, ``R0 = ((eta - 1) / (eta + 1))^2``.

    Same parameters as :func:`fresnel_exact`. ``cos`` is the cosine on the side of the lower
    index (the transmitted angle when the eye is inside the denser medium); 1 under total
    internal reflection, 0 when eta = 1 (as the exact formula).
    """
    r0 = ((eta - 1) / (eta + 1)) ** 2
    outside = cos_theta_i >= 0
    eta_ti = dr.select(outside, dr.rcp(eta), eta)
    cos_t_sqr = dr.fma(-dr.fma(-cos_theta_i, cos_theta_i, 1), eta_ti * eta_ti, 1)
    tir = cos_t_sqr < 0
    cos_t = dr.safe_sqrt(cos_t_sqr)
    # the angle in the optically thinner medium
    denser_side_is_incident = dr.select(outside, eta < 1, eta > 1)
    cos = dr.select(denser_side_is_incident, cos_t, dr.abs(cos_theta_i))
    m = 1 - cos
    r = dr.fma(1 - r0, (m * m) * (m * m) * m, r0)
    r = dr.select(tir, 1.0, r)
    return dr.select(eta == 1, 0.0, r)      # no interface, no reflection (Schlick alone gives (1 - cos)^5)


def fresnel(cos_theta_i, eta, mode: str):
    """Reflectance by ``mode``: "exact" (:func:`fresnel_exact`), "schlick", or "none" (0).

    With "none" the glass shows refraction alone (the seed's IV.A); total internal reflection
    still reflects, through :func:`refract`.
    """
    if mode == "exact":
        return fresnel_exact(cos_theta_i, eta)
    if mode == "schlick":
        return fresnel_schlick(cos_theta_i, eta)
    if mode == "none":
        return dr.zeros(type(cos_theta_i), dr.width(cos_theta_i)) if dr.is_array_v(cos_theta_i) else 0.0
    raise ValueError(f"unknown fresnel mode {mode!r} (expected one of {', '.join(FRESNEL_MODES)})")


# --------------------------------------------------------------------------- box projection

def box_exit_distance(p, d, center, half_size):
    """Distance t >= 0 along ``p + t d`` to where the ray leaves the box ``center +- half_size``.

    Parameters
    ----------
    p : B.Array3f
        Ray origins, world (inside the box for a meaningful exit; outside, the far side).
    d : B.Array3f
        Ray directions, world, non-zero (need not be unit: t is in units of ``|d|``).
    center : B.Array3f
        Box centre, world.
    half_size : B.Float, float or B.Array3f
        Half the edge length (a cube), or half the edge length along each axis (x, y, z).

    Returns
    -------
    B.Float
        The slab method's far distance, clamped at 0.
    """
    B = backend()
    per_axis = dr.is_array_v(half_size) and dr.size_v(half_size) == 3
    t = None
    for k in range(3):
        dk, pk, ck = d[k], p[k], center[k]
        hk = half_size[k] if per_axis else half_size
        wall = dr.select(dk >= 0, ck + hk, ck - hk)
        tk = dr.select(dk != 0, (wall - pk) / dk, dr.inf)
        t = tk if t is None else dr.minimum(t, tk)
    return dr.maximum(B.Float(t), 0.0)


def box_project(p, d, center, half_size):
    """The seed's "pure vector" lookup: the direction from the box centre to where ``p + t d`` exits.

    Same parameters as :func:`box_exit_distance`; returns B.Array3f (not normalised), world.
    """
    t = box_exit_distance(p, d, center, half_size)
    return dr.fma(d, t, p) - center


# --------------------------------------------------------------------------- lights

def phong(n, r, albedo, ka, kd, ks, shininess, lights):
    """The seed's Phong terms over a Lambertian albedo, lit by directional lights (no shadows).

    ``albedo (ka + kd sum_l E_l max(0, n.l) / pi) + ks sum_l E_l max(0, r.l)^shininess``.

    Parameters
    ----------
    n : B.Array3f
        Unit shading normal, world.
    r : B.Array3f
        Unit mirror direction of the eye vector (:func:`reflect`), world.
    albedo : B.Array3f
    ka, kd, ks, shininess : B.Float or float
    lights : sequence of (direction, irradiance)
        ``direction``: B.Array3f or 3 floats, the way the light travels; ``irradiance``:
        B.Array3f or 3 floats (linear RGB, on a surface facing the light).

    Returns
    -------
    B.Array3f
        Radiance, linear RGB.
    """
    B = backend()
    diffuse = B.Array3f(0)
    specular = B.Array3f(0)
    for direction, irradiance in lights:
        to_light = -dr.normalize(B.Array3f(direction))
        irradiance = B.Array3f(irradiance)
        diffuse += irradiance * dr.maximum(dr.dot(n, to_light), 0)
        specular += irradiance * dr.power(dr.maximum(dr.dot(r, to_light), 0), shininess)
    return albedo * (ka + kd * diffuse * (1 / dr.pi)) + ks * specular


# --------------------------------------------------------------------------- textures

def texture_bilinear(texels, width, height, uv, active=True):
    """Bilinear lookup of an image at texture coordinates, as Mitsuba's ``bitmap`` (clamp mode).

    Parameters
    ----------
    texels : B.Float
        The image ``float32 [height, width, 3]`` flattened (row 0 first).
    width, height : int or B.Int32
        Image size in texels.
    uv : B.Array2f
        Texture coordinates: ``u`` along a row (0 at column 0's left edge, 1 at the last
        column's right edge), ``v`` down the rows (0 at row 0's top edge). Texel (row i,
        column j) is centred at ``((j + 0.5) / width, (i + 0.5) / height)``; outside [0, 1]
        the border texels extend (clamp).
    active : B.Bool
        Lanes to look up (the others return 0 without touching memory).

    Returns
    -------
    B.Array3f
        Linear RGB.
    """
    B = backend()
    x = dr.fma(uv.x, B.Float(width), -0.5)
    y = dr.fma(uv.y, B.Float(height), -0.5)
    x0, y0 = dr.floor(x), dr.floor(y)
    fx, fy = x - x0, y - y0
    x_max, y_max = B.Int32(width) - 1, B.Int32(height) - 1
    columns = [dr.clip(B.Int32(x0) + k, 0, x_max) for k in (0, 1)]
    rows = [dr.clip(B.Int32(y0) + k, 0, y_max) for k in (0, 1)]

    def fetch(row, column):
        index = B.UInt32((row * B.Int32(width) + column) * 3)
        return B.Array3f(*(dr.gather(B.Float, texels, index + k, active=active) for k in range(3)))

    top = dr.lerp(fetch(rows[0], columns[0]), fetch(rows[0], columns[1]), fx)
    bottom = dr.lerp(fetch(rows[1], columns[0]), fetch(rows[1], columns[1]), fx)
    return dr.lerp(top, bottom, fy)


# --------------------------------------------------------------------------- numpy

def on_numpy(function):
    """``function`` of numpy arrays instead of drjit arrays.

    Arguments: a float array ``[..., 3]`` or ``[..., 2]`` (at least 2-D) becomes ``B.Array3f`` /
    ``B.Array2f``, any other float array ``[...]`` a ``B.Float``, a bool array a ``B.Bool``, a
    tuple of 3 numbers a broadcast ``B.Array3f``; anything else passes through. All arrays share
    one leading shape ``[...]``. Results come back as numpy arrays of that shape (vectors with a
    last axis of 3 or 2), tuples element-wise.
    """
    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        B = backend()
        shape = None

        def to_dr(value):
            nonlocal shape
            if isinstance(value, np.ndarray):
                if value.dtype == bool:
                    shape = value.shape
                    return B.Bool(np.ascontiguousarray(value.ravel()))
                if value.ndim >= 2 and value.shape[-1] in (2, 3):
                    shape = value.shape[:-1]
                    flat = value.reshape(-1, value.shape[-1]).astype(np.float32)
                    cls = B.Array3f if value.shape[-1] == 3 else B.Array2f
                    return cls(*(B.Float(np.ascontiguousarray(flat[:, k])) for k in range(value.shape[-1])))
                shape = value.shape
                return B.Float(np.ascontiguousarray(value.astype(np.float32).ravel()))
            if isinstance(value, tuple) and len(value) == 3 and all(isinstance(c, (int, float)) for c in value):
                return B.Array3f(*(float(c) for c in value))
            return value

        result = function(*(to_dr(a) for a in args), **{k: to_dr(v) for k, v in kwargs.items()})

        def to_np(value):
            if isinstance(value, tuple):
                return tuple(to_np(v) for v in value)
            if not dr.is_array_v(value):
                return value
            array = to_numpy(value)
            if shape is None:
                return array
            if array.ndim == 2:
                return array.reshape(*shape, array.shape[-1])
            return array.reshape(shape) if array.size == int(np.prod(shape)) else array
        return to_np(result)
    return wrapper
