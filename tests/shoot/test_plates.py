"""Clean plates kept between shots (issue 13) on the virtual rig: the real session, Tic driver and
emulator, simulated display and camera; the stored grid against plates each shot photographs."""

import dataclasses
import json

import numpy as np
import pytest

from app.colour import linear_to_srgb8
from app.errors import CalibrationError
from app.optics import OutputFormat, Rig, VirtualLens
from app.shoot.plates import PlateKeeper, load_grid, refresh_plates_when_idle, save_grid
from app.shoot.session import ShotRequest, ShotSession
from app.shoot.station import open_virtual_station

OUTPUT = OutputFormat(width_px=240, height_px=160, sigma_px=2.0)
SENSOR = (600, 400)
SMALL_RIG = Rig(screen_width_px=480, screen_height_px=270, screen_pitch_mm=4 * 0.258)
BACKGROUNDS = ShotRequest(scene=None).background_colours()


def shoot(station, scene, gl_context, **request):
    request.setdefault("lens", VirtualLens(50.0, 2.8, scene.focus_m, 23.7))
    request.setdefault("output", OUTPUT)
    events = []
    session = ShotSession(station, ShotRequest(scene=scene, **request), on_event=events.append, gl_context=gl_context)
    return session, session.run(), events


def psnr_db(a, b) -> float:
    difference = linear_to_srgb8(np.clip(a, 0, 1)).astype(np.float64) - linear_to_srgb8(np.clip(b, 0, 1))
    return 10 * np.log10(255.0 ** 2 / np.mean(difference ** 2))


def photographed_layers(record) -> tuple[int, int]:
    """``(layers the camera photographs, layers with highlight frames)``: with issue 12's fidelity
    defaults a digital layer takes no photo and a bracketed one its highlight frames more (the
    second number: frames, not layers), so the photo counts
    below depend on the combination of both features."""
    return (len(record["plan"]["layers"]) - len(record["digital_layers"]),
            sum(h["frames"] for h in record["highlight_layers"]))


def test_a_fresh_station_photographs_its_own_plates_then_builds_the_grid_when_idle(scene, gl_context):
    with open_virtual_station("realistic", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        session, first, events = shoot(station, scene, gl_context)
        layers, bracketed = photographed_layers(first.record)     # issue 12 with issue 13: see the helper
        assert first.record["plates"]["source"] == "photographed"
        assert "no clean plates" in first.record["plates"]["reason"]
        assert first.record["photos"] == 4 * layers + bracketed
        # The operator sees why, while it happens.
        assert any("clean plates photographed in this shot" in getattr(e, "message", "") for e in events)

        assert refresh_plates_when_idle(station, BACKGROUNDS).startswith("refreshed: no clean plates")
        assert refresh_plates_when_idle(station, BACKGROUNDS) == "up to date"
        grid = station.plates.grid
        assert grid.positions_steps[0] == 0 and grid.positions_steps[-1] == station.calibration.focus_map.max_steps
        assert np.diff(grid.positions_steps).max() <= station.plates.spacing_steps

        # The plates checked by a check photo before the shots (as where the first photographed
        # layer fills the frame and leaves no empty area to check them on).
        session, second, _ = shoot(station, scene, gl_context, check_plates_in_layer=False)
        assert second.record["plates"]["source"] == "stored"
        layers, bracketed = photographed_layers(second.record)
        assert second.record["photos"] == 2 * layers + 1 + bracketed
        assert second.record["plates"]["checked_on"] == "check photo"
        assert second.record["plates"]["check_deviation"] < 0.01
        # At f/1.8 the first photographed layer (in front of focus) leaves most of the frame empty:
        # the shots alone, the plates checked on that layer's own photo.
        session, third, _ = shoot(station, scene, gl_context, lens=VirtualLens(50.0, 1.8, scene.focus_m, 23.7))
        layers, bracketed = photographed_layers(third.record)
        assert third.record["plates"]["source"] == "stored"
        assert third.record["photos"] == 2 * layers + bracketed
        assert third.record["plates"]["checked_on"] == "first layer's empty area"
        assert third.record["plates"]["check_deviation"] < 0.01


def test_reused_plates_give_the_same_picture_within_the_noise(scene, gl_context):
    with open_virtual_station("realistic", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        _, own_1, _ = shoot(station, scene, gl_context, reuse_plates=False)
        _, own_2, _ = shoot(station, scene, gl_context, reuse_plates=False)   # other noise (capture index)
        refresh_plates_when_idle(station, BACKGROUNDS)
        _, stored, _ = shoot(station, scene, gl_context)
    assert own_1.record["plates"]["source"] == own_2.record["plates"]["source"] == "photographed"
    assert stored.record["plates"]["source"] == "stored"
    noise_floor = psnr_db(own_1.linear, own_2.linear)       # two shots that differ only in camera noise
    reused = psnr_db(stored.linear, own_1.linear)
    assert reused > noise_floor - 0.5, (reused, noise_floor)


@pytest.mark.parametrize("in_layer", [True, False], ids=["on the first layer's photo", "by a check photo"])
def test_a_drifted_display_is_detected_and_the_shot_photographs_its_plates(scene, gl_context, in_layer):
    with open_virtual_station("realistic", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        refresh_plates_when_idle(station, BACKGROUNDS)
        display = station.display
        display.model = dataclasses.replace(display.model, brightness=0.96)   # the panel dimmed by 4 %
        lens = VirtualLens(50.0, 1.8, scene.focus_m, 23.7)     # its first layer leaves the frame empty enough
        session, shot, events = shoot(station, scene, gl_context, check_plates_in_layer=in_layer, lens=lens)
        layers, bracketed = photographed_layers(shot.record)      # issue 12 with issue 13: see the helper
        plates = shot.record["plates"]
        said = "differs from the stored clean plate"
        assert plates["source"] == "photographed"
        assert said in plates["reason"] and 0.03 < plates["check_deviation"] < 0.05
        assert plates["checked_on"] == ("first layer's empty area" if in_layer else "check photo")
        # Either way no photo is wasted: the layer's own photo checked, or the check photo became
        # the first layer's plate.
        assert shot.record["photos"] == 4 * layers + bracketed
        assert any(said in getattr(e, "message", "") for e in events)
        # The grid is rebuilt when idle, and then serves again.
        assert said in station.plates.needs_refresh(station, BACKGROUNDS)
        assert refresh_plates_when_idle(station, BACKGROUNDS).startswith("refreshed")
        _, again, _ = shoot(station, scene, gl_context, check_plates_in_layer=in_layer, lens=lens)
        assert again.record["plates"]["source"] == "stored"


def test_the_empty_area_must_be_large_enough_to_check_on():
    from app.shoot.plates import MIN_EMPTY_SHARE, empty_area_for_check

    support = np.zeros((160, 240), np.float32)
    support[60:100, 100:140] = 1.0                       # a small object
    empty = empty_area_for_check(support, camera_px_per_output_px=2.5)
    assert empty is not None and not empty[60:100, 100:140].any()
    # Kept away from the content by the stored plates' sampling (8 camera px) and the warp.
    assert not empty[52:108, 100:140].any() and not empty[60:100, 92:148].any() and empty[:40].all()
    support[:, :] = 1.0
    support[:8, :8] = 0.0                                 # a layer that fills the frame
    assert empty_area_for_check(support, camera_px_per_output_px=2.5) is None
    support[:] = 1.0
    support[:, :int(240 * MIN_EMPTY_SHARE * 0.8)] = 0.0  # a strip under the minimum share
    assert empty_area_for_check(support, camera_px_per_output_px=2.5) is None


def test_the_check_on_an_empty_area_sees_a_drift_and_ignores_the_content():
    from app.shoot.plates import drift

    rng = np.random.default_rng(1)
    stored = np.full((50, 75, 3), 0.2, np.float32) * (1 + 0.002 * rng.standard_normal((50, 75, 1))).astype(np.float32)
    output_from_stored = np.diag([240 / 75, 160 / 50, 1.0])
    photo = stored.copy()
    photo[15:35, 25:50] = 3.0                            # the layer's content: far brighter than the plate
    where = np.ones((160, 240), bool)
    where[40:120, 70:170] = False
    assert drift(photo, stored, output_from_stored=output_from_stored, output_size=(240, 160)) > 1.0
    assert drift(photo, stored, output_from_stored=output_from_stored, output_size=(240, 160), where=where) < 1e-3
    assert drift(photo * 0.97, stored, output_from_stored=output_from_stored, output_size=(240, 160),
                 where=where) == pytest.approx(0.03, abs=2e-3)


def test_a_grid_for_other_backgrounds_or_too_old_is_not_used(gl_context):
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        refresh_plates_when_idle(station, BACKGROUNDS)
        keeper = station.plates
        other = ShotRequest(scene=None, backgrounds=("black", "white")).background_colours()
        assert "other matting backgrounds" in keeper.usable_grid(station, other)[1]
        keeper.wall_clock = lambda: keeper.grid.created + keeper.max_age_s + 60
        assert "h old" in keeper.usable_grid(station, BACKGROUNDS)[1]
        keeper.enabled = False
        assert "turned off" in keeper.usable_grid(station, BACKGROUNDS)[1]


def test_the_grid_is_stored_with_the_calibration_and_checked_on_load(tmp_path):
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        keeper = PlateKeeper(tmp_path)
        station.plates = keeper
        assert keeper.grid is None
        refresh_plates_when_idle(station, BACKGROUNDS)
        files = sorted(p.name for p in tmp_path.iterdir())
        assert files[0].startswith("plates-") and files[0].endswith(".npz") and files[1] == "plates.json"
        again = PlateKeeper(tmp_path)          # a restarted kiosk
        assert again.usable_grid(station, BACKGROUNDS) == (again.grid, None)
        np.testing.assert_array_equal(again.grid.plates, keeper.grid.plates)
        # Saving again replaces the old file (nothing left behind).
        save_grid(tmp_path, dataclasses.replace(keeper.grid, created=keeper.grid.created + 1))
        assert len(list(tmp_path.glob("plates-*.npz"))) == 1
    document = json.loads((tmp_path / "plates.json").read_text())
    data_file = tmp_path / document["file"]
    data_file.write_bytes(data_file.read_bytes()[:-10])
    with pytest.raises(CalibrationError, match="damaged"):
        load_grid(tmp_path)
    # A damaged store does not stop the station: it shoots its own plates and rebuilds.
    keeper = PlateKeeper(tmp_path)
    assert keeper.grid is None and "damaged" in keeper.last_problem
    document["version"] = 99
    (tmp_path / "plates.json").write_text(json.dumps(document))
    with pytest.raises(CalibrationError, match="version 99"):
        load_grid(tmp_path)


def test_the_idle_hook_leaves_a_busy_station_alone():
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        with station.lock:                       # a shot is running
            assert refresh_plates_when_idle(station, BACKGROUNDS) == "busy"
        assert station.plates.grid is None


@pytest.mark.parametrize("size", [(376, 250), (123, 77)])
def test_a_plate_photo_is_linearised_and_reduced_in_one_pass_as_in_two(size):
    """The one-pass plate (the shot's plate check, the grid's photos) against the linear frame
    area-averaged by OpenCV: the same to float rounding where the factor divides the frame, and
    within OpenCV's dropped sub-1/1000 overlaps where it does not."""
    from app.compose.photometry import CameraResponse
    from app.errors import InvalidParameterError
    from app.shoot.plates import linearised_plate, reduce_plate

    response = CameraResponse.gamma(2.2)
    width, height = size[0] * 8 + (0 if size == (376, 250) else 5), size[1] * 8 + (0 if size == (376, 250) else 3)
    pixels = np.random.default_rng(4).integers(0, 256, (height, width, 3), dtype=np.uint8)
    one_pass = linearised_plate(response, pixels, 8)
    two_passes = reduce_plate(response.linearise(pixels), 8)
    assert one_pass.shape == two_passes.shape == (size[1], size[0], 3)
    np.testing.assert_allclose(one_pass, two_passes, rtol=0, atol=1e-6 if size == (376, 250) else 4e-4)
    with pytest.raises(InvalidParameterError, match="uint8"):
        linearised_plate(response, pixels.astype(np.float32), 8)
