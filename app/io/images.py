"""Pictures and arrays to files, each written atomically (:func:`app.io.atomic.write_bytes_atomic`).

Pixels are H×W (grey) or H×W×3 (RGB, as everywhere in the product; OpenCV's BGR order stays in
here), ``uint8`` or, for PNG, ``uint16``. Arrays go to ``.npy`` without pickles.
"""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np

from app.errors import InvalidParameterError
from app.io.atomic import write_bytes_atomic

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def encode_image(pixels: np.ndarray, suffix: str) -> bytes:
    """``pixels`` encoded as ``suffix`` (``.png``, ``.jpg`` or ``.jpeg``)."""
    array = cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR) if pixels.ndim == 3 else pixels
    ok, data = cv2.imencode(suffix, array)
    if not ok:
        raise InvalidParameterError(f"could not encode an image of shape {pixels.shape} as {suffix}")
    return data.tobytes()


def write_image(path: Path | str, pixels: np.ndarray) -> None:
    """Write ``pixels`` as the image format ``path``'s suffix names (its folder is created)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise InvalidParameterError(f"{path}: write .png or .jpg")
    data = encode_image(pixels, suffix)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, data)


def npy_bytes(array: np.ndarray) -> bytes:
    """``array`` in NumPy's ``.npy`` format (no pickles)."""
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def write_npy(path: Path | str, array: np.ndarray) -> None:
    """Write ``array`` to a ``.npy`` file (its folder is created)."""
    path = Path(path)
    if path.suffix.lower() != ".npy":
        raise InvalidParameterError(f"{path}: write a .npy file")
    data = npy_bytes(np.ascontiguousarray(array))
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, data)


__all__ = ["IMAGE_SUFFIXES", "encode_image", "write_image", "npy_bytes", "write_npy"]
