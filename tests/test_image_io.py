"""Tests of envmap_core.image_io: sRGB curves, PNG/JPEG/EXR reading and atomic writing."""

import os
import struct
import zlib

import imageio.v3 as iio
import numpy as np
import OpenEXR
import pytest

from envmap_core.image_io import (
    ImageError, check_finite, linear_to_srgb, read_image, srgb_to_linear, write_image,
)


def write_png16(path, pixels):
    """A 16-bit PNG of uint16 pixels [H, W, C] (C = 1 grey, 3 RGB), written byte by byte."""
    height, width, channels = pixels.shape
    rows = b"".join(b"\x00" + pixels[i].astype(">u2").tobytes() for i in range(height))

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 16, {1: 0, 3: 2}[channels], 0, 0, 0)
    with open(path, "wb") as file:
        file.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows))
                   + chunk(b"IEND", b""))


def write_exr_channels(path, channels):
    with OpenEXR.File({"type": OpenEXR.scanlineimage}, channels) as file:
        file.write(str(path))


# -- sRGB curves --------------------------------------------------------------------------------

def test01_srgb_golden_values():
    # IEC 61966-2-1: 1.055 * 0.5 ** (1 / 2.4) - 0.055 = 0.7353569..., 0.04045 / 12.92 = 0.0031308...
    assert float(linear_to_srgb(0.5)) == pytest.approx(0.7353569, abs=1e-7)
    assert float(srgb_to_linear(0.04045)) == pytest.approx(0.0031308, abs=1e-7)
    assert float(srgb_to_linear(0.7353569)) == pytest.approx(0.5, abs=3e-7)
    assert linear_to_srgb([0.0, 1.0]).tolist() == [0.0, 1.0]
    assert srgb_to_linear([0.0, 1.0]).tolist() == [0.0, 1.0]
    assert linear_to_srgb(np.zeros((2, 3))).dtype == np.float32


def test02_srgb_curves_are_inverse_and_continuous():
    x = np.linspace(0, 1, 100001)
    assert np.abs(srgb_to_linear(linear_to_srgb(x)) - x).max() < 1e-6      # measured 1.2e-7
    # the two pieces meet at the knee
    for curve, knee in ((linear_to_srgb, 0.0031308), (srgb_to_linear, 0.04045)):
        assert float(curve(knee + 1e-9)) == pytest.approx(float(curve(knee)), abs=1e-6)
    assert np.all(np.diff(linear_to_srgb(x)) >= 0)


# -- round trips ---------------------------------------------------------------------------------

def test03_exr_round_trip_is_exact(tmp_path):
    image = np.random.default_rng(3).normal(0, 100, size=(7, 5, 3)).astype(np.float32)
    write_image(tmp_path / "a.exr", image)
    back = read_image(tmp_path / "a.exr")
    assert back.dtype == np.float32 and np.array_equal(back, image)


def test04_png_round_trip_within_one_code(tmp_path):
    image = np.random.default_rng(4).uniform(0, 1, size=(16, 9, 3)).astype(np.float32)
    write_image(tmp_path / "a.png", image)
    back = read_image(tmp_path / "a.png")
    assert back.shape == (16, 9, 3) and back.dtype == np.float32
    assert np.abs(linear_to_srgb(back) - linear_to_srgb(image)).max() <= 0.5 / 255 + 1e-6   # rounding
    write_image(tmp_path / "b.png", np.full((2, 2, 3), [-1.0, 2.0, np.nan]))
    assert read_image(tmp_path / "b.png")[0, 0].tolist() == [0.0, 1.0, 0.0]


def test05_overwrite_replaces_the_file(tmp_path):
    write_image(tmp_path / "a.exr", np.zeros((2, 2, 3)))
    write_image(tmp_path / "a.exr", np.ones((3, 4, 3)))
    assert np.array_equal(read_image(tmp_path / "a.exr"), np.ones((3, 4, 3)))
    assert os.listdir(tmp_path) == ["a.exr"]


# -- reading variants ----------------------------------------------------------------------------

def test06_grey_alpha_and_jpeg(tmp_path):
    grey = np.array([[0, 128, 255]], np.uint8)
    iio.imwrite(tmp_path / "grey.png", grey)
    image = read_image(tmp_path / "grey.png")
    assert image.shape == (1, 3, 3) and np.array_equal(image[..., 0], image[..., 2])
    assert np.allclose(image[0, :, 0], srgb_to_linear(grey[0] / 255), atol=1e-7)
    rgba = np.zeros((2, 2, 4), np.uint8)
    rgba[..., 0], rgba[..., 3] = 255, 10
    iio.imwrite(tmp_path / "rgba.png", rgba)
    assert read_image(tmp_path / "rgba.png")[0, 0].tolist() == [1.0, 0.0, 0.0]
    iio.imwrite(tmp_path / "a.jpg", np.full((8, 8, 3), 200, np.uint8))
    assert np.allclose(read_image(tmp_path / "a.jpg"), srgb_to_linear(200 / 255), atol=0.01)


def test07_16bit_grey_png_full_precision(tmp_path):
    write_png16(tmp_path / "g16.png", np.array([[[0], [1000], [65535]]], np.uint16))
    image = read_image(tmp_path / "g16.png")
    assert np.allclose(image[0, :, 1], srgb_to_linear(np.array([0, 1000, 65535]) / 65535), atol=1e-7)


def test08_16bit_colour_png_is_rejected(tmp_path):
    # Pillow would truncate it to 8 bits without a word
    write_png16(tmp_path / "rgb16.png", np.full((2, 2, 3), 1000, np.uint16))
    with pytest.raises(ImageError, match=r"rgb16\.png: 16-bit colour PNG"):
        read_image(tmp_path / "rgb16.png")


def test09_exr_channels(tmp_path):
    luminance = np.arange(6, dtype=np.float16).reshape(2, 3)
    write_exr_channels(tmp_path / "y.exr", {"Y": luminance})
    image = read_image(tmp_path / "y.exr")
    assert image.dtype == np.float32 and image.shape == (2, 3, 3)
    assert np.array_equal(image[..., 2], luminance.astype(np.float32))
    rgba = {name: np.full((2, 2), k, np.float32) for k, name in enumerate("RGBA")}
    write_exr_channels(tmp_path / "rgba.exr", rgba)
    assert read_image(tmp_path / "rgba.exr")[0, 0].tolist() == [0.0, 1.0, 2.0]
    write_exr_channels(tmp_path / "z.exr", {"Z": np.zeros((2, 2), np.float32)})
    with pytest.raises(ImageError, match=r"z\.exr: OpenEXR file has no R, G, B or Y channels \(has Z\)"):
        read_image(tmp_path / "z.exr")


# -- errors --------------------------------------------------------------------------------------

@pytest.mark.parametrize("name, content, match", [
    ("missing.png", None, "no such file"),
    ("image.tif", b"II*\x00", "unknown image format '.tif'"),
    ("garbage.png", b"not a png", "unreadable image"),
    ("garbage.exr", b"not an exr", "unreadable OpenEXR file"),
])
def test10_read_errors_name_the_path(tmp_path, name, content, match):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(ImageError, match=match) as error:
        read_image(path)
    assert str(error.value).startswith(f"{path}: ") and "\n" not in str(error.value)


@pytest.mark.parametrize("name, image, match", [
    ("a.tif", np.zeros((2, 2, 3)), "cannot write image format '.tif'"),
    ("a.png", np.zeros((2, 2)), r"expected an image of shape \[H, W, 3\]"),
    ("missing/a.exr", np.zeros((2, 2, 3)), "cannot write"),
    ("missing/a.png", np.zeros((2, 2, 3)), "cannot write"),
    ("folder.exr", np.zeros((2, 2, 3)), "cannot write"),     # fails in os.replace, after writing
    ("folder.png", np.zeros((2, 2, 3)), "cannot write"),
])
def test11_failed_write_leaves_no_temporary(tmp_path, name, image, match):
    (tmp_path / "folder.exr").mkdir()
    (tmp_path / "folder.png").mkdir()
    path = tmp_path / name
    with pytest.raises(ImageError, match=match) as error:
        write_image(path, image)
    assert str(error.value).startswith(f"{path}: ") and ".tmp" not in str(error.value)
    assert sorted(os.listdir(tmp_path)) == ["folder.exr", "folder.png"]
    assert os.listdir(tmp_path / "folder.exr") == []


def test12_check_finite():
    image = np.zeros((4, 4, 3), np.float32)
    check_finite(image, "sky.exr")
    image[0, 0, 1], image[2, 3] = np.nan, np.inf
    with pytest.raises(ImageError, match=r"^sky\.exr: 2 NaN/Inf pixels$"):
        check_finite(image, "sky.exr")
