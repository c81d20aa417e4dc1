"""Issue 13's memory and time measures (app.shoot.performance): each leaves the picture as it was
(to float rounding), checked against the path it replaces, and each can be switched off."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from app import assembly
from app.compose import kernels
from app.colour import srgb8_boundaries
from app.config import load_config
from app.errors import InvalidParameterError
from app.hardware.virtual.rig import VirtualRigModel, VirtualStation
from app.optics import OutputFormat, Rig, VirtualLens
from app.render.layers import LayerRenderer
from app.render.reference import render_reference
from app.shoot.fidelity import FidelityOptions
from app.shoot.performance import PerformanceOptions, apply_allocator_policy
from app.shoot.session import ShotRequest, ShotSession
from app.shoot.station import open_virtual_station

SMALL_RIG = Rig(screen_width_px=480, screen_height_px=270, screen_pitch_mm=4 * 0.258)


def lens_for(scene, f_number=1.8):
    return VirtualLens(50.0, f_number, scene.focus_m, 23.7)


def plan_for(gl_context, scene, lens, output):
    from app.shoot.fidelity import plan_for_shot

    request = ShotRequest(scene=scene, lens=lens, output=output)
    return plan_for_shot(gl_context, scene, lens, request, Rig(), request.fidelity)


# -- the banded renderer -------------------------------------------------------------------------

def test_a_banded_render_is_the_whole_render(gl_context, scene):
    # 161 rows with a margin: bands of unequal height, the last one short.
    lens = lens_for(scene)
    output = OutputFormat(width_px=230, height_px=161, sigma_px=2.0)
    plan = plan_for(gl_context, scene, lens, output)
    results = {}
    for bands in (1, 3):
        with LayerRenderer(gl_context, scene, output, lens, bands=bands) as renderer:
            layer = plan.layers[len(plan.layers) // 2]
            results[bands] = (*renderer.render_layer(plan, layer, margin=0.1, encode=False),
                              *renderer.render_layer(plan, plan.layers[-1], margin=0.1, dither=1.0),
                              *renderer.render_pinhole(margin=0.1, depth=True))
    whole, banded = results[1], results[3]
    for a, b in zip(whole, banded):
        assert a.shape == b.shape and a.dtype == b.dtype
    for a, b in (pair for k, pair in enumerate(zip(whole, banded)) if k not in (2, 3)):
        finite = np.isfinite(a)
        np.testing.assert_array_equal(finite, np.isfinite(b))
        difference = np.abs(a[finite].astype(np.float64) - b[finite].astype(np.float64))
        top = float(np.abs(a[finite]).max())
        # The same rasterisation through a shifted viewport, to float rounding of the interpolated
        # attributes (measured: at most 5e-6 of the peak in the layer, 1.6e-3 at a pin-hole edge).
        assert difference.max() <= 5e-3 * top and np.mean(difference > 1e-3 * top) < 1e-3
    for encoded in (2, 3):
        # 8-bit frames: a value near a code's edge may round the other way (measured: 3 codes at most).
        difference = np.abs(whole[encoded].astype(np.int16) - banded[encoded])
        assert difference.max() <= 4 and np.mean(difference > 0) < 0.02


def test_a_banded_render_reads_the_seam_fill_and_interior_masks_at_the_whole_images_pixels(gl_context, scene):
    # The masks are made for the whole image; each band reads them at its own rows.
    lens = lens_for(scene)
    output = OutputFormat(width_px=230, height_px=161, sigma_px=2.0)
    plan = plan_for(gl_context, scene, lens, output)
    layer = plan.layers[len(plan.layers) // 2]
    results = {}
    for bands in (1, 3):
        with LayerRenderer(gl_context, scene, output, lens, bands=bands) as renderer:
            w, h = renderer.image_size(0.1)
            mask = np.zeros((h, w), bool)
            mask[: h // 2, ::3] = True          # asymmetric in rows: a band read at the wrong rows shows
            results[bands] = renderer.render_layer(plan, layer, margin=0.1, encode=False, fill_mask=mask,
                                                   hide_interiors=True)
            plain = renderer.render_layer(plan, layer, margin=0.1, encode=False)
    assert np.abs(results[1][0] - plain[0]).max() > 1e-3       # the masks change this layer
    for a, b in zip(results[1], results[3]):
        difference = np.abs(a.astype(np.float64) - b)
        assert difference.max() <= 5e-3 * float(np.abs(a).max()) and np.mean(difference > 1e-4) < 1e-3


def test_the_renderer_makes_its_targets_again_after_freeing_them(gl_context, scene):
    lens = lens_for(scene)
    output = OutputFormat(width_px=120, height_px=80)
    with LayerRenderer(gl_context, scene, output, lens) as renderer:
        first, _ = renderer.render_pinhole(depth=False)
        renderer.release_targets()
        assert not renderer._targets
        again, _ = renderer.render_pinhole(depth=False)
    np.testing.assert_array_equal(first, again)


def test_bands_are_checked_and_the_reference_needs_a_whole_image(gl_context, scene):
    lens = lens_for(scene)
    output = OutputFormat(width_px=60, height_px=40)
    for bad in (0, 65, 2.0, True):
        with pytest.raises(InvalidParameterError, match="bands"):
            LayerRenderer(gl_context, scene, output, lens, bands=bad)
    with LayerRenderer(gl_context, scene, output, lens, bands=2) as renderer:
        with pytest.raises(InvalidParameterError, match="unbanded"):
            render_reference(gl_context, scene, lens, output, samples=2, renderer=renderer)


# -- the banded camera ---------------------------------------------------------------------------

@pytest.mark.parametrize("preset", ["ideal", "realistic", "aberrated"])
def test_the_camera_simulated_in_bands_takes_the_same_photo(preset):
    photos = []
    for band_rows in (0, 37):
        model = dataclasses.replace(VirtualRigModel.preset(preset, rig=SMALL_RIG, sensor_px=(300, 200), seed=4),
                                    band_rows=band_rows)
        with VirtualStation(model) as station:
            frame = (np.random.default_rng(1).random((270, 480, 3)) * 255).astype(np.uint8)
            frame[:60] = 30
            station.display.show(frame)
            station.focus.energize()
            station.focus.home()
            station.focus.move_and_wait(900)
            photos.append((station.photograph(capture_index=2, exposure_scale=1.7)[0], station.irradiance()[0]))
    # The same noise stream drawn band by band, the same warp of each band: bit for bit.
    np.testing.assert_array_equal(photos[0][0], photos[1][0])
    np.testing.assert_array_equal(photos[0][1], photos[1][1])


def test_band_rows_are_checked():
    for bad in (-1, 2.5, True):
        with pytest.raises(InvalidParameterError, match="band_rows"):
            dataclasses.replace(VirtualRigModel.preset("ideal"), band_rows=bad)


# -- the kernels: one thread or several --------------------------------------------------------------

def test_the_kernels_compute_the_same_with_and_without_threads():
    rng = np.random.default_rng(5)
    h, w = 70, 90
    shots = [rng.random((h, w, 3), dtype=np.float32) for _ in range(2)]
    plates = [(rng.random((h, w, 3), dtype=np.float32) * 0.2).astype(np.float32) for _ in range(2)]
    gain = (0.7 + 0.2 * rng.random((h, w))).astype(np.float32)
    support = (rng.random((h, w)) > 0.3).astype(np.float32)
    outputs = []
    try:
        for parallel in (False, True):
            kernels.set_parallel(parallel)
            acc_colour = np.full((h, w, 3), 0.1, np.float32)
            acc_alpha = np.full((h, w), 0.2, np.float32)
            layer = kernels.matte_scene_under(*shots, *plates, gain, black_level=1 / 350, scale=0.6, min_separation=1e-4,
                                              acc_colour=acc_colour, acc_alpha=acc_alpha, support=support)
            kernels.accumulate_under(acc_colour, acc_alpha, *layer)
            pixels = rng.integers(0, 256, (h, w, 3)).astype(np.uint8) if not outputs else outputs[0][-1]
            linear = kernels.linearise(pixels, np.linspace(0, 1, 768, dtype=np.float32).reshape(3, 256))
            outputs.append((*layer, acc_colour, acc_alpha, *kernels.picture(acc_colour, acc_alpha, srgb8_boundaries()),
                            linear, pixels))
    finally:
        kernels.set_parallel(False)
    for a, b in zip(*outputs):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)


def test_threaded_turns_the_threads_on_for_its_block_only():
    kernels.set_parallel(False)
    with kernels.threaded(True):
        assert kernels._parallel
    assert not kernels._parallel
    with kernels.threaded(False):
        assert not kernels._parallel
    with pytest.raises(RuntimeError), kernels.threaded(True):
        raise RuntimeError("a failing layer")
    assert not kernels._parallel                      # restored after a failure too


# -- the options -------------------------------------------------------------------------------

def test_options_are_checked_and_come_from_the_configuration(tmp_path):
    with pytest.raises(InvalidParameterError, match="digital_render_bands"):
        PerformanceOptions(digital_render_bands=0)
    with pytest.raises(InvalidParameterError, match="allocator_mmap_threshold_mb"):
        PerformanceOptions(allocator_mmap_threshold_mb=64.0)
    assert assembly.performance_options(load_config(None)) == PerformanceOptions()
    path = tmp_path / "config.toml"
    path.write_text("schema_version = 1\n[performance]\ndigital_render_bands = 1\nfree_render_targets = false\n"
                    "allocator_mmap_threshold_mb = 0.0\nparallel_kernels = true\n"
                    "threaded_after_last_capture = false\nrender_ahead = false\nkeep_look = false\n"
                    "digital_on_own_thread = false\nhalf_float_display = false\n")
    assert assembly.performance_options(load_config(path)) == PerformanceOptions.off()
    request = assembly.shot_request(load_config(path), scene="room-spheres")
    assert request.performance == PerformanceOptions.off()


def test_the_allocator_threshold_is_set_on_glibc():
    import ctypes

    try:
        ctypes.CDLL(None).mallopt
    except AttributeError:
        pytest.skip("not glibc: no mallopt")
    assert apply_allocator_policy(PerformanceOptions(allocator_mmap_threshold_mb=4.0))
    assert apply_allocator_policy(PerformanceOptions(allocator_mmap_threshold_mb=4.0))     # again: a no-op


# -- a whole shot, measures on and off ---------------------------------------------------------------

def test_a_shot_with_the_measures_is_the_shot_without_them(scene, gl_context):
    # 50 mm f/1.8 at 240 × 160: a digital in-focus layer and highlight brackets (the window),
    # so the banded digital renderer, the freed targets and the banded camera all take part.
    # Half-float display targets are the one measure that moves the frames' codes (its own test below).
    output = OutputFormat(width_px=240, height_px=160, sigma_px=2.0)
    pictures, records = [], []
    for performance in (PerformanceOptions.off(), PerformanceOptions(half_float_display=False)):
        with open_virtual_station("realistic", rig=SMALL_RIG, sensor_px=(600, 400), seed=3) as station:
            session = ShotSession(station, ShotRequest(scene=scene, lens=lens_for(scene), output=output,
                                                       fidelity=FidelityOptions(), performance=performance),
                                  gl_context=gl_context)
            result = session.run()
        pictures.append(result.image.astype(np.int16))
        records.append(result.record)
    assert records[0]["digital_layers"] and records[0]["highlight_layers"]
    assert records[1]["performance"] == dataclasses.asdict(PerformanceOptions(half_float_display=False))
    difference = np.abs(pictures[0] - pictures[1])
    # A flipped multisample at an in-focus edge of the banded digital layer moves a code or two.
    assert difference.max() <= 3 and np.mean(difference > 0) < 1e-3


def test_half_float_display_targets_make_the_same_shot_to_the_camera_s_noise(scene, gl_context):
    """The photographed layers' frames through 16-bit float targets: their light is rounded to
    5e-4 of itself, so the quantities read from it (a layer's gain to fit under white, its
    highlight's peak excess) agree to that, and the picture of the realistic rig (its noise the
    same seed) differs as a fraction of a code on average, against the 32-bit targets; the
    frames' codes, compared directly, differ by at most one."""
    output = OutputFormat(width_px=240, height_px=160, sigma_px=2.0)
    results = []
    for half in (False, True):
        with open_virtual_station("realistic", rig=SMALL_RIG, sensor_px=(600, 400), seed=3) as station:
            results.append(ShotSession(station, ShotRequest(
                scene=scene, lens=lens_for(scene), output=output, fidelity=FidelityOptions(),
                performance=PerformanceOptions(half_float_display=half)), gl_context=gl_context).run())
    full, half = (r.record for r in results)
    assert full["highlight_layers"] and full["layer_gains"]
    for a, b in zip(full["layer_gains"] + full["highlight_layers"], half["layer_gains"] + half["highlight_layers"]):
        key = "gain" if "gain" in a else "peak_excess"
        assert a["layer"] == b["layer"] and b[key] == pytest.approx(a[key], rel=2e-3)
    difference = np.abs(results[0].image.astype(np.int16) - results[1].image.astype(np.int16))
    assert difference.mean() < 0.5 and np.mean(difference > 2) < 0.02

    # The frames themselves, every layer over both backgrounds, without the camera.
    from app.optics import plan_layers

    lens = lens_for(scene)
    layer_plan = plan_layers(lens, output, Rig(), near_m=0.5, far_m=40.0)
    frames = []
    for half_light in (False, True):
        with LayerRenderer(gl_context, scene, output, lens, half_float_light=half_light) as renderer:
            frames.append([renderer.render_layer(layer_plan, layer, ((0.0, 0.0, 0.05), (0.0, 0.05, 0.0)))
                           for layer in layer_plan.layers])
    for full_pair, half_pair in zip(*frames):
        for a, b in zip(full_pair, half_pair):
            assert int(np.abs(a.astype(np.int16) - b).max()) <= 1


def test_a_layer_rendered_during_the_previous_layers_photos_makes_the_same_shot(scene, gl_context):
    """render_ahead moves the next layer's host work (and a digital layer's) before a layer's last
    photo: the same frames go up, so the photos, the modelled time and the picture are the same;
    only the order of the host's steps differs."""
    output = OutputFormat(width_px=240, height_px=160, sigma_px=2.0)
    shots = []
    for ahead in (False, True):
        with open_virtual_station("realistic", rig=SMALL_RIG, sensor_px=(600, 400), seed=3) as station:
            session = ShotSession(station, ShotRequest(scene=scene, lens=lens_for(scene), output=output,
                                                       performance=PerformanceOptions(render_ahead=ahead)),
                                  gl_context=gl_context)
            shots.append((session.run(), [(t.layer, t.step) for t in session.timings]))
    (before, steps_before), (after, steps_after) = shots
    assert after.record["digital_layers"] and after.record["highlight_layers"]
    np.testing.assert_array_equal(before.image, after.image)
    assert before.record["photos"] == after.record["photos"]
    assert before.record["device_time_s"] == pytest.approx(after.record["device_time_s"], abs=1e-9)

    def renders_before_last_capture(steps):
        """The layers whose render step comes before the previous photographed layer's last capture."""
        early, last_capture = set(), {}
        for position, (layer, step) in enumerate(steps):
            if step.startswith("capture"):
                last_capture[layer] = position
        captured = sorted(last_capture, key=last_capture.get)
        for previous, following in zip(captured, captured[1:]):
            render_at = next(p for p, (layer, step) in enumerate(steps) if layer == following and step == "render")
            if render_at < last_capture[previous]:
                early.add(following)
        return early

    assert renders_before_last_capture(steps_before) == set()
    assert renders_before_last_capture(steps_after) == set(sorted({layer for layer, step in steps_after
                                                                    if step.startswith("capture")})[1:])
