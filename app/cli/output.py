"""Where the picture-making commands write their results (``--out``, ``--out-linear``, and the shot
record beside ``--out``): checked before the work starts, written all or none
(:mod:`app.io.outputs`)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def add_output_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", help="the picture, sRGB 8-bit (.png or .jpg)")
    parser.add_argument("--out-linear", help="the picture in linear light, float32 (.npy)")
    parser.add_argument("--force", action="store_true",
                        help="replace files the command was not asked for by name (an unrelated <out>.json)")


def check_outputs(args, *, record: bool):
    """The command's outputs, checked now: call before the shot or the render starts."""
    from app.io.images import IMAGE_SUFFIXES
    from app.io.outputs import OutputSet

    outputs = OutputSet(force=args.force)
    out = outputs.add("--out", args.out, suffixes=IMAGE_SUFFIXES, what="the picture, sRGB 8-bit")
    outputs.add("--out-linear", args.out_linear, suffixes=(".npy",), what="the picture in linear light")
    if record and out is not None:
        outputs.add("--out (its shot record)", out.with_suffix(".json"), suffixes=(".json",), named=False)
    outputs.add_folder("--layers-out", getattr(args, "layers_out", None))
    outputs.check()
    return outputs


def write_outputs(outputs, args, image_srgb8: np.ndarray, linear: np.ndarray, record: dict | None) -> None:
    """Encode every output first, then write them all or none (``outputs`` from :func:`check_outputs`)."""
    from app.io.atomic import json_bytes
    from app.io.images import encode_image, npy_bytes

    contents = {}
    if args.out:
        path = Path(args.out)
        contents[path] = encode_image(image_srgb8, path.suffix.lower())
        if record is not None:
            contents[path.with_suffix(".json")] = json_bytes(record)
    if args.out_linear:
        contents[Path(args.out_linear)] = npy_bytes(np.ascontiguousarray(linear, dtype=np.float32))
    outputs.write(contents)


def seed(text: str) -> int:
    """A ``--seed`` value: numpy's generators take 0 and up (a negative seed failed deep in a capture)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"a seed is an integer from 0 to 2^63-1, got {text!r}")
    return value


__all__ = ["add_output_arguments", "check_outputs", "write_outputs", "seed"]
