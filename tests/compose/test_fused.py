"""The fused kernels (issue 13) against the numpy steps they replace, value for value."""

import cv2
import numpy as np
import pytest

from app.compose import kernels
from app.compose.blending import IncrementalCompositor, normalise
from app.colour import linear_to_srgb8, srgb8_boundaries
from app.compose.matting import matte
from app.compose.photometry import CameraResponse, scene_from_camera
from app.errors import InvalidParameterError


def test_the_srgb_boundaries_reproduce_linear_to_srgb8_exactly():
    boundaries = srgb8_boundaries()
    assert boundaries.shape == (255,) and (np.diff(boundaries) > 0).all()
    # Every code's boundary and its float32 neighbours on both sides.
    values = np.concatenate([boundaries, np.nextafter(boundaries, 0), np.nextafter(boundaries, 2),
                             np.float32([0, 1e-9, 0.5, 1.0, 1.5])]).astype(np.float32)
    codes = np.searchsorted(boundaries, values, side="right")
    np.testing.assert_array_equal(codes, linear_to_srgb8(values))


@pytest.mark.parametrize("seed", [0, 1])
def test_the_picture_kernel_is_eq_23_and_its_srgb8(seed):
    rng = np.random.default_rng(seed)
    alpha = rng.random((120, 170), dtype=np.float32)
    alpha[:5] = 0.0                                            # uncovered pixels
    colour = (rng.random((120, 170, 3), dtype=np.float32) * 1.3 - 0.1) * alpha[..., None]
    linear, srgb = kernels.picture(colour, alpha, srgb8_boundaries())
    expected = np.clip(normalise(colour, alpha), 0.0, None)
    np.testing.assert_array_equal(linear, expected)
    np.testing.assert_array_equal(srgb, linear_to_srgb8(expected))


@pytest.mark.parametrize("support", [False, True])
@pytest.mark.parametrize("plates", [False, True])
@pytest.mark.parametrize("gain_map", [False, True])
def test_matte_scene_under_equals_matte_then_scene_colour_then_blend(plates, gain_map, support):
    rng = np.random.default_rng(3)
    h, w = 90, 130
    k1, k2 = np.float32([0.01, 0.02, 0.2]), np.float32([0.01, 0.2, 0.02])
    if plates:
        vignette = (0.8 + 0.2 * rng.random((h, w, 1))).astype(np.float32)
        k1, k2 = k1 * vignette, k2 * vignette
    alpha = rng.random((h, w), dtype=np.float32)
    seen = rng.random((h, w, 3), dtype=np.float32) * 0.5 * alpha[..., None]
    shots = [seen + (1 - alpha)[..., None] * k + rng.normal(0, 0.003, (h, w, 3)).astype(np.float32) for k in (k1, k2)]
    gain = (0.7 + 0.2 * rng.random((h, w))).astype(np.float32) if gain_map else np.float32(0.85)
    black, scale = 1 / 350, 1 / 1.7
    before = IncrementalCompositor(h, w)
    before.add(rng.random((h, w, 3), dtype=np.float32) * 0.3, rng.random((h, w), dtype=np.float32) * 0.6)
    after = IncrementalCompositor(h, w)
    after.colour[:], after.alpha[:] = before.colour, before.alpha

    colour, alpha_ref = matte(shots[0], shots[1], k1, k2)
    mask = None
    if support:
        # Issue 12's layer support mask, applied as the numpy path did: matte, then x support,
        # then the scene's colour (the fused pass multiplies inside).
        mask = np.clip(rng.random((h, w), dtype=np.float32) * 2 - 0.5, 0, 1).astype(np.float32)
        alpha_ref = alpha_ref * mask
        colour = colour * mask[..., None]
    premultiplied = scene_from_camera(colour, alpha_ref, gain=gain, black_level=black) * np.float32(scale)
    before.add(premultiplied, alpha_ref)

    def as_k(k):
        return k if k.ndim == 3 else k.reshape(1, 1, 3)

    gain_2d = gain if gain_map else np.full((1, 1), gain, np.float32)
    fused_colour, fused_alpha = kernels.matte_scene_under(
        shots[0], shots[1], np.ascontiguousarray(as_k(k1)), np.ascontiguousarray(as_k(k2)), gain_2d,
        black_level=black, scale=scale, min_separation=1e-4, acc_colour=after.colour, acc_alpha=after.alpha,
        support=mask)
    np.testing.assert_allclose(fused_alpha, alpha_ref, atol=2e-6)
    np.testing.assert_allclose(fused_colour, premultiplied, atol=2e-6)
    np.testing.assert_allclose(after.colour, before.colour, atol=2e-6)
    np.testing.assert_allclose(after.alpha, before.alpha, atol=2e-6)


def test_linearise_is_the_response_table():
    response = CameraResponse.gamma(2.2)
    pixels = np.random.default_rng(0).integers(0, 256, (70, 90, 3)).astype(np.uint8)
    np.testing.assert_array_equal(kernels.linearise(pixels, response.lut), response.linearise(pixels))
    # A view (a crop) works as well.
    np.testing.assert_array_equal(kernels.linearise(pixels[5:50, 7:80], response.lut),
                                  response.linearise(np.ascontiguousarray(pixels[5:50, 7:80])))


def test_area_weights_are_each_output_sample_s_overlap_with_the_input():
    # An integer ratio is a box of that many samples.
    first, count, weights = kernels.area_weights(12, 4)
    assert first.tolist() == [0, 3, 6, 9] and count.tolist() == [3, 3, 3, 3]
    np.testing.assert_allclose(weights, 1 / 3)
    # 5 to 2: [0, 2.5) and [2.5, 5): the middle sample split in halves.
    first, count, weights = kernels.area_weights(5, 2)
    assert first.tolist() == [0, 2] and count.tolist() == [3, 3]
    np.testing.assert_allclose(weights, [[0.4, 0.4, 0.2], [0.2, 0.4, 0.4]])
    first, count, weights = kernels.area_weights(3008, 1203)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, rtol=1e-6)
    assert first[-1] + count[-1] == 3008
    with pytest.raises(ValueError):
        kernels.area_weights(10, 11)


@pytest.mark.parametrize("size", [(1203, 800), (1180, 785), (752, 500), (3008, 2000)])
def test_linearise_reduced_is_the_linearised_photo_area_reduced(size):
    """The fused pass against linearise then OpenCV's INTER_AREA: the same to float rounding, but
    where OpenCV leaves out a sample's overlap under 1/1000 of a pixel (3008 to 1203: a ratio of
    2.5004, whose cells' ends drift across the samples; on noise, 3.3e-4 of the brightest value at most)."""
    rng = np.random.default_rng(5)
    pixels = rng.integers(0, 256, (2000, 3008, 3), dtype=np.uint8)
    lut = np.stack([((np.arange(256) / 255.0) ** g).astype(np.float32) for g in (2.2, 2.0, 2.4)])
    want = cv2.resize(kernels.linearise(pixels, lut), size, interpolation=cv2.INTER_AREA)
    for threaded in (False, True):
        with kernels.threaded(threaded):
            got = kernels.linearise_reduced(pixels, lut, size)
        assert got.shape == (size[1], size[0], 3)
        np.testing.assert_allclose(got, want, rtol=0, atol=5e-4 * float(want.max()))
    if size != (1203, 800):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)


def test_matte_still_refuses_nan_and_infinity():
    shot = np.zeros((8, 8, 3), np.float32)
    for bad in (np.nan, np.inf, -np.inf):
        broken = shot.copy()
        broken[7, 7, 2] = bad
        with pytest.raises(InvalidParameterError, match="NaN or infinity"):
            matte(broken, shot, (0, 0, 0.2), (0, 0.2, 0))
    assert kernels.all_finite(shot)


def _highlight_merged_by_numpy(shots, frame, reach, black, *, weight, exposure, serves):
    """The numpy steps the fused highlight merge replaces: the photo's black measured by boolean
    indexing outside the reach, the frame set to that black outside, then ``merge_highlight``."""
    from app.compose.brackets import merge_highlight

    black = np.asarray(black, np.float32)
    if reach is not None:
        inside = reach > 0
        measured = frame[~inside].mean(axis=0, dtype=np.float64)
        predicted = np.float32(exposure) * np.broadcast_to(black, frame.shape)[~inside].mean(axis=0, dtype=np.float64)
        scale = measured / predicted
        black = black * np.where((scale > 0.5) & (scale < 2.0), scale, 1.0).astype(np.float32)
        frame = np.where(inside[..., None], frame, np.float32(exposure) * black)
    return [merge_highlight(shot, frame, weight=weight, exposure=exposure, black_camera=black) if n in serves else shot
            for n, shot in enumerate(shots)]


@pytest.mark.parametrize("threads", [False, True])
@pytest.mark.parametrize("black_shape", ["number", "triple", "map"])
@pytest.mark.parametrize("with_reach", [False, True])
@pytest.mark.parametrize("serves", [(0, 1), (1,)])
def test_the_fused_highlight_merge_is_the_numpy_merge(threads, black_shape, with_reach, serves):
    from app.compose.shot_compositor import _as_3d, _black_scale_as_photographed

    rng = np.random.default_rng(7)
    height, width = 90, 130
    black = {"number": np.float32(0.004), "triple": np.float32([0.004, 0.005, 0.003]),
             "map": rng.uniform(0.003, 0.006, (height, width, 1)).astype(np.float32)}[black_shape]
    exposure, weight = 6.0, 4.5
    yy, xx = np.mgrid[:height, :width]
    reach = (np.hypot(xx - 60, yy - 40) < 25).astype(np.float32) if with_reach else None
    # Outside the reach: the display's black, recorded 7 % brighter than calibrated (its rounding).
    frame = (np.float32(exposure) * 1.07 * np.broadcast_to(black, (height, width, 3))
             + rng.normal(0, 1e-4, (height, width, 3))).astype(np.float32)
    frame[np.hypot(xx - 60, yy - 40) < 6] += np.float32(0.9)
    shots = [rng.uniform(0, 0.8, (height, width, 3)).astype(np.float32) for _ in range(2)]
    expected = _highlight_merged_by_numpy(shots, frame, reach, black, weight=weight, exposure=exposure, serves=serves)

    merged = [shot.copy() for shot in shots]
    black_3d = _as_3d(black)
    scale = np.ones(3, np.float32) if reach is None else _black_scale_as_photographed(frame, black_3d, reach, exposure)
    if reach is not None:
        np.testing.assert_allclose(scale, 1.07, rtol=2e-3)      # the photo's own black was measured
    with kernels.threaded(threads):
        kernels.merge_highlight_inside(tuple(merged[n] if n in serves else None for n in (0, 1)), frame, reach,
                                       black_3d, scale, weight=weight, exposure=exposure)
    for n in (0, 1):
        np.testing.assert_allclose(merged[n], expected[n], rtol=0, atol=2e-6)
    if 0 not in serves:
        np.testing.assert_array_equal(merged[0], shots[0])      # a shot it does not serve is untouched
