"""The shot compositor (app.compose.shot_compositor) on synthetic photos with a known answer.

The photos are made here by running the light chain of app.compose.photometry forwards by hand:
a layer of known colour and coverage over each background (eq 6), the display's black level, a
vignetting gain map of known shape, the camera's tone curve, optional seeded noise, 8-bit
rounding. The camera has twice the output's sampling, and the calibrated homography maps display
pixel centres to camera pixel centres (d + 0.5) × 2 − 0.5, so the truth at an output pixel is the
fields' value at that pixel's centre.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.compose.backgrounds import BACKGROUNDS
from app.compose.photometry import CameraResponse
from app.compose.shot_compositor import ShotCompositor
from app.shoot.calibration import RigCalibration, ThinLensFocusMap

OUT_W, OUT_H = 96, 64
CAM_W, CAM_H = 2 * OUT_W, 2 * OUT_H
BLACK = 1 / 350
BACKGROUND_1, BACKGROUND_2 = BACKGROUNDS["dark-blue"], BACKGROUNDS["dark-green"]
CAMERA_FROM_DISPLAY = np.array([[2.0, 0, 0.5], [0, 2.0, 0.5], [0, 0, 1.0]])


def vignetting(width: int, height: int) -> np.ndarray:
    """Camera signal of peak white: 0.9 in the centre, 0.9 × 0.6 in the corners."""
    ys, xs = np.mgrid[0:height, 0:width]
    r2 = ((xs - (width - 1) / 2) ** 2 + (ys - (height - 1) / 2) ** 2) / (((width - 1) / 2) ** 2 + ((height - 1) / 2) ** 2)
    return (0.9 * (1 - 0.4 * r2)).astype(np.float32)


def layer_fields(u: np.ndarray, v: np.ndarray):
    """Smooth colour and coverage at output coordinates (u, v): empty left of u = 30, a soft disc
    (full inside) on the right."""
    colour = np.stack([0.2 + 0.6 * (u / OUT_W), 0.5 + 0.3 * np.sin(v / 9.0), 0.7 - 0.4 * (v / OUT_H)], axis=-1)
    r = np.hypot(u - 62.0, v - 32.0)
    alpha = np.clip((26.0 - r) / 8.0, 0.0, 1.0)
    return colour.astype(np.float32), alpha.astype(np.float32)


def output_grid():
    v, u = np.mgrid[0:OUT_H, 0:OUT_W].astype(np.float64)
    return u, v


def camera_grid(scale: float = 1.0):
    """Output coordinates of the camera's pixel centres for a photo whose eq-18 factor is
    ``scale``: that photo, scaled by ``scale`` about the optical centre, is the standard one."""
    y, x = np.mgrid[0:CAM_H, 0:CAM_W].astype(np.float64)
    cx, cy = CAM_W / 2 - 0.5, CAM_H / 2 - 0.5
    x, y = cx + scale * (x - cx), cy + scale * (y - cy)
    return (x + 0.5) / 2 - 0.5, (y + 0.5) / 2 - 0.5


def encode(linear: np.ndarray, response: CameraResponse) -> np.ndarray:
    """The camera's 8-bit value for linear light: the nearest entry of its table."""
    return np.stack([np.abs(linear[..., c, None] - response.lut[c]).argmin(axis=-1) for c in range(3)],
                    axis=-1).astype(np.uint8)


def photos(response: CameraResponse, gain: np.ndarray, *, noise: float = 0.0, seed: int = 0, scale: float = 1.0):
    u, v = camera_grid(scale)
    colour, alpha = layer_fields(u, v)
    rng = np.random.default_rng(seed)
    g = gain[..., None]
    shots = {}
    for role, background in (("shot_1", BACKGROUND_1), ("shot_2", BACKGROUND_2),
                             ("plate_1", BACKGROUND_1), ("plate_2", BACKGROUND_2)):
        a = alpha[..., None] if role.startswith("shot") else 0.0
        shown = a * colour + (1 - a) * np.asarray(background, np.float32)        # eq 6
        light = g * (BLACK + (1 - BLACK) * shown)
        if noise:
            light = light + rng.normal(0.0, noise, light.shape)
        shots[role] = encode(np.clip(light, 0, 1), response)
    return shots


def calibration(response, gain):
    return RigCalibration(camera_from_display=CAMERA_FROM_DISPLAY, response=response, gain=gain, black_level=BLACK,
                          focus_map=ThinLensFocusMap(50.0, 100.0, 0, 10_000), source="synthetic truth")


def composite(shots, response, gain, *, use_plates: bool, calibration_gain=None, scale: float = 1.0):
    compositor = ShotCompositor(output_size=(OUT_W, OUT_H), output_from_display=np.eye(3),
                                calibration=calibration(response, gain if calibration_gain is None else calibration_gain),
                                backgrounds=(BACKGROUND_1, BACKGROUND_2), use_plates=use_plates,
                                camera_size=(CAM_W, CAM_H))
    roles = ("shot_1", "shot_2", "plate_1", "plate_2") if use_plates else ("shot_1", "shot_2")
    done = None
    for role in roles:
        done = compositor.add_photo(0, role, shots[role], scale)
    assert done is not None
    return done


def truth():
    colour, alpha = layer_fields(*output_grid())
    return alpha[..., None] * colour, alpha


INTERIOR = (slice(3, -3), slice(3, -3))


@pytest.mark.parametrize("scale", [1.0, 1.05])
def test_a_layer_over_a_vignetted_camera_is_recovered_without_plates(scale):
    """At the standard focus and at one whose photo is 5 % smaller (eq 18's lambda = 1.05; with
    1 / lambda instead the photo would be registered 10 % too small, the edges 4.8 output px off)."""
    response = CameraResponse.srgb()
    gain = vignetting(CAM_W, CAM_H)
    premultiplied, alpha = composite(photos(response, gain, scale=scale), response, gain, use_plates=False,
                                     scale=scale)
    want_colour, want_alpha = truth()
    # Measured max alpha / colour error: 0.026 / 0.014 at lambda 1, 0.042 / 0.027 at 1.05 (8-bit
    # rounding over a gain that varies per camera pixel; the largest at the disc's clipped edge);
    # with eq 18's scale inverted, 0.46 / 0.33.
    assert np.abs(alpha - want_alpha)[INTERIOR].max() < 0.06
    assert np.abs(premultiplied - want_colour)[INTERIOR].max() < 0.04


def test_the_gain_maps_shape_is_used():
    """The same photos composited with the map's mean instead of the map are wrong by the
    vignetting's size in the corners (measured max colour error 0.102, against 0.0135 with the map)."""
    response = CameraResponse.srgb()
    gain = vignetting(CAM_W, CAM_H)
    shots = photos(response, gain)
    want_colour, _ = truth()
    with_map, _ = composite(shots, response, gain, use_plates=False)
    with_mean, _ = composite(shots, response, gain, use_plates=False, calibration_gain=float(gain.mean()))
    error_map = np.abs(with_map - want_colour)[INTERIOR].max()
    error_mean = np.abs(with_mean - want_colour)[INTERIOR].max()
    assert error_map < 0.02 and error_mean > 5 * error_map


def test_predicted_backgrounds_are_quantised_as_the_camera_records_them():
    """No plates, no noise, a uniform gain: where the layer is empty the camera recorded each
    background with one constant rounding error, exactly as :meth:`CameraResponse.as_recorded`
    predicts it, so the matte is empty there too. Without that step the 8-bit rounding of the
    dark backgrounds is read as coverage (measured: alpha 0.0050 everywhere in the empty region
    without it, 1e-17 with it)."""
    response = CameraResponse.srgb()
    gain = 0.85
    _, alpha = composite(photos(response, np.full((CAM_H, CAM_W), gain, np.float32)), response, gain,
                         use_plates=False)
    u, v = output_grid()
    empty = (u > 3) & (u < 30) & (v > 3) & (v < OUT_H - 4)      # the disc starts at u = 36
    assert np.abs(alpha[empty]).max() < 1e-4


def test_plates_are_low_passed_so_their_noise_stays_out_of_the_matte():
    """Noisy photos (seeded) with plates: the plates are low-passed (PLATE_SMOOTHING_PX) as they
    arrive, so the matte's error where the layer is empty is mostly the two shots' noise.
    Measured RMS alpha there: 0.0169 with the low-pass, 0.0263 without (seeds 5-7: 0.0161-0.0169
    and 0.0257-0.0263); the bound sits between."""
    response = CameraResponse.srgb()
    gain = vignetting(CAM_W, CAM_H)
    shots = photos(response, gain, noise=0.01, seed=5)
    _, alpha = composite(shots, response, gain, use_plates=True)
    u, v = output_grid()
    empty = (u > 6) & (u < 30) & (v > 6) & (v < OUT_H - 7)
    rms = float(np.sqrt(np.mean(alpha[empty] ** 2)))
    assert rms < 0.021


def test_a_highlight_photo_s_black_is_taken_from_the_photo_so_its_rounding_adds_no_light():
    """A highlight frame (the display black but for a small bright disc) photographed at T times the
    exposure records the display's black as one 8-bit code, rounded: not T times the calibrated
    black. Merged at weight E / T, the calibrated one would leave that rounding as a disc of light
    over the whole reach; measured on the photo outside its reach, the merge adds nothing where the
    frame is black. (Flat camera gain: the black's rounding is then the same code everywhere.)"""
    from app.compose.brackets import HighlightMerge

    response = CameraResponse.srgb()
    gain = np.full((CAM_H, CAM_W), 0.9, np.float32)
    shots = photos(response, gain)
    exposure, weight = 8.0, 5.0
    u, v = camera_grid()
    bright = (np.hypot(u - 62.0, v - 32.0) < 4.0)[..., None]
    light = exposure * gain[..., None] * (BLACK + (1 - BLACK) * np.where(bright, 1.0, 0.0)) * np.ones(3)
    shots["highlight"] = encode(np.clip(light, 0, 1).astype(np.float32), response)
    # The photo's black code at T is not T x the calibrated black (the test's premise).
    recorded = response.linearise(shots["highlight"][:4, :4])[0, 0, 1]
    assert abs(recorded - exposure * 0.9 * BLACK) > 2e-4
    uo, vo = output_grid()
    reach = (np.hypot(uo - 62.0, vo - 32.0) < 14.0).astype(np.float32)
    annulus = (np.hypot(uo - 62.0, vo - 32.0) > 7.0) & (reach > 0)

    def layer(with_highlight: bool):
        compositor = ShotCompositor(output_size=(OUT_W, OUT_H), output_from_display=np.eye(3),
                                    calibration=calibration(response, gain), backgrounds=(BACKGROUND_1, BACKGROUND_2),
                                    use_plates=True, camera_size=(CAM_W, CAM_H))
        merge = (HighlightMerge("highlight", weight, exposure, (0, 1), reach),) if with_highlight else None
        done = None
        for role in ("plate_1", "plate_2", "shot_1", "shot_2") + (("highlight",) if with_highlight else ()):
            done = compositor.add_photo(0, role, shots[role], 1.0, highlight=merge)
        return done

    plain, merged = layer(False), layer(True)
    added = merged[0] - plain[0]
    assert np.abs(added[annulus]).max() < 5e-5           # nothing where the frame was black
    assert added[(np.hypot(uo - 62.0, vo - 32.0) < 2.0)].min() > 1.0     # the light itself is merged


def test_a_reserved_layer_blends_in_later_as_in_its_turn():
    """A digital layer made on another thread: its place held (``reserve_layer``), the photographed
    layer behind it blended meanwhile, the layer added when it comes. Eq 22's *under* is
    associative, so the picture is the one blended in order, to float rounding; the picture so
    far stays at the layers before the reserved one meanwhile. Not with surface joins."""
    from app.errors import InvalidParameterError

    response = CameraResponse.gamma(2.2)
    gain = vignetting(CAM_W, CAM_H)
    rng = np.random.default_rng(3)
    front = (rng.uniform(0, 0.4, (OUT_H, OUT_W, 3)).astype(np.float32), rng.uniform(0, 0.5, (OUT_H, OUT_W)).astype(np.float32))
    digital = (rng.uniform(0, 0.3, (OUT_H, OUT_W, 3)).astype(np.float32), rng.uniform(0, 0.6, (OUT_H, OUT_W)).astype(np.float32))
    digital = (digital[0] * digital[1][..., None], digital[1])
    shots = photos(response, gain)

    def compositor(join=False):
        return ShotCompositor(output_size=(OUT_W, OUT_H), output_from_display=np.eye(3),
                              calibration=calibration(response, gain), backgrounds=(BACKGROUND_1, BACKGROUND_2),
                              use_plates=True, camera_size=(CAM_W, CAM_H), surface_join=join)

    in_order, later = compositor(), compositor()
    for c in (in_order, later):
        c.add_layer(*front)
    in_order.add_layer(*digital)
    before = later.srgb_image().copy()
    later.reserve_layer()
    assert later.reserved and not later.can_reserve
    for c in (in_order, later):
        for role in ("shot_1", "shot_2", "plate_1", "plate_2"):
            c.add_photo(1, role, shots[role], 1.0)
    np.testing.assert_array_equal(later.srgb_image(), before)       # the layers before it, so far
    later.add_reserved_layer(*digital)
    assert not later.reserved and later.layers_added == in_order.layers_added == 3
    np.testing.assert_allclose(later.linear_image(), in_order.linear_image(), rtol=0, atol=2e-6)
    assert int(np.abs(later.srgb_image().astype(int) - in_order.srgb_image()).max()) <= 1
    assert float(np.abs(later.srgb_image().astype(int) - before).max()) > 10        # the layers after it show now
    with pytest.raises(InvalidParameterError, match="no layer is reserved"):
        later.add_reserved_layer(*digital)
    joined = compositor(join=True)
    assert not joined.can_reserve
    with pytest.raises(InvalidParameterError, match="without surface joins"):
        joined.reserve_layer()
    with pytest.raises(InvalidParameterError, match="once a shot"):
        later.reserve_layer()
