"""Where the picture-making commands write their results (``--out``, ``--out-linear``)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from app.errors import InvalidParameterError

def write_image(path: Path, image_srgb8: np.ndarray) -> None:
    import cv2

    from app.gallery.atomic import write_bytes_atomic

    suffix = path.suffix.lower()
    if suffix not in (".png", ".jpg", ".jpeg"):
        raise InvalidParameterError(f"--out {path}: write .png or .jpg")
    ok, data = cv2.imencode(suffix, cv2.cvtColor(image_srgb8, cv2.COLOR_RGB2BGR))
    if not ok:
        raise InvalidParameterError(f"could not encode {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, data.tobytes())


def write_linear(path: Path, linear: np.ndarray) -> None:
    import io

    from app.gallery.atomic import write_bytes_atomic

    if path.suffix.lower() != ".npy":
        raise InvalidParameterError(f"--out-linear {path}: write a .npy file")
    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(linear, dtype=np.float32))
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, buffer.getvalue())


def write_outputs(args, image_srgb8, linear, record: dict | None) -> None:
    if args.out:
        write_image(Path(args.out), image_srgb8)
    if args.out_linear:
        write_linear(Path(args.out_linear), linear)
    if record is not None and args.out:
        from app.gallery.atomic import write_json_atomic

        write_json_atomic(Path(args.out).with_suffix(".json"), record)


def add_output_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", help="the picture, sRGB 8-bit (.png or .jpg)")
    parser.add_argument("--out-linear", help="the picture in linear light, float32 (.npy)")

__all__ = ["add_output_arguments", "write_image", "write_linear", "write_outputs"]
