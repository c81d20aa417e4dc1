"""Highlights beyond the display's white (issue 12, item 4): the frames and their merge against
arithmetic done here, and a whole shot of a light of known energy (a small emissive square 20×
the display's white, out of focus, on black) on the ideal virtual rig.

Independent truths: the display model's light (``DisplayModel.radiance``) for the merge; for the
shot, the light's energy is its radiance × its pin-hole area (a thin lens conserves it: the blur
only spreads it), measured from the renderer's own pin-hole image."""

from __future__ import annotations

import numpy as np
import pytest

from app.compose.brackets import merge_highlight
from app.errors import InvalidParameterError
from app.hardware.virtual.display import DisplayModel
from app.optics import OutputFormat, Rig, VirtualLens
from app.render.layers import LayerRenderer, pixel_focal_length_px
from app.render.scene import Material, Scene, quad_part
from app.shoot.fidelity import FidelityOptions
from app.shoot.highlights import CAMERA_HEADROOM, bracket_frames, light_energies
from app.shoot.session import ShotRequest, ShotSession
from app.shoot.station import open_virtual_station


def test_a_layer_under_white_gets_no_brackets():
    over = np.full((8, 8, 3), 0.5, np.float32)
    brackets = bracket_frames(over, over, blur_radius_px=3.0, max_exposure=64.0, dither=False)
    assert brackets.highlight is None and brackets.base[0].shape == (8, 8, 3)


def test_frames_split_the_light_and_the_merge_restores_it():
    light = np.zeros((64, 64, 3), np.float32)
    light[30:34, 30:34] = 12.0                      # small: its blur spreads it over ~300 px
    background = np.full((64, 64, 3), 0.1, np.float32)
    over = np.where(light > 0, light, background)
    brackets = bracket_frames(over, over, blur_radius_px=10.0, max_exposure=64.0, dither=False)
    assert brackets.excess_scale == pytest.approx(11.0)
    # Small light, large blur: the exposure goes up to the excess itself (correspondingly longer).
    assert brackets.exposure == pytest.approx(11.0)
    display = DisplayModel()
    black = display.black_level
    gain = 0.85
    # What the camera records, linear, without blur (the merge is linear, so blur commutes).
    base = gain * display.radiance(brackets.base[0])
    high = brackets.exposure * gain * display.radiance(brackets.highlight[0])
    merged = merge_highlight(base, high, weight=brackets.weight, exposure=brackets.exposure, black_camera=gain * black)
    expected = gain * (black + (1 - black) * over)
    assert np.allclose(merged, expected, rtol=0.02, atol=2e-3)


BACKGROUNDS = ((0.0, 0.0, 0.2158605), (0.0, 0.2158605, 0.0))


def layer_with_soft_edged_light(size=64):
    """A layer's premultiplied light ``F`` and coverage ``α`` (a partly transparent, 9× white disc
    with a soft rim, a dim opaque square, a half-transparent white veil) and its light over the two
    backgrounds, eq 6/19: ``c_k = F + (1 − α) B_k``."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    r = np.hypot(x - 20.0, y - 24.0)
    alpha = np.clip((8.0 - r) / 3.0, 0.0, 1.0)                   # a soft rim: α from 0 to 1 over 3 px
    colour = np.zeros((size, size, 3), np.float32)
    colour[...] = (9.0, 6.0, 2.0)                               # above white in two channels
    square = (x >= 40) & (x < 56) & (y >= 36) & (y < 52)
    alpha = np.where(square, 1.0, alpha)
    colour[square] = (0.3, 0.5, 0.2)
    veil = (y >= 4) & (y < 12)
    alpha = np.where(veil, 0.5, alpha)
    colour[veil] = (1.0, 1.0, 1.0)
    premultiplied = colour * alpha[..., None]
    over = [premultiplied + (1.0 - alpha[..., None]) * np.asarray(b, np.float32) for b in BACKGROUNDS]
    return premultiplied, alpha, over


def matte(c1, c2, k1, k2):
    """Eq 21 on per-pixel photos and plates (independent of the code under test)."""
    d = k1 - k2
    alpha = 1.0 - np.sum((c1 - c2) * d, axis=2) / np.sum(d * d, axis=2)
    colour = 0.5 * ((c1 + c2) - (1.0 - alpha[..., None]) * (k1 + k2))
    return colour, alpha


def photograph(frame8, *, exposure=1.0, blur_px=0.0, gain=0.85):
    """What the camera records of a display frame (linear, the display model's light), blurred by
    a disc of ``blur_px`` (the lens's blur is linear: a merge before or after it is the same)."""
    import cv2

    from app.shoot.fidelity import disc_kernel

    light = exposure * gain * DisplayModel().radiance(frame8).astype(np.float32)
    return cv2.filter2D(light, -1, disc_kernel(blur_px), borderType=cv2.BORDER_REPLICATE) if blur_px else light


@pytest.mark.parametrize("blur_px", [0.0, 4.0])
def test_one_shared_highlight_frame_restores_the_layer_over_both_backgrounds(blur_px):
    premultiplied, alpha, over = layer_with_soft_edged_light()
    brackets = bracket_frames(*over, blur_radius_px=blur_px, max_exposure=64.0, dither=False,
                              backgrounds=BACKGROUNDS, shared=True)
    # One frame for both backgrounds; its scale is the peak of max(F − α, 0): 9 − 1 at the opaque
    # centre of the disc (its rim has less: F − α = α (c − 1)).
    assert brackets.shared and len(brackets.highlight) == 1
    assert brackets.excess_scale == pytest.approx(8.0, rel=1e-4)
    display = DisplayModel()
    # Neither base frame clips: every pixel of both is under the display's white before encoding.
    from app.shoot.highlights import split_layer

    f, a = split_layer(*over, BACKGROUNDS)
    assert np.allclose(f, premultiplied, atol=1e-5) and np.allclose(a[..., 0], alpha, atol=1e-6)
    for b in BACKGROUNDS:
        assert float((np.minimum(f, a) + (1.0 - a) * np.asarray(b, np.float32)).max()) <= 1.0 + 1e-6
    gain, black = 0.85, display.black_level
    high = photograph(brackets.highlight[0], exposure=brackets.exposure, blur_px=blur_px, gain=gain)
    merged = [merge_highlight(photograph(base, blur_px=blur_px, gain=gain), high, weight=brackets.weight,
                              exposure=brackets.exposure, black_camera=gain * black) for base in brackets.base]
    plates = [photograph(display_plate(b, brackets.base[0].shape), blur_px=blur_px, gain=gain) for b in BACKGROUNDS]
    colour, coverage = matte(*merged, *plates)
    # The camera's light of F is gain (1 − black) F (eq 19 with the display's black under it).
    expected_colour = gain * (1 - black) * premultiplied
    expected_alpha = alpha
    if blur_px:
        import cv2

        from app.shoot.fidelity import disc_kernel

        kernel = disc_kernel(blur_px)
        expected_colour = cv2.filter2D(expected_colour, -1, kernel, borderType=cv2.BORDER_REPLICATE)
        expected_alpha = cv2.filter2D(alpha, -1, kernel, borderType=cv2.BORDER_REPLICATE)
    # 8-bit frames: within a code of sRGB near white, scaled by E in the highlight.
    assert np.allclose(coverage, expected_alpha, atol=0.03)
    assert np.allclose(colour, expected_colour, rtol=0.03, atol=0.02 * gain * 8.0 / 255 * 8)
    # The light's energy (the sum over the disc) within 1 %.
    assert colour.sum() == pytest.approx(expected_colour.sum(), rel=0.01)


def display_plate(background, shape):
    """A display frame of one background colour, 8-bit as the display gets it."""
    from app.shoot.highlights import encode8

    return encode8(np.broadcast_to(np.asarray(background, np.float32), shape).copy(), None)


def window_and_lamp(size=64):
    """A layer's light (opaque, the same over both backgrounds): a large window at 3× white, a 4 px
    lamp at 300× white, a dim wall around them (night-street's layer 2 in small)."""
    over = np.full((size, size, 3), 0.2, np.float32)
    over[8:56, 8:40] = 3.0
    over[30:34, 48:52] = 300.0
    return [over, over.copy()]


def merged_from_rungs(brackets, blur_px=0.0, gain=0.85):
    """The shots after every highlight photo of ``brackets`` is merged (photographed by the model
    here; weight scale / T, the compositor's merge function)."""
    black = DisplayModel().black_level
    shots = [photograph(base, blur_px=blur_px, gain=gain) for base in brackets.base]
    for photo in brackets.photos():
        high = photograph(photo.frame, exposure=photo.exposure, blur_px=blur_px, gain=gain)
        shots = [merge_highlight(shot, high, weight=photo.scale / photo.exposure, exposure=photo.exposure,
                                 black_camera=gain * black) if n in photo.serves else shot
                 for n, shot in enumerate(shots)]
    return shots


def test_a_ladder_cuts_a_lamp_s_excess_off_a_window_s_and_restores_both():
    over = window_and_lamp()
    one = bracket_frames(*over, blur_radius_px=0.0, max_exposure=64.0, dither=True, backgrounds=BACKGROUNDS,
                         shared=True)
    ladder = bracket_frames(*over, blur_radius_px=0.0, max_exposure=64.0, dither=True, backgrounds=BACKGROUNDS,
                            shared=True, ladder_weight=8.0)
    # One frame: scale 299 (the lamp), T 1 (the lamp, sharp, fills the camera's range): weight 299.
    assert len(one.photos()) == 1 and one.weight == pytest.approx(299.0, rel=1e-4)
    # A ladder: the excess up to 8 × white at weight 8 or less, the rest (only the lamp) above it.
    photos = ladder.photos()
    assert [p.role for p in photos] == ["highlight", "highlight_rung2"]
    assert ladder.excess_scale == 8.0 and ladder.weight <= 8.0
    assert ladder.rungs[0].floor == 8.0 and ladder.rungs[0].scale == pytest.approx(291.0, rel=1e-4)
    assert ladder.peak_excess == pytest.approx(299.0, rel=1e-4)
    from app.shoot.highlights import encode8

    assert not ladder.rungs[0].frame[8:56, 8:40].any()       # the window is not in the upper rung
    np.testing.assert_array_equal(ladder.rungs[0].frame[30:34, 48:52], encode8(np.ones((4, 4, 3)), None))
    gain, black = 0.85, DisplayModel().black_level
    expected = gain * (black + (1 - black) * over[0])
    window, lamp = (slice(8, 56), slice(8, 40)), (slice(30, 34), slice(48, 52))
    errors = {}
    for name, brackets in (("one", one), ("ladder", ladder)):
        merged = merged_from_rungs(brackets, gain=gain)
        for shot in merged:
            # The lamp's light within 0.5 % either way; the wall exactly as shown.
            assert shot[lamp].sum() == pytest.approx(expected[lamp].sum(), rel=0.005)
        errors[name] = float(np.sqrt(np.mean((merged[0][window] - expected[window]) ** 2)))
    # In the window the one frame's 8-bit steps and dither, at 1/100 of its range, are scaled by
    # 299; the ladder's first rung holds the window at 1/4 of its range, scaled by 8.
    assert errors["ladder"] < 0.1 * errors["one"], errors
    assert errors["ladder"] < 0.01 * gain * 3.0, errors


def test_a_ladder_is_not_built_where_it_would_not_lighten_the_weight():
    # A small light alone: its first rung would be as heavy as the whole frame (T is set by the
    # light itself), so one frame; and with the ladder off (weight 0) always one.
    light = np.full((64, 64, 3), 0.1, np.float32)
    light[30:34, 30:34] = 12.0
    assert len(bracket_frames(light, light, blur_radius_px=0.0, max_exposure=64.0, dither=False,
                              backgrounds=BACKGROUNDS, shared=True, ladder_weight=4.0).photos()) == 1
    over = window_and_lamp()
    assert len(bracket_frames(*over, blur_radius_px=0.0, max_exposure=64.0, dither=False, backgrounds=BACKGROUNDS,
                              shared=True, ladder_weight=0.0).photos()) == 1
    # Per-background frames (shared off) never make a ladder: two frames, one per background.
    photos = bracket_frames(*over, blur_radius_px=0.0, max_exposure=64.0, dither=False, ladder_weight=8.0).photos()
    assert [(p.role, p.serves) for p in photos] == [("highlight_1", (0,)), ("highlight_2", (1,))]
    with pytest.raises(Exception, match="highlight_ladder_weight"):
        FidelityOptions(highlight_ladder_weight=0.5)


def test_a_small_excess_is_shown_at_the_layer_s_own_gain_and_restored_after_matting():
    premultiplied, alpha, over = layer_with_soft_edged_light()
    over = [np.where(np.asarray(o) > 1.0, 1.0 + (np.asarray(o) - 1.0) * 0.1, o) for o in over]   # peak 1.8
    brackets = bracket_frames(*over, blur_radius_px=0.0, max_exposure=64.0, dither=False, backgrounds=BACKGROUNDS,
                              gain_max_excess=1.0)
    from app.shoot.highlights import split_layer

    f, a = split_layer(*over, BACKGROUNDS)
    assert brackets.highlight is None and 1 / 1.9 < brackets.gain < 1.0
    # The largest gain that fits: some pixel of one frame is at white, none above.
    shown = [brackets.gain * f + (1.0 - a) * np.asarray(b, np.float32) for b in BACKGROUNDS]
    assert max(float(x.max()) for x in shown) == pytest.approx(1.0, abs=1e-5)
    display = DisplayModel()
    colour, coverage = matte(*(photograph(base) for base in brackets.base),
                             *(photograph(display_plate(b, brackets.base[0].shape)) for b in BACKGROUNDS))
    restored = colour / (0.85 * (1 - display.black_level) * brackets.gain)
    assert np.allclose(coverage, a[..., 0], atol=0.03)
    assert restored.sum() == pytest.approx(f.sum(), rel=0.01)
    # Over the threshold it is bracketed instead.
    assert bracket_frames(*over, blur_radius_px=0.0, max_exposure=64.0, dither=False, backgrounds=BACKGROUNDS,
                          gain_max_excess=0.5).highlight is not None


def test_a_large_bright_area_keeps_the_exposure_under_the_camera_s_range():
    over = np.full((64, 64, 3), 6.0, np.float32)
    brackets = bracket_frames(over, over, blur_radius_px=2.0, max_exposure=64.0, dither=False)
    # The blurred highlight frame is as bright as the frame: T stays where the camera does not clip.
    assert brackets.exposure == pytest.approx(1.0)
    assert brackets.exposure * 1.0 <= max(1.0, CAMERA_HEADROOM / 1.0)


def test_bad_arguments_are_named():
    over = np.zeros((4, 4, 3), np.float32)
    with pytest.raises(Exception, match="max_exposure"):
        bracket_frames(over, over, blur_radius_px=1.0, max_exposure=0.5, dither=False)
    with pytest.raises(Exception, match="shape"):
        bracket_frames(over, over[:2], blur_radius_px=1.0, max_exposure=4.0, dither=False)


LENS = VirtualLens(50.0, 1.8, 1.45, 23.7)
OUTPUT = OutputFormat(240, 160, sigma_px=2.0)
SMALL_RIG = Rig(screen_width_px=480, screen_height_px=270, screen_pitch_mm=4 * 0.258)
RADIANCE = 20.0
WALL = 0.02


def light_scene(radiance=RADIANCE):
    # A 2 cm emissive square at 2.2 m (behind focus: a disc of a few px) and a dim wall far behind
    # (content under white too; dim, so that the wall light the square hides, which differs between
    # a pin-hole and a thin lens by a few per cent of it, is negligible next to the light's).
    bulb = Material(base_colour=(0, 0, 0, 1), emissive=(radiance,) * 3, unlit=True)
    wall = Material(base_colour=(WALL,) * 3 + (1,), unlit=True)
    return Scene.from_meshes([quad_part((0.05, 0.0, -2.2), 0.01, 0.01, material=bulb),
                              quad_part((0.0, 0.0, -6.0), 20.0, 20.0, material=wall)], name="light")


def shot_energy(gl_context, radiance, brackets, shared=True):
    """(light in the shot's disc / the light's known energy, the shot's record)."""
    scene = light_scene(radiance)
    with LayerRenderer(gl_context, scene, OUTPUT, LENS) as renderer:
        pinhole, depth = renderer.render_pinhole()
    # Known energy over the wall it hides: (radiance − wall) × its projected area (side × focal
    # length in px / depth), three channels; the pin-hole image agrees to its 4× multisampled edge
    # coverage of a 5 px square (±1/8 px per edge).
    side_px = 0.02 * pixel_focal_length_px(LENS, OUTPUT) / 2.2
    known = 3 * (radiance - WALL) * side_px ** 2
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=(600, 400)) as station:
        request = ShotRequest(scene=scene, lens=LENS, output=OUTPUT,
                              fidelity=FidelityOptions(highlight_brackets=brackets, shared_highlight=shared))
        result = ShotSession(station, request, gl_context=gl_context).run()
    found = light_energies(result.linear - WALL, pinhole - WALL, pinhole, depth, LENS, OUTPUT, margin_px=8.0)
    assert len(found) == 1
    assert found[0]["reference"] == pytest.approx(known, rel=0.06)
    return found[0]["shot"] / known, result.record


def test_a_light_of_known_energy_keeps_it_in_the_blur(gl_context):
    dimmed, dimmed_record = shot_energy(gl_context, RADIANCE, brackets=False)
    under_white, _ = shot_energy(gl_context, 0.9, brackets=True)
    # Dimmed to fit (gain 1/8), the light clips at 8× white: more than half its energy is lost.
    assert dimmed < 0.5 and dimmed_record["scene_gain"] == pytest.approx(1 / 8)
    for shared, frames in ((True, 1), (False, 2)):
        bracketed, bracketed_record = shot_energy(gl_context, RADIANCE, brackets=True, shared=shared)
        # Bracketed: scene gain 1, one photo more (one frame per background without ``shared``),
        # and the light keeps its energy as well as a light that fits under white does through
        # the same rig (both lose the same few per cent on this small rig, measured 7 %, brackets
        # or not: a loss of the layered pipeline itself).
        assert bracketed_record["scene_gain"] == 1.0
        assert bracketed_record["photos"] == dimmed_record["photos"] + frames
        assert [h["frames"] for h in bracketed_record["highlight_layers"]] == [frames]
        assert bracketed == pytest.approx(under_white, rel=0.02), shared
        assert bracketed > 0.9


def test_the_layers_expected_to_bracket_are_those_with_light_above_white_in_their_depth_range():
    from app.errors import BokehBoothError
    from app.shoot.highlights import layers_expected_to_bracket

    from app.shoot.highlights import EXPECT_MIN_BRIGHT_PX

    assert EXPECT_MIN_BRIGHT_PX == 4
    image = np.full((8, 12, 3), 0.5, np.float32)
    depth = np.full((8, 12), np.inf, np.float32)
    depth[:, :6] = 1000.0
    depth[:, 6:] = 3000.0
    image[2:4, 8:10] = (0.2, 3.0, 0.2)       # one light above white (2 x 2 pixels), at 3 m
    image[4:6, 2:4] = (1.0, 1.0, 1.0)        # white exactly: fits on the display
    ranges = [(500.0, 2000.0), (2000.0, 4000.0), (4000.0, np.inf)]
    assert layers_expected_to_bracket(image, depth, ranges) == [False, True, False]
    image[0, 0:3] = 1.5                      # a glint of 3 pixels at 1 m: its render may miss it
    assert layers_expected_to_bracket(image, depth, ranges) == [False, True, False]
    image[1, 0] = 1.5                        # a fourth: a light
    assert layers_expected_to_bracket(image, depth, ranges) == [True, True, False]
    # Light at most ``min_excess`` over white is shown at the layer's own gain: no frames expected.
    assert layers_expected_to_bracket(image, depth, ranges, min_excess=1.5) == [False, True, False]
    assert layers_expected_to_bracket(image, depth, ranges, min_excess=2.5) == [False, False, False]
    with pytest.raises(BokehBoothError, match="differ in size"):
        layers_expected_to_bracket(image, depth[:2], ranges)


def test_a_large_bright_area_is_photographed_at_the_shot_s_exposure_and_overlapped(gl_context):
    """A bright area much larger than its blur stays bright on the sensor: its highlight frame is
    taken at the shot's own exposure (T = 1), so the camera's setting does not change and the frame
    is an ordinary overlapped photo; the estimate's schedule says so and matches the duration."""
    from app.shoot.timing import ShotTimer

    panel = Material(base_colour=(0, 0, 0, 1), emissive=(6.0,) * 3, unlit=True)
    wall = Material(base_colour=(WALL,) * 3 + (1,), unlit=True)
    scene = Scene.from_meshes([quad_part((0.0, 0.0, -2.2), 0.4, 0.3, material=panel),
                               quad_part((0.0, 0.0, -6.0), 20.0, 20.0, material=wall)], name="panel")
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=(600, 400)) as station:
        session = ShotSession(station, ShotRequest(scene=scene, lens=LENS, output=OUTPUT), gl_context=gl_context)
        start = station.clock.now()
        record = session.run().record
        duration = station.clock.now() - start
    assert [(h["exposure"], h["frames"]) for h in record["highlight_layers"]] == [(1.0, 1)]
    assert all(step.overlapped for step in session._photo_steps)
    captures = [t["step"] for t in record["timings"] if t["step"].startswith("capture")]
    assert "capture highlight" in captures
    timer = ShotTimer(station, overlap=True)
    timer.file_bytes = station.typical_file_bytes
    homing_and_approach = sum(t["device_s"] for t in record["timings"] if t["step"] in ("homing", "approach"))
    predicted = timer.remaining_s(list(session._photo_steps), download_pending=False)
    assert predicted == pytest.approx(duration - homing_and_approach, rel=0.02)


def panel_scene(radiance=6.0):
    panel = Material(base_colour=(0, 0, 0, 1), emissive=(radiance,) * 3, unlit=True)
    wall = Material(base_colour=(0.2,) * 3 + (1,), unlit=True)
    # The panel on a dim board just behind it: one layer, mostly content under white.
    return Scene.from_meshes([quad_part((0.0, 0.0, -2.2), 0.1, 0.08, material=panel),
                              quad_part((0.0, 0.0, -2.21), 20.0, 20.0, material=wall)], name="panel")


def test_the_highlight_photo_is_merged_only_where_its_light_can_reach(gl_context):
    """Away from the bright panel its highlight photo is the display's black and camera noise; the
    merge's weight E / T (here E = 5, T = 1) would put that noise, five-fold, into the layer (the
    layer's own support mask does not help: the board is the layer's content). With the
    highlight's reach as a mask only the base photos' own noise is left there."""
    scene = panel_scene()

    def shot(**options):
        with open_virtual_station("realistic", rig=SMALL_RIG, sensor_px=(600, 400)) as station:
            request = ShotRequest(scene=scene, lens=LENS, output=OUTPUT, fidelity=FidelityOptions(**options))
            return ShotSession(station, request, gl_context=gl_context).run()

    masked, unmasked = shot(), shot(highlight_support=False)
    assert [h["exposure"] for h in masked.record["highlight_layers"]] == [1.0]
    corner = (slice(5, 40), slice(5, 60))            # the board, far outside the panel's blurred reach
    noise = [float(np.std(r.linear[corner])) for r in (masked, unmasked)]
    # Measured 1.5× (the base photos' own noise over the bright board stays in both).
    assert noise[1] > 1.3 * noise[0], noise
    # The panel's light is the same either way (the mask covers all of its reach).
    assert float(masked.linear.sum()) == pytest.approx(float(unmasked.linear.sum()), rel=0.01)


def test_a_shot_of_a_window_and_a_lamp_takes_a_ladder_and_keeps_the_window_smooth(gl_context):
    """A large window at 3× white and a small lamp at 300× white in one layer, out of focus, on
    the realistic rig: with the ladder the layer takes two highlight photos (the window's light at
    weight ≤ 8, the lamp's above it, merged only where the lamp reaches), the window comes out with
    less noise than from one frame at the lamp's weight, and the light is the same. The schedule
    costs both photos: the estimate matches the shot's duration."""
    from app.shoot.timing import ShotTimer

    window = Material(base_colour=(0, 0, 0, 1), emissive=(3.0,) * 3, unlit=True)
    lamp = Material(base_colour=(0, 0, 0, 1), emissive=(300.0,) * 3, unlit=True)
    wall = Material(base_colour=(0.2,) * 3 + (1,), unlit=True)
    scene = Scene.from_meshes([quad_part((-0.12, 0.0, -2.2), 0.12, 0.1, material=window),
                               quad_part((0.15, 0.05, -2.2), 0.006, 0.006, material=lamp),
                               quad_part((0.0, 0.0, -2.21), 20.0, 20.0, material=wall)], name="window and lamp")

    def shot(**options):
        with open_virtual_station("realistic", rig=SMALL_RIG, sensor_px=(600, 400)) as station:
            request = ShotRequest(scene=scene, lens=LENS, output=OUTPUT, fidelity=FidelityOptions(**options))
            session = ShotSession(station, request, gl_context=gl_context)
            start = station.clock.now()
            result = session.run()
            return result, session, station.clock.now() - start, station

    ladder, session, duration, station = shot()
    one, _, _, _ = shot(highlight_ladder_weight=0.0)
    [layer] = ladder.record["highlight_layers"]
    assert layer["frames"] == 2 and layer["excess_scale"] == 8.0 and layer["exposure"] <= 8.0
    assert layer["rungs"][0]["floor"] == 8.0 and layer["peak_excess"] > 250
    assert [h["frames"] for h in one.record["highlight_layers"]] == [1]
    assert ladder.record["photos"] == one.record["photos"] + 1
    captures = [t["step"] for t in ladder.record["timings"] if t["step"].startswith("capture highlight")]
    assert captures == ["capture highlight", "capture highlight_rung2"]
    # The window's inside, away from its blurred edges: the camera's noise there is the base
    # photos' own and the first rung's at weight ≤ 8, not one frame's at the lamp's weight.
    # (Measured: a noise of 0.0086 against 0.061.)
    inside = (slice(65, 95), slice(75, 115))
    assert float(ladder.linear[inside].mean()) == pytest.approx(float(one.linear[inside].mean()), rel=0.03)
    noise = [float(np.std(r.linear[inside] - r.linear[inside].mean(axis=(0, 1)))) for r in (ladder, one)]
    assert noise[0] < 0.5 * noise[1], noise
    assert float(ladder.linear.sum()) == pytest.approx(float(one.linear.sum()), rel=0.01)
    timer = ShotTimer(station, overlap=True)
    timer.file_bytes = station.typical_file_bytes
    homing_and_approach = sum(t["device_s"] for t in ladder.record["timings"] if t["step"] in ("homing", "approach"))
    predicted = timer.remaining_s(list(session._photo_steps), download_pending=False)
    assert predicted == pytest.approx(duration - homing_and_approach, rel=0.02)


def test_a_large_frame_is_encoded_in_halves_to_the_same_codes():
    """encode8 splits a large frame between two threads: the codes are those of the formula on
    the whole frame (sRGB, the renderer's dither, rounding), with and without the dither."""
    from app.colour import linear_to_srgb
    from app.shoot.highlights import _SPLIT_ENCODE_VALUES, dither_pattern, encode8

    rng = np.random.default_rng(8)
    height = _SPLIT_ENCODE_VALUES // (3 * 500) + 7
    linear = rng.random((height, 500, 3), dtype=np.float32) * np.float32(1.1)
    pattern = dither_pattern(height, 500)
    for dither in (pattern, None):
        expected = linear_to_srgb(linear) * np.float32(255.0)
        if dither is not None:
            expected += dither[..., None] - np.float32(0.5)
        np.testing.assert_array_equal(encode8(linear, dither), np.clip(np.rint(expected), 0, 255).astype(np.uint8))


def test_a_layer_at_its_own_gain_is_encoded_by_the_gpu_within_a_code_of_the_cpu(gl_context):
    """The shot's own-gain frames come from the renderer again (frames_again_at_gain): the same
    gain as bracket_frames computes from the linear renders, and the same frames within one code
    (float rounding of the two encodings) of those it would encode itself."""
    from app.optics import plan_layers
    from app.shoot.highlights import EXCESS_THRESHOLD

    scene = panel_scene(radiance=1.5)            # excess 0.5: under the default gain_max_excess
    backgrounds = ShotRequest(scene=None).background_colours()
    plan = plan_layers(LENS, OUTPUT, Rig(), near_m=1.0)
    layer = next(layer for layer in plan.layers if layer.front_mm <= 2200.0 < layer.back_mm)
    with LayerRenderer(gl_context, scene, OUTPUT, LENS) as renderer:
        frames, over = renderer.render_layer_for_display(plan, layer, backgrounds, over_white=1.0 + EXCESS_THRESHOLD,
                                                         dither=1.0)
        assert over is not None
        gains = []

        def again(gain):
            gains.append(gain)
            return renderer.frames_again_at_gain(gain, dither=1.0)

        gpu = bracket_frames(*over, blur_radius_px=0.0, max_exposure=8.0, dither=True, backgrounds=backgrounds,
                             gain_max_excess=3.0, frames_at_gain=again)
    cpu = bracket_frames(*over, blur_radius_px=0.0, max_exposure=8.0, dither=True, backgrounds=backgrounds,
                         gain_max_excess=3.0)
    assert gpu.highlight is None and gains == [gpu.gain] and gpu.gain == pytest.approx(cpu.gain) and gpu.gain < 0.7
    for a, b in zip(gpu.base, cpu.base):
        assert np.abs(a.astype(int) - b.astype(int)).max() <= 1
        assert (a != b).mean() < 0.01


@pytest.mark.parametrize("light", [0.4, 3.0, 9.0])
def test_excess_and_room_in_one_pass_are_the_splits(light):
    """The one-pass figures (excess_and_room) against split_layer's arrays: the peak excess
    max(F − α, 0) and the gain layer_gain_to_fit makes of them, on a soft-edged light over two
    backgrounds, dim (no excess) to 9× white; within float32 rounding."""
    from app.shoot.highlights import excess_and_room, layer_gain_to_fit, split_layer

    premultiplied, alpha, _ = layer_with_soft_edged_light()
    light_f = premultiplied * np.float32(light / 9.0)
    over = tuple(np.ascontiguousarray(light_f + (1.0 - alpha[..., None]) * np.asarray(b, np.float32), np.float32)
                 for b in BACKGROUNDS)
    f, a = split_layer(*over, BACKGROUNDS)
    excess, room = excess_and_room(*over, BACKGROUNDS)
    assert excess == pytest.approx(max(float(np.maximum(f - a, 0.0).max()), 0.0), rel=1e-6, abs=1e-7)
    # The gain from the split's arrays: the least (1 − (1 − α) B_k) / F over lit values.
    lit = f > 1e-6
    ratios = [((1.0 - (1.0 - a) * np.asarray(b, np.float32)) / np.where(lit, f, 1.0))[lit] for b in BACKGROUNDS]
    expected_gain = max(min(1.0, float(min(r.min() for r in ratios))), 1e-3)
    assert max(min(1.0, room), 1e-3) == pytest.approx(expected_gain, rel=1e-6)
    assert layer_gain_to_fit(*over, BACKGROUNDS) == pytest.approx(expected_gain, rel=1e-6)
    with pytest.raises(InvalidParameterError, match="too alike"):
        excess_and_room(*over, (BACKGROUNDS[0], BACKGROUNDS[0]))
