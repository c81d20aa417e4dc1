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


@pytest.mark.parametrize("radius_px", [2.0, 9.0, -13.5])
@pytest.mark.parametrize("sigma", [0.0, 0.32, 0.7])
def test_the_sensor_footprint_blurs_the_defocused_screen_as_one_lens_would(radius_px, sigma):
    """The sensor pixel's Gaussian footprint after the defocus (``_convolve``'s ``footprint_sigma``)
    against scipy in double precision. Where the spectrum is used (kernels from
    ``_DFT_KERNEL_SIDE``), the footprint is folded into the kernel: the defocus over the dark
    bezel without cropping, then the same sampled Gaussian OpenCV's blur uses, then the frame,
    within float32 rounding everywhere, the frame's edge included (light spread past the edge
    comes back, as a lens brings it). Small kernels blur after the crop, as before. Inside the
    frame, by more than both kernels' reach from its edge, the two orders agree."""
    import cv2
    from scipy.signal import correlate

    from app.hardware.virtual.imaging import _DFT_KERNEL_SIDE, _DFT_MIN_ROWS, _convolve
    from app.hardware.virtual.lens import LensModel, psf_kernel

    rng = np.random.default_rng(5)
    frame = rng.random((_DFT_MIN_ROWS + 21, 330), dtype=np.float32)
    lens = LensModel(focal_mm=50.0, f_number=1.8, min_focus_m=0.45, aperture_blades=7, spherical_aberration=0.4)
    kernel = psf_kernel(radius_px, lens).astype(np.float64)
    side = int(round(sigma * 8.0 + 1.0)) | 1
    taps = cv2.getGaussianKernel(side, sigma, cv2.CV_32F).astype(np.float64).ravel() if sigma > 0 else np.ones(1)
    ry, rx, rg = kernel.shape[0] // 2, kernel.shape[1] // 2, side // 2 if sigma > 0 else 0
    defocused = correlate(frame.astype(np.float64), kernel, mode="full")        # past the edge too
    blurred = correlate(correlate(defocused, taps[:, None], mode="same"), taps[None, :], mode="same")
    h, w = frame.shape
    reference = blurred[ry:ry + h, rx:rx + w]
    got = _convolve(frame, kernel.astype(np.float32), sigma)
    if kernel.shape[0] >= _DFT_KERNEL_SIDE or sigma == 0:
        np.testing.assert_allclose(got, reference, rtol=0, atol=2e-6)
    if sigma > 0:
        after = cv2.GaussianBlur(_convolve(frame, kernel.astype(np.float32)), (0, 0), sigma,
                                 borderType=cv2.BORDER_CONSTANT)
        inner = (slice(ry + rg, h - ry - rg), slice(rx + rg, w - rx - rg))
        np.testing.assert_allclose(got[inner], after[inner], rtol=0, atol=2e-6)
        np.testing.assert_allclose(got[inner], reference[inner], rtol=0, atol=2e-6)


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


def _bilinear_reference(blurred: np.ndarray, inverse: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The screen sampled at each sensor pixel's exact position, bilinear, dark outside (float64)."""
    h, w = shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    sx = inverse[0, 0] * xs + inverse[0, 1] * ys + inverse[0, 2]
    sy = inverse[1, 0] * xs + inverse[1, 1] * ys + inverse[1, 2]
    x0, y0 = np.floor(sx).astype(int), np.floor(sy).astype(int)
    fx, fy = (sx - x0)[..., None], (sy - y0)[..., None]
    padded = np.zeros((blurred.shape[0] + 4, blurred.shape[1] + 4, 3))
    padded[2:-2, 2:-2] = blurred

    def at(yy, xx):
        inside = (yy >= -2) & (yy < blurred.shape[0] + 2) & (xx >= -2) & (xx < blurred.shape[1] + 2)
        return np.where(inside[..., None], padded[np.clip(yy + 2, 0, padded.shape[0] - 1),
                                                  np.clip(xx + 2, 0, padded.shape[1] - 1)], 0.0)

    return ((1 - fy) * ((1 - fx) * at(y0, x0) + fx * at(y0, x0 + 1))
            + fy * ((1 - fx) * at(y0 + 1, x0) + fx * at(y0 + 1, x0 + 1)))


@pytest.mark.parametrize("exposure_scale", [1.0, 2.7])
def test_the_noiseless_sensor_in_one_pass_is_the_exact_bilinear_sample_through_the_tone_curve(exposure_scale):
    """The ideal rig's photo made in one pass (sample, exposure, tone table) against numpy: the
    screen sampled bilinearly at each pixel's exact position in double precision, dark beyond the
    screen's edge (the map reaches past it on every side here), then the sensor's encoding; and
    against the warp path it replaces (OpenCV rounds positions to 1/32 px)."""
    from app.hardware.virtual.imaging import BlurredScreen

    sensor = SensorModel(width_px=310, height_px=215, natural_vignetting=False)
    ys, xs = np.mgrid[0:110, 0:160].astype(np.float32)
    blurred = np.stack([np.sin(xs / 9.0) * 0.5 + 0.5, np.cos(ys / 7.0) * 0.4 + 0.45, (xs + ys) / 300.0],
                       axis=-1).astype(np.float32)
    inverse = np.array([[0.5518, 0.0, -3.3], [0.0, 0.5518, -2.7], [0.0, 0.0, 1.0]])
    screen = BlurredScreen(blurred, inverse, sensor, 52.0)
    got = screen.encoded_noiseless(exposure_scale)
    exact = _bilinear_reference(blurred, inverse, (215, 310)) * exposure_scale
    expected = sensor.expose_noiseless(exact.astype(np.float32))
    difference = np.abs(got.astype(int) - expected.astype(int))
    assert difference.max() <= 1 and (difference > 0).mean() < 0.002      # float32 against float64 at a code's edge
    # The dark bezel beyond the screen, on all four sides (the map starts 3 px before it, ends 5-8 after).
    assert (got[:3] == 0).all() and (got[-8:] == 0).all() and (got[:, :4] == 0).all() and (got[:, -12:] == 0).all()
    assert got[10:-12, 10:-16].min() > 0
    warped = screen.irradiance()
    warped *= np.float32(exposure_scale)
    by_warp = sensor.expose_noiseless(warped)
    off = np.abs(by_warp.astype(int) - got.astype(int))
    # The warp's 1/32-px rounding: a few codes where the screen's edge meets the dark bezel.
    assert off.mean() < 0.1 and off.max() <= 8, (off.mean(), off.max())


def test_the_one_pass_sensor_is_only_for_an_axis_aligned_camera_without_vignetting():
    from app.hardware.virtual.imaging import BlurredScreen

    blurred = np.ones((40, 60, 3), np.float32)
    plain = SensorModel(width_px=80, height_px=50, natural_vignetting=False)
    aligned = np.array([[0.7, 0.0, 1.0], [0.0, 0.7, 2.0], [0.0, 0.0, 1.0]])
    assert BlurredScreen(blurred, aligned, plain, 52.0).encoded_noiseless() is not None
    turned = aligned.copy()
    turned[0, 1] = 0.01
    tilted = aligned.copy()
    tilted[2, 0] = 1e-6
    for inverse in (turned, tilted):
        assert BlurredScreen(blurred, inverse, plain, 52.0).encoded_noiseless() is None
    vignetted = SensorModel(width_px=80, height_px=50, natural_vignetting=True)
    assert BlurredScreen(blurred, aligned, vignetted, 52.0).encoded_noiseless() is None
