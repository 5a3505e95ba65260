"""Fits kept by content, as the references and the cases are: a rerun with nothing changed fits nothing.

An entry is a fit's JSON document (:func:`compare.fit.fit.fit_document`'s or
:func:`compare.fit.texels.texel_document`'s), keyed by the SHA-256 of everything it depends on
(:func:`fit_key`): the kind of fit and its options (steps, rate or smoothness, the held-out orbit),
the scene's digest (:func:`envmap_core.scene.scene_digest`, every file it references) and its display
transform (the scores'), the method as configured, the settings' fields that choose the images and
the truth (width, sub-pixel grid, the rough scenes' path-traced reference), the code that makes and
scores an image (:func:`compare.engine.case_cache.code_digest`: envmap_core, the truth, the engine,
the scoring, the library versions) and the fit's own source (this folder). A change of any is a miss,
never a stale hit.

An entry is ``<key>.json`` in the ``fits/`` folder of the ground-truth cache (beside the case cache's
``cases/``), written atomically; one that is unreadable or names another key is a miss.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from pathlib import Path
from typing import Any

from envmap_core.files import write_text
from envmap_core.methods import MethodSpec
from envmap_core.scene import Scene, scene_digest

from compare.engine import case_cache
from compare.engine.selection import ReportSettings
from compare.scoring import display as display_transform

__all__ = ["FORMAT", "FOLDER", "fit_key", "fit_code_digest", "load", "store"]

FORMAT = 1
FOLDER = "fits"             # inside the ground-truth cache folder


@functools.cache
def fit_code_digest() -> str:
    """Hex SHA-256 of the fit's own source (``compare/fit/*.py``)."""
    digest = hashlib.sha256()
    for path in sorted(Path(__file__).resolve().parent.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def fit_key(kind: str, scene: Scene, method: MethodSpec, settings: ReportSettings, options: dict[str, Any]) -> str:
    """Hex SHA-256 of what a fit of ``kind`` (``"inputs"``, ``"texels"``) of ``method`` on ``scene`` (resized)
    at ``settings`` with ``options`` gives (module docstring)."""
    payload = {"format": FORMAT, "kind": kind, "options": options, "scene": scene_digest(scene),
               "display": display_transform.to_dict(scene.display),
               "method": method.name, "params": [list(p) for p in method.params],
               "settings": {"width": settings.width, "ss": settings.ss, "quick": settings.quick,
                            "reference_spp": settings.reference_spp, "reference_seeds": list(settings.reference_seeds)},
               "code": case_cache.code_digest(), "fit": fit_code_digest()}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


def _path(cache_dir: str | os.PathLike, key: str) -> Path:
    return Path(cache_dir) / FOLDER / f"{key}.json"


def load(cache_dir: str | os.PathLike, key: str) -> dict[str, Any] | None:
    """The document stored under ``key``, or None for a missing or unreadable entry."""
    try:
        entry = json.loads(_path(cache_dir, key).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(entry, dict) or entry.get("key") != key or entry.get("format") != FORMAT \
            or not isinstance(entry.get("document"), dict):
        return None
    return entry["document"]


def store(cache_dir: str | os.PathLike, key: str, document: dict[str, Any]) -> None:
    """Keep ``document`` (JSON-ready) under ``key``; a folder that cannot be written loses the entry, not the run."""
    path = _path(cache_dir, key)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text(path, json.dumps({"format": FORMAT, "key": key, "document": document}, allow_nan=False) + "\n")
    except OSError:
        return
