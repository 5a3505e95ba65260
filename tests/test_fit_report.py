"""The report's ceilings: per scene, each method with fit inputs as configured, fitted and its texel ceiling.

Real renderers throughout (the cube-map renderer, Mitsuba's ground truth through a fresh cache) on a
24-pixel mirror ball in a box room. What the tests compare with: the report's own scores of the same
cases (the ceiling's "as configured" is the report's number, not a second measurement of its own), the
files the page is made of, and a second run over the same cache (nothing changed: every fit read back).
"""

import html
import json

import pytest

from compare import study
from compare.engine.selection import ReportSettings
from compare.fit import ceilings
from envmap_core import methods as registry
from small_scenes import BOX, scene_toml

METHODS = tuple(registry.spec(name) for name in ("per_pixel_eye", "box_projected"))
TINY = ReportSettings(width=24, ss=1, ladder_spp=(1, 4), quick=True, methods=METHODS, reference_spp=16)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The report run twice over one cache, with the case cache (as the ``report`` command runs it)."""
    folder = tmp_path_factory.mktemp("ceilings")
    scene = folder / "ball.toml"
    scene.write_text(scene_toml("mirror", resolution=(24, 24), environment=BOX, tessellation=16, scale=0.6,
                                position=[0.4, 0.0, 0.0], camera={"origin": [0.0, 0.5, 3.0], "target": [0.0, 0.0, 0.0]}))
    out = []
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("ENVMAP_CACHE", str(folder / "cache"))
        for run in ("first", "second"):
            outcome = study.write_report([scene], folder / run, settings=TINY, progress=False, reuse_cases=True)
            assert outcome.failed == ()
            out.append((outcome, json.loads((folder / run / "metrics.json").read_text())))
    return out


def test01_the_ceiling_of_each_method_with_fit_inputs(runs):
    """One row, box_projected's (per_pixel_eye has no fit inputs); its "as configured" is the report's own
    masked PSNR of the method, its fitted inputs are --param values, and its texel ceiling has both views
    with the fitted map at least as good as the environment's on the view it was fitted on. The
    plausible bug: a row for a method without fit inputs, or an "as configured" scored on other settings."""
    (_, document), _ = runs
    (table,) = document["ceilings"]
    (row,) = table["rows"]
    assert row["method"] == "box_projected"
    reported = next(e for e in document["scenes"][0]["methods"] if e["method"] == "box_projected")
    assert row["fit"]["configured"] == pytest.approx(reported["psnr_masked"], abs=1e-9)
    assert row["fit"]["fitted"] >= row["fit"]["configured"] - 1e-6
    registry.spec("box_projected", row["fit"]["fitted_params"])          # parse back as parameters
    texels = row["texels"]
    assert texels["training"]["texels"] >= texels["training"]["configured"] - 1e-3
    assert texels["held_out"]["configured"] is not None and texels["held_out"]["texels"] is not None
    assert texels["steps"] == ceilings.TEXEL_STEPS and texels["width"] == 24


def test02_the_page_the_summary_and_the_profile_show_them(runs):
    """The page has the "Ceilings" section with the row, summary.md its table, and the profile a ``fits``
    phase that took time and still adds up (the phases sum to the total)."""
    (outcome, document), _ = runs
    page = html.unescape(outcome.index.read_text())
    assert 'id="ceilings"' in page and "texel ceiling (held-out view)" in page and 'href="#ceilings"' in page
    assert "proxy_center " in page and "built-in method" not in page          # the fitted inputs' cell
    summary = (outcome.index.parent / "summary.md").read_text()
    assert "## Ceilings" in summary and "| ball | box_projected |" in summary
    profile = document["system"]["profile"]
    assert profile["phases"]["fits"] > 0
    assert sum(profile["phases"].values()) == pytest.approx(profile["total_s"], rel=0.02)


def test03_a_rerun_reads_every_fit_back(runs):
    """Nothing changed between the runs: the second reads both fits back from the cache (``cached``) with
    the first's numbers. The plausible bug: a key that holds the time or the output folder (never a hit)."""
    (_, first), (_, second) = runs
    (row1,), (row2,) = first["ceilings"][0]["rows"], second["ceilings"][0]["rows"]
    assert not row1["fit"]["cached"] and not row1["texels"]["cached"]
    assert row2["fit"]["cached"] and row2["texels"]["cached"]
    assert row2["fit"]["fitted"] == row1["fit"]["fitted"] and row2["texels"]["held_out"] == row1["texels"]["held_out"]
