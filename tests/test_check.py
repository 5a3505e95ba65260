"""The regression check itself: thresholds model, loader, writer, calibration, comparison, exit codes.

Synthetic metric values first (no rendering); then the real check on one shipped scene at a tiny
resolution, degraded on purpose.
"""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, strategies as st

from compare import engine
from compare.baseline import calibration, check
from compare.baseline import thresholds as baseline
from compare.baseline.thresholds import CaseKey, FAIL, Limit, OK, Settings, WARN
from compare.engine import selection
from compare.errors import InputError
from envmap_core import methods as registry

SETTINGS = Settings(width=32, ss=1, integrator="deterministic", groundtruth_ss=3, quick=True,
                    variant="llvm_ad_rgb", versions={"mitsuba": "3.9.1"})
GLASS = CaseKey("glass_sphere", "per_pixel_eye", "exact")
MIRROR = CaseKey("flat_mirror", "constant_eye")


def _samples(rng, mean, sigma, n=4):
    return list(rng.normal(mean, sigma, n))


def _thresholds(rng):
    samples = {GLASS: {"psnr_masked": _samples(rng, 30.0, 0.3), "ssim_masked": _samples(rng, 0.9, 0.001),
                       "flip_masked": _samples(rng, 0.1, 0.001)},
               MIRROR: {"psnr_masked": [20.0] * 3, "ssim_masked": [0.5] * 3, "flip_masked": [0.3] * 3}}
    return calibration.thresholds_from_samples(samples, SETTINGS, shifts_px=((0.0, 0.0), (0.25, 0.0)), method_repeats=2)


def _write(tmp_path, text, name="thresholds.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


# ---------------------------------------------------------------------------- calibration

def test01_levels_are_mean_minus_two_and_three_sigma():
    # sigma 1 dB, well above the floor: warn = mean - 2 sigma, fail = mean - 3 sigma (spread < 2 sigma)
    samples = [29.0, 30.0, 31.0, 30.0, 30.0]
    sigma = float(np.std(samples, ddof=1))
    limit = calibration.limit_from_samples("psnr_masked", samples)
    assert limit.mean == 30.0 and limit.sigma == pytest.approx(sigma, rel=1e-3)
    assert limit.warn == math.floor((30.0 - 2 * sigma) * 100) / 100
    assert limit.fail == math.floor((30.0 - 3 * sigma) * 100) / 100
    # FLIP is a maximum: the levels lie above the mean
    flip = calibration.limit_from_samples("flip_masked", [0.2, 0.3, 0.25, 0.25])
    assert flip.fail > flip.warn > 0.25


def test02_floor_when_the_noise_is_zero():
    # deterministic methods against one reference: sigma 0, the floors set the margins
    for metric, value in (("psnr_masked", 25.0), ("ssim_masked", 0.8), ("flip_masked", 0.1)):
        limit = calibration.limit_from_samples(metric, [value] * 3)
        family = metric.removesuffix("_masked")
        sign = -1 if metric != "flip_masked" else 1
        assert limit.sigma == 0.0
        assert limit.warn == pytest.approx(value + sign * baseline.WARN_FLOOR[family])
        assert limit.fail == pytest.approx(value + sign * baseline.FAIL_FLOOR[family])


@given(st.lists(st.floats(10.0, 60.0), min_size=1, max_size=8))
def test03_levels_are_never_tighter_than_the_samples(samples):
    # every calibration sample passes its own warn level: the margin covers the measured spread
    limit = calibration.limit_from_samples("psnr_masked", samples)
    assert all(limit.status(v) == OK for v in samples)
    assert limit.fail <= limit.warn
    flip = calibration.limit_from_samples("flip_masked", [v / 100 for v in samples])
    assert all(flip.status(v / 100) == OK for v in samples)


def test04_bad_samples_raise():
    with pytest.raises(ValueError, match="no samples"):
        calibration.limit_from_samples("psnr_masked", [])
    with pytest.raises(ValueError, match="NaN"):
        calibration.limit_from_samples("ssim_masked", [0.9, math.nan])
    # identical images (inf dB), and anything above 8-bit quantization error, calibrate at the cap
    assert baseline.PSNR_CAP == pytest.approx(58.92, abs=0.005)
    for samples in ([math.inf], [87.0, 90.0, 95.0]):
        limit = calibration.limit_from_samples("psnr_masked", samples)
        assert limit.mean == pytest.approx(baseline.PSNR_CAP, abs=1e-4) and limit.sigma == 0.0
        assert limit.warn == pytest.approx(baseline.PSNR_CAP - 0.5, abs=0.01)


# ---------------------------------------------------------------------------- writer and loader

def test05_written_file_reads_back_equal(tmp_path, rng):
    thresholds = _thresholds(rng)
    path = tmp_path / "reports" / "thresholds.toml"
    baseline.write_thresholds(thresholds, path)
    loaded = baseline.load_thresholds(path)
    assert loaded.settings == thresholds.settings
    assert loaded.calibration == thresholds.calibration
    assert sorted(loaded.entries, key=lambda e: e.key) == sorted(thresholds.entries, key=lambda e: e.key)
    assert [p.name for p in path.parent.iterdir()] == ["thresholds.toml"]    # no temporary file left


def test06_write_is_atomic(tmp_path, rng, monkeypatch):
    # a write that fails half-way leaves the old file as it was, and no temporary file
    path = _write(tmp_path, "old\n")

    def broken(source, target):
        raise OSError("disk full")           # the temporary file is whole; the rename fails

    from envmap_core import files
    monkeypatch.setattr(files.os, "replace", broken)
    with pytest.raises(OSError, match="disk full"):
        baseline.write_thresholds(_thresholds(rng), path)
    assert path.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["thresholds.toml"]


_MALFORMED = [
    # (edit of a valid file, the key path the one-line message must name)
    (lambda t: t.replace("schema = 1", "schema = 2"), "schema"),
    (lambda t: t.replace("schema = 1\n", ""), "missing key 'schema'"),
    (lambda t: t.replace('integrator = "deterministic"', "integrator = 3"), "settings.integrator"),
    (lambda t: t.replace("width = 32", "width = 32.5"), "settings.width: expected an integer"),
    (lambda t: t.replace("psnr_masked = {warn", "psnr_masked = {wran"), "case[0].psnr_masked.wran"),
    (lambda t: t.replace('method = "constant_eye"', 'method = "constant_eye"\ncolour = 1'), "case[0].colour"),
    (lambda t: t.replace('scene = "flat_mirror"\n', ""), "case[0]: missing key 'scene'"),
    (lambda t: t.replace("psnr_masked = {warn = 19.5", 'psnr_masked = {warn = "x"'),
     "case[0].psnr_masked.warn"),
    (lambda t: t.replace("psnr_masked = {warn = 19.5", "psnr_masked = {warn = 17.0"),
     "case[0].psnr_masked.warn: a minimum's warn level must be >= its fail level"),
    (lambda t: t + '\n[[case]]\nscene = "flat_mirror"\nmethod = "constant_eye"\n'
                   'psnr_masked = {warn = 1.0, fail = 0.0}\n', "case[2]: duplicate case 'flat_mirror/constant_eye'"),
    (lambda t: t.replace("[settings]", "[settings"), "not valid TOML"),
]


@pytest.mark.parametrize("edit, where", _MALFORMED)
def test07_malformed_file_is_one_line_naming_file_and_key(tmp_path, rng, edit, where):
    good = baseline.dump_thresholds(_thresholds(rng))
    assert "psnr_masked = {warn = 19.5" in good        # the edits below find what they replace
    path = _write(tmp_path, edit(good))
    with pytest.raises(InputError) as error:
        baseline.load_thresholds(path)
    message = str(error.value)
    assert "\n" not in message
    assert message.startswith("thresholds.toml: ")
    assert where in message


def test08_missing_file_says_how_to_make_one(tmp_path):
    with pytest.raises(InputError, match="no such thresholds file.*--update"):
        baseline.load_thresholds(tmp_path / "absent.toml")


def test09_malformed_file_exits_2_with_one_line(tmp_path, rng, capsys):
    # through the CLI: nothing is rendered, one line on stderr, exit 2
    from compare.cli import main
    good = baseline.dump_thresholds(_thresholds(rng))
    path = _write(tmp_path, good.replace("ssim_masked = {warn", "ssim_masked = {warm"))
    code = main(["check", "--quick", "--thresholds", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "thresholds.toml: case[0].ssim_masked.warm: unknown key" in err


# ---------------------------------------------------------------------------- comparison

def _measured(psnr=25.0, ssim=0.8, flip=0.1):
    return {"psnr_masked": psnr, "ssim_masked": ssim, "flip_masked": flip}


def test10_limit_status_sides():
    psnr = Limit("psnr_masked", warn=30.0, fail=29.0)
    assert [psnr.status(v) for v in (31.0, 30.0, 29.5, 29.0, 28.9, math.nan, math.inf)] == \
        [OK, OK, WARN, WARN, FAIL, FAIL, OK]
    flip = Limit("flip_masked", warn=0.1, fail=0.2)
    assert [flip.status(v) for v in (0.05, 0.1, 0.15, 0.2, 0.25, math.nan)] == [OK, OK, WARN, WARN, FAIL, FAIL]
    # better than the mean by more than the warn margin (0.5 dB, 0.02)
    psnr = Limit("psnr_masked", warn=30.0, fail=29.0, mean=30.5)
    assert [psnr.better(v) for v in (30.9, 31.0, 31.1, math.nan)] == [False, False, True, False]
    flip = Limit("flip_masked", warn=0.12, fail=0.13, mean=0.1)
    assert [flip.better(v) for v in (0.09, 0.079, 0.2)] == [False, True, False]
    assert not Limit("psnr_masked", warn=30.0, fail=29.0).better(99.0)      # no mean: no note
    at_cap = calibration.limit_from_samples("psnr_masked", [70.0, 80.0])
    assert not at_cap.better(95.0)                                           # capped as calibrated


def test11_exit_codes_follow_idiff():
    entry = baseline.Entry(MIRROR, {"psnr_masked": Limit("psnr_masked", 24.0, 23.0),
                                 "flip_masked": Limit("flip_masked", 0.12, 0.15)})
    thresholds = baseline.Thresholds(SETTINGS, (entry,))
    assert check.compare({MIRROR: _measured()}, thresholds).exit_code == 0
    warned = check.compare({MIRROR: _measured(psnr=23.5)}, thresholds)
    assert warned.exit_code == 1 and warned.status == WARN
    failed = check.compare({MIRROR: _measured(psnr=23.5, flip=0.2)}, thresholds)
    assert failed.exit_code == 2 and failed.failed_cases() == [MIRROR]
    (problem,) = [p for p in failed.problems if p.level == FAIL]
    # scene, method, metric, value and threshold in one line
    assert problem.message == "flat_mirror/constant_eye: flip_masked 0.2000 above the fail level 0.1500 (warn 0.1200)"


def test12_missing_and_stale_entries_are_warnings(rng):
    thresholds = _thresholds(rng)
    result = check.compare({MIRROR: _measured(psnr=20.0, ssim=0.5, flip=0.3),
                            CaseKey("teapot_mirror", "box_projected"): _measured()}, thresholds)
    messages = [p.message for p in result.problems]
    assert result.exit_code == 1
    assert any(m.startswith("no threshold for teapot_mirror/box_projected") for m in messages)
    assert any(m.startswith("glass_sphere/per_pixel_eye/exact no longer exists") for m in messages)
    rows = [r for r in result.rows if r.key.scene == "teapot_mirror"]
    assert len(rows) == 3 and all(r.status == "-" and r.warn is None for r in rows)


def test13_other_versions_are_notes_not_warnings(rng):
    thresholds = _thresholds(rng)
    run = Settings(**{**SETTINGS.__dict__, "versions": {"mitsuba": "3.10.0"}})
    measured = {MIRROR: _measured(psnr=20.0, ssim=0.5, flip=0.3),
                GLASS: _measured(psnr=30.0, ssim=0.9, flip=0.1)}
    result = check.compare(measured, thresholds, settings=run)
    assert result.exit_code == 0
    assert [p.message for p in result.problems] == ["mitsuba 3.10.0, the baseline was measured with 3.9.1"]
    assert SETTINGS.mismatches(Settings(**{**SETTINGS.__dict__, "width": 64})) == ["width 32 vs 64"]


def test14_table_and_json(rng):
    thresholds = _thresholds(rng)
    result = check.compare({MIRROR: _measured(psnr=18.0, ssim=0.5, flip=0.3),
                            GLASS: _measured(psnr=30.0, ssim=0.9, flip=0.1)}, thresholds, settings=SETTINGS)
    table = check.format_table(result)
    lines = table.splitlines()
    assert lines[0].split() == ["scene", "method", "fresnel", "metric", "value", "warn", "fail", "status"]
    mirror_psnr = next(line for line in lines if "flat_mirror" in line and "psnr_masked" in line)
    assert mirror_psnr.split() == ["flat_mirror", "constant_eye", "-", "psnr_masked", "18.00", "19.50", "19.00",
                                   "FAIL"]
    assert "FAIL: flat_mirror/constant_eye: psnr_masked 18.00 dB below the fail level 19.00 dB" in table
    assert lines[-1] == "check FAILED: 6 values, 1 failures, 0 warnings (exit 2)"
    data = json.loads(json.dumps(result_to_json := check.result_to_json(result)))
    assert data["exit_code"] == 2 and len(data["rows"]) == 6
    assert data["problems"][0]["case"] == "flat_mirror/constant_eye"
    assert data["settings"]["width"] == 32 and result_to_json["status"] == FAIL


# ---------------------------------------------------------------------------- the real check, degraded on purpose
# Two shipped scenes at 48 px, one method each, calibrated on two views, in a private cache.

TINY_SCENES = ("flat_mirror", "glass_sphere")


SCENES = Path(__file__).resolve().parent.parent / "scenes"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    cache = tmp_path_factory.mktemp("groundtruth")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("ENVMAP_CACHE", str(cache))
        # one Fresnel mode, as the old backend's fresnel_modes=("exact",): the report's enumeration
        # (selection.method_variants, which the check uses) reads selection.FRESNEL_MODES
        patch.setattr(selection, "FRESNEL_MODES", ("exact",))
        settings = selection.ReportSettings(width=48, ss=1, ladder_spp=(), quick=True)
        methods = (registry.spec("box_projected"),)
        paths = [SCENES / f"{name}.toml" for name in TINY_SCENES]
        baseline = calibration.calibrate(scene_paths=paths, settings=settings, methods=methods,
                                   shifts=((0.0, 0.0), (0.25, 0.25)), progress=False)
        yield {"settings": settings, "methods": methods, "paths": paths, "baseline": baseline}


def _run(tiny, thresholds, tmp_path, *, renderers=None):
    # no methods=: the check measures the methods the baseline names (box_projected)
    return check.run_check(thresholds, scene_paths=tiny["paths"], settings=tiny["settings"],
                           renderers=renderers, out_dir=tmp_path / "check", progress=False)


class _DegradedCubemap:
    """The project's cube-map renderer, set up on the scene with ``overrides`` applied (on ``scene``
    only, when given); picklable, as engine.Renderers asks."""

    def __init__(self, overrides, scene=None):
        self.overrides, self.scene = dict(overrides), scene

    def __call__(self, s):
        from envmap_core.scene import with_overrides
        if self.scene is None or s.name == self.scene:
            s = with_overrides(s, self.overrides)
        return engine.default_renderers().cubemap(s)


def _degraded(overrides, *, scene=None):
    """The default renderers whose cube-map renders (only: the reference stays) see ``overrides`` on ``scene``."""
    return dataclasses.replace(engine.default_renderers(), cubemap=_DegradedCubemap(overrides, scene))


def _independent_scores(name, shift=(0.0, 0.0)):
    """The case's scores measured outside the check: the two renderers called directly on the scene at
    48 px (turned by ``shift``), scored with compare.scoring.metrics inside the cube-map render's mask."""
    from compare.scoring import metrics
    from compare.truth import groundtruth
    from envmap_core.render import render
    from envmap_core.scene import load_scene
    scene = check.turned(selection.resized(load_scene(SCENES / f"{name}.toml"), 48), shift)
    reference = groundtruth.render(scene, ss=1)
    result = render(scene, method="box_projected", ss=1, fresnel="exact")
    return metrics.score(reference, result.image, mask=result.mask)


def test15_the_check_measures_independently_computed_values_against_the_calibrated_levels(tiny, tmp_path):
    measured = tiny["baseline"]
    assert sorted(e.key.id for e in measured.entries) == ["flat_mirror/box_projected",
                                                          "glass_sphere/box_projected/exact"]
    assert measured.calibration.shifts_px == ((0.0, 0.0), (0.25, 0.25))
    assert measured.calibration.method_max_abs_diff == 0.0        # the cube-map renderer is deterministic
    result = _run(tiny, measured, tmp_path)
    assert result.exit_code == 0, check.format_table(result)
    assert len(result.rows) == 6 and not (tmp_path / "check").exists()   # no failure, no diff image
    for entry in measured.entries:
        # the values the check reports are the scores of the unturned view, computed here without the check
        view0 = _independent_scores(entry.key.scene)
        view1 = _independent_scores(entry.key.scene, (0.25, 0.25))
        rows = {row.metric: row for row in result.rows if row.key == entry.key}
        # both references stay below 1: no HDR-FLIP there
        assert set(rows) == set(baseline.METRICS) - set(baseline.HDR_METRICS)
        for metric, row in rows.items():
            assert row.value == pytest.approx(view0[metric], rel=1e-9, abs=1e-12)
            # and the levels come from both views' scores at every thread count (bit-identical across
            # thread counts, so each view's score once per count; test01-04 pin how)
            samples = [view0[metric], view1[metric]] * len(measured.calibration.thread_counts)
            expected = calibration.limit_from_samples(metric, samples)
            limit = entry.limits[metric]
            assert (limit.warn, limit.fail) == pytest.approx((expected.warn, expected.fail), rel=1e-9, abs=1e-12)
            assert limit.status(view0[metric]) == OK and limit.status(view1[metric]) == OK
    # the same renders against a fail level moved just past the measured value: a failure, naming the case
    key = CaseKey("flat_mirror", "box_projected")
    value = next(r.value for r in result.rows if r.key == key and r.metric == "psnr_masked")
    entries = tuple(dataclasses.replace(e, limits={**e.limits, "psnr_masked": dataclasses.replace(
        e.limits["psnr_masked"], warn=value + 0.02, fail=value + 0.01)}) if e.key == key else e
        for e in measured.entries)
    moved = _run(tiny, dataclasses.replace(measured, entries=entries), tmp_path / "moved")
    assert moved.exit_code == 2 and moved.failed_cases() == [key]
    assert [p.metric for p in moved.problems if p.level == FAIL] == ["psnr_masked"]


def test16_a_4_texel_cube_face_fails_naming_the_case(tiny, tmp_path):
    renderers = _degraded({"environment.face_size": 4}, scene="flat_mirror")
    result = _run(tiny, tiny["baseline"], tmp_path, renderers=renderers)
    assert result.exit_code == 2
    assert result.failed_cases() == [CaseKey("flat_mirror", "box_projected")]
    failures = [p for p in result.problems if p.level == FAIL]
    assert {p.metric for p in failures} == {"psnr_masked", "ssim_masked", "flip_masked"}
    for problem in failures:
        assert problem.message.startswith(f"flat_mirror/box_projected: {problem.metric} ")
        assert " the fail level " in problem.message
    diff = tmp_path / "check" / "flat_mirror__box_projected.diff.png"
    assert failures[0].image == str(diff) and diff.is_file()
    assert (tmp_path / "check" / "flat_mirror__box_projected.test.png").is_file()
    import imageio.v3 as iio
    assert iio.imread(diff).shape == (48, 48, 3)
    table = check.format_table(result)
    assert f"; diff: {diff}" in table and table.splitlines()[-1].endswith("(exit 2)")


def test17_a_wrong_ior_fails_naming_the_case(tiny, tmp_path):
    # the classic refraction bug, eta inverted (1 / 1.5), in the cube-map renderer only
    renderers = _degraded({"objects[0].material.ior": 1 / 1.5}, scene="glass_sphere")
    result = _run(tiny, tiny["baseline"], tmp_path, renderers=renderers)
    assert result.exit_code == 2
    assert result.failed_cases() == [CaseKey("glass_sphere", "box_projected", "exact")]
    assert any(p.message.startswith("glass_sphere/box_projected/exact: flip_masked ") for p in result.problems
               if p.level == FAIL)
    assert (tmp_path / "check" / "glass_sphere__box_projected__exact.diff.png").is_file()


def test18_a_wrong_ior_that_scores_better_is_a_note(tiny, tmp_path):
    # single-interface refraction is far from the two-interface truth; a higher ior happens to come
    # closer: the one-sided levels pass it, the note says that the scores moved
    renderers = _degraded({"objects[0].material.ior": 2.4}, scene="glass_sphere")
    result = _run(tiny, tiny["baseline"], tmp_path, renderers=renderers)
    assert result.exit_code == 0
    notes = [p for p in result.problems if p.level == baseline.NOTE and p.key is not None]
    assert notes and all(p.key.scene == "glass_sphere" and "better than the baseline" in p.message for p in notes)
    assert baseline.BETTER in check.format_table(result)


def _edited(tiny, tmp_path, metric, warn, fail):
    """The baseline written to a file, with the flat_mirror case's ``metric`` levels replaced, read back."""
    text = baseline.dump_thresholds(tiny["baseline"])
    limit = tiny["baseline"].entry(CaseKey("flat_mirror", "box_projected")).limits[metric]
    old = f"{metric} = {{warn = {limit.warn!r}, fail = {limit.fail!r}"
    assert text.count(old) == 1
    return baseline.load_thresholds(_write(tmp_path, text.replace(old, f"{metric} = {{warn = {warn!r}, fail = {fail!r}")))


def test19_tightened_threshold_fails_loosened_passes(tiny, tmp_path):
    key = CaseKey("flat_mirror", "box_projected")
    values = {r.metric: r.value for r in _run(tiny, tiny["baseline"], tmp_path).rows if r.key == key}
    psnr = round(values["psnr_masked"], 2)
    # tightened above what the method reaches: fail, naming case, metric, value and level
    result = _run(tiny, _edited(tiny, tmp_path, "psnr_masked", psnr + 2.0, psnr + 1.0), tmp_path)
    assert result.exit_code == 2
    (failure,) = [p for p in result.problems if p.level == FAIL]
    assert failure.message.startswith(f"flat_mirror/box_projected: psnr_masked {values['psnr_masked']:.2f} dB below "
                                      f"the fail level {psnr + 1.0:.2f} dB")
    # only the warn level above it: exit 1
    assert _run(tiny, _edited(tiny, tmp_path, "psnr_masked", psnr + 1.0, psnr - 1.0), tmp_path).exit_code == 1
    # loosened: pass
    assert _run(tiny, _edited(tiny, tmp_path, "psnr_masked", psnr - 10.0, psnr - 20.0), tmp_path).exit_code == 0
    # FLIP, a maximum, tightened below the value: fail
    flip = values["flip_masked"]
    assert _run(tiny, _edited(tiny, tmp_path, "flip_masked", flip / 2, flip / 2), tmp_path).exit_code == 2


def test20_other_settings_are_refused(tiny, tmp_path):
    other = dataclasses.replace(tiny["baseline"], settings=dataclasses.replace(tiny["baseline"].settings, width=64))
    with pytest.raises(InputError, match=r"settings: the baseline was measured at other settings \(width 64 vs 48"):
        _run(tiny, other, tmp_path)


def test21_a_removed_method_and_a_new_one_are_warnings(tiny, tmp_path, monkeypatch):
    # the thresholds know box_projected; the run has per_pixel_eye instead (on flat_mirror only).
    # The check measures the methods the baseline names that are registered, and those given as
    # methods=: box_projected is taken out of the registry for this test (the dict is restored as it was)
    from envmap_core.methods import registry as method_registry
    new = registry.spec("per_pixel_eye")
    monkeypatch.setattr(method_registry, "_REGISTRY",
                        {name: m for name, m in method_registry._REGISTRY.items() if name != "box_projected"})
    result = check.run_check(tiny["baseline"], scene_paths=tiny["paths"][:1], settings=tiny["settings"],
                             methods=(new,), out_dir=tmp_path, progress=False)
    messages = sorted(p.message for p in result.problems if p.level == WARN)
    assert result.exit_code == 1
    # only flat_mirror was chosen: glass_sphere's entries are not run, so they are not stale either
    assert len(messages) == 2
    assert messages[0].startswith("flat_mirror/box_projected no longer exists")
    assert messages[1].startswith("no threshold for flat_mirror/per_pixel_eye")


def test22_update_writes_the_file_and_prints_the_calibration(tmp_path, rng, monkeypatch, capsys):
    # the CLI's --update path, with the measurement replaced by synthetic thresholds
    from compare.cli import main
    monkeypatch.setattr(calibration, "calibrate", lambda **kwargs: _thresholds(rng))
    path = tmp_path / "thresholds.toml"
    path.write_text("the old baseline\n")
    assert main(["check", "--quick", "--update", "--thresholds", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].split() == ["case", "metric", "mean", "sigma", "warn", "fail"]
    assert out.splitlines()[-1] == f"wrote {path}"
    assert baseline.load_thresholds(path).entry(MIRROR).limits["psnr_masked"].warn == 19.5
    assert [p.name for p in tmp_path.iterdir()] == ["thresholds.toml"]


def test23_hdr_flip_levels_and_a_restricted_update(rng):
    """Independent: the levels written by hand. hdr_flip_masked is a maximum like flip_masked and its file
    entry reads back; a restricted update (``check --update SCENE``) replaces that scene's entries and
    keeps every other scene's as they were. Bug caught: an HDR-FLIP level read as a minimum, or a
    restricted update that drops the scenes it did not measure."""
    sun = CaseKey("sun_glossy", "glossy")
    update = calibration.thresholds_from_samples(
        {sun: {"psnr_masked": [13.3], "ssim_masked": [0.79], "flip_masked": [0.45], "hdr_flip_masked": [0.55]},
         MIRROR: {"psnr_masked": [21.0], "ssim_masked": [0.6], "flip_masked": [0.25]}}, SETTINGS)
    hdr = update.entry(sun).limits["hdr_flip_masked"]
    assert (hdr.warn, hdr.fail, hdr.direction) == (0.555, 0.56, "max")
    assert hdr.status(0.5545) == OK and hdr.status(0.556) == WARN and hdr.status(0.561) == FAIL
    assert "hdr_flip_masked" not in update.entry(MIRROR).limits
    text = baseline.dump_thresholds(update)
    assert "hdr_flip_masked = {warn = 0.555, fail = 0.56" in text
    assert baseline.parse_thresholds(__import__("tomllib").loads(text)).entry(sun).limits["hdr_flip_masked"] == hdr
    old = _thresholds(rng)
    merged = calibration.merge_scenes(old, dataclasses.replace(
        update, entries=tuple(e for e in update.entries if e.key == sun)))
    assert [e.key for e in merged.entries] == sorted([*(e.key for e in old.entries), sun])
    assert merged.entry(GLASS) == old.entry(GLASS) and merged.entry(MIRROR) == old.entry(MIRROR)
    with pytest.raises(InputError, match="other settings"):
        calibration.merge_scenes(old, dataclasses.replace(update, settings=dataclasses.replace(SETTINGS, width=64)))


def test24_an_update_of_some_methods_keeps_the_other_methods_entries(rng):
    """Independent: the entries written by hand. ``check --update --method M`` (merge with ``methods``)
    replaces M's entries on the scenes it measured and keeps every other method's there and every
    entry elsewhere. Bug caught: a restricted update by method that rewrites the whole file with M's
    entries alone (what the command did before), or drops the other methods of M's scenes."""
    old = _thresholds(rng)
    engine = CaseKey("flat_mirror", "three_standard")
    update = calibration.thresholds_from_samples(
        {engine: {"psnr_masked": [15.4], "ssim_masked": [0.5], "flip_masked": [0.32]},
         CaseKey("flat_mirror", "constant_eye"): {"psnr_masked": [1.0], "ssim_masked": [0.1], "flip_masked": [0.9]}},
        SETTINGS)
    only_engine = dataclasses.replace(update, entries=tuple(e for e in update.entries if e.key == engine))
    merged = calibration.merge_scenes(old, only_engine, methods=["three_standard"])
    assert [e.key for e in merged.entries] == sorted([*(e.key for e in old.entries), engine])
    assert merged.entry(MIRROR) == old.entry(MIRROR) and merged.entry(GLASS) == old.entry(GLASS)
    assert merged.entry(engine) == update.entry(engine)
    # without methods, the scene's entries are all replaced (the scene was measured whole)
    whole = calibration.merge_scenes(old, update)
    assert whole.entry(MIRROR) == update.entry(MIRROR) and whole.entry(GLASS) == old.entry(GLASS)
