"""The report pipeline on synthetic renderers (fast), and end to end on the real ones (slow)."""

import csv
import html
import json
import math
import re
import subprocess
from dataclasses import dataclass
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from compare import engine, pages, report, study
from compare.engine import selection
from compare.errors import InputError
from envmap_core import methods as registry
from envmap_core.image_io import srgb8
from envmap_core.scene import SceneError
from small_scenes import SWEEP_BASE, leftovers, scene_toml, sweep_toml

# the methods the synthetic renderers know (the report takes its methods from the settings now, not the backend)
METHODS = tuple(registry.spec(name) for name in ("constant_eye", "per_pixel_eye", "box_projected"))
TINY = report.ReportSettings(width=32, ss=1, ladder_spp=(1, 4, 16), quick=True, methods=METHODS)


def _mirror(material: str) -> str:
    return scene_toml(material, resolution=(64, 48), description="a synthetic test scene")


def _write_scenes(folder: Path) -> list[Path]:
    paths = []
    for name, material in (("mirror_ball", "mirror"), ("glass_ball", "glass")):
        path = folder / f"{name}.toml"
        path.write_text(_mirror(material))
        paths.append(path)
    return paths


@dataclass
class _Frame:
    """What a cube-map renderer's ``render`` returns: image float32 [H, W, 3], mask bool [H, W]."""
    image: np.ndarray
    mask: np.ndarray


class _FakeCubemap:
    """A prepared synthetic cube-map renderer of one scene (see :class:`FakeRenderers`)."""

    def __init__(self, fake, scene):
        self.fake, self.scene = fake, scene

    def render(self, method, *, ss, fresnel):
        return self.fake.render(self.scene, method.name, ss, fresnel)


class FakeRenderers:
    """Synthetic renderers for the report's scenes and for its sweeps (one set: the engine runs both).

    The report's scenes: the reference is a seeded pattern; each method adds its own error.
    The sweeps' base scene (``base.toml``): the reference is flat grey; per_pixel_eye's error grows
    with the ball's offset (fails from 2.0); box_projected is exact. Picklable (plain attributes,
    bound methods), as engine.Renderers asks.
    """
    OFFSETS = {"constant_eye": 0.2, "per_pixel_eye": 0.02, "box_projected": 0.05}
    FLOOR, LADDER_FLOOR = 32.0, 37.0
    FRESNEL = {"none": 0.1, "schlick": 0.01, "exact": 0.0}

    def __init__(self):
        self.calls = {"reference": 0, "render": 0, "path": 0}       # the report's scenes
        self.sweep_calls = {"reference": 0, "render": 0}           # the sweeps' scenes

    def renderers(self) -> engine.Renderers:
        return engine.Renderers(cubemap=self.cubemap, reference=self.reference, path=self.path)

    @staticmethod
    def _is_sweep(scene) -> bool:
        return scene.name == "base"

    @staticmethod
    def _reference(scene):
        width, height = scene.camera.resolution
        if FakeRenderers._is_sweep(scene):
            return np.full((height, width, 3), 0.5, np.float32)
        y, x = np.mgrid[0:height, 0:width] / max(width, height)
        image = np.stack([x, y, 0.5 * (x + y)], -1) * 0.9
        return image.astype(np.float32)

    @staticmethod
    def _mask(scene):
        width, height = scene.camera.resolution
        if FakeRenderers._is_sweep(scene):
            mask = np.zeros((height, width), bool)
            mask[height // 4:3 * height // 4, width // 4:3 * width // 4] = True
            return mask
        y, x = np.mgrid[0:height, 0:width]
        return (x - width / 2) ** 2 + (y - height / 2) ** 2 < (0.4 * height) ** 2

    def cubemap(self, scene):
        return _FakeCubemap(self, scene)

    def render(self, scene, method, ss, mode):
        if self._is_sweep(scene):
            self.sweep_calls["render"] += 1
            offset = scene.objects[0].position[0]
            image = self._reference(scene) + (0.0 if method == "box_projected" else 0.03 * offset)
        else:
            self.calls["render"] += 1
            image = self._reference(scene) + self.OFFSETS[method] + self.FRESNEL[mode]
        return _Frame(image.astype(np.float32), self._mask(scene))

    def reference(self, reference, use_cache, cache_dir):
        scene = reference.scene
        (self.sweep_calls if self._is_sweep(scene) else self.calls)["reference"] += 1
        info = {"integrator": "synthetic", "ss": reference.ss, "geometry": reference.geometry, "cached": False,
                "seconds": 0.5, "key": f"synthetic-{'-'.join(map(str, reference.key))}", "variant": "synthetic"}
        # the references' own errors, as the real ones state them: the grid-matched one at FLOOR (per_pixel_eye
        # at the floor, the others below it), the ladder's pixel-integral one at LADDER_FLOOR
        if isinstance(reference, engine.PixelIntegral):
            info.update(noise_floor_psnr=self.LADDER_FLOOR, floor="synthetic seeds", jitter=list(reference.seeds))
        elif reference.floor:
            info.update(noise_floor_psnr=self.FLOOR, floor="synthetic grid")
        return self._reference(scene), self._mask(scene), info

    def path(self, scene, spp, seed):
        self.calls["path"] += 1
        noise = np.random.default_rng(seed).normal(0, 0.3 / math.sqrt(spp), self._reference(scene).shape)
        return (self._reference(scene) + noise).astype(np.float32)


def _write_sweeps(folder: Path) -> list[Path]:
    """Two sweeps of the ball's offset (in ``folder/sweeps``, base scene in ``folder/sweeps/base``)."""
    (folder / "sweeps" / "base").mkdir(parents=True, exist_ok=True)
    (folder / "sweeps" / "base" / "base.toml").write_text(SWEEP_BASE)
    paths = []
    for name, values in (("offset", "[0.0, 1.0, 2.0]"), ("offset_far", "[2.0, 3.0, 4.0]")):
        path = folder / "sweeps" / f"{name}.toml"
        path.write_text(sweep_toml(values, scene="base/base.toml"))
        paths.append(path)
    return paths


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links, self.ids = [], []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        for key in ("src", "href"):
            if attrs.get(key):
                self.links.append(attrs[key])
        if "id" in attrs:
            self.ids.append(attrs["id"])


@pytest.fixture(scope="module")
def synthetic_report(tmp_path_factory):
    folder = tmp_path_factory.mktemp("report")
    fake = FakeRenderers()
    outcome = study.write_report(_write_scenes(folder), folder / "out", settings=TINY, renderers=fake.renderers(),
                                  progress=False, sweep_paths=_write_sweeps(folder))
    # the engine keeps going past a failed case; none may fail here
    assert outcome.failed == () and outcome.exit_code == 0
    return outcome.index, fake


def test01_files_are_written(synthetic_report):
    index, _ = synthetic_report
    out = index.parent
    assert index.name == "index.html"
    for name in ("metrics.json", "metrics.csv", "summary.md", "charts/summary.png", "charts/summary.svg",
                 "charts/mirror_ball.png", "charts/glass_ball.svg", "mirror_ball/reference.png",
                 "mirror_ball/per_pixel_eye.png", "mirror_ball/per_pixel_eye.flip.png",
                 "mirror_ball/per_pixel_eye.absdiff.png", "mirror_ball/per_pixel_eye.flip.figure.png",
                 "mirror_ball/flip.colorbar.png", "mirror_ball/absdiff.colorbar.png",
                 "mirror_ball/path_16spp.png", "glass_ball/box_projected.fresnel_schlick.png"):
        assert (out / name).is_file(), name
    # atomic writes leave no temporary files behind: a hidden file is the stamp of a file kept by content
    # (compare.pages.keep: .<name>.key beside <name>)
    assert list(out.rglob(".*.key")) and not leftovers(out, recursive=True)


def test02_page_is_offline_and_complete(synthetic_report):
    index, _ = synthetic_report
    text = index.read_text()
    parser = _Links()
    parser.feed(text)
    assert not [link for link in parser.links if re.match(r"(https?:)?//", link)], "no network resources"
    local = [link for link in parser.links if not link.startswith("#")]
    missing = [link for link in local if not (index.parent / link).is_file()]
    assert not missing
    assert "selftest" in parser.ids and "report-data" in parser.ids
    # the data of the viewer reference files that exist, too
    data = json.loads(re.search(r'<script id="report-data" type="application/json">(.*?)</script>', text, re.S).group(1))
    sources = [item[key] for scene in data.values() for item in scene["items"]
               for key in ("src", "flip", "absdiff", "figure") if item[key]]
    assert sources and all((index.parent / src).is_file() for src in sources)
    assert len(data["mirror_ball"]["items"]) == 1 + 3 + 3       # reference, 3 methods, 3 rungs
    # a score at its reference's floor reads "≥ floor", its measured value in the cell's title; both floors named
    mirror = text.split('id="scene-mirror_ball"')[1].split('id="scene-glass_ball"')[0]
    cells = re.findall(r'<td class="floor" title="measured ([0-9.]+) dB; the reference\'s floor ([0-9.]+) dB">≥ floor</td>',
                       html.unescape(mirror))
    assert [floor for _, floor in cells] == ["32.00", "37.00"] and cells[0][0] == cells[1][0]     # metrics + equal time
    assert "grid-matched reference (1×1 fixed grid)" in mirror and "16×16 stratified, 2 seeds' mean) 37.00 dB" in mirror
    assert len(data["glass_ball"]["items"]) == 1 + 9 + 3        # ... 3 methods x 3 Fresnel modes
    # the resolved scene, the versions and the convention are on the page
    # (unescaped: the page may write a quote as &quot; or &#34;)
    assert 'procedural = "grid"' in html.unescape(text) and "mitsuba" in text and "sRGB-encoded" in text
    assert "image-rendering: pixelated" in text


def test03_metrics_json_and_csv(synthetic_report):
    index, fake = synthetic_report
    out = index.parent
    document = json.loads((out / "metrics.json").read_text(),
                          parse_constant=lambda name: pytest.fail(f"non-JSON constant {name}"))
    assert document["schema"] == report.REPORT_SCHEMA and document["system"]["variant"] == "synthetic"
    assert set(document["system"]["versions"]) >= {"mitsuba", "drjit", "numpy", "scikit-image"}
    mirror, glass = document["scenes"]
    assert [m["method"] for m in mirror["methods"]] == ["constant_eye", "per_pixel_eye", "box_projected"]
    assert [m["fresnel"] for m in glass["methods"][:3]] == ["none", "schlick", "exact"]
    assert [r["spp"] for r in mirror["ladder"]] == [1, 4, 16]
    assert mirror["resolution"] == [32, 24] and mirror["methods"][0]["timing"]["frames"] >= 5
    # timings come from a prepared renderer: set-up and the cold frame apart from the warm frames
    timed = mirror["methods"][0]["timing"]
    assert {"seconds", "median_s", "cold_s", "warm_s", "setup_s", "exclusive"} <= set(timed)
    assert len(timed["warm_s"]) == TINY.frames and timed["exclusive"] is True and timed["seconds"] == timed["median_s"]
    # the synthetic offsets order the methods: 0.02 < 0.05 < 0.2
    psnr = {m["method"]: m["psnr_masked"] for m in mirror["methods"]}
    assert psnr["per_pixel_eye"] > psnr["box_projected"] > psnr["constant_eye"]
    rows = list(csv.DictReader((out / "metrics.csv").read_text().splitlines()))
    assert len(rows) == 3 + 9                                    # one per scene x method (x Fresnel mode)
    assert {r["scene"] for r in rows} == {"mirror_ball", "glass_ball"}
    assert float(rows[1]["psnr_masked"]) == pytest.approx(psnr["per_pixel_eye"])
    # renders: 1 reference per scene, and the glass scene's two-transmission truth; 6 frames per method
    # (cold + 5 warm) and, on the glass scene, one more untimed frame per variant scored against the second
    # truth; each rung is its own timed case now, with its own untimed warm-up (was: one warm-up per ladder)
    # renders: per scene the grid-matched reference and the ladder's pixel-integral one, and the glass scene's
    # two-transmission truth
    assert fake.calls == {"reference": 2 * 2 + 1, "render": 12 * 6 + 9, "path": 2 * 3 * 2}
    assert all(m["two_transmissions"]["psnr_masked"] > 0 for m in glass["methods"])
    assert all(m["two_transmissions"] is None for m in mirror["methods"])
    # both floors, and "at floor" exactly where a masked PSNR is within 3 dB of its reference's (or above)
    assert mirror["floors"] == {"methods": FakeRenderers.FLOOR, "ladder": FakeRenderers.LADDER_FLOOR}
    assert mirror["groundtruth"]["floor"] == "synthetic grid" and mirror["ladder_groundtruth"]["jitter"] == [0, 1]
    for group, floor in (("methods", FakeRenderers.FLOOR), ("ladder", FakeRenderers.LADDER_FLOOR)):
        for entry in mirror[group]:
            assert entry["at_floor"] == (entry["psnr_masked"] >= floor - 3.0), entry
    assert [m["at_floor"] for m in mirror["methods"]] == [False, True, False], psnr
    assert [q["at_floor"] for q in mirror["equal_time"]] == [False, True, False]
    # the equal-time table scores the methods against the ladder's reference (the same picture here)
    assert all(m["pixel_integral"]["psnr_masked"] == pytest.approx(m["psnr_masked"]) for m in mirror["methods"])
    assert [q["psnr_masked"] for q in mirror["equal_time"]] == [m["pixel_integral"]["psnr_masked"] for m in mirror["methods"]]
    assert [r["at_floor"] for r in rows[:3]] == ["0", "1", "0"]
    assert float(rows[0]["reference_floor_psnr_masked"]) == FakeRenderers.FLOOR


def test04_summary_markdown(synthetic_report):
    text = (synthetic_report[0].parent / "summary.md").read_text()
    assert text.startswith("# envmap-compare accuracy report")
    assert "## mirror_ball" in text and "## glass_ball" in text
    assert "| per_pixel_eye |" in text and "| glass_ball" not in text
    assert "path tracing in that time" in text
    # per_pixel_eye reads "≥ floor" in the method table and the equal-time table, the floors are named
    mirror = text.split("## mirror_ball")[1].split("## glass_ball")[0]
    assert len(re.findall(r"\| per_pixel_eye \|[^\n]*≥ floor", mirror)) == 2 and mirror.count("≥ floor |") == 2
    assert "floor 32.00 dB (synthetic grid)" in text and "floor 37.00 dB (synthetic seeds)" in text


def test05_bad_scene_fails_before_rendering(tmp_path):
    fake = FakeRenderers()
    good, _ = _write_scenes(tmp_path)
    bad = tmp_path / "bad.toml"
    bad.write_text(_mirror("mirror").replace("face_size", "face_sise"))
    with pytest.raises(SceneError, match="face_sise"):
        study.write_report([good, bad], tmp_path / "out", settings=TINY, renderers=fake.renderers(), progress=False)
    assert fake.calls == {"reference": 0, "render": 0, "path": 0}


def test06_scene_files(tmp_path):
    with pytest.raises(InputError, match="no scene files"):
        selection.scene_files(scenes_dir=tmp_path)
    paths = _write_scenes(tmp_path)
    assert selection.scene_files(scenes_dir=tmp_path) == sorted(paths)
    with pytest.raises(InputError, match="no such scene file"):
        selection.scene_files([tmp_path / "nope.toml"])


def test07_library_prints_nothing(tmp_path, capsys):
    fake = FakeRenderers()
    outcome = study.write_report(_write_scenes(tmp_path)[:1], tmp_path / "out", settings=TINY,
                                  renderers=fake.renderers(), progress=False, sweep_paths=_write_sweeps(tmp_path)[:1])
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""
    assert outcome.failed == ()


def test08_cli_report_bad_input(tmp_path, capsys):
    from compare.cli import main
    assert main(["report", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "out")]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1 and "no such scene file" in captured.err


def test10_sweeps_section_links_and_files(synthetic_report):
    index, _ = synthetic_report
    out = index.parent
    for name in ("index.html", "breaking_points.csv", "sweeps.json", "offset.png", "offset.svg", "offset.csv",
                 "offset_far.png"):
        assert (out / "sweeps" / name).stat().st_size > 0, name
    text = index.read_text()
    parser = _Links()
    parser.feed(text)
    assert "sweeps" in parser.ids and "#sweeps" in parser.links and "Stability sweeps" in text
    for link in ("sweeps/index.html", "sweeps/breaking_points.csv", "sweeps/sweeps.json", "sweeps/offset.png",
                 "sweeps/offset_far.png", "sweeps/offset.svg"):
        assert link in parser.links, link
    section = text[text.index('<section id="sweeps">'):]
    section = section[:section.index("</section>")]
    # the breaking-point table: a row per sweep x method, the breaking value and its reading
    assert section.count("<tr") == 1 + 2 * 2
    assert "passes at 1, fails at the next value, 2" in section and "holds over the whole range, 0 to 2" in section
    assert "fails from the first value, 2" in section              # offset_far
    # the sweep page links back to this report
    assert 'href="../index.html"' in (out / "sweeps" / "index.html").read_text()


def test11_sweeps_in_metrics_json_and_summary(synthetic_report):
    out = synthetic_report[0].parent
    document = json.loads((out / "metrics.json").read_text(),
                          parse_constant=lambda name: pytest.fail(f"non-JSON constant {name}"))
    offset, far = document["sweeps"]
    assert offset["name"] == "offset" and offset["quick"] is True and offset["curve"] == "sweeps/offset.png"
    assert offset["failure"] == "masked psnr < 30" and offset["points"] == 3
    by_line = {line["label"]: line for line in offset["lines"]}
    assert by_line["per_pixel_eye"]["breaking_point"] == 2.0 and by_line["box_projected"]["breaking_point"] is None
    assert by_line["box_projected"]["worst"] is None                 # identical images everywhere: PSNR inf
    assert [line["breaking_point"] for line in far["lines"]] == [2.0, None]
    text = (out / "summary.md").read_text()
    assert "## Stability sweeps" in text and "| offset | per_pixel_eye | masked psnr < 30 | 2 |" in text
    assert "| offset_far | box_projected | masked psnr < 30 | – |" in text


def test12_bad_sweep_fails_before_rendering(tmp_path):
    fake = FakeRenderers()
    good, bad = _write_sweeps(tmp_path)
    bad.write_text(sweep_toml("[0.0, 1.0]", scene="base/base.toml").replace("box_projected", "box_projectd"))
    with pytest.raises(InputError, match="offset_far.toml: methods"):
        study.write_report(_write_scenes(tmp_path), tmp_path / "out", settings=TINY, renderers=fake.renderers(),
                            progress=False, sweep_paths=[good, bad])
    with pytest.raises(InputError, match="already given"):
        study.write_report(_write_scenes(tmp_path), tmp_path / "out", settings=TINY, renderers=fake.renderers(),
                            progress=False, sweep_paths=[good, good])
    assert fake.calls == {"reference": 0, "render": 0, "path": 0} and fake.sweep_calls == {"reference": 0, "render": 0}
    assert not (tmp_path / "out").exists()


def test13_sweep_files(tmp_path):
    assert selection.sweep_files(sweeps_dir=tmp_path / "none") == []
    paths = _write_sweeps(tmp_path)
    assert selection.sweep_files(sweeps_dir=tmp_path / "sweeps") == sorted(paths)       # not base/*.toml
    with pytest.raises(InputError, match="no such sweep file"):
        selection.sweep_files([tmp_path / "nope.toml"])


def test14_cli_report_picks_the_sweeps(tmp_path, monkeypatch, capsys):
    from compare import cli
    (tmp_path / "scenes").mkdir()
    scenes = _write_scenes(tmp_path / "scenes")
    sweeps = _write_sweeps(tmp_path / "scenes")
    calls = []
    monkeypatch.setattr(cli, "REPO_SCENES", tmp_path / "scenes")
    monkeypatch.setattr(study, "write_report", lambda scenes, out, **kw: calls.append(
        ([Path(s).name for s in scenes], [Path(s).name for s in kw["sweep_paths"]]))
        or report.ReportOutcome(Path(out) / "index.html"))            # write_report returns a ReportOutcome now
    out = ["--out", str(tmp_path / "out")]
    assert cli.main(["report", *out]) == 0                                      # everything
    assert cli.main(["report", "--no-sweeps", *out]) == 0
    assert cli.main(["report", str(scenes[0]), *out]) == 0                      # scenes given: no sweeps ...
    assert cli.main(["report", str(scenes[0]), "--sweeps", str(sweeps[1]), *out]) == 0   # ... unless asked
    assert calls == [(["glass_ball.toml", "mirror_ball.toml"], ["offset.toml", "offset_far.toml"]),
                     (["glass_ball.toml", "mirror_ball.toml"], []),
                     (["mirror_ball.toml"], []), (["mirror_ball.toml"], ["offset_far.toml"])]
    capsys.readouterr()
    assert cli.main(["report", "--sweeps", str(sweeps[0]), "--no-sweeps", *out]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test15_cli_report_bad_sweep_file(tmp_path, capsys):
    from compare.cli import main
    scenes = _write_scenes(tmp_path)
    sweep = _write_sweeps(tmp_path)[0]
    sweep.write_text(sweep_toml("[0.0, 1.0]", scene="base/base.toml").replace("threshold = 30.0",
                                                                          "threshold = \"high\""))
    assert main(["report", str(scenes[0]), "--sweeps", str(sweep), "--out", str(tmp_path / "out")]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1 and "offset.toml: failure.threshold" in captured.err
    assert main(["report", str(scenes[0]), "--sweeps", str(tmp_path / "nope.toml"), "--out",
                 str(tmp_path / "out")]) == 2
    assert "no such sweep file" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.browser
def test16_every_image_loads_in_chromium_sweeps_included(synthetic_report, tmp_path, chromium):
    # without Chromium: a failure in CI (CI=true), else a skip saying how to install it (conftest)
    index, _ = synthetic_report
    result = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                             "--disable-component-update", "--disable-sync", "--no-first-run",
                             f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000", "--dump-dom",
                             index.as_uri() + "#selftest"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    found = re.search(r'<pre id="selftest"[^>]*data-done="1"[^>]*>(.*?)</pre>', result.stdout, re.S)
    assert found, "the page's self-test did not finish"
    selftest = json.loads(found.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    assert selftest["broken"] == [] and selftest["in_page_broken"] == []
    assert sum(1 for _ in re.finditer(r'<img src="sweeps/[^"]+\.png"', result.stdout)) == 2


@pytest.mark.slow
def test09_end_to_end_tiny(tmp_path, monkeypatch):
    # the real renderers at 32 px on a shipped-style scene, through the ground-truth cache
    monkeypatch.setenv("ENVMAP_CACHE", str(tmp_path / "cache"))
    paths = _write_scenes(tmp_path)
    outcome = study.write_report(paths, tmp_path / "out", settings=TINY, progress=False)
    assert outcome.failed == ()
    document = json.loads((outcome.index.parent / "metrics.json").read_text())
    mirror = document["scenes"][0]
    assert mirror["groundtruth"]["cached"] is False
    assert all(m["psnr_masked"] is not None and m["psnr_masked"] > 10 for m in mirror["methods"])
    # a second run reads the references from the cache
    index = study.write_report(paths[:1], tmp_path / "again", settings=TINY, progress=False).index
    assert json.loads((index.parent / "metrics.json").read_text())["scenes"][0]["groundtruth"]["cached"] is True


def test17_a_declared_path_set_is_the_truth_of_both_references_and_is_named(tmp_path, monkeypatch):
    """``[groundtruth] max_depth = 1`` (emitters seen directly: a mirror shows black in the truth) on the real
    renderers: the methods' reference and the ladder's both follow it, the methods (which reflect the
    environment) score far below the same scene without the key, and page and summary name it."""
    monkeypatch.setenv("ENVMAP_CACHE", str(tmp_path / "cache"))
    plain, declared = tmp_path / "plain.toml", tmp_path / "declared.toml"
    plain.write_text(_mirror("mirror"))
    declared.write_text(_mirror("mirror").replace("[camera]", "[groundtruth]\nmax_depth = 1\n[camera]"))
    outcome = study.write_report([plain, declared], tmp_path / "out", settings=TINY, progress=False)
    assert outcome.failed == ()
    out = outcome.index.parent
    scenes = {s["name"]: s for s in json.loads((out / "metrics.json").read_text())["scenes"]}
    assert scenes["declared"]["truth_max_depth"] == 1 and scenes["plain"]["truth_max_depth"] is None
    assert scenes["declared"]["groundtruth"]["max_depth"] == scenes["declared"]["ladder_groundtruth"]["max_depth"] == 1
    assert scenes["plain"]["groundtruth"]["max_depth"] > 1
    for plain_entry, declared_entry in zip(scenes["plain"]["methods"], scenes["declared"]["methods"]):
        assert declared_entry["psnr_masked"] < plain_entry["psnr_masked"] - 10, declared_entry["label"]
    page = html.unescape(outcome.index.read_text())
    assert page.count("max_depth 1, declared by the scene") == 1
    assert (out / "summary.md").read_text().count("max_depth 1, a restricted path set declared by the scene") == 1


def test18_linear_images_keep_the_pictures_and_the_highlights():
    """compare.pages.encode_linear, decoded (compare.pages.decode_linear, as display.js decodes it): every
    value's 8-bit sRGB code is the PNG's (envmap_core.image_io.srgb8 of the original), values above 1 keep
    their size to 2^-7 relative, NaN and negatives read 0, infinities and values past the format's range its
    largest, 65280. Independent: srgb8 of the float32 input and the input itself. Plausible bugs: half
    codes rounded across an 8-bit sRGB step (the page's 0 EV off the PNG by one), planes swapped, the
    high nibble lost (values above 2 read small)."""
    rng = np.random.default_rng(18)
    values = np.concatenate([np.linspace(0, 1, 30_000), 10.0 ** rng.uniform(-6, 4.5, 30_000),
                             [np.nan, -1.0, np.inf, 1e6, 65504.0, 2.0, 8.0]]).astype(np.float32)
    image = np.resize(values, 6 * 10_002).reshape(-1, 2, 3)
    decoded = pages.decode_linear(pages.encode_linear(image), image.shape[:2])
    assert decoded.dtype == np.float32 and decoded.shape == image.shape
    assert np.array_equal(srgb8(decoded), srgb8(image))
    finite = np.isfinite(image) & (image >= 6.2e-5) & (image <= 65280)        # the format's normal range
    assert np.all(np.abs(decoded[finite] / image[finite] - 1) <= 2.0 ** -7)
    tail = decoded.reshape(-1)[values.size - 7:values.size]
    assert tail.tolist() == [0.0, 0.0, 65280.0, 65280.0, 65280.0, 2.0, 8.0]
    with pytest.raises(ValueError, match=r"\[H, W, 3\]"):
        pages.encode_linear(np.zeros((4, 4), np.float32))


def test19_cycles_ranking_counts_only_flips_beyond_the_margin():
    """Two methods that swap places by 5 dB against the other truth are a flip; two that swap by 0.1 dB
    (images at a floor, tied) are not; a method without a score against Cycles is left out. Fails when
    every reordering counts (the ties at a floor would read as a changed ranking) or none does."""
    from compare.report import write
    entries = [{"label": "a", "psnr_masked": 30.0, "cycles": {"psnr_masked": 25.0}},
               {"label": "b", "psnr_masked": 28.0, "cycles": {"psnr_masked": 30.0}},
               {"label": "c", "psnr_masked": 40.0, "cycles": {"psnr_masked": 39.9}},
               {"label": "d", "psnr_masked": 39.95, "cycles": {"psnr_masked": 40.0}},
               {"label": "e", "psnr_masked": 20.0, "cycles": None}]
    ranking = write._cycles_ranking(entries)
    assert ranking["flips"] == [{"ahead": "a", "behind": "b", "mitsuba_db": 2.0, "cycles_db": 5.0}]
    assert ranking["mitsuba"] == ["c", "d", "a", "b"] and ranking["cycles"] == ["d", "c", "b", "a"]
    assert "a ahead of b" in write._ranking_text(ranking)
    assert write._cycles_ranking([entries[-1]]) is None


def test20_strict_fails_on_a_flagged_scene_unless_its_difference_is_declared():
    """``report --strict``'s flags (:func:`write.strict_flags`) from three scenes' agreement lines: one
    flagged with an undeclared cause fails, one flagged whose translation declares the difference (an open
    glass sheet) does not, one that agrees does not, and one Cycles could not render does not; the line
    carries the scene, the numbers and the cause. Fails when a declared difference fails a strict run (the
    shipped glass_teapot would fail every one), or an undeclared one stops failing it."""
    from compare.report import write
    measured = {"psnr_masked": 40.0, "psnr": 41.0, "flip_masked": 0.02, "masked": True, "spp": 64, "seeds": [0, 1],
                "bounces": 1, "max_depth": 3, "seconds": 2.0, "agrees": False,
                "floors": {"mitsuba": 50.0, "cycles": 52.0, "combined": 47.9}}
    entries = [
        {"name": "undeclared", "agreement": {"measured": measured, "flagged": True, "cause": "the object 'a'",
                                             "declared": []}},
        {"name": "open", "agreement": {"measured": measured, "flagged": True, "cause": "declared: an open sheet",
                                       "declared": ["teapot"]}},
        {"name": "agrees", "agreement": {"measured": {**measured, "agrees": True}, "flagged": False, "cause": None,
                                         "declared": []}},
        {"name": "skipped", "agreement": {"skipped": "a mix has no glTF material"}},
        {"name": "no cycles", "agreement": None}]
    flags = write.strict_flags(entries)
    assert len(flags) == 1 and flags[0].startswith("undeclared: Mitsuba and Cycles disagree (Mitsuba against "
                                                   "Cycles 40.00 dB masked PSNR"), flags
    assert flags[0].endswith("likely cause: the object 'a'")
    assert write.ReportOutcome(Path("index.html"), flagged=flags).strict_exit_code() == 1
    assert write.ReportOutcome(Path("index.html"), flagged=write.strict_flags(entries[1:])).strict_exit_code() == 0
