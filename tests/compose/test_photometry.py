"""Photometry (app.compose.photometry) against known answers.

Independent truths: the IEC 61966-2-1 sRGB decoding written out here; a gamma curve's own
inverse; the light chain of the module docstring run forwards by hand (display black level, a
vignetting gain map of known radial shape, premultiplied coverage) and then undone.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.compose.photometry import CameraResponse, camera_from_display_value, scene_from_camera
from app.errors import InvalidParameterError


def iec_srgb_decode(v8: np.ndarray) -> np.ndarray:
    v = v8 / 255.0
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def test_srgb_response_is_the_iec_curve():
    values = np.arange(256)
    np.testing.assert_allclose(CameraResponse.srgb().lut[1], iec_srgb_decode(values), atol=2e-6)


def test_linearise_then_record_round_trips_every_value():
    """8-bit value → linear → the value the camera reports for that light: the same table entry."""
    for response in (CameraResponse.srgb(), CameraResponse.gamma(2.2)):
        pixels = np.arange(256, dtype=np.uint8)[None, :, None].repeat(3, axis=2)
        linear = response.linearise(pixels)
        np.testing.assert_array_equal(linear[0, :, 0], response.lut[0])
        np.testing.assert_array_equal(response.as_recorded(linear), linear)


def test_as_recorded_rounds_to_the_nearest_recorded_value():
    """A gamma-2 camera: linear x is recorded as the 8-bit value round(255 sqrt(x))."""
    response = CameraResponse.gamma(2.0)
    x = np.linspace(0.0, 1.0, 5001, dtype=np.float32)
    recorded = response.as_recorded(np.stack([x] * 3, axis=-1))
    # Nearest in linear light (the table's rule), which is what the 8-bit rounding of sqrt(x)
    # gives except within float error of a midpoint; compare with the nearest table entry.
    nearest = response.lut[0][np.abs(x[:, None] - response.lut[0][None, :]).argmin(axis=1)]
    np.testing.assert_allclose(recorded[:, 0], nearest, atol=1e-7)
    assert np.abs(recorded[:, 0] - x).max() <= np.diff(response.lut[0]).max() / 2 + 1e-7


def radial_gain(height: int, width: int) -> np.ndarray:
    """0.9 at the centre falling to 0.9 × 0.55 in the corners (cos⁴-like vignetting)."""
    ys, xs = np.mgrid[0:height, 0:width]
    r2 = ((xs - (width - 1) / 2) ** 2 + (ys - (height - 1) / 2) ** 2) / (((width - 1) / 2) ** 2 + ((height - 1) / 2) ** 2)
    return (0.9 * (1 - 0.45 * r2)).astype(np.float32)


def test_scene_colour_round_trips_through_a_gain_map_of_known_shape():
    rng = np.random.default_rng(11)
    height, width, black = 40, 60, 1 / 350
    gain = radial_gain(height, width)
    colour = rng.random((height, width, 3)).astype(np.float32)
    alpha = rng.random((height, width)).astype(np.float32)
    # Forwards: the covered part shows the layer's colour, lit by the display over its black level.
    camera = alpha[..., None] * gain[..., None] * (black + (1 - black) * colour)
    premultiplied = scene_from_camera(camera, alpha, gain=gain, black_level=black)
    np.testing.assert_allclose(premultiplied, alpha[..., None] * colour, atol=1e-5)
    # The same light undone with the map's mean (what a flat calibration would do) is wrong by
    # the vignetting's size in the corners: the shape of the map matters.
    flat = scene_from_camera(camera, alpha, gain=float(gain.mean()), black_level=black)
    assert np.abs(flat - alpha[..., None] * colour)[0, 0].max() > 0.1 * alpha[0, 0] * colour[0, 0].max()


def test_camera_from_display_value_is_the_forward_chain():
    gain = radial_gain(8, 10)[..., None]
    value = np.array([0.25, 0.5, 1.0], np.float32)
    recorded = camera_from_display_value(value, gain=gain, black_level=0.01)
    np.testing.assert_allclose(recorded, gain * (0.01 + 0.99 * value), rtol=1e-6)
    # A fully covered pixel's camera light, undone, is the display value again.
    back = scene_from_camera(recorded, np.ones((8, 10), np.float32), gain=gain[..., 0], black_level=0.01)
    np.testing.assert_allclose(back, np.broadcast_to(value, back.shape), atol=1e-6)


def test_bad_tables_and_values_are_refused():
    with pytest.raises(InvalidParameterError, match="3×256"):
        CameraResponse(np.zeros((3, 255)))
    with pytest.raises(InvalidParameterError, match="must not decrease"):
        CameraResponse(np.stack([np.linspace(1, 0, 256)] * 3))
    with pytest.raises(InvalidParameterError, match="uint8"):
        CameraResponse.srgb().linearise(np.zeros((2, 2, 3), np.float32))
    with pytest.raises(InvalidParameterError, match="black_level"):
        scene_from_camera(np.zeros((2, 2, 3)), np.zeros((2, 2)), gain=1.0, black_level=1.0)
    with pytest.raises(InvalidParameterError, match="positive"):
        scene_from_camera(np.zeros((2, 2, 3)), np.zeros((2, 2)), gain=np.zeros((2, 2)), black_level=0.0)
