"""``python -m app baseline``: an image-space peer (gather or scatter)."""

from __future__ import annotations

from app.cli.args import add_look_arguments, scene_and_lens_from_args
from app.cli.output import add_output_arguments, check_outputs, write_outputs

HELP = "an image-space peer (gather or scatter) from the pin-hole image and its depth"


def add_arguments(parser):
    add_look_arguments(parser)
    add_output_arguments(parser)
    parser.add_argument("--method", required=True, choices=("gather", "scatter"))


def run(args) -> int:
    from app.colour import linear_to_srgb8
    from app.render.gl import create_headless_context
    from app.render.layers import LayerRenderer
    from app.render.peers import gather_bokeh, scatter_bokeh

    outputs = check_outputs(args, record=False)
    scene, lens, output, _ = scene_and_lens_from_args(args)
    ctx = create_headless_context()
    try:
        with LayerRenderer(ctx, scene, output, lens) as renderer:
            image, depth = renderer.render_pinhole()
    finally:
        ctx.release()
    method = gather_bokeh if args.method == "gather" else scatter_bokeh
    linear = method(image, depth, lens, output)
    write_outputs(outputs, args, linear_to_srgb8(linear), linear, None)
    return 0
