"""The report's wall-time profile: by phase and by scene or sweep, adding up to the total.

Real renderers throughout (the cube-map renderer, Mitsuba's ground truth through a fresh cache, the
path tracer) on 16-pixel scenes: a mirror ball (a grid reference with its floor, a pixel-integral
reference for the ladder), a rough mirror (a path-traced reference) and a sweep. The independent
things compared with: the wall clock read around :func:`compare.study.write_report` in the test,
and hand arithmetic for the proportional rule.
"""

import html
import json
import math
import time
from pathlib import Path

import pytest

from compare import report, study
from compare.engine import profile as run_profile
from compare.engine.executors import DaskExecutor
from compare.engine.selection import ReportSettings
from envmap_core import methods as registry
from small_scenes import SWEEP_BASE, scene_toml, sweep_toml

TINY = ReportSettings(width=16, ss=1, ladder_spp=(1, 4), quick=True, methods=(registry.spec("per_pixel_eye"),),
                      pixel_ss=2, reference_spp=16)
SCENES = {"ball": "mirror", "rough": {"type": "mirror", "roughness": 0.3}}


def _files(folder: Path) -> tuple[list[Path], list[Path]]:
    """Two 16-pixel scenes and a two-point sweep of the ball's offset, in ``folder``."""
    scenes = []
    for name, material in SCENES.items():
        path = folder / f"{name}.toml"
        path.write_text(scene_toml(material, resolution=(16, 16)))
        scenes.append(path)
    (folder / "base.toml").write_text(SWEEP_BASE)
    sweep = folder / "offset.toml"
    sweep.write_text(sweep_toml("[0.0, 1.0]", quick={"points": 2, "resolution": [16, 16]}))
    return scenes, [sweep]


def _report(folder: Path, executor=None):
    """(outcome, the wall seconds around write_report, the profile in metrics.json)."""
    scenes, sweeps = _files(folder)
    start = time.perf_counter()
    outcome = study.write_report(scenes, folder / "out", settings=TINY, progress=False, sweep_paths=sweeps,
                                 executor=executor)
    wall = time.perf_counter() - start
    assert outcome.failed == ()
    document = json.loads((folder / "out" / "metrics.json").read_text())
    return outcome, wall, document["system"]["profile"]


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    folder = tmp_path_factory.mktemp("profile")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("ENVMAP_CACHE", str(folder / "cache"))       # every reference rendered here
        return _report(folder)


def _adds_up(profile: dict, wall: float):
    total = profile["total_s"]
    assert math.isclose(sum(profile["phases"].values()), total, rel_tol=0.02)
    assert math.isclose(sum(profile["by_part"].values()), total, rel_tol=0.02)
    assert math.isclose(sum(profile["stages"].values()), total, rel_tol=0.02)
    assert math.isclose(sum(profile["sweep_phases"].values()), profile["phases"]["sweeps"], rel_tol=0.02, abs_tol=1e-9)
    assert all(seconds >= 0 for seconds in [*profile["phases"].values(), *profile["by_part"].values()])
    # the clock read in the test: the profile stops before the files that hold it are written
    assert 0.95 * wall <= total <= wall


def test01_the_profile_adds_up_to_the_wall_time(serial):
    """The phases, the parts and the stages each sum to the total (within 2 %), and the total is the
    wall time the test read around write_report (within 5 %: the writing of metrics.json and the page,
    which hold it, is not in it). A bug that counts a stage twice, or drops one, fails the sums."""
    _, wall, profile = serial
    _adds_up(profile, wall)
    assert set(profile["phases"]) == set(run_profile.PHASES)
    assert profile["phases"]["other"] < 0.1 * profile["total_s"]


def test02_every_kind_of_work_is_seen_where_it_was_done(serial):
    """Each reference kind, the grid reference's floor, the ladder, the frames, the scores, the pages
    and the sweep take time, each in its own phase; the sweep's work is under ``sweeps`` only (its own
    references and pages in ``sweep_phases``); every scene and sweep is a part. A reference whose floor
    were counted as its render, or a sweep counted into the report's phases, fails here."""
    _, _, profile = serial
    phases = profile["phases"]
    for phase in ("grid reference", "pixel-integral reference", "path reference", "floors", "path-tracing rungs",
                  "cube-map frames", "metrics", "images and pages", "sweeps"):
        assert phases[phase] > 0, phase
    assert phases["engine frames"] == 0                              # no engine method measured
    assert profile["sweep_phases"]["grid reference"] > 0 and profile["sweep_phases"]["images and pages"] > 0
    assert profile["sweep_phases"]["path-tracing rungs"] == 0        # a sweep has no ladder
    assert list(profile["by_part"]) == ["scene ball", "scene rough", "sweep offset", "whole report"]
    assert all(seconds > 0 for seconds in profile["by_part"].values())


def test03_page_and_summary_show_it(serial):
    """The system section of the page has the two wall-time tables (every phase that took time, every
    part) and summary.md the one-line summary."""
    outcome, _, profile = serial
    page = html.unescape(outcome.index.read_text())
    section = page[page.index('<section id="system">'):]
    assert 'id="profile"' in section and profile["summary"] in section
    for name, seconds in [*profile["phases"].items(), *profile["by_part"].items()]:
        if seconds > 0:
            assert f'<th scope="row">{name}' in section, name
    assert f"Wall time: {profile['summary']}." in (outcome.index.parent / "summary.md").read_text()


def test04_the_command_line_prints_the_profile_in_one_line(serial, tmp_path, monkeypatch, capsys):
    """``report`` ends with the profile's line on stderr (the library prints nothing); stdout keeps
    its one line. write_report is replaced by the outcome above (the rendering is tested above)."""
    from compare import cli
    outcome = serial[0]
    monkeypatch.setattr(study, "write_report", lambda scenes, out, **kw: outcome)
    assert cli.main(["report", "--no-sweeps", "--out", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    assert captured.err.splitlines()[-1] == outcome.profile.line()
    assert outcome.profile.line().startswith(f"profile: {outcome.profile.total_s:.1f} s = references ")
    assert captured.out.count("\n") == 1
    # an outcome that nothing measured prints no profile
    monkeypatch.setattr(study, "write_report", lambda scenes, out, **kw: report.ReportOutcome(Path(out) / "index.html"))
    assert cli.main(["report", "--no-sweeps", "--out", str(tmp_path)]) == 0
    assert "profile:" not in capsys.readouterr().err


def test05_a_stage_is_split_in_proportion_to_what_its_work_reported():
    """Hand arithmetic: a stage whose work reported 1 s for a scene's frames and 3 s of a reference
    shared by the scene and a sweep gives the frames 1/4 of its span, the reference 3/8 to each part
    (the sweep's under ``sweeps``); a stage that reported nothing is ``other``."""
    scene, sweep = run_profile.Part("scene", "a"), run_profile.Part("sweep", "s")
    recorder = run_profile.Recorder()
    with recorder.stage("cases"):
        time.sleep(0.02)
        recorder.add({"cube-map frames": 1.0}, [scene])
        recorder.add({"grid reference": 3.0}, [scene, sweep, scene])
    with recorder.stage("nothing"):
        time.sleep(0.01)
    profile = recorder.profile()
    span = profile.stages["cases"]
    assert math.isclose(profile.phases["cube-map frames"], span / 4)
    assert math.isclose(profile.phases["grid reference"], 3 * span / 8)
    assert math.isclose(profile.phases["sweeps"], 3 * span / 8)
    assert math.isclose(profile.sweep_phases["grid reference"], 3 * span / 8)
    assert math.isclose(profile.by_part["scene a"], 5 * span / 8) and math.isclose(profile.by_part["sweep s"],
                                                                                    3 * span / 8)
    assert math.isclose(profile.phases["other"], profile.total_s - span)
    assert math.isclose(sum(profile.phases.values()), profile.total_s)
    with pytest.raises(ValueError, match="unknown phase"), recorder.stage("bad"):
        recorder.add({"frames": 1.0})


# another cluster on this machine holds the scheduler's HTTP port: distributed moves to another port and
# leaves the first socket to the garbage collector
@pytest.mark.filterwarnings("ignore:Port 8787 is already in use",
                            "ignore:Exception ignored in. <socket.socket:pytest.PytestUnraisableExceptionWarning")
def test06_on_two_dask_workers_it_adds_up_too(tmp_path, monkeypatch):
    """The same report on a LocalCluster of 2 workers: the stages are measured in the parent and split
    by the worker-seconds the tasks reported, so the sums hold as serially (a parallel stage's span is
    less than its worker-seconds; a bug that adds worker-seconds to the total fails here)."""
    monkeypatch.setenv("ENVMAP_CACHE", str(tmp_path / "cache"))
    with DaskExecutor(workers=2) as executor:
        _, wall, profile = _report(tmp_path, executor)
    _adds_up(profile, wall)
    assert profile["phases"]["grid reference"] > 0 and profile["phases"]["path reference"] > 0
    assert profile["phases"]["sweeps"] > 0 and profile["by_part"]["scene ball"] > 0
