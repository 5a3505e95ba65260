"""Sweeps: the sweep file model and its loader, the runner, the failure-curve report and the command."""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass

import numpy as np
import pytest

from compare import engine, study
from compare.errors import InputError
from compare.sweeps.sweep import Failure, breaking_point, load_sweep, parse_sweep
from envmap_core import methods as registry
from compare.sweeps.page import breaking_point_rows, write_sweep_report
from small_scenes import SWEEP_BASE, sweep_toml

BASE = SWEEP_BASE
SWEEP = sweep_toml(description="test sweep", quick=None)


def write_sweep(tmp_path, text=SWEEP, base=BASE, name="s.toml"):
    (tmp_path / "base.toml").write_text(base)
    path = tmp_path / name
    path.write_text(text)
    return path


def error_of(tmp_path, text, base=BASE) -> str:
    with pytest.raises(InputError) as info:
        load_sweep(write_sweep(tmp_path, text, base))
    message = str(info.value)
    assert "\n" not in message
    return message


# --------------------------------------------------------------------------- the loader

def test01_shipped_sweeps_load_with_their_points(scenes_dir):
    sweeps = {p.stem: load_sweep(p) for p in sorted((scenes_dir / "sweeps").glob("*.toml"))}
    assert set(sweeps) == {"offset", "box_size", "tilt", "ior", "face_size", "tessellation",
                           # the refraction methods' (issue 12) and the distance map's (issue 11)
                           "refraction_ior", "slab_thickness", "slab_tilt", "model_thickness",
                           "linear_steps", "secant_steps", "reference_offset", "bounces", "layers",
                           # the glossy methods' (issue 13)
                           "roughness", "prefilter_levels", "prefilter_samples"}
    # a method-parameter sweep: the scene stays, the method's parameter takes each value
    steps = sweeps["linear_steps"]
    assert steps.method_parameter == "linear_steps"
    point = steps.points()[0]
    assert point.scene.objects == steps.scene.objects
    assert steps.line_at(steps.methods[0], point).param_dict()["linear_steps"] == steps.values[0]
    offset = sweeps["offset"]
    assert offset.values[0] == 0.0 and offset.values[-1] == 0.9
    points = offset.points()
    assert points[-1].scene.objects[0].position[0] == pytest.approx(0.9 * offset.scene.environment.half_size)
    assert [p.value for p in offset.points(quick=True)] == [0.0, 0.1, 0.9]   # first, middle, last
    assert all(p.scene.camera.resolution == offset.quick.resolution for p in offset.points(quick=True))
    box = sweeps["box_size"]
    assert box.values[0] > box.values[-1] and box.scale == "log"          # shrinking: easy to hard
    # a line is (MethodSpec, fresnel) now: the method at its declared defaults
    assert sweeps["ior"].lines == tuple((registry.spec("per_pixel_eye"), mode) for mode in ("exact", "schlick", "none"))
    assert sweeps["face_size"].groundtruth.scene == "base"
    assert sweeps["tessellation"].groundtruth.geometry == "analytic"
    assert all(isinstance(v, int) for v in sweeps["face_size"].values + sweeps["tessellation"].values)
    for sweep in sweeps.values():                                          # swept to the ends
        assert sweep.description and sweep.failure.metric == "psnr" and sweep.failure.masked
        # 30 dB for the seed's sweeps; the others set their threshold where their method's curve breaks
        assert sweep.failure.threshold == 30.0 or sweep.name in ("bounces", "refraction_ior", "slab_thickness",
                                                                 "slab_tilt", "model_thickness", "linear_steps",
                                                                 "secant_steps", "reference_offset", "layers",
                                                                 "roughness", "prefilter_levels", "prefilter_samples")


def test02_ranges_linear_log_integer_and_relative(tmp_path):
    text = SWEEP.replace("values = [0.0, 1.0, 2.0]", "values = { start = 0, stop = 0.5, num = 6 }")
    text = text.replace('parameter = "objects[0].position[0]"',
                        'parameter = "objects[0].position[0]"\nrelative_to = "environment.half_size"')
    sweep = load_sweep(write_sweep(tmp_path, text))
    assert sweep.values == (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)                  # rounded, not 0.30000000000000004
    assert [p.scene_value for p in sweep.points()] == pytest.approx([0.0, 0.4, 0.8, 1.2, 1.6, 2.0])
    text = SWEEP.replace('"objects[0].position[0]"', '"environment.face_size"')
    text = text.replace("values = [0.0, 1.0, 2.0]", 'values = { start = 512, stop = 8, num = 13, scale = "log" }')
    sweep = load_sweep(write_sweep(tmp_path, text))
    assert sweep.values[0] == 512 and sweep.values[-1] == 8 and sweep.scale == "log"
    assert all(isinstance(v, int) for v in sweep.values) and len(set(sweep.values)) == len(sweep.values)


@pytest.mark.parametrize("edit, expected", [
    (("schema = 1", "schema = 2"), "s.toml: schema: unsupported schema 2 (this version reads 1)"),
    (("methods =", "method ="), "s.toml: method: unknown key (did you mean 'methods'?)"),
    (('"per_pixel_eye", ', '"per_pixel_ey", '),
     "s.toml: methods[0]: unknown method 'per_pixel_ey' (did you mean 'per_pixel_eye'?)"),
    (('scene = "base.toml"', 'scene = "nowhere.toml"'), "s.toml: scene: nowhere.toml: no such file"),
    (('scene = "base.toml"', 'scene = "."'), "s.toml: scene: '.' is a directory, not a scene file"),
    (('"objects[0].position[0]"', '"objects[2].position[0]"'),
     "s.toml: parameter: no such key 'objects[2].position[0]' in the base scene"),
    (('"objects[0].position[0]"', '"objects[0].name"'), "s.toml: parameter: objects[0].name is not a number"),
    (('"objects[0].position[0]"', '"camera.fov"'),
     "s.toml: values[0]: 0.0 gives an invalid scene: base.toml: camera.fov: must be in [0.001, 179.999], got 0"),
    (("[0.0, 1.0, 2.0]", "[0.0, 2.0, 1.0]"), "s.toml: values: must be strictly increasing or strictly decreasing"),
    (("[0.0, 1.0, 2.0]", "[]"), "s.toml: values: expected at least one value"),
    (("[0.0, 1.0, 2.0]", "[0.0, nan]"), "s.toml: values[1]: must be finite, got nan"),
    (("[0.0, 1.0, 2.0]", '{ start = 0, stop = 1, num = 4, scale = "log" }'),
     "s.toml: values: a log range needs start and stop > 0, got 0 and 1"),
    (("[0.0, 1.0, 2.0]", "{ start = 0, stop = 1 }"), "s.toml: values: a range needs start, stop and num (missing 'num')"),
    (('metric = "psnr"', 'metric = "mse"'), "s.toml: failure.metric: expected one of 'psnr', 'ssim', 'flip', 'hdr_flip', 'relmse', 'ev_error'"),
    (('metric = "psnr"', 'metric = "ssim"'), "s.toml: failure.threshold: a ssim threshold must be in [0, 1], got 30"),
    (('metric = "psnr"', 'metric = "hdr_flip"'), "s.toml: failure.threshold: a hdr_flip threshold must be in [0, 1], got 30"),
    (('metric = "psnr"\nthreshold = 30.0', 'metric = "ev_error"\nthreshold = -0.5'),
     "s.toml: failure.threshold: a ev_error threshold must be >= 0, got -0.5"),
    (("threshold = 30.0", ""), "s.toml: failure: missing key 'threshold'"),
    (("[failure]", "[failur]"), "s.toml: failur: unknown key (did you mean 'failure'?)"),
    (('description = "test sweep"', 'description = "test sweep"\nfresnel = ["exact"]'),
     "s.toml: fresnel: only used with a glass or refracting mix material; base.toml has none"),
    (("threshold = 30.0", "threshold = 30.0\n[render]\nss = 0"),
     "s.toml: render.ss: must be in [1, 16], got 0"),
    (("threshold = 30.0", 'threshold = 30.0\n[groundtruth]\ngeometry = "nurbs"'),
     "s.toml: groundtruth.geometry: expected one of 'mesh', 'analytic', got 'nurbs'"),
])
def test03_invalid_sweeps_are_one_line_errors_naming_file_and_key(tmp_path, edit, expected):
    assert error_of(tmp_path, SWEEP.replace(*edit)).startswith(expected)


def test04_a_broken_base_scene_names_the_sweep_and_the_scene(tmp_path):
    message = error_of(tmp_path, SWEEP, base=BASE.replace("[camera]", "[camera]\nfvo = 3"))
    assert message == "s.toml: scene: base.toml: camera.fvo: unknown key (did you mean 'fov'?)"


def test05_file_level_errors(tmp_path):
    with pytest.raises(InputError, match=r"^gone.toml: no such sweep file$"):
        load_sweep(tmp_path / "gone.toml")
    (tmp_path / "utf16.toml").write_bytes(SWEEP.encode("utf-16"))
    with pytest.raises(InputError, match=r"^utf16.toml: cannot read: "):
        load_sweep(tmp_path / "utf16.toml")
    with pytest.raises(InputError, match=r"^s.toml: missing key 'schema'"):
        parse_sweep({}, tmp_path / "s.toml")


# --------------------------------------------------------------------------- failure and breaking points

def test06_failure_direction_and_breaking_points():
    psnr, flip = Failure("psnr", 30.0), Failure("flip", 0.1, masked=False)
    assert psnr.key == "psnr_masked" and flip.key == "flip"
    assert psnr.fails(29.9) and not psnr.fails(30.0) and not psnr.fails(math.inf) and psnr.fails(math.nan)
    assert flip.fails(0.2) and not flip.fails(0.05)
    assert breaking_point([1, 2, 3, 4], [40, 31, 29, 35], psnr) == 3          # the first, even if it recovers
    assert breaking_point([9, 8], [40, 31], psnr) is None
    assert breaking_point([0.0, 0.5], [0.01, 0.3], flip) == 0.5


# --------------------------------------------------------------------------- the runner, with stand-in renderers

@dataclass
class _Frame:
    """What a cube-map renderer's ``render`` returns: image float32 [H, W, 3], mask bool [H, W]."""
    image: np.ndarray
    mask: np.ndarray


class _SyntheticCubemap:
    """A prepared synthetic renderer of one scene (see :class:`_Synthetic`)."""

    def __init__(self, fake, scene):
        self.fake, self.scene = fake, scene

    def render(self, method, *, ss, fresnel):
        return self.fake.render(self.scene, method.name)


class _Synthetic:
    """Renderers whose error grows with the swept offset; one chosen point gets a NaN pixel.

    Picklable (plain attributes, bound methods), as engine.Renderers asks.
    """

    def __init__(self, nan_at=None, floor=None):
        self.references = 0
        self.nan_at = nan_at
        self.floor = floor          # the floor its references state (dB), when the case asks for one

    def renderers(self) -> engine.Renderers:
        return engine.Renderers(cubemap=self.cubemap, reference=self.reference, path=self.path)

    def reference(self, reference, use_cache, cache_dir):
        self.references += 1
        w, h = reference.scene.camera.resolution
        info = {"integrator": "synthetic", "ss": reference.ss, "geometry": reference.geometry, "cached": False,
                "seconds": 0.0, "key": f"synthetic-{reference.key[0]}", "variant": "synthetic"}
        if reference.floor and self.floor is not None:
            info.update(noise_floor_psnr=self.floor, floor="a synthetic floor")
        return np.full((h, w, 3), 0.5, np.float32), self._mask(reference.scene), info

    @staticmethod
    def _mask(scene):
        w, h = scene.camera.resolution
        mask = np.zeros((h, w), bool)
        mask[8:24, 8:24] = True
        return mask

    def cubemap(self, scene):
        return _SyntheticCubemap(self, scene)

    def render(self, scene, method):
        w, h = scene.camera.resolution
        x = scene.objects[0].position[0]
        error = 0.0 if method == "box_projected" else 0.03 * x   # PSNR 34.2, 28.4, 25.0 dB at x = 1, 2, 3
        image = np.full((h, w, 3), 0.5 + error, np.float32)
        if self.nan_at == x and method == "box_projected":
            image[0, 0, 1] = np.nan
        return _Frame(image, self._mask(scene))

    def path(self, scene, spp, seed):
        raise AssertionError("a sweep does not path trace")


def _run_one(sweep, **options):
    """One sweep through the real entry point (:func:`compare.study.run_sweeps`)."""
    outcome = study.run_sweeps([sweep], progress=False, **options)
    return outcome.results[0]


def test07_runner_scores_every_line_and_finds_breaking_points(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path, SWEEP.replace("[0.0, 1.0, 2.0]", "[0.0, 1.0, 2.0, 3.0]")))
    fake = _Synthetic()
    result = _run_one(sweep, renderers=fake.renderers())
    assert len(result.rows) == 8 and fake.references == 4
    assert all(r["error"] is None for r in result.rows)          # the engine keeps going past a failed case
    psnr = dict(zip(*result.curve("per_pixel_eye")))
    # error 0.03 x in linear 0.5: PSNR falls with x; x = 0 is exact (inf)
    assert psnr[0.0] == math.inf and psnr[1.0] > 30 > psnr[2.0] > psnr[3.0]
    assert result.breaking == {"per_pixel_eye": 2.0, "box_projected": None}
    assert all(r["nonfinite"] == 0 and r["nonfinite_reference"] == 0 for r in result.rows)


def test08_a_non_finite_image_is_not_scored_and_counts_as_a_failure(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path))
    result = _run_one(sweep, renderers=_Synthetic(nan_at=1.0).renderers())
    row = next(r for r in result.rows if r["value"] == 1.0 and r["method"] == "box_projected")
    assert row["nonfinite"] == 1 and row["failed"] and math.isnan(row["psnr_masked"])
    assert row["error"] is None                                     # not scored, but it did not fail to render
    assert result.breaking["box_projected"] == 1.0


def test09_base_reference_is_rendered_once(tmp_path):
    text = SWEEP + '[groundtruth]\nscene = "base"\n'
    fake = _Synthetic()
    result = _run_one(load_sweep(write_sweep(tmp_path, text)), renderers=fake.renderers())
    assert fake.references == 1 and len(result.rows) == 6


def test10_report_writes_curves_tables_json_and_page(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path))
    result = _run_one(sweep, renderers=_Synthetic(nan_at=2.0).renderers())
    index = write_sweep_report([result], tmp_path / "out")
    out = tmp_path / "out"
    assert index == out / "index.html"
    for name in ("s.png", "s.svg", "s.csv", "breaking_points.csv", "sweeps.json"):
        assert (out / name).stat().st_size > 0
    document = json.loads((out / "sweeps.json").read_text())       # strict JSON: inf and nan are null
    assert document["sweeps"][0]["breaking_points"] == {"per_pixel_eye": 2.0, "box_projected": 2.0}
    assert document["sweeps"][0]["rows"][0]["psnr_masked"] is None          # identical: inf -> null
    rows = list(csv.DictReader(io.StringIO((out / "s.csv").read_text())))
    assert len(rows) == 6 and rows[0]["psnr_masked"] == "inf"
    table = list(csv.DictReader(io.StringIO((out / "breaking_points.csv").read_text())))
    assert [(r["line"], r["breaking_point"]) for r in table] == [("per_pixel_eye", "2"), ("box_projected", "2")]
    page = index.read_text()
    assert "Breaking points" in page and 's.png' in page and "NaN/Inf values in the rendered images: 1" in page
    assert breaking_point_rows([result])[1]["worst"] == pytest.approx(min(
        r["psnr_masked"] for r in result.rows if r["method"] == "box_projected" and not math.isnan(r["psnr_masked"])))


@pytest.mark.parametrize("floor, unresolved", [(40.0, False), (32.5, True)])
def test13_each_reference_states_its_floor_and_scores_at_it_read_at_floor(tmp_path, floor, unresolved):
    """The references are asked for their floor; a masked PSNR within 3 dB of it (or above) is flagged and
    printed "≥ floor", and a PSNR threshold within 3 dB of the lowest floor leaves the breaking point
    unresolved. Expected values by hand: per_pixel_eye scores 34.2 / 28.4 dB at x = 1 / 2, inf at 0."""
    from compare.scoring.metrics import FLOOR_MARGIN_DB
    from compare.sweeps.sweep import sweep_cases
    sweep = load_sweep(write_sweep(tmp_path))
    assert all(case.reference.floor for case in sweep_cases(sweep))
    result = _run_one(sweep, renderers=_Synthetic(floor=floor).renderers())
    assert all(r["reference_floor_psnr_masked"] == floor and r["reference_floor"] == "a synthetic floor"
               for r in result.rows)
    for r in result.rows:
        assert r["at_floor"] == (r["psnr_masked"] >= floor - FLOOR_MARGIN_DB), (r["label"], r["value"])
    ppe = {r["value"]: r["at_floor"] for r in result.rows if r["method"] == "per_pixel_eye"}
    assert ppe == {0.0: True, 1.0: floor == 32.5, 2.0: False}
    assert all(r["at_floor"] for r in result.rows if r["method"] == "box_projected")      # exact: inf
    rows = breaking_point_rows([result])
    assert all(r["reference_floor_min"] == floor and r["unresolved"] is unresolved for r in rows)
    index = write_sweep_report([result], tmp_path / "out")
    page = index.read_text()
    assert page.count("≥ floor") == 1 + sum(r["at_floor"] for r in result.rows)     # the legend, then the cells
    assert ("not resolved: threshold at the floor" in page) is unresolved
    from compare.sweeps.page import summaries
    readings = [line["reading"] for line in summaries([result])[0]["lines"]]
    assert all(("not resolved: the threshold is within 3 dB of the reference's floor, 32.5 dB" in r) is unresolved
               for r in readings)
    assert "a synthetic floor" in page and "synthetic integrator" in page
    document = json.loads((tmp_path / "out" / "sweeps.json").read_text())["sweeps"][0]
    assert document["groundtruth"]["floor_min_psnr_masked"] == floor
    assert document["groundtruth"]["integrator"] == "synthetic"
    table = list(csv.DictReader(io.StringIO((tmp_path / "out" / "s.csv").read_text())))
    assert [r["at_floor"] == "True" for r in table] == [r["at_floor"] for r in result.rows]
    assert {r["reference_floor_psnr_masked"] for r in table} == {f"{floor:.6g}"}


# --------------------------------------------------------------------------- the command, for real

@pytest.mark.slow
def test11_every_shipped_sweep_runs_quick_from_the_cli_without_nan_or_inf(scenes_dir, tmp_path, monkeypatch, capsys,
                                                                         groundtruth_cache):
    from compare import cli
    from compare.sweeps import sweep as sweep_module
    monkeypatch.setenv("ENVMAP_CACHE", str(groundtruth_cache))
    results = []
    real = sweep_module.sweep_result            # the command runs every sweep's cases at once, then one result each

    def keep(*args, **kwargs):
        results.append(real(*args, **kwargs))
        return results[-1]
    monkeypatch.setattr(sweep_module, "sweep_result", keep)
    files = sorted(str(p) for p in (scenes_dir / "sweeps").glob("*.toml"))
    assert cli.main(["sweep", *files, "--quick", "--out", str(tmp_path / "out")]) == 0
    assert capsys.readouterr().out.strip() == f"sweep: {tmp_path / 'out' / 'index.html'}"
    assert len(results) == len(files) == 18
    for result in results:                                  # every sweep image checked for NaN and Inf
        assert all(r["nonfinite"] == 0 and r["nonfinite_reference"] == 0 for r in result.rows), result.sweep.name
        assert all(r["error"] is None for r in result.rows), result.sweep.name
        assert (tmp_path / "out" / f"{result.sweep.name}.png").is_file()
        floors = [r["reference_floor_psnr_masked"] for r in result.rows]        # every reference states one
        assert all(f is not None and not math.isnan(f) for f in floors), (result.sweep.name, floors)
    by_name = {r.sweep.name: r for r in results}
    # box_projected is exact for a box room: it never breaks in the parallax sweeps
    for name in ("offset", "box_size", "tilt"):
        assert by_name[name].breaking["box_projected"] is None, name
    assert by_name["box_size"].breaking["constant_eye"] == by_name["box_size"].sweep.values[0]


def test12_sweep_command_rejects_bad_input_before_writing(tmp_path, capsys):
    from compare import cli
    path = write_sweep(tmp_path, SWEEP.replace('"box_projected"', '"box_projected", "box_projected"'))
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    captured = capsys.readouterr()
    # methods are names or tables with parameters now (MethodSpecs): the message says "methods", not "names"
    assert captured.err == "envmap-compare: s.toml: methods: methods must not repeat\n" and captured.out == ""
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- two kinds of reference in one sweep

class _TwoKinds(_Synthetic):
    """References of two kinds, as the roughness sweep's: x = 0 on a deterministic grid reference
    (floor 50 dB), the other points path-traced (floors 33 and 32.5 dB), each saying how."""

    def reference(self, reference, use_cache, cache_dir):
        image, mask, info = super().reference(reference, use_cache, cache_dir)
        x = reference.scene.objects[0].position[0]
        if x == 0.0:
            info.update(integrator="deterministic", noise_floor_psnr=50.0, floor="grid distance at twice the grid")
        else:
            info.update(integrator="path", noise_floor_psnr=33.0 if x == 1.0 else 32.5, floor="spread of 2 seeds")
        return image, mask, info


def test14_each_point_states_its_own_reference_kind_and_floor(tmp_path):
    """Compared with the stand-in references' own statements (by hand: one deterministic point at
    50 dB, two path-traced at 33 and 32.5 dB): the page says the sweep uses 2 kinds of reference,
    each with its own floor description and lowest floor; every value's row names its integrator
    and floor; the breaking-point table and sweeps.json give the lowest floor of each kind. Fails on
    a page that describes every point by the first row's floor, or a per-kind minimum that mixes kinds."""
    from compare.sweeps.page import reference_floor_min, reference_kinds
    sweep = load_sweep(write_sweep(tmp_path))
    result = _run_one(sweep, renderers=_TwoKinds(floor=0.0).renderers())
    kinds = reference_kinds(result)
    assert [(k["integrator"], k["floor"], k["points"], k["floor_min"]) for k in kinds] == [
        ("deterministic", "grid distance at twice the grid", [0.0], 50.0),
        ("path", "spread of 2 seeds", [1.0, 2.0], 32.5)]
    assert reference_floor_min(result) == 32.5
    rows = breaking_point_rows([result])
    assert all(r["reference_floors"] == {"deterministic": 50.0, "path": 32.5} for r in rows)
    page = write_sweep_report([result], tmp_path / "out").read_text()
    assert "of 2 kinds:" in page
    assert "deterministic integrator at 1 point, its own error (<b>floor</b>): grid distance at twice the grid" in page
    assert "path integrator at 2 points, its own error (<b>floor</b>): spread of 2 seeds" in page
    section = page[page.index('id="sweep-s"'):]
    body = section[section.index("<tbody>"):section.index("</tbody>")]
    cells = [row.split("</td><td>")[-2:] for row in body.split("</tr>")[:-1]]
    assert [c[0].split(" ")[0].split(">")[-1] for c in cells] == ["deterministic", "path", "path"]
    assert all(how in c[0] for c, how in zip(cells, ("grid distance", "spread of 2 seeds", "spread of 2 seeds")))
    assert "deterministic: 50" in page and "path: 32.5" in page
    document = json.loads((tmp_path / "out" / "sweeps.json").read_text())["sweeps"][0]
    assert [k["floor_min"] for k in document["groundtruth"]["kinds"]] == [50.0, 32.5]
