"""Local regressions injected in-process: each must fail ``check --quick`` (exit 2) naming its case.

The committed baseline (``reports/thresholds.toml``) is checked on the one scene each bug shows in;
the bug is monkeypatched into the cube-map renderer (the references come from Mitsuba, untouched):

- box projection with the box centre moved by 1 % of half_size (``room_offset``, camera and sphere
  off the centre of a small room);
- the per-pixel eye vector left un-normalised, ``O - P`` (a mirror's reflected direction does not
  change with its length, so it shows where the eye vector's length enters: Fresnel and refraction,
  ``glass_sphere``);
- the cube map turned 0.5 degrees about y (``sphere_distant``);

and one in each later method family, each on a scene where its method is close to the truth:

- distance map: the secant refinement dropped (``secant_steps`` 0 by default; ``mirror_near_box``);
- two-interface refraction: HDRP's sphere model with the tangent sphere's radius taken for its
  diameter (``glass_room``, every Fresnel mode);
- glossy: its dominant direction dropped (`dominant = "none"`: the lookup along R; ``rough_spheres``).
"""

import dataclasses
import importlib
import math
from pathlib import Path

import numpy as np
import pytest

from compare import cli
from envmap_core.cubemap import CubeMap
from envmap_core.methods import refraction, registry

render = importlib.import_module("envmap_core.render")     # the module (envmap_core.render is also a function)

ROOT = Path(__file__).resolve().parent.parent
THRESHOLDS = ROOT / "reports" / "thresholds.toml"


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("groundtruth")


def _check(scene: str, cache: Path, tmp_path: Path, capsys) -> tuple[int, str]:
    code = cli.main(["check", "--quick", "--thresholds", str(THRESHOLDS), "--cache", str(cache),
                     "--out", str(tmp_path / "check"), str(ROOT / "scenes" / f"{scene}.toml")])
    return code, capsys.readouterr().out


def _failed_cases(out: str) -> set[str]:
    return {case for case, _ in _failures(out)}


def _failures(out: str) -> set[tuple[str, str]]:
    """(case, metric) of every FAIL line, e.g. ("room_offset/box_projected", "psnr_masked")."""
    found = set()
    for line in out.splitlines():
        if line.startswith("FAIL: "):
            case, rest = line[len("FAIL: "):].split(": ", 1)
            found.add((case, rest.split()[0]))
    return found


@pytest.mark.slow
def test01_box_centre_moved_by_one_percent(cache, tmp_path, monkeypatch, capsys):
    original = render.box_project

    def moved(p, d, center, half_size):
        shifted = center + type(center)(0.01 * half_size, 0.0, 0.0)
        return original(p, d, shifted, half_size)

    monkeypatch.setattr(render, "box_project", moved)
    code, out = _check("room_offset", cache, tmp_path, capsys)
    assert code == 2, out
    # measured: psnr_masked 27.31 dB against the baseline's 35.57 (the old sub-pixel margins failed at 23.85 only)
    assert ("room_offset/box_projected", "psnr_masked") in _failures(out), out


@pytest.mark.slow
def test02_eye_vector_not_normalised(cache, tmp_path, monkeypatch, capsys):
    unnormalised = dataclasses.replace(registry.get("per_pixel_eye"),
                                       eye=lambda inputs: inputs.origin_world - inputs.p_world)
    monkeypatch.setitem(registry._REGISTRY, "per_pixel_eye", unnormalised)
    code, out = _check("glass_sphere", cache, tmp_path, capsys)
    assert code == 2, out
    # measured: the schlick mode, psnr_masked 7.95 dB against 10.84; exact and none stay within their
    # levels on this scene. The check must name the case that moved: a check that fails without naming
    # it, or names another, fails here.
    assert ("glass_sphere/per_pixel_eye/schlick", "psnr_masked") in _failures(out), out


@pytest.mark.slow
def test03_cube_map_turned_half_a_degree(cache, tmp_path, monkeypatch, capsys):
    original = render.EnvironmentLookup.sample
    c, s = math.cos(math.radians(0.5)), math.sin(math.radians(0.5))

    def turned(self, dir_world):
        x, y, z = dir_world.x, dir_world.y, dir_world.z
        return original(self, type(dir_world)(c * x + s * z, y, -s * x + c * z))

    monkeypatch.setattr(render.EnvironmentLookup, "sample", turned)
    code, out = _check("sphere_distant", cache, tmp_path, capsys)
    assert code == 2, out
    # measured: psnr_masked 41.69 dB against the baseline's 53.88
    assert ("sphere_distant/per_pixel_eye", "psnr_masked") in _failures(out), out


def _with_defaults(monkeypatch, name: str, **defaults):
    """The registered method ``name`` with other parameter defaults (the case keeps its label)."""
    method = registry.get(name)
    params = tuple(dataclasses.replace(p, default=defaults[p.name]) if p.name in defaults else p
                   for p in method.params)
    monkeypatch.setitem(registry._REGISTRY, name, dataclasses.replace(method, params=params))


@pytest.mark.slow
def test04_distance_map_without_the_secant_search(cache, tmp_path, monkeypatch, capsys):
    _with_defaults(monkeypatch, "distance_map", secant_steps=0)
    code, out = _check("mirror_near_box", cache, tmp_path, capsys)
    assert code == 2, out
    # measured: psnr_masked 26.15 dB against the fail level 30.56 (ssim and flip fail too)
    assert ("mirror_near_box/distance_map", "psnr_masked") in _failures(out), out


@pytest.mark.slow
def test05_refract_sphere_radius_for_diameter(cache, tmp_path, monkeypatch, capsys):
    original = refraction.sphere_exit

    def halved(p_world, n_world, i_world, ior, thickness):
        return original(p_world, n_world, i_world, ior, thickness * 0.5)

    monkeypatch.setattr(refraction, "sphere_exit", halved)
    code, out = _check("glass_room", cache, tmp_path, capsys)
    assert code == 2, out
    # measured: psnr_masked 15.95 / 14.60 / 15.87 dB (exact / none / schlick) against the fail levels 27.69 / 20.64 / 27.20
    for mode in ("exact", "none", "schlick"):
        assert (f"glass_room/refract_sphere/{mode}", "psnr_masked") in _failures(out), out


@pytest.mark.slow
def test06_glossy_without_the_dominant_direction(cache, tmp_path, monkeypatch, capsys):
    _with_defaults(monkeypatch, "glossy", dominant="none")
    code, out = _check("rough_spheres", cache, tmp_path, capsys)
    assert code == 2, out
    # measured: psnr_masked 25.17 dB against the fail level 28.33 (flip_masked fails too)
    assert ("rough_spheres/glossy", "psnr_masked") in _failures(out), out


@pytest.mark.slow
def test07_the_sun_ten_percent_dimmer_in_the_cube_map(cache, tmp_path, monkeypatch, capsys):
    """The cube map the renderer samples with every texel above 1 (on sun_glossy: the sun; its sky stays
    below 0.6) scaled by 0.9, kept at 1 or more: what a half-float clamp or a lossy bake of the
    brightest texels does. The clipped scores see white either way; the EV error (the light the image
    holds, unclipped) is what must trip."""
    original = render.environment_cubemap

    def dimmed(scene):
        faces = original(scene).faces
        return CubeMap(np.where(faces > 1.0, np.maximum(1.0, 0.9 * faces), faces))

    monkeypatch.setattr(render, "environment_cubemap", dimmed)
    code, out = _check("sun_glossy", cache, tmp_path, capsys)
    assert code == 2, out
    failures = _failures(out)
    assert ("sun_glossy/glossy", "ev_error_masked") in failures, out
    # measured: ev_error_masked 0.373 EV against the fail level 0.292 (glossy and glossy_box); no clipped score
    # trips, and glossy's even read "better" (masked PSNR 13.29 -> 13.56 dB, FLIP 0.454 -> 0.443, HDR-FLIP
    # 0.549 -> 0.538: its sun is spread too wide, and a dimmer one is less wrong around it)
    assert not {(case, metric) for case, metric in failures if metric in ("psnr_masked", "ssim_masked", "flip_masked")}, out
