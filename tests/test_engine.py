"""The case engine and its executors: serial and Dask give the same scores, failures are contained,
and methods defined outside envmap_core are measured by report, sweep and check.

Real components throughout: the cube-map renderer, Mitsuba's llvm_ad_rgb ground truth, a Dask
LocalCluster of spawned processes, and a cluster of ``dask scheduler`` + ``dask worker`` processes
on the loopback interface.
"""

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from compare import engine
from compare.engine import run, selection
from compare.engine.executors import DaskExecutor, SerialExecutor, TaskFailure
from envmap_core import methods as registry
from envmap_core.scene import load_scene

REPO = Path(__file__).resolve().parent.parent
SCENES = REPO / "scenes"
PLUGIN = "tests.method_plugin"


def _cli(*args, cwd=REPO, env=None, timeout=900):
    """``python -m compare.cli ARGS`` in a fresh process; (returncode, stdout, stderr)."""
    environment = {**os.environ, **(env or {})}
    environment["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), environment.get("PYTHONPATH")]))
    done = subprocess.run([sys.executable, "-m", "compare.cli", *map(str, args)], cwd=cwd, env=environment,
                          capture_output=True, text=True, timeout=timeout)
    return done.returncode, done.stdout, done.stderr


def _scores(out_dir: Path) -> dict:
    """(scene, label) -> every score, from a report's metrics.json; and the sweeps' rows."""
    document = json.loads((out_dir / "metrics.json").read_text())
    keys = ("psnr", "psnr_masked", "ssim_masked", "flip_masked", "relmse_masked")
    scores = {(s["name"], e["label"]): tuple(e[k] for k in keys) for s in document["scenes"]
              for e in s["methods"] + s["ladder"]}
    sweeps = json.loads((out_dir / "sweeps" / "sweeps.json").read_text()) if (out_dir / "sweeps").exists() else None
    return {"cases": scores, "sweeps": sweeps and [(s["name"], [r.get("psnr_masked") for r in s.get("rows", [])])
                                                   for s in sweeps.get("sweeps", [])], "failed": document["failed"],
            "system": document["system"]}


# ---------------------------------------------------------------------------- the engine, in process

def _tiny_scene():
    return selection.resized(load_scene(SCENES / "flat_mirror.toml"), 32)


def test01_serial_run_scores_every_case_once_per_reference():
    scene = _tiny_scene()
    reference = engine.GridReference(scene, 1)
    cases = [engine.MethodCase(f"c{k}", scene, reference, registry.spec(name), ss=1)
             for k, name in enumerate(registry.BUILT_IN)]
    seen = []
    results = engine.run_cases(cases, progress=seen.append)
    assert [r.case.id for r in results] == ["c0", "c1", "c2"]
    assert len(seen) == 1 + 3                               # one reference, three cases
    assert all(r.ok and r.image.shape == (32, 32, 3) for r in results)
    # one reference array shared by its cases, and the mask is the renderer's coverage
    assert results[0].reference_image is results[1].reference_image
    assert results[0].mask.any() and not results[0].mask.all()
    # box projection is exact in flat_mirror's box room: far above the constant eye vector
    psnr = {r.case.method.name: r.scores["psnr_masked"] for r in results}
    assert psnr["box_projected"] > psnr["constant_eye"] + 20


def test02_a_failing_case_is_retried_then_reported_and_the_rest_goes_on():
    calls = []

    def flaky(x):
        calls.append(x)
        if x == "bad" or (x == "once" and calls.count("once") == 1):
            raise RuntimeError(f"broken {x}\nsecond line")
        return x.upper()

    out = dict(SerialExecutor().map(flaky, [("ok",), ("once",), ("bad",)]))
    assert out[0] == "OK" and out[1] == "ONCE"
    assert isinstance(out[2], TaskFailure) and out[2].attempts == 2
    assert out[2].message.startswith("RuntimeError: broken bad second line") and "\n" not in out[2].message
    assert calls.count("bad") == 2


class _SleepyFrames:
    """A stand-in cube-map renderer whose costs are known sleeps: set-up SETUP_S, then frames of
    FRAME_S (one warm frame of OUTLIER_S) and FIRST_EXTRA_S more on the first (the cold) frame; the
    method's prepare PREPARE_S."""
    SETUP_S, FRAME_S, FIRST_EXTRA_S, OUTLIER_S, PREPARE_S = 0.15, 0.03, 0.3, 0.4, 0.25

    def __init__(self, scene):
        time.sleep(self.SETUP_S)
        self.scene, self.calls = scene, 0

    def prepared(self, method):
        time.sleep(self.PREPARE_S)

    def render(self, method, *, ss, fresnel):
        self.calls += 1
        time.sleep(self.FRAME_S + (self.FIRST_EXTRA_S if self.calls == 1 else 0.0)
                   + (self.OUTLIER_S - self.FRAME_S if self.calls == 4 else 0.0))
        w, h = self.scene.camera.resolution
        return type("Frame", (), {"image": np.zeros((h, w, 3), np.float32), "mask": np.ones((h, w), bool)})()


def test03_timed_cases_report_warm_frames_and_setup():
    """Compared with the known sleeps of a stand-in renderer (frames 0.03 s, one warm outlier of
    0.4 s, 0.3 s more on the first frame, 0.15 s set-up): the reported seconds are the warm median
    (at least a frame, well below the mean of 0.104 s), cold_s holds the first frame's extra cost
    but not the prepare (0.25 s), prepare_s the prepare and setup_s the set-up. Sleeps only bound
    times from below; the upper bounds leave 60 ms (median) and 250 ms (cold frame) for a loaded
    machine. Fails on a mean for the median, the cold frame counted as warm, the prepare counted in
    the cold frame, or the set-up left out of setup_s."""
    import dataclasses
    scene = _tiny_scene()
    sleepy = dataclasses.replace(engine.default_renderers(), cubemap=_SleepyFrames)
    case = engine.MethodCase("t", scene, engine.GridReference(scene, 1), registry.spec("per_pixel_eye"), frames=5)
    (result,) = engine.run_cases([case], renderers=sleepy)
    timing, known = result.timing, _SleepyFrames
    assert len(timing["warm_s"]) == 5 and timing["exclusive"] is True
    assert known.FRAME_S <= timing["seconds"] < known.FRAME_S + 0.06
    assert known.FRAME_S + known.FIRST_EXTRA_S <= timing["cold_s"] < known.FRAME_S + known.FIRST_EXTRA_S + known.PREPARE_S
    assert timing["prepare_s"] >= known.PREPARE_S
    assert timing["setup_s"] >= known.SETUP_S
    with pytest.raises(ValueError, match="frames must be 0"):
        engine.MethodCase("t", scene, engine.GridReference(scene, 1), registry.spec("per_pixel_eye"), frames=2)


# ---------------------------------------------------------------------------- Dask

@pytest.mark.slow
def test04_report_quick_workers_2_equals_serial(tmp_path, groundtruth_cache):
    """``report --quick --workers 2`` gives the serial run's scores, score for score (both renderers are
    deterministic), and says how its timings were taken."""
    args = ["report", "--quick", SCENES / "flat_mirror.toml", SCENES / "glass_sphere.toml",
            "--sweeps", SCENES / "sweeps" / "ior.toml"]
    env = {"ENVMAP_CACHE": str(groundtruth_cache)}
    rc, _, err = _cli(*args, "--out", tmp_path / "serial", env=env)
    assert rc == 0, err
    rc, _, err = _cli(*args, "--out", tmp_path / "dask", "--workers", "2", env=env)
    assert rc == 0, err
    serial, dask = _scores(tmp_path / "serial"), _scores(tmp_path / "dask")
    assert serial["cases"] and serial["cases"] == dask["cases"]
    assert serial["sweeps"] == dask["sweeps"]
    assert dask["system"]["executor"]["kind"] == "dask" and dask["system"]["executor"]["workers"] == 2
    assert dask["system"]["timings"].startswith("exclusive")
    assert serial["system"]["timings"].startswith("serial")


@pytest.mark.slow
def test05_report_against_an_existing_scheduler(tmp_path, groundtruth_cache):
    """``--scheduler tcp://...`` against ``dask scheduler`` + two ``dask worker`` processes on loopback."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    procs = [subprocess.Popen(dask + ["--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file",
                                      str(file)], cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)]
    try:
        for _ in range(200):
            if file.exists() and file.stat().st_size:
                break
            time.sleep(0.1)
        address = json.loads(file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for _ in range(2):
            procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address,
                                           "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1"],
                                          cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        scenes = [SCENES / "room_offset.toml"]
        cache = {"ENVMAP_CACHE": str(groundtruth_cache)}
        rc, _, err = _cli("report", "--quick", *scenes, "--out", tmp_path / "remote", "--scheduler", address,
                          env=cache)
        assert rc == 0, err
        rc, _, err = _cli("report", "--quick", *scenes, "--out", tmp_path / "serial", env=cache)
        assert rc == 0, err
        remote, serial = _scores(tmp_path / "remote"), _scores(tmp_path / "serial")
        assert remote["cases"] == serial["cases"]
        assert remote["system"]["executor"]["local"] is False
    finally:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.wait(timeout=30)


@pytest.mark.slow
def test06_a_worker_killed_mid_case_is_replaced_and_the_report_completes(tmp_path, groundtruth_cache):
    """plugin_flaky kills its worker process the first time it runs: the case is rescheduled on a new
    worker and scores like per_pixel_eye; plugin_broken kills every worker it runs on: it is reported
    as failed (exit 1) and the rest of the report is written."""
    env = {"ENVMAP_CACHE": str(groundtruth_cache), "ENVMAP_TEST_MARKERS": str(tmp_path)}
    rc, out, err = _cli("report", "--quick", SCENES / "flat_mirror.toml", "--no-sweeps", "--workers", "2",
                        "--method", "per_pixel_eye", "--method", f"{PLUGIN}:FLAKY", "--method", f"{PLUGIN}:BROKEN",
                        "--out", tmp_path / "out", env=env)
    assert (tmp_path / "flaky.died").exists()              # the worker really died once
    assert rc == 1, err
    assert "flat_mirror/plugin_broken" in err and "1 cases failed" in out
    scores = _scores(tmp_path / "out")
    assert scores["cases"][("flat_mirror", "plugin_flaky")] == scores["cases"][("flat_mirror", "per_pixel_eye")]
    assert ("flat_mirror", "plugin_broken") not in scores["cases"]
    assert len(scores["failed"]) == 1 and scores["failed"][0].startswith("flat_mirror/plugin_broken:")
    page = (tmp_path / "out" / "index.html").read_text()
    assert "Failed cases" in page and "plugin_broken" in page


def test07_dask_executor_maps_in_any_order_and_contains_failures():
    with DaskExecutor(workers=2) as executor:
        out = dict(executor.map(_square_or_fail, [(k,) for k in range(6)]))
        assert [out[k] for k in (0, 1, 2, 4, 5)] == [0, 1, 4, 16, 25]
        assert isinstance(out[3], TaskFailure) and out[3].message.startswith("ValueError: three")
        exclusive = [i for i, _ in executor.map(_square_or_fail, [(k,) for k in (5, 4)], exclusive=True)]
        assert exclusive == [0, 1]                            # one at a time, in order
        assert executor.describe()["workers"] == 2


def _square_or_fail(k):
    if k == 3:
        raise ValueError("three")
    return k * k


# ---------------------------------------------------------------------------- methods from outside

@pytest.mark.slow
def test08_a_test_module_method_is_measured_by_report_sweep_and_check(tmp_path, groundtruth_cache):
    """``--method tests.method_plugin:COPY`` (per_pixel_eye under another name): report, sweep and check
    measure it, and its scores equal per_pixel_eye's exactly."""
    env = {"ENVMAP_CACHE": str(groundtruth_cache)}
    rc, _, err = _cli("report", "--quick", SCENES / "flat_mirror.toml", "--no-sweeps", "--method", "per_pixel_eye",
                      "--method", f"{PLUGIN}:COPY", "--out", tmp_path / "report", env=env)
    assert rc == 0, err
    cases = _scores(tmp_path / "report")["cases"]
    assert cases[("flat_mirror", "plugin_copy")] == cases[("flat_mirror", "per_pixel_eye")]
    # a sweep file that names the plug-in method (loaded with --plugin)
    sweep = tmp_path / "copy.toml"
    sweep.write_text(f'''schema = 1
scene = "{(SCENES / 'flat_mirror.toml').as_posix()}"
parameter = "camera.fov"
values = [40.0, 60.0]
methods = ["per_pixel_eye", "plugin_copy"]
[failure]
threshold = 30.0
[quick]
resolution = [32, 32]
''')
    rc, _, err = _cli("sweep", sweep, "--quick", "--plugin", f"{PLUGIN}:COPY", "--out", tmp_path / "sweep", env=env)
    assert rc == 0, err
    rows = json.loads((tmp_path / "sweep" / "sweeps.json").read_text())["sweeps"][0]["rows"]
    by = {}
    for row in rows:
        by.setdefault(row["value"], {})[row["method"]] = row["psnr_masked"]
    assert len(by) == 2 and all(v["plugin_copy"] == v["per_pixel_eye"] for v in by.values())
    # the check: calibrate a baseline with the plug-in, then check against it
    thresholds = tmp_path / "thresholds.toml"
    scene = SCENES / "flat_mirror.toml"
    rc, out, err = _cli("check", scene, "--quick", "--update", "--thresholds", thresholds, "--method",
                        "per_pixel_eye", "--method", f"{PLUGIN}:COPY", env=env)
    assert rc == 0, err
    text = thresholds.read_text()
    assert 'method = "plugin_copy"' in text and 'method = "per_pixel_eye"' in text
    rc, out, err = _cli("check", scene, "--quick", "--thresholds", thresholds, "--method", f"{PLUGIN}:COPY",
                        "--out", tmp_path / "check", env=env)
    assert rc == 0, out + err
    # rows of the table (scene and method columns); with a baseline measured at the check's own view no
    # note names the cases, so read the rows
    assert re.search(r"^flat_mirror\s+plugin_copy\s", out, re.M) and re.search(r"^flat_mirror\s+per_pixel_eye\s", out, re.M)


@pytest.mark.slow
def test09_an_entry_point_method_appears_in_every_command(tmp_path, groundtruth_cache):
    """A small distribution declaring ``[project.entry-points."envmap_compare.methods"]``, pip-installed
    into a fresh virtual environment, shows in ``methods`` and is measured by ``report``."""
    dist = tmp_path / "dist"
    (dist / "myplugin").mkdir(parents=True)
    (dist / "myplugin" / "__init__.py").write_text(
        "from envmap_core.methods import Method, distant_radiance\n"
        "MINE = Method(name='entry_copy', description='per_pixel_eye from an entry point', "
        "radiance=distant_radiance)\n")
    (dist / "pyproject.toml").write_text(
        '[build-system]\nrequires = ["setuptools>=68"]\nbuild-backend = "setuptools.build_meta"\n'
        '[project]\nname = "myplugin"\nversion = "0.1"\n'
        '[project.entry-points."envmap_compare.methods"]\nmine = "myplugin:MINE"\n')
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    python = venv / "bin" / "python"
    installed = subprocess.run([str(python), "-m", "pip", "install", "-q", "--no-deps", "--disable-pip-version-check",
                                str(dist)], capture_output=True, text=True)
    assert installed.returncode == 0, installed.stdout + installed.stderr
    env = {**os.environ, "PYTHONPATH": str(REPO), "ENVMAP_CACHE": str(groundtruth_cache)}
    listed = subprocess.run([str(python), "-m", "compare.cli", "methods", "--json"], cwd=REPO, env=env,
                            capture_output=True, text=True, check=True)
    names = {m["name"]: m for m in json.loads(listed.stdout)}
    assert "entry_copy" in names and names["entry_copy"]["source"] == "myplugin:MINE"
    done = subprocess.run([str(python), "-m", "compare.cli", "report", "--quick", str(SCENES / "flat_mirror.toml"),
                           "--no-sweeps", "--method", "per_pixel_eye", "--method", "entry_copy", "--out",
                           str(tmp_path / "out")], cwd=REPO, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    cases = _scores(tmp_path / "out")["cases"]
    assert cases[("flat_mirror", "entry_copy")] == cases[("flat_mirror", "per_pixel_eye")]


def test10_method_parameters_on_the_command_line(tmp_path):
    rc, _, err = _cli("render", SCENES / "flat_mirror.toml", "--method", f"{PLUGIN}:SCALED", "--param", "gain=9",
                      "-o", tmp_path / "x.png")
    assert rc == 2 and err.count("\n") == 1
    assert "plugin_scaled: gain: 9.0 is out of range (expected float in [0, 4])" in err
    rc, _, err = _cli("render", SCENES / "flat_mirror.toml", "--method", "box_projected", "--param", "steps=3",
                      "-o", tmp_path / "x.png")
    assert rc == 2 and "--param steps: no chosen method declares it" in err
    rc, _, err = _cli("render", SCENES / "flat_mirror.toml", "--method", "tests.nowhere:X", "-o", tmp_path / "x.png")
    assert rc == 2 and "cannot import 'tests.nowhere'" in err and "Traceback" not in err
    rc, out, err = _cli("render", SCENES / "flat_mirror.toml", "--method", f"{PLUGIN}:SCALED", "--param", "gain=0",
                        "-o", tmp_path / "black.exr")
    assert rc == 0, err
    from envmap_core.image_io import read_image
    from envmap_core.render import render
    image = read_image(tmp_path / "black.exr")
    covered = render(load_scene(SCENES / "flat_mirror.toml")).mask
    assert np.all(image[covered] == 0) and np.any(image[~covered] > 0)   # gain 0: black mirror, lit room


def test11_a_timed_path_case_warms_one_pass_of_each_size_then_renders_once(tmp_path):
    """The warm-up renders one pass of each pass size the timed render uses (Mitsuba compiles per pass
    size), not the whole render: at 192 x 192 and 1024 spp, passes of 113 (4M samples // 192^2) and the
    remainder 7, by hand; an untimed case renders once, with no warm-up, and after every timed case.
    The pass sizes sum to the spp."""
    from compare.truth.groundtruth import pass_counts
    assert pass_counts(192, 192, 1024) == (113,) * 9 + (7,) and sum(pass_counts(192, 192, 1024)) == 1024
    assert pass_counts(192, 192, 113) == (113,) and pass_counts(96, 96, 256) == (256,)
    assert pass_counts(4096, 4096, 3) == (1, 1, 1)                    # more pixels than a pass: 1 spp each
    calls = []

    def path(scene, spp, seed):
        calls.append((spp, seed))
        return np.zeros((*scene.camera.resolution[::-1], 3), np.float32)

    def reference(ref, use_cache, cache_dir):
        w, h = ref.scene.camera.resolution
        return np.zeros((h, w, 3), np.float32), np.ones((h, w), bool), {"key": "r", "cached": True}

    scene = selection.resized(load_scene(SCENES / "flat_mirror.toml"), 192)
    assert scene.camera.resolution == (192, 192)
    ref = engine.GridReference(scene, 1)
    renderers = engine.Renderers(cubemap=None, reference=reference, path=path)
    results = engine.run_cases([engine.PathCase("untimed", scene, ref, 16, 6, timed=False),
                                engine.PathCase("timed", scene, ref, 1024, 5)], renderers=renderers)
    assert all(r.ok for r in results), [r.error for r in results]
    assert sorted(calls) == sorted([(16, 6), (113, run.WARMUP_SEED), (7, run.WARMUP_SEED), (1024, 5)])
    assert calls.index((1024, 5)) > max(calls.index((113, run.WARMUP_SEED)), calls.index((7, run.WARMUP_SEED)))
    # the timed case runs before the untimed one listed first: no untimed render warms what it times
    assert calls.index((16, 6)) > calls.index((1024, 5))


def _rough_scene(tmp_path):
    from envmap_core.scene import parse_scene
    data = {"schema": 1,
            "camera": {"resolution": [24, 24], "origin": [0.0, 0.0, 4.0], "target": [0.0, 0.0, 0.0], "fov": 35.0},
            "environment": {"kind": "distant", "procedural": "gradient", "face_size": 32},
            "objects": [{"name": "ball", "shape": "sphere", "tessellation": 16,
                         "material": {"type": "mirror", "roughness": 0.4}}]}
    return parse_scene(data, tmp_path / "rough.toml")


def _flat_reference(reference, use_cache, cache_dir):
    w, h = reference.scene.camera.resolution
    return np.full((h, w, 3), 0.5, np.float32), np.ones((h, w), bool), {"key": "flat", "cached": True}


def test12_prepare_is_timed_apart_the_same_for_every_case_of_a_process(tmp_path):
    """Two timed glossy cases in one process, after an untimed one: each reports the bake (the
    prefiltered chain and the DFG table, which envmap_core caches process-wide) as its own
    ``prepare_s``, of the same size. Independent: the first timed case's prepare, which no
    earlier case of this run could have cached for the later ones. The bug it catches: timing a
    cache hit (the second case's prepare ~0, its bake left in whichever case ran first)."""
    scene = _rough_scene(tmp_path)
    truth = engine.GridReference(scene, 1)          # a stand-in truth (the flat renderer below)
    renderers = engine.Renderers(cubemap=run.default_renderers().cubemap, reference=_flat_reference,
                                 path=run.default_renderers().path)
    cases = [engine.MethodCase("untimed", scene, truth, registry.spec("glossy")),
             engine.MethodCase("first", scene, truth, registry.spec("glossy"), frames=5),
             engine.MethodCase("second", scene, truth, registry.spec("glossy_box"), frames=5)]
    results = {r.case.id: r for r in engine.run_cases(cases, renderers=renderers)}
    assert all(r.ok for r in results.values()), [r.error for r in results.values()]
    first, second = results["first"].timing, results["second"].timing
    assert first["prepare_s"] > 0 and second["prepare_s"] > 0.3 * first["prepare_s"], (first, second)
    assert results["untimed"].timing == {}
    assert set(first) >= {"prepare_s", "cold_s", "warm_s", "setup_s", "seconds", "median_s", "frames"}
