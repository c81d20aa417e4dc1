"""Merging a layer's highlight frame into its shot, in the camera's linear light before matting
(issue 12; the frames and the derivation: :mod:`app.shoot.highlights`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class HighlightMerge:
    """How one highlight photo of a layer is merged (:meth:`app.compose.shot_compositor.ShotCompositor.add_photo`):
    the photo's role, its weight ``scale / T`` and exposure ``T`` (multiples of the shot's), the
    shots it is merged into (0: over background 1, 1: over background 2), and where its content
    can reach (an H×W map in the output frame, or None: everywhere)."""
    role: str
    weight: float
    exposure: float
    serves: tuple[int, ...] = (0, 1)
    reach: np.ndarray | None = None


def merge_highlight(base_linear: np.ndarray, highlight_linear: np.ndarray, *, weight: float, exposure: float,
                    black_camera) -> np.ndarray:
    """``base + (E / T)(highlight − T g b)`` (:mod:`app.shoot.highlights`): the camera's linear light of the layer's
    unclipped light. The formula as numpy states it; the compositor runs it fused, in place and
    only inside the photo's reach (:func:`app.compose.kernels.merge_highlight_inside`, tested
    against this). ``black_camera`` is ``g b``, what the camera records of the display's black at
    the shot's exposure (a number, a triple or an H×W×3 map)."""
    return base_linear + np.float32(weight) * (highlight_linear - np.float32(exposure) * np.asarray(black_camera, np.float32))
