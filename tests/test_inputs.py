"""Inputs that used to slip through the Python API: integer images, grey images, normals
stored as colours, all-black images, map formats told by shape alone, numpy reprs in messages,
and a dataset destination refused only after rendering."""

from __future__ import annotations

import numpy as np
import pytest

from invlight import envmap as em
from invlight import synth
from invlight.errors import InvlightError, plain_numbers
from invlight.fit import fit_lighting
from invlight.geometry import Camera
from invlight.io import read_envmap, write_exr
from invlight.irradiance import check_normal_encoding

from helpers import random_lighting, render, sphere_view


@pytest.fixture(scope="module")
def view():
    """Normals (24, 24, 3) of a sphere seen from an oblique direction, its image, its lighting."""
    normals = sphere_view(24, (0.4, -0.3, 1.0))
    truth = random_lighting(7).astype(np.float32)
    return normals, np.asarray(render(truth, normals), np.float32), truth


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.int32, bool])
def test_integer_images_are_refused_with_the_way_to_decode_them(view, dtype):
    normals, image, _ = view
    codes = (np.clip(image, 0, 1) * (255 if dtype == np.uint8 else 65535)).astype(dtype)
    with pytest.raises(InvlightError) as caught:
        fit_lighting(codes, normals)
    message = str(caught.value)
    assert message.startswith("images: got integer codes")
    assert np.dtype(dtype).name in message
    assert "invlight.io.read_image" in message and "srgb_to_linear(codes / 255.0)" in message


@pytest.mark.slow  # compiles a fit
def test_a_grey_2d_image_is_one_channel(view):
    normals, image, truth = view
    grey = fit_lighting(image[..., 1], normals)
    assert grey.coeffs.shape == (9, 1)
    np.testing.assert_allclose(np.asarray(grey.coeffs)[:, 0],
                               np.asarray(fit_lighting(image[..., 1:2], normals).coeffs)[:, 0], rtol=1e-6)
    # The 6 coefficients a single view determines match the truth of that channel.
    weak = np.asarray(grey.variance_inflation) > 10
    np.testing.assert_allclose(np.asarray(grey.coeffs)[~weak, 0], truth[~weak, 1], atol=1e-3)


def test_a_stack_of_grey_images_gets_told_to_add_a_channel_axis(view):
    normals, image, _ = view
    with pytest.raises(InvlightError, match=r"stack of N grey \(H, W\) images.*images\[\.\.\., None\]"):
        fit_lighting(np.stack([image[..., 0]] * 2), normals)


@pytest.mark.slow  # compiles a fit
def test_normals_stored_as_colours_or_an_image_are_refused(view):
    normals, image, _ = view
    inside = np.any(normals != 0, axis=-1, keepdims=True)
    encoded = np.where(inside, (normals + 1) / 2, 0.0).astype(np.float32)
    for wrong in (encoded, image + 0.01):
        with pytest.raises(InvlightError) as caught:
            fit_lighting(image, wrong)
        message = str(caught.value)
        assert message.startswith("normals: every normal has all three components >= 0")
        assert "(n + 1)/2" in message and "n = 2 c - 1" in message and "code / 255" in message
    # The decoded map fits.
    decoded = np.where(inside, 2 * encoded - 1, 0.0)
    assert bool(fit_lighting(image, decoded).success)


def test_unit_normals_in_one_octant_and_unnormalised_normals_pass():
    normals = sphere_view(16, (1, 1, 1))
    octant = np.where(np.all(normals >= 0, axis=-1, keepdims=True), normals, 0.0)
    assert np.any(octant != 0)
    check_normal_encoding(octant)  # unit length: real normals, even if all positive
    check_normal_encoding(3.0 * sphere_view(16))  # not unit, but with both signs: normalised later


@pytest.mark.slow  # compiles a fit
def test_all_black_images_have_no_signal(view):
    normals, image, _ = view
    black = fit_lighting(np.zeros_like(image), normals)
    assert black.has_signal is False
    assert black.verdict().startswith("no signal: the ") and "all-black" in black.verdict()
    assert "good fit" not in str(black)
    lit = fit_lighting(image, normals)
    assert lit.has_signal is True and not lit.verdict().startswith("no signal")
    batched = fit_lighting(np.stack([image, 0 * image]), normals, per_image=True)
    assert batched.has_signal.tolist() == [True, False]


def photo_like(height=480, width=640, seed=0):
    """A smooth, everywhere non-zero picture (sky gradient, wavy ground, noise): a photograph's
    statistics, not an environment map's."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width] / height
    base = np.stack([0.3 + 0.4 * y, 0.5 + 0.2 * np.sin(6 * x), 0.4 + 0.1 * x], axis=-1)
    return (base * (1 + 0.05 * rng.standard_normal((height, width, 1)))).astype(np.float32)


def cross(format, size=8, seed=1):
    """A cross map with random faces and empty (zero) unused cells."""
    columns, rows = (3, 4) if format == "vcross" else (4, 3)
    image = np.random.default_rng(seed).uniform(0.5, 2.0, (rows * size, columns * size, 3)).astype(np.float32)
    for r, c in unused_cells(format):
        image[r * size:(r + 1) * size, c * size:(c + 1) * size] = 0
    return image


def unused_cells(format):
    # Written out from the layouts (docs/conventions.md): the cells holding no face.
    if format == "vcross":
        return [(0, 0), (0, 2), (2, 0), (2, 2), (3, 0), (3, 2)]
    return [(0, 0), (0, 2), (0, 3), (2, 0), (2, 2), (2, 3)]


def test_a_4_by_3_photo_is_not_a_cross_and_the_error_lists_every_format():
    with pytest.raises(InvlightError) as caught:
        em.detect_format((480, 640), image=photo_like())
    message = str(caught.value)
    assert message.startswith("a 640 × 480 image (width × height) fits no environment-map format")
    for name in ("latlong", "cube", "vcross", "hcross", "angular, mirrorball"):
        assert f"{name}: " in message
    assert "hcross: 4:3 fits, but the cross's six unused cells are not empty" in message
    assert "give --format" in message
    # The shape alone (no pixels) still says hcross, as before.
    assert em.detect_format((480, 640)) == "hcross"


@pytest.mark.parametrize("format", ["vcross", "hcross"])
def test_crosses_with_empty_cells_are_detected(format):
    image = cross(format)
    assert em.detect_format(image.shape, image=image) == format
    image[0:2, 0:2] = 1.0  # a few stray pixels in one unused cell: ~6% of it, still a cross
    assert em.detect_format(image.shape, image=image) == format


def test_square_maps_need_empty_corners():
    size = 32
    c = 2 * (np.arange(size) + 0.5) / size - 1
    disc = (np.hypot(c[None, :], c[:, None]) < 1)[..., None]
    probe = np.where(disc, photo_like(size, size), 0.0)
    with pytest.raises(InvlightError, match="is angular or mirrorball: give the format"):
        em.detect_format(probe.shape, image=probe)
    with pytest.raises(InvlightError, match="angular, mirrorball: square, but the corners outside the disc are not empty"):
        em.detect_format((size, size), image=photo_like(size, size))


def test_an_explicit_format_wins_over_the_content(tmp_path):
    path = tmp_path / "photo.exr"
    write_exr(path, photo_like(48, 64))
    with pytest.raises(InvlightError, match=f"{path}: a 64 × 48 image"):
        read_envmap(path)
    assert read_envmap(path, format="hcross").format == "hcross"


def test_cube_needs_1_by_6(tmp_path):
    with pytest.raises(InvlightError, match=r"1:6 \(width:height\); got 128 × 64"):
        em.solid_angles((64, 128), "cube")
    path = tmp_path / "latlong.exr"
    write_exr(path, np.ones((32, 64, 3), np.float32))
    with pytest.raises(InvlightError, match=f"{path}: a cube map is six square faces"):
        read_envmap(path, format="cube")
    assert read_envmap(path).format == "latlong"


@pytest.mark.shared_data
def test_real_maps_are_detected_by_their_content(shared_data):
    assert read_envmap(shared_data / "envmaps" / "grace_cross.exr").format == "vcross"
    assert read_envmap(shared_data / "envmaps" / "grace.hdr").format == "latlong"
    assert read_envmap(shared_data / "envmaps" / "StageEnvCube.exr").format == "cube"
    # A probe's corners are empty: it is a disc format, and which one the file cannot say.
    with pytest.raises(InvlightError, match="is angular or mirrorball"):
        read_envmap(shared_data / "probes" / "campus_probe.hdr")
    assert read_envmap(shared_data / "probes" / "campus_probe.hdr", format="angular").format == "angular"


def test_messages_show_plain_numbers():
    with pytest.raises(InvlightError) as caught:
        Camera(eye=np.zeros(3), target=np.zeros(3))
    assert str(caught.value) == "camera eye and target must differ; both are (0, 0, 0)"
    with pytest.raises(InvlightError) as caught:
        Camera(eye=(0, 0, 3), target=(0, 0, 0), up=(0, 0, 1))
    assert str(caught.value) == "camera up (0, 0, 1) must not be parallel to the view direction (0, 0, -1)"
    # Any message built from numpy scalar reprs reads as numbers.
    error = InvlightError(f"got {np.float64(0.25)!r}, {(np.int64(3), np.float32(1.5))}, {np.True_!r}")
    assert str(error) == "got 0.25, (3, 1.5), True"
    assert plain_numbers(np.array([1.0, -2.5, 1e-7])) == "(1, -2.5, 1e-07)"


def test_generate_refuses_a_full_destination_before_rendering(tmp_path, monkeypatch):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "notes.txt").write_text("mine")

    def no_rendering(*args, **kwargs):  # pragma: no cover - called only if the check is late
        raise AssertionError("rendered before checking the destination")

    monkeypatch.setattr(synth, "make_dataset", no_rendering)
    monkeypatch.setattr(synth, "load_envmap", no_rendering)
    with pytest.raises(InvlightError, match="out: folder is not empty"):
        synth.generate("sphere", tmp_path / "out")
    with pytest.raises(InvlightError, match="not an invlight dataset"):
        synth.generate("sphere", tmp_path / "out", overwrite=True)
    assert (tmp_path / "out" / "notes.txt").read_text() == "mine"


def test_labelled_pictures_carry_titles_and_a_colour_bar(tmp_path):
    from invlight.color import linear_to_srgb
    from invlight.io import labelled_panels_figure, signed_panels_figure, write_signed_panels

    ramp = np.tile(np.linspace(0, 2, 16, dtype=np.float32)[None, :, None], (8, 1, 3))
    figure = labelled_panels_figure([ramp, ramp], titles=["front", "back"], title="a sphere", value_label="radiance")
    panels, bar = figure.axes[:2], figure.axes[2]
    assert [axis.get_title() for axis in panels] == ["front", "back"]
    assert figure._suptitle.get_text() == "a sphere" and bar.get_ylabel() == "radiance"
    white = float(np.percentile(ramp, 99.5))
    np.testing.assert_allclose(bar.get_ylim(), (0.0, white))
    # Shown as sRGB of value / white: a pixel and the colour bar at its value look the same.
    shown = panels[0].get_images()[0].get_array()
    np.testing.assert_allclose(shown[0, 5], np.asarray(linear_to_srgb(min(ramp[0, 5, 0] / white, 1.0))), atol=1e-6)

    residual = np.zeros((6, 6, 3), np.float32)
    residual[0, 0] = (-1.0, 0.5, 3.0)
    figure = signed_panels_figure([residual, -residual], titles=["a.exr", "b.exr"], title="residuals",
                                  value_label="v - model", spread=2.0)
    rows = [axis.get_ylabel() for axis in figure.axes[:6] if axis.get_ylabel()]
    assert rows == ["R", "G", "B"]  # row labels on the first column
    assert [axis.get_title() for axis in figure.axes[:6] if axis.get_title()] == ["a.exr", "b.exr"]
    bar = figure.axes[-1]
    assert bar.get_ylabel() == "v - model"
    np.testing.assert_allclose(bar.get_ylim(), (-2.0, 2.0))
    path = write_signed_panels(tmp_path / "r.png", [residual], titles=["a"], title="t", value_label="v", spread=1.0)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and b"Matplotlib" in path.read_bytes()[:200]
    with pytest.raises(InvlightError, match="spread must be a positive number"):
        write_signed_panels(tmp_path / "bad.png", [residual], titles=["a"], title="t", value_label="v", spread=0)
    assert not (tmp_path / "bad.png").exists()
