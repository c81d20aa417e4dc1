"""The whole calibration (:func:`calibrate`): reference geometry (step 1), light, focus sweep,
backlash and the standard geometry (step 5), into a :class:`~app.shoot.calibration.RigCalibration`."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from app.compose.registration import apply_homography, homography_difference_px, scale_about
from app.errors import CalibrationError, InvalidParameterError
from app.optics.physical import standard_setting_mm
from app.shoot.calibrate.backlash import measure_backlash, similarity_scale
from app.shoot.calibrate.focus_sweep import FocusCalibration, analyse_sweep, sweep_focus
from app.shoot.calibrate.light import LightCalibration, calibrate_light
from app.shoot.calibrate.moves import move_from_below, take_photo
from app.shoot.calibrate.targets import Targets, detect_board, display_grid, fit_homography
from app.shoot.calibration import RigCalibration, rig_fingerprint

CALIBRATION_VERSION = 1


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
        move_from_below(station, candidate, 200, cancel)
        seen = detect_board(take_photo(station, frame), targets.full_board, min_corners=20)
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
    seen = detect_board(take_photo(station, targets.board_frame()), targets.full_board, min_corners=20)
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
    move_from_below(station, near, margin, cancel)
    readings = [detect_board(take_photo(station, targets.board_frame()), targets.full_board, min_corners=20) for _ in range(2)]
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
