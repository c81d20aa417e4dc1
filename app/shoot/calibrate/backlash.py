"""Step 4, backlash: the board near the standard focus approached from below and from above; the
magnification ratio over the sweep's slope of ``ln k`` is the backlash, in steps."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from app.errors import CalibrationError
from app.shoot.calibrate.moves import move_from_above, move_from_below, take_photo
from app.shoot.calibrate.targets import Targets, detect_board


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
        move_from_below(station, target, margin, cancel)
        below[target] = detect_board(take_photo(station, targets.board_frame()), targets.full_board)
        move_from_above(station, target, margin, cancel)
        above[target] = detect_board(take_photo(station, targets.board_frame()), targets.full_board)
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
