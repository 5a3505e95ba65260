"""The installed package works outside the repository: the wheel carries the teapot and the shipped scenes.

The wheel is built from the checkout (``pip wheel --no-deps``) and installed into a fresh virtual
environment that sees this interpreter's packages (``--system-site-packages``, so nothing is
downloaded again); every command then runs from a temporary folder, where neither ``scenes/`` nor
the sources are within reach.

``envmap-compare report --quick`` with no arguments (every shipped scene and sweep, from the package)
was run this way by hand (544 s on 2 shared cores, on main as merged in 76ba369): too long for the suite, which runs
the report on one installed scene and sweep and checks that no arguments select every shipped file.
"""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from small_scenes import scene_toml

REPO = Path(__file__).resolve().parent.parent
USER_SCENE = scene_toml(shape="teapot", name="teapot", resolution=(48, 36), tessellation=4, scale=0.5,
                        environment={"kind": "distant", "procedural": "gradient", "face_size": 16},
                        description="a user's teapot, in a folder of their own")


def _run(command, cwd, timeout=900, expect=0, **env):
    environment = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "ENVMAP_CACHE")}
    result = subprocess.run([str(c) for c in command], cwd=cwd, capture_output=True, text=True, timeout=timeout,
                            env={**environment, **env})
    assert result.returncode == expect, \
        f"{command}: exit {result.returncode}\n{result.stdout[-2000:]}\n{result.stderr[-4000:]}"
    return result


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(bin folder of a venv holding the wheel, the wheel's path)."""
    root = tmp_path_factory.mktemp("install")
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--disable-pip-version-check", "-q", "-w",
          root / "wheel", REPO], cwd=root)
    wheel, = (root / "wheel").glob("envmap_compare-*.whl")
    _run([sys.executable, "-m", "venv", "--system-site-packages", root / "venv"], cwd=root)
    bin_dir = root / "venv" / "bin"
    # --ignore-installed: this interpreter's editable install stays as it is
    _run([bin_dir / "python", "-m", "pip", "install", "--no-deps", "--ignore-installed",
          "--disable-pip-version-check", "-q", wheel], cwd=root)
    return bin_dir, wheel


@pytest.mark.slow
def test01_the_wheel_carries_the_teapot_every_shipped_scene_and_the_baseline(installed):
    _, wheel = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = REPO / "scenes"
    expected = [p.relative_to(shipped).as_posix() for p in shipped.rglob("*")
                if p.is_file() and p.suffix != ".py" and "__pycache__" not in p.parts]
    assert "assets/teapot.bpt" in expected and "sweeps/base/offset.toml" in expected
    assert [e for e in expected if f"envmap_core/shipped/{e}" not in names] == []
    # every module of the two packages, subpackages included (pyproject.toml lists them one by one)
    modules = [p.relative_to(REPO).as_posix() for package in ("envmap_core", "compare")
               for p in (REPO / package).rglob("*.py")]
    assert [m for m in modules if m not in names] == []
    templates = [p.relative_to(REPO).as_posix() for folder in ("compare", "compare/report", "compare/sweeps")
                 for p in (REPO / folder / "templates").iterdir()]
    assert templates and [t for t in templates if t not in names] == []
    # the regression baseline, the committed reports/thresholds.toml, and nothing else of reports/
    assert "compare/baseline/shipped/thresholds.toml" in names
    assert [n for n in names if n.startswith("compare/baseline/shipped/")] == ["compare/baseline/shipped/thresholds.toml"]


@pytest.mark.slow
def test02_installed_commands_run_from_another_folder(installed, tmp_path):
    bin_dir, _ = installed
    work = tmp_path / "elsewhere"
    work.mkdir()
    # the package is the venv's copy, not the checkout
    where = _run([bin_dir / "python", "-c", "import envmap_core.resources as r; print(r.shipped_dir())"], cwd=work)
    shipped = Path(where.stdout.strip())
    assert shipped.parts[-2:] == ("envmap_core", "shipped") and REPO not in shipped.parents
    # a user's teapot scene, and the shipped one (its photo room travels too)
    (work / "teapot.toml").write_text(USER_SCENE)
    _run([bin_dir / "envmap-compare", "render", "teapot.toml", "-o", "teapot.exr"], cwd=work)
    _run([bin_dir / "envmap-compare", "render", shipped / "teapot_mirror.toml", "-o", "shipped.png"], cwd=work)
    from envmap_core.image_io import read_image
    image = read_image(work / "teapot.exr")
    assert image.shape == (36, 48, 3) and np.isfinite(image).all() and image.std() > 0.01
    # report --quick on shipped files by their installed paths: a scene, and a sweep with its base scene
    # the wheel carries the engines' pages, not their npm packages (`npm ci` in the installed
    # compare/engines/web): outside CI the report goes on without the engines and says so in one line
    result = _run([bin_dir / "envmap-compare", "report", "--quick", shipped / "teapot_mirror.toml",
                   "--sweeps", shipped / "sweeps" / "offset.toml"], cwd=work, CI="")
    index = work / "reports" / "latest" / "index.html"
    assert result.stdout.strip().splitlines()[-1] == f"report: {Path('reports/latest/index.html')}"
    assert index.is_file()
    document = json.loads((index.parent / "metrics.json").read_text())
    assert [s["name"] for s in document["scenes"]] == ["teapot_mirror"]
    assert [s["name"] for s in document["sweeps"]] == ["offset"]
    assert all(m["psnr"] is not None and np.isfinite(m["psnr"]) for s in document["scenes"] for m in s["methods"])
    assert len(document["notes"]) == 1 and document["notes"][0].startswith("engines unavailable (three_standard")
    assert "npm ci in" in document["notes"][0]
    # with no scene arguments the report takes every shipped scene and sweep from the package (the
    # whole `report --quick` takes minutes: run by hand, see the module docstring)
    listed = _run([bin_dir / "python", "-c", "from compare import cli; from compare.engine import selection; "
                   "print(*selection.scene_files((), scenes_dir=cli.REPO_SCENES), sep='\\n'); "
                   "print(*selection.sweep_files((), sweeps_dir=cli.REPO_SCENES / 'sweeps'), sep='\\n')"], cwd=work)
    names = [Path(line) for line in listed.stdout.split()]
    assert all(shipped in path.parents for path in names)
    assert sorted(path.name for path in names) == sorted(
        p.name for p in list((REPO / "scenes").glob("*.toml")) + list((REPO / "scenes" / "sweeps").glob("*.toml")))


@pytest.mark.slow
def test03_installed_check_finds_the_shipped_baseline_from_another_folder(installed, tmp_path):
    """``check`` with no --thresholds reads the wheel's copy of reports/thresholds.toml (none lies in the
    folder it runs from); ``check --update`` without --thresholds refuses in one line to rewrite it."""
    bin_dir, _ = installed
    where = _run([bin_dir / "python", "-c", "from compare.baseline import thresholds as t; "
                  "print(t.shipped_thresholds())"], cwd=tmp_path)
    baseline = Path(where.stdout.strip())
    assert baseline.parts[-4:] == ("compare", "baseline", "shipped", "thresholds.toml") and REPO not in baseline.parents
    assert baseline.read_text() == (REPO / "reports" / "thresholds.toml").read_text()
    shipped = Path(_run([bin_dir / "python", "-c", "import envmap_core.resources as r; print(r.shipped_dir())"],
                        cwd=tmp_path).stdout.strip())
    # without the engines' npm packages (the wheel does not carry them) their entries are a warning, exit 1
    result = _run([bin_dir / "envmap-compare", "check", "--quick", shipped / "flat_mirror.toml"], cwd=tmp_path,
                  expect=1)
    assert "flat_mirror" in result.stdout and not (tmp_path / "reports" / "thresholds.toml").exists()
    problems = [line for line in result.stdout.splitlines() if line.startswith(("WARN: ", "FAIL: "))]
    assert len(problems) == 1 and problems[0].startswith("WARN: engines unavailable (") and \
        problems[0].endswith("their entries are not checked"), problems
    refused = _run([bin_dir / "envmap-compare", "check", "--quick", "--update", shipped / "flat_mirror.toml"],
                   cwd=tmp_path, expect=2)
    assert refused.stderr.count("\n") == 1 and "--thresholds FILE" in refused.stderr
