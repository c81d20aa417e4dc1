"""The paper's calibration: the lens autofocused on a target at measured distances gives a focus
table (:func:`focus_map_from_distance_pairs`); :func:`virtual_autofocus_pairs` simulates it on the
virtual rig."""

from __future__ import annotations

import dataclasses
import math
import threading

import numpy as np

from app.compose.photometry import CameraResponse
from app.errors import CalibrationError, InvalidParameterError
from app.optics.lens import Rig
from app.optics.physical import focus_for_distance_from_sensor_mm, image_distance_for_focus_mm, magnification_at_focus, standard_setting_mm
from app.shoot.calibrate.blur import measure_edges
from app.shoot.calibrate.moves import move_from_below, take_photo
from app.shoot.calibrate.routine import find_reference
from app.shoot.calibrate.targets import Targets
from app.shoot.calibration import MeasuredFocusMap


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
        move_from_below(station, steps[0], 200, cancel)
        radii, scale = [], 1.0
        for q in steps:
            station.focus.move_and_wait(q, cancel=cancel)
            linear = response.linearise(take_photo(station, frame)).mean(axis=2)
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
