"""Step 3, the focus sweep: blur and magnification over the motor's range, the smooth models
``R(p)`` and ``k(p)`` fitted over them, the standard focus and a dense focus table."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Callable

import numpy as np

from app.errors import CalibrationError
from app.optics.lens import Rig
from app.shoot.calibrate.blur import measure_edges
from app.shoot.calibrate.light import LightCalibration
from app.shoot.calibrate.moves import take_photo
from app.shoot.calibrate.targets import Targets, detect_board, fit_homography
from app.shoot.calibration import MeasuredFocusMap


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
        pixels = take_photo(station, frame)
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
