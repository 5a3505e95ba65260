"""A disk cache of case results: a rerun renders only what changed.

The main job (``envmap-compare report``) keeps what each case gave -- its image, mask, FLIP map,
scores and timing -- so that a rerun with nothing changed renders nothing but reads its cases back,
and a rerun after editing one scene renders that scene's cases only. The check never reads it (a
regression check measures the code as it is), nor does a run with stand-in renderers or
``--no-cache``.

Keys
----
An entry is keyed by the SHA-256 of everything the result depends on (:func:`case_key`):

- the case: its kind and fields (the scene's digest, :func:`envmap_core.scene.scene_digest`, which
  covers every file the scene references, and its display transform, which the digest leaves out;
  the method spec, the Fresnel mode, the sub-pixel grid, the frames; a path case's spp and seed);
- the reference it is scored against: its identity (:attr:`Reference.key <compare.engine.cases.GridReference.key>`:
  kind, grid or spp, seeds, the mask's grid) and the ground-truth cache's key(s), which name the variant;
- :func:`code_digest`: the source of every module that makes or scores an image (``envmap_core``,
  ``compare.truth``, ``compare.engine``, ``compare.scoring``, ``compare.engines`` with the engines' pages
  and their npm lock file), and the versions of the libraries; so a change of code is a miss, never a
  stale hit. Presenters (``compare.report``, ``compare.sweeps``, ``compare.baseline``, templates) are
  not in it: editing a page re-renders nothing;
- for a timed case, the machine and how it was timed (CPU model and count, drjit's thread count,
  exclusive or shared): a time is only reused where it was measured.

Only methods whose hooks all live in ``envmap_core`` or ``compare`` are cached (a user's plug-in is
code the digest does not see: it always renders). An entry is ``<key>.npz`` (the arrays) and
``<key>.json`` (the rest, with the arrays' SHA-256), in the ``cases/`` folder of the ground-truth
cache, written atomically, the arrays first; an entry that is incomplete or altered is a miss. A
result read back has ``timing["cached"] = True`` (and the time it was measured in
``timing["measured"]``), so the page can say which timings were measured in this run.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import io
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import drjit as dr
import numpy as np

from envmap_core.files import write_atomic, write_text
from envmap_core.methods import Method
from envmap_core.scene import scene_digest

from compare.engine.cases import Case, MethodCase, PathCase
from compare.scoring import display as display_transform

__all__ = ["FORMAT", "FOLDER", "case_key", "code_digest", "cacheable", "load", "store"]

FORMAT = 1
FOLDER = "cases"                      # inside the ground-truth cache folder

_PACKAGES = ("envmap_core", "compare/truth", "compare/engine", "compare/scoring", "compare/engines")
_SUFFIXES = (".py", ".js", ".html", ".json")
_SHIPPED = ("envmap_core.", "compare.")
_LIBRARIES = ("mitsuba", "drjit", "numpy", "scikit-image", "flip-evaluator", "scipy")


@functools.cache
def code_digest() -> str:
    """Hex SHA-256 of the source that makes and scores an image (module docstring), and library versions."""
    root = Path(__file__).resolve().parents[2]
    digest = hashlib.sha256()
    for package in _PACKAGES:
        for path in sorted((root / package).rglob("*")):
            if path.suffix in _SUFFIXES and path.is_file() and "node_modules" not in path.parts \
                    and "__pycache__" not in path.parts and path.name != "package.json":
                digest.update(str(path.relative_to(root)).encode())
                digest.update(path.read_bytes())
    for name in _LIBRARIES:
        try:
            digest.update(f"{name}={importlib.metadata.version(name)}".encode())
        except importlib.metadata.PackageNotFoundError:
            digest.update(f"{name}=?".encode())
    return digest.hexdigest()


def _shipped(method: Method) -> bool:
    hooks = [getattr(method, f.name) for f in dataclasses.fields(method)]
    return all(getattr(h, "__module__", "compare.").startswith(_SHIPPED) for h in hooks if callable(h))


def cacheable(case: Case) -> bool:
    """A method case of a shipped method, or a path case (an image case is given, not made)."""
    if isinstance(case, PathCase):
        return True
    return isinstance(case, MethodCase) and _shipped(case.method.method)


def _machine() -> dict[str, Any]:
    return {"cpu": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "threads": dr.thread_count()}


def case_key(case: Case, reference_info: dict, *, exclusive: bool) -> str:
    """Hex SHA-256 of what ``case``'s result depends on (module docstring); ``reference_info`` is the
    reference's info as the engine recorded it (its ground-truth cache ``key``, which names the Mitsuba
    variant too)."""
    fields = {"kind": type(case).__name__, "scene": scene_digest(case.scene),
              "display": display_transform.to_dict(case.scene.display), "flip_map": case.flip_map,
              "reference": list(case.reference.key), "truth": reference_info.get("key")}
    if isinstance(case, MethodCase):
        fields.update(method=case.method.name, params=[list(p) for p in case.method.params], fresnel=case.fresnel,
                      ss=case.ss, frames=case.frames)
    else:
        fields.update(spp=case.spp, seed=case.seed)
    if case.timed:
        fields.update(machine=_machine(), exclusive=exclusive)
    payload = {"format": FORMAT, "case": fields, "code": code_digest()}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


def _folder(cache_dir: str | os.PathLike) -> Path:
    return Path(cache_dir) / FOLDER


def load(cache_dir: str | os.PathLike, key: str) -> dict | None:
    """The stored result of ``key`` (``image``, ``mask``, ``flip``, ``scores``, ``timing``,
    ``nonfinite``, ``nonfinite_reference``), or None for a missing, incomplete or altered entry."""
    folder = _folder(cache_dir)
    try:
        info = json.loads((folder / f"{key}.json").read_text())
        data = (folder / f"{key}.npz").read_bytes()
    except (OSError, ValueError):
        return None
    if not isinstance(info, dict) or info.get("key") != key or info.get("format") != FORMAT \
            or hashlib.sha256(data).hexdigest() != info.get("npz_sha256"):
        return None
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as arrays:
            image, mask = arrays["image"], arrays["mask"]
            flip = arrays["flip"] if "flip" in arrays.files else None
        scores = {name: float(value) for name, value in info["scores"].items()}
        timing = dict(info["timing"])
        nonfinite, nonfinite_reference = int(info["nonfinite"]), int(info["nonfinite_reference"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    if timing:
        timing.update(cached=True, measured=info.get("created"))
    return {"image": image, "mask": mask, "flip": flip, "scores": scores, "timing": timing,
            "nonfinite": nonfinite, "nonfinite_reference": nonfinite_reference}


def store(cache_dir: str | os.PathLike, key: str, result: dict) -> None:
    """Write ``result`` (the engine's plain-data case result) under ``key``: the arrays, then the sidecar.
    A folder that cannot be written loses the entry, not the run (the next run renders again)."""
    folder = _folder(cache_dir)
    arrays = {"image": np.asarray(result["image"], np.float32), "mask": np.asarray(result["mask"], bool)}
    if result.get("flip") is not None:
        arrays["flip"] = np.asarray(result["flip"], np.float32)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    data = buffer.getvalue()
    scores = {name: (str(value) if not np.isfinite(value) else float(value)) for name, value in result["scores"].items()}
    info = {"format": FORMAT, "key": key, "npz_sha256": hashlib.sha256(data).hexdigest(),
            "scores": scores, "timing": result["timing"], "nonfinite": result["nonfinite"],
            "nonfinite_reference": result["nonfinite_reference"], "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    try:
        folder.mkdir(parents=True, exist_ok=True)
        write_atomic(folder / f"{key}.npz", lambda temporary: Path(temporary).write_bytes(data))
        write_text(folder / f"{key}.json", json.dumps(info, sort_keys=True, default=_plain) + "\n")
    except OSError:
        return


def _plain(value):
    """JSON for the numpy scalars a timing may hold."""
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON: {type(value).__name__}")
