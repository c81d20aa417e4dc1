"""The layer renderer against eq 6 on synthetic planes at known depths, the camera geometry, the
margins and the display encoding (the shading itself: tests/render/test_shading.py).

Independent truths: eq 5 (``distance_of_layer_mm``) places planes at chosen continuous layers;
the expected colours come from eq 6 evaluated here in float64; the projection from the thin-lens
image distance; the encoding from ``app.colour``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.colour import linear_to_srgb8
from app.errors import InvalidParameterError
from app.optics import OutputFormat, Rig, VirtualLens, distance_of_layer_mm, plan_layers
from app.optics.thin_lens import image_distance_mm
from app.render.layers import LayerRenderer, margin_padding_px, pixel_focal_length_px, scene_depth_range_m
from app.render.scene import Light, Material, Scene, Texture, quad_part

LENS = VirtualLens(50.0, 1.8, 1.45, 23.7)
OUTPUT = OutputFormat(160, 120, sigma_px=1.0, ldot=0.25)   # small sigma: several layers at this size
BACKGROUNDS = ((0.0, 0.0, 0.2), (0.0, 0.25, 0.0))
SURFACE = (0.8, 0.4, 0.1)
SKY = (0.3, 0.2, 0.1)


def unlit_plane(depth_m, colour, *, half_size_m=50.0, x_m=0.0, texture=None, name="plane"):
    return quad_part((x_m, 0.0, -depth_m), half_size_m, half_size_m,
                     material=Material(base_colour=(*colour, 1.0), unlit=True, base_texture=texture), name=name)


def planes(*parts):
    return Scene.from_meshes(parts, background_linear=SKY, name="planes")


@pytest.fixture
def plan():
    return plan_layers(LENS, OUTPUT, Rig(), near_m=1.0)


def layer_depth_m(plan, l):
    """Axial depth (m) of continuous layer ``l`` (eq 5)."""
    return float(distance_of_layer_mm(l, focal_mm=LENS.focal_mm, aperture_mm=LENS.aperture_mm,
                                      focus_mm=LENS.focus_mm, sigma_mm=plan.sigma_mm)) / 1000.0


def render(gl_context, scene, plan, layer, **kwargs):
    with LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=0) as r:
        return r.render_layer(plan, layer, BACKGROUNDS, encode=False, **kwargs)


def test_plan_has_middle_layers(plan):
    assert len(plan.layers) >= 4


def test_surface_inside_the_layer_shows_its_colour_exactly(gl_context, plan):
    layer = plan.layers[1]
    for l in (layer.index - 0.49, layer.index, layer.index + 0.49):
        one, two = render(gl_context, planes(unlit_plane(layer_depth_m(plan, l), SURFACE)), plan, layer)
        np.testing.assert_allclose(one, np.broadcast_to(SURFACE, one.shape), atol=1e-6)
        np.testing.assert_allclose(two, np.broadcast_to(SURFACE, two.shape), atol=1e-6)


@pytest.mark.parametrize("fraction", [0.05, 0.3, 0.6, 0.95])
def test_transitive_range_fades_linearly_in_l(gl_context, plan, fraction):
    layer = plan.layers[1]
    ldot = OUTPUT.ldot
    l = layer.index + 0.5 + fraction * ldot
    one, two = render(gl_context, planes(unlit_plane(layer_depth_m(plan, l), SURFACE)), plan, layer)
    alpha = (ldot - l + layer.index + 0.5) / ldot          # eq 6
    assert alpha == pytest.approx(1.0 - fraction)
    for image, background in ((one, BACKGROUNDS[0]), (two, BACKGROUNDS[1])):
        expected = alpha * np.asarray(SURFACE) + (1 - alpha) * np.asarray(background)
        np.testing.assert_allclose(image, np.broadcast_to(expected, image.shape), atol=2e-5)


def test_surface_beyond_the_transitive_range_and_empty_sky_show_the_backgrounds(gl_context, plan):
    layer = plan.layers[1]
    beyond = layer_depth_m(plan, layer.index + 0.5 + OUTPUT.ldot + 0.05)
    for scene in (planes(unlit_plane(beyond, SURFACE)),
                  planes(unlit_plane(0.5 * layer.front_mm / 1000.0, SURFACE))):   # only a clipped plane
        one, two = render(gl_context, scene, plan, layer)
        np.testing.assert_array_equal(one, np.broadcast_to(np.float32(BACKGROUNDS[0]), one.shape))
        np.testing.assert_array_equal(two, np.broadcast_to(np.float32(BACKGROUNDS[1]), two.shape))


def test_geometry_nearer_than_the_front_end_neither_shows_nor_occludes(gl_context, plan):
    layer = plan.layers[2]
    inside = unlit_plane(layer_depth_m(plan, layer.index), SURFACE, half_size_m=0.05, x_m=0.02)
    in_front = unlit_plane(layer_depth_m(plan, layer.index - 0.6), (0.0, 1.0, 1.0))   # covers the view
    alone = render(gl_context, planes(inside), plan, layer)
    with_cover = render(gl_context, planes(inside, in_front), plan, layer)
    np.testing.assert_array_equal(alone[0], with_cover[0])
    np.testing.assert_array_equal(alone[1], with_cover[1])
    assert (np.abs(alone[0] - SURFACE).max(axis=2) < 1e-6).sum() > 100   # the small plane is in the picture
    # The same cover one layer further back, inside the layer, hides the small plane.
    cover_inside = unlit_plane(layer_depth_m(plan, layer.index - 0.2), (0.0, 1.0, 1.0))
    hidden = render(gl_context, planes(inside, cover_inside), plan, layer)
    np.testing.assert_allclose(hidden[0], np.broadcast_to((0.0, 1.0, 1.0), hidden[0].shape), atol=1e-6)


def test_farther_surface_behind_a_faded_one_does_not_show(gl_context, plan):
    """Eq 6 takes the first surface beyond the front end: a surface in the layer hidden behind a
    transitive one stays hidden (the faded surface mixes with c_k, not with what is behind it)."""
    layer = plan.layers[1]
    l = layer.index + 0.5 + 0.5 * OUTPUT.ldot
    scene = planes(unlit_plane(layer_depth_m(plan, l), SURFACE), unlit_plane(layer_depth_m(plan, layer.index + 3), (1, 1, 1)))
    one, _ = render(gl_context, scene, plan, layer)
    np.testing.assert_allclose(one[0, 0], 0.5 * np.asarray(SURFACE) + 0.5 * np.asarray(BACKGROUNDS[0]), atol=2e-5)


def test_farthest_layer_takes_the_background_at_infinity(gl_context, plan):
    last = plan.layers[-1]
    assert math.isinf(last.back_mm)
    one, two = render(gl_context, planes(unlit_plane(0.9, SURFACE)), plan, last)   # plane clipped away
    np.testing.assert_allclose(one, np.broadcast_to(SKY, one.shape), atol=1e-6)
    np.testing.assert_allclose(two, np.broadcast_to(SKY, two.shape), atol=1e-6)
    far = unlit_plane(1.0e3, SURFACE, half_size_m=10.0)       # far geometry in the last layer: c_s
    one, _ = render(gl_context, planes(far), plan, last)
    assert np.abs(one[60, 80] - SURFACE).max() < 1e-6
    assert np.abs(one[0, 0] - SKY).max() < 1e-6
    # Any other layer: the sky is c_k.
    one, _ = render(gl_context, planes(far), plan, plan.layers[-2])
    np.testing.assert_allclose(one, np.broadcast_to(BACKGROUNDS[0], one.shape), atol=1e-6)


def test_encoding_matches_the_srgb_curve_and_gamma(gl_context, plan):
    texture = np.zeros((1, 256, 4), np.uint8)
    texture[0, :, :3] = np.arange(256)[:, None]
    texture[0, :, 3] = 255
    scene = planes(quad_part((0, 0, -1.6), 1.0, 1.0, material=Material(
        unlit=True, base_texture=Texture(texture, "clamp", "clamp", nearest=True))))
    layer = next(layer for layer in plan.layers if layer.front_mm < 1600 < layer.back_mm)
    with LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=0) as r:
        linear, _ = r.render_layer(plan, layer, BACKGROUNDS, encode=False)
        encoded, _ = r.render_layer(plan, layer, BACKGROUNDS, encode=True)
    assert encoded.dtype == np.uint8 and linear.dtype == np.float32
    assert len(np.unique(linear[:, :, 0])) > 50                    # a real ramp of values
    difference = np.abs(encoded.astype(int) - linear_to_srgb8(linear).astype(int))
    assert difference.max() <= 1 and (difference == 0).mean() > 0.99
    with LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=0, transfer=2.2) as r:
        gamma, _ = r.render_layer(plan, layer, BACKGROUNDS, encode=True)
    expected = np.round(np.clip(linear, 0, 1) ** (1 / 2.2) * 255)
    assert np.abs(gamma.astype(int) - expected).max() <= 1


def test_texture_is_decoded_from_srgb_to_linear(gl_context):
    from app.colour import srgb_to_linear

    texels = np.array([[10, 80, 160], [200, 30, 255], [0, 128, 64], [255, 255, 1]], np.uint8)
    texture = np.concatenate([texels, np.full((4, 1), 255, np.uint8)], axis=1)[None]     # 1 x 4 RGBA
    scene = planes(quad_part((0, 0, -1.6), 1.0, 1.0, material=Material(
        unlit=True, base_texture=Texture(texture, "clamp", "clamp", nearest=True))))
    with LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=0) as r:
        rgb, _ = r.render_pinhole(depth=False)
    found = np.unique(rgb[60], axis=0)
    expected = srgb_to_linear(texels)
    # The quad is wider than the view: the middle two texels fill it, left and right of centre.
    np.testing.assert_allclose(rgb[60, 40], expected[1], atol=1e-6)
    np.testing.assert_allclose(rgb[60, 120], expected[2], atol=1e-6)
    assert len(found) == 2


def test_projection_is_the_thin_lens_camera(gl_context):
    """A quad's edge lands where the thin lens focused at u_f puts it: x = F X / Z + W/2 with
    F = width_px v_f / sensor_width (eq 1)."""
    v_f = float(image_distance_mm(LENS.focus_mm, focal_mm=LENS.focal_mm))
    f_px = OUTPUT.width_px * v_f / LENS.sensor_width_mm
    assert pixel_focal_length_px(LENS, OUTPUT) == pytest.approx(f_px)
    depth, right_edge = 2.0, 0.1
    scene = planes(quad_part((right_edge - 5.0, 0.0, -depth), 5.0, 5.0, material=Material(unlit=True)))
    with LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=0) as r:
        rgb, depth_mm = r.render_pinhole()
    covered = np.isfinite(depth_mm[60])
    edge_px = OUTPUT.width_px / 2 + f_px * right_edge / depth     # 112.6 for these numbers
    centres = np.arange(OUTPUT.width_px) + 0.5
    np.testing.assert_array_equal(covered, centres < edge_px)
    assert depth_mm[60, 0] == pytest.approx(2000.0, rel=1e-5)


def test_pinhole_depth_and_background(gl_context):
    half_size = 28.5 / pixel_focal_length_px(LENS, OUTPUT) * 2.5      # edges through pixel middles
    scene = planes(unlit_plane(2.5, SURFACE, half_size_m=half_size))
    with LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=4) as r:
        rgb, depth = r.render_pinhole()
        assert r.depth_at(80, 60) == pytest.approx(2500.0, rel=1e-5)
        assert r.depth_at(0, 0) == math.inf
        with pytest.raises(InvalidParameterError):
            r.depth_at(160, 0)
    assert depth.dtype == np.float32 and depth.shape == (120, 160)
    assert np.isinf(depth[0, 0]) and np.allclose(rgb[0, 0], SKY)
    assert np.allclose(rgb[60, 80], SURFACE)
    values = np.unique(depth)
    assert set(np.round(values[np.isfinite(values)], 1)) == {2500.0}       # no averaged edge depths
    assert 0 < ((rgb[:, :, 1] > SKY[1] + 0.01) & (rgb[:, :, 1] < SURFACE[1] - 0.01)).sum()   # MSAA edges mixed


def test_scene_depth_range_from_visible_geometry(gl_context):
    scene = planes(unlit_plane(1.3, SURFACE, half_size_m=0.05), unlit_plane(4.0, SURFACE, half_size_m=0.3))
    near, far = scene_depth_range_m(scene, LENS, OUTPUT, ctx=gl_context)
    assert near == pytest.approx(1.3, rel=1e-5) and far == math.inf
    closed = planes(unlit_plane(1.3, SURFACE, half_size_m=0.05), unlit_plane(4.0, SURFACE))
    assert scene_depth_range_m(closed, LENS, OUTPUT, ctx=gl_context) == pytest.approx((1.3, 4.0), rel=1e-5)
    hidden = planes(unlit_plane(3.0, SURFACE, half_size_m=0.05), unlit_plane(2.0, SURFACE))   # nearer plane hides it
    assert scene_depth_range_m(hidden, LENS, OUTPUT, ctx=gl_context) == pytest.approx((2.0, 2.0), rel=1e-5)


def stripes_texture(width_texels: int) -> Texture:
    """Black and white stripes one texel wide (mipmapped: their mean grey from level 1 on)."""
    rgba = np.zeros((width_texels, width_texels, 4), np.uint8)
    rgba[..., :3] = (np.arange(width_texels) % 2 * 255).astype(np.uint8)[None, :, None]
    rgba[..., 3] = 255
    return Texture(rgba, "repeat", "repeat", False)


def test_a_supersampled_render_filters_textures_for_the_picture_s_pixel(gl_context):
    """``texture_footprint``: a render at 2x the picture's pixels, box-averaged down to it, shows a
    texture as the picture's own render does (the mip level of the picture's pixel), where the
    plain 2x render reads one level finer. Stripes of 192 texels over ~48 px: minified at both
    sizes (llvmpipe honours the bias only where its own level is already a minification)."""
    import cv2

    scene = planes(unlit_plane(LENS.focus_m, (1, 1, 1), half_size_m=0.1, texture=stripes_texture(192)))
    double = OutputFormat(2 * OUTPUT.width_px, 2 * OUTPUT.height_px, sigma_px=2 * OUTPUT.sigma_px)
    with LayerRenderer(gl_context, scene, OUTPUT, LENS) as r:
        picture, _ = r.render_pinhole(depth=False)
    averaged = {}
    for footprint in (1.0, 2.0):
        with LayerRenderer(gl_context, scene, double, LENS, texture_footprint=footprint) as r:
            image, _ = r.render_pinhole(depth=False)
        averaged[footprint] = cv2.resize(image, (OUTPUT.width_px, OUTPUT.height_px), interpolation=cv2.INTER_AREA)
    inside = (slice(50, 70), slice(70, 90))             # well inside the plane
    assert np.abs(averaged[2.0] - picture)[inside].max() < 1e-4
    assert np.abs(averaged[1.0] - picture)[inside].mean() > 5e-3      # the finer level's stripes
    with pytest.raises(InvalidParameterError, match="texture_footprint"):
        LayerRenderer(gl_context, scene, OUTPUT, LENS, texture_footprint=1 / 128)


def test_the_data_texture_footprint_leaves_colour_textures_as_they_were(gl_context):
    """``data_texture_footprint`` reaches the metallic-roughness and normal textures only (their
    effect on a rough-striped plane: tests/shoot/test_fidelity.py): a base-colour texture (linear
    in the light, which its mip levels average exactly) renders bit for bit as without it."""
    scene = planes(unlit_plane(LENS.focus_m, (1, 1, 1), half_size_m=0.1, texture=stripes_texture(192)))
    renders = []
    for arguments in ({}, {"data_texture_footprint": 1 / 16}):
        with LayerRenderer(gl_context, scene, OUTPUT, LENS, **arguments) as r:
            renders.append(r.render_pinhole(depth=False)[0])
    assert np.array_equal(renders[0], renders[1])
    with pytest.raises(InvalidParameterError, match="data_texture_footprint"):
        LayerRenderer(gl_context, scene, OUTPUT, LENS, data_texture_footprint=1 / 128)


def test_margin_widens_the_view_at_the_same_pixel_size(gl_context, plan):
    rng = np.random.default_rng(1)
    texture = Texture(np.concatenate([rng.integers(0, 256, (32, 32, 3), dtype=np.uint8),
                                      np.full((32, 32, 1), 255, np.uint8)], axis=2), nearest=True)
    scene = planes(unlit_plane(1.6, (1, 1, 1), half_size_m=0.4, texture=texture))
    layer = next(layer for layer in plan.layers if layer.front_mm < 1600 < layer.back_mm)
    pad_x, pad_y = margin_padding_px(OUTPUT, 0.1)
    assert (pad_x, pad_y) == (8, 6)
    with LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=0) as r:
        base, _ = r.render_layer(plan, layer, BACKGROUNDS, encode=False)
        wide, _ = r.render_layer(plan, layer, BACKGROUNDS, encode=False, margin=0.1)
        assert r.image_size(0.1) == (176, 132)
    assert wide.shape == (132, 176, 3)
    crop = wide[pad_y:pad_y + 120, pad_x:pad_x + 160]
    assert np.abs(crop - base).max() < 1e-6
    with pytest.raises(InvalidParameterError):
        margin_padding_px(OUTPUT, -0.1)


def test_emissive_and_unlit_show_their_colour_exactly(gl_context):
    glow = Material(base_colour=(0, 0, 0, 1), emissive=(0.7, 0.2, 0.05), roughness=0.5)
    scene = Scene.from_meshes([quad_part((0, 0, -2.0), 5, 5, material=glow)],
                              lights=[Light("directional", intensity=3.0)], ambient_linear=(0, 0, 0), name="glow")
    with LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=0) as r:
        rgb, _ = r.render_pinhole(depth=False)
    # Black base: only the dielectric specular 0.04-reflection of the light adds; away from the
    # highlight's peak it is the emissive colour plus that small term (metallic 0).
    assert np.all(rgb >= np.float32((0.7, 0.2, 0.05)) - 1e-6)
    glow_unlit = Material(base_colour=(0, 0, 0, 1), emissive=(0.7, 0.2, 0.05), unlit=True)
    scene = Scene.from_meshes([quad_part((0, 0, -2.0), 5, 5, material=glow_unlit)],
                              lights=[Light("directional", intensity=3.0)], name="glow")
    with LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=0) as r:
        rgb, _ = r.render_pinhole(depth=False)
    np.testing.assert_allclose(rgb, np.broadcast_to((0.7, 0.2, 0.05), rgb.shape), atol=1e-6)


def test_bad_arguments_are_refused(gl_context, plan):
    scene = planes(unlit_plane(2.0, SURFACE))
    other = plan_layers(VirtualLens(35.0, 1.4, 1.45, 23.7), OUTPUT, Rig(), near_m=1.0)
    with LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=0) as r:
        with pytest.raises(InvalidParameterError, match="lens"):
            r.render_layer(other, other.layers[0])
        with pytest.raises(InvalidParameterError, match="backgrounds"):
            r.render_layer(plan, plan.layers[0], ((0, 0, 0),))
        with pytest.raises(InvalidParameterError, match="backgrounds"):
            r.render_layer(plan, plan.layers[0], ((0, 0, 0), (0, float("nan"), 0)))
    with pytest.raises(InvalidParameterError, match="msaa"):
        LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=3)
    with pytest.raises(InvalidParameterError, match="transfer"):
        LayerRenderer(gl_context, scene, OUTPUT, LENS, transfer="linear")
    r.release()   # safe twice


@pytest.mark.parametrize("msaa, bands", [(0, 1), (4, 1), (4, 3)])
def test_frames_for_the_display_carry_linear_renders_only_when_light_exceeds_white(gl_context, plan, msaa, bands):
    # One unlit plane inside a middle layer; its colour scaled past the display's white in one
    # channel makes the layer need its linear renders (highlight brackets), not otherwise.
    layer = plan.layers[len(plan.layers) // 2]
    depth = layer_depth_m(plan, layer.index)
    for colour, bright in ((SURFACE, False), ((1.6, 0.4, 0.1), True)):
        scene = planes(unlit_plane(depth, colour, half_size_m=0.05))
        with LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=msaa, bands=bands) as r:
            frames, linear = r.render_layer_for_display(plan, layer, BACKGROUNDS, over_white=1.0 + 0.5 / 255,
                                                        dither=1.0)
            encoded = r.render_layer(plan, layer, BACKGROUNDS, dither=1.0)
            exact = r.render_layer(plan, layer, BACKGROUNDS, encode=False)
        for got, want in zip(frames, encoded):      # the same 8-bit frames as render_layer's
            np.testing.assert_array_equal(got, want)
        if bright:
            assert linear is not None and max(float(x.max()) for x in linear) > 1.5
            for got, want in zip(linear, exact):
                np.testing.assert_array_equal(got, want)
        else:
            assert linear is None and max(float(x.max()) for x in exact) <= 1.0
    with LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=0) as r:
        with pytest.raises(InvalidParameterError, match="over_white"):
            r.render_layer_for_display(plan, layer, BACKGROUNDS, over_white=float("nan"))


def test_frames_again_at_a_gain_are_the_layer_rendered_at_that_gain(gl_context, plan):
    layer = plan.layers[len(plan.layers) // 2]
    scene = planes(unlit_plane(layer_depth_m(plan, layer.index), (1.6, 0.4, 0.1), half_size_m=0.05))
    with LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=4) as r:
        with pytest.raises(InvalidParameterError, match="no layer"):
            r.frames_again_at_gain(0.5)
        r.render_layer_for_display(plan, layer, BACKGROUNDS, over_white=1.0 + 0.5 / 255, dither=1.0)
        again = r.frames_again_at_gain(0.6, dither=1.0)
        with pytest.raises(InvalidParameterError, match="gain"):
            r.frames_again_at_gain(float("inf"))
        expected = r.render_layer(plan, layer, BACKGROUNDS, gain=0.6, dither=1.0)
        with pytest.raises(InvalidParameterError, match="no layer"):
            r.frames_again_at_gain(0.6)      # another render overwrote the kept light
    for got, want in zip(again, expected):
        np.testing.assert_array_equal(got, want)
    assert max(int(f.max()) for f in again) < 255      # 1.6 × 0.6 < 1: within white now


@pytest.mark.parametrize("msaa, bands", [(0, 1), (4, 3)])
def test_a_layer_s_mean_over_pixel_offsets_is_summed_on_the_gpu_as_the_cpu_would(gl_context, plan, msaa, bands):
    """``render_layer_mean`` (a jittered digital layer's views, averaged in the render target) is
    the mean of ``render_layer``'s linear pairs at each offset, with a fill mask and bands: a
    textured plane's edge, whose pixels differ from offset to offset."""
    layer = plan.layers[len(plan.layers) // 2]
    depth = layer_depth_m(plan, layer.index)
    checker = (np.indices((16, 16)).sum(axis=0) % 2 * 255).astype(np.uint8)
    texture = Texture(np.dstack([checker, checker, checker, np.full_like(checker, 255)]))
    scene = planes(unlit_plane(depth, SURFACE, half_size_m=0.03, x_m=0.004, texture=texture),
                   unlit_plane(layer_depth_m(plan, layer.index - 0.7), (0.2, 0.6, 0.9), half_size_m=0.02))
    offsets = [(0.3, -0.2), (-0.4, 0.1), (0.05, 0.45)]
    fill = np.zeros((OUTPUT.height_px, OUTPUT.width_px), bool)
    fill[30:70, 40:100] = True
    with LayerRenderer(gl_context, scene, OUTPUT, LENS, msaa=msaa, bands=bands) as r:
        kwargs = dict(fill_mask=fill, gain=0.7)
        views = [r.render_layer(plan, layer, BACKGROUNDS, encode=False, pixel_offset=o, **kwargs) for o in offsets]
        mean = r.render_layer_mean(plan, layer, BACKGROUNDS, offsets, **kwargs)
        # Box-averaged 2x as each band is read (a supersampled digital layer's output pixels).
        reduced = r.render_layer_mean(plan, layer, BACKGROUNDS, offsets, reduce=2, **kwargs)
        with pytest.raises(InvalidParameterError, match="pixel_offsets"):
            r.render_layer_mean(plan, layer, BACKGROUNDS, [])
        with pytest.raises(InvalidParameterError, match="multiples of 7"):
            r.render_layer_mean(plan, layer, BACKGROUNDS, offsets, reduce=7)
    h, w = OUTPUT.height_px, OUTPUT.width_px
    for k in range(2):
        want = sum(v[k] for v in views) / len(views)
        assert float(np.abs(views[0][k] - views[1][k]).max()) > 0.1      # the offsets move the edge
        np.testing.assert_allclose(mean[k], want, rtol=0, atol=1e-5)
        np.testing.assert_allclose(reduced[k], want.reshape(h // 2, 2, w // 2, 2, 3).mean(axis=(1, 3)), rtol=0, atol=1e-5)


def test_a_jittered_mean_skips_the_bands_without_the_layer_s_geometry_and_is_the_same_pair(gl_context, plan):
    """A small plane of the layer's range in the middle rows, a nearer plane (the layer in front's)
    and a farther one (beyond the layer's transitive range) over the whole picture: of 6 bands, those the small plane's rows do not reach
    are not drawn (checked: fewer draws), and the pair is the one drawn band by band, over
    backgrounds and a gain; the layer in front, whose range holds the big near plane, has geometry
    in every band."""
    layer = plan.layers[len(plan.layers) // 2]
    scene = planes(unlit_plane(layer_depth_m(plan, layer.index), SURFACE, half_size_m=0.004, x_m=0.003),
                   unlit_plane(layer_depth_m(plan, layer.index - 1), (0.2, 0.6, 0.9), half_size_m=5.0, name="near"),
                   unlit_plane(layer_depth_m(plan, layer.index + 1.5), (0.9, 0.6, 0.2), half_size_m=50.0, name="far"))
    offsets = [(0.3, -0.2), (-0.4, 0.1), (0.05, 0.45)]
    pairs, draws = [], []
    for skip in (True, False):
        with LayerRenderer(gl_context, scene, OUTPUT, LENS, bands=6, skip_empty_bands=skip) as r:
            counted = []
            original = r._draw
            r._draw = lambda **kwargs: (counted.append(1), original(**kwargs))[1]
            pairs.append(r.render_layer_mean(plan, layer, BACKGROUNDS, offsets, gain=0.7))
            draws.append(len(counted))
            bands = r._bands(r.image_size())
            front = plan.layers[plan.layers.index(layer) - 1]
            drawn = r._bands_with_geometry(bands, OUTPUT.height_px,
                                           *r._clip_planes(0, front.front_mm, r.layer_uniforms(plan, front), None))
    assert len(bands) >= 4 and 0 < draws[0] < draws[1] == len(bands) * len(offsets)
    assert all(drawn)
    for k in range(2):
        np.testing.assert_array_equal(pairs[0][k], pairs[1][k])


def test_clipping_a_layer_at_its_transitive_end_changes_nothing_but_rounding(gl_context):
    """Eq 6 gives everything beyond a layer's transitive end α = 0 and it can hide only what lies
    still farther, so clipping it away (the renderer's default, to spare the shading) leaves the
    layer as drawn without the clip: a floor and a sphere crossing every seam of a bundled scene,
    each layer over two backgrounds, multisampled as in a shot."""
    from app.render.scene import load_scene

    scene = load_scene("room-spheres")
    lens = VirtualLens(50.0, 1.8, scene.focus_m, 23.7)
    output = OutputFormat(240, 160, sigma_px=1.0)
    plan = plan_layers(lens, output, Rig(), near_m=0.5, far_m=40.0)
    assert len(plan.layers) >= 5
    clipped = LayerRenderer(gl_context, scene, output, lens)
    drawn = LayerRenderer(gl_context, scene, output, lens, clip_beyond_layer=False)
    try:
        shown = 0
        for layer in plan.layers:
            for a, b in zip(clipped.render_layer(plan, layer, BACKGROUNDS, encode=False),
                            drawn.render_layer(plan, layer, BACKGROUNDS, encode=False)):
                # A pixel the clip edge crosses is shaded once for its covered samples either way:
                # a sample's worth of α near 0 can differ there (measured: one value in 115 200).
                np.testing.assert_allclose(a, b, atol=2e-2)
                assert np.abs(a - b).mean() < 1e-5
            shown += int(np.abs(a - np.asarray(BACKGROUNDS[1], np.float32)).max() > 0.05)
        assert shown >= 4             # the layers hold something: the comparison is not of empty frames
    finally:
        clipped.release()
        drawn.release()


def test_depth_pass_keeps_the_alpha_cutoff_and_the_facing_pass_the_sides(gl_context):
    """The depth and facing passes run a program without the shading: a masked material's texture
    is still read for its cutoff (a cut surface shows what is behind it), an opaque textured one
    is drawn whatever its texture, and the facing pass tells the side the eye sees."""
    rgba = np.zeros((4, 4, 4), np.uint8)
    rgba[..., :3], rgba[..., 3] = 255, 100                  # alpha 100/255 ≈ 0.39 everywhere
    texture = Texture(rgba, "repeat", "repeat", True, 0)
    back = unlit_plane(3.0, SKY, name="back")
    for cutoff, expected_m in ((0.5, 3.0), (0.3, 2.0), (None, 2.0)):
        front = quad_part((0.0, 0.0, -2.0), 5.0, 5.0, name="front",
                          material=Material(base_colour=(1, 1, 1, 1), unlit=True, alpha_cutoff=cutoff,
                                            base_texture=texture))
        with LayerRenderer(gl_context, planes(front, back), OUTPUT, LENS) as r:
            depth = r.render_depth()
            facing = r._pinhole_outside_of(0.0)
        assert depth[60, 80] == pytest.approx(expected_m * 1000.0, rel=1e-4)
        assert facing[60, 80] == (1 if expected_m == 2.0 else 2)      # 1 + the draw's index, facing the eye
