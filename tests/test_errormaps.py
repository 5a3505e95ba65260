"""Error maps: colours, sizes, colour bars, atomic writes, bad input."""

import os

import imageio.v3 as iio
import numpy as np
import pytest
from matplotlib import colormaps

from compare.scoring import errormaps
@pytest.fixture
def rng():
    return np.random.default_rng(7)


def test01_abs_difference_is_on_scored_images(rng):
    true = np.zeros((4, 5, 3), np.float32)
    test = np.full((4, 5, 3), 4.0, np.float32)          # clips to 1, sRGB 1
    assert np.allclose(errormaps.abs_difference(true, test), 1.0)
    test[..., 0] = 0.0                                   # one channel of three matches
    assert np.allclose(errormaps.abs_difference(true, test), 2 / 3)
    with pytest.raises(ValueError, match="shape mismatch"):
        errormaps.abs_difference(true, test[:, :-1])


def test02_false_colour_uses_the_kind_colour_map():
    values = np.array([[0.0, 0.5, 1.0, 2.0]])
    rgb = errormaps.false_colour(values, kind="flip")
    assert rgb.shape == (1, 4, 3) and rgb.dtype == np.uint8
    magma = colormaps["magma"]
    assert np.array_equal(rgb[0, 0], magma(0.0, bytes=True)[:3])
    assert np.array_equal(rgb[0, 2], magma(1.0, bytes=True)[:3])
    assert np.array_equal(rgb[0, 3], rgb[0, 2])          # clipped above vmax
    scaled = errormaps.false_colour(values, kind="absdiff", vmax=0.5)
    assert np.array_equal(scaled[0, 1], colormaps["viridis"](1.0, bytes=True)[:3])


def test03_bad_maps_raise():
    with pytest.raises(ValueError, match="unknown error-map kind"):
        errormaps.false_colour(np.zeros((2, 2)), kind="Flip")
    with pytest.raises(ValueError, match="NaN or Inf"):
        errormaps.false_colour(np.full((2, 2), np.nan), kind="flip")
    with pytest.raises(ValueError, match=r"shape \[H, W\]"):
        errormaps.false_colour(np.zeros((2, 2, 3)), kind="flip")
    with pytest.raises(ValueError, match="vmax"):
        errormaps.false_colour(np.zeros((2, 2)), kind="absdiff", vmax=0.0)


def test04_written_files(tmp_path, rng):
    values = rng.random((24, 40))
    errormaps.write_map(tmp_path / "map.png", values, kind="flip")
    image = iio.imread(tmp_path / "map.png")
    assert image.shape == (24, 40, 3)                    # pixel-aligned with the render
    assert np.array_equal(image, errormaps.false_colour(values, kind="flip"))
    errormaps.write_colorbar(tmp_path / "bar.png", kind="absdiff", vmax=0.25)
    errormaps.write_figure(tmp_path / "figure.png", values, kind="flip", title="per_pixel_eye")
    errormaps.write_figure(tmp_path / "figure.svg", values, kind="absdiff", vmax=0.3)
    bar, figure = iio.imread(tmp_path / "bar.png"), iio.imread(tmp_path / "figure.png")
    assert bar.shape[1] > 3 * bar.shape[0] and bar.std() > 0
    assert figure.shape[1] > figure.shape[0] and figure.std() > 0
    assert (tmp_path / "figure.svg").read_text().lstrip().startswith("<?xml")
    # the untitled PNG (what the report writes): the map magnified by a whole factor, pixel for pixel the
    # map file's, beside a colour bar running from the map's 0 colour (bottom) to its 1 colour (top)
    errormaps.write_figure(tmp_path / "plain.png", values, kind="flip")
    plain, mapped = iio.imread(tmp_path / "plain.png"), iio.imread(tmp_path / "map.png")
    factor = plain.shape[0] // 24
    assert plain.shape[0] == 24 * factor >= 300 and plain.shape[1] > 40 * factor
    assert np.array_equal(plain[::factor, :40 * factor:factor], mapped)
    assert np.array_equal(plain[:24 * factor, :40 * factor], np.repeat(np.repeat(mapped, factor, 0), factor, 1))
    bar = plain[:, 40 * factor:].reshape(-1, 3).astype(int)
    ends = errormaps.false_colour(np.array([[0.0, 1.0]]), kind="flip")[0].astype(int)
    assert min(np.abs(bar - ends[0]).sum(1)) <= 12 and min(np.abs(bar - ends[1]).sum(1)) <= 12
    assert sorted(os.listdir(tmp_path)) == ["bar.png", "figure.png", "figure.svg", "map.png", "plain.png"]


def test05_atomic_write_leaves_nothing_on_failure(tmp_path):
    def failing(temporary):
        with open(temporary, "w") as file:
            file.write("half")
        raise OSError("disk full")
    with pytest.raises(OSError, match="disk full"):
        errormaps.write_atomic(tmp_path / "x.png", failing)
    assert os.listdir(tmp_path) == []


def test06_write_unless_current_skips_only_what_it_wrote_from_the_same_key(tmp_path):
    """A second write with the same key is skipped; another key, a file touched or removed since, or a
    stamp lost writes again. Bugs caught: the stamp ignoring the key (a changed chart never redrawn), or
    ignoring the file's state (a file replaced by hand kept as if current)."""
    from compare.pages import write_unless_current

    target, writes = tmp_path / "chart.png", []

    def write(text="a"):
        writes.append(text)
        target.write_text(text)

    assert write_unless_current([target], "k1", write) is True
    assert write_unless_current([target], "k1", write) is False
    assert write_unless_current([target], "k2", write) is True            # another key
    os.utime(target, ns=(1, 1))                                            # touched since
    assert write_unless_current([target], "k2", write) is True
    target.unlink()                                                        # removed since
    assert write_unless_current([target], "k2", write) is True
    (tmp_path / ".chart.png.key").unlink()                                 # the stamp lost
    assert write_unless_current([target], "k2", write) is True
    assert write_unless_current([target], "k2", write) is False
    assert len(writes) == 5
    with pytest.raises(FileNotFoundError, match="missing.svg"):          # a writer that forgot a file
        write_unless_current([target, tmp_path / "missing.svg"], "k3", write)


def test07_kept_maps_follow_their_values(tmp_path, rng):
    """compare.pages.write_error_map: the same values keep the file (same bytes, same mtime); a value
    changed rewrites it with the new map. Bug caught: an array keyed by its shape, not its content."""
    from compare import pages

    values = rng.random((8, 10))
    path = tmp_path / "m.flip.png"
    pages.write_error_map(path, values, kind="flip")
    before = (path.stat().st_mtime_ns, path.read_bytes())
    pages.write_error_map(path, values.copy(), kind="flip")
    assert (path.stat().st_mtime_ns, path.read_bytes()) == before
    changed = values.copy()
    changed[3, 4] = 1.0 - changed[3, 4]
    pages.write_error_map(path, changed, kind="flip")
    assert path.read_bytes() != before[1]
    assert np.array_equal(iio.imread(path), errormaps.false_colour(changed, kind="flip"))
