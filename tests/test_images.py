"""Image I/O: known-value files written by hand, round trips, real maps, and broken files.

Tolerances are stated per case; "exact" means bit-identical float32.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import struct

import cv2
import numpy as np
import OpenEXR
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from invlight import io as images
from invlight.color import linear_to_srgb, srgb_to_linear, tonemap
from invlight.errors import InvlightError
from invlight.io import (
    read_image,
    read_image_with_info,
    read_normal_map,
    write_exr,
    write_hdr,
    write_image,
    write_pfm,
    write_png,
    write_preview,
)


def srgb_formula(code: int, top: int) -> float:
    """IEC 61966-2-1 decoding in Python floats, the oracle for the vectorised version."""
    c = code / top
    return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4


def planes(image, names):
    """Channel dict for OpenEXR.File. Contiguous copies: the 3.5 bindings ignore the strides
    of a non-contiguous view and write scrambled pixels."""
    return {name: np.ascontiguousarray(image[..., k]) for k, name in enumerate(names)}


def random_image(shape, *, scale=1.0, seed=0):
    return (np.random.default_rng(seed).random(shape) * scale).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# sRGB


def test_srgb_to_linear_matches_formula_at_codes():
    # Codes 10 and 11 straddle the 0.04045 threshold (10.31 in 8 bits).
    for top in (255, 65535):
        codes = np.array([0, 1, 10, 11, 64, 128, 200, top], dtype=np.float64)
        got = srgb_to_linear(codes / top)
        expected = np.array([srgb_formula(int(c), top) for c in codes])
        np.testing.assert_allclose(got, expected, rtol=1e-15, atol=0)


def test_linear_to_srgb_inverts_srgb_to_linear():
    x = np.linspace(-1.0, 2.0, 10001)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(x)), x, rtol=0, atol=1e-12)
    # Known anchors: 0.5 linear is code 0.735357 (188 of 255), 0.0031308 → 0.04045.
    assert linear_to_srgb(np.float64(0.5)) == pytest.approx(1.055 * 0.5 ** (1 / 2.4) - 0.055, abs=1e-15)
    assert linear_to_srgb(np.float64(0.0031308)) == pytest.approx(0.04045, abs=1e-6)
    assert linear_to_srgb(np.float32(0.25)).dtype == np.float32


def test_png_codes_are_linearised_exactly(tmp_path):
    # Written with OpenCV directly (not write_png) so the reader is checked on its own.
    codes8 = np.array([[[0, 10, 11], [128, 200, 255]]], dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), codes8[..., ::-1])
    image, info = read_image_with_info(tmp_path / "a.png")
    expected = np.array([[[srgb_formula(int(c), 255) for c in px] for px in row] for row in codes8])
    assert image.dtype == np.float32 and image.shape == (1, 2, 3)
    np.testing.assert_array_equal(image, expected.astype(np.float32))  # exact: one rounding
    assert info.kind == "png" and info.bit_depth == 8 and info.encoding == "srgb"
    np.testing.assert_array_equal(info.saturated, [[False, True]])

    codes16 = np.array([[[0, 1000, 30000], [65535, 7, 40000]]], dtype=np.uint16)
    cv2.imwrite(str(tmp_path / "b.png"), codes16[..., ::-1])
    image, info = read_image_with_info(tmp_path / "b.png")
    assert info.bit_depth == 16  # 16-bit stays 16-bit
    expected = np.array([[[srgb_formula(int(c), 65535) for c in px] for px in row] for row in codes16])
    np.testing.assert_array_equal(image, expected.astype(np.float32))
    np.testing.assert_array_equal(info.saturated, [[False, True]])

    linear = read_image(tmp_path / "b.png", colorspace="linear")
    np.testing.assert_array_equal(linear, (codes16 / np.float32(65535)).astype(np.float32))


def test_png_grey_and_alpha(tmp_path):
    grey = np.array([[0, 128], [255, 64]], dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "g.png"), grey)
    image, info = read_image_with_info(tmp_path / "g.png")
    assert image.shape == (2, 2, 3) and info.original_channels == ("Y",)
    np.testing.assert_array_equal(image[..., 0], image[..., 2])
    assert image[0, 1, 0] == np.float32(srgb_formula(128, 255))
    assert read_image(tmp_path / "g.png", channels=1).shape == (2, 2, 1)
    np.testing.assert_array_equal(info.saturated, [[False, False], [True, False]])

    rgba = np.array([[[10, 20, 30, 255], [40, 50, 60, 51]]], dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), rgba[..., [2, 1, 0, 3]])
    image, info = read_image_with_info(tmp_path / "a.png", channels=4)
    assert info.original_channels == ("R", "G", "B", "A")
    # Alpha is linear coverage, never sRGB-decoded; alpha 255 does not count as saturated.
    np.testing.assert_array_equal(image[..., 3], np.float32([[1.0, 51 / 255]]))
    assert image[0, 0, 0] == np.float32(srgb_formula(10, 255))
    assert not info.saturated.any()
    with pytest.raises(InvlightError, match="channels=1 needs a grey"):
        read_image(tmp_path / "a.png", channels=1)


@pytest.mark.parametrize("bit_depth", [8, 16])
def test_write_png_round_trip(tmp_path, bit_depth):
    image = random_image((6, 9, 3))
    write_png(tmp_path / "x.png", image, bit_depth=bit_depth)
    stored = cv2.imread(str(tmp_path / "x.png"), cv2.IMREAD_UNCHANGED)
    assert stored.dtype == (np.uint8 if bit_depth == 8 else np.uint16)
    back = read_image(tmp_path / "x.png")
    top = 2**bit_depth - 1
    # Quantisation: within half a code step in the encoded domain (plus float32 rounding).
    error = np.abs(linear_to_srgb(back.astype(np.float64)) - linear_to_srgb(image.astype(np.float64)))
    assert error.max() <= 0.5 / top + 1e-6
    # Linear encoding reads back with colorspace="linear" to within half a code.
    write_png(tmp_path / "l.png", image, bit_depth=bit_depth, encoding="linear")
    back = read_image(tmp_path / "l.png", colorspace="linear")
    assert np.abs(back - image).max() <= 0.5 / top + 1e-6


def test_write_png_clips_like_a_camera(tmp_path):
    image = np.array([[[2.0, 0.5, -0.1]]], dtype=np.float32)
    write_png(tmp_path / "c.png", image)
    _, info = read_image_with_info(tmp_path / "c.png")
    assert info.saturated[0, 0]
    assert cv2.imread(str(tmp_path / "c.png"))[0, 0, ::-1].tolist() == [255, 188, 0]
    with pytest.raises(InvlightError, match=r"\[0, 1\]"):
        write_png(tmp_path / "d.png", image, clip=False)
    assert not (tmp_path / "d.png").exists()


def test_jpeg_reads_as_srgb(tmp_path):
    flat = np.full((8, 8, 3), 128, np.uint8)
    cv2.imwrite(str(tmp_path / "f.jpg"), flat)
    image, info = read_image_with_info(tmp_path / "f.jpg")
    assert info.kind == "jpeg" and info.bit_depth == 8
    # A flat grey block survives JPEG exactly (DC only).
    np.testing.assert_array_equal(image, np.float32(srgb_formula(128, 255)))


def test_jpeg_exif_orientation_is_applied(tmp_path):
    from PIL import Image

    stored = np.zeros((16, 32, 3), np.uint8)
    stored[:8, :8] = 255  # white block top-left as stored
    exif = Image.Exif()
    exif[0x0112] = 6  # "rotate 90° clockwise to display"
    Image.fromarray(stored).save(tmp_path / "o.jpg", exif=exif, quality=95)
    image = read_image(tmp_path / "o.jpg")
    assert image.shape == (32, 16, 3)  # as displayed: rotated
    assert image[:8, -8:].mean() > 0.95 and image[:8, :8].mean() < 0.05  # block now top-right


def test_clip_level_marks_saturated(tmp_path):
    image = np.array([[[0.2, 0.3, 0.4], [0.9, 0.1, 0.1]]], dtype=np.float32)
    write_exr(tmp_path / "c.exr", image)
    assert read_image_with_info(tmp_path / "c.exr")[1].saturated is None
    _, info = read_image_with_info(tmp_path / "c.exr", clip_level=0.8)
    np.testing.assert_array_equal(info.saturated, [[False, True]])
    write_png(tmp_path / "c.png", np.array([[[1.0, 0, 0], [0.5, 0.5, 0.5]]]))
    _, info = read_image_with_info(tmp_path / "c.png", clip_level=0.2)  # OR with the top code
    np.testing.assert_array_equal(info.saturated, [[True, True]])
    with pytest.raises(InvlightError, match="clip_level must be"):
        read_image(tmp_path / "c.png", clip_level=-1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        info.kind = "exr"


def test_tiff_16_bit_and_float(tmp_path):
    codes = np.array([[[100, 20000, 65535]]], dtype=np.uint16)
    cv2.imwrite(str(tmp_path / "a.tif"), codes[..., ::-1])
    image, info = read_image_with_info(tmp_path / "a.tif")
    assert info.kind == "tiff" and info.bit_depth == 16 and info.saturated[0, 0]
    assert image[0, 0, 1] == np.float32(srgb_formula(20000, 65535))
    values = np.array([[[0.25, 3.5, 1000.0]]], dtype=np.float32)
    cv2.imwrite(str(tmp_path / "f.tif"), values[..., ::-1])
    image, info = read_image_with_info(tmp_path / "f.tif")
    assert info.bit_depth is None and info.encoding == "linear"
    np.testing.assert_array_equal(image, values)


# ---------------------------------------------------------------------------------------------
# OpenEXR


def test_exr_float_round_trip_is_exact(tmp_path):
    image = random_image((5, 7, 3), scale=5000.0)
    write_exr(tmp_path / "f.exr", image)
    back, info = read_image_with_info(tmp_path / "f.exr")
    np.testing.assert_array_equal(back, image)
    assert info.kind == "exr" and info.bit_depth is None and info.saturated is None
    assert info.original_channels == ("B", "G", "R")
    exr = OpenEXR.File(str(tmp_path / "f.exr"), separate_channels=True)
    assert exr.channels()["R"].pixels.dtype == np.float32


def test_exr_half_round_trip_and_range(tmp_path):
    image = random_image((4, 6, 3), scale=60000.0)
    write_exr(tmp_path / "h.exr", image, half=True)
    exr = OpenEXR.File(str(tmp_path / "h.exr"), separate_channels=True)
    assert exr.channels()["G"].pixels.dtype == np.float16
    back = read_image(tmp_path / "h.exr")
    # Exactly the float16 rounding of the input (relative error ≤ 2^-11).
    np.testing.assert_array_equal(back, image.astype(np.float16).astype(np.float32))
    assert np.all(np.abs(back - image) <= image * 2.0**-11)
    with pytest.raises(InvlightError, match="float16 maximum"):
        write_exr(tmp_path / "big.exr", image * 2, half=True)
    assert not (tmp_path / "big.exr").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["h.exr"]  # no temporary left behind


def test_exr_envmap_attribute_round_trip(tmp_path):
    image = random_image((6, 1, 3)).repeat(1, axis=1)
    write_exr(tmp_path / "c.exr", np.ones((12, 2, 3), np.float32), header={"envmap": "cube"})
    _, info = read_image_with_info(tmp_path / "c.exr")
    assert info.header["envmap"] == "cube"
    write_exr(tmp_path / "l.exr", image, header={"envmap": "latlong", "comments": "from a test"})
    _, info = read_image_with_info(tmp_path / "l.exr")
    assert info.header["envmap"] == "latlong" and info.header["comments"] == "from a test"
    with pytest.raises(InvlightError, match="envmap must be"):
        write_exr(tmp_path / "bad.exr", image, header={"envmap": "sphere"})
    write_exr(tmp_path / "p.exr", image, header={"compression": "piz", "exposure": 2.5, "frames": 3})
    _, info = read_image_with_info(tmp_path / "p.exr")
    assert info.header["compression"] == "PIZ_COMPRESSION"
    assert info.header["exposure"] == 2.5 and info.header["frames"] == 3
    with pytest.raises(InvlightError, match=r"header\['channels'\] is set by write_exr"):
        write_exr(tmp_path / "bad.exr", image, header=info.header)
    with pytest.raises(InvlightError, match=r"header\['list'\] must be a str, int or float; got list"):
        write_exr(tmp_path / "bad.exr", image, header={"list": [1, 2]})
    with pytest.raises(InvlightError, match="compression must name"):
        write_exr(tmp_path / "bad.exr", image, header={"compression": "gzip9"})
    assert not (tmp_path / "bad.exr").exists()


def test_exr_grey_alpha_and_layers(tmp_path):
    y = random_image((3, 4), scale=10)
    exr = OpenEXR.File({"compression": OpenEXR.PIZ_COMPRESSION}, {"Y": y})
    exr.write(str(tmp_path / "y.exr"))
    image, info = read_image_with_info(tmp_path / "y.exr")
    assert image.shape == (3, 4, 3) and info.original_channels == ("Y",)
    for c in range(3):
        np.testing.assert_array_equal(image[..., c], y)

    rgba = random_image((3, 4, 4))
    write_exr(tmp_path / "a.exr", rgba)
    np.testing.assert_array_equal(read_image(tmp_path / "a.exr"), rgba[..., :3])  # A dropped
    np.testing.assert_array_equal(read_image(tmp_path / "a.exr", channels=4), rgba)
    with_ones = read_image(tmp_path / "y.exr", channels=4)
    np.testing.assert_array_equal(with_ones[..., 3], np.ones((3, 4), np.float32))

    layered = {"diffuse.R": y, "diffuse.G": 2 * y, "diffuse.B": 3 * y, "depth.Z": y}
    OpenEXR.File({}, layered).write(str(tmp_path / "layer.exr"))
    image, info = read_image_with_info(tmp_path / "layer.exr")
    np.testing.assert_array_equal(image[..., 2], 3 * y)
    assert info.header["layer"] == "diffuse"
    ambiguous = {**layered, "specular.R": y, "specular.G": y, "specular.B": y}
    OpenEXR.File({}, ambiguous).write(str(tmp_path / "two.exr"))
    with pytest.raises(InvlightError, match="several layers.*diffuse, specular"):
        read_image(tmp_path / "two.exr")
    OpenEXR.File({}, {"Z": y}).write(str(tmp_path / "z.exr"))
    with pytest.raises(InvlightError, match="z.exr: expected R, G, B or Y.*the file has Z"):
        read_image(tmp_path / "z.exr")
    with pytest.raises(InvlightError, match="colorspace='srgb' applies to 8/16-bit"):
        read_image(tmp_path / "y.exr", colorspace="srgb")


def test_exr_unsupported_content(tmp_path):
    ones = np.ones((4, 6), np.uint32)
    OpenEXR.File({}, {"R": ones, "G": ones, "B": ones}).write(str(tmp_path / "u.exr"))
    with pytest.raises(InvlightError, match="u.exr: channel R holds uint32 values; expected half or float"):
        read_image(tmp_path / "u.exr")
    half = np.ones((4, 6), np.float16)
    OpenEXR.File({}, {"Y": half, "RY": half, "BY": half}).write(str(tmp_path / "yc.exr"))
    with pytest.raises(InvlightError, match="yc.exr: luminance/chroma EXR"):
        read_image(tmp_path / "yc.exr")


finite_float32 = st.floats(width=32, allow_nan=False, allow_infinity=False, allow_subnormal=True)


@settings(max_examples=25, deadline=None)
@given(
    hnp.arrays(np.float32, hnp.array_shapes(min_dims=3, max_dims=3, min_side=1, max_side=6).map(
        lambda shape: shape[:2] + (3,)), elements=finite_float32)
)
def test_exr_and_pfm_store_any_finite_float32_exactly(tmp_path_factory, image):
    # Extremes included: ±3.4e38, subnormals, −0.0 (compared bitwise).
    folder = tmp_path_factory.mktemp("any")
    for name in ("a.exr", "a.pfm"):
        write_image(folder / name, image)
        back = read_image(folder / name)
        np.testing.assert_array_equal(back.view(np.uint32), image.view(np.uint32))


def test_exr_tiled_written_here(tmp_path):
    # Tiled half (the bindings write one level only; a mip-mapped file written by them has an
    # incomplete chunk table, so the mip-mapped read is checked on the real Stage maps).
    image = random_image((40, 70, 3), scale=4000.0).astype(np.float16)
    tiles = OpenEXR.TileDescription()
    tiles.xSize, tiles.ySize, tiles.mode = 16, 16, OpenEXR.ONE_LEVEL
    header = {"type": OpenEXR.tiledimage, "tiles": tiles, "compression": OpenEXR.ZIP_COMPRESSION}
    OpenEXR.File(header, planes(image, "RGB")).write(str(tmp_path / "t.exr"))
    back, info = read_image_with_info(tmp_path / "t.exr")
    np.testing.assert_array_equal(back, image.astype(np.float32))
    assert info.header["type"] == "tiledimage"


def test_exr_nonfinite_is_an_error_unless_allowed(tmp_path):
    image = np.ones((2, 3, 3), np.float32)
    image[1, 2, 0] = np.inf
    OpenEXR.File({}, planes(image, "RGB")).write(str(tmp_path / "n.exr"))
    with pytest.raises(InvlightError, match=r"n.exr: 1 values are NaN or Inf \(first at row 1, column 2\)"):
        read_image(tmp_path / "n.exr")
    assert np.isinf(read_image(tmp_path / "n.exr", allow_nonfinite=True)[1, 2, 0])


# ---------------------------------------------------------------------------------------------
# Radiance .hdr: a hand-written RGBE encoder and decoder are the oracles.


def rgbe_file(pixels: np.ndarray, *, rle: bool) -> bytes:
    """A Radiance file of given RGBE bytes (H, W, 4) uint8, flat or new-style RLE."""
    height, width, _ = pixels.shape
    out = bytearray(b"#?RADIANCE\n# hand-written\nFORMAT=32-bit_rle_rgbe\n\n")
    out += b"-Y %d +X %d\n" % (height, width)
    for row in pixels:
        if not rle:
            out += row.tobytes()
            continue
        out += bytes([2, 2, width >> 8, width & 255])
        for channel in range(4):
            values = row[:, channel].tolist()
            index = 0
            while index < width:
                run = 1
                while index + run < width and run < 127 and values[index + run] == values[index]:
                    run += 1
                if run >= 3:
                    out += bytes([128 + run, values[index]])
                    index += run
                else:
                    literal = values[index : index + min(128, width - index)]
                    # stop the literal before a run of three
                    stop = len(literal)
                    for k in range(len(literal) - 2):
                        if literal[k] == literal[k + 1] == literal[k + 2]:
                            stop = max(k, 1)
                            break
                    out += bytes([stop]) + bytes(literal[:stop])
                    index += stop
    return bytes(out)


def rgbe_decode(rgbe: np.ndarray, *, centre: bool) -> np.ndarray:
    """(H, W, 4) RGBE bytes → float64 values, m·2^(e−136) or (m+½)·2^(e−136), 0 where e = 0."""
    mantissa = rgbe[..., :3].astype(np.float64) + (0.5 if centre else 0.0)
    scale = np.ldexp(1.0, rgbe[..., 3:].astype(np.int64) - 136)
    return np.where(rgbe[..., 3:] == 0, 0.0, mantissa * scale)


def rgbe_parse(data: bytes) -> np.ndarray:
    """A slow, obvious reader of flat and new-style RLE RGBE files → (H, W, 4) uint8."""
    header_end = data.index(b"\n\n") + 2
    size_end = data.index(b"\n", header_end)
    _, height, _, width = data[header_end:size_end].split()
    height, width = int(height), int(width)
    position = size_end + 1
    out = np.zeros((height, width, 4), np.uint8)
    for y in range(height):
        if data[position] == 2 and data[position + 1] == 2 and width >= 8:
            position += 4
            for channel in range(4):
                x = 0
                while x < width:
                    count = data[position]
                    if count > 128:
                        out[y, x : x + count - 128, channel] = data[position + 1]
                        x += count - 128
                        position += 2
                    else:
                        out[y, x : x + count, channel] = list(data[position + 1 : position + 1 + count])
                        x += count
                        position += 1 + count
        else:
            out[y] = np.frombuffer(data[position : position + 4 * width], np.uint8).reshape(width, 4)
            position += 4 * width
    return out


KNOWN_RGBE = np.array(
    [
        [[128, 64, 32, 129], [255, 0, 1, 136], [0, 0, 0, 0], [200, 100, 50, 130]],
        [[10, 20, 128, 140], [128, 128, 128, 128], [255, 255, 255, 150], [129, 3, 0, 100]],
    ],
    dtype=np.uint8,
)


@pytest.mark.parametrize("rle", [False, True])
def test_hdr_known_pixels_both_conventions(tmp_path, rle):
    # RLE scanlines need width ≥ 8: widen the 4-pixel rows with a repeated run.
    pixels = np.concatenate([KNOWN_RGBE, np.repeat(KNOWN_RGBE[:, :1], 8, axis=1)], axis=1)
    data = rgbe_file(pixels, rle=rle)
    assert (data.split(b"+X 12\n", 1)[1][:2] == b"\x02\x02") == rle
    (tmp_path / "k.hdr").write_bytes(data)
    opencv = read_image(tmp_path / "k.hdr", rgbe="opencv")
    radiance, info = read_image_with_info(tmp_path / "k.hdr")
    # OpenCV decodes m·2^(e−136): pixel (128, 64, 32, e=129) is (1, 0.5, 0.25).
    np.testing.assert_array_equal(opencv[0, 0], [1.0, 0.5, 0.25])
    np.testing.assert_array_equal(opencv, rgbe_decode(pixels, centre=False).astype(np.float32))
    # Radiance's (m+½)·2^(e−136): (128.5, 64.5, 32.5)/128; exact for normalised pixels.
    np.testing.assert_array_equal(radiance[0, 0], np.float32([128.5, 64.5, 32.5]) / 128)
    normalised = pixels[..., :3].max(axis=-1) >= 128
    np.testing.assert_array_equal(
        radiance[normalised], rgbe_decode(pixels, centre=True).astype(np.float32)[normalised]
    )
    assert info.header["rgbe_decode"] == "radiance" and info.header["comments"] == ["hand-written"]
    assert np.all(radiance[0, 2] == 0)  # e = 0 is black in both


@pytest.mark.shared_data
def test_hdr_real_file_against_slow_decoder(shared_data):
    path = shared_data / "envmaps" / "grace.hdr"  # 256×128, stb_image_write RLE
    rgbe = rgbe_parse(path.read_bytes())
    np.testing.assert_array_equal(
        read_image(path, rgbe="opencv"), rgbe_decode(rgbe, centre=False).astype(np.float32)
    )
    assert rgbe[..., :3].max(axis=-1)[rgbe[..., 3] > 0].min() >= 128  # normalised encoder
    np.testing.assert_array_equal(read_image(path), rgbe_decode(rgbe, centre=True).astype(np.float32))


@pytest.mark.parametrize("rle", [False, True])
def test_write_hdr_round_trip(tmp_path, rle):
    image = random_image((5, 12, 3), scale=1000.0, seed=3)
    write_hdr(tmp_path / "w.hdr", image, rle=rle)
    data = (tmp_path / "w.hdr").read_bytes()
    assert (data.split(b"+X 12\n", 1)[1][:2] == b"\x02\x02") == rle
    # OpenCV's own flat/RLE output decodes as the slow parser says, bit for bit.
    np.testing.assert_array_equal(
        read_image(tmp_path / "w.hdr", rgbe="opencv"),
        rgbe_decode(rgbe_parse(data), centre=False).astype(np.float32),
    )
    # The 8-bit mantissa of the brightest channel: OpenCV truncates when encoding, so the
    # centred decode is within half a step (≤ peak/256), the floor decode within one (≤ peak/128).
    peak = image.max(axis=-1, keepdims=True)
    assert np.all(np.abs(read_image(tmp_path / "w.hdr") - image) <= peak / 256 * 1.0001)
    assert np.all(np.abs(read_image(tmp_path / "w.hdr", rgbe="opencv") - image) <= peak / 128)
    with pytest.raises(InvlightError, match="negative"):
        write_hdr(tmp_path / "n.hdr", -image)


def test_hdr_never_accepts_an_8_bit_decode(tmp_path, monkeypatch):
    write_hdr(tmp_path / "a.hdr", np.ones((2, 8, 3), np.float32))
    # If OpenCV ever decoded an HDR to 8 bits (wrong flags, codec change), the reader refuses.
    monkeypatch.setattr(cv2, "imread", lambda *args: np.ones((2, 8, 3), np.uint8))
    with pytest.raises(InvlightError, match="a.hdr: Radiance file decoded to uint8, expected float32"):
        read_image(tmp_path / "a.hdr")


def test_hdr_header_errors(tmp_path):
    good = rgbe_file(KNOWN_RGBE, rle=False)
    (tmp_path / "o.hdr").write_bytes(good.replace(b"-Y 2 +X 4", b"+Y 2 +X 4"))
    with pytest.raises(InvlightError, match="o.hdr: Radiance orientation '\\+Y 2 \\+X 4' is not supported"):
        read_image(tmp_path / "o.hdr")
    (tmp_path / "x.hdr").write_bytes(good.replace(b"32-bit_rle_rgbe", b"32-bit_rle_xyze"))
    with pytest.raises(InvlightError, match="FORMAT=32-bit_rle_xyze is not supported"):
        read_image(tmp_path / "x.hdr")
    (tmp_path / "s.hdr").write_bytes(good.replace(b"-Y 2 +X 4", b"-Y 2 +X 5"))
    with pytest.raises(InvlightError, match="s.hdr: OpenCV could not decode"):
        read_image(tmp_path / "s.hdr")


# ---------------------------------------------------------------------------------------------
# PFM


def test_pfm_big_endian_by_hand_is_flipped(tmp_path):
    # 2 wide, 3 tall; stored bottom row first: the first floats in the file are row 2.
    rows_bottom_up = [[(1, 2, 3), (4, 5, 6)], [(7, 8, 9), (10, 11, 12)], [(13, 14, 15), (16, 17, 18)]]
    body = b"".join(struct.pack(">3f", *px) for row in rows_bottom_up for px in row)
    (tmp_path / "b.pfm").write_bytes(b"PF\n2 3\n1.0\n" + body)
    image, info = read_image_with_info(tmp_path / "b.pfm")
    assert image.shape == (3, 2, 3) and image.dtype == np.float32
    np.testing.assert_array_equal(image[0], [[13, 14, 15], [16, 17, 18]])  # top = last stored
    np.testing.assert_array_equal(image[2, 1], [4, 5, 6])
    assert info.header == {"scale": 1.0, "byte_order": "big"}

    grey = struct.pack("<4f", 0.5, 1.5, 2.5, 3.5)
    (tmp_path / "g.pfm").write_bytes(b"Pf\n2 2\n-1.0\n" + grey)
    image = read_image(tmp_path / "g.pfm")
    np.testing.assert_array_equal(image[..., 0], [[2.5, 3.5], [0.5, 1.5]])
    np.testing.assert_array_equal(image[..., 1], image[..., 0])


@pytest.mark.parametrize("byte_order", ["little", "big"])
@pytest.mark.parametrize("count", [1, 3])
def test_pfm_round_trip(tmp_path, byte_order, count):
    image = random_image((4, 5, count), scale=1e4) - 100
    write_pfm(tmp_path / "r.pfm", image, byte_order=byte_order)
    data = (tmp_path / "r.pfm").read_bytes()
    assert data.startswith(b"PF\n5 4\n" if count == 3 else b"Pf\n5 4\n")
    assert (b"\n-1.0\n" in data[:20]) == (byte_order == "little")
    channels = 3 if count == 3 else 1
    np.testing.assert_array_equal(read_image(tmp_path / "r.pfm", channels=channels), image)


@pytest.mark.parametrize("byte_order", ["little", "big"])
def test_pfm_reader_agrees_with_opencv(tmp_path, byte_order):
    # OpenCV's independent PFM decoder (float32, bottom-up, both byte orders) as the oracle.
    image = random_image((7, 5, 3), scale=1e3, seed=4)
    write_pfm(tmp_path / "o.pfm", image, byte_order=byte_order)
    oracle = cv2.imread(str(tmp_path / "o.pfm"), cv2.IMREAD_UNCHANGED)[..., ::-1]
    np.testing.assert_array_equal(read_image(tmp_path / "o.pfm"), oracle)


def test_pfm_broken_files(tmp_path):
    good = b"PF\n2 2\n-1.0\n" + np.zeros(12, "<f4").tobytes()
    (tmp_path / "t.pfm").write_bytes(good[:-5])
    with pytest.raises(InvlightError, match=r"t.pfm: PFM file is truncated: 2×2×3 float32 need 48 bytes"):
        read_image(tmp_path / "t.pfm")
    (tmp_path / "l.pfm").write_bytes(good + b"xx")
    with pytest.raises(InvlightError, match="longer than its header says"):
        read_image(tmp_path / "l.pfm")
    (tmp_path / "z.pfm").write_bytes(good.replace(b"-1.0", b"0.0\n"))
    with pytest.raises(InvlightError, match="non-zero"):
        read_image(tmp_path / "z.pfm")
    (tmp_path / "h.pfm").write_bytes(b"PF\nbanana\n")
    with pytest.raises(InvlightError, match="PFM header"):
        read_image(tmp_path / "h.pfm")
    nan = b"Pf\n1 1\n-1.0\n" + np.array([np.nan], "<f4").tobytes()
    (tmp_path / "n.pfm").write_bytes(nan)
    with pytest.raises(InvlightError, match="NaN or Inf"):
        read_image(tmp_path / "n.pfm")
    assert np.isnan(read_image(tmp_path / "n.pfm", allow_nonfinite=True)).all()


# ---------------------------------------------------------------------------------------------
# Real maps in ../shared/data


@pytest.mark.shared_data
def test_real_exr_maps(shared_data):
    envmaps = shared_data / "envmaps"
    image, info = read_image_with_info(envmaps / "StageEnvLatLong.exr")
    assert image.shape == (500, 1000, 3) and image.dtype == np.float32
    assert info.header["envmap"] == "latlong" and info.header["type"] == "tiledimage"
    # The peak as float32, not float16-overflowed; the sum in float32 is finite.
    assert image.max() == 4096.0 and np.isfinite(image.sum(dtype=np.float32))
    assert image.min() >= 0
    image, info = read_image_with_info(envmaps / "StageEnvCube.exr")
    assert image.shape == (1536, 256, 3) and info.header["envmap"] == "cube"
    assert image.max() == 4096.0
    image, info = read_image_with_info(envmaps / "grace_cross.exr")  # PIZ scanline
    assert image.shape == (1024, 768, 3) and "envmap" not in info.header
    assert info.header["compression"] == "PIZ_COMPRESSION"
    np.testing.assert_array_equal(image.reshape(-1, 3).max(axis=0), [2352.0, 1904.0, 712.0])
    image = read_image(envmaps / "grace_latlong.exr")
    assert image.shape == (512, 1024, 3) and 0 < image.min() and image.max() < 100


@pytest.mark.shared_data
def test_real_hdr_maps(shared_data):
    expected = {
        "probes/grace_probe.hdr": (1000, 1000),
        "probes/rnl_probe.hdr": (900, 900),
        "probes/campus_probe.hdr": (640, 640),
        "envmaps/venice_sunset_1k.hdr": (512, 1024),
        "envmaps/grace.hdr": (128, 256),
    }
    for name, size in expected.items():
        image, info = read_image_with_info(shared_data / name)
        assert image.shape == size + (3,) and image.dtype == np.float32, name
        assert image.min() >= 0 and image.max() > 100, name  # HDR range, not an 8-bit decode
    _, info = read_image_with_info(shared_data / "envmaps/venice_sunset_1k.hdr")
    assert info.header["GAMMA"] == "1" and info.header["comments"] == ["Made with Adobe Photoshop"]
    _, info = read_image_with_info(shared_data / "probes/grace_probe.hdr")
    assert info.header["EXPOSURE"] == "1.0000000000000" and info.header["resolution"] == "-Y 1000 +X 1000"


# ---------------------------------------------------------------------------------------------
# Errors


def test_clear_errors_for_bad_paths(tmp_path):
    with pytest.raises(InvlightError, match="missing.exr: no such file"):
        read_image(tmp_path / "missing.exr")
    (tmp_path / "folder.exr").mkdir()
    with pytest.raises(InvlightError, match="folder.exr: is a folder"):
        read_image(tmp_path / "folder.exr")
    (tmp_path / "x.bmp").write_bytes(b"BM")
    with pytest.raises(InvlightError, match=r"x.bmp: unknown image file suffix '.bmp'"):
        read_image(tmp_path / "x.bmp")
    (tmp_path / "e.hdr").write_bytes(b"")
    with pytest.raises(InvlightError, match="e.hdr: file is empty"):
        read_image(tmp_path / "e.hdr")
    write_png(tmp_path / "p.png", np.zeros((2, 2, 3)))
    (tmp_path / "p.exr").write_bytes((tmp_path / "p.png").read_bytes())
    with pytest.raises(InvlightError, match="p.exr: not an OpenEXR file .its content looks like a PNG"):
        read_image(tmp_path / "p.exr")
    with pytest.raises(InvlightError, match="colorspace must be"):
        read_image(tmp_path / "p.png", colorspace="rec709")
    with pytest.raises(InvlightError, match="channels must be"):
        read_image(tmp_path / "p.png", channels=2)


@pytest.mark.parametrize("fraction", [0.1, 0.5, 0.95])
def test_truncated_files(tmp_path, fraction):
    image = random_image((32, 40, 3), scale=100.0, seed=1)
    for name in ("t.exr", "t.hdr", "t.pfm", "t.png"):
        write_image(tmp_path / name, image)
        data = (tmp_path / name).read_bytes()
        cut = tmp_path / ("cut" + name[1:])
        cut.write_bytes(data[: int(len(data) * fraction)])
        with pytest.raises(InvlightError, match=str(cut.name)):
            read_image(cut)


@pytest.mark.shared_data
def test_truncated_real_files(tmp_path, shared_data):
    source = (shared_data / "envmaps" / "grace_cross.exr").read_bytes()
    (tmp_path / "cross.exr").write_bytes(source[: len(source) // 2])
    with pytest.raises(
        InvlightError,
        match=r"cross.exr: the pixel data of part 0 could not be decoded \(corrupt or truncated",
    ):
        read_image(tmp_path / "cross.exr")
    source = (shared_data / "probes" / "campus_probe.hdr").read_bytes()
    (tmp_path / "campus.hdr").write_bytes(source[:-100])
    with pytest.raises(InvlightError, match="campus.hdr: OpenCV could not decode the Radiance pixels"):
        read_image(tmp_path / "campus.hdr")


def test_writers_refuse_nonfinite_and_leave_nothing(tmp_path):
    image = np.ones((2, 2, 3), np.float32)
    image[0, 1, 2] = np.nan
    for name in ("a.exr", "a.pfm", "a.hdr", "a.png"):
        with pytest.raises(InvlightError, match="1 NaN or Inf"):
            write_image(tmp_path / name, image)
    with pytest.raises(InvlightError, match="NaN or Inf"):
        write_preview(tmp_path / "p.png", image)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InvlightError, match=r"shape \(H, W\) or \(H, W, C\).*got \(2, 2, 2, 3\)"):
        write_exr(tmp_path / "s.exr", np.ones((2, 2, 2, 3)))
    with pytest.raises(InvlightError, match="write_pfm does not take half; its options are byte_order"):
        write_image(tmp_path / "a.pfm", np.ones((2, 2, 3)), half=True)
    with pytest.raises(InvlightError, match="cannot write images with suffix '.jpg'"):
        write_image(tmp_path / "a.jpg", np.ones((2, 2, 3)))
    with pytest.raises(InvlightError, match="folder .* does not exist"):
        write_exr(tmp_path / "nowhere" / "a.exr", np.ones((2, 2, 3)))


# ---------------------------------------------------------------------------------------------
# Tone mapping and previews


def test_tonemap_known_values():
    x = np.array([[[0.0, 0.5, 1.0], [3.0, 0.25, 100.0]]], dtype=np.float32)
    code = lambda v: round(255 * (12.92 * v if v <= 0.0031308 else 1.055 * v ** (1 / 2.4) - 0.055))
    clip = tonemap(x, method="clip")
    assert clip.dtype == np.uint8
    assert clip.tolist() == [[[0, code(0.5), 255], [255, code(0.25), 255]]]
    reinhard = tonemap(x)  # v/(1+v): 1 → 0.5, 3 → 0.75
    assert reinhard[0, 0].tolist() == [0, code(0.5 / 1.5), code(0.5)]
    assert reinhard[0, 1, 0] == code(0.75)
    # Exposure +1 doubles: 0.25 at +1 stop is 0.5 clipped.
    assert tonemap(x, exposure=1.0, method="clip")[0, 1, 1] == code(0.5)
    filmic = tonemap(np.linspace(0, 50, 200).reshape(1, -1, 1), method="filmic")
    assert filmic[0, 0, 0] == 0 and filmic[0, -1, 0] == 255 and np.all(np.diff(filmic[0, :, 0].astype(int)) >= 0)
    with pytest.raises(InvlightError, match="method must be"):
        tonemap(x, method="drago")


@pytest.mark.shared_data
def test_write_preview(tmp_path, shared_data):
    image = read_image(shared_data / "envmaps" / "grace.hdr")
    write_preview(tmp_path / "p.png", image, exposure=-2.0)
    stored = cv2.imread(str(tmp_path / "p.png"), cv2.IMREAD_UNCHANGED)
    assert stored.dtype == np.uint8 and stored.shape == (128, 256, 3)
    np.testing.assert_array_equal(stored[..., ::-1], tonemap(image, exposure=-2.0))


# ---------------------------------------------------------------------------------------------
# Normal maps


def test_read_normal_map(tmp_path):
    normals = random_image((3, 4, 3)) - 0.5
    np.save(tmp_path / "n.npy", normals.astype(np.float64))
    got = read_normal_map(tmp_path / "n.npy")
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, normals)
    np.save(tmp_path / "batch.npy", np.stack([normals, normals]))
    assert read_normal_map(tmp_path / "batch.npy").shape == (2, 3, 4, 3)
    np.save(tmp_path / "i.npy", np.ones((3, 4, 3), np.int32))
    with pytest.raises(InvlightError, match="i.npy: normal map must hold floats; got dtype int32"):
        read_normal_map(tmp_path / "i.npy")
    np.save(tmp_path / "s.npy", np.ones((3, 4), np.float32))
    with pytest.raises(InvlightError, match=r"s.npy: normal map must have shape .*got \(3, 4\)"):
        read_normal_map(tmp_path / "s.npy")
    with_nan = normals.copy()
    with_nan[0, 0] = np.nan  # background pixels are allowed
    for names in (("X", "Y", "Z"), ("N.x", "N.y", "N.z"), ("R", "G", "B")):
        OpenEXR.File({}, planes(with_nan, names)).write(str(tmp_path / "n.exr"))
        np.testing.assert_array_equal(read_normal_map(tmp_path / "n.exr"), with_nan)
    OpenEXR.File({}, {"Z": normals[..., 0]}).write(str(tmp_path / "z.exr"))
    with pytest.raises(InvlightError, match="z.exr: expected normal channels"):
        read_normal_map(tmp_path / "z.exr")
    (tmp_path / "n.txt").write_text("1 2 3")
    with pytest.raises(InvlightError, match="n.txt: normal maps are .npy or .exr"):
        read_normal_map(tmp_path / "n.txt")


# ---------------------------------------------------------------------------------------------
# API shape


def test_public_functions_take_data_first_and_options_keyword_only():
    for name in images.__all__:
        function = getattr(images, name)
        if not inspect.isfunction(function):
            continue
        parameters = list(inspect.signature(function).parameters.values())
        positional = [p for p in parameters if p.kind == p.POSITIONAL_OR_KEYWORD]
        assert len(positional) <= 2, name  # (path, image) or (image) or (path) or (x)
        assert all(p.default is inspect.Parameter.empty for p in positional), name
