"""Where the picture-making commands write their results (``--out``, ``--out-linear``)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from app.errors import InvalidParameterError


def add_output_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", help="the picture, sRGB 8-bit (.png or .jpg)")
    parser.add_argument("--out-linear", help="the picture in linear light, float32 (.npy)")


def write_outputs(args, image_srgb8: np.ndarray, linear: np.ndarray, record: dict | None) -> None:
    """The picture (``--out``, its shot record beside it) and the linear picture (``--out-linear``)."""
    from app.io.atomic import write_json_atomic
    from app.io.images import IMAGE_SUFFIXES, write_image, write_npy

    # The flags are checked before anything is written, with the flag's name in the message.
    if args.out and Path(args.out).suffix.lower() not in IMAGE_SUFFIXES:
        raise InvalidParameterError(f"--out {args.out}: write .png or .jpg")
    if args.out_linear and Path(args.out_linear).suffix.lower() != ".npy":
        raise InvalidParameterError(f"--out-linear {args.out_linear}: write a .npy file")
    if args.out:
        write_image(args.out, image_srgb8)
    if args.out_linear:
        write_npy(args.out_linear, np.asarray(linear, dtype=np.float32))
    if record is not None and args.out:
        write_json_atomic(Path(args.out).with_suffix(".json"), record)


__all__ = ["add_output_arguments", "write_outputs"]
