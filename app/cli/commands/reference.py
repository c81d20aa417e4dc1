"""``python -m app reference``: the thin-lens ground truth by accumulation."""

from __future__ import annotations

from app.cli.args import add_look_arguments, scene_and_lens_from_args
from app.cli.output import add_output_arguments, check_outputs, seed, write_outputs
from app.errors import InvalidParameterError

HELP = "the thin-lens ground truth by accumulation (Haeberli & Akeley 1990)"


def add_arguments(parser):
    add_look_arguments(parser)
    add_output_arguments(parser)
    parser.add_argument("--samples", type=int, default=None, help="aperture samples (default: converged)")
    parser.add_argument("--seed", type=seed, default=0)
    parser.add_argument("--jitter", action="store_true",
                        help="move each view's sampling point over the pixel, textures read finer: the pixels' "
                             "areas integrated too (detail finer than a pixel; needs more --samples)")


def run(args) -> int:
    from app.render import reference
    from app.render.gl import create_headless_context
    from app.colour import linear_to_srgb8

    outputs = check_outputs(args, record=False)
    scene, lens, output, _ = scene_and_lens_from_args(args)
    samples = args.samples if args.samples is not None else reference.DEFAULT_SAMPLES
    if samples <= 0:
        raise InvalidParameterError(f"--samples must be positive, got {samples}")
    ctx = create_headless_context()
    try:
        linear = reference.render_reference(ctx, scene, lens, output, samples=samples, seed=args.seed,
                                             jitter=args.jitter)
    finally:
        ctx.release()
    write_outputs(outputs, args, linear_to_srgb8(linear), linear, None)
    return 0
