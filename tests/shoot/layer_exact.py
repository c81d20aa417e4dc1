"""The layered method without a camera, for tests on synthetic scenes: exact layers, blurred by
their centre's COC and blended front to back."""

from __future__ import annotations

import cv2
import numpy as np

from app.compose.blending import IncrementalCompositor, normalise
from app.compose.surface_join import SurfaceJoin
from app.render.layers import LayerRenderer
from app.shoot.fidelity import SeamFill, SurfaceJoinMasks, disc_kernel


def ideal_layered(ctx, scene, plan, lens, *, fill: bool = False, hide: bool = False, join: bool = False):
    """Exact layers (premultiplied pair from eq 6 over black and white), each blurred by a disc of
    its centre's COC, blended front to back (eq 22). ``fill``/``hide``: issue 12's seam fill and
    hidden interiors in the layer renders; ``join``: the slices of a surface added
    (``surface_join``: the fill's masks punch the front slice out of the back layer, and the blend
    joins them), instead of ``fill``."""
    output = plan.output
    with LayerRenderer(ctx, scene, output, lens) as renderer:
        masks = SeamFill(renderer, plan) if fill or join else None
        joins = SurfaceJoinMasks(plan, renderer.render_depth()) if join else None

        def layers():
            for layer in plan.layers:
                black, white = renderer.render_layer(plan, layer, ((0, 0, 0), (1, 1, 1)), encode=False,
                                                     fill_mask=masks.mask_for(layer) if masks else None,
                                                     hide_interiors=hide, fill_punch=join)
                yield layer, black, 1.0 - (white - black).mean(axis=2), (0, 0)

        return blur_and_blend(layers(), (output.width_px, output.height_px), joins)


def blur_and_blend(layers, size, joins: SurfaceJoinMasks | None = None):
    """``layers``: ``(layer, premultiplied colour, alpha, (pad_x, pad_y))`` front to back, each
    blurred by its centre's disc, cropped by its pad to ``size`` (width, height) and blended under
    the ones before (eq 22); with ``joins``, the slices of a surface added (``surface_join``)."""
    w, h = size
    blend = IncrementalCompositor(h, w)
    joined = SurfaceJoin(h, w) if joins is not None else None
    for layer, colour, alpha, (px, py) in layers:
        if abs(layer.coc_px) >= 0.5:
            kernel = disc_kernel(layer.coc_px)
            colour = cv2.filter2D(colour, -1, kernel, borderType=cv2.BORDER_REPLICATE)
            alpha = cv2.filter2D(alpha, -1, kernel, borderType=cv2.BORDER_REPLICATE)
        if joined is not None:
            joined.before(blend.colour, blend.alpha, *(joins.mask_for(layer) or (None,)))
        colour = np.ascontiguousarray(colour[py:py + h, px:px + w], np.float32)
        alpha = np.ascontiguousarray(alpha[py:py + h, px:px + w], np.float32)
        blend.add(colour, alpha)
        if joined is not None:
            joined.after(blend.colour, blend.alpha, colour, alpha)
    if joined is not None:
        return normalise(*joined.closed(blend.colour, blend.alpha))
    return blend.image()
