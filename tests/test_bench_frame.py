"""The frame's fast paths: the rasterizer's enumeration of (item, k) pairs, the shading kernel's
branch on coverage, and the benchmark's count of what a frame launches."""

from pathlib import Path

import drjit as dr
import numpy as np
import pytest

from compare.bench import frame_launches
from envmap_core.backend import to_device, to_numpy
from envmap_core.raster import _enumerate
from envmap_core.render import Renderer
from envmap_core.scene import Camera, Environment, Glass, Mirror, Object, Scene

SCENES = Path(__file__).resolve().parent.parent / "scenes"


def _scene():
    """A mirror sphere and a glass teapot in a box, seen at 48 x 40: covered and uncovered samples."""
    camera = Camera(origin=(0.0, 0.5, 4.0), target=(0.0, 0.0, 0.0), resolution=(48, 40))
    environment = Environment(kind="box", procedural="grid", half_size=6.0, face_size=32)
    objects = (Object(name="ball", shape="sphere", material=Mirror(), tessellation=12, position=(-0.8, 0.0, 0.0),
                      scale=0.6),
               Object(name="pot", shape="teapot", material=Glass(ior=1.5), tessellation=4, position=(0.8, 0.0, 0.0),
                      scale=0.4))
    return Scene(camera, environment, objects, path=SCENES / "test.toml")


@pytest.mark.parametrize("counts", [[3, 0, 0, 2, 0, 1, 0, 0], [0, 0, 4], [5], [0, 1, 0, 0, 0, 0, 7, 0, 2]])
def test01_enumerate_matches_numpy_repeat(counts):
    """Against numpy: the pairs of items with counts, empty items at the start, in runs in the middle
    and at the end, are ``np.repeat(arange(n), counts)`` with k counting from 0 in each item. The
    bugs: an empty item that shares its start with the next one owning that item's pairs, or a
    trailing empty item (start = total) marking past the end."""
    counts = np.array(counts, np.uint32)
    owner, local = _enumerate(to_device(counts, "UInt32"))
    starts = np.cumsum(counts) - counts
    expected_owner = np.repeat(np.arange(len(counts)), counts)
    np.testing.assert_array_equal(to_numpy(owner), expected_owner)
    np.testing.assert_array_equal(to_numpy(local), np.arange(counts.sum()) - starts[expected_owner])


def test02_enumerate_nothing():
    """All counts zero: no pairs (None, None), as the depth test expects to return early."""
    assert _enumerate(to_device(np.zeros(4, np.uint32), "UInt32")) == (None, None)


@pytest.mark.parametrize("method, ss", [("box_projected", 1), ("per_pixel_eye", 2), ("wyman2005", 1),
                                        ("refract_sphere", 1), ("glossy_box", 1)])
def test03_branch_on_coverage_matches_shading_every_sample(method, ss):
    """Against the frame shaded everywhere: with drjit's symbolic conditionals off, the coverage branch
    runs both sides on every sample and selects (the renderer's former single pass); symbolic, a
    packet of samples all on one side skips the other. The image must not change (1e-6: the kernels
    differ), the coverage not at all. The bugs: a side's result at a sample depending on work done
    at other samples of the kernel (a scatter read back by a gather), which skipped packets no
    longer do, or a value made inside one side used after the branch."""
    renderer = Renderer(_scene())
    branched = renderer.render(method, ss=ss)
    with dr.scoped_set_flag(dr.JitFlag.SymbolicConditionals, False):
        everywhere = renderer.render(method, ss=ss)
    assert 0 < branched.mask.mean() < 1
    np.testing.assert_array_equal(branched.coverage, everywhere.coverage)
    np.testing.assert_allclose(branched.image, everywhere.image, rtol=0, atol=1e-6)


@pytest.mark.parametrize("enabled", [False, True])
def test04_frame_launches_counts_one_frame_and_restores_the_flag(enabled):
    """Against drjit's kernel history recorded by the test around one frame of its own: the same
    launches, by kind, and the history flag as it was. The bugs: counting the first frame's prepare
    or compilation, or leaving the history on (every later launch then pays for its record)."""
    renderer = Renderer(_scene())
    renderer.render("box_projected")
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        dr.kernel_history()
        renderer.render("box_projected")
        history = dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, enabled):
        counted = frame_launches(renderer, "box_projected")
        assert dr.flag(dr.JitFlag.KernelHistory) is enabled
    assert counted["total"] == len(history) == sum(counted["by_type"].values())
    assert counted["jit"] == sum(1 for entry in history if str(entry["type"]).endswith(".JIT")) >= 2
