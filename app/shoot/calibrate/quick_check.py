"""The quick check (two photos): does a station still match its stored calibration (screen
geometry, blur at a known position)?"""

from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass

import numpy as np

from app.compose.registration import homography_difference_px, scale_about
from app.errors import CalibrationError
from app.shoot.calibrate.blur import measure_edges
from app.shoot.calibrate.moves import move_from_below, take_photo
from app.shoot.calibrate.targets import Targets, detect_board, display_grid, fit_homography
from app.shoot.calibration import MeasuredFocusMap, RigCalibration, rig_fingerprint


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
    move_from_below(station, standard, margin, cancel)
    seen = detect_board(take_photo(station, targets.board_frame()), targets.full_board)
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
    move_from_below(station, check_steps, margin, cancel)
    light_response = calibration.response
    pixels = take_photo(station, targets.sweep_frame())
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
