"""Charts, the Pareto front, and the equal-time / equal-quality interpolation behind the table."""

import math
import os
from pathlib import Path

import imageio.v3 as iio
import pytest

from compare.engine import timing
from compare.engine.timing import Rung
from compare.report import charts
from compare.scoring import metrics


def _ladder():
    # a synthetic ladder: time doubles... per 4x spp (0.01 s per spp), PSNR +6 dB, FLIP halves
    return [Rung(spp, 0.01 * spp, {"psnr_masked": 20.0 + 3.0 * math.log2(spp), "flip_masked": 0.4 / math.sqrt(spp)})
            for spp in timing.LADDER_SPP]


def _methods():
    return [{"label": "constant_eye", "seconds": 0.002, "psnr_masked": 18.0, "flip_masked": 0.5},
            {"label": "per_pixel_eye", "seconds": 0.04, "psnr_masked": 35.0, "flip_masked": 0.05},
            {"label": "box_projected", "seconds": 0.05, "psnr_masked": 25.0, "flip_masked": 0.2}]


def test01_pareto_front():
    # by hand: (1, 10) and (2, 20) are on the front; (3, 15) is dominated by (2, 20); NaN never
    front = charts.pareto_front([1, 2, 3, 4], [10, 20, 15, math.nan], higher_is_better=True)
    assert front.tolist() == [True, True, False, False]
    front = charts.pareto_front([1, 2, 3], [0.5, 0.6, 0.1], higher_is_better=False)
    assert front.tolist() == [True, False, True]
    # ties: equal points both stay on the front
    assert charts.pareto_front([1, 1], [5, 5], higher_is_better=True).tolist() == [True, True]


def test02_equal_time_interpolates_in_log_time():
    ladder = _ladder()
    # 0.04 s is exactly the 4-spp rung: 20 + 3 * 2 = 26 dB
    at = timing.equal_time(ladder, 0.04, "psnr_masked")
    assert at["value"] == pytest.approx(26.0) and at["spp"] == pytest.approx(4.0) and at["bound"] is None
    # 0.08 s is halfway in log time between 4 and 16 spp: 8 spp, 29 dB
    at = timing.equal_time(ladder, 0.08, "psnr_masked")
    assert at["value"] == pytest.approx(29.0) and at["spp"] == pytest.approx(8.0)
    # faster than the 1-spp rung: no answer; slower than 1024 spp: a lower bound
    assert timing.equal_time(ladder, 0.001, "psnr_masked") == {"value": None, "spp": None, "bound": "below"}
    above = timing.equal_time(ladder, 100.0, "psnr_masked")
    assert above["bound"] == "above" and above["value"] == pytest.approx(50.0)


def test03_equal_quality():
    ladder = _ladder()
    # 29 dB is reached at 8 spp = 0.08 s (interpolated between 4 and 16 spp)
    needed = timing.equal_quality(ladder, 29.0, "psnr_masked", higher_is_better=True)
    assert needed["seconds"] == pytest.approx(0.08) and needed["spp"] == pytest.approx(8.0)
    assert timing.equal_quality(ladder, 10.0, "psnr_masked", higher_is_better=True)["bound"] == "below"
    assert timing.equal_quality(ladder, 60.0, "psnr_masked", higher_is_better=True)["bound"] == "above"
    # FLIP, lower is better: 0.1 is reached at 16 spp
    needed = timing.equal_quality(ladder, 0.1, "flip_masked", higher_is_better=False)
    assert needed["spp"] == pytest.approx(16.0)


def test04_equal_time_table():
    rows = charts.equal_time_rows(_methods(), _ladder())
    assert [r["label"] for r in rows] == ["constant_eye", "per_pixel_eye", "box_projected"]
    assert rows[0]["bound"] == "below" and rows[0]["path_psnr_masked"] is None
    assert rows[1]["path_psnr_masked"] == pytest.approx(26.0)
    # per_pixel_eye's 35 dB needs path tracing at 2^5 = 32 spp = 0.32 s
    assert rows[1]["equal_psnr_seconds"] == pytest.approx(0.32)
    text = charts.equal_time_markdown(rows)
    assert text.count("\n") == 2 + len(rows)
    assert "faster than 1 spp" in text and "| per_pixel_eye | 40.0 ms | 35.00 |" in text


def test04b_a_method_at_its_references_floor_gets_a_lower_bound():
    # by hand: per_pixel_eye's 35 dB is within 3 dB of a 36 dB floor, so it is only known to be >= 33 dB,
    # which path tracing reaches at 2^(13/3) spp = 0.2016 s: "≥ 201.6 ms"; the others are below the floor
    rows = charts.equal_time_rows(_methods(), _ladder(), floor=36.0)
    assert [r["at_floor"] for r in rows] == [False, True, False]
    assert rows[1]["equal_psnr_bound"] == "at_least" and rows[1]["equal_psnr_seconds"] == pytest.approx(0.01 * 2 ** (13 / 3))
    assert rows[2]["equal_psnr_seconds"] == pytest.approx(0.01 * 2 ** (5 / 3)) and rows[2]["equal_psnr_bound"] is None
    assert "| per_pixel_eye | 40.0 ms | ≥ floor |" in charts.equal_time_markdown(rows) and "≥ 201.6 ms" in charts.equal_time_markdown(rows)
    # a floor past the ladder's top: more than the ladder; no floor: the plain rows
    exact = [{"label": "exact", "seconds": 0.04, "psnr_masked": 70.0, "flip_masked": 0.0}]
    assert charts.equal_time_rows(exact, _ladder(), floor=54.0)[0]["equal_psnr_bound"] == "above"
    assert charts.equal_time_rows(_methods(), _ladder(), floor=None) == charts.equal_time_rows(_methods(), _ladder())
    assert metrics.at_floor(33.0, 36.0) and metrics.at_floor(50.0, 36.0) and not metrics.at_floor(32.99, 36.0)
    assert not metrics.at_floor(50.0, None) and not metrics.at_floor(math.nan, 36.0) and not metrics.at_floor(50.0, math.inf)


def test05_scene_and_summary_charts(tmp_path):
    paths = charts.plot_scene(tmp_path / "scene", "flat_mirror", _methods(), _ladder())
    assert paths == [f"{tmp_path / 'scene'}.png", f"{tmp_path / 'scene'}.svg"]
    image = iio.imread(paths[0])
    assert image.shape[1] > image.shape[0] and image.std() > 10
    assert "<svg" in Path(paths[1]).read_text()[:2000]
    worse = [dict(m, psnr_masked=m["psnr_masked"] - 5) for m in _methods()]
    charts.plot_summary(tmp_path / "summary", {"a": (_methods(), _ladder()), "b": (worse, _ladder()[:3])})
    assert iio.imread(tmp_path / "summary.png").std() > 10
    # the charts and their stamps (compare.pages.keep), no temporary file left
    assert sorted(os.listdir(tmp_path)) == [".scene.png.key", ".summary.png.key", "scene.png", "scene.svg",
                                            "summary.png", "summary.svg"]


def test06_charts_skip_missing_values(tmp_path):
    # an empty mask gives NaN masked metrics: such points are left out, not drawn at NaN
    methods = [dict(_methods()[0], psnr_masked=math.nan), dict(_methods()[1], psnr_masked=math.inf)]
    charts.plot_scene(tmp_path / "scene", "empty", methods, [])
    assert (tmp_path / "scene.png").stat().st_size > 0


def test07_time_frames_counts_frames():
    """Against a counter: prepare once, one cold frame, the warm-up frames untimed, then the warm
    frames whose results come back in order (a bug that timed the warm-up or dropped the prepare
    shows in the counts)."""
    calls = []
    timed, results = timing.time_frames(lambda: calls.append(1) or len(calls), frames=5)
    assert len(calls) == 6 and results == [2, 3, 4, 5, 6] and len(timed.warm_s) == 5
    assert timed.median_s == sorted(timed.warm_s)[2] and timed.cold_s >= 0 and timed.prepare_s == 0
    prepared = []
    timed, results = timing.time_frames(lambda: len(prepared), frames=5, warmup=2,
                                        prepare=lambda: prepared.append(1))
    assert results == [1] * 5 and len(timed.warm_s) == 5 and timed.prepare_s >= 0
    assert timed.to_dict()["frames"] == 5 and "prepare_s" in timed.to_dict()
    with pytest.raises(ValueError, match=">= 5"):
        timing.time_frames(lambda: None, frames=3)
