"""Merging a layer's highlight frame into its shot, in the camera's linear light before matting
(issue 12; the frames and the derivation: :mod:`app.shoot.highlights`)."""

from __future__ import annotations

import numpy as np


def merge_highlight(base_linear: np.ndarray, highlight_linear: np.ndarray, *, weight: float, exposure: float,
                    black_camera) -> np.ndarray:
    """``base + (E / T)(highlight − T g b)`` (:mod:`app.shoot.highlights`): the camera's linear light of the layer's
    unclipped light. ``black_camera`` is ``g b``, what the camera records of the display's black at
    the shot's exposure (a number, a triple or an H×W×3 map)."""
    return base_linear + np.float32(weight) * (highlight_linear - np.float32(exposure) * np.asarray(black_camera, np.float32))
