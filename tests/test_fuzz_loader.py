"""Loader fuzzing: mutated scene and sweep files, each rejected with one clear line and exit code 2;
and render fuzzing: mutated scene files of valid types at extreme values, each either refused in one
line or rendered by both renderers with finite pixels.

The mutants are generated deterministically (string-seeded ``random.Random``) from the shipped
scene files (``scenes/*.toml``), the sweeps' base scenes (``scenes/sweeps/base/*.toml``) and the
shipped sweep files (``scenes/sweeps/*.toml``). Each kind of damage makes the file invalid by
construction (the control test checks that the undamaged sources load):

- structural, on the parsed TOML: a typo in a key, a value of the wrong type, a required key or
  table deleted, a huge or non-finite number, a bad path (missing, a folder, not an image,
  garbage bytes, a NUL byte), and for sweeps wrong names and impossible values;
- textual: binary garbage, garbage spliced into the text, UTF-16/UTF-32/Latin-1/cp1252 encodings,
  files truncated mid-token.

Every mutant goes through ``compare.cli.main`` in-process (``scene check FILE`` or ``sweep FILE``),
a handful also through a real subprocess. A clear error is: exit code 2, exactly one stderr line
``envmap-compare: <file>: ...`` that names the damaged key (file-level damage: the file), nothing
on stdout, no traceback, nothing written. ``python3 tests/test_fuzz_loader.py`` prints the counts.

The render fuzzing (:func:`render_mutants`) starts from the same scene sources made tiny (8 x 6
pixels, 8-texel faces, coarse tessellation) and applies one to three edits that keep every type
valid: a number set to an extreme (0, +-1e-300 ... +-1.8e308, the boundaries of the documented
ranges) or multiplied by one, a small integer at its boundary, another material, shape or
environment kind, an added light or a second object. Each goes through ``scene check``; an
accepted file then through ``render`` and ``groundtruth --ss 1 --no-cache`` (``--spp 1`` for rough
mirrors, which the command renders with the path tracer; EXR outputs, read back).
The verdicts: refused (exit 2, one clear line), rendered (both exit 0, nothing on stderr,
finite pixels), or refused by the ground truth in one line (a diffuse ``ks > 0``, which has no
Mitsuba counterpart); anything else (a traceback, another exit code, NaN or Inf pixels) is a
failure. Every accepted scene also renders with sampled (method, Fresnel mode) pairs of the
registry (:func:`method_pairs`: one a scene, turning so that every registered method meets every
mode), each rendered with finite pixels or refused in one line; the counts are printed per method.
``python3 tests/test_fuzz_loader.py --render`` prints the counts of the full run.

Object names the ground truth once could not take (``pane.v2``, ``no/such/file.png``: Mitsuba
reserves ``.`` in its keys) are pinned by fixed mutants and a property over names (test07, test08).
"""

from __future__ import annotations

import copy
import json
import os
import random
import re
import shutil
import subprocess
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

REPO = Path(__file__).resolve().parent.parent
SCENES = REPO / "scenes"
SCENE_SOURCES = sorted(SCENES.glob("*.toml")) + sorted((SCENES / "sweeps" / "base").glob("*.toml"))
SWEEP_SOURCES = sorted((SCENES / "sweeps").glob("*.toml"))

# Every key name the two schemas know: a typo must not land on one of them.
KNOWN_KEYS = {
    "schema", "description", "camera", "environment", "objects", "lights", "origin", "target", "up", "fov",
    "resolution", "near_clip", "sun_direction", "turbidity", "kind", "center", "half_size", "faces", "cross",
    "equirect", "procedural", "face_size", "sky", "type", "ior", "image", "albedo", "ka", "kd", "ks",
    "shininess", "reflection", "refraction", "texture", "diffuse", "name", "shape", "material",
    "tessellation", "path", "position", "rotation", "scale", "direction", "irradiance", "scene", "parameter",
    "relative_to", "label", "values", "methods", "fresnel", "failure", "groundtruth", "render", "quick",
    "start", "stop", "num", "metric", "masked", "threshold", "ss", "points", "geometry", "axis",
}
INTEGER_KEYS = {"resolution", "face_size", "tessellation", "num", "points", "ss", "schema"}
SCENE_REQUIRED = ("schema", "camera", "environment", "objects", "objects[0].name", "objects[0].shape",
                  "objects[0].material", "objects[0].material.type")
SWEEP_REQUIRED = ("schema", "scene", "parameter", "values", "methods", "failure", "failure.threshold",
                  "values.start", "values.stop", "values.num")
ENV_SOURCES = ("faces", "cross", "equirect", "procedural")
HUGE = 10 ** 400                      # an integer TOML allows and no float can hold


@dataclass(frozen=True)
class Mutant:
    kind: str          # "scene" or "sweep"
    name: str          # the file name it is written under
    data: bytes
    key: str | None    # what the error line must name after the file (None: file-level damage)
    damage: str        # what was done, for failure messages
    bug: str | None = None   # the loader bug it once triggered, if any
    folder: str = ""         # where it is written, relative to the workspace (as its source lies under scenes/)


# --------------------------------------------------------------------------- TOML text

def _key(name: str) -> str:
    return name if re.fullmatch(r"[A-Za-z0-9_-]+", name) else json.dumps(name)


def _value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if value != value:
            return "nan"
        if value in (float("inf"), float("-inf")):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)     # JSON escapes are TOML basic-string escapes (\u0000 included)
    if isinstance(value, list):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(type(value))


def to_toml(data: dict) -> str:
    """A TOML document for ``data``: top-level tables as [table], lists of tables as [[table]]."""
    def is_tables(v):
        return isinstance(v, list) and v and all(isinstance(t, dict) for t in v)
    lines = [f"{_key(k)} = {_value(v)}" for k, v in data.items() if not isinstance(v, dict) and not is_tables(v)]
    for k, v in data.items():
        for table in ([v] if isinstance(v, dict) else v if is_tables(v) else []):
            lines += ["", f"[{_key(k)}]" if isinstance(v, dict) else f"[[{_key(k)}]]"]
            lines += [f"{_key(a)} = {_value(b)}" for a, b in table.items()]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- key paths

def _steps(path: str):
    return [int(i) if i else n for n, i in re.findall(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]", path)]


def _join(steps) -> str:
    out = ""
    for s in steps:
        out += f"[{s}]" if isinstance(s, int) else (f".{s}" if out else s)
    return out


def _get(data, path):
    for s in _steps(path):
        data = data[s]
    return data


def _has(data, path) -> bool:
    try:
        _get(data, path)
        return True
    except (KeyError, IndexError, TypeError):
        return False


def _parent(data, path):
    steps = _steps(path)
    return _get(data, _join(steps[:-1])) if len(steps) > 1 else data, steps[-1]


def _leaves(data, prefix=""):
    """Key paths of every value (tables and lists too), depth first."""
    items = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(data, list) else ()
    for k, v in items:
        path = f"{prefix}[{k}]" if isinstance(k, int) else (f"{prefix}.{k}" if prefix else k)
        yield path
        yield from _leaves(v, path)


def _named(path: str) -> str:
    """The key path an error names: trailing list indices dropped (``camera.resolution[0]`` -> ``camera.resolution``)."""
    return re.sub(r"(\[\d+\])+$", "", path)


# --------------------------------------------------------------------------- structural damage

def _typo(rng: random.Random, name: str) -> str:
    for _ in range(50):
        i = rng.randrange(len(name))
        op = rng.choice(("swap", "drop", "add", "case"))
        if op == "swap" and len(name) > 1:
            j = min(i + 1, len(name) - 1) if i < len(name) - 1 else i - 1
            chars = list(name)
            chars[i], chars[j] = chars[j], chars[i]
            new = "".join(chars)
        elif op == "drop" and len(name) > 1:
            new = name[:i] + name[i + 1:]
        elif op == "case":
            new = name[:i] + name[i].swapcase() + name[i + 1:]
        else:
            new = name[:i] + rng.choice("aeiosx_") + name[i:]
        if new != name and new not in KNOWN_KEYS:
            return new
    return name + "_x"


def _wrong_type(value):
    if isinstance(value, str):
        return True
    if isinstance(value, bool):
        return "yes"
    return "not a " + type(value).__name__


def _structural(kind: str, data: dict, rng: random.Random, file_name: str) -> list[tuple[dict, str | None, str]]:
    """(damaged data, expected key, what was done) for one source."""
    out = []
    paths = [p for p in _leaves(data) if not p.endswith("]") or not isinstance(_get(data, p), (int, float))]
    named = [p for p in _leaves(data) if not p.endswith("]")]
    # typos in key names, at every depth
    for path in rng.sample(named, min(5, len(named))):
        damaged = copy.deepcopy(data)
        parent, last = _parent(damaged, path)
        new = _typo(rng, last)
        parent[new] = parent.pop(last)
        steps = _steps(path)
        expect = _join(steps[:-1] + [new]) if len(steps) == 1 else _named(_join(steps[:-1]))
        out.append((damaged, expect, f"typo {path} -> {new}"))
    # wrong types
    for path in rng.sample(paths, min(5, len(paths))):
        damaged = copy.deepcopy(data)
        parent, last = _parent(damaged, path)
        parent[last] = _wrong_type(parent[last])
        out.append((damaged, _named(path), f"wrong type at {path}"))
    # required keys and tables deleted
    required = [p for p in (SCENE_REQUIRED if kind == "scene" else SWEEP_REQUIRED) if _has(data, p)]
    for path in required:
        damaged = copy.deepcopy(data)
        parent, last = _parent(damaged, path)
        del parent[last]
        steps = _steps(path)
        out.append((damaged, _named(_join(steps[:-1])) or path, f"deleted {path}"))
    # huge and non-finite numbers
    numbers = [p for p in _leaves(data) if isinstance(_get(data, p), (int, float))
               and not isinstance(_get(data, p), bool)]
    for path in rng.sample(numbers, min(4, len(numbers))):
        damaged = copy.deepcopy(data)
        parent, last = _parent(damaged, path)
        leaf = _steps(_named(path))[-1]
        choices = [float("inf"), float("-inf"), float("nan")]
        if leaf in INTEGER_KEYS or kind == "sweep":
            choices += [10 ** 19 if leaf in INTEGER_KEYS else float("inf"), HUGE, -HUGE]
        parent[last] = rng.choice(choices)
        out.append((damaged, _named(path), f"{parent[last]!r:.12} at {path}"))
    out += (_scene_paths if kind == "scene" else _sweep_values)(data, rng, file_name)
    return out


BAD_FILES = ("missing.exr", "no/such/folder/env.exr", ".", "assets", "garbage.png", "garbage.exr",
             "notes.txt", "", "../nowhere.hdr", "sky.hdr")


def _scene_paths(data: dict, rng: random.Random, file_name: str):
    out = []
    for bad in rng.sample(BAD_FILES + (file_name,), 5):
        damaged = copy.deepcopy(data)
        env = damaged["environment"]
        for key in ENV_SOURCES + ("sky",):
            env.pop(key, None)
        env["equirect"] = bad
        out.append((damaged, "environment.equirect", f"environment.equirect = {bad!r}"))
    damaged = copy.deepcopy(data)
    for key in ENV_SOURCES + ("sky",):
        damaged["environment"].pop(key, None)
    damaged["environment"]["faces"] = rng.choice(("nowhere_{face}.png", "assets/{face}/missing.png", "room.png"))
    out.append((damaged, "environment.faces", f"faces = {damaged['environment']['faces']!r}"))
    damaged = copy.deepcopy(data)
    damaged["objects"][0]["material"] = {"type": "texture", "image": rng.choice(BAD_FILES[:7])}
    out.append((damaged, "objects[0].material.image", "texture image missing"))
    damaged = copy.deepcopy(data)
    damaged["objects"][0].pop("tessellation", None)
    damaged["objects"][0].update(shape="mesh", path=rng.choice(("missing.obj", ".", "no/such.obj")))
    out.append((damaged, "objects[0].path", f"mesh path {damaged['objects'][0]['path']!r}"))
    return out


def _sweep_values(data: dict, rng: random.Random, file_name: str):
    out = []

    def damaged_with(key, value, expect, what):
        damaged = copy.deepcopy(data)
        if value is None:
            damaged.pop(key, None)
        else:
            damaged[key] = value
        out.append((damaged, expect, what))

    for bad in rng.sample(("missing.toml", "base", ".", file_name, "garbage.toml", "", "../../nowhere.toml",
                           "notes.txt", "nul\x00.toml"), 4):
        damaged_with("scene", bad, "scene", f"scene = {bad!r}")
    method = data["methods"][0]
    if isinstance(method, dict):         # a method table with parameters: the typo goes in its name
        damaged_with("methods", [{**method, "name": method["name"][:-1]}], "methods[0].name", "method typo")
    else:
        damaged_with("methods", [method[:-1]], "methods[0]", "method typo")
    damaged_with("methods", [method, method], "methods", "repeated method")
    damaged_with("methods", [], "methods", "no methods")
    damaged_with("parameter", "objects[7].position[0]", "parameter", "parameter not in the scene")
    damaged_with("parameter", "objects[0].name", "parameter", "parameter not a number")
    damaged_with("parameter", "objects[0]..position", "parameter", "malformed key path")
    damaged_with("values", [], "values", "no values")
    damaged_with("values", [1.0, 0.5, 2.0], "values", "values not monotonic")
    damaged_with("values", {"start": 0, "stop": 1, "num": 0}, "values.num", "num 0")
    damaged_with("values", {"start": 0, "stop": 1, "num": 5, "scale": "log"}, "values", "log range from 0")
    damaged_with("values", {"start": 0, "stop": 1, "num": 5, "scale": "cubic"}, "values.scale", "unknown scale")
    damaged_with("values", {"start": 0, "stop": 1}, "values", "range without num")
    damaged_with("fresnel", ["exact", "fresnell"], "fresnel", "fresnel typo")
    damaged_with("failure", {"metric": "pnsr", "threshold": 30}, "failure.metric", "metric typo")
    damaged_with("failure", {"metric": "ssim", "threshold": 5}, "failure.threshold", "ssim threshold 5")
    damaged_with("relative_to", "objects[0].name", "relative_to", "relative_to a string")
    damaged_with("groundtruth", {"scene": "every"}, "groundtruth.scene", "groundtruth.scene typo")
    damaged_with("render", {"resolution": [0, 64]}, "render.resolution", "resolution 0")
    damaged_with("quick", {"points": 0}, "quick.points", "quick.points 0")
    return out


# --------------------------------------------------------------------------- textual damage

def _textual(text: str, rng: random.Random) -> list[tuple[bytes, str]]:
    raw = text.encode("utf-8")
    out = [(bytes(rng.randrange(256) for _ in range(rng.randrange(16, 256))), "binary garbage"),
           (b"\x00" * 64, "NUL bytes"),
           (raw[:len(raw) // 2] + b"\xff\xfe\x00\x80" + raw[len(raw) // 2:], "garbage spliced in"),
           (b"\x89PNG\r\n\x1a\n" + raw, "a PNG signature in front"),
           (text.encode("utf-16"), "UTF-16 with BOM"),
           (text.encode("utf-16-le"), "UTF-16-LE without BOM"),
           (text.encode("utf-32"), "UTF-32"),
           (("# café au lait\n" + text).encode("latin-1"), "Latin-1 comment"),
           (("# 5 € per texel\n" + text).encode("cp1252"), "cp1252 comment"),
           (b"", "empty file")]
    # truncated mid-token: after an '=', inside a [table] header, inside a quoted string
    lines = text.splitlines(keepends=True)
    starts = [sum(len(line) for line in lines[:i]) for i in range(len(lines))]
    assignments = [s + line.index("=") + 1 for s, line in zip(starts, lines) if "=" in line and not line.startswith("#")]
    headers = [s + 2 for s, line in zip(starts, lines) if line.startswith("[")]
    quotes = [s + line.index('"') + 2 for s, line in zip(starts, lines)
              if line.count('"') >= 2 and not line.startswith("#") and line.index('"') + 2 < line.rindex('"')]
    for cuts, what in ((assignments, "truncated after '='"), (headers, "truncated in a [table] header"),
                       (quotes, "truncated inside a string")):
        if cuts:
            out.append((text[:rng.choice(cuts)].encode("utf-8"), what))
    return out


# --------------------------------------------------------------------------- the corpus

def _bug_triggers(data: dict) -> list[tuple[dict, str, str, str]]:
    """(damaged data, expected key, what, bug): inputs that crashed the scene loader once (now fixed)."""
    out = []
    damaged = copy.deepcopy(data)
    for key in ENV_SOURCES + ("sky",):
        damaged["environment"].pop(key, None)
    damaged["environment"]["equirect"] = "sky\x00.exr"
    out.append((damaged, "environment.equirect", "NUL byte in the equirect path", "nul_in_path"))
    damaged = copy.deepcopy(data)
    damaged["objects"][0].pop("tessellation", None)
    damaged["objects"][0].update(shape="mesh", path="teapot\x00.obj")
    out.append((damaged, "objects[0].path", "NUL byte in the mesh path", "nul_in_path"))
    damaged = copy.deepcopy(data)
    damaged.setdefault("camera", {})["fov"] = HUGE
    out.append((damaged, "camera.fov", "fov = 10**400", "huge_int"))
    damaged = copy.deepcopy(data)
    damaged["objects"][0]["position"] = [0, HUGE, 0]
    out.append((damaged, "objects[0].position", "position[1] = 10**400", "huge_int"))
    return out


def mutants() -> list[Mutant]:
    """Every mutant, in a fixed order."""
    out = []
    for kind, sources in (("scene", SCENE_SOURCES), ("sweep", SWEEP_SOURCES)):
        for source in sources:
            text = source.read_text(encoding="utf-8")
            data = tomllib.loads(text)
            stem = f"{'base_' if source.parent.name == 'base' else ''}{source.stem}"
            folder = source.parent.relative_to(SCENES).as_posix().replace(".", "")
            rng = random.Random(f"fuzz/{kind}/{stem}")
            for i, (damaged, key, what) in enumerate(_structural(kind, data, rng, f"{stem}_{kind}.toml")):
                out.append(Mutant(kind, f"{stem}-s{i:02d}.toml", to_toml(damaged).encode("utf-8"), key, what,
                                  folder=folder))
            for i, (raw, what) in enumerate(_textual(text, rng)):
                out.append(Mutant(kind, f"{stem}-t{i:02d}.toml", raw, None, what, folder=folder))
            if kind == "scene":
                for i, (damaged, key, what, bug) in enumerate(_bug_triggers(data)):
                    out.append(Mutant(kind, f"{stem}-b{i:02d}.toml", to_toml(damaged).encode("utf-8"), key, what, bug,
                                      folder))
    return out


MUTANTS = mutants()
def make_workspace(folder: Path) -> Path:
    """A folder laid out like ``scenes/`` (assets linked, scene and sweep files copied), plus junk files."""
    folder.mkdir(parents=True, exist_ok=True)
    if (SCENES / "assets").is_dir():
        os.symlink(SCENES / "assets", folder / "assets")
    (folder / "sweeps" / "base").mkdir(parents=True)
    for source in SCENE_SOURCES + SWEEP_SOURCES:
        shutil.copy(source, folder / source.relative_to(SCENES))
    junk = random.Random("fuzz/junk")
    for sub in (folder, folder / "sweeps", folder / "sweeps" / "base"):
        for name in ("garbage.png", "garbage.exr", "garbage.toml"):
            (sub / name).write_bytes(bytes(junk.randrange(256) for _ in range(300)))
        (sub / "notes.txt").write_text("not an image\n")
    for kind, sources in (("scene", SCENE_SOURCES), ("sweep", SWEEP_SOURCES)):   # a file's own name
        for source in sources:
            stem = f"{'base_' if source.parent.name == 'base' else ''}{source.stem}"
            shutil.copy(source, folder / source.parent.relative_to(SCENES) / f"{stem}_{kind}.toml")
    return folder


def _snapshot(folder: Path) -> dict:
    return {p: p.stat().st_size for p in folder.rglob("*")}


def argv(mutant: Mutant, path: Path, out: Path) -> list[str]:
    if mutant.kind == "scene":
        return ["scene", "check", str(path)]
    return ["sweep", str(path), "--out", str(out)]


def judge(mutant: Mutant, rc, stdout: str, stderr: str) -> str | None:
    """None for a clear error, else what is wrong."""
    lines = stderr.splitlines()
    if rc != 2:
        return f"exit code {rc}"
    if "Traceback" in stderr or len(lines) != 1:
        return f"{len(lines)} stderr lines: {stderr[:300]!r}"
    if stdout:
        return f"stdout not empty: {stdout[:200]!r}"
    prefix = f"envmap-compare: {mutant.name}: "
    if not lines[0].startswith(prefix):
        return f"does not start with {prefix!r}: {lines[0]!r}"
    if mutant.key is not None and mutant.key not in lines[0][len(prefix):]:
        return f"does not name {mutant.key!r}: {lines[0]!r}"
    return None


@dataclass
class Tally:
    tried: int = 0
    clear: int = 0
    unclear: int = 0
    crashes: int = 0

    def line(self) -> str:
        return (f"loader fuzzing: {self.tried} inputs tried, {self.clear} clear errors, "
                f"{self.unclear} unclear errors, {self.crashes} crashes")


WOULD_RENDER = "a mutant sweep file was accepted and would have rendered"


def run_in_process(mutants_, folder: Path, capsys, monkeypatch) -> tuple[Tally, list[str]]:
    """Each mutant through ``compare.cli.main``; a sweep that validates would never render (guarded)."""
    from compare import cli, engine
    def no_render(*args, **kwargs):
        raise AssertionError(WOULD_RENDER)
    monkeypatch.setattr(engine, "run_parts", no_render)        # the sweep command runs its cases on the engine
    monkeypatch.setattr(engine, "run_cases", no_render)
    tally, problems = Tally(), []
    before = _snapshot(folder)
    for mutant in mutants_:
        path, out = folder / mutant.folder / mutant.name, folder / f"out-{mutant.name}"
        path.write_bytes(mutant.data)
        capsys.readouterr()
        tally.tried += 1
        try:
            rc = cli.main(argv(mutant, path, out))
        except BaseException as error:   # noqa: BLE001 - a crash is what is being counted
            tally.crashes += 1
            problems.append(f"{mutant.name} ({mutant.damage}): crash {type(error).__name__}: {error}")
            continue
        finally:
            path.unlink()
        captured = capsys.readouterr()
        problem = judge(mutant, rc, captured.out, captured.err)
        if problem is None and out.exists():
            problem = "wrote its output folder"
        if problem is None:
            tally.clear += 1
        else:
            tally.unclear += 1
            problems.append(f"{mutant.name} ({mutant.damage}): {problem}")
    if _snapshot(folder) != before:
        problems.append("files were written beside the mutants")
    return tally, problems


# --------------------------------------------------------------------------- render fuzzing: valid types, extreme values

EXTREMES = (0.0, -0.0, 1e-300, -1e-300, 1e-45, -1e-40, 1e-38, 1e-20, -1e-13, 1e-12, 1e-9, -1e-7, 1e-6, 1e-3, 0.5,
            0.999, -1.0, 2.0, 179.999, 1e3, -1e6, 1e9, -1e9, 1.000001e9, 1e12, -1e20, 3e38, 3.4e38, -3.5e38,
            1e100, 1e300, -1.7976931348623157e308)
FACTORS = (1e-300, 1e-30, 1e-9, 1e-6, 1e6, 1e9, 1e30, 1e300, -1.0)
SMALL_INTEGERS = {"resolution": (1, 2, 3, 8), "face_size": (1, 2, 3, 5, 8), "tessellation": (1, 2, 3, 4)}
TINY_TESSELLATION = {"sphere": 6, "plane": 1, "teapot": 2}
MATERIALS = ("mirror", "glass", "texture", "diffuse", "mix")


def _tiny(data: dict) -> dict:
    """The scene at 8 x 6 pixels, 8-texel faces, coarse tessellation: renders in milliseconds."""
    data = copy.deepcopy(data)
    data.setdefault("camera", {})["resolution"] = [8, 6]
    env = data["environment"]
    env["face_size"] = 8
    if "sky" in env or env.get("procedural") == "sky":
        env.setdefault("sky", {})["resolution"] = [16, 8]
    for obj in data["objects"]:
        if obj["shape"] in TINY_TESSELLATION:
            obj["tessellation"] = TINY_TESSELLATION[obj["shape"]]
    return data


def _extreme_number(rng: random.Random, current):
    if rng.random() < 0.3 and isinstance(current, (int, float)):
        return float(current) * rng.choice(FACTORS)
    return rng.choice(EXTREMES)


def _random_material(rng: random.Random, assets: str) -> dict:
    kind = rng.choice(MATERIALS)
    if kind == "glass":
        return {"type": "glass", "ior": rng.choice((1.0, 1.5, 1e-3, 0.5, 2.4, 1e3, 1.0000001))}
    if kind == "texture":
        return {"type": "texture", "image": f"{assets}/logo.png"}
    if kind == "diffuse":
        return {"type": "diffuse", "albedo": rng.choice((0.0, 1.0, [1.0, 0.0, 1e-30], 0.5)),
                "ka": rng.choice((0.0, 1.0, 0.3)), "kd": rng.choice((0.0, 1.0)),
                "ks": rng.choice((0.0, 0.0, 0.0, 0.5)), "shininess": rng.choice((1e-300, 1.0, 1e6))}
    if kind == "mix":
        weights = [rng.choice((0.0, 0.25, 1.0, 1e-9)) for _ in MIX_NAMES]
        if not sum(weights):
            weights[0] = 1.0
        total = sum(weights)
        mix = {"type": "mix", **{name: w / total for name, w in zip(MIX_NAMES, weights)}}
        mix[MIX_NAMES[-1]] = 1.0 - sum(mix[name] for name in MIX_NAMES[:-1])   # sums to 1 exactly
        if mix["texture"] > 0:
            mix["image"] = f"{assets}/logo.png"
        return mix
    return {"type": "mirror", "roughness": rng.choice((0.0, 0.0, 1e-300, 1e-6, 0.3, 1.0))}


MIX_NAMES = ("reflection", "refraction", "texture", "diffuse")


def _render_edit(data: dict, rng: random.Random, assets: str) -> str:
    """One edit in place that keeps every type valid; returns what was done."""
    choice = rng.random()
    objects = data["objects"]
    i = rng.randrange(len(objects))
    if choice < 0.62:                              # a number: an extreme value, or scaled by one
        numbers = [p for p in _leaves(data) if isinstance(_get(data, p), (int, float))
                   and not isinstance(_get(data, p), bool) and _steps(p)[0] != "schema"]
        path = rng.choice(numbers)
        parent, last = _parent(data, path)
        leaf = [step for step in _steps(path) if isinstance(step, str)][-1]
        if leaf in SMALL_INTEGERS:
            parent[last] = rng.choice(SMALL_INTEGERS[leaf])
        else:
            parent[last] = _extreme_number(rng, parent[last])
        return f"{path} = {parent[last]!r}"
    if choice < 0.74:                              # another material
        objects[i]["material"] = _random_material(rng, assets)
        return f"objects[{i}].material = {objects[i]['material']}"
    if choice < 0.82:                              # another shape
        shape = rng.choice(("sphere", "plane", "box", "teapot"))
        objects[i]["shape"] = shape
        objects[i].pop("tessellation", None)
        if shape in TINY_TESSELLATION:
            objects[i]["tessellation"] = TINY_TESSELLATION[shape]
        return f"objects[{i}].shape = {shape!r}"
    if choice < 0.88:                              # the other environment kind
        env = data["environment"]
        env["kind"] = "distant" if env.get("kind", "box") == "box" else "box"
        return f"environment.kind = {env['kind']!r}"
    if choice < 0.94:                              # a light, and a diffuse surface to use it
        objects[i]["material"] = {"type": "diffuse", "albedo": 0.8, "ka": 0.1}
        data.setdefault("lights", []).append({"direction": [_extreme_number(rng, 1.0), -1.0, 0.5],
                                              "irradiance": rng.choice((1.0, 1e20, 1e-30, 0.0))})
        return f"light at objects[{i}]: {data['lights'][-1]}"
    twin = copy.deepcopy(objects[i])              # a second object, somewhere else
    twin["name"] = f"{twin['name']}_twin{len(objects)}"
    twin["position"] = [_extreme_number(rng, 1.0), 0.0, 0.0]
    objects.append(twin)
    return f"objects[{len(objects) - 1}] = copy at {twin['position']}"


@dataclass(frozen=True)
class RenderMutant:
    name: str
    data: bytes
    damage: str
    folder: str = ""


RENDER_MUTANTS_TOTAL = 1000                                            # at least, spread over the sources
RENDER_MUTANTS_PER_SOURCE = -(-RENDER_MUTANTS_TOTAL // len(SCENE_SOURCES))   # ceiling


def render_mutants(per_source: int = RENDER_MUTANTS_PER_SOURCE) -> list[RenderMutant]:
    """``per_source`` mutants of each scene source, in a fixed order (string-seeded generators)."""
    out = []
    for source in SCENE_SOURCES:
        stem = f"{'base_' if source.parent.name == 'base' else ''}{source.stem}"
        folder = source.parent.relative_to(SCENES).as_posix().replace(".", "")
        assets = "/".join([".."] * len(Path(folder).parts) + ["assets"]) if folder else "assets"
        base = _tiny(tomllib.loads(source.read_text(encoding="utf-8")))
        for k in range(per_source):
            rng = random.Random(f"fuzz/render/{stem}/{k}")
            data = copy.deepcopy(base)
            done = [_render_edit(data, rng, assets) for _ in range(rng.choice((1, 1, 2, 3)))]
            out.append(RenderMutant(f"{stem}-r{k:03d}.toml", to_toml(data).encode("utf-8"), "; ".join(done), folder))
    return out


@dataclass
class RenderTally:
    tried: int = 0
    refused: int = 0            # by scene check, in one clear line
    rendered: int = 0           # by both renderers, finite pixels
    refused_by_groundtruth: int = 0
    failures: int = 0
    # every accepted scene through ``render --method M`` for every registered M (one Fresnel mode each)
    method_rendered: dict = field(default_factory=dict)     # method -> scenes rendered, finite pixels
    method_refused: dict = field(default_factory=dict)      # method -> scenes refused in one line
    pairs: set = field(default_factory=set)                 # (method, fresnel) tried: rendered or refused in one line

    def method_lines(self) -> list[str]:
        names = sorted(set(self.method_rendered) | set(self.method_refused))
        return [f"  {name}: {self.method_rendered.get(name, 0)} rendered, {self.method_refused.get(name, 0)} "
                f"refused in one line" for name in names]

    def line(self) -> str:
        return (f"render fuzzing: {self.tried} scene files, {self.refused} refused in one line, {self.rendered} "
                f"rendered by both renderers with finite pixels, {self.refused_by_groundtruth} refused by the "
                f"ground truth in one line (diffuse ks > 0), {self.failures} failures")


def _clear_refusal(name: str, rc, stdout: str, stderr: str) -> str | None:
    """None for exit 2 with exactly one line ``envmap-compare: <name>: ...`` on stderr and nothing else."""
    lines = stderr.splitlines()
    if rc != 2 or len(lines) != 1 or "Traceback" in stderr or stdout:
        return f"exit code {rc}, stdout {stdout[:200]!r}, stderr {stderr[:600]!r}"
    if not lines[0].startswith(f"envmap-compare: {name}: "):
        return f"the line does not name the file: {lines[0]!r}"
    return None


def run_render_fuzz(mutants_, folder: Path, capsys, monkeypatch) -> tuple[RenderTally, list[str]]:
    """Each mutant through ``compare.cli.main``: scene check, then render and groundtruth (ss 1)."""
    import functools

    from compare import cli
    from envmap_core.image_io import read_image

    # the same parser for every call (argparse builds it in 40 ms; parsing does not change it)
    monkeypatch.setattr(cli, "build_parser", functools.cache(cli.build_parser))
    tally, problems = RenderTally(), []

    def call(arguments):
        capsys.readouterr()
        try:
            rc = cli.main(arguments)
        except BaseException as error:   # noqa: BLE001 - a crash is what is being counted
            captured = capsys.readouterr()
            return f"crash {type(error).__name__}: {error}", captured.out, captured.err
        captured = capsys.readouterr()
        return rc, captured.out, captured.err

    for mutant in mutants_:
        path = folder / mutant.folder / mutant.name
        path.write_bytes(mutant.data)
        tally.tried += 1
        try:
            rc, out, err = call(["scene", "check", str(path)])
            if rc == 0:
                problem = _render_both(call, path, folder / f"{path.stem}", read_image, tally)
            else:
                problem = _clear_refusal(mutant.name, rc, out, err)
                tally.refused += problem is None
        finally:
            path.unlink()
        if problem is not None:
            tally.failures += 1
            problems.append(f"{mutant.folder}/{mutant.name} ({mutant.damage}): {problem}")
    return tally, problems


def _render_both(call, path: Path, stem: Path, read_image, tally: RenderTally) -> str | None:
    cube, truth = stem.with_suffix(".cube.exr"), stem.with_suffix(".truth.exr")
    try:
        rc, out, err = call(["render", str(path), "-o", str(cube)])
        if rc != 0 or err:
            return f"render: exit code {rc}, stderr {err[:600]!r}"
        if not np.isfinite(read_image(cube)).all():
            return "render: NaN or Inf pixels"
        # a rough mirror has no deterministic truth: the CLI picks the path tracer, which takes --spp
        from compare.engine.selection import has_rough_surfaces
        from envmap_core.scene import load_scene
        quality = ["--spp", "1"] if has_rough_surfaces(load_scene(path)) else ["--ss", "1"]
        rc, out, err = call(["groundtruth", str(path), *quality, "--no-cache", "-o", str(truth)])
        if rc == 2 and ".ks: the ground truth has no exact Mitsuba counterpart" in err and _clear_refusal(path.name, rc, out, err) is None:
            problem = _every_method(call, path, cube, read_image, tally)
            tally.refused_by_groundtruth += problem is None
            return problem
        if rc != 0 or err:
            return f"groundtruth: exit code {rc}, stderr {err[:600]!r}"
        if not np.isfinite(read_image(truth)).all():
            return "groundtruth: NaN or Inf pixels"
        problem = _every_method(call, path, cube, read_image, tally)
        tally.rendered += problem is None
        return problem
    finally:
        cube.unlink(missing_ok=True)
        truth.unlink(missing_ok=True)


# Parameters that keep the heavy methods at the fuzz scenes' size (8-texel faces): the probes at
# 8 texels, a 2-level prefiltered chain (the default 5 levels need 16-texel faces and are refused).
FUZZ_PARAMS = {"distance_map": ("face_size=8",), "glossy": ("levels=2", "samples=16"),
               "glossy_box": ("levels=2", "samples=16")}


METHODS_PER_SCENE = 1      # the full product (every method on every scene) takes ~0.25 s more per method and scene


def fuzz_pairs() -> list[tuple[str, str]]:
    """Every (method, Fresnel mode) pair the fuzzing must try: each cube-map method in every mode, each
    engine once (it weighs its own Fresnel: the mode changes nothing there)."""
    from envmap_core import methods
    from envmap_core.shading import FRESNEL_MODES
    names = methods.names()
    return [(name, mode) for mode in FRESNEL_MODES for name in names if not methods.get(name).is_engine] + \
        [(name, "exact") for name in names if methods.get(name).is_engine]


def method_pairs(turn: int, per_scene: int = METHODS_PER_SCENE) -> list[tuple[str, str]]:
    """The (method, Fresnel mode) pairs the ``turn``-th accepted scene renders with: pair
    p = turn * per_scene + i is :func:`fuzz_pairs` [p mod P], so ``P / per_scene`` accepted scenes try
    them all."""
    pairs = fuzz_pairs()
    return [pairs[p % len(pairs)] for p in range(turn * per_scene, (turn + 1) * per_scene)]


def _every_method(call, path: Path, cube: Path, read_image, tally: RenderTally) -> str | None:
    """``render --method M --fresnel F`` of an accepted scene for its pairs of :func:`method_pairs`.

    A method either renders (exit 0, nothing on stderr, finite pixels) or refuses in one line
    naming the file or the method (exit 2); anything else is the problem returned.
    """
    from envmap_core import methods
    turn = tally.rendered + tally.refused_by_groundtruth
    for method, fresnel in method_pairs(turn):
        family = methods.get(method).family          # glossy_box shares glossy's bake and its messages
        params = [arg for value in FUZZ_PARAMS.get(method, ()) for arg in ("--param", f"{method}.{value}")]
        rc, out, err = call(["render", str(path), "--method", method, "--fresnel", fresnel, *params,
                             "-o", str(cube)])
        if rc == 0 and not err:
            if not np.isfinite(read_image(cube)).all():
                return f"render --method {method} --fresnel {fresnel}: NaN or Inf pixels"
            tally.method_rendered[method] = tally.method_rendered.get(method, 0) + 1
            tally.pairs.add((method, fresnel))
            continue
        lines = err.splitlines()
        if rc == 2 and len(lines) == 1 and not out and "Traceback" not in err and \
                lines[0].startswith(tuple(f"envmap-compare: {who}: " for who in (path.name, method, family))):
            tally.method_refused[method] = tally.method_refused.get(method, 0) + 1
            tally.pairs.add((method, fresnel))
            continue
        return f"render --method {method} --fresnel {fresnel}: exit code {rc}, stderr {err[:600]!r}"
    return None


# --------------------------------------------------------------------------- tests

def test01_corpus_is_large_deterministic_and_its_sources_load(tmp_path):
    from compare.sweeps.sweep import load_sweep
    from envmap_core.scene import load_scene
    assert len(MUTANTS) >= 200
    assert [m.data for m in mutants()] == [m.data for m in MUTANTS]       # no hidden randomness
    assert len({m.name for m in MUTANTS}) == len(MUTANTS)
    folder = make_workspace(tmp_path / "fuzz")
    for source in SCENE_SOURCES:   # the undamaged sources are valid where the mutants are written
        load_scene(folder / source.relative_to(SCENES))
    for source in SWEEP_SOURCES:
        load_sweep(folder / source.relative_to(SCENES))


def test02_every_mutant_is_one_clear_line_with_exit_code_2(tmp_path, capsys, monkeypatch):
    folder = make_workspace(tmp_path / "fuzz")
    tally, problems = run_in_process(MUTANTS, folder, capsys, monkeypatch)
    with capsys.disabled():
        print(f"\n{tally.line()} ({sum(m.bug is not None for m in MUTANTS)} of them once crashed the scene loader)")
    assert problems == [], "\n".join(problems[:20])
    assert tally.crashes == 0 and tally.unclear == 0 and tally.clear == tally.tried


def test03_a_handful_through_a_real_subprocess(tmp_path):
    folder = make_workspace(tmp_path / "fuzz")
    picks = random.Random("fuzz/subprocess").sample(MUTANTS, 6)
    picks = sorted(picks, key=lambda m: m.kind)
    before = _snapshot(folder)
    for mutant in picks:
        path, out = folder / mutant.folder / mutant.name, folder / f"out-{mutant.name}"
        path.write_bytes(mutant.data)
        result = subprocess.run([sys.executable, "-m", "compare.cli", *argv(mutant, path, out)], cwd=REPO,
                                capture_output=True, text=True, timeout=120)
        path.unlink()
        assert judge(mutant, result.returncode, result.stdout, result.stderr) is None, \
            f"{mutant.name} ({mutant.damage}): {result.stderr}"
        assert not out.exists()
    assert _snapshot(folder) == before


def test09_the_render_guard_is_on_the_command_line_path(tmp_path, capsys, monkeypatch):
    """Control of test02's guard (compared with: an undamaged sweep file, which does render): the
    shipped sweep goes through the same harness and trips the guard, so a mutant that validated
    would be counted as a crash, not silently rendered. Fails if the guard patched a function the
    ``sweep`` command does not call."""
    folder = make_workspace(tmp_path / "fuzz")
    source = SWEEP_SOURCES[0]
    valid = Mutant("sweep", "valid-" + source.name, source.read_bytes(), None, "none",
                   folder=source.parent.relative_to(SCENES).as_posix())
    tally, problems = run_in_process([valid], folder, capsys, monkeypatch)
    assert tally.crashes == 1 and WOULD_RENDER in problems[0], problems


RENDER_MUTANTS = render_mutants()
QUICK_RENDER_MUTANTS = RENDER_MUTANTS[::RENDER_MUTANTS_PER_SOURCE // 3]      # 3 of each source, for every run


def test04_render_mutants_are_many_deterministic_and_both_accepted_and_refused(tmp_path, capsys):
    from envmap_core.scene import SceneError, load_scene
    assert len(RENDER_MUTANTS) >= 1000 and len({m.name for m in RENDER_MUTANTS}) == len(RENDER_MUTANTS)
    assert [m.data for m in render_mutants()] == [m.data for m in RENDER_MUTANTS]
    folder = make_workspace(tmp_path / "fuzz")
    accepted = 0
    for mutant in RENDER_MUTANTS:        # loading only: the mix of verdicts is what makes the run meaningful
        path = folder / mutant.folder / mutant.name
        path.write_bytes(mutant.data)
        try:
            load_scene(path)
            accepted += 1
        except SceneError:
            pass
        path.unlink()
    assert 0.3 * len(RENDER_MUTANTS) < accepted < 0.8 * len(RENDER_MUTANTS)


def _render_fuzz(mutants_, tmp_path, capsys, monkeypatch, *, every_engine_renders: bool):
    folder = make_workspace(tmp_path / "fuzz")
    tally, problems = run_render_fuzz(mutants_, folder, capsys, monkeypatch)
    with capsys.disabled():
        print(f"\n{tally.line()}; per method:", *tally.method_lines(), sep="\n")
    assert problems == [], "\n".join(problems[:20])
    assert tally.refused + tally.rendered + tally.refused_by_groundtruth == tally.tried == len(mutants_)
    assert tally.refused > 0 and tally.rendered > 0
    # every accepted scene went through its sampled methods: rendered or refused in one line; every
    # registered method met fuzzed scenes in every Fresnel mode (the rotation covers every pair once the
    # accepted scenes outnumber the pairs), and rendered some of them
    from envmap_core import methods
    from envmap_core.shading import FRESNEL_MODES
    accepted = tally.rendered + tally.refused_by_groundtruth
    tried = sum(tally.method_rendered.values()) + sum(tally.method_refused.values())
    assert tried == accepted * METHODS_PER_SCENE
    assert tally.pairs == set(fuzz_pairs()), set(fuzz_pairs()) - tally.pairs
    # every method rendered some: on the quick corpus an engine meets one scene, which may be one it refuses
    # (test_renderable test05 renders each on drawn scenes); on the whole corpus every engine too
    must_render = {m for m in methods.names() if every_engine_renders or not methods.get(m).is_engine}
    assert must_render <= set(tally.method_rendered), must_render - set(tally.method_rendered)
    return tally


def test05_quick_render_fuzz_every_file_is_refused_in_one_line_or_renders_finite(tmp_path, capsys, monkeypatch):
    _render_fuzz(QUICK_RENDER_MUTANTS, tmp_path, capsys, monkeypatch, every_engine_renders=False)


@pytest.mark.slow
def test06_render_fuzz_of_at_least_1000_files(tmp_path, capsys, monkeypatch):
    tally = _render_fuzz(RENDER_MUTANTS, tmp_path, capsys, monkeypatch, every_engine_renders=True)
    assert tally.tried >= 1000


# --------------------------------------------------------------------------- object names that are not Mitsuba keys

def name_mutants() -> list[RenderMutant]:
    """The crash the render fuzzing found: glass_pane (tiny) with its object named ``pane.v2`` or
    ``no/such/file.png``; Mitsuba reserves ``.`` in object keys (``parser.cpp``: "contains a '.'
    character, which is reserved as a delimiter in object paths")."""
    base = _tiny(tomllib.loads((SCENES / "glass_pane.toml").read_text(encoding="utf-8")))
    out = []
    for k, name in enumerate(("pane.v2", "no/such/file.png", "a b.c/d ü")):
        data = copy.deepcopy(base)
        data["objects"][0]["name"] = name
        out.append(RenderMutant(f"glass_pane-name{k}.toml", to_toml(data).encode("utf-8"), f"objects[0].name = {name!r}"))
    return out


def test07_objects_named_with_dots_and_slashes_render_in_both_renderers(tmp_path, capsys, monkeypatch):
    """Through the CLI as the render fuzzing runs them: scene check, render, groundtruth and one
    sampled method each (exit 0, finite pixels). Before the translator derived safe keys
    (``compare.truth.translate.object_keys``) the ground truth died with a RuntimeError traceback."""
    folder = make_workspace(tmp_path / "fuzz")
    mutants_ = name_mutants()
    tally, problems = run_render_fuzz(mutants_, folder, capsys, monkeypatch)
    assert problems == [], "\n".join(problems)
    assert tally.rendered == len(mutants_)


def _names_scene(names, folder: Path):
    from envmap_core.scene import parse_scene
    return parse_scene({
        "schema": 1, "camera": {"resolution": [6, 4], "origin": [0.0, 0.5, 4.0], "target": [0.0, 0.0, 0.0]},
        "environment": {"kind": "distant", "procedural": "grid", "face_size": 8},
        "objects": [{"name": names[0], "shape": "sphere", "tessellation": 6, "position": [-0.6, 0.0, 0.0],
                     "material": {"type": "glass"}},
                    {"name": names[1], "shape": "box", "scale": 0.4, "position": [0.7, 0.0, 0.0],
                     "material": {"type": "mirror"}}]}, folder / "names.toml")


@pytest.fixture(scope="module")
def plain_names(tmp_path_factory):
    """The two-object scene of test08 with plain names: its cube-map image and its ground truth."""
    from compare.truth import groundtruth
    from envmap_core.render import render
    scene = _names_scene(("ball", "cube"), tmp_path_factory.mktemp("names"))
    return render(scene, method="per_pixel_eye").image, groundtruth.render(scene, ss=1)


_NAME_CHARACTERS = st.sampled_from(list("./\\ -_:#[]\"'aZ09") + ["ü", "名", "\u00a0", "\U0001f600", "\t"])

@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(names=st.lists(st.text(_NAME_CHARACTERS, min_size=1, max_size=12), min_size=2, max_size=2,
                      unique=True))
def test08_any_object_names_render_the_same_picture_in_both_renderers(tmp_path, plain_names, names):
    """Object names with ``.``, ``/``, spaces, quotes and unicode: the scene loads and both
    renderers draw exactly the picture of the same scene with plain names (compared with: that
    scene, rendered once). Fails on a translator that crashes on a reserved character, or one
    whose keys collide (``a.b`` and ``a/b`` both as ``a_b``: one object would be dropped)."""
    from compare.truth import groundtruth
    from compare.truth.translate import object_keys
    from envmap_core.render import render
    scene = _names_scene(names, tmp_path)
    keys = object_keys(scene)
    assert len(set(keys)) == 2 and all(re.fullmatch(r"[A-Za-z0-9_-]+", key) for key in keys), keys
    image_plain, truth_plain = plain_names
    np.testing.assert_array_equal(render(scene, method="per_pixel_eye").image, image_plain)
    np.testing.assert_array_equal(groundtruth.render(scene, ss=1), truth_plain)


if __name__ == "__main__":
    import tempfile

    class _Capture:     # capsys and monkeypatch stand-ins, for running this file as a script
        def __init__(self):
            import io
            self.io = io
            self.out, self.err = io.StringIO(), io.StringIO()

        def readouterr(self):
            result = type("Captured", (), {"out": self.out.getvalue(), "err": self.err.getvalue()})
            self.out.seek(0), self.out.truncate(), self.err.seek(0), self.err.truncate()
            return result

    class _Patch:
        def setattr(self, target, name, value):
            setattr(target, name, value)

    import contextlib
    capture = _Capture()
    with tempfile.TemporaryDirectory() as scratch, contextlib.redirect_stdout(capture.out), \
            contextlib.redirect_stderr(capture.err):
        if "--render" in sys.argv:
            tally, problems = run_render_fuzz(RENDER_MUTANTS, make_workspace(Path(scratch) / "fuzz"), capture, _Patch())
        else:
            tally, problems = run_in_process(MUTANTS, make_workspace(Path(scratch) / "fuzz"), capture, _Patch())
    print(tally.line())
    if "--render" in sys.argv:
        print("per method:", *tally.method_lines(), sep="\n")
    for problem in problems:
        print("  " + problem)
