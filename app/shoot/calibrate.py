"""Calibrating a station: what the shot needs beyond the rig description, measured with the
station's own camera, display and focus motor (EQUATIONS.md §2; the paper's Sec. 4).

Units and conventions:

- Display and camera coordinates are pixels with pixel *centres* at integers (OpenCV's
  convention, as in :mod:`app.compose.registration`); ``camera_from_display`` maps the former to
  the latter.
- Motor positions are drive steps (0 = home, the infinity stop); every table position is
  approached from below, as the shot approaches its layers.
- Blur is the signed radius of the defocus disc *in the plane of the screen*, in display pixels
  (> 0 background-like: focused in front of the screen; < 0 foreground-like), the quantity the
  planner asks for (:func:`app.optics.physical.physical_focus_for_screen_blur`).
- Scale ``k = m / m_s`` is the screen's magnification relative to the standard focus (eq 17);
  refocusing scales the image about the optical centre (the sensor's centre) by ``k``.
- Light is linear, relative to the camera's full scale (``response.lut[:, 255] = 1``).

The procedure (:func:`calibrate`):

1. **Reference geometry.** Near the nominal standard focus, a ChArUco board fills the display;
   its corners give a first camera-from-display homography (``cv2.findHomography``).
2. **Light.** A frame of grey patches is photographed at several shutter times (exposure
   bracketing). A camera response and a display transfer curve are only jointly determined up
   to a power law (``T⁻¹ → (T⁻¹)^γ`` and ``L → L^γ`` explain the same photos); known exposure
   *ratios* break that: ``T⁻¹(y[k, j]) = t_j Q_k`` for patch k at shutter time t_j is linear
   in the unknown table ``T⁻¹`` (a cubic B-spline over the codes) and the patch values ``Q_k``,
   with ``T⁻¹(0) = 0`` (no light, no signal) and ``T⁻¹(255) = 1`` (the scale). Per channel. The
   patches' radiances relative to white then give the display's black level and transfer curve;
   a white frame, linearised, is the gain map (exposure times vignetting), smoothed by a
   low-order polynomial. The exposure is checked to use the sensor's range (white at 70–92 % of
   full scale at the brightest, else the shutter time is changed) and white balance stays as
   the camera is set (locked: the calibration is valid for these settings only).
3. **Focus sweep.** Over the motor's range, a frame with a large white rectangle (a ChArUco
   board inside it) is photographed at each position. Across each of the rectangle's four
   edges the linearised, flat-fielded photo is sampled in display coordinates and averaged
   along the edge; the profile is fitted by a disc's edge-spread function (the virtual and a
   real lens's defocus PSF is close to a disc) convolved with a small Gaussian (display pixels,
   sensor pixels, resampling): that gives the blur radius at any defocus. The positions of the
   opposite edges give the magnification, also where the board is unreadable. Where the board
   is readable its corners give a homography per position. The blur's sign follows from where
   its minimum lies (eq 17's magnification grows monotonically through it, which is checked).
   Smooth models fitted over the sweep — ``R(p) = (a0 + a1 p + a2 p²) / (1 + b p)`` and
   ``k(p) = (c0 + c1 p) / (1 + d p)``, the forms a thin lens on a linear helicoid gives — give
   the standard focus (R = 0) and a dense table.
4. **Backlash.** The board at a position near the standard focus, approached from below and
   from above: the magnification ratio over the sweep's slope of ``ln k`` is the backlash.
5. **Standard geometry.** The board at the standard focus: ``camera_from_display`` (with the
   reprojection RMS of the fit), corrected for the fraction of a step between the nearest motor
   position and the measured standard focus.

:func:`quick_check` (two photos) compares a station with a stored calibration;
:func:`focus_map_from_distance_pairs` is the paper's procedure (a focus table from autofocus at
measured distances), :func:`virtual_autofocus_pairs` simulates it on the virtual rig.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import threading
from dataclasses import dataclass, field
from typing import Callable

import cv2
import numpy as np

from app.compose.photometry import CameraResponse
from app.errors import CalibrationError, InvalidParameterError
from app.hardware.camera.base import CameraSettings
from app.optics.lens import Rig
from app.optics.physical import (focus_for_distance_from_sensor_mm, image_distance_for_focus_mm,
                                 magnification_at_focus, max_background_blur_screen_mm, standard_setting_mm)
from app.shoot.calibration import MeasuredFocusMap, RigCalibration

log = logging.getLogger(__name__)

CALIBRATION_VERSION = 1
# Exposure brackets as multiples of the shot's shutter time.
EXPOSURE_BRACKETS = (0.125, 0.25, 0.5, 1.0, 1.41, 2.0)
# The brightest white should land in this fraction of the sensor's full scale.
WHITE_RANGE = (0.70, 0.92)
WHITE_TARGET = 0.85
ARUCO_DICTIONARY = cv2.aruco.DICT_4X4_1000


# ================================================================================ helpers
def scale_about(factor: float, centre: tuple[float, float]) -> np.ndarray:
    cx, cy = centre
    return np.array([[factor, 0.0, cx * (1 - factor)], [0.0, factor, cy * (1 - factor)], [0.0, 0.0, 1.0]])


def apply_homography(h: np.ndarray, points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    return cv2.perspectiveTransform(pts[None], np.asarray(h, np.float64))[0]


def homography_difference_px(a: np.ndarray, b: np.ndarray, display_points: np.ndarray) -> float:
    """RMS distance in camera px between where two homographies put the same display points."""
    d = apply_homography(a, display_points) - apply_homography(b, display_points)
    return float(np.sqrt((d ** 2).sum(axis=1).mean()))


def display_grid(box: tuple[float, float, float, float], n: int = 15) -> np.ndarray:
    x0, y0, x1, y1 = box
    xs, ys = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    return np.stack([xs.ravel(), ys.ravel()], axis=1)


def rig_fingerprint(station) -> str:
    """A hash of what a calibration is valid for, as the station describes itself: the rig
    description (lens, d_IS, screen, sensor), the camera model and its image size, the display's
    size and the focus drive. (``screen_px_per_output_px`` is a rendering choice, not part of the
    rig.) What the description cannot say — a moved camera, another copy of a lens — the photos of
    :func:`quick_check` find."""
    rig = dict(station.rig.to_dict())
    rig.pop("screen_px_per_output_px", None)
    description = {"rig": rig, "camera": getattr(station.camera, "name", type(station.camera).__name__),
                   "camera_size": list(station.camera_size()), "display_size": list(station.display.size),
                   "focus": getattr(station.focus, "name", type(station.focus).__name__)}
    return hashlib.sha256(json.dumps(description, sort_keys=True).encode()).hexdigest()[:16]


def _move_from_below(station, steps: int, margin: int, cancel=None) -> int:
    """Go to ``steps`` so that the last motion was upwards (the shot's direction)."""
    limits = station.focus.limits
    steps = int(np.clip(steps, limits.min_steps, limits.max_steps))
    if station.focus.position >= steps:
        station.focus.move_and_wait(max(limits.min_steps, steps - margin), cancel=cancel)
    return station.focus.move_and_wait(steps, cancel=cancel)


def _move_from_above(station, steps: int, margin: int, cancel=None) -> int:
    limits = station.focus.limits
    steps = int(np.clip(steps, limits.min_steps, limits.max_steps))
    if station.focus.position <= steps:
        station.focus.move_and_wait(min(limits.max_steps, steps + margin), cancel=cancel)
    return station.focus.move_and_wait(steps, cancel=cancel)


def _photo(station, frame: np.ndarray) -> np.ndarray:
    station.display.show(frame)
    return station.camera.capture().pixels


# ================================================================================ targets
@dataclass
class Board:
    """A ChArUco board drawn at ``origin`` (its top-left pixel) with ``square_px`` squares."""

    board: object
    origin: tuple[int, int]
    square_px: int
    squares: tuple[int, int]

    def image(self) -> np.ndarray:
        sx, sy = self.squares
        return self.board.generateImage((sx * self.square_px, sy * self.square_px), marginSize=0, borderBits=1)

    def corners_display(self, ids: np.ndarray) -> np.ndarray:
        """Display coordinates of the inner corners ``ids`` (a corner between pixels j-1 and j lies at j - 0.5)."""
        corners = np.asarray(self.board.getChessboardCorners(), np.float64)[:, :2] / self.board.getSquareLength()
        return corners[np.asarray(ids).ravel()] * self.square_px + np.array(self.origin, np.float64) - 0.5

    def box(self) -> tuple[float, float, float, float]:
        x, y = self.origin
        return (x - 0.5, y - 0.5, x - 0.5 + self.squares[0] * self.square_px, y - 0.5 + self.squares[1] * self.square_px)


def make_board(box: tuple[int, int, int, int], square_px: int) -> Board | None:
    """The largest board of ``square_px`` squares centred in the display box (x0, y0, x1, y1)."""
    x0, y0, x1, y1 = box
    sx, sy = (x1 - x0) // square_px, (y1 - y0) // square_px
    if sx < 4 or sy < 3:
        return None
    dictionary = cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARY)
    board = cv2.aruco.CharucoBoard((int(sx), int(sy)), float(square_px), 0.72 * square_px, dictionary)
    ox = x0 + ((x1 - x0) - sx * square_px) // 2
    oy = y0 + ((y1 - y0) - sy * square_px) // 2
    return Board(board, (int(ox), int(oy)), int(square_px), (int(sx), int(sy)))


def detect_board(pixels: np.ndarray, board: Board, *, min_corners: int = 12) -> tuple[np.ndarray, np.ndarray] | None:
    """``(display_points, camera_points)`` of the board's corners seen in the photo, or ``None``."""
    grey = cv2.cvtColor(np.ascontiguousarray(pixels), cv2.COLOR_RGB2GRAY)
    detector = cv2.aruco.CharucoDetector(board.board)
    corners, ids, _, _ = detector.detectBoard(grey)
    if ids is None or len(ids) < min_corners:
        return None
    # OpenCV has already refined the chessboard corners to subpixel precision.
    return board.corners_display(ids), corners.reshape(-1, 2).astype(np.float64)


def fit_homography(display_points: np.ndarray, camera_points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares camera-from-display homography and its reprojection RMS (camera px)."""
    h, _ = cv2.findHomography(display_points, camera_points, 0)
    if h is None:
        raise CalibrationError("the board's corners do not determine a homography")
    h = h / h[2, 2]
    residual = apply_homography(h, display_points) - camera_points
    return h, float(np.sqrt((residual ** 2).sum(axis=1).mean()))


@dataclass
class Targets:
    """What the display shows during calibration, laid out for this display and rig.

    ``blur_margin_px`` bounds the blur the sweep can meet (both ends of the focus range, from the
    rig description, with room to spare); ``visible`` is the display box the camera sees at the
    closest focus (largest magnification), so every target stays in view over the sweep.
    """

    display_size: tuple[int, int]
    blur_margin_px: int
    visible: tuple[int, int, int, int]
    full_board: Board
    rectangle: tuple[int, int, int, int]        # the sweep frame's white rectangle, x0, y0, x1, y1 (exclusive)
    sweep_board: Board | None

    @staticmethod
    def for_station(station, camera_from_display: np.ndarray | None = None, k_max: float = 1.12) -> "Targets":
        """Targets for ``station``; ``camera_from_display`` (measured near the standard focus) fits
        them to the camera's view: the board to the view near the standard focus, the sweep's
        rectangle to the view at magnification ``k_max`` (the closest focus)."""
        rig: Rig = station.rig
        width, height = station.display.size
        blur = max(rig.lens_aperture_mm, max_background_blur_screen_mm(rig)) / rig.screen_pitch_mm
        margin = int(math.ceil(1.15 * blur + 4))
        def view(k: float) -> tuple[int, int, int, int]:
            if camera_from_display is None:
                # Not measured yet: the nominal view (centred, standard magnification), less a
                # tenth for misalignment.
                u_s, v_s = standard_setting_mm(focal_mm=rig.lens_focal_mm, sensor_to_screen_mm=rig.sensor_to_screen_mm)
                seen_w = 0.9 * rig.sensor_width_mm * u_s / v_s / rig.screen_pitch_mm / k
                seen_h = 0.9 * rig.sensor_height_mm * u_s / v_s / rig.screen_pitch_mm / k
                return (max(0, int((width - seen_w) / 2)), max(0, int((height - seen_h) / 2)),
                        min(width, int((width + seen_w) / 2)), min(height, int((height + seen_h) / 2)))
            cw, ch = station.camera_size()
            centre = (cw / 2.0 - 0.5, ch / 2.0 - 0.5)
            display_from_camera = np.linalg.inv(scale_about(k, centre) @ camera_from_display)
            corners = apply_homography(display_from_camera, np.array([[0, 0], [cw - 1, 0], [0, ch - 1], [cw - 1, ch - 1]]))
            # The inscribed axis-aligned box of the (slightly rotated) view.
            xs, ys = np.sort(corners[:, 0]), np.sort(corners[:, 1])
            return (max(0, int(math.ceil(xs[1]))), max(0, int(math.ceil(ys[1]))),
                    min(width, int(xs[2])), min(height, int(ys[2])))

        visible = view(k_max)
        bx0, by0, bx1, by1 = view(1.02)
        vx0, vy0, vx1, vy1 = visible
        # Squares of at least ~48 camera px (markers of 4x4 bits stay readable in a noisy JPEG),
        # else about 14 across the view's shorter side.
        u_s, v_s = standard_setting_mm(focal_mm=rig.lens_focal_mm, sensor_to_screen_mm=rig.sensor_to_screen_mm)
        camera_px_per_display_px = (v_s / u_s) * rig.screen_pitch_mm / (rig.sensor_width_mm / station.camera_size()[0])
        square = max(16, int(math.ceil(48.0 / camera_px_per_display_px)), int(round(min(bx1 - bx0, by1 - by0) / 14)))
        full = make_board((bx0 + 6, by0 + 6, bx1 - 6, by1 - 6), square)
        if full is None:
            raise CalibrationError(f"the camera sees too little of the display ({visible}) for a calibration board")
        rect = (vx0 + margin, vy0 + margin, vx1 - margin, vy1 - margin)
        if rect[2] - rect[0] < 2 * margin + 20 or rect[3] - rect[1] < 2 * margin + 20:
            raise CalibrationError(
                f"the display shows too little for a blur of up to {blur:.0f} px: the sweep's rectangle would be "
                f"{rect[2] - rect[0]}x{rect[3] - rect[1]} px", remedy="use a display with more pixels or a smaller pitch")
        # The board sits two margins inside the rectangle: its own blur must not reach the part of
        # the white that the edge profiles use (one margin deep).
        inner = (rect[0] + 2 * margin, rect[1] + 2 * margin, rect[2] - 2 * margin, rect[3] - 2 * margin)
        sweep_square = max(16, int(math.ceil(48.0 / camera_px_per_display_px)),
                           int(round(min(inner[2] - inner[0], inner[3] - inner[1]) / 9)))
        sweep_board = make_board(inner, sweep_square) if inner[2] > inner[0] and inner[3] > inner[1] else None
        return Targets((width, height), margin, visible, full, rect, sweep_board)

    def blank(self, code: int = 0) -> np.ndarray:
        width, height = self.display_size
        return np.full((height, width, 3), code, np.uint8)

    def board_frame(self) -> np.ndarray:
        frame = self.blank(0)
        x0, y0, x1, y1 = (int(round(v + 0.5)) for v in self.full_board.box())
        frame[y0 - 4:y1 + 4, x0 - 4:x1 + 4] = 255   # a white rim: the corner detector needs the board's edge lit
        frame[y0:y1, x0:x1] = self.full_board.image()[..., None]
        return frame

    def sweep_frame(self) -> np.ndarray:
        frame = self.blank(0)
        x0, y0, x1, y1 = self.rectangle
        frame[y0:y1, x0:x1] = 255
        if self.sweep_board is not None:
            bx0, by0, bx1, by1 = (int(round(v + 0.5)) for v in self.sweep_board.box())
            frame[by0:by1, bx0:bx1] = self.sweep_board.image()[..., None]
        return frame

    def patch_layout(self, count_x: int = 8, count_y: int = 5) -> list[tuple[int, int, int, int]]:
        vx0, vy0, vx1, vy1 = self.visible
        w, h = (vx1 - vx0) // count_x, (vy1 - vy0) // count_y
        return [(vx0 + i * w, vy0 + j * h, vx0 + (i + 1) * w, vy0 + (j + 1) * h)
                for j in range(count_y) for i in range(count_x)]

    def patch_frame(self, codes: np.ndarray, layout) -> np.ndarray:
        frame = self.blank(0)
        for code, (x0, y0, x1, y1) in zip(codes, layout):
            frame[y0:y1, x0:x1] = int(code)
        return frame


# ================================================================================ light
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
    linear_white = response.linearise(_photo(station, white))
    brightest = float(np.percentile(linear_white.mean(axis=2)[valid], 99.5))
    if not WHITE_RANGE[0] <= brightest <= WHITE_RANGE[1]:
        shutter = base * WHITE_TARGET / max(brightest, 1e-3)
        camera.configure(dataclasses.replace(base_settings, shutter_s=shutter))
        progress(f"light: exposure changed to {shutter:g} s (white was at {brightest:.0%} of full scale)")
        linear_white = response.linearise(_photo(station, white))
    # A second white frame halves the noise in the gain fit.
    linear_white = 0.5 * (linear_white + response.linearise(_photo(station, white)))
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


# ================================================================================ blur
_GH_NODES, _GH_WEIGHTS = np.polynomial.hermite_e.hermegauss(15)
_GH_WEIGHTS = _GH_WEIGHTS / _GH_WEIGHTS.sum()


def disc_edge(x: np.ndarray, radius: float) -> np.ndarray:
    """Edge-spread function of a uniform disc of ``radius``: the fraction of the disc at
    coordinates below ``x`` (0 → 1 as x goes from -R to R)."""
    x = np.asarray(x, np.float64)
    if radius < 1e-3:
        return (x > 0).astype(np.float64) + 0.5 * (x == 0)
    u = np.clip(x / radius, -1.0, 1.0)
    return 0.5 + (u * np.sqrt(1.0 - u * u) + np.arcsin(u)) / math.pi


def blurred_edge(x: np.ndarray, radius: float, sigma: float) -> np.ndarray:
    """The disc's edge-spread function convolved with a Gaussian of ``sigma`` (same unit)."""
    x = np.asarray(x, np.float64)
    shifted = x[None, :] - sigma * _GH_NODES[:, None]
    return _GH_WEIGHTS @ disc_edge(shifted, radius)


@dataclass(frozen=True)
class EdgeFit:
    radius_px: float
    offset_px: float      # where the edge is, along the outward normal, against where it was expected
    sigma_px: float
    low: float
    high: float
    rms: float


def _edge_start(t: np.ndarray, profile: np.ndarray) -> tuple[float, float]:
    """Where an edge is and how wide: the centroid and variance of the profile's slope (the
    line-spread function). A symmetric PSF puts the centroid on the edge."""
    slope = -np.gradient(profile, t)
    slope = np.clip(slope - np.median(slope[:5].tolist() + slope[-5:].tolist()), 0.0, None)
    total = slope.sum()
    if not total > 0:
        return float(t.mean()), 1.0
    centre = float((t * slope).sum() / total)
    variance = float(((t - centre) ** 2 * slope).sum() / total)
    return centre, variance


def fit_edge_profile(t: np.ndarray, profile: np.ndarray) -> EdgeFit:
    """Fit ``low + (high - low) (1 - ESF(t - t0))`` (bright inside, t < 0; dark outside) to a profile
    across an edge, with ``ESF`` a disc of radius R blurred by a Gaussian sigma. Returns R, t0, ..."""
    from scipy.optimize import least_squares

    ok = np.isfinite(profile)
    t, profile = t[ok], profile[ok]
    if t.size < 20:
        raise CalibrationError("an edge profile is (almost) outside the photo")
    span = float(t.max() - t.min())
    mean_p = profile.mean()
    centred_p = profile - mean_p

    def model(params):
        t0, radius, sigma = params
        shape = 1.0 - blurred_edge(t - t0, radius, sigma)
        centred = shape - shape.mean()
        gain = float(centred @ centred_p / max(centred @ centred, 1e-12))
        offset = mean_p - gain * shape.mean()
        return offset + gain * shape, (offset, gain)

    def residual(params):
        return model(params)[0] - profile

    centre, variance = _edge_start(t, profile)
    # A disc's slope has variance R²/4; the Gaussian adds sigma².
    r0 = 2.0 * math.sqrt(max(variance - 0.25, 0.04))
    starts = [(centre, min(r0, span / 2.2), 0.5)]
    if r0 < 4.0:
        starts.append((centre, 0.3, 0.8))
    best = None
    for start in starts:
        fit = least_squares(residual, np.array(start), bounds=([t.min(), 0.0, 0.1], [t.max(), span / 2.0, 3.0]),
                            x_scale=[1.0, 1.0, 0.3], xtol=1e-7, ftol=1e-9)
        if best is None or fit.cost < best.cost:
            best = fit
    values, (low, gain) = model(best.x)
    t0, radius, sigma = best.x
    return EdgeFit(float(radius), float(t0), float(sigma), float(low), float(low + gain),
                   float(np.sqrt(np.mean((values - profile) ** 2))))


@dataclass
class EdgeMeasurement:
    radius_px: float          # unsigned, mean over the edges
    scale: float              # magnification relative to the homography it was measured against
    shift_px: tuple[float, float]
    edges: list[EdgeFit]
    spread_px: float


def measure_edges(linear: np.ndarray, targets: Targets, reference: np.ndarray, scale_guess: float,
                  camera_size: tuple[int, int], iterations: int = 3) -> EdgeMeasurement:
    """Blur radius and magnification from the sweep frame's rectangle (see the module docstring).

    ``linear`` is the flat-fielded linear photo (one channel), ``reference`` the homography that
    scale 1 means, ``scale_guess`` where to start.
    """
    x0, y0, x1, y1 = targets.rectangle
    # Edges in display coordinates (integer centres): the rectangle covers pixels x0..x1-1.
    left, right, top, bottom = x0 - 0.5, x1 - 0.5, y0 - 0.5, y1 - 0.5
    reach = targets.blur_margin_px - 1
    t = np.arange(-reach, reach + 1e-9, 0.25)
    inset = targets.blur_margin_px
    along_x = np.arange(x0 + inset, x1 - inset, 1.0)
    along_y = np.arange(y0 + inset, y1 - inset, 1.0)
    # (position of the edge, outward normal, the along-edge samples, horizontal?)
    edges = [(left, (-1.0, 0.0), along_y), (right, (1.0, 0.0), along_y), (top, (0.0, -1.0), along_x),
             (bottom, (0.0, 1.0), along_x)]
    cw, ch = camera_size
    centre = (cw / 2.0 - 0.5, ch / 2.0 - 0.5)
    image = np.ascontiguousarray(linear, np.float32)
    scale = float(scale_guess)
    fits: list[EdgeFit | None] = []
    for iteration in range(iterations):
        h = scale_about(scale, centre) @ reference
        fits = []
        for position, (nx, ny), along in edges:
            tt, ss = np.meshgrid(t, along)
            if nx:
                xs, ys = position + nx * tt, ss
            else:
                xs, ys = ss, position + ny * tt
            pts = apply_homography(h, np.stack([xs.ravel(), ys.ravel()], axis=1))
            mx = pts[:, 0].reshape(xs.shape).astype(np.float32)
            my = pts[:, 1].reshape(xs.shape).astype(np.float32)
            samples = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
            inside = (mx >= 0) & (mx <= cw - 1) & (my >= 0) & (my <= ch - 1)
            samples = np.where(inside, samples, np.nan)
            counts = inside.sum(axis=0)
            with np.errstate(invalid="ignore"):
                profile = np.where(counts > 0.5 * len(along), np.nansum(samples, axis=0) / np.maximum(counts, 1), np.nan)
            last = iteration == iterations - 1
            try:
                if last:
                    fits.append(fit_edge_profile(t, profile))
                else:
                    ok = np.isfinite(profile)
                    if ok.sum() < 20:
                        raise CalibrationError("an edge profile is (almost) outside the photo")
                    edge_at, _ = _edge_start(t[ok], profile[ok])
                    fits.append(EdgeFit(math.nan, edge_at, math.nan, math.nan, math.nan, math.nan))
            except CalibrationError:
                fits.append(None)
        lr, tb = fits[0] and fits[1], fits[2] and fits[3]
        ratios, weights = [], []
        if lr:
            ratios.append((right - left + fits[0].offset_px + fits[1].offset_px) / (right - left))
            weights.append(right - left)
        if tb:
            ratios.append((bottom - top + fits[2].offset_px + fits[3].offset_px) / (bottom - top))
            weights.append(bottom - top)
        if not ratios:
            raise CalibrationError("the sweep target's edges are not in the photo")
        scale *= float(np.average(ratios, weights=weights))
    good = [f for f in fits if f is not None]
    radii = np.array([f.radius_px for f in good])
    shift = ((fits[1].offset_px - fits[0].offset_px) / 2 if lr else 0.0,
             (fits[3].offset_px - fits[2].offset_px) / 2 if tb else 0.0)
    return EdgeMeasurement(float(np.median(radii) if radii.size > 2 else radii.mean()), scale, shift, good,
                           float(radii.max() - radii.min()))


# ================================================================================ focus sweep
@dataclass
class SweepPoint:
    steps: int
    radius_px: float            # unsigned, from the edges
    scale_ref: float            # magnification relative to the reference homography
    edge_spread_px: float
    homography: np.ndarray | None = None
    homography_rms_px: float | None = None
    corners: int = 0


def _rational_fit(p: np.ndarray, y: np.ndarray, numerator_degree: int):
    """``y ≈ (Σ a_i p^i) / (1 + b p)``, p normalised; linearised least squares, then refined."""
    from scipy.optimize import least_squares

    p0, ps = float(p.mean()), float(p.std() or 1.0)
    x = (p - p0) / ps
    a = np.stack([x ** i for i in range(numerator_degree + 1)] + [-x * y], axis=1)
    start, *_ = np.linalg.lstsq(a, y, rcond=None)

    def evaluate(params, xx):
        return np.polyval(params[:numerator_degree + 1][::-1], xx) / (1.0 + params[-1] * xx)

    fit = least_squares(lambda params: evaluate(params, x) - y, start, method="lm")
    params = fit.x
    return lambda q: evaluate(params, (np.asarray(q, np.float64) - p0) / ps)


def _interpolator(p: np.ndarray, y: np.ndarray):
    """Piecewise-linear through the points, extended linearly beyond the ends."""
    def evaluate(q):
        q = np.asarray(q, np.float64)
        out = np.interp(q, p, y)
        out = np.where(q < p[0], y[0] + (q - p[0]) * (y[1] - y[0]) / (p[1] - p[0]), out)
        return np.where(q > p[-1], y[-1] + (q - p[-1]) * (y[-1] - y[-2]) / (p[-1] - p[-2]), out)
    return evaluate


@dataclass
class FocusCalibration:
    focus_map: MeasuredFocusMap
    points: list[SweepPoint]
    standard_steps: float
    scale_ref_at_standard: float
    report: dict


def sweep_focus(station, targets: Targets, light: LightCalibration, reference: np.ndarray, *, steps: int,
                cancel: threading.Event | None = None,
                progress: Callable[[str], None] = lambda message: None) -> list[SweepPoint]:
    """Photograph the sweep frame at ``steps`` positions over the drive's range, going up (so
    each is approached from below; the first, at the drive's lower limit, cannot be: the ring
    there stands within half the backlash of the infinity stop)."""
    limits = station.focus.limits
    size = station.camera_size()
    positions = np.unique(np.round(np.linspace(limits.min_steps, limits.max_steps, steps)).astype(int))
    frame = targets.sweep_frame()
    gain = light.gain[..., None]
    station.focus.move_and_wait(int(positions[0]), cancel=cancel)
    points: list[SweepPoint] = []
    scale_guess = 1.0
    for i, p in enumerate(positions):
        station.focus.move_and_wait(int(p), cancel=cancel)
        pixels = _photo(station, frame)
        linear = (light.response.linearise(pixels) / gain).mean(axis=2)
        if len(points) >= 2:   # extrapolate the magnification's trend
            a, b = points[-2], points[-1]
            scale_guess = b.scale_ref + (b.scale_ref - a.scale_ref) * (p - b.steps) / (b.steps - a.steps)
        edges = measure_edges(linear, targets, reference, scale_guess, size)
        point = SweepPoint(int(p), edges.radius_px, edges.scale, edges.spread_px)
        if targets.sweep_board is not None and edges.radius_px < 3.0:   # the board is unreadable beyond
            seen = detect_board(pixels, targets.sweep_board)
            if seen is not None:
                point.homography, point.homography_rms_px = fit_homography(*seen)
                point.corners = len(seen[0])
        points.append(point)
        progress(f"focus: {i + 1}/{len(positions)} at {p} steps: blur {edges.radius_px:.2f} px, scale {edges.scale:.5f}")
    return points


SCALE_MODEL_TOLERANCE = 2e-4   # RMS of k about the thin-lens form beyond which the points are used as measured
BLUR_MODEL_TOLERANCE_PX = 0.15


def analyse_sweep(points: list[SweepPoint], rig: Rig, max_steps: int, backlash_steps: float = 0.0,
                  reference_scale: float | None = None, dense_rows: int = 257) -> FocusCalibration:
    """Signed blur, the standard focus, and the dense table from the sweep's points.

    Blur and scale are smoothed by the thin-lens forms (module docstring) where the points follow
    them (RMS within :data:`BLUR_MODEL_TOLERANCE_PX`, :data:`SCALE_MODEL_TOLERANCE`); otherwise (an
    aberrated lens, whose blurred edges shift with the blur) the table interpolates the measured
    points. ``reference_scale`` is the standard focus's magnification relative to the sweep's
    reference homography, from the board (default: the scale model's value at the standard focus).
    """
    p = np.array([pt.steps for pt in points], np.float64)
    radius = np.array([pt.radius_px for pt in points])
    scale = np.array([pt.scale_ref for pt in points])
    if p.size < 6:
        raise CalibrationError(f"a focus sweep needs at least 6 positions, got {p.size}")
    if not (np.diff(scale) > -1e-4).all() or scale[-1] <= scale[0]:
        raise CalibrationError(
            "the magnification does not grow steadily with the motor position: the motor may turn the ring the "
            f"wrong way or slip (scales {np.round(scale, 4).tolist()})", remedy="check the focus drive's coupling")
    # The ring's end stops: where the magnification stops changing, the lens no longer moves.
    moving = np.ones(p.size, bool)
    slope = np.median(np.diff(scale) / np.diff(p))
    for i in range(p.size - 1, 0, -1):
        if (scale[i] - scale[i - 1]) / (p[i] - p[i - 1]) < 0.25 * slope:
            moving[i] = False
        else:
            break
    # Sign: below the sharpest position the lens focuses behind the screen (foreground blur).
    sharpest = int(np.argmin(radius))
    signed = np.where(np.arange(p.size) < sharpest, -radius, radius)
    # Refine the side of the point nearest focus by where a line through its neighbours crosses 0.
    near = moving & (np.abs(signed) > 2.0) & (np.abs(signed) < 20.0)
    if (signed[near] < 0).any() and (signed[near] > 0).any():
        slope, intercept = np.polyfit(p[near], signed[near], 1)
        signed = np.where(p < -intercept / slope, -radius, radius)
    # Smooth models; near focus the disc and the system blur are hard to tell apart, so those
    # points are left to the model.
    use = moving & (np.abs(signed) > 2.0)
    if use.sum() < 5:
        raise CalibrationError(f"only {use.sum()} usable sweep positions for the blur model (need 5)")
    blur_model = _rational_fit(p[use], signed[use], 2)
    blur_rms = float(np.sqrt(np.mean((signed[use] - blur_model(p[use])) ** 2)))
    if blur_rms > BLUR_MODEL_TOLERANCE_PX:
        # Near focus the measured points are unreliable (see above): interpolate the others.
        blur_model = _interpolator(p[use], signed[use])
    scale_model = _rational_fit(p[moving], scale[moving], 1)
    scale_rms = float(np.sqrt(np.mean((scale[moving] - scale_model(p[moving])) ** 2)))
    if scale_rms > SCALE_MODEL_TOLERANCE:
        scale_model = _interpolator(p[moving], scale[moving])
    grid = np.linspace(p[0], p[moving][-1], dense_rows * 8)
    values = blur_model(grid)
    crossing = np.nonzero(np.diff(np.sign(values)) > 0)[0]
    if crossing.size != 1:
        raise CalibrationError("the blur does not pass through zero once over the sweep: the screen is never sharp",
                               remedy="check d_IS and the lens's focus range")
    i = int(crossing[0])
    standard = float(grid[i] - values[i] * (grid[i + 1] - grid[i]) / (values[i + 1] - values[i]))
    s_standard = float(scale_model(standard)) if reference_scale is None else float(reference_scale)
    table_p = np.linspace(p[0], p[moving][-1], dense_rows)
    table_coc = blur_model(table_p)
    table_scale = scale_model(table_p) / s_standard
    if (np.diff(table_coc) <= 0).any():
        raise CalibrationError("the measured blur does not grow with the motor position over the whole range")
    residual_blur = signed[use] - blur_model(p[use])
    residual_scale = scale[moving] / s_standard - scale_model(p[moving]) / s_standard
    focus_map = MeasuredFocusMap(table_p, table_coc, table_scale, backlash_steps=backlash_steps, max_steps=max_steps,
                                 focal_mm=rig.lens_focal_mm, f_number=rig.lens_f_number,
                                 sensor_to_screen_mm=rig.sensor_to_screen_mm, screen_pitch_mm=rig.screen_pitch_mm)
    report = {"positions": p.tolist(), "blur_px_measured": signed.tolist(), "scale_measured": (scale / s_standard).tolist(),
              "blur_model_rms_px": float(np.sqrt(np.mean(residual_blur ** 2))), "blur_thin_lens_form_rms_px": blur_rms,
              "scale_model_rms": float(np.sqrt(np.mean(residual_scale ** 2))), "scale_thin_lens_form_rms": scale_rms,
              "smooth_models": [blur_rms <= BLUR_MODEL_TOLERANCE_PX, scale_rms <= SCALE_MODEL_TOLERANCE],
              "standard_steps": standard, "end_stop_positions": p[~moving].tolist(),
              "edge_spread_px_max": float(max(pt.edge_spread_px for pt in points))}
    return FocusCalibration(focus_map, points, standard, s_standard, report)


def similarity_scale(a: np.ndarray, b: np.ndarray) -> float:
    """The scale k of ``a ≈ k b + t`` (matched points), least squares."""
    da, db = a - a.mean(axis=0), b - b.mean(axis=0)
    return float((da * db).sum() / (db * db).sum())


def _matched(a, b) -> tuple[np.ndarray, np.ndarray]:
    """The camera points of two board readings for the corners both saw."""
    seen_b = {tuple(np.round(d, 3)): c for d, c in zip(*b)}
    pairs = [(c, seen_b[tuple(np.round(d, 3))]) for d, c in zip(*a) if tuple(np.round(d, 3)) in seen_b]
    return np.array([x for x, _ in pairs]).reshape(-1, 2), np.array([y for _, y in pairs]).reshape(-1, 2)


@dataclass
class BacklashMeasurement:
    backlash_steps: float
    estimates: list[float]
    log_scale_per_step: float              # d ln k / d steps near the standard focus, from the boards
    boards_below: dict[int, tuple]         # {steps: (display_points, camera_points)} approached from below


def measure_backlash(station, targets: Targets, standard_steps: float, *, margin: int, offset: int = 25,
                     cancel: threading.Event | None = None) -> BacklashMeasurement:
    """Backlash in steps: the board at ``standard ± offset``, each approached from below and from
    above. Coming from above leaves the ring ahead by the backlash, so the image is larger by
    ``exp(backlash · d ln k / d steps)``; the slope comes from the two positions' boards seen from
    the same side (the magnification of a sharp board, free of any blur's influence)."""
    below, above = {}, {}
    for target in (int(round(standard_steps - offset)), int(round(standard_steps + offset))):
        _move_from_below(station, target, margin, cancel)
        below[target] = detect_board(_photo(station, targets.board_frame()), targets.full_board)
        _move_from_above(station, target, margin, cancel)
        above[target] = detect_board(_photo(station, targets.board_frame()), targets.full_board)
    low, high = sorted(below)
    slopes = []
    for side in (below, above):
        if side[low] is not None and side[high] is not None:
            a, b = _matched(side[high], side[low])
            if len(a) >= 12:
                slopes.append(math.log(similarity_scale(a, b)) / (high - low))
    if not slopes:
        raise CalibrationError("too few board corners near the standard focus to measure the magnification's slope")
    slope = float(np.mean(slopes))
    if not slope > 0:
        raise CalibrationError(f"the magnification does not grow towards close focus near the standard focus "
                               f"(d ln k / d step = {slope:.3g})", remedy="check the focus drive's coupling")
    estimates = []
    for target in (low, high):
        if below[target] is None or above[target] is None:
            continue
        a, b = _matched(above[target], below[target])
        if len(a) >= 12:
            estimates.append(math.log(similarity_scale(a, b)) / slope)
    if not estimates:
        raise CalibrationError("the board could not be read from both sides near the standard focus")
    return BacklashMeasurement(float(max(0.0, np.mean(estimates))), estimates, slope,
                               {k: v for k, v in below.items() if v is not None})


# ================================================================================ the whole
@dataclass
class CalibrationResult:
    calibration: RigCalibration
    report: dict
    fingerprint: str
    light: LightCalibration = field(repr=False)
    focus: FocusCalibration = field(repr=False)


def find_reference(station, targets: Targets, *, start_steps: int, cancel=None, tries: int = 24,
                   progress: Callable[[str], None] = lambda message: None) -> tuple[int, np.ndarray, float]:
    """A motor position where the full board is readable, and the homography there."""
    limits = station.focus.limits
    span = max(1, (limits.max_steps - limits.min_steps) // 40)
    candidates = [start_steps]
    for n in range(1, tries):
        candidates += [start_steps + n * span, start_steps - n * span]
    frame = targets.board_frame()
    for candidate in candidates:
        if not limits.contains(candidate):
            continue
        _move_from_below(station, candidate, 200, cancel)
        seen = detect_board(_photo(station, frame), targets.full_board, min_corners=20)
        if seen is not None:
            h, rms = fit_homography(*seen)
            progress(f"reference: board read at {candidate} steps ({len(seen[0])} corners, RMS {rms:.3f} px)")
            return candidate, h, rms
    raise CalibrationError("the calibration board was never readable over the focus range",
                           remedy="check that the camera sees the display and the lens can focus on it")


def _nominal_standard_steps(station) -> int:
    rig = station.rig
    u_s, _ = standard_setting_mm(focal_mm=rig.lens_focal_mm, sensor_to_screen_mm=rig.sensor_to_screen_mm)
    try:
        return int(station.calibration.focus_map.steps_for_focus_mm(u_s))
    except (InvalidParameterError, AttributeError):
        limits = station.focus.limits
        return (limits.min_steps + limits.max_steps) // 2


def calibrate(station, *, steps: int = 48, cancel: threading.Event | None = None,
              progress: Callable[[str], None] = lambda message: None) -> CalibrationResult:
    """Calibrate ``station`` (see the module docstring). Takes about ``steps + 15`` photos."""
    if steps < 8:
        raise InvalidParameterError(f"a focus sweep needs at least 8 positions, got {steps}")
    station.prepare(cancel=cancel)
    size = station.camera_size()
    rig = station.rig
    margin = 200
    provisional = Targets.for_station(station)
    _, h_ref0, _ = find_reference(station, provisional, start_steps=_nominal_standard_steps(station),
                                          cancel=cancel, progress=progress)
    targets = Targets.for_station(station, h_ref0)
    seen = detect_board(_photo(station, targets.board_frame()), targets.full_board, min_corners=20)
    if seen is None:
        raise CalibrationError("the calibration board fitted to the camera's view could not be read")
    h_ref, _ = fit_homography(*seen)

    light = calibrate_light(station, targets, h_ref, progress=progress)
    points = sweep_focus(station, targets, light, h_ref, steps=steps, cancel=cancel, progress=progress)
    first = analyse_sweep(points, rig, station.focus.limits.max_steps)
    backlash = measure_backlash(station, targets, first.standard_steps, margin=margin, cancel=cancel)
    progress(f"focus: standard focus at {first.standard_steps:.1f} steps, backlash {backlash.backlash_steps:.1f} steps")

    # The standard geometry: two photos at the nearest position, corners averaged, then scaled
    # for the fraction of a step to the standard focus (the boards' slope of ln k).
    near = int(round(first.standard_steps))
    _move_from_below(station, near, margin, cancel)
    readings = [detect_board(_photo(station, targets.board_frame()), targets.full_board, min_corners=20) for _ in range(2)]
    readings = [r for r in readings if r is not None]
    if not readings:
        raise CalibrationError("the board could not be read at the standard focus")
    h_near, rms = _averaged_homography(readings)
    centre = (size[0] / 2.0 - 0.5, size[1] / 2.0 - 0.5)
    k_near = math.exp(backlash.log_scale_per_step * (near - first.standard_steps))
    camera_from_display = scale_about(1.0 / k_near, centre) @ h_near
    camera_from_display /= camera_from_display[2, 2]
    # The table's magnifications relative to this standard geometry, as the board measures it.
    box_points = display_grid(targets.full_board.box())
    reference_scale = similarity_scale(apply_homography(camera_from_display, box_points),
                                       apply_homography(h_ref, box_points))
    focus = analyse_sweep(points, rig, station.focus.limits.max_steps, backlash_steps=backlash.backlash_steps,
                          reference_scale=reference_scale)
    focus_map = focus.focus_map

    # Per-position geometry where the sweep's board was readable, and how well "scale about the
    # centre" explains it.
    measured = [(pt.steps, pt.homography, pt.homography_rms_px, pt.corners, targets.sweep_board)
                for pt in focus.points if pt.homography is not None]
    measured += [(p, *fit_homography(*seen), len(seen[0]), targets.full_board) for p, seen in backlash.boards_below.items()]
    measured.append((near, h_near, rms, len(readings[0][0]), targets.full_board))
    geometry = []
    for steps_at, h, h_rms, corners, board in sorted(measured, key=lambda row: row[0]):
        model = scale_about(focus_map.scale_at(steps_at), centre) @ camera_from_display
        geometry.append({"steps": int(steps_at), "camera_from_display": np.asarray(h).tolist(),
                         "reprojection_rms_px": float(h_rms), "corners": int(corners),
                         "scale_model_difference_px": homography_difference_px(h, model, display_grid(board.box()))})
    report = {"version": CALIBRATION_VERSION, "standard_steps": focus.standard_steps,
              "standard_reprojection_rms_px": rms, "standard_corners": int(len(readings[0][0])),
              "backlash_steps": backlash.backlash_steps, "backlash_estimates": backlash.estimates,
              "log_scale_per_step": backlash.log_scale_per_step,
              "light": light.report, "focus": focus.report, "geometry": geometry,
              "camera_size": list(size), "display_size": list(station.display.size),
              "visible_display_box": list(targets.visible), "blur_margin_px": targets.blur_margin_px,
              "camera_settings": {"shutter_s": light.shutter_s}}
    extra = {"camera_size": list(size), "display_transfer": light.display_transfer.tolist(),
             "standard_steps": focus.standard_steps, "reprojection_rms_px": rms, "backlash_steps": backlash.backlash_steps,
             "shutter_s": light.shutter_s}
    calibration = RigCalibration(camera_from_display=camera_from_display, response=light.response, gain=light.gain,
                                 black_level=light.black_level, focus_map=focus_map, source="measured", extra=extra)
    return CalibrationResult(calibration, report, rig_fingerprint(station), light, focus)


def _averaged_homography(readings) -> tuple[np.ndarray, float]:
    """Corners seen in several photos, averaged per corner, then one fit."""
    sums: dict[tuple, list] = {}
    for display, camera in readings:
        for d, c in zip(display, camera):
            sums.setdefault(tuple(np.round(d, 3)), []).append(c)
    display = np.array([k for k in sums], np.float64)
    camera = np.array([np.mean(v, axis=0) for v in sums.values()])
    return fit_homography(display, camera)


# ================================================================================ quick check
@dataclass
class QuickCheck:
    ok: bool
    homography_difference_px: float
    blur_px_expected: float
    blur_px_measured: float
    scale_expected: float
    scale_measured: float
    problems: list[str]

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


HOMOGRAPHY_TOLERANCE_PX = 1.0
BLUR_TOLERANCE_PX = 1.0
BLUR_TOLERANCE_RELATIVE = 0.06
SCALE_TOLERANCE = 1.5e-3


def quick_check(station, calibration: RigCalibration, *, fingerprint: str | None = None, raise_on_failure: bool = True,
                cancel: threading.Event | None = None) -> QuickCheck:
    """Two photos against a stored calibration: the board at the standard focus (has the camera
    moved?) and the sweep frame at a defocused position (blur and magnification: has the lens or
    its coupling changed?). Raises :class:`CalibrationError` (asking for recalibration) on a
    mismatch unless ``raise_on_failure`` is False; ``fingerprint`` is the stored rig fingerprint."""
    problems = []
    if fingerprint is not None and fingerprint != rig_fingerprint(station):
        problems.append("the rig description, camera or focus drive differs from the one calibrated "
                        f"(fingerprint {rig_fingerprint(station)}, calibrated {fingerprint})")
        if raise_on_failure:
            raise CalibrationError("; ".join(problems), remedy="run `python -m app calibrate`")
    fmap = calibration.focus_map
    if not isinstance(fmap, MeasuredFocusMap):
        raise CalibrationError("the calibration has no measured focus table to check against",
                               remedy="run `python -m app calibrate`")
    if station.focus.limits.max_steps != fmap.max_steps:
        problems.append(f"the focus drive's range is 0..{station.focus.limits.max_steps} steps, calibrated "
                        f"0..{fmap.max_steps}: the lens or its focus coupling has changed")
    size = station.camera_size()
    calibrated_size = tuple(calibration.extra.get("camera_size", size))
    if tuple(size) != calibrated_size:
        problems.append(f"the camera's images are {size[0]}x{size[1]} px, calibrated {calibrated_size[0]}x"
                        f"{calibrated_size[1]} px: another camera or image size")
        if raise_on_failure:
            raise CalibrationError("; ".join(problems), remedy="run `python -m app calibrate`")
        return QuickCheck(False, math.nan, math.nan, math.nan, math.nan, math.nan, problems)
    station.prepare(cancel=cancel)
    h_stored = np.asarray(calibration.camera_from_display, np.float64)
    targets = Targets.for_station(station, h_stored)
    standard = int(round(fmap.standard_steps))
    margin = fmap.approach_margin_steps + 50
    _move_from_below(station, standard, margin, cancel)
    seen = detect_board(_photo(station, targets.board_frame()), targets.full_board)
    centre = (size[0] / 2.0 - 0.5, size[1] / 2.0 - 0.5)
    difference = math.inf
    if seen is None:
        problems.append("the calibration board is not where the calibration expects it (camera moved, lens changed, "
                        "or the display is not showing)")
    else:
        h_now, _ = fit_homography(*seen)
        expected = scale_about(fmap.scale_at(standard), centre) @ h_stored
        difference = homography_difference_px(h_now, expected, display_grid(targets.full_board.box()))
        if difference > HOMOGRAPHY_TOLERANCE_PX:
            problems.append(f"the screen appears {difference:.2f} px (RMS) away from where it was calibrated: "
                            "the camera or the display has moved")
    # The blur where the table says a clear background blur is.
    target_blur = min(0.5 * fmap.coc_px[-1], 3.0 * targets.blur_margin_px / 4)
    check_steps = int(round(fmap.steps_for_coc_px(target_blur)))
    _move_from_below(station, check_steps, margin, cancel)
    light_response = calibration.response
    pixels = _photo(station, targets.sweep_frame())
    gain = np.asarray(calibration.gain, np.float32)
    gain = gain[..., None] if gain.ndim == 2 else gain
    linear = (light_response.linearise(pixels) / gain).mean(axis=2)
    expected_blur, expected_scale = fmap.coc_px_at(check_steps), fmap.scale_at(check_steps)
    try:
        edges = measure_edges(linear, targets, h_stored, expected_scale, size)
        measured_blur, measured_scale = edges.radius_px, edges.scale
    except CalibrationError:
        measured_blur, measured_scale = math.nan, math.nan
    if not abs(measured_blur - abs(expected_blur)) <= max(BLUR_TOLERANCE_PX, BLUR_TOLERANCE_RELATIVE * abs(expected_blur)):
        problems.append(f"at {check_steps} steps the screen is blurred by {measured_blur:.2f} px, the calibration "
                        f"says {expected_blur:.2f} px: the lens or its focus coupling has changed")
    if not abs(measured_scale / expected_scale - 1.0) <= SCALE_TOLERANCE:
        problems.append(f"at {check_steps} steps the magnification is {measured_scale:.5f} of the standard, the "
                        f"calibration says {expected_scale:.5f}: the lens or its position has changed")
    result = QuickCheck(not problems, float(difference), float(expected_blur), float(measured_blur),
                        float(expected_scale), float(measured_scale), problems)
    if problems and raise_on_failure:
        raise CalibrationError("the station no longer matches its calibration: " + "; ".join(problems),
                               remedy="run `python -m app calibrate`")
    return result


# ================================================================================ the paper's procedure
def focus_map_from_distance_pairs(pairs, rig: Rig, *, backlash_steps: float, max_steps: int,
                                  dense_rows: int = 257) -> MeasuredFocusMap:
    """The paper's calibration: the lens autofocused on a target at measured distances gives
    pairs ``(distance from the sensor in mm, motor position)``. Between pairs the image distance is
    interpolated linearly in steps (a helicoid moves the lens linearly), beyond them extrapolated
    from the end pairs; blur and scale at the screen follow from the thin lens (eq 3, 9, 17)."""
    rows = sorted((float(steps), float(distance)) for distance, steps in pairs)
    if len(rows) < 2:
        raise InvalidParameterError(f"need at least two (distance, steps) pairs, got {len(rows)}")
    p = np.array([r[0] for r in rows])
    if (np.diff(p) <= 0).any():
        raise InvalidParameterError(f"the pairs' motor positions must differ, got {p.tolist()}")
    f, a, d = rig.lens_focal_mm, rig.lens_aperture_mm, rig.sensor_to_screen_mm
    extension = []
    for _, distance in rows:
        u_f = focus_for_distance_from_sensor_mm(distance, focal_mm=f) if math.isfinite(distance) else math.inf
        extension.append(image_distance_for_focus_mm(u_f, focal_mm=f) - f)
    e = np.array(extension)
    if (np.diff(e) <= 0).any():
        raise InvalidParameterError("closer distances must need larger motor positions (check the pairs)")
    grid = np.linspace(0, max_steps, dense_rows)
    slopes = np.diff(e) / np.diff(p)
    ext = np.interp(grid, p, e)
    ext = np.where(grid < p[0], e[0] + (grid - p[0]) * slopes[0], ext)
    ext = np.where(grid > p[-1], e[-1] + (grid - p[-1]) * slopes[-1], ext)
    keep = ext > 1e-6
    grid, ext = grid[keep], ext[keep]
    v = f + ext
    u = d - v
    u_f = f * v / (v - f)
    blur_px = a * (u / u_f - 1.0) / rig.screen_pitch_mm
    m_s = magnification_at_focus(standard_setting_mm(focal_mm=f, sensor_to_screen_mm=d)[0], focal_mm=f,
                                 sensor_to_screen_mm=d)
    scale = (v / u) / m_s
    return MeasuredFocusMap(grid, blur_px, scale, backlash_steps=backlash_steps, max_steps=max_steps, focal_mm=f,
                            f_number=rig.lens_f_number, sensor_to_screen_mm=d, screen_pitch_mm=rig.screen_pitch_mm,
                            source="autofocus at measured distances")


def virtual_target_station(station, distance_mm: float):
    """The virtual rig with its target (the screen) moved to ``distance_mm`` from the sensor — what
    an operator does with a target for the paper's procedure. The screen's pitch scales with the
    distance so the target fills the same part of the view; lens, helicoid, sensor and seed stay."""
    from app.hardware.clock import VirtualClock
    from app.hardware.virtual.rig import VirtualStation
    from app.shoot.calibration import calibration_from_virtual_truth
    from app.shoot.station import Station

    model = station.virtual.model
    factor = distance_mm / model.rig.sensor_to_screen_mm
    rig = dataclasses.replace(model.rig, sensor_to_screen_mm=distance_mm, screen_pitch_mm=model.rig.screen_pitch_mm * factor)
    display = dataclasses.replace(model.display, pitch_mm=rig.screen_pitch_mm)
    moved = dataclasses.replace(model, rig=rig, display=display)
    virtual = VirtualStation(moved, clock=VirtualClock())
    return Station(rig=rig, display=virtual.display, focus=virtual.focus, camera=virtual.camera, clock=virtual.clock,
                   calibration=calibration_from_virtual_truth(virtual), kind="virtual target", virtual=virtual)


def autofocus_steps(station, response: CameraResponse, *, around: int, span: int, positions: int = 6,
                    cancel: threading.Event | None = None) -> float:
    """Autofocus on a target by the minimum of its blur: the sweep frame's edges measured (as in
    the focus sweep) at ``positions`` positions over ``around ± span``, each approached from below;
    the blur's sign from the side of its minimum; a line through the signed blur (away from the
    minimum, where disc and system blur are hard to tell apart) crosses zero at the focus."""
    size = station.camera_size()
    provisional = Targets.for_station(station)
    _, h_ref, _ = find_reference(station, provisional, start_steps=around, cancel=cancel)
    targets = Targets.for_station(station, h_ref)
    frame = targets.sweep_frame()
    limits = station.focus.limits
    for _ in range(4):
        steps = [int(np.clip(q, limits.min_steps, limits.max_steps))
                 for q in np.linspace(around - span, around + span, positions)]
        _move_from_below(station, steps[0], 200, cancel)
        radii, scale = [], 1.0
        for q in steps:
            station.focus.move_and_wait(q, cancel=cancel)
            linear = response.linearise(_photo(station, frame)).mean(axis=2)
            edges = measure_edges(linear, targets, h_ref, scale, size)
            radii.append(edges.radius_px)
            scale = edges.scale
        p, radius = np.array(steps, np.float64), np.array(radii)
        sharpest = int(np.argmin(radius))
        signed = np.where(np.arange(p.size) < sharpest, -radius, radius)
        use = radius > 1.0
        if (signed[use] < 0).sum() >= 1 and (signed[use] > 0).sum() >= 1 and use.sum() >= 3:
            slope, intercept = np.polyfit(p[use], signed[use], 1)
            return float(-intercept / slope)
        # Too little blur at the ends to see the focus's position (or it lies outside): look wider,
        # centred on the sharpest position so far.
        around, span = int(p[sharpest]), 2 * span
    raise CalibrationError(f"autofocus: no focus found near {around} steps (blur {np.round(radius, 2).tolist()} px)",
                           remedy="check the target's distance and lighting")


def virtual_autofocus_pairs(station, distances_mm, response: CameraResponse, *, span: int = 300,
                            cancel=None) -> list[tuple[float, float]]:
    """The paper's procedure simulated on the virtual rig: for each distance, a station whose target
    stands there, autofocused by the minimum blur; returns ``(distance_mm, steps)`` pairs. The search
    starts where ``station``'s current focus map puts that distance."""
    pairs = []
    nominal = station.calibration.focus_map
    for distance in distances_mm:
        with virtual_target_station(station, float(distance)) as target:
            target.prepare(cancel=cancel)
            u_f = focus_for_distance_from_sensor_mm(float(distance), focal_mm=target.rig.lens_focal_mm)
            guess = nominal.steps_for_focus_mm(u_f)   # where the station's map (nominal or measured) focuses there
            pairs.append((float(distance), autofocus_steps(target, response, around=guess, span=span, cancel=cancel)))
    return pairs


__all__ = ["calibrate", "quick_check", "rig_fingerprint", "focus_map_from_distance_pairs", "virtual_autofocus_pairs",
           "CalibrationResult", "QuickCheck"]
