"""Dithering a layer before the display's 8-bit quantisation (issue 12, item 3), on a smooth ramp
of known light shown dimmed (scene gain 1/8, as a bright scene is shown).

Independent truth: the ramp's linear light is the bilinear interpolation of two texels (computed
here); the display's light comes from the virtual display model (``DisplayModel.radiance``); a
box average over 4×4 display pixels stands for the camera's blur; matting is eq 21."""

from __future__ import annotations

import numpy as np

from app.colour import linear_to_srgb8
from app.compose.matting import matte
from app.hardware.virtual.display import DisplayModel
from app.optics import OutputFormat, Rig, VirtualLens, plan_layers
from app.render.layers import LayerRenderer
from app.render.scene import Material, Scene, Texture, quad_part
from tests.bench.bench_fidelity import distinct_levels


LENS = VirtualLens(50.0, 1.8, 1.45, 23.7)
OUTPUT = OutputFormat(1024, 32, sigma_px=5.0)
GAIN = 1.0 / 8.0
BACKGROUNDS = ((0.0, 0.0, 0.2158605), (0.0, 0.2158605, 0.0))


def ramp_scene():
    # Two texels, 0 and 100 (sRGB), clamped: bilinear interpolation makes a smooth ramp across.
    texels = np.array([[[0, 0, 0, 255], [100, 100, 100, 255]]], np.uint8)
    material = Material(base_colour=(1.0, 1.0, 1.0, 1.0), unlit=True,
                        base_texture=Texture(texels, wrap_s="clamp", wrap_t="clamp"))
    return Scene.from_meshes([quad_part((0.0, 0.0, -1.45), 1.0, 1.0, material=material)], name="ramp")


def render(gl_context, dither):
    scene = ramp_scene()
    plan = plan_layers(LENS, OUTPUT, Rig(), near_m=1.0, far_m=2.0)
    layer = next(layer for layer in plan.layers if layer.index == 0)
    with LayerRenderer(gl_context, scene, OUTPUT, LENS) as renderer:
        encoded = renderer.render_layer(plan, layer, BACKGROUNDS, gain=GAIN, dither=dither)
        linear = renderer.render_layer(plan, layer, BACKGROUNDS, gain=GAIN, encode=False)
    return encoded, linear


def box4(image):
    h, w = image.shape[0] // 4 * 4, image.shape[1] // 4 * 4
    return image[:h, :w].reshape(h // 4, 4, w // 4, 4, -1).mean(axis=(1, 3))


def test_dither_keeps_the_ramp_smooth_where_rounding_bands_it(gl_context):
    display = DisplayModel(contrast=1e9)          # no black level: the radiance is the EOTF alone
    errors, levels = {}, {}
    for dither in (0.0, 1.0):
        (shown, _), (truth, _) = render(gl_context, dither)
        seen = box4(display.radiance(shown))[..., 1]
        expected = box4(truth)[..., 1]
        inner = slice(2, -2)
        errors[dither] = float(np.sqrt(np.mean((seen[inner, inner] - expected[inner, inner]) ** 2)))
        # The picture after the blur with the gain divided out, 8-bit sRGB: levels along a row.
        levels[dither] = distinct_levels(linear_to_srgb8(seen / GAIN)[seen.shape[0] // 2][None, :, None], channel=0)
    # Plain rounding: the dimmed ramp has few display codes; dithered, the blur averages them
    # to the true light.
    assert errors[1.0] < 0.5 * errors[0.0], errors
    assert levels[1.0] > 1.3 * levels[0.0], levels


def test_dither_is_unbiased_and_identical_for_both_backgrounds(gl_context):
    (a1, a2), _ = render(gl_context, 1.0)
    (b1, b2), _ = render(gl_context, 0.0)
    # Same pattern over both backgrounds: where the layer is opaque the two frames are equal.
    assert np.array_equal(a1[..., 0], a2[..., 0])
    # At most one code from plain rounding, and no bias over the picture (mean within 0.05 code).
    difference = a1.astype(np.int32) - b1.astype(np.int32)
    assert np.abs(difference).max() <= 1
    assert abs(float(difference[..., 0].mean())) < 0.05


def test_matting_cancels_the_pattern(gl_context):
    (shown_1, shown_2), (truth_1, _) = render(gl_context, 1.0)
    display = DisplayModel(contrast=1e9)
    k1, k2 = (np.asarray(b, np.float32) for b in BACKGROUNDS)
    colour, alpha = matte(display.radiance(shown_1), display.radiance(shown_2), k1, k2)
    # Opaque everywhere: alpha 1 to well under a code's worth, and the premultiplied colour the
    # ramp's light to a code's step.
    assert np.abs(alpha - 1.0).max() < 0.02
    assert np.abs(colour[..., 0] - truth_1[..., 0]).max() < 0.01
