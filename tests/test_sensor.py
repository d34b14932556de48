"""The sensor stage: quantisation levels, clipping, noise statistics, outlier fractions, seeds."""

from __future__ import annotations

import numpy as np
import pytest

from invlight import sensor
from invlight.errors import InvlightError
from invlight.color import srgb_to_linear


def ramp(height=64, width=64):
    values = np.linspace(0.0, 1.2, height * width, dtype=np.float32).reshape(height, width, 1)
    return np.repeat(values, 3, axis=-1)


@pytest.mark.parametrize("bit_depth", [8, 16])
def test_quantisation_levels_are_the_srgb_codes(bit_depth):
    out = sensor.quantize(ramp(256, 256), bit_depth=bit_depth)
    top = 2**bit_depth - 1
    levels = np.asarray(srgb_to_linear(np.arange(top + 1) / top), np.float32)
    values = np.unique(out)
    assert len(values) <= top + 1
    assert np.all(np.isin(values, levels))  # every value is exactly a decoded code
    # Rounding in the encoded domain: |srgb(out) − srgb(in)| ≤ half a code step.
    from invlight.color import linear_to_srgb

    source = np.clip(ramp(256, 256), 0, 1)
    assert np.max(np.abs(linear_to_srgb(out.astype(np.float64)) - linear_to_srgb(source.astype(np.float64)))) <= 0.5 / top + 1e-6
    if bit_depth == 8:
        assert len(values) == 256  # the ramp reaches every code


def test_linear_quantisation_levels_are_evenly_spaced():
    out = sensor.quantize(ramp(), bit_depth=8, encoding="linear")
    np.testing.assert_allclose(np.unique(out) * 255, np.round(np.unique(out) * 255), atol=1e-4)


def test_clipping_caps_values_and_flags_saturated_pixels():
    image = ramp()
    image[0, 0] = [0.5, 2.0, 0.1]  # one channel over the level saturates the pixel
    clipped, saturated = sensor.clip_saturation(image, level=0.8)
    assert clipped.max() == pytest.approx(0.8)
    np.testing.assert_array_equal(saturated, np.any(image >= 0.8, axis=-1))
    assert saturated[0, 0]
    untouched = ~saturated
    np.testing.assert_array_equal(clipped[untouched], image[untouched])


def test_eight_bit_sensor_marks_top_code_as_saturated():
    output = sensor.apply_sensor(ramp(), sensor.SensorSettings(bit_depth=8))
    top_code = np.isclose(output.image, 1.0).any(axis=-1)
    np.testing.assert_array_equal(output.saturated, top_code)
    assert output.saturated.sum() > 0


def test_gaussian_read_noise_statistics():
    flat = np.full((200, 200, 3), 0.4, np.float32)
    noisy = sensor.add_gaussian_noise(flat, 0.05, seed=3)
    count = noisy.size
    # Mean within 5 standard errors; std within 2% (its relative standard error is 1/sqrt(2N) = 0.3%).
    assert abs(noisy.mean() - 0.4) < 5 * 0.05 / np.sqrt(count)
    assert noisy.std() == pytest.approx(0.05, rel=0.02)


@pytest.mark.parametrize("model", ["poisson", "gaussian"])
def test_shot_noise_variance_is_value_over_photons(model):
    flat = np.full((200, 200, 3), 0.3, np.float32)
    noisy = sensor.add_shot_noise(flat, 500.0, seed=5, model=model)
    std = np.sqrt(0.3 / 500.0)
    assert abs(noisy.mean() - 0.3) < 5 * std / np.sqrt(noisy.size)
    assert noisy.std() == pytest.approx(std, rel=0.02)
    if model == "poisson":  # values are whole photon counts
        np.testing.assert_allclose(noisy * 500.0, np.round(noisy * 500.0), atol=1e-3)


@pytest.mark.parametrize("fraction", [0.0, 0.05, 0.2])
def test_outlier_fractions_are_exact_and_inside_the_mask(fraction):
    image = np.full((80, 80, 3), 0.3, np.float32)
    rows, columns = np.mgrid[0:80, 0:80]
    mask = (rows - 40) ** 2 + (columns - 40) ** 2 < 35**2
    bright, spots = sensor.add_highlights(image, mask=mask, fraction=fraction, seed=1)
    assert spots.sum() == round(fraction * mask.sum())
    assert not np.any(spots & ~mask)
    changed = np.any(bright != image, axis=-1)
    np.testing.assert_array_equal(changed, spots)
    assert np.all(bright[spots] > 0.3 + 4.0 * np.exp(-2) - 1e-6)
    dark, holes = sensor.add_dark_spots(image, mask=mask, fraction=fraction, seed=2)
    assert holes.sum() == round(fraction * mask.sum())
    assert np.all(dark[holes] <= 0.3 * 0.55 + 1e-6)


def test_apply_sensor_outliers_add_up_and_stages_have_their_own_streams():
    image = np.full((64, 64, 3), 0.2, np.float32)
    mask = np.zeros((64, 64), bool)
    mask[8:56, 8:56] = True
    settings = sensor.SensorSettings(highlights=0.1, dark_spots=0.05, seed=7)
    out = sensor.apply_sensor(image, settings, mask=mask)
    assert out.outliers.sum() == round(0.1 * mask.sum()) + round(0.05 * mask.sum())
    # Adding read noise does not move the outliers (separate random streams).
    noisy = sensor.apply_sensor(image, sensor.SensorSettings(highlights=0.1, dark_spots=0.05,
                                                              read_noise=0.01, seed=7), mask=mask)
    np.testing.assert_array_equal(noisy.outliers, out.outliers)


def test_same_seed_same_output_other_seed_other_output():
    image = ramp()
    settings = sensor.SensorSettings(exposure=0.5, photons=200.0, read_noise=0.01, clip=1.0,
                                     bit_depth=8, highlights=0.05, seed=11)
    first = sensor.apply_sensor(image, settings)
    second = sensor.apply_sensor(image, settings)
    assert first.image.tobytes() == second.image.tobytes()
    other = sensor.apply_sensor(image, sensor.SensorSettings(**(settings.to_dict() | {"seed": 12,
                                                             "outlier_radius": (2.0, 6.0)})))
    assert other.image.tobytes() != first.image.tobytes()


def test_exposure_is_a_power_of_two():
    np.testing.assert_allclose(sensor.expose(ramp(), -1.5), ramp() * 2**-1.5, rtol=1e-6)


def test_bad_settings_raise_clear_errors():
    with pytest.raises(InvlightError, match="bit_depth"):
        sensor.quantize(ramp(), bit_depth=12)
    with pytest.raises(InvlightError, match="seed"):
        sensor.add_gaussian_noise(ramp(), 0.1, seed=-1)
    with pytest.raises(InvlightError, match="fraction"):
        sensor.add_highlights(ramp(), fraction=1.5)
    with pytest.raises(InvlightError, match="NaN"):
        sensor.apply_sensor(np.full((4, 4, 3), np.nan, np.float32), sensor.SensorSettings())
    with pytest.raises(InvlightError, match="mask must have shape"):
        sensor.add_dark_spots(ramp(), mask=np.ones((3, 3), bool), fraction=0.1)


@pytest.mark.parametrize("bit_depth", [8, 16])
def test_quantised_values_survive_a_png_round_trip_exactly(tmp_path, bit_depth):
    from invlight.io import read_image, write_png

    values = sensor.quantize(ramp(), bit_depth=bit_depth)
    write_png(tmp_path / "ramp.png", values, bit_depth=bit_depth)
    # The codes written are the codes quantize chose, so reading decodes to the same floats.
    np.testing.assert_array_equal(read_image(tmp_path / "ramp.png"), values)
