"""Claims as data: ``[[expect]]`` in scene files, parsed strictly, checked by the report, ``report --strict``."""

import json
from pathlib import Path

import pytest

from compare import cli, engine
from compare.report import claims
from envmap_core import methods as registry
from envmap_core.scene import SceneError, dump_scene, load_scene, parse_scene, scene_digest
from envmap_core.shading import FRESNEL_MODES

from small_scenes import scene_toml
from tests.test_report import FakeRenderers

SCENES = Path(__file__).resolve().parent.parent / "scenes"

TINY = scene_toml("%s", tessellation=16)

TRUE_CLAIM = """
[[expect]]
better = "per_pixel_eye"
than = "constant_eye"
metric = "psnr_masked"
by = 1.0
"""

FALSE_CLAIM = """
[[expect]]
method = "constant_eye"
metric = "psnr_masked"
at_least = 99.0
"""


def _scene(text: str, path="tiny.toml"):
    import tomllib
    return parse_scene(tomllib.loads(text), path)


# ---------------------------------------------------------------------------- parsing

def test01_claims_parse_and_round_trip():
    scene = _scene(TINY % "mirror" + TRUE_CLAIM + FALSE_CLAIM)
    assert [c.methods for c in scene.expect] == [("per_pixel_eye", "constant_eye"), ("constant_eye",)]
    assert scene.expect[0].by == 1.0 and scene.expect[1].at_least == 99.0 and scene.expect[1].truth == "all"
    assert _scene(dump_scene(scene)) == scene                       # dump keeps the claims
    # claims change no render: the cache key ignores them
    assert scene_digest(scene) == scene_digest(_scene(TINY % "mirror"))


@pytest.mark.parametrize("claim, message", [
    ('better = "a"\nthan = "b"\nmetric = "psnrr"', "tiny.toml: expect[0].metric: expected one of"),
    ('better = "a"\nthan = "b"\nmetric = "psnr"\nby = "x"', "tiny.toml: expect[0].by: expected a number"),
    ('better = "a"\nthan = "b"\nmetric = "psnr"\nby = -1.0', "tiny.toml: expect[0].by:"),
    ('better = "a"\nthan = "b"\nmetric = "psnr"\nmargin = 1', "tiny.toml: expect[0].margin: unknown key"),
    ('better = "a"\nmetric = "psnr"', "tiny.toml: expect[0]: missing key 'than'"),
    ('metric = "psnr"', "tiny.toml: expect[0]: missing keys"),
    ('method = "a"\nmetric = "psnr"', "tiny.toml: expect[0]: missing key 'at_least' or 'at_most'"),
    ('method = "a"\nbetter = "b"\nmetric = "psnr"\nat_least = 1', "tiny.toml: expect[0].method: not with 'better'"),
    ('method = "a"\nmetric = "psnr"\nat_least = 2\nat_most = 1', "tiny.toml: expect[0].at_most: below at_least"),
    ('method = "a"\nmetric = "psnr"\nat_least = 2\nfresnel = "exact"', "tiny.toml: expect[0].fresnel: only on a scene"),
    ('method = "a"\nmetric = "psnr"\nat_least = 2\ntruth = "two_transmissions"', "tiny.toml: expect[0].truth:"),
    ('method = ""\nmetric = "psnr"\nat_least = 2', "tiny.toml: expect[0].method:"),
])
def test02_bad_claims_name_file_and_key(claim, message):
    with pytest.raises(SceneError) as error:
        _scene(TINY % "mirror" + "\n[[expect]]\n" + claim + "\n")
    assert str(error.value).startswith(message) and "\n" not in str(error.value)


def test03_second_claim_and_glass_only_keys():
    with pytest.raises(SceneError, match=r"^tiny.toml: expect\[1\].metric: "):
        _scene(TINY % "mirror" + TRUE_CLAIM + TRUE_CLAIM.replace("psnr_masked", "PSNR"))
    glass = _scene(TINY % "glass" + '\n[[expect]]\nmethod = "per_pixel_eye"\nmetric = "psnr"\nat_most = 30\n'
                   'fresnel = "exact"\n')
    assert glass.expect[0].fresnel == "exact"
    with pytest.raises(SceneError, match=r"expect\[0\].metric: the two-transmission truth is scored inside"):
        _scene(TINY % "glass" + '\n[[expect]]\nmethod = "a"\nmetric = "psnr"\nat_most = 30\n'
               'truth = "two_transmissions"\n')
    with pytest.raises(SceneError, match=r"^tiny.toml: expect: expected an array of tables"):
        _scene((TINY % "mirror").replace("schema = 1", "schema = 1\nexpect = 3"))


def test04_a_claim_names_the_renderers_fresnel_modes():
    """Independent: the renderer's own list of Fresnel modes. Bug caught: the scene loader keeping a
    list of its own that misses a mode the renderer has (or accepts one it lacks)."""
    claim = '\n[[expect]]\nmethod = "a"\nmetric = "psnr"\nat_least = 1\nfresnel = "%s"\n'
    for mode in FRESNEL_MODES:
        assert _scene(TINY % "glass" + claim % mode).expect[0].fresnel == mode
    with pytest.raises(SceneError, match=r"expect\[0\].fresnel: expected one of 'none', 'schlick', 'exact'"):
        _scene(TINY % "glass" + claim % "fresnl")


def test04b_a_claim_may_name_every_score_the_metrics_compute():
    """Independent: the scores' own dict (compare.scoring.metrics.score on two small images). Bug caught:
    the scene loader's list missing a score the metrics module added (a claim on it refused), or
    naming one it no longer computes (a claim that can never be measured)."""
    import numpy as np
    from compare.scoring import metrics
    from envmap_core.scene import EXPECT_METRICS
    image = np.full((16, 16, 3), 0.5, np.float32)
    computed = metrics.score(image, image * 0.9, mask=np.ones((16, 16), bool))
    assert set(EXPECT_METRICS) == set(computed)
    claim = '\n[[expect]]\nmethod = "a"\nmetric = "%s"\nat_most = 1\n'
    for name in EXPECT_METRICS:
        assert _scene(TINY % "mirror" + claim % name).expect[0].metric == name


def test05_every_shipped_claim_is_measured_by_the_report(tmp_path):
    """Every ``[[expect]]`` of the shipped scenes names registered methods that the report measures
    on that scene, in the Fresnel modes it names (compared with: the report's own case enumeration,
    ``compare.engine.selection.method_variants``, and the evaluation of a metrics entry holding
    exactly those variants): no shipped claim is silently "not measured". Fails on a claim naming a
    glass-only method on a mirror scene, a Fresnel mode on a scene without glass, or a renamed method."""
    from compare.engine.selection import method_variants
    shipped = [load_scene(p) for p in sorted(SCENES.glob("*.toml"))]
    claims.check_method_names(shipped)
    with_claims = [scene for scene in shipped if scene.expect]
    assert with_claims
    for scene in with_claims:
        measured = method_variants(scene, [registry.spec(name) for name in
                                          sorted({n for c in scene.expect for n in c.methods})])
        entries = [{"method": spec.name, "fresnel": mode, **{metric: 1.0 for metric in claims_metrics(scene)},
                    "two_transmissions": {metric: 1.0 for metric in claims_metrics(scene)}}
                   for spec, mode in measured]
        for check in claims.evaluate(scene, {"methods": entries}):
            assert check["holds"] is not None, (scene.name, check["claim"], check["measured"])


def claims_metrics(scene) -> set[str]:
    return {claim.metric for claim in scene.expect}


# ---------------------------------------------------------------------------- evaluation

def _entry(method, fresnel, **scores):
    return {"method": method, "fresnel": fresnel, **scores}


def test06_evaluate_comparisons_bounds_and_modes():
    glass = _scene(TINY % "glass" + """
[[expect]]
better = "per_pixel_eye"
fresnel = "exact"
than = "per_pixel_eye"
than_fresnel = "none"
metric = "psnr_masked"
by = 1.0
[[expect]]
method = "constant_eye"
metric = "psnr_masked"
at_most = 30.0
[[expect]]
better = "box_projected"
than = "constant_eye"
metric = "flip_masked"
by = 0.15
[[expect]]
method = "box_projected"
metric = "psnr_masked"
at_least = 20.0
truth = "two_transmissions"
[[expect]]
method = "wyman2005"
metric = "psnr"
at_least = 20.0
""")
    entries = [_entry("per_pixel_eye", "none", psnr_masked=10.0, flip_masked=0.5),
               _entry("per_pixel_eye", "exact", psnr_masked=11.5, flip_masked=0.4),
               _entry("constant_eye", "none", psnr_masked=9.0, flip_masked=0.6),
               _entry("constant_eye", "exact", psnr_masked=31.0, flip_masked=0.5),
               _entry("box_projected", "none", psnr_masked=12.0, flip_masked=0.5,
                      two_transmissions={"psnr_masked": 25.0}),
               _entry("box_projected", "exact", psnr_masked=12.0, flip_masked=0.3,
                      two_transmissions={"psnr_masked": 19.0})]
    checks = claims.evaluate(glass, {"methods": entries})
    assert [c["holds"] for c in checks] == [True, False, False, False, None]
    assert checks[0]["values"][0]["margin"] == pytest.approx(1.5)
    # without fresnel: every mode must hold (constant_eye exact is 31 dB)
    assert [v["holds"] for v in checks[1]["values"]] == [True, False]
    # FLIP: lower is better; per mode against the same mode (none: 0.1 < 0.15, exact: 0.2)
    assert [v["margin"] for v in checks[2]["values"]] == pytest.approx([0.1, 0.2], abs=1e-12)
    checks_b = claims.evaluate(glass, {"methods": [dict(e, flip_masked=0.0) if e["method"] == "box_projected"
                                                   else e for e in entries]})
    assert checks_b[2]["holds"] is True
    assert "25.00" in checks[3]["measured"] and "19.00" in checks[3]["measured"]
    assert checks[4]["measured"].startswith("not measured")


def test07_unknown_method_in_a_claim_is_one_line_exit_2(tmp_path, capsys):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY % "mirror" + TRUE_CLAIM.replace('"per_pixel_eye"', '"per_pixel_eyes"'))
    assert cli.main(["report", str(path), "--quick", "--no-sweeps", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "tiny.toml: expect[0].better: no method 'per_pixel_eyes'" in err
    assert not (tmp_path / "out" / "index.html").exists()


def _fake(monkeypatch):
    fake = FakeRenderers()
    monkeypatch.setattr(engine, "default_renderers", fake.renderers)
    return fake


def test08_report_strict_exits_1_on_a_false_claim(tmp_path, monkeypatch, capsys):
    # the synthetic renderers of test_report: constant_eye is 0.2 off, per_pixel_eye 0.02 (20 dB better)
    _fake(monkeypatch)
    path = tmp_path / "tiny.toml"
    path.write_text(TINY % "mirror" + TRUE_CLAIM + FALSE_CLAIM)
    # --no-cycles: the synthetic renderers' truth is no scene's, a second truth would disagree with it
    args = ["report", str(path), "--quick", "--no-sweeps", "--no-cycles", "--no-cache", "--method", "constant_eye",
            "--method", "per_pixel_eye", "--out", str(tmp_path / "out")]
    assert cli.main(args) == 0                              # without --strict a false claim is shown, not fatal
    assert cli.main([*args, "--strict"]) == 1
    captured = capsys.readouterr()
    assert "false claim: tiny: constant_eye: psnr_masked >= 99 dB" in captured.err
    document = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert [c["holds"] for c in document["checks"]] == [True, False]
    # the numbers shown are the scene's own scores: margin = per_pixel_eye's minus constant_eye's masked PSNR
    psnr = {m["method"]: m["psnr_masked"] for m in document["scenes"][0]["methods"]}
    value = document["checks"][0]["values"][0]
    assert value["scores"] == {"better": psnr["per_pixel_eye"], "than": psnr["constant_eye"]}
    assert value["margin"] == pytest.approx(psnr["per_pixel_eye"] - psnr["constant_eye"]) and value["margin"] > 10
    assert "✘ tiny: constant_eye: psnr_masked &gt;= 99 dB" in (tmp_path / "out" / "index.html").read_text() or \
        "✘ tiny: constant_eye: psnr_masked >= 99 dB" in (tmp_path / "out" / "index.html").read_text()
    assert "- ✔ tiny: per_pixel_eye beats constant_eye" in (tmp_path / "out" / "summary.md").read_text()
    # the claim made true: --strict passes
    path.write_text(TINY % "mirror" + TRUE_CLAIM)
    assert cli.main([*args, "--strict"]) == 0


@pytest.mark.slow
def test09_report_strict_real_renderers(tmp_path, monkeypatch):
    # the real renderers, --quick --no-sweeps, one method pair: the tiny scene's false claim fails --strict
    monkeypatch.setenv("ENVMAP_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "tiny.toml"
    path.write_text(TINY % "mirror" + TRUE_CLAIM + FALSE_CLAIM)
    args = ["report", str(path), "--quick", "--no-sweeps", "--no-cycles", "--method", "constant_eye", "--method", "per_pixel_eye",
            "--out", str(tmp_path / "out"), "--strict"]
    assert cli.main(args) == 1
    document = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert [c["holds"] for c in document["checks"]] == [True, False]
