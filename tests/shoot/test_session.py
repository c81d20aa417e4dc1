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
from app.shoot.events import PartialResult, ShotFailed, ShotFinished, ShotProgress
from app.shoot.fidelity import FidelityOptions
from app.shoot.session import ShotRequest, ShotSession
from app.shoot.station import open_virtual_station

OUTPUT = OutputFormat(width_px=240, height_px=160, sigma_px=2.0)
SENSOR = (600, 400)
# A small screen of the same physical size (a quarter of the pixels across, 4× the pitch): the
# same optics, a quicker simulation.
SMALL_RIG = Rig(screen_width_px=480, screen_height_px=270, screen_pitch_mm=4 * 0.258)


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
    # Bounds 0.5 dB under what is measured at this size and sigma: 33.04 dB, the pin-hole image
    # 20.38 dB (so 12.66 dB better than it).
    assert product_db > 32.5
    assert product_db > psnr(pinhole, reference) + 12.1
    layers = len(session.plan.layers)
    partials = [e for e in events if isinstance(e, PartialResult)]
    assert [p.layers_done for p in partials] == list(range(1, layers + 1))
    progress = [e for e in events if isinstance(e, ShotProgress)]
    # Four photos per photographed layer (two shots, two plates), two more per layer with
    # highlight brackets, none for a digital one (issue 12).
    record = result.record
    photographed = layers - len(record["digital_layers"])
    expected_photos = 4 * photographed + sum(h["frames"] for h in record["highlight_layers"])
    assert progress[-1].photo_number == progress[-1].photo_count == expected_photos
    assert {p.phase for p in progress} >= {"planning", "rendering", "focusing", "showing", "capturing", "compositing"}
    assert isinstance(events[-1], ShotFinished)
    assert record["photos"] == expected_photos and len(record["plan"]["layers"]) == layers
    assert record["device_time_s"] > 0 and record["calibration_id"] == station.calibration.calibration_id
    assert any(t["step"] == "capture shot_1" for t in record["timings"])


def test_everything_sharp_look_photographed_reproduces_the_pinhole_image(station, scene, gl_context):
    lens = lens_for(scene, f_number=64.0)
    session, result = shoot(station, scene, gl_context, lens=lens, output=OutputFormat(width_px=240, height_px=160),
                            fidelity=FidelityOptions(digital_in_focus=False))
    assert len(session.plan.layers) == 1
    with LayerRenderer(gl_context, scene, OUTPUT, lens) as renderer:
        pinhole, _ = renderer.render_pinhole()
    # The rig is not perfectly sharp in focus: the anti-moire defocus (0.61 display px) and the
    # sensor's and the registration's resampling add about a 0.5 px Gaussian (measured 35.50 dB
    # against the pin-hole image so blurred, 27.50 dB against the sharp one; bounds 0.5 dB under).
    assert psnr(result.linear, cv2.GaussianBlur(pinhole, (0, 0), 0.5)) > 35.0
    assert psnr(result.linear, pinhole) > 27.0


@pytest.fixture(scope="module")
def reference(scene, _gl_session_context):
    return render_reference(_gl_session_context, scene, lens_for(scene), OUTPUT, samples=96)


def test_without_clean_plates_the_picture_holds_its_own_bound(station, scene, gl_context, reference):
    """The operator setting ``shot.clean_plates = false``: half the photos, backgrounds predicted
    from the calibration (measured 30.88 dB against the reference; bound 0.5 dB under)."""
    session, result = shoot(station, scene, gl_context, clean_plates=False)
    record = result.record
    photographed = len(session.plan.layers) - len(record["digital_layers"])   # issue 12: digital layers, brackets
    assert record["photos"] == 2 * photographed + sum(h["frames"] for h in record["highlight_layers"])
    assert record["clean_plates"] is False
    assert psnr(result.linear, reference) > 30.4


def test_the_aberrated_rig_shoots_with_and_without_plates(scene, gl_context, reference):
    """A 7-blade aperture, spherical aberration, cat's eye and longitudinal colour on the realistic
    rig: the shot runs through, and the picture stays near the thin-lens reference (measured
    32.49 dB with plates, 32.06 dB without; bounds 0.5 dB under)."""
    measured = {}
    with open_virtual_station("aberrated", rig=SMALL_RIG, sensor_px=SENSOR) as s:
        for plates in (True, False):
            _, result = shoot(s, scene, gl_context, clean_plates=plates)
            assert result.record["station"]["kind"] == "virtual (aberrated)"
            measured[plates] = psnr(result.linear, reference)
    assert measured[True] > 32.0 and measured[False] > 31.5


def test_everything_sharp_look_composited_digitally_beats_the_photographed_one(station, scene, gl_context):
    # Issue 12: a layer under a pixel of COC is composited from the renderer (each pixel blurred by
    # its own COC), not photographed: closer to the thin lens than the photographed layer.
    lens = lens_for(scene, f_number=64.0)
    output = OutputFormat(width_px=240, height_px=160)
    session, digital = shoot(station, scene, gl_context, lens=lens, output=output)
    assert [layer.digital for layer in session.plan.layers] == [True]
    assert digital.record["photos"] == 0 and digital.record["digital_layers"] == [session.plan.layers[0].index]
    _, photographed = shoot(station, scene, gl_context, lens=lens, output=output,
                            fidelity=FidelityOptions(digital_in_focus=False))
    # Against a reference that integrates each pixel's area (jittered views), as the digital
    # layer's jittered renders do: measured 40.1 vs 25.1 dB (against a centre-sampled reference,
    # which the single-render digital layer matched better, 31.3 vs 28.1).
    reference = render_reference(gl_context, scene, lens, output, samples=64, jitter=True)
    assert psnr(digital.linear, reference) > psnr(photographed.linear, reference) + 8.0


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


def test_an_uncalibrated_station_is_refused_before_any_photo(station, scene, gl_context):
    """A real station opened to be calibrated has the nominal calibration: shooting with it is
    refused, with the command that fixes it, and nothing moves or is photographed."""
    import dataclasses

    from app.errors import CalibrationError
    from app.shoot.calibration import nominal_calibration

    calibrated = station.calibration
    station.calibration = nominal_calibration(station.rig, calibrated.focus_map)
    with pytest.raises(CalibrationError, match="not calibrated") as refused:
        shoot(station, scene, gl_context)
    assert "python -m app calibrate" in str(refused.value)
    assert station.camera.captures == 0 and not station._homed      # nothing photographed, the motor not moved
    assert not station.display.frame.any()                          # the screen left dark (make_safe)
    station.calibration = dataclasses.replace(calibrated)
    _, result = shoot(station, scene, gl_context)
    assert result.image.shape == (160, 240, 3)


def test_a_camera_that_does_not_see_the_whole_picture_is_refused_before_any_photo(station, scene, gl_context):
    """The calibrated view made 1.6× tighter about the sensor's centre (the camera moved towards
    the screen): the output's corners fall off the sensor, so the shot is refused up front."""
    import dataclasses

    from app.compose.registration import scale_about

    calibrated = station.calibration
    centre = (SENSOR[0] / 2 - 0.5, SENSOR[1] / 2 - 0.5)
    station.calibration = dataclasses.replace(
        calibrated, camera_from_display=scale_about(1.6, centre) @ np.asarray(calibrated.camera_from_display))
    with pytest.raises(InfeasibleError, match="does not see the whole picture"):
        shoot(station, scene, gl_context)
    assert station.camera.captures == 0
    station.calibration = calibrated
    _, result = shoot(station, scene, gl_context)
    assert result.image.shape == (160, 240, 3)


@pytest.mark.parametrize("shift_px, sees", [((0.0, 0.0), True), ((18.0, 0.0), True), ((0.0, -12.0), True),
                                             ((19.0, 0.0), False), ((0.0, 13.0), False), ((-19.0, 0.0), False)])
def test_the_sensor_check_knows_where_the_corners_fall(shift_px, sees):
    """Output 96×64 onto a 240×160 sensor at 2 camera px per output px, centred, then shifted by
    s: at the tightest focus scale the check tries (lambda 0.95, the photo 1/0.95 larger about
    the sensor's centre) the corners fall at 119.5 + (s ± 95) / 0.95 and 79.5 + (s ± 63) / 0.95,
    inside 0…239 and 0…159 for |s| ≤ 18.5 px across and 12.5 px down."""
    from app.compose.photometry import CameraResponse
    from app.compose.shot_compositor import ShotCompositor
    from app.shoot.calibration import RigCalibration, ThinLensFocusMap
    from app.shoot.session import _check_camera_sees_picture

    camera_from_display = np.array([[2.0, 0, 24.5 + shift_px[0]], [0, 2.0, 16.5 + shift_px[1]], [0, 0, 1.0]])
    calibration = RigCalibration(camera_from_display=camera_from_display, response=CameraResponse.srgb(), gain=1.0,
                                 black_level=0.0, focus_map=ThinLensFocusMap(50.0, 100.0, 0, 10_000))
    compositor = ShotCompositor(output_size=(96, 64), output_from_display=np.eye(3), calibration=calibration,
                                backgrounds=((0, 0, 0.2), (0, 0.2, 0)), use_plates=False, camera_size=(240, 160))
    output = OutputFormat(width_px=96, height_px=64)
    if sees:
        _check_camera_sees_picture(compositor, output)
    else:
        with pytest.raises(InfeasibleError, match="does not see the whole picture"):
            _check_camera_sees_picture(compositor, output)
