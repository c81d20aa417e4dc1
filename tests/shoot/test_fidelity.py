"""Issue 12's seams and digital layers on synthetic cases with known answers.

- Thin bars straddling eq 6's default seam (in its transitive range) in front of a far wall: an
  ideal layered render (the renderer's exact layers, a disc blur per layer, eq 22 blending; no
  camera) against the thin-lens accumulation reference, with eq 6's seams and with scene-aware
  ones. Eq 6 draws the bars twice (too opaque); the clean cut does not.
- Slanted leaves crossing a seam over its whole tolerance: a clean cut (the seam fill closing its
  crack) against eq 6's dissolve kept there, against the reference.
- The digital layer's per-pixel blur against a plain disc blur (constant radius) and against
  eq 3 for a plane at a known depth.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from app.colour import linear_to_srgb8
from app.errors import InvalidParameterError
from app.optics import OutputFormat, Rig, VirtualLens, distance_of_layer_mm, plan_layers
from app.render.reference import render_reference
from app.render.scene import Material, Scene, quad_part
from tests.render.test_layers import stripes_texture
from tests.shoot.layer_exact import ideal_layered
from app.shoot.fidelity import (DIGITAL_SUPERSAMPLE, FidelityOptions, blur_by_own_coc, digital_layer, digital_renderer,
                                SUPERSAMPLED_FROM_COC_PX, coc_radius_px, disc_kernel, display_texture_filter,
                                pinhole_interior, plan_for_scene)

LENS = VirtualLens(50.0, 1.8, 1.45, 23.7)
OUTPUT = OutputFormat(160, 120, sigma_px=2.0, ldot=0.25)


def psnr8(a, b):
    d = linear_to_srgb8(a).astype(float) - linear_to_srgb8(b).astype(float)
    return 10 * math.log10(255 ** 2 / np.mean(d ** 2))


def bars_scene(bar_layer: float, wall_layer: float, sigma_mm: float):
    optics = dict(focal_mm=LENS.focal_mm, aperture_mm=LENS.aperture_mm, focus_mm=LENS.focus_mm, sigma_mm=sigma_mm)
    bar_m = float(distance_of_layer_mm(bar_layer, **optics)) / 1000.0
    wall_m = float(distance_of_layer_mm(wall_layer, **optics)) / 1000.0
    bar = Material(base_colour=(0.9, 0.85, 0.8, 1.0), unlit=True)
    wall = Material(base_colour=(0.05, 0.08, 0.12, 1.0), unlit=True)
    parts = [quad_part((x, 0.0, -bar_m), 0.002, 0.5, material=bar) for x in np.linspace(-0.12, 0.12, 7)]
    parts.append(quad_part((0.0, 0.0, -wall_m), 20.0, 20.0, material=wall))
    return Scene.from_meshes(parts, name="thin bars")


SEAM_OUTPUT = OutputFormat(240, 160, sigma_px=1.0, ldot=0.25)   # σ 1 px: blur steps fine enough to see the seam


def test_thin_bars_at_a_default_seam_come_out_right_with_scene_aware_seams(gl_context):
    eq6 = plan_layers(LENS, SEAM_OUTPUT, Rig(), near_m=1.0)
    # Bars one pixel wide in layer 2's transitive range [2.5, 2.75) (drawn in layers 2 and 3 by
    # eq 6), before a wall at layer 4.2.
    scene = bars_scene(2.56, 4.2, eq6.sigma_mm)
    reference = render_reference(gl_context, scene, LENS, SEAM_OUTPUT, samples=128)
    # Eq 6 as the paper has it (surface_join would make every seam a clean cut too).
    plain = plan_for_scene(scene, LENS, SEAM_OUTPUT, Rig(), FidelityOptions(scene_seams=False, surface_join=False),
                           near_m=1.0, far_m=math.inf, ctx=gl_context)
    aware = plan_for_scene(scene, LENS, SEAM_OUTPUT, Rig(), FidelityOptions(), near_m=1.0, far_m=math.inf,
                           ctx=gl_context)
    seam = next(layer for layer in aware.layers if layer.index == 2)
    assert seam.dissolve_layers == 0.0 and "clean cut" in seam.seam_reason
    before = psnr8(ideal_layered(gl_context, scene, plain, LENS), reference)
    after = psnr8(ideal_layered(gl_context, scene, aware, LENS), reference)
    # Measured 30.6 -> 37.8 dB.
    assert after > before + 4.0, (before, after)


def test_blur_by_own_coc_is_a_disc_blur_where_the_radius_is_constant():
    rng = np.random.default_rng(1)
    colour = rng.uniform(size=(40, 50, 3)).astype(np.float32)
    alpha = np.ones((40, 50), np.float32)
    for radius in (0.5, 1.5):
        blurred, blurred_alpha = blur_by_own_coc(colour, alpha, np.full((40, 50), radius, np.float32))
        expected = cv2.filter2D(colour, -1, disc_kernel(radius), borderType=cv2.BORDER_REPLICATE)
        assert np.allclose(blurred, expected, atol=1e-5)
        assert np.allclose(blurred_alpha, 1.0, atol=1e-5)
    # Half-way radii interpolate between the two neighbouring discs.
    mid, _ = blur_by_own_coc(colour, alpha, np.full((40, 50), 0.75, np.float32))
    a = cv2.filter2D(colour, -1, disc_kernel(0.5), borderType=cv2.BORDER_REPLICATE)
    b = cv2.filter2D(colour, -1, disc_kernel(1.0), borderType=cv2.BORDER_REPLICATE)
    assert np.allclose(mid, 0.5 * (a + b), atol=1e-5)


def test_blur_by_own_coc_mixes_the_two_disc_blurs_around_each_pixel_s_radius():
    """Each pixel is the linear mix of the disc blurs at the two levels of the stack around its
    radius (every DIGITAL_BLUR_STEP_PX), computed here pixel by pixel from the stack; a pixel
    without content takes the largest radius around it."""
    from app.shoot.fidelity import DIGITAL_BLUR_STEP_PX

    rng = np.random.default_rng(3)
    colour = rng.random((40, 50, 3), dtype=np.float32)
    alpha = rng.random((40, 50), dtype=np.float32)
    radius = (rng.random((40, 50)) * 1.9).astype(np.float32)
    radius[5, 7] = np.nan
    got_colour, got_alpha = blur_by_own_coc(colour, alpha, radius)
    pair = np.dstack([colour, alpha[..., None]])
    top = int(np.ceil(np.nanmax(radius) / DIGITAL_BLUR_STEP_PX))
    stack = [pair] + [cv2.filter2D(pair, -1, disc_kernel(n * DIGITAL_BLUR_STEP_PX), borderType=cv2.BORDER_REPLICATE)
                      for n in range(1, top + 1)]
    filled = radius.copy()
    reach = int(np.ceil(np.nanmax(radius))) + 1
    filled[5, 7] = np.nanmax(radius[5 - reach:6 + reach, 7 - reach:8 + reach])     # the largest within its reach
    for y in range(40):
        for x in range(50):
            position = min(filled[y, x] / DIGITAL_BLUR_STEP_PX, top)
            n = min(int(np.floor(position)), top - 1)
            t = position - n
            want = (1 - t) * stack[n][y, x] + t * stack[n + 1][y, x]
            assert np.allclose(got_colour[y, x], want[:3], atol=2e-6) and abs(got_alpha[y, x] - want[3]) < 2e-6


def test_disc_kernel_is_normalised_with_the_disc_s_area():
    for radius in (2.0, 4.3, 7.5):
        k = disc_kernel(radius)
        assert k.sum() == pytest.approx(1.0, abs=1e-6)
        # An inside pixel weighs 1 / (the disc's area in pixels).
        assert 1.0 / k.max() == pytest.approx(math.pi * radius ** 2, rel=0.03)


def test_a_digital_layer_of_a_plane_has_its_colour_coverage_and_blur(gl_context):
    plan = plan_layers(LENS, OUTPUT, Rig(), near_m=1.2, far_m=4.0, digital_coc_px=1.0)
    layer = next(layer for layer in plan.layers if layer.index == 0)
    assert layer.digital
    # A half-plane edge at x = 0 exactly at the focus distance: no blur, a straight sharp edge.
    colour_in = (0.6, 0.3, 0.1)
    plane = quad_part((-5.0, 0.0, -LENS.focus_m), 5.0, 5.0, material=Material(base_colour=(*colour_in, 1), unlit=True))
    scene = Scene.from_meshes([plane], name="edge")
    with digital_renderer(gl_context, scene, OUTPUT, LENS) as renderer:
        colour, alpha = digital_layer(renderer, plan, layer)
    assert colour.shape == (OUTPUT.height_px, OUTPUT.width_px, 3)
    left, right = slice(0, OUTPUT.width_px // 2 - 2), slice(OUTPUT.width_px // 2 + 2, None)
    assert np.allclose(alpha[:, left], 1.0, atol=1e-4) and np.allclose(alpha[:, right], 0.0, atol=1e-4)
    assert np.allclose(colour[:, left], colour_in, atol=1e-4)
    # The edge column is split exactly in half (the edge runs through its pixel boundary... at the
    # centre of the 2x-supersampled pair): coverage 0 or 1 on either side of x = W/2.
    assert DIGITAL_SUPERSAMPLE >= 1
    assert alpha[:, OUTPUT.width_px // 2 - 1].mean() == pytest.approx(1.0, abs=0.02)
    assert alpha[:, OUTPUT.width_px // 2].mean() == pytest.approx(0.0, abs=0.02)


def test_a_digital_layer_shows_textures_as_the_renderer_does_at_the_picture_s_size(gl_context):
    """``digital_texture_filter``: the digital layer's supersampled render filters a texture for
    the output's pixel, so an in-focus textured plane comes out as the pin-hole render at the
    output's size shows it; without it, one mip level finer (fence's crate: 28.6 → 37.2 dB)."""
    from app.render.layers import LayerRenderer

    plan = plan_layers(LENS, OUTPUT, Rig(), near_m=1.2, far_m=4.0, digital_coc_px=1.0)
    layer = next(layer for layer in plan.layers if layer.index == 0)
    plane = quad_part((0.0, 0.0, -LENS.focus_m), 0.1, 0.1, material=Material(    # 4 texels an output px
        base_colour=(1, 1, 1, 1), unlit=True, base_texture=stripes_texture(192)))
    scene = Scene.from_meshes([plane], name="stripes")
    with LayerRenderer(gl_context, scene, OUTPUT, LENS) as renderer:
        picture, _ = renderer.render_pinhole(depth=False)
    inside = (slice(50, 70), slice(70, 90))
    errors = {}
    for on in (True, False):
        with digital_renderer(gl_context, scene, OUTPUT, LENS, output_texture_filter=on) as renderer:
            colour, alpha = digital_layer(renderer, plan, layer)
        assert np.allclose(alpha[inside], 1.0, atol=1e-4)
        errors[on] = np.abs(colour - picture)[inside].mean()
    assert errors[True] < 1e-4 < 5e-3 < errors[False]


def test_a_jittered_digital_layer_shows_shading_detail_under_a_pixel_as_its_area_mean(gl_context):
    """``digital_jitter_views``: an in-focus metal plane whose roughness alternates 0.3 / 0.9 in
    stripes under a pixel wide, lit from the lens. Against the plane rendered at 32 × the pixels
    (isotropic filtering) and area-averaged, computed apart from the digital path: the mean of 32
    jittered views has the highlight's light to 1 % (measured 0.04 %) and its pixels within 6 %
    RMS (measured 4.0 %, the layer's own-COC blur included), where the single supersampled render
    is 14 % too dark and 33 % RMS off: its mip levels average the roughness, then shade."""
    from app.render.layers import LayerRenderer
    from tests.render.test_reference import rough_stripes_scene

    lens, output = VirtualLens(50.0, 1.8, 3.0, 23.7), OutputFormat(64, 48, sigma_px=2.0, ldot=0.25)
    plan = plan_layers(lens, output, Rig(), near_m=2.5, far_m=4.0, digital_coc_px=1.0)
    layer = next(layer for layer in plan.layers if layer.index == 0)
    assert layer.digital
    scene = rough_stripes_scene(lens, output)
    fine = OutputFormat(64 * 32, 48 * 32)
    with LayerRenderer(gl_context, scene, fine, lens, anisotropic=False) as renderer:
        truth = renderer.render_pinhole(depth=False)[0]
    truth = cv2.resize(truth, (64, 48), interpolation=cv2.INTER_AREA)[4:44, 4:60]
    colours = {}
    for views in (1, 32):
        with digital_renderer(gl_context, scene, output, lens, jittered=views > 1) as renderer:
            colour, alpha = digital_layer(renderer, plan, layer, views=views)
        assert np.allclose(alpha[4:44, 4:60], 1.0, atol=1e-4)
        colours[views] = colour[4:44, 4:60]

    def rms_relative(image):
        return float(np.sqrt(np.mean((image - truth) ** 2)) / truth.mean())

    assert truth.max() > 10.0
    assert rms_relative(colours[32]) < 0.06
    assert rms_relative(colours[1]) > 0.2
    assert abs(float(colours[32].mean() / truth.mean()) - 1.0) < 0.01
    assert float(colours[1].mean() / truth.mean()) < 0.9
    with pytest.raises(InvalidParameterError):
        FidelityOptions(digital_jitter_views=65)
    assert FidelityOptions.from_overrides(["digital_jitter_views=0"]).digital_jitter_views == 0


def test_display_frames_with_fine_textures_carry_the_shading_s_area_mean_into_the_blur(gl_context):
    """``display_fine_textures``: a metal plane whose roughness alternates 0.3 / 0.9 in stripes one
    texel wide, 4.37 texels to a display pixel (2 display pixels to an output pixel), lit from the
    lens. Against the plane rendered at 16 × the display's pixels (isotropic) and area-averaged,
    computed apart from the option: the display's render with fine textures has the mean light
    to 3 % (measured 0.3 %) and, both blurred by a disc of 1.5 output px (the least blur of a
    photographed layer is a pixel), its pixels within 25 % RMS of the mean (measured 17 %);
    filtered for the display's pixel, its mip levels average the roughness before shading: 24 %
    too dark, 40 % RMS."""
    from app.render.layers import LayerRenderer, pixel_focal_length_px
    from app.render.scene import Light, Texture

    plane_m, k = 3.0, 2
    lens, output = VirtualLens(50.0, 22.0, plane_m, 23.7), OutputFormat(48, 32)
    display = OutputFormat(output.width_px * k, output.height_px * k)
    mr = np.zeros((64, 1024, 4), np.uint8)
    mr[..., 1] = round(0.3 * 255)
    mr[:, 1::2, 1] = round(0.9 * 255)
    mr[..., 2:] = 255                                   # metallic, opaque
    half_m = 1024 / (4.37 * k) / pixel_focal_length_px(lens, display) * plane_m / 2
    plane = quad_part((0.0, 0.0, -plane_m), half_m, half_m, material=Material(
        metallic=1.0, roughness=1.0, metallic_roughness_texture=Texture(mr, "clamp", "clamp")))
    scene = Scene.from_meshes([plane], lights=[Light("point", intensity=20.0)], ambient_linear=(0, 0, 0),
                              environment="uniform", name="rough stripes")
    fine = OutputFormat(display.width_px * 16, display.height_px * 16)
    with LayerRenderer(gl_context, scene, fine, lens, anisotropic=False) as renderer:
        truth = renderer.render_pinhole(depth=False)[0]

    def at_output(image):
        return cv2.resize(image, (output.width_px, output.height_px), interpolation=cv2.INTER_AREA)

    def blurred(image):
        return cv2.filter2D(image, -1, disc_kernel(1.5))

    truth = at_output(truth)
    inner = np.s_[3:-3, 3:-3]
    found = {}
    for on in (True, False):
        arguments = display_texture_filter(FidelityOptions(display_fine_textures=on), k, 1.5)
        with LayerRenderer(gl_context, scene, display, lens, **arguments) as renderer:
            image = at_output(renderer.render_pinhole(depth=False)[0])
        found[on] = (float(image[inner].mean() / truth[inner].mean()),
                     float(np.sqrt(np.mean((blurred(image) - blurred(truth))[inner] ** 2)) / truth[inner].mean()))
    assert truth.max() > 5.0
    assert abs(found[True][0] - 1.0) < 0.03 and found[True][1] < 0.25
    assert found[False][0] < 0.9 and found[False][1] > 0.3
    # The footprint is the reference's in output pixels (1/32), in the display's; the renderer's finest at most.
    assert display_texture_filter(FidelityOptions(), 2.0, 1.0) == {"data_texture_footprint": 1 / 16}
    assert display_texture_filter(FidelityOptions(), 0.25, 1.0)["data_texture_footprint"] == 1 / 64
    assert display_texture_filter(FidelityOptions.off(), 2.0, 1.0) == {}
    # A photographed layer under a pixel of blur would alias what it reads finely: not there.
    assert display_texture_filter(FidelityOptions(), 2.0, 0.9) == {}


def test_a_shot_s_display_frames_are_rendered_with_fine_textures_where_asked(gl_context, monkeypatch):
    """The shot's display renderer takes :func:`display_texture_filter` for its display pixels
    per output pixel (the data textures' footprint); with the option off, none.
    The renderers are the real ones, observed as they are made."""
    import app.render.layers
    from app.render.scene import load_scene
    from app.shoot.session import ShotRequest, ShotSession
    from app.shoot.station import open_virtual_station

    made = []

    class Observed(app.render.layers.LayerRenderer):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(app.render.layers, "LayerRenderer", Observed)
    scene = load_scene("room-spheres")
    lens = VirtualLens(50.0, 1.8, scene.focus_m, 23.7)
    output = OutputFormat(width_px=240, height_px=160)
    rig = Rig(screen_width_px=480, screen_height_px=270, screen_pitch_mm=4 * 0.258)
    for on in (True, False):
        made.clear()
        with open_virtual_station("ideal", rig=rig, sensor_px=(600, 400)) as station:
            session = ShotSession(station, ShotRequest(scene=scene, lens=lens, output=output,
                                                       fidelity=FidelityOptions(display_fine_textures=on)),
                                  gl_context=gl_context)
            result = session.run()
        assert result.record["fidelity"]["display_fine_textures"] is on
        display = [r for r in made if r.half_float_light]      # the display frames' renderer (half floats by default)
        assert len(display) == 1
        k = display[0].output.width_px / output.width_px
        assert display[0].anisotropic and display[0].texture_footprint == 1.0      # colour textures as ever
        assert display[0].data_texture_footprint == (pytest.approx(k / 32) if on else None)
        assert min(abs(layer.coc_px) for layer in session.plan.layers if not layer.digital) >= 1.0


def test_a_digital_layer_takes_the_pin_hole_colour_inside_its_surfaces(gl_context):
    """``digital_pinhole_interior``: where the texture filter cannot match the picture's own
    render (stripes of 64 texels over ~48 px: minified at the output's size, magnified at twice
    it, where llvmpipe ignores the bias), the layer's colour inside an in-focus plane is the
    pin-hole render's exactly; the plane's rim keeps the supersampled render's coverage and colour,
    and so does a plane whose COC radius is past SUPERSAMPLED_FROM_COC_PX (the mix's end)."""
    from app.render.layers import LayerRenderer

    plan = plan_layers(LENS, OUTPUT, Rig(), near_m=1.2, far_m=4.0, digital_coc_px=1.0)
    layer = next(layer for layer in plan.layers if layer.index == 0)
    candidates = np.linspace(LENS.focus_mm, layer.back_mm, 400)
    blurred_mm = float(candidates[np.argmax(coc_radius_px(plan, candidates) > SUPERSAMPLED_FROM_COC_PX + 0.1)])
    assert blurred_mm < layer.back_mm
    for depth_mm, pinhole_inside in ((LENS.focus_mm, True), (blurred_mm, False)):
        plane = quad_part((0.0, 0.0, -depth_mm / 1000.0), 0.1 * depth_mm / LENS.focus_mm, 0.1 * depth_mm / LENS.focus_mm,
                          material=Material(base_colour=(1, 1, 1, 1), unlit=True, base_texture=stripes_texture(64)))
        scene = Scene.from_meshes([plane], name="stripes")
        with LayerRenderer(gl_context, scene, OUTPUT, LENS) as renderer:
            picture = renderer.render_pinhole(depth=True)
        with digital_renderer(gl_context, scene, OUTPUT, LENS) as renderer:
            plain, plain_alpha = digital_layer(renderer, plan, layer)
            colour, alpha = digital_layer(renderer, plan, layer, picture=picture)
        np.testing.assert_array_equal(alpha, plain_alpha)
        inside = pinhole_interior(picture[1], layer, alpha)
        assert 1000 < inside.sum() < np.isfinite(picture[1]).sum()       # the plane less its rim
        np.testing.assert_array_equal(colour[~inside], plain[~inside])  # the rim and beyond: as rendered
        if pinhole_inside:
            np.testing.assert_array_equal(colour[inside], picture[0][inside])
            assert np.abs(plain - picture[0])[inside].mean() > 5e-3     # the finer level's stripes
        else:
            np.testing.assert_array_equal(colour[inside], plain[inside])


def test_the_pin_hole_interior_is_the_layer_s_own_range_away_from_other_layers():
    """A synthetic depth map: a square of the layer's range inside a farther surface, one pixel
    of a nearer surface in it. The interior is the square less its rim and the nearer pixel's
    3 × 3, and only where the layer's coverage is whole."""
    from types import SimpleNamespace

    layer = SimpleNamespace(front_mm=1000.0, back_mm=2000.0)
    depth = np.full((20, 20), 5000.0, np.float32)
    depth[5:15, 5:15] = 1500.0
    depth[9, 9] = 800.0
    alpha = np.ones((20, 20), np.float32)
    alpha[12, 12] = 0.5
    inside = pinhole_interior(depth, layer, alpha)
    expected = np.zeros((20, 20), bool)
    expected[6:14, 6:14] = True
    expected[8:11, 8:11] = False
    expected[12, 12] = False
    np.testing.assert_array_equal(inside, expected)


def test_the_configuration_s_defaults_are_the_options_defaults():
    from app.config import defaults

    assert FidelityOptions(**defaults()["fidelity"]) == FidelityOptions()


def test_surfaces_are_joined_by_default_only_where_the_layers_are_finer_than_half_the_papers_sigma():
    """``surface_join_below_sigma_px``: σ scaled to a picture 1203 px wide (the paper's σ is 5 px
    there), so that pictures of one plan at two sizes decide alike; ``surface_join`` joins at any
    σ, and 0 leaves the fill everywhere else."""
    default = FidelityOptions()
    assert not default.joins_surfaces(OutputFormat(1203, 800, sigma_px=5.0))          # the paper's σ
    assert default.joins_surfaces(OutputFormat(1203, 800, sigma_px=2.5))              # half of it
    assert default.joins_surfaces(OutputFormat(1203, 800, sigma_px=1.25))
    paper_at = {width: 5.0 * width / 1203 for width in (600, 300)}                      # the bench's σ
    assert not default.joins_surfaces(OutputFormat(600, 400, sigma_px=paper_at[600]))
    assert default.joins_surfaces(OutputFormat(600, 400, sigma_px=paper_at[600] / 2))
    assert not default.joins_surfaces(OutputFormat(300, 200, sigma_px=paper_at[300]))
    assert default.joins_surfaces(OutputFormat(300, 200, sigma_px=paper_at[300] / 4))
    assert not default.joins_surfaces(OutputFormat(600, 400, sigma_px=1.3))           # 2.6 px at 1203
    assert FidelityOptions(surface_join=True).joins_surfaces(OutputFormat(1203, 800, sigma_px=5.0))
    assert not FidelityOptions(surface_join_below_sigma_px=0.0).joins_surfaces(OutputFormat(1203, 800, sigma_px=0.5))
    assert not FidelityOptions.off().joins_surfaces(OutputFormat(1203, 800, sigma_px=0.5))
    with pytest.raises(InvalidParameterError, match="surface_join_below_sigma_px"):
        FidelityOptions(surface_join_below_sigma_px=-1.0)


def test_a_whole_shot_with_surface_join_joins_its_crossed_seams(gl_context):
    """``surface_join`` (off by default) through a whole shot on the virtual rig: its crossed seams
    are clean cuts, the compositor adds their slices, and the picture stays that of the shot without
    it to within a few dB at the paper's σ (measured there: -0.21 to +0.21 dB against references)."""
    from app.render.scene import load_scene
    from app.shoot.session import ShotRequest, ShotSession
    from app.shoot.station import open_virtual_station

    scene = load_scene("room-spheres")
    lens = VirtualLens(50.0, 1.8, scene.focus_m, 23.7)
    output = OutputFormat(width_px=240, height_px=160, sigma_px=1.0)
    rig = Rig(screen_width_px=480, screen_height_px=270, screen_pitch_mm=4 * 0.258)
    pictures, plans = [], []
    for join in (False, True):
        with open_virtual_station("ideal", rig=rig, sensor_px=(600, 400)) as station:
            session = ShotSession(station, ShotRequest(scene=scene, lens=lens, output=output,
                                                       fidelity=FidelityOptions(surface_join=join)), gl_context=gl_context)
            result = session.run()
        assert result.record["fidelity"]["surface_join"] is join
        assert result.record["surfaces_joined"] is join          # σ 5 px at 1203 px wide: only on request
        pictures.append(result.image)
        plans.append(session.plan)
    crossed = [layer for layer in plans[1].layers[:-1] if layer.dissolve_layers == 0.0]
    assert crossed and all(layer.dissolve_layers in (None, 0.0) for layer in plans[1].layers)
    assert any(layer.dissolve_layers not in (None, 0.0) for layer in plans[0].layers)     # eq 6's dissolve kept there
    assert not np.array_equal(pictures[0], pictures[1])      # the join took part
    assert cv2.PSNR(pictures[0], pictures[1]) > 30.0


def test_the_plan_a_shot_photographs_is_the_plan_the_cli_shows(gl_context):
    """content_coc weighs each layer's content by the pin-hole image's light: the plan made
    without a shot (``python -m app plan --scene``'s path, which renders that image itself) is the
    one the shot records, content COCs and all, with brackets on (the shot's own pin-hole render)
    and off (the plan renders it)."""
    from app.render.scene import load_scene, resolve_scene
    from app.shoot.session import ShotRequest, ShotSession
    from app.shoot.station import open_virtual_station

    scene = load_scene(resolve_scene("still-life"))
    lens = VirtualLens(50.0, 1.8, scene.focus_m, 23.7)
    output = OutputFormat(180, 120, sigma_px=1.5)
    rig = Rig(screen_width_px=480, screen_height_px=270, screen_pitch_mm=4 * 0.258)
    for options in (FidelityOptions(), FidelityOptions(highlight_brackets=False, digital_pinhole_interior=False)):
        with open_virtual_station("ideal", rig=rig, sensor_px=(480, 320)) as station:
            shown = plan_for_scene(scene, lens, output, station.rig, options, ctx=gl_context)
            assert any(layer.centre_coc_px is not None for layer in shown.layers)   # content COCs in use
            request = ShotRequest(scene=scene, lens=lens, output=output, fidelity=options)
            session = ShotSession(station, request, gl_context=gl_context)
            session.run()
        assert session.plan.to_json() == shown.to_json()


def test_a_bulb_before_a_far_wall_keeps_its_light_with_the_seam_fill(gl_context):
    """Holiday's lights in small: an emissive bulb before a far wall across a seam (layers 4.35
    and 4.8 of 5.02 to infinity), a floor crossing that seam. The bulb and the wall are not one
    surface (their depths differ threefold, though by 0.45 layers only), so the seam fill does not
    repeat the bulb in the layer behind: its light in the layered picture is the same with the
    fill as without, and as the pin-hole image shows it (the blur only spreads it). Counted as one
    surface, the fill drew the bulb again behind itself: measured 2637 against 1496 (+76 %)."""
    from app.render.layers import pixel_focal_length_px

    output = OutputFormat(240, 160, sigma_px=1.0, ldot=0.25)
    sigma_mm = plan_layers(LENS, output, Rig(), near_m=1.0).sigma_mm
    optics = dict(focal_mm=LENS.focal_mm, aperture_mm=LENS.aperture_mm, focus_mm=LENS.focus_mm, sigma_mm=sigma_mm)
    bulb_m, wall_m, floor_near_m, floor_far_m = (float(distance_of_layer_mm(value, **optics)) / 1000.0
                                                 for value in (4.35, 4.8, 3.9, 4.79))
    radiance, wall_light, half = 20.0, 0.05, 0.05
    bulb = Material(base_colour=(0, 0, 0, 1), emissive=(radiance,) * 3, unlit=True)
    wall = Material(base_colour=(wall_light,) * 3 + (1,), unlit=True)
    # A floor receding through the seam (a surface that crosses it everywhere: the seam keeps its
    # place and the seam fill works along the floor's crossing), as holiday's ground does.
    floor = quad_part((0.0, -0.1 * bulb_m, -(floor_near_m + floor_far_m) / 2), 50.0, (floor_far_m - floor_near_m) / 2,
                      material=wall, axes=((1.0, 0.0, 0.0), (0.0, 0.0, -1.0)))
    scene = Scene.from_meshes([quad_part((0.0, 0.0, -bulb_m), half, half, material=bulb), floor,
                               quad_part((0.0, 0.0, -wall_m), 50.0, 50.0, material=wall)], name="bulb")
    plan = plan_for_scene(scene, LENS, output, Rig(), FidelityOptions(), near_m=1.0, far_m=math.inf, ctx=gl_context)
    side_px = 2 * half * pixel_focal_length_px(LENS, output) / bulb_m
    known = 3 * (radiance - wall_light) * side_px ** 2
    from app.render.layers import LayerRenderer

    with LayerRenderer(gl_context, scene, output, LENS) as renderer:
        pinhole, _ = renderer.render_pinhole()
    seen = float((pinhole - wall_light).sum())           # the same light as the layers render it
    assert seen == pytest.approx(known, rel=0.1)
    energies = []
    for fill in (True, False):
        picture = ideal_layered(gl_context, scene, plan, LENS, fill=fill)
        energies.append(float((picture - wall_light).sum()))
    assert energies[0] == pytest.approx(energies[1], rel=0.01)
    assert energies[0] == pytest.approx(seen, rel=0.02)


def leaves_scene(front_layer: float, back_layer: float, wall_layer: float, sigma_mm: float):
    """Small quads tilted in depth (leaves seen at a slant, about 9 px wide at 240 x 160: a little
    over their blurs' reach across the seam) from continuous layer ``front_layer`` (bottom edge)
    to ``back_layer`` (top edge), before a bright wall at ``wall_layer``."""
    optics = dict(focal_mm=LENS.focal_mm, aperture_mm=LENS.aperture_mm, focus_mm=LENS.focus_mm, sigma_mm=sigma_mm)
    near_m, far_m = (float(distance_of_layer_mm(layer, **optics)) / 1000.0 for layer in (front_layer, back_layer))
    wall_m = float(distance_of_layer_mm(wall_layer, **optics)) / 1000.0
    leaf = Material(base_colour=(0.1, 0.35, 0.08, 1.0), unlit=True)
    wall = Material(base_colour=(0.55, 0.6, 0.9, 1.0), unlit=True)
    parts = []
    mid = (near_m + far_m) / 2.0
    half_depth = (far_m - near_m) / 2.0
    for k, x in enumerate(np.linspace(-0.16, 0.16, 5)):
        # Spans the depths along its height: its axes x and (0, height, -depth), normalised.
        ay = np.array([0.0, 0.025 * mid, -half_depth])
        length = float(np.linalg.norm(ay))
        y = (-0.05 if k % 2 else 0.05) * mid
        parts.append(quad_part((x * mid, y, -mid), 0.009 * mid, length, material=leaf,
                               axes=((1.0, 0.0, 0.0), tuple(ay / length))))
    parts.append(quad_part((0.0, 0.0, -wall_m), 20.0, 20.0, material=wall))
    return Scene.from_meshes(parts, name="slanted leaves")


def test_slanted_leaves_crossing_a_seam_everywhere_are_cut_not_dissolved(gl_context):
    """Slanted leaves spanning layers 2.15 to 2.85 cross the seam at 2.5 at every candidate within
    the tolerance (±0.25): the seam stays at 2.5. Eq 6's dissolve there (``seam_dissolve``, the
    default) draws the leaves' range [2.5, 2.75) in both layers, whose blurred copies add up at the
    leaves' silhouettes (a rim too opaque); a clean cut, its crack closed by the seam fill, is
    nearer the thin-lens reference. Small objects crossing a seam: by default it is cut
    (``seam_dissolve_wide_only``; bust's background leaves), a wide surface's keeps the cross-fade
    (room-spheres' walls and spheres). Ideal layers (no camera) against the accumulation
    reference; measured 45.3 (dissolve) -> 47.5 dB (cut)."""
    eq6 = plan_layers(LENS, SEAM_OUTPUT, Rig(), near_m=1.0)
    scene = leaves_scene(2.15, 2.85, 4.2, eq6.sigma_mm)
    reference = render_reference(gl_context, scene, LENS, SEAM_OUTPUT, samples=128)
    # Dissolved as the paper does it at a crossed seam, and the default (the dissolve kept only
    # where the crossing is mostly on wide surfaces: here it is not).
    options = {True: FidelityOptions(seam_dissolve_wide_only=False), False: FidelityOptions()}
    plans = {dissolve: plan_for_scene(scene, LENS, SEAM_OUTPUT, Rig(), options[dissolve], near_m=1.0,
                                      far_m=math.inf, ctx=gl_context) for dissolve in (True, False)}
    seams = {dissolve: next(layer for layer in plan.layers if layer.index == 2) for dissolve, plan in plans.items()}
    assert seams[True].back_layer == seams[False].back_layer == 2.5        # crossed everywhere: eq 6's boundary
    assert seams[True].dissolve_layers == 0.25 and "dissolve kept" in seams[True].seam_reason
    assert seams[False].dissolve_layers == 0.0 and "clean cut" in seams[False].seam_reason
    assert "near silhouettes" in seams[False].seam_reason
    psnr = {dissolve: psnr8(ideal_layered(gl_context, scene, plan, LENS, fill=True, hide=True), reference)
            for dissolve, plan in plans.items()}
    assert psnr[False] > psnr[True] + 1.2, psnr


def test_the_last_digital_layer_lets_the_seam_fill_s_maps_go_before_its_render(gl_context):
    """``last_fill``: the seam fill's maps (the pin-hole depth's layer map and its distances, at
    the digital renderer's twice-the-output size) are let go once the last layer's mask is made,
    not held through its render; the layer is the same either way."""
    from app.shoot.fidelity import SeamFill

    plan = plan_layers(LENS, OUTPUT, Rig(), near_m=1.0, far_m=4.0, digital_coc_px=1.0)
    layer = next(layer for layer in plan.layers if layer.digital and plan.layers.index(layer) > 0)
    scene = bars_scene(float(layer.index) - 0.2, float(layer.index) + 1.6, plan.sigma_mm)
    made = {}
    with digital_renderer(gl_context, scene, OUTPUT, LENS) as renderer:
        for last in (False, True):
            fill = SeamFill(renderer, plan)
            made[last] = digital_layer(renderer, plan, layer, fill=fill, last_fill=last)
            assert (fill._layer_map is None) == last
    for a, b in zip(made[False], made[True]):
        np.testing.assert_array_equal(a, b)


def test_a_layer_s_support_is_every_output_pixel_within_its_blur_of_what_it_drew():
    """Two display frames (2 display px an output px, a margin of 4 display px) where one 2 × 2
    block differs from its plain background: the support is the output pixels within the
    blur × 1.1 + 2 px of that block's output pixel (the Euclidean disc), cropped to the picture;
    an empty layer has none."""
    from app.shoot.fidelity import layer_support_mask

    background = (10, 20, 30)
    frames = [np.broadcast_to(np.uint8(background), (48, 68, 3)).copy() for _ in range(2)]
    frames[1][24:26, 30:32] = (200, 20, 30)          # output pixel (13, 10) after the 2 px margin
    blur_px = 4.5                                    # reach ceil(4.95) + 2 = 7
    support = layer_support_mask(frames, [background, background], display_px_per_output_px=2.0, pad_px=(4, 4),
                                 output_size=(30, 20), blur_px=blur_px)
    yy, xx = np.mgrid[:20, :30]
    np.testing.assert_array_equal(support, (np.hypot(xx - 13, yy - 10) <= 7).astype(np.float32))
    empty = layer_support_mask([frames[0], frames[0]], [background, background], display_px_per_output_px=2.0,
                               pad_px=(4, 4), output_size=(30, 20), blur_px=blur_px)
    assert not empty.any()
