"""The virtual camera makes its photos on a thread of its own (issue 13: the virtual rig at least
as fast as the real one). What it records is taken at the exposure, on the caller's thread; the
file is made later. These tests hold it to the photo the same capture makes in line."""

import numpy as np
import pytest

from app.errors import CameraError
from app.hardware.camera.base import CameraSettings, PendingFrame
from app.hardware.virtual.sensor import decode_jpeg
from app.optics.lens import Rig
from app.shoot.station import open_virtual_station

SENSOR = (600, 400)
SMALL_RIG = Rig(screen_width_px=480, screen_height_px=270, screen_pitch_mm=4 * 0.258)


def _frame(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    frame = np.zeros((SMALL_RIG.screen_height_px, SMALL_RIG.screen_width_px, 3), np.uint8)
    frame[60:200, 100:380] = rng.integers(0, 256, (140, 280, 3), dtype=np.uint8)
    return frame


def _in_line(station, frame, capture_index, *, exposure_scale=1.0):
    """The photo the virtual rig makes of ``frame`` with the lens as it stands, made here and now."""
    virtual = station.virtual
    rgb, _ = virtual.photograph(capture_index=capture_index, exposure_scale=exposure_scale, frame=frame)
    return decode_jpeg(virtual.model.sensor.encode_jpeg(rgb))


@pytest.mark.parametrize("preset", ["ideal", "realistic"])
def test_a_pending_photo_is_what_the_display_showed_at_its_exposure(preset):
    """The display changes and the motor turns right after the exposure, before the camera's thread
    has made the file: the photo is still of the frame and the focus at the exposure, bit for bit
    the one made in line (noise included: its stream is the capture's own)."""
    with open_virtual_station(preset, rig=SMALL_RIG, sensor_px=SENSOR) as station:
        station.prepare()                                        # the motor energised and homed
        first, second = _frame(1), _frame(2)
        station.clock.wait_until(station.display.show_nowait(first))
        steps = station.focus.position
        shaft = station.virtual.tic.true_position_steps
        expected = _in_line(station, first, 0)
        pending = station.camera.capture_pending()
        assert isinstance(pending, PendingFrame)
        station.display.show_nowait(second)                    # the next frame goes up at once
        station.focus.move_and_wait(steps + 400)               # and the focus moves on
        photo = pending.result()
        np.testing.assert_array_equal(photo.pixels, expected)
        assert photo.metadata["motor_steps"] == shaft != station.virtual.tic.true_position_steps
        assert pending.result() is photo                         # asked again: the same frame


def test_pending_photos_keep_the_modelled_times_of_photos_made_in_line():
    """Two stations, the same captures: one takes each frame whole before going on, the other
    goes on while the files are made. The clock reads the same at every step (a download starts at
    the end of its exposure and lasts what its file's size says)."""
    readings = []
    for pending in (False, True):
        with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as station:
            clock, camera, times, photos = station.clock, station.camera, [], []
            for k in range(3):
                clock.wait_until(station.display.show_nowait(_frame(k)))
                frame = camera.capture_pending() if pending else PendingFrame.complete(camera.capture_overlapped())
                photos.append(frame)
                times.append(clock.now())
            camera.wait_idle()
            times.append(clock.now())
            readings.append((times, [p.result().pixels for p in photos], [p.metadata["file_bytes"] for p in photos]))
    (times_a, pixels_a, sizes_a), (times_b, pixels_b, sizes_b) = readings
    assert times_a == pytest.approx(times_b, abs=1e-12)
    assert sizes_a == sizes_b
    for a, b in zip(pixels_a, pixels_b):
        np.testing.assert_array_equal(a, b)


def test_a_longer_exposure_set_before_the_capture_is_the_one_recorded():
    """The exposure time is read at the capture: set back right after it, the photo keeps it."""
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        camera, frame = station.camera, _frame(5)
        station.clock.wait_until(station.display.show_nowait(frame))
        base = station.virtual.model.sensor.shutter_s
        camera.configure(CameraSettings(shutter_s=4 * base))
        pending = camera.capture_pending()
        camera.configure(CameraSettings())
        photo = pending.result()
        assert photo.metadata["shutter_s"] == pytest.approx(4 * base)
        np.testing.assert_array_equal(photo.pixels, _in_line(station, frame, 0, exposure_scale=4.0))


def test_a_file_cut_short_fails_where_its_pixels_are_wanted_and_the_camera_goes_on():
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        camera = station.camera
        station.clock.wait_until(station.display.show_nowait(_frame(3)))
        camera.corrupt_at_capture = camera.captures
        broken = camera.capture_pending()
        camera.corrupt_at_capture = None
        with pytest.raises(CameraError):
            broken.result()
        with pytest.raises(CameraError):
            broken.result()                         # the same error again, not a second decode
        assert camera.capture().pixels.shape == (SENSOR[1], SENSOR[0], 3)


def test_a_closed_camera_takes_no_pending_photo_and_its_thread_ends():
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        camera = station.camera
        pending = camera.capture_pending()
        camera.close()
        assert pending.result().pixels.shape == (SENSOR[1], SENSOR[0], 3)    # made before the close
        assert camera._executor is None
        with pytest.raises(CameraError, match="closed"):
            camera.capture_pending()


def test_in_real_time_a_download_runs_on_while_the_host_computes():
    """Real time: the host computes longer than the download after a capture (a layer's render),
    then the motor turns: the next capture does not wait for the download again (it ran on the
    host meanwhile), while the modelled clock still spends it."""
    import time

    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR, realtime=True) as station:
        clock, camera = station.clock, station.camera
        clock.wait_until(station.display.show_nowait(_frame(1)))
        first = camera.capture_pending()
        exposed = clock.now()
        download = station.virtual.model.sensor.download_s(first.metadata["file_bytes"])
        time.sleep(download + 0.1)             # the host renders
        clock.sleep(0.05)                       # the motor turns
        wall = time.monotonic()
        camera.wait_idle()
        assert time.monotonic() - wall < 0.1 < download
        assert clock.now() == pytest.approx(exposed + download)


def test_in_real_time_the_pixels_reach_the_host_at_the_end_of_the_download():
    """Real time: the host cannot have a photo's pixels before its modelled download ends (the
    simulation makes the file sooner on a fast host): the compositor waits for them as a real
    station's does, so the work after the last capture is measured from there."""
    import time

    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR, realtime=True) as station:
        clock, camera = station.clock, station.camera
        clock.wait_until(station.display.show_nowait(_frame(2)))
        pending = camera.capture_pending()
        exposed = time.monotonic()
        download = station.virtual.model.sensor.download_s(pending.metadata["file_bytes"])
        assert pending.result().pixels.shape == (SENSOR[1], SENSOR[0], 3)
        assert time.monotonic() - exposed >= download - 0.02
