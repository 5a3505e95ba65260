"""Small scenes and sweeps for the tests: one builder each, so no test keeps its own copy of a scene file.

:func:`scene_toml` writes a one-object scene file's text in the shipped files' style (inline material
tables), so a test can still edit it as text (``.replace("face_size", "face_sise")``);
:func:`make_scene` builds a :class:`~envmap_core.scene.Scene` from dicts; :func:`sweep_toml` writes a
sweep file over a base scene (:data:`SWEEP_BASE`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

from envmap_core.scene import Scene, parse_scene

__all__ = ["DISTANT", "BOX", "scene_toml", "make_scene", "SWEEP_BASE", "sweep_toml", "toml_value", "leftovers"]

DISTANT = {"kind": "distant", "procedural": "grid", "face_size": 16}
BOX = {"kind": "box", "procedural": "grid", "half_size": 4.0, "face_size": 16}


def toml_value(value: Any) -> str:
    """``value`` as a TOML value on one line (strings, booleans, numbers, lists, inline tables)."""
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + " }"
    return "[" + ", ".join(toml_value(v) for v in value) + "]"


def _table(values: Mapping[str, Any]) -> str:
    return "".join(f"{key} = {toml_value(value)}\n" for key, value in values.items())


def scene_toml(material: str | Mapping[str, Any] = "mirror", *, resolution: Sequence[int] = (32, 32),
               environment: Mapping[str, Any] = DISTANT, shape: str = "sphere", name: str = "ball",
               description: str | None = None, camera: Mapping[str, Any] | None = None,
               **object_keys: Any) -> str:
    """A scene file with one object: ``shape`` named ``name`` of ``material`` (a type name, or a table
    such as ``{"type": "mirror", "roughness": 0.3}``), under ``environment``, at ``resolution``, the
    camera's other keys from ``camera`` (``origin``, ``target``, ``fov``); ``object_keys`` are the
    object's other keys in order (``tessellation=16, scale=0.5``)."""
    material = {"type": material} if isinstance(material, str) else dict(material)
    head = "schema = 1\n" + (f"description = {toml_value(description)}\n" if description else "")
    obj = {"name": name, "shape": shape, **object_keys, "material": material}
    view = {**(camera or {}), "resolution": list(resolution)}
    return f"{head}[camera]\n{_table(view)}[environment]\n{_table(environment)}[[objects]]\n{_table(obj)}"


def make_scene(tmp_path: Path, objects: Sequence[Mapping[str, Any]], environment: Mapping[str, Any], *,
               resolution: Sequence[int] = (8, 8), camera: Mapping[str, Any] | None = None) -> Scene:
    """A scene from dicts, as if read from ``tmp_path / "scene.toml"`` (relative asset paths resolve there);
    the camera at (0, 0, 3) looking at the origin unless ``camera`` says otherwise."""
    camera = {"resolution": list(resolution), "origin": [0.0, 0.0, 3.0], "target": [0.0, 0.0, 0.0],
              **(camera or {})}
    return parse_scene({"schema": 1, "camera": camera, "environment": dict(environment),
                        "objects": [dict(o) for o in objects]}, tmp_path / "scene.toml")


QUICK = {"points": 3, "resolution": [32, 32]}      # the [quick] table of :func:`sweep_toml`

#: the base scene of :func:`sweep_toml`: a mirror ball in a box room
SWEEP_BASE = scene_toml(environment=BOX, tessellation=16, scale=0.5)


def sweep_toml(values: str = "[0.0, 1.0, 2.0]", *, scene: str = "base.toml",
               description: str = "ball moved off the probe centre",
               methods: Sequence[str] = ("per_pixel_eye", "box_projected"), threshold: float = 30.0,
               quick: Mapping[str, Any] | None = QUICK) -> str:
    """A sweep file moving the ball of ``scene`` along x over ``values`` (TOML text), scored by masked
    PSNR against ``threshold``; ``quick``: its ``[quick]`` table (None: none)."""
    return (f"schema = 1\ndescription = {toml_value(description)}\nscene = {toml_value(scene)}\n"
            f'parameter = "objects[0].position[0]"\nvalues = {values}\nmethods = {toml_value(list(methods))}\n'
            f'[failure]\nmetric = "psnr"\nthreshold = {toml_value(threshold)}\n'
            + ("" if quick is None else f"[quick]\n{_table(quick)}"))


def leftovers(folder: Path, *, recursive: bool = False) -> list[Path]:
    """The hidden files in ``folder`` that are not the stamp of a file kept by content
    (:func:`compare.pages.keep`: ``.<name>.key`` beside ``<name>``): temporary files a writer left."""
    hidden = Path(folder).rglob(".*") if recursive else Path(folder).glob(".*")
    return [p for p in hidden if not (p.name.endswith(".key") and (p.parent / p.name[1:-4]).is_file())]
