"""The case cache: a rerun renders only what changed, counted case by case (``CaseResult.cached``).

Real renderers (the cube-map renderer, Mitsuba's deterministic integrator and path tracer) on two
16-pixel scenes in a fresh cache folder; what is compared is the first run's own results, read back.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from compare import engine, study
from compare.engine import case_cache, plans, selection
from envmap_core import methods as registry
from envmap_core.methods import Method, distant_radiance
from envmap_core.scene import load_scene
from small_scenes import scene_toml

METHODS = tuple(registry.spec(name) for name in ("per_pixel_eye", "box_projected"))
TINY = selection.ReportSettings(width=16, ss=1, ladder_spp=(1, 4), quick=True, pixel_ss=None, methods=METHODS)


def _scenes(folder: Path, *, moved: float = 0.0) -> list[Path]:
    paths = []
    for name, material in (("ball", "mirror"), ("glass", "glass")):
        path = folder / f"{name}.toml"
        path.write_text(scene_toml(material, resolution=(16, 12), description=f"a {material} ball",
                                   tessellation=12, position=[moved, 0.0, 0.0]))
        paths.append(path)
    return paths


def _run(paths, cache_dir, **options):
    scenes = [selection.resized(load_scene(p), TINY.width) for p in paths]
    return engine.run_cases(plans.report_cases(scenes, TINY), cache_dir=cache_dir, **options)


def test01_a_rerun_reads_every_case_back_and_an_edit_renders_only_its_scene(tmp_path):
    """Nothing changed: every case is read back, with the first run's image, scores and timing (bit for
    bit). One scene edited (its ball moved): that scene's cases are made again, the other's read back.
    Bugs caught: a key that misses the scene's content (a stale image after an edit), or one that
    changes between identical runs (nothing ever hits)."""
    paths = _scenes(tmp_path)
    first = _run(paths, tmp_path / "cache", case_cache=True)
    assert first and not any(r.cached for r in first) and all(r.ok for r in first)
    again = _run(paths, tmp_path / "cache", case_cache=True)
    assert all(r.cached for r in again), [r.case.id for r in again if not r.cached]
    for a, b in zip(first, again):
        assert a.case.id == b.case.id
        assert np.array_equal(a.image, b.image) and np.array_equal(a.mask, b.mask)
        assert json.dumps(a.scores, sort_keys=True) == json.dumps(b.scores, sort_keys=True)
        assert {k: v for k, v in b.timing.items() if k not in ("cached", "measured")} == \
            json.loads(json.dumps(a.timing))
        assert (a.flip is None) == (b.flip is None) and (a.flip is None or np.array_equal(a.flip, b.flip))
    assert any(b.timing.get("cached") for b in again)            # the timed ones say so
    # edit one scene: only its cases are made again
    edited = tmp_path / "edited"
    edited.mkdir()
    moved = _scenes(edited, moved=0.2)
    mixed = _run([paths[0], moved[1]], tmp_path / "cache", case_cache=True)
    by_scene = {}
    for r in mixed:
        by_scene.setdefault(r.case.scene.name, set()).add(r.cached)
    assert by_scene == {"ball": {True}, "glass": {False}}


def test02_off_by_default_and_for_stand_in_renderers(tmp_path):
    """The check and the library's callers measure the code as it is: without ``case_cache`` nothing is
    read back even where entries exist, nor with stand-in renderers (their images are not the code's).
    Bug caught: a regression check served a stored image of code that has since broken."""
    paths = _scenes(tmp_path)
    _run(paths, tmp_path / "cache", case_cache=True)
    assert not any(r.cached for r in _run(paths, tmp_path / "cache"))
    assert not any(r.cached for r in _run(paths, tmp_path / "cache", case_cache=True,
                                          renderers=engine.default_renderers()))


def test03_an_altered_entry_is_made_again_and_a_plugin_is_never_stored(tmp_path):
    """An entry whose arrays were altered on disk (checksum) is a miss, rendered and rewritten; a method
    defined outside the shipped packages (code the key does not see) always renders. Bugs caught: a
    truncated or edited entry served; a user's edited plug-in served its old images."""
    paths = _scenes(tmp_path)[:1]
    first = _run(paths, tmp_path / "cache", case_cache=True)
    entries = sorted((tmp_path / "cache" / case_cache.FOLDER).glob("*.npz"))
    assert len(entries) == len(first)
    data = bytearray(entries[0].read_bytes())
    data[-20] ^= 0xFF
    entries[0].write_bytes(bytes(data))
    again = _run(paths, tmp_path / "cache", case_cache=True)
    assert sum(not r.cached for r in again) == 1
    mine = Method(name="mine_cached", description="per_pixel_eye's radiance through this file's own hook",
                  radiance=lambda inputs, p_world, dir_world: distant_radiance(inputs, p_world, dir_world))
    registry.register(mine, replace=True)
    try:
        scene = selection.resized(load_scene(paths[0]), TINY.width)
        settings = selection.ReportSettings(width=16, ss=1, ladder_spp=(1,), quick=True, pixel_ss=None,
                                            methods=(registry.spec("mine_cached"),), frames=0)
        cases = [c for c in plans.method_cases([scene], settings)]
        assert cases and not any(case_cache.cacheable(c) for c in cases)
        for _ in range(2):
            assert not any(r.cached for r in engine.run_cases(cases, cache_dir=tmp_path / "cache", case_cache=True))
    finally:
        registry.unregister("mine_cached")


def test04_the_report_rerun_reads_its_cases_back(tmp_path):
    """The report with ``reuse_cases`` (what the ``report`` command passes): the second run's profile
    has its cases under "cached cases" and no frames, and its table is the first's. Bug caught: the
    flag not reaching the engine."""
    paths = _scenes(tmp_path)
    runs = []
    for k in range(2):
        outcome = study.write_report(paths, tmp_path / f"report{k}", settings=TINY, cache_dir=tmp_path / "cache",
                                     progress=False, reuse_cases=True)
        runs.append(json.loads((tmp_path / f"report{k}" / "metrics.json").read_text()))
        assert not outcome.failed
    phases = runs[1]["system"]["profile"]["phases"]
    assert phases["cached cases"] > 0 and phases["cube-map frames"] == 0 and phases["path-tracing rungs"] == 0
    for a, b in zip(runs[0]["scenes"], runs[1]["scenes"]):
        assert [(m["label"], m["psnr_masked"]) for m in a["methods"]] == \
            [(m["label"], m["psnr_masked"]) for m in b["methods"]]


def _drawn_files(folder: Path) -> dict[str, int]:
    """Every image, chart and linear script of a report folder, with its modification time (ns)."""
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.startswith(".") and p.suffix in (".png", ".svg", ".js")}


def test05_a_rerun_into_the_same_folder_writes_pages_only_and_an_edit_redraws_its_scene(tmp_path):
    """The report twice into one folder with nothing changed: the second run writes its HTML and JSON
    again and not one image, chart or linear script (counted by modification time); after editing one
    scene, that scene's images and its chart are drawn again, the other scene's are not, and the
    summary chart is. Bugs caught: a chart keyed by what changes from run to run (a cached case's
    ``cached`` flag, a timestamp), so every rerun draws it; an image kept although its scene changed."""
    paths = _scenes(tmp_path)
    out = tmp_path / "report"

    def report():
        outcome = study.write_report(paths, out, settings=TINY, cache_dir=tmp_path / "cache", progress=False,
                                     reuse_cases=True)
        assert not outcome.failed
        return _drawn_files(out)

    first = report()
    assert any(name.startswith("charts/ball.") for name in first) and "ball/reference.png" in first
    page = (out / "index.html").stat().st_mtime_ns
    assert report() == first
    assert (out / "index.html").stat().st_mtime_ns != page
    # edit the ball: moved a little
    paths[0].write_text(scene_toml("mirror", resolution=(16, 12), description="a mirror ball", tessellation=12,
                                   position=[0.05, 0.0, 0.0]))
    third = report()
    assert set(third) == set(first)
    redrawn = {name for name in first if third[name] != first[name]}
    assert {"ball/reference.png", "charts/ball.png", "charts/ball.svg", "charts/summary.png"} <= redrawn
    assert not any(name.startswith(("glass/", "charts/glass.")) for name in redrawn)
