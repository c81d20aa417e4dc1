"""Step 2, light: the camera response from exposure brackets (known exposure ratios fix the power
law), the display's black level and transfer curve, and the gain map (exposure times vignetting)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from app.compose.photometry import CameraResponse
from app.compose.registration import apply_homography
from app.errors import CalibrationError
from app.hardware.camera.base import CameraSettings
from app.shoot.calibrate.moves import take_photo
from app.shoot.calibrate.targets import Targets

# Exposure brackets as multiples of the shot's shutter time.
EXPOSURE_BRACKETS = (0.125, 0.25, 0.5, 1.0, 1.41, 2.0)


# The brightest white should land in this fraction of the sensor's full scale.
WHITE_RANGE = (0.70, 0.92)


WHITE_TARGET = 0.85


def patch_codes(count: int) -> np.ndarray:
    """Grey codes for the patches, spread over 0..255, shuffled over the frame (a fixed
    permutation) so that vignetting does not correlate with the code."""
    codes = np.round(np.linspace(0, 255, count)).astype(int)
    return codes[np.random.default_rng(12345).permutation(count)]


def _patch_means(pixels: np.ndarray, boxes_camera: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean code per patch and channel, its uncertainty in codes, and the fraction of clipped (255)
    values. Without noise to dither it (a noiseless camera), a uniform patch reads one whole code:
    its mean is then uncertain by the rounding (±0.5 code, 0.29 RMS)."""
    n = len(boxes_camera)
    means, sigma, clipped = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    for i, (x0, y0, x1, y1) in enumerate(boxes_camera):
        region = pixels[y0:y1, x0:x1].reshape(-1, 3).astype(np.float64)
        means[i] = region.mean(axis=0)
        std = region.std(axis=0)
        rounding = np.where(std < 0.6, 0.29, 0.0)
        sigma[i] = np.sqrt(std ** 2 / len(region) + rounding ** 2)
        clipped[i] = (region >= 255).mean(axis=0)
    return means, sigma, clipped


def _camera_box(h: np.ndarray, box, shrink: float, size) -> np.ndarray:
    """The camera-pixel box inside a display box's image, shrunk to its central ``shrink`` part."""
    x0, y0, x1, y1 = box
    cx, cy, hw, hh = (x0 + x1) / 2 - 0.5, (y0 + y1) / 2 - 0.5, (x1 - x0) * shrink / 2, (y1 - y0) * shrink / 2
    pts = apply_homography(h, np.array([[cx - hw, cy - hh], [cx + hw, cy - hh], [cx - hw, cy + hh], [cx + hw, cy + hh]]))
    xs, ys = np.sort(pts[:, 0]), np.sort(pts[:, 1])
    w, hgt = size
    return np.array([max(0, int(math.ceil(xs[1]))), max(0, int(math.ceil(ys[1]))),
                     min(w, int(xs[2])), min(hgt, int(ys[2]))])


def _spline_basis(codes: np.ndarray) -> np.ndarray:
    """Cubic B-spline basis over 0..255 on a square-root-spaced knot grid (dense where a camera's
    curve bends most, near black): the design matrix, rows per code value (non-integer allowed)."""
    from scipy.interpolate import BSpline

    interior = (np.linspace(0.0, 1.0, 15) ** 2 * 255.0)[1:-1]
    knots = np.concatenate([[0.0] * 4, interior, [255.0] * 4])
    x = np.clip(np.asarray(codes, np.float64), 0.0, 255.0)
    return BSpline.design_matrix(x, knots, 3).toarray()


def solve_response(means: np.ndarray, clipped: np.ndarray, exposures: np.ndarray,
                   code_sigma: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The inverse tone curve of one channel from patches photographed at several exposures.

    ``means[j, k]``: mean code of patch k at exposure j (relative times ``exposures[j]``),
    ``code_sigma`` its uncertainty in codes; returns ``(lut[256], q[k])`` with
    ``lut(means[j, k]) ≈ exposures[j] * q[k]``, ``lut(0) = 0``, ``lut(255) = 1``, by weighted least
    squares in relative terms. Patches near the ends of the code range (noise there is clipped,
    which biases the mean) are left out.
    """
    n_patch = means.shape[1]
    usable = (means > 1.5) & (means < 250.0) & (clipped < 0.002)
    rows_j, rows_k = np.nonzero(usable)
    if rows_j.size < 30:
        raise CalibrationError(f"only {rows_j.size} usable patch readings for the camera response (need 30)")
    y = means[rows_j, rows_k]
    basis = _spline_basis(y)
    n_coef = basis.shape[1]
    # Relative uncertainty of each reading: its code uncertainty through a curve of slope ~2.2 in
    # log-log terms (a typical camera's), with a floor.
    sigma = np.full(y.shape, 0.05) if code_sigma is None else code_sigma[rows_j, rows_k]
    relative_sigma = 2.2 * sigma / np.maximum(y, 1.0) + 2e-3
    # Initial relative weights from a gamma-2.2 guess (only the weights: the solution is the data's).
    guess = (y / 255.0) ** 2.2 + 2e-3
    solution = None
    for _ in range(3):
        weight = 1.0 / (guess * relative_sigma)
        a = np.zeros((rows_j.size + 2, n_coef + n_patch))
        a[:rows_j.size, :n_coef] = basis * weight[:, None]
        a[np.arange(rows_j.size), n_coef + rows_k] = -exposures[rows_j] * weight
        rhs = np.zeros(rows_j.size + 2)
        ends = _spline_basis(np.array([0.0, 255.0]))
        strong = 1e4
        a[-2, :n_coef] = ends[0] * strong           # lut(0) = 0
        a[-1, :n_coef] = ends[1] * strong           # lut(255) = 1
        rhs[-1] = strong
        solution, *_ = np.linalg.lstsq(a, rhs, rcond=None)
        guess = np.abs(basis @ solution[:n_coef]) + 2e-3
    coef, q = solution[:n_coef], solution[n_coef:]
    lut = _spline_basis(np.arange(256.0)) @ coef
    lut = np.maximum.accumulate(np.clip(lut, 0.0, None))
    lut /= lut[255]
    observed = np.zeros(n_patch, bool)
    observed[rows_k] = True
    q = np.where(observed, q, np.nan)
    return lut, q


@dataclass
class LightCalibration:
    response: CameraResponse
    black_level: float
    display_transfer: np.ndarray      # 3×256: the display's transfer curve, 0..1, black level removed
    gain: np.ndarray                  # H×W float32: linear camera signal of the display's white
    shutter_s: float                  # the shot's exposure time (the camera is left set to it)
    report: dict


def fit_gain_map(linear_white: np.ndarray, valid: np.ndarray, degree: int = 6) -> np.ndarray:
    """A smooth gain map (H×W float32): a 2-D polynomial fitted to one channel of the linearised
    white frame (H×W) where the camera sees the display's interior (``valid``), evaluated
    everywhere (noise averages out; vignetting is smooth)."""
    h, w = valid.shape
    step = max(1, min(h, w) // 60)
    ys, xs = np.mgrid[0:h:step, 0:w:step]
    grey = np.asarray(linear_white, np.float64)
    sel = valid[ys, xs]
    u, v = (xs[sel] - w / 2) / (w / 2), (ys[sel] - h / 2) / (h / 2)
    terms = [(i, j) for i in range(degree + 1) for j in range(degree + 1 - i)]
    a = np.stack([u ** i * v ** j for i, j in terms], axis=1)
    coef, *_ = np.linalg.lstsq(a, grey[ys, xs][sel], rcond=None)
    uu = ((np.arange(w) - w / 2) / (w / 2))[None, :]
    vv = ((np.arange(h) - h / 2) / (h / 2))[:, None]
    out = np.zeros((h, w), np.float64)
    for c, (i, j) in zip(coef, terms):
        out += c * (uu ** i) * (vv ** j)
    return np.maximum(out, 1e-4).astype(np.float32)


def calibrate_light(station, targets: Targets, camera_from_display: np.ndarray, *,
                    progress: Callable[[str], None] = lambda message: None) -> LightCalibration:
    """Step 2 of the module docstring. The lens stays where it is (near the standard focus)."""
    camera = station.camera
    size = station.camera_size()
    base_settings = getattr(camera, "settings", None) or CameraSettings()
    base = base_settings.shutter_s
    virtual = getattr(station, "virtual", None)
    if base is None and virtual is not None:
        base = virtual.model.sensor.shutter_s     # the virtual camera's nominal time
    if base is None:
        raise CalibrationError("the camera's shutter time is not known: set a fixed exposure before calibrating",
                               remedy="configure the camera's shutter time (manual exposure)")
    layout = targets.patch_layout()
    codes = patch_codes(len(layout))
    frame = targets.patch_frame(codes, layout)
    boxes = [_camera_box(camera_from_display, box, 0.5, size) for box in layout]
    readings, sigmas, clip_readings, exposures = [], [], [], []
    for factor in EXPOSURE_BRACKETS:
        camera.configure(dataclasses.replace(base_settings, shutter_s=base * factor))
        station.display.show(frame)
        shot = camera.capture()
        taken = float(shot.metadata.get("shutter_s", base * factor))
        means, sigma, clipped = _patch_means(shot.pixels, boxes)
        readings.append(means)
        sigmas.append(sigma)
        clip_readings.append(clipped)
        exposures.append(taken / base)
        progress(f"light: patches at {factor:g}x exposure")
    readings, sigmas, clip_readings = np.array(readings), np.array(sigmas), np.array(clip_readings)
    exposures = np.array(exposures)
    luts, qs = [], []
    for c in range(3):
        lut, q = solve_response(readings[:, :, c], clip_readings[:, :, c], exposures, sigmas[:, :, c])
        luts.append(lut)
        qs.append(q)
    response = CameraResponse(np.stack(luts).astype(np.float32))

    # Exposure: white should use the sensor's range without clipping.
    shutter = base
    camera.configure(dataclasses.replace(base_settings, shutter_s=shutter))
    white = targets.blank(255)
    valid = _display_mask(camera_from_display, targets, size)
    linear_white = response.linearise(take_photo(station, white))
    brightest = float(np.percentile(linear_white.mean(axis=2)[valid], 99.5))
    if not WHITE_RANGE[0] <= brightest <= WHITE_RANGE[1]:
        shutter = base * WHITE_TARGET / max(brightest, 1e-3)
        camera.configure(dataclasses.replace(base_settings, shutter_s=shutter))
        progress(f"light: exposure changed to {shutter:g} s (white was at {brightest:.0%} of full scale)")
        linear_white = response.linearise(take_photo(station, white))
    # A second white frame halves the noise in the gain fit.
    linear_white = 0.5 * (linear_white + response.linearise(take_photo(station, white)))
    gain_rgb = np.stack([fit_gain_map(linear_white[..., c], valid) for c in range(3)], axis=2)
    gain = gain_rgb.mean(axis=2).astype(np.float32)
    colour_balance = [float(np.median(gain_rgb[..., c][valid] / gain[valid])) for c in range(3)]

    # The display: each patch's radiance relative to white at its place.
    centres = [((x0 + x1) / 2 - 0.5, (y0 + y1) / 2 - 0.5) for x0, y0, x1, y1 in layout]
    cam_centres = apply_homography(camera_from_display, np.array(centres))
    transfer = np.zeros((3, 256))
    black = []
    for c in range(3):
        g = np.array([gain_rgb[int(round(np.clip(y, 0, size[1] - 1))), int(round(np.clip(x, 0, size[0] - 1))), c]
                      for x, y in cam_centres])
        relative = qs[c] * (shutter / base) / g   # q is the patch's signal at the base exposure
        ok = np.isfinite(relative)
        order = np.argsort(codes[ok])
        code_sorted, value_sorted = codes[ok][order], relative[ok][order]
        b = float(np.mean(value_sorted[code_sorted == 0])) if (code_sorted == 0).any() else 0.0
        black.append(b)
        top = float(np.mean(value_sorted[code_sorted == 255])) if (code_sorted == 255).any() else 1.0
        curve = np.interp(np.arange(256), code_sorted, (value_sorted - b) / max(top - b, 1e-9))
        transfer[c] = np.maximum.accumulate(np.clip(curve, 0.0, 1.0))
    black_level = float(np.clip(np.mean(black), 0.0, 0.5))
    report = {"exposures": exposures.tolist(), "patches": int(len(layout)), "shutter_s": shutter,
              "white_brightest": brightest, "black_level": black_level, "black_level_per_channel": black,
              "white_balance": colour_balance,
              "white_balance_locked": "the camera's white balance as set; recalibrate after changing it"}
    return LightCalibration(response, black_level, transfer.astype(np.float32), gain, shutter, report)


def _display_mask(camera_from_display, targets: Targets, size) -> np.ndarray:
    """Camera pixels that see the display's interior (away from its edges by the blur margin)."""
    width, height = targets.display_size
    m = targets.blur_margin_px / 2
    corners = np.array([[m, m], [width - 1 - m, m], [width - 1 - m, height - 1 - m], [m, height - 1 - m]])
    poly = apply_homography(camera_from_display, corners).astype(np.int32)
    mask = np.zeros((size[1], size[0]), np.uint8)
    cv2.fillConvexPoly(mask, poly, 1)
    return mask.astype(bool)
