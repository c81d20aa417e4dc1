"""End-to-end shots on the virtual rig at small sizes: the real session, renderer, Tic driver and
emulator, simulated camera; results held to the thin-lens reference and the pin-hole image."""

import threading

import cv2

import numpy as np
import pytest
from skimage.metrics import peak_signal_noise_ratio

from app.colour import linear_to_srgb8
from app.errors import CameraError, CancelledError, DeviceTimeoutError, DisplayError, FocusError, InfeasibleError
from app.optics import OutputFormat, Rig, VirtualLens
from app.render.layers import LayerRenderer
from app.render.reference import render_reference
from app.render.scene import load_scene
from app.shoot.events import PartialResult, ShotFailed, ShotFinished, ShotProgress
from app.shoot.session import ShotRequest, ShotSession
from app.shoot.station import open_virtual_station

OUTPUT = OutputFormat(width_px=240, height_px=160, sigma_px=2.0)
SENSOR = (600, 400)
# A small screen of the same physical size (a quarter of the pixels across, 4× the pitch): the
# same optics, a quicker simulation.
SMALL_RIG = Rig(screen_width_px=480, screen_height_px=270, screen_pitch_mm=4 * 0.258)


@pytest.fixture(scope="module")
def scene():
    return load_scene("room-spheres")


@pytest.fixture
def station():
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as s:
        yield s


def lens_for(scene, f_number=1.8):
    return VirtualLens(50.0, f_number, scene.focus_m, 23.7)


def shoot(station, scene, gl_context, *, events=None, cancel=None, **request):
    request.setdefault("lens", lens_for(scene))
    request.setdefault("output", OUTPUT)
    session = ShotSession(station, ShotRequest(scene=scene, **request), on_event=(events.append if events is not None else None),
                          cancel=cancel, gl_context=gl_context)
    return session, session.run()


def psnr(a, b):
    return peak_signal_noise_ratio(linear_to_srgb8(a), linear_to_srgb8(b))


def test_ideal_rig_agrees_with_the_thin_lens_reference(station, scene, gl_context):
    events = []
    session, result = shoot(station, scene, gl_context, events=events, clean_plates=True)
    reference = render_reference(gl_context, scene, lens_for(scene), OUTPUT, samples=96)
    with LayerRenderer(gl_context, scene, OUTPUT, lens_for(scene)) as renderer:
        pinhole, _ = renderer.render_pinhole()
    product_db = psnr(result.linear, reference)
    # Stated bound for this size and sigma (measured 33.0 dB; the pin-hole image 20.4 dB).
    assert product_db > 31.0
    assert product_db > psnr(pinhole, reference) + 8.0
    layers = len(session.plan.layers)
    partials = [e for e in events if isinstance(e, PartialResult)]
    assert [p.layers_done for p in partials] == list(range(1, layers + 1))
    progress = [e for e in events if isinstance(e, ShotProgress)]
    assert progress[-1].photo_number == progress[-1].photo_count == 4 * layers
    assert {p.phase for p in progress} >= {"planning", "rendering", "focusing", "showing", "capturing", "compositing"}
    assert isinstance(events[-1], ShotFinished)
    record = result.record
    assert record["photos"] == 4 * layers and len(record["plan"]["layers"]) == layers
    assert record["device_time_s"] > 0 and record["calibration_id"] == station.calibration.calibration_id
    assert any(t["step"] == "capture shot_1" for t in record["timings"])


def test_everything_sharp_look_reproduces_the_pinhole_image(station, scene, gl_context):
    lens = lens_for(scene, f_number=64.0)
    session, result = shoot(station, scene, gl_context, lens=lens, output=OutputFormat(width_px=240, height_px=160))
    assert len(session.plan.layers) == 1
    with LayerRenderer(gl_context, scene, OUTPUT, lens) as renderer:
        pinhole, _ = renderer.render_pinhole()
    # The rig is not perfectly sharp in focus: the anti-moire defocus (0.61 display px) and the
    # sensor's and the registration's resampling add about a 0.5 px Gaussian (measured 35 dB
    # against the pin-hole image so blurred, 28 dB against the sharp one).
    assert psnr(result.linear, cv2.GaussianBlur(pinhole, (0, 0), 0.5)) > 33.0
    assert psnr(result.linear, pinhole) > 26.0


def test_same_seed_same_image_and_noise_differs_by_seed(scene, gl_context):
    images = []
    for seed in (7, 7, 8):
        with open_virtual_station("realistic", rig=SMALL_RIG, sensor_px=SENSOR, seed=seed) as s:
            images.append(shoot(s, scene, gl_context, clean_plates=False)[1].image)
    np.testing.assert_array_equal(images[0], images[1])
    assert np.any(images[0] != images[2])


def test_camera_failing_at_photo_k_fails_cleanly_and_the_station_recovers(station, scene, gl_context):
    station.camera.fail_at_capture = 5
    events = []
    with pytest.raises(CameraError, match="capture 5"):
        shoot(station, scene, gl_context, events=events)
    failed = events[-1]
    assert isinstance(failed, ShotFailed) and not failed.cancelled and "USB" in failed.operator_message
    assert not station.display.frame.any()          # the screen was left dark
    station.camera.fail_at_capture = None
    _, result = shoot(station, scene, gl_context)    # the same station takes the next picture
    assert result.image.shape == (160, 240, 3)


def test_camera_hanging_times_out(station, scene, gl_context):
    station.camera.hang_at_capture = 2
    with pytest.raises(DeviceTimeoutError):
        shoot(station, scene, gl_context)


def test_motor_stall_is_a_focus_failure_and_the_next_shot_rehomes(station, scene, gl_context):
    station.prepare()
    station.virtual.tic.set_stalled(True)
    with pytest.raises(FocusError):
        shoot(station, scene, gl_context)
    station.virtual.tic.set_stalled(False)
    _, result = shoot(station, scene, gl_context)
    assert result.image.shape == (160, 240, 3)


def test_display_lost_mid_shot(station, scene, gl_context):
    station.display.fail_after = station.display.frames_shown + 3
    with pytest.raises(DisplayError, match="lost"):
        shoot(station, scene, gl_context)


def test_cancellation_stops_the_shot(station, scene, gl_context):
    cancel = threading.Event()
    events = []

    def watch(event):
        events.append(event)
        if isinstance(event, PartialResult):
            cancel.set()

    session = ShotSession(station, ShotRequest(scene=scene, lens=lens_for(scene), output=OUTPUT),
                          on_event=watch, cancel=cancel, gl_context=gl_context)
    with pytest.raises(CancelledError):
        session.run()
    assert isinstance(events[-1], ShotFailed) and events[-1].cancelled
    photos = [e.photo_number for e in events if isinstance(e, ShotProgress)]
    assert max(photos) < 4 * len(session.plan.layers)


def test_infeasible_look_is_refused_before_any_photo(station, scene, gl_context):
    with pytest.raises(InfeasibleError, match="screen px"):
        shoot(station, scene, gl_context, lens=VirtualLens(200.0, 1.0, scene.focus_m, 23.7))
    assert station.camera.captures == 0


def test_one_shot_at_a_time(station, scene, gl_context):
    station.lock.acquire()
    try:
        with pytest.raises(Exception, match="already running"):
            shoot(station, scene, gl_context)
    finally:
        station.lock.release()


def test_a_whole_shot_through_libgphoto2_matches_the_direct_one(scene, gl_context):
    """The same photos served by libgphoto2's virtual PTP camera and downloaded by the real gphoto2
    backend: the picture is bit-identical to the one from the simulation directly."""
    images = {}
    for camera in ("virtual", "gphoto2-virtual"):
        with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR, camera=camera) as s:
            _, result = shoot(s, scene, gl_context, clean_plates=False)
            images[camera] = result.image
            assert result.record["station"]["camera"] == s.camera.name
    np.testing.assert_array_equal(images["virtual"], images["gphoto2-virtual"])
