"""Photometry: from the camera's 8-bit values to linear light, and from the camera's linear light
back to the scene's linear colour.

The chain the light goes through (virtual or real):
``scene colour c (linear) → renderer encodes for the display → display emits L = b + (1 - b) c``
(``b``: black level relative to peak white) ``→ lens and sensor: E = g L`` (``g``: exposure times
vignetting, per pixel) ``→ camera tone curve → 8-bit``.

:class:`CameraResponse` undoes the tone curve (a lookup table per channel, from calibration).
Matting (eq 21) then works on ``E``; for a layer with coverage ``alpha`` and premultiplied camera
colour ``C``, the scene's premultiplied colour is ``(C / g - alpha b) / (1 - b)``
(:func:`scene_from_camera`): the black level that every lit pixel of the screen adds is removed in
proportion to the layer's coverage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.colour import srgb_to_linear
from app.errors import InvalidParameterError


@dataclass(frozen=True)
class CameraResponse:
    """Inverse tone curve: ``lut[c, v]`` is the linear signal (0..1 of full scale) of 8-bit value v in channel c."""

    lut: np.ndarray

    def __post_init__(self):
        lut = np.asarray(self.lut, np.float32)
        if lut.shape != (3, 256) or not np.isfinite(lut).all():
            raise InvalidParameterError(f"a camera response is a finite 3×256 table, got shape {lut.shape}")
        if (np.diff(lut, axis=1) < 0).any():
            raise InvalidParameterError("a camera response must not decrease")
        object.__setattr__(self, "lut", lut)

    @staticmethod
    def srgb() -> "CameraResponse":
        ramp = srgb_to_linear(np.arange(256, dtype=np.uint8))
        return CameraResponse(np.stack([ramp] * 3))

    @staticmethod
    def gamma(exponent: float) -> "CameraResponse":
        ramp = (np.arange(256, dtype=np.float32) / 255.0) ** np.float32(exponent)
        return CameraResponse(np.stack([ramp] * 3))

    def as_recorded(self, linear) -> np.ndarray:
        """The linear value the camera *reports* for a true linear signal: the nearest entry of
        the table, i.e. the prediction quantised to 8 bits as the camera quantises it. Predicted
        backgrounds must be quantised so: a uniform background is recorded with a constant
        rounding error, which unquantised predictions turn into a constant alpha leak in every
        layer (measured: alpha 0.013 where a layer is empty, dark-blue over dark-green)."""
        linear = np.asarray(linear, np.float32)
        out = np.empty(np.broadcast_shapes(linear.shape, (3,)), np.float32)
        full = np.broadcast_to(linear, out.shape)
        for c in range(3):
            table = self.lut[c]
            upper = np.clip(np.searchsorted(table, full[..., c]), 1, 255)
            lower = upper - 1
            nearer_lower = np.abs(full[..., c] - table[lower]) <= np.abs(table[upper] - full[..., c])
            out[..., c] = np.where(nearer_lower, table[lower], table[upper])
        return out

    def linearise(self, pixels: np.ndarray) -> np.ndarray:
        """H×W×3 ``uint8`` camera values → float32 linear signal."""
        pixels = np.asarray(pixels)
        if pixels.dtype != np.uint8 or pixels.ndim != 3 or pixels.shape[2] != 3:
            raise InvalidParameterError(f"camera pixels must be uint8 H×W×3, got {pixels.dtype} {pixels.shape}")
        out = np.empty(pixels.shape, np.float32)
        for c in range(3):
            out[..., c] = self.lut[c][pixels[..., c]]
        return out


def scene_from_camera(colour: np.ndarray, alpha: np.ndarray, *, gain, black_level: float) -> np.ndarray:
    """A matted layer's premultiplied camera colour → the scene's premultiplied linear colour.

    ``gain`` is the camera signal of the display's peak white: a number, a colour triple, or an
    H×W(×1 or ×3) map (vignetting); ``black_level`` the display's black relative to its white.
    """
    if not 0 <= black_level < 1:
        raise InvalidParameterError(f"black_level must be in [0, 1), got {black_level!r}")
    gain = np.asarray(gain, np.float32)
    if gain.ndim == 2:
        gain = gain[..., None]
    if (gain <= 0).any():
        raise InvalidParameterError("gain must be positive everywhere")
    return ((colour / gain - alpha[..., None] * np.float32(black_level)) / np.float32(1.0 - black_level)).astype(np.float32)


def camera_from_display_value(value_linear, *, gain, black_level: float) -> np.ndarray:
    """What the camera records (linear) for a display showing the linear value ``value_linear``."""
    value = np.asarray(value_linear, np.float32)
    return np.asarray(gain, np.float32) * (np.float32(black_level) + np.float32(1.0 - black_level) * value)
