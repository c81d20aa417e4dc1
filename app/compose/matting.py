"""Two-background matting (paper Sec. 5, after Smith & Blinn 1996).

Each photographed pixel is the layer's premultiplied colour over the background (eq 19):
``C_p = C_s + (1 - alpha) C_k``. Two photos over backgrounds ``C_k1`` and ``C_k2`` give six
equations in four unknowns (eq 20); least squares gives (eq 21)::

    alpha = 1 - (C_p1 - C_p2) . (C_k1 - C_k2) / ||C_k1 - C_k2||^2
    C_s   = ((C_p1 + C_p2) - (1 - alpha) (C_k1 + C_k2)) / 2

All arrays are linear light (undo the camera's tone curve first), float32. A background is either
a colour triple (the same everywhere) or a photographed clean plate (H×W×3), taken through the same
lens, focus and exposure: a plate also cancels vignetting, screen non-uniformity and black level.
Alpha is clamped to [0, 1] and the colour is computed from the clamped alpha, so the pair stays
consistent (``C_s`` is then the least-squares colour for that alpha).
"""

from __future__ import annotations

import numpy as np

from app.compose import kernels
from app.errors import InvalidParameterError


def _image(name: str, value) -> np.ndarray:
    array = np.asarray(value)
    if array.ndim != 3 or array.shape[2] != 3:
        raise InvalidParameterError(f"{name} must be an H×W×3 image, got shape {array.shape}")
    array = np.ascontiguousarray(array, dtype=np.float32)
    if not kernels.all_finite(array):     # one pass, no temporaries (numpy's isfinite makes two)
        raise InvalidParameterError(f"{name} contains NaN or infinity")
    return array


def _background(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    array = np.asarray(value, dtype=np.float32)
    if array.shape == (3,):
        if not np.isfinite(array).all():
            raise InvalidParameterError(f"{name} contains NaN or infinity: {array.tolist()}")
        return array.reshape(1, 1, 3)
    if array.shape != shape:
        raise InvalidParameterError(
            f"{name} must be a colour triple or a plate of the shots' shape {shape}, got shape {array.shape}")
    return _image(name, array)


def matte(shot_1, shot_2, background_1, background_2, *, min_separation: float = 1e-4):
    """Eq 21: recover ``(premultiplied_colour, alpha)`` of a layer from two shots.

    ``shot_1`` was taken over ``background_1``, ``shot_2`` over ``background_2``; each background is
    a colour triple or a clean plate of the shots' shape. Returns float32 H×W×3 premultiplied colour
    and H×W alpha in [0, 1]. Where the two backgrounds (nearly) coincide, alpha is undetermined: an
    error if that is everywhere (backgrounds too alike), otherwise alpha there is taken as 1.
    The arithmetic is one fused pass (:func:`app.compose.kernels.matte_least_squares`).
    """
    c1 = _image("shot_1", shot_1)
    c2 = _image("shot_2", shot_2)
    if c1.shape != c2.shape:
        raise InvalidParameterError(f"shot_1 and shot_2 differ in shape: {c1.shape} vs {c2.shape}")
    k1 = _background("background_1", background_1, c1.shape)
    k2 = _background("background_2", background_2, c1.shape)

    dk = k1 - k2
    separation = np.einsum("ijc,ijc->ij", dk, dk)
    if float(separation.max()) < min_separation:
        raise InvalidParameterError(
            f"the two backgrounds are too alike to matte against (squared distance {float(separation.max()):.3g} "
            f"< {min_separation:g} in linear light): choose backgrounds that differ")
    # Not clamped: with camera noise, a transparent pixel's colour scatters around 0, and clamping
    # it would add a bias that grows with every layer blended. The final picture is clipped once.
    plates = k1.shape[:2] != (1, 1) or k2.shape[:2] != (1, 1)
    if plates:
        k1, k2 = (np.ascontiguousarray(np.broadcast_to(k, c1.shape)) for k in (k1, k2))
    else:
        k1, k2 = k1.reshape(3), k2.reshape(3)
    return kernels.matte_least_squares(np.ascontiguousarray(c1), np.ascontiguousarray(c2), k1, k2,
                                       min_separation=min_separation)
