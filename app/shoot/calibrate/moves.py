"""Motor moves and photos every calibration step shares: positions are approached from below, as
the shot approaches its layers (backlash)."""

from __future__ import annotations

import numpy as np


def move_from_below(station, steps: int, margin: int, cancel=None) -> int:
    """Go to ``steps`` so that the last motion was upwards (the shot's direction)."""
    limits = station.focus.limits
    steps = int(np.clip(steps, limits.min_steps, limits.max_steps))
    if station.focus.position >= steps:
        station.focus.move_and_wait(max(limits.min_steps, steps - margin), cancel=cancel)
    return station.focus.move_and_wait(steps, cancel=cancel)


def move_from_above(station, steps: int, margin: int, cancel=None) -> int:
    limits = station.focus.limits
    steps = int(np.clip(steps, limits.min_steps, limits.max_steps))
    if station.focus.position <= steps:
        station.focus.move_and_wait(min(limits.max_steps, steps + margin), cancel=cancel)
    return station.focus.move_and_wait(steps, cancel=cancel)


def take_photo(station, frame: np.ndarray) -> np.ndarray:
    station.display.show(frame)
    return station.camera.capture().pixels
