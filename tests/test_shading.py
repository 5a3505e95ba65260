"""Shading functions: the laws of reflection and refraction, Fresnel, box projection, lights, textures."""

import numpy as np
import pytest

from envmap_core import shading
from envmap_core.shading import on_numpy

reflect = on_numpy(shading.reflect)
refract = on_numpy(shading.refract)
fresnel_exact = on_numpy(shading.fresnel_exact)
fresnel_schlick = on_numpy(shading.fresnel_schlick)
box_project = on_numpy(shading.box_project)
phong = on_numpy(shading.phong)


@pytest.fixture
def rng():
    return np.random.default_rng(20240513)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _pairs(rng, count):
    """Random unit normals n and unit eye vectors e with n.e > 0 (float64)."""
    n = _unit(rng.normal(size=(count, 3)))
    e = _unit(rng.normal(size=(count, 3)))
    e = np.where((n * e).sum(-1, keepdims=True) < 0, -e, e)
    return n, e


def test01_law_of_reflection(rng):
    n, e = _pairs(rng, 5000)
    r = reflect(e, n)
    assert np.allclose(np.linalg.norm(r, axis=-1), 1, atol=1e-5)
    # equal angles on either side of the normal, in the plane of n and e
    assert np.allclose((r * n).sum(-1), (e * n).sum(-1), atol=1e-5)
    assert np.allclose(np.linalg.det(np.stack([n, e, r], 1)), 0, atol=1e-5)
    assert np.allclose(np.cross(r + e, n), 0, atol=1e-5)


@pytest.mark.parametrize("eta", [1 / 1.5, 1 / 1.33, 1.5, 2.4])
def test02_snell(rng, eta):
    n, e = _pairs(rng, 5000)
    i = -e
    t, tir = refract(i, n, eta)
    ok = ~tir
    assert ok.sum() > 300
    sin_i = np.linalg.norm(np.cross(i, n), axis=-1)
    sin_t = np.linalg.norm(np.cross(t, n), axis=-1)
    assert np.allclose(np.linalg.norm(t, axis=-1), 1, atol=1e-5)
    assert np.allclose(sin_t[ok], eta * sin_i[ok], atol=2e-5)
    # coplanar with i and n, on the far side of the interface
    assert np.allclose(np.linalg.det(np.stack([n, i, t], 1))[ok], 0, atol=1e-5)
    assert ((t * n).sum(-1)[ok] < 0).all()


def test03_total_internal_reflection_beyond_critical_angle():
    eta = 1.5                                   # leaving glass of index 1.5 into vacuum
    critical = np.arcsin(1 / eta)
    angles = np.concatenate([np.linspace(0, critical - 1e-3, 50), np.linspace(critical + 1e-3, np.pi / 2 - 1e-3, 50)])
    n = np.tile([0.0, 0.0, 1.0], (len(angles), 1))
    i = np.stack([np.sin(angles), np.zeros_like(angles), -np.cos(angles)], -1)
    t, tir = refract(i, n, eta)
    assert (tir == (angles > critical)).all()
    mirror = reflect(-i, n)
    assert np.allclose(t[tir], mirror[tir], atol=1e-6)
    # and the exact Fresnel term is 1 there (cos_theta_i < 0: the eye is inside, eta = n_in / n_out)
    f = fresnel_exact(-np.cos(angles), 1.5)
    assert np.all(f[angles > critical] == 1)
    assert np.all(f[angles < critical] < 1)


def test04_eta_one_is_the_identity(rng):
    n, e = _pairs(rng, 2000)
    t, tir = refract(-e, n, 1.0)
    assert not tir.any()
    assert np.allclose(t, -e, atol=1e-6)
    assert np.all(fresnel_exact((n * e).sum(-1), 1.0) == 0)


def _fresnel_reference(cos_i, n1, n2):
    """Textbook unpolarised Fresnel reflectance from medium n1 into n2 (float64)."""
    sin_t = n1 / n2 * np.sqrt(1 - cos_i ** 2)
    with np.errstate(invalid="ignore"):
        cos_t = np.sqrt(1 - sin_t ** 2)
    rs = ((n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t)) ** 2
    rp = ((n1 * cos_t - n2 * cos_i) / (n1 * cos_t + n2 * cos_i)) ** 2
    return np.where(sin_t >= 1, 1.0, (rs + rp) / 2)


def test05_fresnel_exact_against_the_textbook():
    cos_i = np.linspace(0.01, 1, 200)
    # outside: vacuum -> glass 1.5; at normal incidence ((1.5 - 1) / 2.5)^2 = 0.04
    assert np.allclose(fresnel_exact(cos_i, 1.5), _fresnel_reference(cos_i, 1.0, 1.5), atol=1e-6)
    assert fresnel_exact(np.array([1.0]), 1.5)[0] == pytest.approx(0.04, abs=1e-7)
    # inside: glass -> vacuum (cos_theta_i < 0 against the outward normal)
    assert np.allclose(fresnel_exact(-cos_i, 1.5), _fresnel_reference(cos_i, 1.5, 1.0), atol=1e-6)
    # Brewster's angle: the p-polarised part vanishes
    brewster = np.cos(np.arctan(1.5))
    expected = _fresnel_reference(np.array([brewster]), 1.0, 1.5)
    assert fresnel_exact(np.array([brewster]), 1.5)[0] == pytest.approx(expected[0], abs=1e-6)
    assert fresnel_exact(np.array([0.0]), 1.5)[0] == 1.0     # grazing


def test06_schlick_approximates_exact():
    cos_i = np.linspace(0.0, 1, 200)
    exact = fresnel_exact(cos_i, 1.5)
    schlick = fresnel_schlick(cos_i, 1.5)
    assert np.abs(schlick - exact).max() < 0.06
    assert schlick[-1] == pytest.approx(0.04, abs=1e-6)
    inside = fresnel_schlick(-cos_i, 1.5)
    beyond = cos_i < np.cos(np.arcsin(1 / 1.5))
    assert np.all(inside[beyond] == 1)
    assert np.abs(inside[~beyond] - fresnel_exact(-cos_i, 1.5)[~beyond]).max() < 0.1


def test07_fresnel_modes():
    import drjit as dr
    from envmap_core.backend import backend
    B = backend()
    cos = B.Float([0.3, 0.9])
    assert np.all(np.array(shading.fresnel(cos, 1.5, "none")) == 0)
    assert np.allclose(np.array(shading.fresnel(cos, 1.5, "exact")), np.array(shading.fresnel_exact(cos, 1.5)))
    with pytest.raises(ValueError, match="'fast'.*none, schlick, exact"):
        shading.fresnel(cos, 1.5, "fast")
    assert dr.width(shading.fresnel(cos, 1.5, "schlick")) == 2


def _numpy_box_exit(p, d, center, half):
    """Independent ray-box exit: the smallest positive distance to each of the 6 planes, float64."""
    best = np.full(len(p), np.inf)
    for axis in range(3):
        for wall in (center[axis] - half, center[axis] + half):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (wall - p[:, axis]) / d[:, axis]
            hit = p + t[:, None] * d
            others = [k for k in range(3) if k != axis]
            inside = np.all(np.abs(hit[:, others] - center[others]) <= half * (1 + 1e-9), axis=1)
            best = np.where((t > 0) & inside & (t < best), t, best)
    return p + best[:, None] * d - center


def test08_box_project_matches_an_independent_intersection(rng):
    center, half = np.array([0.5, -1.0, 2.0]), 3.0
    p = center + rng.uniform(-0.99, 0.99, size=(4000, 3)) * half
    d = _unit(rng.normal(size=(4000, 3)))
    ours = box_project(p, d, tuple(center), half)
    theirs = _numpy_box_exit(p, d, center, half)
    assert np.allclose(ours, theirs, atol=1e-4 * half)
    # the hit lies on the box surface
    assert np.allclose(np.abs(ours).max(-1), half, atol=1e-4 * half)


def test09_huge_box_projection_is_the_direction(rng):
    p = rng.uniform(-1, 1, size=(1000, 3))
    d = _unit(rng.normal(size=(1000, 3)))
    lookup = _unit(box_project(p, d, (0.0, 0.0, 0.0), 1e4))
    assert np.abs(lookup - d).max() < 1e-3


def test10_phong_terms():
    n = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    r = n.copy()
    albedo = np.array([[0.5, 0.25, 1.0]] * 3)
    lights = [((0.0, -1.0, 0.0), (2.0, 2.0, 2.0))]          # straight down, irradiance 2
    out = phong(n, r, albedo, 0.1, 0.8, 0.0, 10.0, lights)
    # facing the light: albedo (ka + kd E / pi); facing away: ambient only
    assert np.allclose(out[0], albedo[0] * (0.1 + 0.8 * 2 / np.pi), atol=1e-6)
    assert np.allclose(out[2], albedo[2] * 0.1, atol=1e-6)
    spec = phong(n, r, albedo, 0.0, 0.0, 0.5, 10.0, lights)
    assert np.allclose(spec[0], 0.5 * 2, atol=1e-6)


def test11_texture_bilinear_texel_centres_and_clamp():
    from envmap_core.backend import backend
    B = backend()
    image = np.arange(4 * 3 * 3, dtype=np.float32).reshape(4, 3, 3)   # 4 rows, 3 columns
    texels = B.Float(image.ravel())
    lookup = on_numpy(lambda uv: shading.texture_bilinear(texels, 3, 4, uv))
    rows, cols = np.meshgrid(np.arange(4), np.arange(3), indexing="ij")
    uv = np.stack([(cols.ravel() + 0.5) / 3, (rows.ravel() + 0.5) / 4], -1)
    assert np.allclose(lookup(uv), image.reshape(-1, 3), atol=1e-5)
    # half-way between texel centres: the mean; outside [0, 1]: the border texel
    mid = lookup(np.array([[1.0 / 3, 0.125]]))
    assert np.allclose(mid[0], (image[0, 0] + image[0, 1]) / 2, atol=1e-5)
    corner = lookup(np.array([[-0.5, -0.5], [1.5, 1.5]]))
    assert np.allclose(corner, [image[0, 0], image[-1, -1]], atol=1e-5)
