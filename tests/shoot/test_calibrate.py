"""Calibration on the virtual rig, where the truth is known: the measured focus table, geometry
and light are held to what the simulation does (the lens's blur for the extension the helicoid
truly reached, the homography of the simulated camera, the sensor's tone curve), the quick check
to a moved camera and a changed lens, and a shot with the measured calibration to one with the
truth."""

import argparse
import dataclasses

import numpy as np
import pytest
from skimage.metrics import peak_signal_noise_ratio

from app.colour import linear_to_srgb8, srgb_to_linear
from app.compose.photometry import CameraResponse
from app.compose.registration import homography_difference_px, scale_about
from app.errors import CalibrationError
from app.hardware.clock import VirtualClock
from app.hardware.virtual.rig import VirtualStation
from app.optics import OutputFormat, Rig, VirtualLens
from app.optics.physical import focus_for_distance_from_sensor_mm, physical_focus_for_screen_blur
from app.render.reference import render_reference
from app.render.scene import load_scene
from app.cli.commands import calibrate as calibrate_command
from app.shoot.calibrate import (calibrate, display_grid, focus_map_from_distance_pairs, quick_check,
                                 virtual_autofocus_pairs)
from app.shoot.calibration import MeasuredFocusMap, ThinLensFocusMap, calibration_from_virtual_truth, rig_fingerprint
from app.shoot.calibration_store import load_calibration
from app.shoot.session import ShotRequest, ShotSession
from app.shoot.station import Station, open_virtual_station

# The display of the default rig at half the pixels across and twice the pitch: the same physical
# size and optics, a quicker simulation.
RIG = Rig(screen_width_px=960, screen_height_px=540, screen_pitch_mm=0.516)
SENSOR = (1504, 1000)
SWEEP_STEPS = 12
# For the end-to-end shot: a quarter of the pixels across, as in the session tests.
SMALL_RIG = Rig(screen_width_px=480, screen_height_px=270, screen_pitch_mm=4 * 0.258)
SMALL_SENSOR = (600, 400)


def station_for(model) -> Station:
    """A station on a custom virtual rig model (as ``open_virtual_station`` builds one from a preset)."""
    virtual = VirtualStation(model, clock=VirtualClock())
    return Station(rig=model.rig, display=virtual.display, focus=virtual.focus, camera=virtual.camera,
                   clock=virtual.clock, calibration=calibration_from_virtual_truth(virtual), kind="virtual (test)",
                   virtual=virtual)


@pytest.fixture(scope="module")
def calibrated():
    with open_virtual_station("realistic", rig=RIG, sensor_px=SENSOR) as station:
        truth = station.calibration
        result = calibrate(station, steps=SWEEP_STEPS)
        yield station, result, truth


def true_blur_px(station, steps: int) -> float:
    """Go to ``steps`` from below (as the table was measured) and read the simulated lens's blur."""
    margin = 100
    if station.focus.position >= steps:
        station.focus.move_and_wait(max(0, steps - margin))
    station.focus.move_and_wait(steps)
    virtual = station.virtual
    extension = virtual.helicoid.extension_mm
    return virtual.model.lens.screen_blur_mm(extension, virtual.model.rig.sensor_to_screen_mm) / station.rig.screen_pitch_mm


def true_scale(station, steps: int) -> float:
    true_blur_px(station, steps)
    virtual = station.virtual
    m = virtual.model.lens.magnification(virtual.helicoid.extension_mm, virtual.model.rig.sensor_to_screen_mm)
    return m / virtual.standard_magnification


# ------------------------------------------------------------------------------- focus
def test_measured_blur_follows_the_lens_within_half_a_pixel_over_the_range(calibrated):
    station, result, _ = calibrated
    focus_map = result.calibration.focus_map
    assert isinstance(focus_map, MeasuredFocusMap)
    positions = np.linspace(0, station.focus.limits.max_steps, 45).round().astype(int)
    errors = [focus_map.coc_px_at(p) - true_blur_px(station, int(p)) for p in positions]
    # Measured 0.20 px at worst (at the close-focus stop), under 0.1 px elsewhere.
    assert max(abs(e) for e in errors) < 0.5
    # The range really is covered: infinity focus gives the aperture radius of foreground blur.
    lens = station.virtual.model.lens
    assert focus_map.coc_px[0] == pytest.approx(-lens.aperture_mm / RIG.screen_pitch_mm, abs=0.5)
    # Every sweep measurement itself (before the smooth model), signed right.
    report = result.report["focus"]
    for steps, measured in zip(report["positions"], report["blur_px_measured"]):
        assert measured == pytest.approx(true_blur_px(station, int(steps)), abs=0.5)


def test_measured_magnification_follows_eq_17(calibrated):
    station, result, _ = calibrated
    focus_map = result.calibration.focus_map
    for p in np.linspace(0, station.focus.limits.max_steps, 12).round().astype(int):
        assert focus_map.scale_at(int(p)) == pytest.approx(true_scale(station, int(p)), abs=1e-3)


def test_the_planner_gets_the_blur_it_asks_for_from_the_measured_table(calibrated):
    station, result, _ = calibrated
    focus_map = result.calibration.focus_map
    for blur_px in (-20.0, -8.0, -2.0, 0.0, 2.0, 8.0, 20.0, 30.0):
        # What plan_layers does: the focus that makes this blur on the rig as described.
        solution = physical_focus_for_screen_blur(blur_px * RIG.screen_pitch_mm, RIG)
        steps = focus_map.steps_for_focus_mm(solution.focus_mm)
        assert true_blur_px(station, steps) == pytest.approx(blur_px, abs=0.5)


def test_backlash_is_measured_within_two_steps(calibrated):
    station, result, _ = calibrated
    assert result.calibration.focus_map.backlash_steps == pytest.approx(station.virtual.model.lens.backlash_steps, abs=2.0)


def test_standard_focus_is_where_the_screen_is_sharp(calibrated):
    station, result, _ = calibrated
    standard = result.calibration.focus_map.standard_steps
    assert abs(true_blur_px(station, int(round(standard)))) < 0.3
    assert result.report["standard_steps"] == pytest.approx(standard, abs=0.5)


# ------------------------------------------------------------------------------- geometry
def test_homography_matches_the_true_one(calibrated):
    station, result, truth = calibrated
    box = result.report["visible_display_box"]
    rms = homography_difference_px(result.calibration.camera_from_display, truth.camera_from_display, display_grid(box))
    assert rms < 0.3          # measured 0.06 px
    assert result.report["standard_reprojection_rms_px"] < 0.3
    # At every calibrated focus position: the true homography is the standard one scaled about
    # the optical centre by the magnification change (the virtual camera's model).
    centre = (SENSOR[0] / 2 - 0.5, SENSOR[1] / 2 - 0.5)
    assert len(result.report["geometry"]) >= 3
    for entry in result.report["geometry"]:
        expected = scale_about(true_scale(station, entry["steps"]), centre) @ truth.camera_from_display
        measured = np.array(entry["camera_from_display"])
        assert homography_difference_px(measured, expected, display_grid(box)) < 0.3
        assert entry["reprojection_rms_px"] < 0.3


# ------------------------------------------------------------------------------- light
def test_camera_response_is_within_one_percent_of_the_sensors_tone_curve(calibrated):
    _, result, truth = calibrated
    measured, expected = result.calibration.response.lut, truth.response.lut
    np.testing.assert_allclose(truth.response.lut, CameraResponse.srgb().lut)
    codes = slice(16, 256)   # below ~16 the linear segment is a few noise-level electrons
    assert np.max(np.abs(measured[:, codes] / expected[:, codes] - 1.0)) < 0.01   # measured 0.65 %
    assert np.max(np.abs(measured - expected)) < 0.002                             # of full scale


def test_black_level_gain_map_and_display_transfer(calibrated):
    station, result, truth = calibrated
    calibration = result.calibration
    assert calibration.black_level == pytest.approx(truth.black_level, rel=0.05)
    # The gain map (exposure × cos⁴ vignetting) where the camera sees the display.
    seen = np.asarray(truth.gain)[60:-60, 60:-60]
    assert np.max(np.abs(np.asarray(calibration.gain)[60:-60, 60:-60] / seen - 1.0)) < 0.01
    transfer = np.array(calibration.extra["display_transfer"])
    expected = srgb_to_linear(np.arange(256, dtype=np.uint8))
    assert np.max(np.abs(transfer - expected[None, :])) < 0.01
    light = result.report["light"]
    assert 0.70 <= light["white_brightest"] <= 0.92   # the exposure uses the sensor's range


# ------------------------------------------------------------------------------- the quick check
def test_quick_check_passes_on_the_calibrated_station(calibrated):
    station, result, _ = calibrated
    check = quick_check(station, result.calibration, fingerprint=result.fingerprint)
    assert check.ok and not check.problems
    assert check.homography_difference_px < 0.3
    assert check.blur_px_measured == pytest.approx(abs(check.blur_px_expected), abs=0.5)


def test_quick_check_asks_for_recalibration_after_the_camera_moved(calibrated):
    station, result, _ = calibrated
    model = station.virtual.model
    nudge = np.array([[1, 0, 3.0], [0, 1, -2.0], [0, 0, 1]]) @ np.array(model.misalignment)   # 3.6 px
    moved = dataclasses.replace(model, misalignment=tuple(tuple(float(v) for v in row) for row in nudge))
    with station_for(moved) as other:
        assert rig_fingerprint(other) == result.fingerprint    # nothing in the description changed
        with pytest.raises(CalibrationError, match="moved"):
            quick_check(other, result.calibration, fingerprint=result.fingerprint)


def test_quick_check_asks_for_recalibration_after_a_lens_change(calibrated):
    station, result, _ = calibrated
    # A 45 mm lens, entered in the configuration: refused by the fingerprint alone.
    with open_virtual_station("realistic", rig=dataclasses.replace(RIG, lens_focal_mm=45.0), sensor_px=SENSOR) as other:
        with pytest.raises(CalibrationError, match="fingerprint"):
            quick_check(other, result.calibration, fingerprint=result.fingerprint)
        # And the photos alone see it too.
        check = quick_check(other, result.calibration, raise_on_failure=False)
        assert not check.ok
    # Another copy of the same lens whose focus ring turns differently (a different helicoid
    # pitch): the same description, found by the photos.
    model = station.virtual.model
    changed = dataclasses.replace(model, lens=dataclasses.replace(model.lens, steps_per_mm=640.0))
    with station_for(changed) as other:
        assert rig_fingerprint(other) == result.fingerprint
        check = quick_check(other, result.calibration, fingerprint=result.fingerprint, raise_on_failure=False)
        assert any("screen is blurred by" in problem for problem in check.problems)
        assert any("magnification" in problem for problem in check.problems)
        with pytest.raises(CalibrationError, match="lens"):
            quick_check(other, result.calibration, fingerprint=result.fingerprint)


# ------------------------------------------------------------------------------- the paper's procedure
def test_focus_map_from_exact_distance_pairs_is_the_thin_lens_map():
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SMALL_SENSOR) as station:
        truth_map: ThinLensFocusMap = station.calibration.focus_map
        lens = station.virtual.model.lens
        limits = station.focus.limits
    pairs = []
    for distance in (500.0, 800.0, 1200.0, 3000.0):
        u_f = focus_for_distance_from_sensor_mm(distance, focal_mm=lens.focal_mm)
        pairs.append((distance, lens.extension_for_focus_mm(u_f) * lens.steps_per_mm + lens.backlash_steps / 2))
    focus_map = focus_map_from_distance_pairs(pairs, SMALL_RIG, backlash_steps=lens.backlash_steps,
                                              max_steps=limits.max_steps)
    assert focus_map.source == "autofocus at measured distances"
    for focus_m in (0.55, 0.8, 1.0, 1.7, 5.0, 50.0):
        assert abs(focus_map.steps_for_focus_mm(focus_m * 1000) - truth_map.steps_for_focus_mm(focus_m * 1000)) <= 1


def test_virtual_autofocus_pairs_give_a_focus_map_within_half_a_pixel():
    with open_virtual_station("realistic", rig=SMALL_RIG, sensor_px=SMALL_SENSOR) as station:
        lens = station.virtual.model.lens
        pairs = virtual_autofocus_pairs(station, [500.0, 700.0, 1500.0, 2500.0], station.calibration.response)
        for distance, steps in pairs:
            u_f = focus_for_distance_from_sensor_mm(distance, focal_mm=lens.focal_mm)
            exact = lens.extension_for_focus_mm(u_f) * lens.steps_per_mm + lens.backlash_steps / 2
            assert steps == pytest.approx(exact, abs=12)   # measured within 4 steps
        focus_map = focus_map_from_distance_pairs(pairs, SMALL_RIG, backlash_steps=lens.backlash_steps,
                                                  max_steps=station.focus.limits.max_steps)
        station.prepare()
        for p in np.linspace(focus_map.positions_steps[0] + 20, focus_map.positions_steps[-1], 15).round().astype(int):
            assert focus_map.coc_px_at(int(p)) == pytest.approx(true_blur_px(station, int(p)), abs=0.5)


# ------------------------------------------------------------------------------- end to end
def _cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    calibrate_command.add_arguments(parser)
    return calibrate_command.run(parser.parse_args(argv))


def test_cli_calibration_stored_loaded_and_shot_is_as_good_as_the_truth(tmp_path, gl_context, capsys):
    config = tmp_path / "config.toml"
    config.write_text("schema_version = 1\n[rig]\nscreen_width_px = 480\nscreen_height_px = 270\n"
                      f"screen_pitch_mm = {4 * 0.258}\n")
    folder = tmp_path / "calibration"
    common = ["--config", str(config), "--virtual-rig", "realistic", "--sensor-px", "600x400", "--seed", "3",
              "--out", str(folder)]
    assert _cli(common + ["--steps", "8", "--json"]) == 0
    assert '"fingerprint"' in capsys.readouterr().out
    assert (folder / "calibration.json").is_file() and list(folder.glob("gain-*.npz"))

    scene = load_scene("room-spheres")
    lens = VirtualLens(50.0, 1.8, scene.focus_m, 23.7)
    output = OutputFormat(width_px=240, height_px=160, sigma_px=2.0)
    reference = render_reference(gl_context, scene, lens, output, samples=48)
    quality = {}
    for name in ("truth", "measured"):
        with open_virtual_station("realistic", rig=SMALL_RIG, sensor_px=SMALL_SENSOR, seed=3) as station:
            if name == "measured":
                stored = load_calibration(folder, fingerprint=rig_fingerprint(station))
                assert isinstance(stored.calibration.focus_map, MeasuredFocusMap)
                station = dataclasses.replace(station, calibration=stored.calibration)
            result = ShotSession(station, ShotRequest(scene=scene, lens=lens, output=output), gl_context=gl_context).run()
            assert result.record["calibration_id"] == station.calibration.calibration_id
            quality[name] = peak_signal_noise_ratio(linear_to_srgb8(result.linear), linear_to_srgb8(reference))
    # Measured 32.34 dB with the measured calibration, 32.38 dB with the truth.
    assert quality["measured"] > quality["truth"] - 1.0
    assert quality["truth"] > 30.0

    # The quick check from the command line: passes on the same rig, fails on another lens.
    assert _cli(common + ["--check"]) == 0
    config.write_text(config.read_text() + "lens_f_number = 2.8\n")
    assert _cli(common + ["--check"]) == 1
    assert "recalibrate" in capsys.readouterr().err
