"""Headers that claim huge sizes: one clear error naming the file and the size, before decoding.

Each file here is tiny but its header claims hundreds of thousands of pixels on a side (or a
normal map of hundreds of gigabytes). The readers must refuse it from the header alone: the
decoders (OpenCV, OpenEXR's pixel reading, np.load) are patched to fail the test if called.
"""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from invlight.cli import app
from invlight.errors import InvlightError
from invlight.io import (MAX_ARRAY_BYTES, MAX_IMAGE_PIXELS, check_image_size, image_size, read_cameras,
                         read_coefficients, read_depth_map, read_image, read_mask, read_normal_map, size_limits,
                         write_exr, write_npy, write_png)

runner = CliRunner()
HUGE = 300000


@pytest.fixture
def no_decoding(monkeypatch):
    """Fail the test if a pixel decoder runs: the header must have been enough."""
    import OpenEXR

    def refuse(*args, **kwargs):
        raise AssertionError("the decoder ran; the header check should have refused the file")

    monkeypatch.setattr(cv2, "imread", refuse)
    real_file = OpenEXR.File

    def header_only(*args, **kwargs):
        writing = args and isinstance(args[0], dict)  # File(header, channels): a writer
        if not (writing or kwargs.get("header_only")):
            refuse()
        return real_file(*args, **kwargs)

    monkeypatch.setattr(OpenEXR, "File", header_only)
    monkeypatch.setattr(np, "load", refuse)


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def huge_png(path, width=HUGE, height=HUGE):
    """A valid PNG signature and IHDR (correct CRC) claiming width × height, 8-bit RGB."""
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\x00" * 64)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", header) + _png_chunk(b"IDAT", idat)
                     + _png_chunk(b"IEND", b""))
    return path


def huge_hdr(path):
    path.write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y %d +X %d\n" % (HUGE, HUGE)
                     + b"\x02\x02\x00\x10" * 8)
    return path


def huge_pfm(path):
    path.write_bytes(b"PF\n%d %d\n-1.0\n" % (HUGE, HUGE) + b"\x00" * 48)
    return path


def huge_exr(path):
    """A real 4 × 3 EXR whose dataWindow (and displayWindow) are edited to 300000 × 300000."""
    write_exr(path, np.ones((3, 4, 3), np.float32))
    data = bytearray(path.read_bytes())
    for name in (b"dataWindow", b"displayWindow"):
        start = data.index(name + b"\x00box2i\x00") + len(name) + 7 + 4  # name, type, size
        data[start:start + 16] = struct.pack("<iiii", 0, 0, HUGE - 1, HUGE - 1)
    path.write_bytes(bytes(data))
    return path


def huge_jpeg(path):
    """A real 8 × 8 JPEG whose SOF0 frame header is edited to 65535 × 65535."""
    data = bytearray(cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))[1].tobytes())
    start = data.index(b"\xff\xc0") + 5  # marker, length (2), precision (1)
    data[start:start + 4] = struct.pack(">HH", 65535, 65535)
    path.write_bytes(bytes(data))
    return path


def huge_tiff(path):
    """A real 4 × 3 TIFF whose ImageWidth and ImageLength tags are edited to 65535."""
    import tifffile

    tifffile.imwrite(path, np.zeros((3, 4, 3), np.uint8), photometric="rgb")
    data = bytearray(path.read_bytes())
    with tifffile.TiffFile(path) as tiff:
        tags = tiff.pages[0].tags
        edits = [(tags[name].valueoffset, tags[name].dtype) for name in ("ImageWidth", "ImageLength")]
    for offset, dtype in edits:
        code = "<H" if int(dtype) == 3 else "<I"  # SHORT or LONG
        struct.pack_into(code, data, offset, 65535)
    path.write_bytes(bytes(data))
    return path


def huge_npy(path, shape=(HUGE, HUGE, 3)):
    """A .npy header claiming ``shape`` float32, followed by 64 bytes."""
    header = {"descr": "<f4", "fortran_order": False, "shape": shape}
    with open(path, "wb") as stream:
        np.lib.format.write_array_header_1_0(stream, header)
        stream.write(b"\x00" * 64)
    return path


IMAGES = {
    "claimed.png": (huge_png, f"{HUGE} × {HUGE}"),
    "claimed.hdr": (huge_hdr, f"{HUGE} × {HUGE}"),
    "claimed.pfm": (huge_pfm, f"{HUGE} × {HUGE}"),
    "claimed.exr": (huge_exr, f"{HUGE} × {HUGE}"),
    "claimed.jpg": (huge_jpeg, "65535 × 65535"),
    "claimed.tif": (huge_tiff, "65535 × 65535"),
}


@pytest.mark.parametrize("name", sorted(IMAGES))
def test_image_headers_claiming_huge_sizes_are_refused_before_decoding(tmp_path, no_decoding, name):
    make, size = IMAGES[name]
    path = make(tmp_path / name)
    assert path.stat().st_size < 2000
    with pytest.raises(InvlightError) as caught:
        read_image(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: the header claims a {size} ") and "\n" not in message
    assert "INVLIGHT_MAX_IMAGE_PIXELS" in message
    if name.endswith(".png"):  # also as a mask (decoded as an image)
        with pytest.raises(InvlightError, match=f"claims a {size}"):
            read_mask(path)


def test_image_size_reads_the_claimed_size_from_the_header(tmp_path, no_decoding):
    # image_size reports what a header says (the CLI compares it with the cameras) and decodes
    # nothing, so even an over-limit claim is answered.
    for name, (make, size) in IMAGES.items():
        if name.endswith(".pfm"):
            continue  # PFM: read whole (exact length checked), so over-limit is refused
        width, height = image_size(make(tmp_path / name))
        assert f"{width} × {height}" == size, name


def test_npy_headers_claiming_huge_arrays_are_refused(tmp_path, no_decoding):
    path = huge_npy(tmp_path / "normals.npy")
    for reader in (read_normal_map, read_mask, read_depth_map, read_coefficients):
        with pytest.raises(InvlightError) as caught:
            reader(path)
        message = str(caught.value)
        assert message.startswith(f"{path}: the header claims a ({HUGE}, {HUGE}, 3) array")
        assert "1006 GiB" in message and "INVLIGHT_MAX_ARRAY_BYTES" in message


def test_npy_shorter_than_its_header_is_refused_before_loading(tmp_path, no_decoding):
    path = huge_npy(tmp_path / "normals.npy", shape=(40, 50, 3))
    with pytest.raises(InvlightError, match=r"truncated .npy file: a \(40, 50, 3\) float32 array "
                                            r"needs 24000 bytes after the header, the file has 64"):
        read_normal_map(path)


def test_calibration_npz_entries_are_checked_before_reading(tmp_path):
    import zipfile

    member = tmp_path / "K.npy"
    huge_npy(member, shape=(HUGE, HUGE))
    path = tmp_path / "calibration.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.write(member, "K.npy")
    with pytest.raises(InvlightError, match=rf"claims a \({HUGE}, {HUGE}\) array"):
        read_cameras(path)


def test_calibration_yaml_matrix_claiming_huge_size_is_refused(tmp_path):
    path = tmp_path / "calibration.yaml"
    path.write_text("%YAML:1.0\n---\nimage_width: 8\nimage_height: 6\ncamera_matrix: !!opencv-matrix\n"
                    "   rows: 4000000000\n   cols: 3\n   dt: d\n   data: [ 1., 0., 4., 0., 1., 3., 0., 0., 1. ]\n")
    with pytest.raises(InvlightError, match=r"entry camera_matrix claims a 4000000000 × 3 matrix"):
        read_cameras(path)


def test_limits_come_from_the_environment(tmp_path, monkeypatch):
    assert size_limits() == (MAX_IMAGE_PIXELS, MAX_ARRAY_BYTES) == (16384 * 16384, 4 * 2**30)
    path = write_png(tmp_path / "small.png", np.full((4, 5, 3), 0.5))
    assert read_image(path).shape == (4, 5, 3)
    monkeypatch.setenv("INVLIGHT_MAX_IMAGE_PIXELS", "19")
    with pytest.raises(InvlightError, match=r"small.png: the header claims a 5 × 4 png image "
                                            r"\(20 pixels, 240 bytes decoded\); the limit is 19 pixels"):
        read_image(path)
    monkeypatch.setenv("INVLIGHT_MAX_IMAGE_PIXELS", "20")
    assert read_image(path).shape == (4, 5, 3)
    monkeypatch.setenv("INVLIGHT_MAX_ARRAY_BYTES", "239")  # 4 × 5 × 3 float32 = 240 bytes
    with pytest.raises(InvlightError, match="the limit is 20 pixels and 239 bytes"):
        read_image(path)
    normals = write_npy(tmp_path / "n.npy", np.zeros((4, 5, 3), np.float32))
    with pytest.raises(InvlightError, match=r"claims a \(4, 5, 3\) array \(240 bytes\)"):
        read_normal_map(normals)
    monkeypatch.setenv("INVLIGHT_MAX_ARRAY_BYTES", "lots")
    with pytest.raises(InvlightError, match="INVLIGHT_MAX_ARRAY_BYTES must be a positive integer; got 'lots'"):
        read_image(path)


def test_check_image_size_refuses_empty_claims():
    with pytest.raises(InvlightError, match=r"x.hdr: the header claims a 0 × 7 image"):
        check_image_size("x.hdr", (0, 7))


@pytest.mark.parametrize("name", ["claimed.png", "claimed.hdr"])
def test_cli_fit_prints_one_line_and_exits_1(tmp_path, monkeypatch, name):
    monkeypatch.setenv("INVLIGHT_COMPILATION_CACHE", "")
    (tmp_path / "images").mkdir()
    path = IMAGES[name][0](tmp_path / "images" / name)
    # A valid normal map (the map is checked before the images are read): the image is what fails.
    write_npy(tmp_path / "normals.npy", np.tile(np.float32([0, 0, 1]), (4, 4, 1)))
    result = runner.invoke(app, ["fit", str(tmp_path / "images"), str(tmp_path / "normals.npy"),
                                 "-o", str(tmp_path / "coeffs.json")])
    assert result.exit_code == 1
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert lines[-1].startswith(f"invlight: error: {path}: the header claims a {HUGE} × {HUGE}")
    assert "Traceback" not in result.output + result.stderr
    assert not (tmp_path / "coeffs.json").exists()


def test_image_size_of_a_jpeg_turned_by_its_exif_orientation(tmp_path):
    from PIL import Image

    path = tmp_path / "turned.jpg"
    exif = Image.Exif()
    exif[0x0112] = 6  # "rotate 90° clockwise to display"
    Image.fromarray(np.zeros((4, 10, 3), np.uint8)).save(path, exif=exif)
    assert read_image(path).shape == (10, 4, 3)  # OpenCV applies the orientation
    assert image_size(path) == (4, 10)  # and so does the header's answer


def test_a_mask_with_nan_is_refused_not_taken_as_used(tmp_path):
    # Found while writing the fuzz checks: NaN != 0, so a NaN entry silently counted as used.
    values = np.ones((3, 4), np.float32)
    values[1, 2] = np.nan
    path = write_npy(tmp_path / "mask.npy", values)
    with pytest.raises(InvlightError, match=r"mask.npy: a mask must hold finite numbers; 1 are "
                                            r"NaN or Inf \(first at index \(1, 2\)\)"):
        read_mask(path)
    np.testing.assert_array_equal(read_mask(write_npy(tmp_path / "ok.npy", np.nan_to_num(values))),
                                  np.nan_to_num(values) != 0)
