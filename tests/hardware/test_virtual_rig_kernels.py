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


@pytest.mark.parametrize("radius_px", [2.0, 9.0, -13.5, 31.0])
@pytest.mark.parametrize("channels", [1, 2, 3])
def test_the_defocus_by_dft_is_the_correlation_in_double_precision(radius_px, channels):
    """The screen's defocus (large kernels through the padded spectrum, two channels to one
    complex transform, the kernel's spectrum kept) against scipy's float64 correlation with the
    dark bezel outside the frame: within float32 rounding of the frame's scale, for a 7-blade
    aberrated PSF (not symmetric: correlation and convolution differ) in front of and behind
    focus, and the same again with the kept spectrum."""
    from scipy.signal import correlate

    from app.hardware.virtual.imaging import _DFT_MIN_ROWS, _convolve
    from app.hardware.virtual.lens import LensModel, psf_kernel

    rng = np.random.default_rng(4)
    shape = (_DFT_MIN_ROWS + 45, 400) + ((channels,) if channels > 1 else ())
    frame = rng.random(shape, dtype=np.float32)
    lens = LensModel(focal_mm=50.0, f_number=1.8, min_focus_m=0.45, aperture_blades=7, blade_rotation_deg=10.0,
                     spherical_aberration=0.4)
    kernel = psf_kernel(radius_px, lens)
    assert np.abs(kernel - kernel[::-1, ::-1]).max() > 1e-4
    planes = frame[..., None] if channels == 1 else frame
    reference = np.stack([correlate(planes[..., c].astype(np.float64), kernel.astype(np.float64), mode="same")
                          for c in range(planes.shape[-1])], axis=-1).reshape(frame.shape)
    for _ in range(2):
        got = _convolve(frame, kernel)
        assert got.dtype == np.float32 and got.shape == frame.shape
        np.testing.assert_allclose(got, reference, rtol=0, atol=1e-6)


def test_an_aligned_cameras_warp_samples_where_the_perspective_warp_does():
    """With an affine screen-to-sensor map (the ideal rig's aligned camera) the sensor is sampled
    by ``warpAffine``: the perspective warp's values within its 1/32-px sampling step (a smooth
    frame: at most the step times the steepest slope), the same on average."""
    import cv2

    from app.hardware.virtual.imaging import BlurredScreen

    sensor = SensorModel(width_px=300, height_px=200, natural_vignetting=False)
    ys, xs = np.mgrid[0:120, 0:160].astype(np.float32)
    blurred = np.stack([np.sin(xs / 9.0) + 1.0, np.cos(ys / 7.0) + 1.0, (xs + ys) / 280.0], axis=-1).astype(np.float32)
    inverse = np.array([[0.5518, 0.0, 4.2], [0.0, 0.5518, -2.1], [0.0, 0.0, 1.0]])
    screen = BlurredScreen(blurred, inverse, sensor, 52.0)
    got = screen.irradiance()
    perspective = cv2.warpPerspective(blurred, inverse, (300, 200), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                      borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    inside = (slice(10, 190), slice(10, 280))   # away from the frame's edge, where both go dark
    slope = 1.0 / 7.0
    assert np.abs(got[inside] - perspective[inside]).max() <= slope / 32 * 1.5 + 1e-6
    assert abs(float(got[inside].mean() - perspective[inside].mean())) < 1e-4
    # A band of rows is the same pixels as the whole frame's.
    np.testing.assert_array_equal(screen.irradiance((50, 120)), got[50:120])
