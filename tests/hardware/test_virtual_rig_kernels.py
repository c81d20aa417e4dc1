"""The virtual rig's faster paths (issue 13) against the plain numpy physics they replace."""

import dataclasses

import numpy as np
import pytest

from app.hardware.virtual.display import DisplayModel
from app.hardware.virtual.imaging import DefocusMemo, defocus_screen
from app.hardware.virtual.lens import LensModel
from app.hardware.virtual.sensor import SensorModel


def irradiance(shape=(150, 210, 3), seed=3):
    values = np.random.default_rng(seed).random(shape, dtype=np.float32) * 1.2 - 0.05
    values[0, :8] = 0.0
    values[1, :8] = 1e-9
    return values.astype(np.float32)


@pytest.mark.parametrize("tone", ["srgb", 2.2])
def test_the_fused_sensor_writes_the_same_values_as_the_numpy_steps(tone):
    sensor = SensorModel(width_px=210, height_px=150, tone=tone)
    light = irradiance()
    fused = sensor.expose(light, np.random.default_rng(11))
    reference = sensor.expose_reference(light.copy(), np.random.default_rng(11))
    np.testing.assert_array_equal(fused, reference)
    np.testing.assert_array_equal(sensor.expose_noiseless(light), sensor.expose_noiseless_reference(light.copy()))
    # The input is not consumed by the fused path.
    np.testing.assert_array_equal(light, irradiance())


@pytest.mark.parametrize("model", [DisplayModel(), DisplayModel(transfer=2.2, contrast=900, brightness=0.93)])
def test_the_display_table_is_the_transfer_curve_per_code(model):
    frame = np.random.default_rng(0).integers(0, 256, (60, 80, 3)).astype(np.uint8)
    np.testing.assert_array_equal(model.radiance(frame), model.radiance_per_code(frame))
    dimmer = dataclasses.replace(model, brightness=model.brightness * 0.5)
    np.testing.assert_allclose(dimmer.radiance(frame), 0.5 * model.radiance(frame), rtol=1e-6)


def test_a_plain_frame_is_blurred_without_a_convolution_and_the_same():
    lens = LensModel()
    display = DisplayModel(width_px=320, height_px=180)
    memo = DefocusMemo()
    plain = np.empty((180, 320, 3), np.uint8)
    plain[:] = (3, 40, 128)
    for radius in (6.3, 6.3, 11.0):
        expected = defocus_screen(display.radiance(plain), (radius,) * 3, lens)
        got = defocus_screen(display.radiance(plain), (radius,) * 3, lens, memo, plain)
        np.testing.assert_allclose(got, expected, atol=2e-7)
    assert memo.reused == 9
    # A frame with content is convolved as before.
    scene = np.random.default_rng(1).integers(0, 256, (180, 320, 3)).astype(np.uint8)
    np.testing.assert_array_equal(defocus_screen(display.radiance(scene), (6.3,) * 3, lens, memo, scene),
                                  defocus_screen(display.radiance(scene), (6.3,) * 3, lens))
    assert memo.reused == 9


@pytest.mark.parametrize("radius_px", [2.0, 9.0, 31.0])
def test_the_defocus_in_two_halves_is_the_whole_frames(radius_px):
    """The screen's defocus (a large kernel: two halves of the frame convolved at once, each with
    the kernel's reach beyond the cut) gives the whole frame's convolution, the dark bezel
    outside it included, value for value."""
    import cv2

    from app.hardware.virtual.imaging import _SPLIT_CONVOLVE_ROWS, _convolve
    from app.hardware.virtual.lens import LensModel, psf_kernel

    rng = np.random.default_rng(4)
    frame = rng.random((_SPLIT_CONVOLVE_ROWS + 45, 400, 3), dtype=np.float32)
    kernel = psf_kernel(radius_px, LensModel(focal_mm=50.0, f_number=1.8, min_focus_m=0.45))
    whole = cv2.filter2D(frame, -1, kernel, borderType=cv2.BORDER_CONSTANT)
    np.testing.assert_array_equal(_convolve(frame, kernel), whole)
    np.testing.assert_array_equal(_convolve(frame[..., 0].copy(), kernel), whole[..., 0])
