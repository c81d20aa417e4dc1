"""Registration: bring a photo of the screen into the output frame (paper eq 18 plus the rig's
homography).

Transforms are named ``target_from_source`` and compose right to left:
``output_from_camera = output_from_display @ display_from_camera``. Homographies are 3×3 arrays
acting on pixel coordinates whose pixel centres are integers (OpenCV's convention).

A photo usually has more pixels than the output (a 3008-px camera for a 1203-px picture), so it
is first reduced by area averaging (``cv2.INTER_AREA``) to about the output's sampling, and only
then warped with bilinear interpolation: warping straight down would alias.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from app.errors import InvalidParameterError


def scale_about(factor: float, centre: tuple[float, float]) -> np.ndarray:
    """Scaling by ``factor`` about ``centre`` (eq 18 scales a photo about the optical centre)."""
    cx, cy = centre
    return np.array([[factor, 0.0, cx * (1 - factor)], [0.0, factor, cy * (1 - factor)], [0.0, 0.0, 1.0]])


def apply_homography(h: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Where the homography ``h`` maps ``points`` (N×2, pixel centres at integers)."""
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    return cv2.perspectiveTransform(pts[None], np.asarray(h, np.float64))[0]


def homography_difference_px(a: np.ndarray, b: np.ndarray, points: np.ndarray) -> float:
    """RMS distance in target px between where two homographies put the same source ``points``."""
    d = apply_homography(a, points) - apply_homography(b, points)
    return float(np.sqrt((d ** 2).sum(axis=1).mean()))


def local_scale(homography: np.ndarray, point: tuple[float, float]) -> float:
    """sqrt(|det J|) of the homography at ``point``: target pixels per source pixel there."""
    h = np.asarray(homography, np.float64)
    x, y = point
    w = h[2, 0] * x + h[2, 1] * y + h[2, 2]
    u = (h[0, 0] * x + h[0, 1] * y + h[0, 2]) / w
    v = (h[1, 0] * x + h[1, 1] * y + h[1, 2]) / w
    jac = np.array([[h[0, 0] - u * h[2, 0], h[0, 1] - u * h[2, 1]],
                    [h[1, 0] - v * h[2, 0], h[1, 1] - v * h[2, 1]]]) / w
    return math.sqrt(abs(np.linalg.det(jac)))


def area_reduction(output_from_camera: np.ndarray, photo_size: tuple[int, int]):
    """Where a photo of ``photo_size`` = (width, height) has well over one pixel per output pixel
    (under 0.8 output px per camera px), the size to area-reduce it to first (about the output's
    sampling: anti-aliasing) and the homography from that reduced image to the output; else None
    (the photo is warped as it is)."""
    h = np.asarray(output_from_camera, np.float64)
    width, height = photo_size
    scale = local_scale(h, (width / 2.0, height / 2.0))
    if scale >= 0.8:
        return None
    reduced_w = max(1, round(width * scale))
    reduced_h = max(1, round(height * scale))
    sx, sy = reduced_w / width, reduced_h / height
    # Pixel centres: x_reduced = (x + 0.5) * sx - 0.5.
    reduced_from_camera = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])
    return (reduced_w, reduced_h), h @ np.linalg.inv(reduced_from_camera)


def check_homography(output_from_camera: np.ndarray) -> np.ndarray:
    """``output_from_camera`` as a float64 3×3 array, refused unless finite and invertible."""
    h = np.asarray(output_from_camera, np.float64)
    if h.shape != (3, 3) or not np.isfinite(h).all() or abs(np.linalg.det(h)) < 1e-12:
        raise InvalidParameterError(f"output_from_camera must be an invertible finite 3×3 homography, got {h!r}")
    return h


def warp_reduced(reduced: np.ndarray, output_from_reduced: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The bilinear warp of an image already reduced to about the output's sampling."""
    return cv2.warpPerspective(reduced, output_from_reduced, size, flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE)


def warp_to_output(photo: np.ndarray, output_from_camera: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resample ``photo`` (H×W×C float32) into an output frame of ``size`` = (width, height)."""
    photo = np.ascontiguousarray(photo, dtype=np.float32)
    if photo.ndim not in (2, 3):
        raise InvalidParameterError(f"a photo must be H×W or H×W×C, got shape {photo.shape}")
    h = check_homography(output_from_camera)
    reduction = area_reduction(h, (photo.shape[1], photo.shape[0]))
    if reduction is not None:
        (reduced_w, reduced_h), h = reduction
        photo = cv2.resize(photo, (reduced_w, reduced_h), interpolation=cv2.INTER_AREA)
    return warp_reduced(photo, h, size)
