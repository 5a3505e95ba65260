"""The accuracy regression check: the quick suite against the committed baseline, reports/thresholds.toml.

It renders every shipped scene with every cube-map method at the report's --quick settings (the
references through the ground-truth cache; cold on a fresh clone), and the web engines on two scenes
that hold all six (room_offset: the four mirror engines, glass_pane: the two glass ones; every engine
entry on every scene would add minutes of SwiftShader to the suite, and `check --quick` checks them all
where it runs), and requires exit 0: no failure and no warning. A warning on main means the baseline no longer describes main (a scene or method added or
removed, or a score drifted past its warn level): a change that moves a score on purpose rewrites
the baseline in the same commit with `envmap-compare check --quick --update` (reports/README.md).
"""

import dataclasses
from pathlib import Path

import pytest

from compare.baseline import check
from compare.baseline.thresholds import write_thresholds
from compare.cli import main
from envmap_core import methods as registry

REPO = Path(__file__).resolve().parent.parent
THRESHOLDS = REPO / "reports" / "thresholds.toml"


def test01_committed_baseline_is_valid():
    thresholds = check.load_thresholds(THRESHOLDS)
    assert thresholds.settings.quick, "the committed baseline is measured at the --quick settings CI runs"
    assert thresholds.settings.mismatches(check.run_settings(True)) == []
    scenes = {e.key.scene for e in thresholds.entries}
    assert scenes == {p.stem for p in (REPO / "scenes").glob("*.toml")}


def _check(arguments, capsys) -> str:
    code = main(["check", "--quick", *arguments])
    table = capsys.readouterr().out
    assert code == 0, f"envmap-compare check --quick exited {code}:\n{table}"
    assert table.splitlines()[-1].startswith("check ok: ")
    return table


@pytest.mark.slow
def test02_quick_suite_passes_the_committed_baseline(tmp_path, monkeypatch, capsys):
    """Every cube-map entry: the committed baseline less its engines' entries (the check measures the
    methods its baseline names)."""
    monkeypatch.chdir(REPO)                  # the CLI reads scenes/ and the cache relative to the repository
    thresholds = check.load_thresholds(THRESHOLDS)
    cube_map = dataclasses.replace(thresholds, entries=tuple(
        e for e in thresholds.entries if not registry.get(e.key.method).is_engine))
    assert len(cube_map.entries) < len(thresholds.entries)        # the baseline holds engine entries
    write_thresholds(cube_map, tmp_path / "cube_map.toml")
    table = _check(["--thresholds", str(tmp_path / "cube_map.toml"), "--out", str(tmp_path / "check")], capsys)
    assert "three_standard" not in table


@pytest.mark.slow
def test03_the_engines_pass_it_on_two_scenes(tmp_path, monkeypatch, capsys):
    """The whole committed baseline of room_offset and glass_pane: every web engine's entry among them."""
    monkeypatch.chdir(REPO)
    table = _check(["--thresholds", str(THRESHOLDS), "--out", str(tmp_path / "check"),
                    "scenes/room_offset.toml", "scenes/glass_pane.toml"], capsys)
    engines = {m.name for m in registry.methods() if m.is_engine}
    assert engines == {"three_standard", "three_probe", "three_transmission", "babylon_pbr", "babylon_local",
                       "babylon_refraction"}
    for name in engines:
        assert f" {name} " in table, name
