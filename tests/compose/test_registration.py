"""Registration (app.compose.registration) against known answers.

Independent truths: a linear ramp, which area averaging and bilinear interpolation both reproduce
exactly, so the warped value at an output pixel *is* the source coordinate that pixel came from;
the analytic Jacobian of a pure perspective homography; a finite-difference Jacobian; the area of a
small square mapped by OpenCV's own ``perspectiveTransform``.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from app.compose.registration import local_scale, scale_about, warp_to_output
from app.errors import InvalidParameterError


def coordinate_ramps(width: int, height: int) -> np.ndarray:
    """H×W×2: channel 0 is the pixel's x, channel 1 its y (pixel centres at integers)."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    return np.dstack([xs, ys, np.zeros_like(xs)])


def source_of_output_pixels(output_from_source: np.ndarray, width: int, height: int) -> np.ndarray:
    """Where each output pixel's centre comes from in the source (the inverse map), H×W×2."""
    vs, us = np.mgrid[0:height, 0:width].astype(np.float64)
    points = np.stack([us.ravel(), vs.ravel(), np.ones(us.size)])
    mapped = np.linalg.inv(output_from_source) @ points
    return (mapped[:2] / mapped[2]).T.reshape(height, width, 2)


def test_scale_about_keeps_its_centre_and_scales_distances_from_it():
    h = scale_about(1.7, (30.25, -4.5))
    centre = h @ np.array([30.25, -4.5, 1.0])
    np.testing.assert_allclose(centre, [30.25, -4.5, 1.0])
    point = h @ np.array([40.25, 5.5, 1.0])
    np.testing.assert_allclose(point[:2], [30.25 + 17.0, -4.5 + 17.0])


def test_warp_without_reduction_samples_where_the_homography_says():
    """Scale 1.3, a sub-pixel shift and a small rotation: each output pixel holds the ramp's value
    at the source point the inverse homography gives (to OpenCV's 1/32-px interpolation grid)."""
    angle = np.deg2rad(3.0)
    output_from_source = np.array([[1.3 * np.cos(angle), -1.3 * np.sin(angle), 2.37],
                                   [1.3 * np.sin(angle), 1.3 * np.cos(angle), -1.61], [0, 0, 1.0]])
    source = coordinate_ramps(120, 90)
    out = warp_to_output(source, output_from_source, (100, 80))
    truth = source_of_output_pixels(output_from_source, 100, 80)
    inside = ((truth[..., 0] > 1) & (truth[..., 0] < 118) & (truth[..., 1] > 1) & (truth[..., 1] < 88))
    error = np.abs(out[..., :2] - truth)[inside]
    assert inside.sum() > 5000
    assert error.max() < 0.05                    # a 0.5 px misregistration is ten times this


def test_reduction_keeps_the_pixel_centre_convention():
    """A 4× smaller output (the area-reduction branch): output pixel u covers source pixels
    4u … 4u+3, whose centre is x = (u + 0.5) × 4 − 0.5 = 4u + 1.5."""
    s = 0.25
    output_from_source = np.array([[s, 0, 0.5 * s - 0.5], [0, s, 0.5 * s - 0.5], [0, 0, 1.0]])
    source = coordinate_ramps(400, 240)
    out = warp_to_output(source, output_from_source, (100, 60))
    vs, us = np.mgrid[0:60, 0:100].astype(np.float32)
    np.testing.assert_allclose(out[..., 0], 4 * us + 1.5, atol=1e-3)
    np.testing.assert_allclose(out[..., 1], 4 * vs + 1.5, atol=1e-3)


def test_reduction_with_a_shift_and_rotation_lands_on_the_same_source_points():
    angle = np.deg2rad(-2.0)
    s = 0.3
    output_from_source = np.array([[s * np.cos(angle), -s * np.sin(angle), 3.2],
                                   [s * np.sin(angle), s * np.cos(angle), 1.7], [0, 0, 1.0]])
    source = coordinate_ramps(600, 400)
    out = warp_to_output(source, output_from_source, (160, 100))
    truth = source_of_output_pixels(output_from_source, 160, 100)
    inside = ((truth[..., 0] > 4) & (truth[..., 0] < 595) & (truth[..., 1] > 4) & (truth[..., 1] < 395))
    assert inside.sum() > 10000
    assert np.abs(out[..., :2] - truth)[inside].max() < 0.1    # source px; 0.5 output px is 1.67 source px


def test_warp_and_inverse_warp_round_trip():
    rng = np.random.default_rng(3)
    noise = rng.random((96, 128, 3)).astype(np.float32)
    smooth = cv2.GaussianBlur(noise, (0, 0), 4.0)
    smooth = (smooth - smooth.min()) / np.ptp(smooth)
    there = np.array([[1.02, 0.03, 1.4], [-0.02, 0.98, -0.8], [1.5e-4, -1e-4, 1.0]])
    moved = warp_to_output(smooth, there, (128, 96))
    back = warp_to_output(moved, np.linalg.inv(there), (128, 96))
    interior = (slice(12, -12), slice(12, -12))
    assert np.abs(back[interior] - smooth[interior]).max() < 0.01
    assert np.abs(moved[interior] - smooth[interior]).max() > 0.05      # it did move


def test_local_scale_of_a_perspective_homography_is_analytic():
    """u = x / w, v = y / w with w = p x + 1: det J = 1 / w³, so the local scale is w^(-3/2)."""
    p = 2e-3
    h = np.array([[1.0, 0, 0], [0, 1.0, 0], [p, 0, 1.0]])
    for x, y in [(0, 0), (100, 40), (-120, 300), (250, -80)]:
        w = p * x + 1
        assert local_scale(h, (x, y)) == pytest.approx(w ** -1.5, rel=1e-12)


def test_local_scale_matches_a_finite_difference_jacobian_and_a_mapped_area():
    h = np.array([[0.41, 0.05, 12.0], [-0.03, 0.44, 7.0], [2e-4, -3e-4, 1.0]])
    point = (640.0, 410.0)

    def apply(x, y):
        u, v, w = h @ np.array([x, y, 1.0])
        return np.array([u / w, v / w])

    step = 1e-3
    jac = np.column_stack([(apply(point[0] + step, point[1]) - apply(point[0] - step, point[1])) / (2 * step),
                           (apply(point[0], point[1] + step) - apply(point[0], point[1] - step)) / (2 * step)])
    assert local_scale(h, point) == pytest.approx(np.sqrt(abs(np.linalg.det(jac))), rel=1e-6)
    square = np.array([[[point[0] - 0.5, point[1] - 0.5], [point[0] + 0.5, point[1] - 0.5],
                        [point[0] + 0.5, point[1] + 0.5], [point[0] - 0.5, point[1] + 0.5]]], np.float64)
    area = cv2.contourArea(cv2.perspectiveTransform(square, h).astype(np.float32))
    assert local_scale(h, point) == pytest.approx(np.sqrt(area), rel=1e-4)


def test_a_degenerate_homography_or_photo_is_refused():
    photo = np.zeros((10, 10, 3), np.float32)
    with pytest.raises(InvalidParameterError, match="invertible"):
        warp_to_output(photo, np.zeros((3, 3)), (5, 5))
    with pytest.raises(InvalidParameterError, match="got shape"):
        warp_to_output(np.zeros((2, 2, 2, 2), np.float32), np.eye(3), (5, 5))
