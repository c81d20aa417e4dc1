"""sRGB and linear light: the one place the transfer curves live (IEC 61966-2-1, exact piecewise).

Conventions wherever pictures are handled (rendering, the virtual rig, compositing): images are H×W×3 (or H×W×4) ``float32`` in
*linear* light, 0 = black, 1 = the reference white; 8-bit images are sRGB-encoded ``uint8``.
Matting (eq 21) and blending (eq 22–23) are only right in linear light.
"""

from __future__ import annotations

import numpy as np

_SRGB_LINEAR_THRESHOLD = 0.0031308
_SRGB_ENCODED_THRESHOLD = 0.04045


def srgb_to_linear(encoded) -> np.ndarray:
    """Decode sRGB values in [0, 1] (float) or 0..255 (``uint8``) to linear light, ``float32``."""
    x = np.asarray(encoded)
    if x.dtype == np.uint8:
        return _SRGB_DECODE_LUT[x]
    x = x.astype(np.float32, copy=False)
    return np.where(x <= _SRGB_ENCODED_THRESHOLD, x / 12.92,
                    ((np.maximum(x, 0) + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(linear) -> np.ndarray:
    """Encode linear light to sRGB in [0, 1], ``float32`` (values clipped to [0, 1] first)."""
    x = np.clip(np.asarray(linear, dtype=np.float32), 0.0, 1.0)
    return np.where(x <= _SRGB_LINEAR_THRESHOLD, x * 12.92,
                    1.055 * np.power(x, 1.0 / 2.4) - 0.055).astype(np.float32)


def linear_to_srgb8(linear) -> np.ndarray:
    """Encode linear light to 8-bit sRGB (rounded to nearest)."""
    return np.round(linear_to_srgb(linear) * 255.0).astype(np.uint8)


_SRGB_DECODE_LUT = srgb_to_linear(np.arange(256, dtype=np.float32) / 255.0).astype(np.float32)


def srgb8_boundaries() -> np.ndarray:
    """``b[k]`` (k = 0..254): the smallest float32 linear value that :func:`linear_to_srgb8`
    encodes to ``k + 1`` or more, found by bisection over float32 bit patterns (exact: the
    encoding is monotone). Counting the boundaries at or below a value gives its code."""
    global _BOUNDARIES
    if _BOUNDARIES is None:
        codes = np.arange(1, 256)
        low = np.zeros(255, np.int32)                                   # bit pattern of 0.0: code 0
        high = np.full(255, np.float32(1.0).view(np.int32), np.int32)    # 1.0: code 255
        while (high - low > 1).any():
            mid = low + (high - low) // 2
            encoded = linear_to_srgb8(mid.view(np.float32)).astype(np.int64)
            above = encoded >= codes
            high = np.where(above, mid, high)
            low = np.where(above, low, mid)
        _BOUNDARIES = high.view(np.float32).copy()
    return _BOUNDARIES


_BOUNDARIES: np.ndarray | None = None
