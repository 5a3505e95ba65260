"""The benchmark of the cube-map renderer: frame times, scaling and memory, as one JSON-ready dict.

:func:`run_bench` times :class:`~envmap_core.render.Renderer` frames (rasterization, shading,
read-back to numpy; the scene's upload is done once, outside the frames, like a real-time
renderer's) for every method:

- the OpenGL peer's scene (:func:`gl_peer_scene`) at 512^2, against the peer renderer run as a
  subprocess in the same run (interleaved rounds, best round of each side), with a PSNR of our
  image against the peer's on the teapot;
- pixel scaling: the teapot (16 x 16 quads per patch) and a sphere of similar triangle count at
  256^2, 512^2 and 1024^2;
- triangle scaling: spheres of about 1k to 1M triangles at 512^2;
- cold frames (a fresh process with an empty kernel cache: the JIT compiles every kernel) and
  peak memory of a fresh process rendering 1024^2.

Times are medians over warm frames (after one warm-up frame; the frame clock is
:func:`compare.engine.timing.time_frames`, the case engine's), in milliseconds. Beside each
configuration's times, ``launches_per_frame`` counts what one more warm frame launched on the drjit
backend (its kernel history): ``jit`` compiled kernels, ``total`` every launch (memsets of the
frame's opaque scalars, copies, prefix sums and compressions included). Nothing here asserts a
speed: the numbers go into the JSON only.
"""

from __future__ import annotations

import collections
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import drjit as dr
import numpy as np

import envmap_core
from envmap_core import methods as registry
from envmap_core.backend import backend_name
from envmap_core.render import Renderer, render
from envmap_core.scene import Camera, Environment, Mirror, Object, Scene, dump_scene

from compare.engine import timing

__all__ = ["run_bench", "gl_peer_scene", "sphere_scene", "default_gl_peer", "frame_launches", "BENCH_SCHEMA",
           "GL_PEER_ENV"]

BENCH_SCHEMA = 1
GL_PEER_ENV = "ENVMAP_GL_PEER"   # environment variable naming the OpenGL peer gl_peer.py
_ROOT = Path(envmap_core.__file__).resolve().parent.parent    # where envmap_core and compare import from


# --------------------------------------------------------------------------- scenes

def gl_peer_scene(resolution: int = 512, mesh: str = "teapot", tessellation: int = 16) -> Scene:
    """The OpenGL peer's scene as a :class:`Scene`.

    Teapot of ``tessellation`` x ``tessellation`` quads per patch scaled by 0.5 and centred (or
    the unit UV sphere), camera (0, 1, 6) -> (0, 0.5, 0), horizontal fov 40 degrees, the
    procedural gradient cube map of 256 texels (the peer's ``procedural_faces``) at infinity,
    a perfect mirror.
    """
    camera = Camera(origin=(0.0, 1.0, 6.0), target=(0.0, 0.5, 0.0), fov=40.0,
                    resolution=(resolution, resolution))
    environment = Environment(kind="distant", procedural="gradient", face_size=256)
    if mesh == "teapot":
        obj = Object(name="teapot", shape="teapot", material=Mirror(), tessellation=tessellation, scale=0.5)
    else:
        obj = Object(name="sphere", shape="sphere", material=Mirror(), tessellation=tessellation)
    return Scene(camera, environment, (obj,), description=f"gl_peer {mesh}",
                 path=Path(f"bench_{mesh}.toml"))


def sphere_scene(tessellation: int, resolution: int = 512) -> Scene:
    """The peer's camera and cube map with a unit mirror sphere of ``4 n^2 - 4 n`` triangles."""
    return gl_peer_scene(resolution, mesh="sphere", tessellation=tessellation)


def default_gl_peer() -> Path | None:
    """The OpenGL peer named by ``$ENVMAP_GL_PEER``, if that names a file."""
    value = os.environ.get(GL_PEER_ENV)
    path = Path(value) if value else None
    return path if path is not None and path.is_file() else None


# --------------------------------------------------------------------------- timing

def _method_times(renderer, method: str, frames: int, ss: int = 1) -> dict:
    """First-frame and warm median times (ms) of ``frames`` warm frames after one warm-up
    (:func:`compare.engine.timing.time_frames`; the first frame includes the method's prepare when
    the renderer has not prepared it yet).

    Returns ``{"first_ms", "warm_median_ms", "warm_min_ms", "frames", "stages_ms"}``; the
    stages are the medians of :attr:`RenderResult.timings`.
    """
    timed, results = timing.time_frames(lambda: renderer.render(method, ss=ss), frames=frames, warmup=1)
    stages = {name: round(1e3 * float(np.median([r.timings[name] for r in results])), 3)
              for name in ("raster", "shade", "readback")}
    return {"first_ms": round(1e3 * timed.cold_s, 3),
            "warm_median_ms": round(1e3 * timed.median_s, 3),
            "warm_min_ms": round(1e3 * min(timed.warm_s), 3),
            "frames": frames, "stages_ms": stages}


def frame_launches(renderer, method: str, ss: int = 1) -> dict:
    """What one frame of ``renderer.render(method, ss=ss)`` launches on the drjit backend.

    Returns ``{"jit": compiled kernels run, "total": every launch, "by_type": {kind: count}}``
    from drjit's kernel history of that frame (kinds as drjit names them: ``JIT``, ``Memset``,
    ``Memcpy``, ``BlockPrefixReduce``, ``Compress``, ...). The history flag is restored after.
    """
    enabled = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()                      # drops what was recorded before the frame
        renderer.render(method, ss=ss)
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, enabled)
    kinds = collections.Counter(str(entry["type"]).rsplit(".", 1)[-1] for entry in history)
    return {"jit": kinds.get("JIT", 0), "total": len(history), "by_type": dict(sorted(kinds.items()))}


def _methods() -> tuple[str, ...]:
    """Every registered cube-map method (engines render their frames elsewhere: the report times them):
    each is timed beside box_projected."""
    return tuple(m.name for m in registry.methods() if not m.is_engine)


def _config(scene: Scene, frames: int, methods=None) -> dict:
    methods = methods or _methods()
    start = time.perf_counter()
    renderer = Renderer(scene)
    setup = time.perf_counter() - start
    out = {"triangles": renderer.mesh.triangle_count, "resolution": scene.camera.resolution[0],
           "setup_ms": round(1e3 * setup, 3),
           "methods": {m: {**_method_times(renderer, m, frames), "launches_per_frame": frame_launches(renderer, m)}
                       for m in methods}}
    del renderer
    return out


def _slope(x, y) -> float | None:
    """The exponent k of y ~ x^k fitted in log-log space (None with fewer than 2 points)."""
    if len(x) < 2:
        return None
    return round(float(np.polyfit(np.log(x), np.log(y), 1)[0]), 3)


# --------------------------------------------------------------------------- subprocesses

# the fresh process imports envmap_core only (the scene comes as a scene file)
_COLD_SNIPPET = """
import json, sys, time
from envmap_core.render import Renderer
from envmap_core.scene import load_scene
method, scene_file = sys.argv[1], sys.argv[2]
renderer = Renderer(load_scene(scene_file))
result = renderer.render(method)
warm = renderer.render(method)
import drjit as dr
# VmHWM, not ru_maxrss: Linux carries the parent's maximum over into a child's ru_maxrss
peak_kb = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM"))
print(json.dumps({"cold_ms": 1e3 * result.timings["total"], "second_ms": 1e3 * warm.timings["total"],
                  "peak_rss_mb": peak_kb / 1024}))
"""


def _fresh_process(method: str, resolution: int) -> dict:
    """Cold frame time and peak RSS of a new process with an empty kernel cache."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, DRJIT_CACHE_DIR=cache, PYTHONPATH=str(_ROOT) + os.pathsep
                   + os.environ.get("PYTHONPATH", ""))
        scene_file = Path(cache) / "bench_teapot.toml"
        scene_file.write_text(dump_scene(gl_peer_scene(resolution)))
        try:
            done = subprocess.run([sys.executable, "-c", _COLD_SNIPPET, method, str(scene_file)],
                                  capture_output=True, text=True, env=env, timeout=600, cwd=_ROOT)
        except subprocess.TimeoutExpired:
            return {"error": "timed out"}
    if done.returncode != 0:
        return {"error": (done.stderr.strip().splitlines() or ["failed"])[-1]}
    values = json.loads(done.stdout.strip().splitlines()[-1])
    return {k: round(v, 3) for k, v in values.items()}


def _run_gl_peer(path: Path, *, mesh: str, tessellation: int, resolution: int, runs: int,
                 save: Path | None = None) -> dict:
    """The peer's JSON line, or ``{"error": why}``."""
    command = [sys.executable, str(path), "--mesh", mesh, "--tess", str(tessellation), "--res", str(resolution),
               "--cube", "256", "--runs", str(runs)]
    if save is not None:
        command += ["--save", str(save)]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    except (OSError, subprocess.TimeoutExpired) as error:
        return {"error": f"{type(error).__name__}: {error}"}
    if done.returncode != 0:
        lines = done.stderr.strip().splitlines() or ["exit status %d" % done.returncode]
        return {"error": lines[-1][:300]}
    try:
        return json.loads(done.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        return {"error": f"unreadable output: {done.stdout[-200:]!r}"}


def _psnr_against_peer(scene: Scene, peer_image: np.ndarray) -> dict:
    """PSNR (dB, peak 1) of our per_pixel_eye image against the peer's, on pixels both cover."""
    ours = render(scene, method="per_pixel_eye")
    peer_covered = np.any(peer_image != 0, axis=-1)
    # compare fully covered pixels only: the peer does not antialias silhouettes either way,
    # but its rasterization rule may differ from ours by a pixel there
    both = ours.mask & peer_covered & (ours.coverage == 1)
    interior = both.copy()
    interior[1:-1, 1:-1] &= both[:-2, 1:-1] & both[2:, 1:-1] & both[1:-1, :-2] & both[1:-1, 2:]
    diff = ours.image[interior] - peer_image[interior]
    mse = float(np.mean(diff.astype(np.float64) ** 2))
    return {"psnr_db": round(10 * np.log10(1.0 / mse), 2) if mse > 0 else None,
            "max_abs_diff": round(float(np.abs(diff).max()), 5),
            "pixels_compared": int(interior.sum()),
            "coverage_mismatch_pixels": int((ours.mask ^ peer_covered).sum())}


def _drjit_peak_mb() -> float | None:
    watermark = getattr(dr.detail, "malloc_watermark", None)     # not in every drjit build
    if watermark is None:
        return None
    try:
        return round(watermark(dr.JitBackend.LLVM) / 2 ** 20, 1)
    except Exception:
        return None


# --------------------------------------------------------------------------- the benchmark

def run_bench(*, quick: bool = False, gl_peer: str | Path | None = None, frames: int | None = None) -> dict:
    """Run the benchmark; returns the dict that ``envmap-compare bench`` writes as JSON.

    Parameters
    ----------
    quick : bool, keyword-only
        Fewer sizes and frames (256^2 and 512^2; spheres up to 65k triangles; no cold process
        per method).
    gl_peer : path, optional
        The OpenGL peer ``gl_peer.py``; without it (or when it cannot run) the JSON says why.
    frames : int, optional
        Warm frames per measurement (default 7, quick 5; at least 5).
    """
    frames = max(timing.MIN_FRAMES, frames or (timing.MIN_FRAMES if quick else 7))
    resolutions = (256, 512) if quick else (256, 512, 1024)
    tessellations = (16, 32, 64, 128) if quick else (16, 32, 64, 128, 256, 512)
    started = time.perf_counter()
    out = {
        "schema": BENCH_SCHEMA,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpu_count": os.cpu_count(), "drjit": dr.__version__, "backend": backend_name()},
        "settings": {"quick": quick, "warm_frames": frames, "units": "ms"},
    }
    # the peer's scene at 512^2
    scene = gl_peer_scene(512)
    peer_scene = _config(scene, frames)
    out["gl_peer_scene"] = {"description": "teapot 16x16 quads per patch, scale 0.5, camera (0,1,6)->(0,0.5,0), "
                                           "fov 40, procedural gradient cube map 256, mirror, 512^2",
                            **peer_scene}
    out["gl_peer"] = _gl_peer_section(gl_peer, scene, frames, resolutions, rounds=2 if quick else 3)
    # pixel scaling
    pixels = []
    for mesh, tessellation in (("teapot", 16), ("sphere", 64)):
        for resolution in resolutions:
            pixels.append({"mesh": mesh, "tessellation": tessellation,
                           **_config(gl_peer_scene(resolution, mesh, tessellation), frames)})
    out["pixels"] = pixels
    # triangle scaling
    triangles = [{"mesh": "sphere", "tessellation": n, **_config(sphere_scene(n), frames)} for n in tessellations]
    out["triangles"] = triangles
    out["scaling"] = _scaling(pixels, triangles)
    # cold frames and memory of fresh processes
    cold_methods = ("per_pixel_eye",) if quick else _methods()
    out["cold"] = {"note": "first frame of a new process with an empty drjit kernel cache, gl_peer scene 512^2",
                   "methods": {m: _fresh_process(m, 512) for m in cold_methods}}
    big = _fresh_process("per_pixel_eye", 1024 if not quick else 512)
    out["memory"] = {"fresh_process_1024_peak_rss_mb" if not quick else "fresh_process_512_peak_rss_mb":
                     big.get("peak_rss_mb"),
                     "this_process_peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                     "drjit_peak_mb": _drjit_peak_mb(),
                     "note": f"this process ran every configuration, up to {triangles[-1]['triangles']} triangles"}
    out["wall_s"] = round(time.perf_counter() - started, 1)
    return out


def _gl_peer_section(gl_peer, scene: Scene, frames: int, resolutions, rounds: int = 3) -> dict:
    """The peer against our warm frames on its scene, in ``rounds`` interleaved rounds.

    Each round times the peer (its median over ``frames`` runs) and then each of our methods
    (median over ``frames`` frames); the ratio uses the best round of each side, which is the
    most robust figure on a machine shared with other work.
    """
    if gl_peer is None:
        return {"available": False, "error": "gl_peer.py not given (pass --gl-peer PATH or set ENVMAP_GL_PEER)"}
    path = Path(gl_peer)
    if not path.is_file():
        return {"available": False, "error": f"no such file {str(path)!r}"}
    renderer = Renderer(scene)
    peer_rounds, ours_rounds = [], {m: [] for m in _methods()}
    with tempfile.TemporaryDirectory() as folder:
        saved = Path(folder) / "peer.npy"
        for round_ in range(rounds):
            run = _run_gl_peer(path, mesh="teapot", tessellation=16, resolution=512, runs=frames,
                               save=saved if round_ == 0 else None)
            if "error" in run:
                return {"available": False, "error": run["error"]}
            peer_rounds.append(run["median_ms"])
            for method in _methods():
                ours_rounds[method].append(_method_times(renderer, method, frames)["warm_median_ms"])
        image = np.load(saved)
    best_peer = min(peer_rounds)
    best_ours = {m: min(v) for m, v in ours_rounds.items()}
    section = {"available": True, "renderer": run.get("renderer"), "triangles": run.get("triangles"),
               "rounds": rounds, "median_ms_per_round": peer_rounds, "median_ms": best_peer,
               "ours_warm_median_ms_per_round": ours_rounds, "ours_warm_median_ms": best_ours,
               "ratio_ours_to_gl": {m: round(v / best_peer, 3) for m, v in best_ours.items()},
               "image_check": _psnr_against_peer(scene, image)}
    scaling = {}
    for resolution in resolutions:
        run = _run_gl_peer(path, mesh="teapot", tessellation=16, resolution=resolution, runs=frames)
        scaling[str(resolution)] = run.get("median_ms", run.get("error"))
    section["teapot_median_ms_by_resolution"] = scaling
    return section


def _scaling(pixels, triangles) -> dict:
    """Fitted exponents of time ~ pixels^k and time ~ triangles^k per method (1 = linear)."""
    out = {"note": "exponent k of warm time ~ size^k, fitted in log-log space; 1 is linear"}
    for mesh in ("teapot", "sphere"):
        rows = [r for r in pixels if r["mesh"] == mesh]
        out[f"pixels_{mesh}"] = {m: _slope([r["resolution"] ** 2 for r in rows],
                                           [r["methods"][m]["warm_median_ms"] for r in rows]) for m in _methods()}
    out["triangles_sphere_512"] = {m: _slope([r["triangles"] for r in triangles],
                                             [r["methods"][m]["warm_median_ms"] for r in triangles])
                                   for m in _methods()}
    large = [r for r in triangles if r["triangles"] >= 60000]
    out["triangles_sphere_512_above_60k"] = {m: _slope([r["triangles"] for r in large],
                                                       [r["methods"][m]["warm_median_ms"] for r in large])
                                             for m in _methods()}
    return out
