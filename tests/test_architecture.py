"""The shape of the code: which folder may import which.

- ``envmap_core`` stands alone: it never imports ``compare`` (nor Mitsuba, except the lazily
  imported sky bake in ``envmap_core.sky``), and never a test oracle.
- ``compare`` is layered by folder, in the order of the data flow (README):

  ======================  ==============================================================
  folder                  may import (besides ``envmap_core`` and ``compare.errors``)
  ======================  ==============================================================
  ``compare/truth``       itself, and the glTF export (``compare/engines/gltf.py``, which reads
                          envmap_core only): the Cycles truth renders the scene's export
  ``compare/scoring``     itself
  ``compare/engine``      itself, truth, scoring
  ``compare/report``      itself, engine, scoring, pages
  ``compare/sweeps``      itself, engine, scoring, pages
  ``compare/baseline``    itself, engine, scoring
  ``compare/engines``     itself, scoring, pages (its glTF export: envmap_core only)
  ``compare/fit``         itself, engine, scoring, pages
  ======================  ==============================================================

  The report, the sweeps, the baseline and the fit sit side by side on the engine: none imports another.
  The top-level modules (``study``: the main job, ``cli``, ``bench``, ``pages``) sit above.
- Only ``compare/scoring`` computes a metric (imports scikit-image's metrics or flip-evaluator),
  and only ``compare/truth`` imports Mitsuba.
- Nothing in the product imports the test oracles (``tests/oracles``).
- Library modules import at the top: no import inside a function hides a dependency (the command
  line, ``cli.py``, imports per command at the edge; ``envmap_core.backend`` imports the drjit
  backend it is asked for; ``envmap_core.sky`` imports Mitsuba for its one bake).
"""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
FOLDERS = ("truth", "scoring", "engine", "report", "sweeps", "baseline", "engines", "fit")
ALLOWED = {
    "truth": {"truth"},
    "scoring": {"scoring"},
    "engine": {"engine", "truth", "scoring"},
    "report": {"report", "engine", "scoring", "pages"},
    "sweeps": {"sweeps", "engine", "scoring", "pages"},
    "baseline": {"baseline", "engine", "scoring"},
    "engines": {"engines", "scoring", "pages"},
    "fit": {"fit", "engine", "scoring", "pages"},
}
ALWAYS = {"errors"}
# single modules a folder may import beyond ALLOWED: leaves on envmap_core (test08 pins the export's)
ALLOWED_MODULES = {"truth": {"compare.engines.gltf"}}


def _imports(path: Path) -> tuple[set[str], list[tuple[int, str]]]:
    """(absolute module names imported anywhere, [(line, statement) of imports inside functions])."""
    tree = ast.parse(path.read_text())
    package = ".".join(path.relative_to(REPO).with_suffix("").parts[:-1])
    found, nested = set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)
    for function in ast.walk(tree):
        if isinstance(function, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for node in ast.walk(function):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    nested.append((node.lineno, ast.unparse(node)))
    return found, nested


def _compare_parts(names: set[str]) -> set[str]:
    """The folders or top-level modules of ``compare`` among ``names``."""
    return {n.split(".")[1] for n in names if n.startswith("compare.")}


def _library_files():
    return sorted((REPO / "compare").rglob("*.py")) + sorted((REPO / "envmap_core").rglob("*.py"))


def test01_envmap_core_never_imports_compare():
    for path in sorted((REPO / "envmap_core").rglob("*.py")):
        names, _ = _imports(path)
        assert not any(n == "compare" or n.startswith("compare.") for n in names), path
        if path.name != "sky.py":
            assert not any(n == "mitsuba" or n.startswith("mitsuba.") for n in names), path


@pytest.mark.parametrize("folder", FOLDERS)
def test02_each_folder_imports_only_the_folders_below_it(folder):
    """Fails when, say, the report imports the check, or the engine the report (an arrow back up)."""
    files = sorted((REPO / "compare" / folder).glob("*.py"))
    assert files, f"compare/{folder} is missing"
    for path in files:
        names, _ = _imports(path)
        names = {n for n in names if not any(n == m or n.startswith(m + ".") for m in ALLOWED_MODULES.get(folder, ()))}
        used = _compare_parts(names) - ALWAYS
        assert used <= ALLOWED[folder], f"{path.relative_to(REPO)} imports {sorted(used - ALLOWED[folder])}"


def test03_no_imports_inside_library_functions():
    for path in _library_files():
        if path.name in ("cli.py",):
            continue
        _, nested = _imports(path)
        # two exceptions: the sky bake imports Mitsuba lazily (envmap_core runs without it), and the
        # backend module imports the drjit backend it is asked for (drjit.llvm or drjit.cuda)
        nested = [(line, text) for line, text in nested
                  if not (path.name == "sky.py" and ("mitsuba" in text or "drjit" in text))
                  and not (path.name == "backend.py" and text.startswith("import drjit."))]
        assert not nested, f"{path.relative_to(REPO)}: imports inside functions: {nested}"


def test04_only_scoring_computes_metrics_and_only_truth_imports_mitsuba():
    for path in sorted((REPO / "compare").rglob("*.py")):
        names, _ = _imports(path)
        folder = path.relative_to(REPO / "compare").parts[0]
        metric_libraries = {n for n in names if n.startswith(("skimage.metrics", "flip_evaluator"))}
        assert folder == "scoring" or not metric_libraries, f"{path.relative_to(REPO)} imports {metric_libraries}"
        mitsuba = {n for n in names if n == "mitsuba" or n.startswith("mitsuba.")}
        assert folder == "truth" or not mitsuba, f"{path.relative_to(REPO)} imports Mitsuba"


def test05_the_product_never_imports_a_test_oracle():
    for path in _library_files():
        names, _ = _imports(path)
        assert not any(n == "oracles" or n.startswith("oracles.") for n in names), path


def test06_the_folder_listing_names_the_architecture():
    """The listing of ``compare/`` is the README's data flow; each folder's docstring says what it holds."""
    for folder in FOLDERS:
        init = REPO / "compare" / folder / "__init__.py"
        assert init.is_file(), folder
        assert ast.get_docstring(ast.parse(init.read_text())), f"compare/{folder}/__init__.py has no docstring"
    loose = {p.stem for p in (REPO / "compare").glob("*.py")} - {"__init__"}
    assert loose <= {"cli", "errors", "study", "bench", "pages", "api"}, sorted(loose)


CASE_CONSTRUCTORS = {"MethodCase", "PathCase", "ImageCase", "GridReference", "PixelIntegral", "PathReference",
                     "method_case", "path_case"}


def test07_only_the_engine_builds_cases_and_references():
    """The report, the sweeps, the check and the top-level modules declare what they measure and
    present results; the cases and references are built in ``compare/engine`` (its plans) only.
    Fails when, say, the report builds a ``GridReference`` of its own (a second plan to keep in step)."""
    for path in sorted((REPO / "compare").rglob("*.py")):
        if path.relative_to(REPO / "compare").parts[0] == "engine":
            continue
        calls = []
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call):
                name = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", None)
                if name in CASE_CONSTRUCTORS:
                    calls.append((node.lineno, name))
        assert not calls, f"{path.relative_to(REPO)} builds cases: {calls}"


def test08_the_gltf_export_reads_only_envmap_core():
    """The glTF export is the scene as it is (what the other engines render): it may import envmap_core
    and ``compare.errors``, nothing of the truth, the engine or the scoring (which build on it)."""
    names, _ = _imports(REPO / "compare" / "engines" / "gltf.py")
    assert _compare_parts(names) <= ALWAYS, sorted(_compare_parts(names) - ALWAYS)
