"""The devices' overlap and the shot's time estimate (issue 13), on the virtual rig's modelled clock
(never wall time: this machine is shared and noisy)."""

import numpy as np
import pytest

from app.hardware.camera.base import CameraTiming
from app.optics import OutputFormat, Rig, VirtualLens
from app.shoot.events import ShotProgress
from app.shoot.plates import refresh_plates_when_idle
from app.shoot.session import ShotRequest, ShotSession
from app.shoot.station import open_virtual_station
from app.shoot.timing import PhotoStep, ShotTimer, trapezoid_move_s

OUTPUT = OutputFormat(width_px=240, height_px=160, sigma_px=2.0)
SENSOR = (600, 400)
SMALL_RIG = Rig(screen_width_px=480, screen_height_px=270, screen_pitch_mm=4 * 0.258)
#: The shooting screen's estimate must end within this fraction of the shot's real duration.
ESTIMATE_TOLERANCE = 0.10


def test_the_motion_model_agrees_with_the_emulated_tic():
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        station.prepare()
        timer = ShotTimer(station, overlap=True)
        for distance in (40, 300, 2500):
            start = station.focus.position
            before = station.clock.now()
            station.focus.move_and_wait(start + distance)
            took = station.clock.now() - before
            # The emulator integrates the Tic's motion step by step; the driver polls every 10 ms.
            assert took == pytest.approx(timer.move_s(distance), abs=0.015), distance
    assert trapezoid_move_s(4000, max_speed_steps_s=4000, max_accel_steps_s2=20000) == pytest.approx(1.2)
    assert trapezoid_move_s(200, max_speed_steps_s=4000, max_accel_steps_s2=20000) == pytest.approx(0.2)


@pytest.mark.parametrize("buffered", [True, False])
def test_a_photo_costs_its_exposure_plus_the_longest_wait_when_the_camera_buffers(buffered):
    timing = CameraTiming(shutter_lag_s=0.12, download_overhead_s=0.35, download_bytes_per_s=12e6, buffered=buffered)
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR, camera_timing=timing) as station:
        clock, display, camera = station.clock, station.display, station.camera
        frame = np.zeros((SMALL_RIG.screen_height_px, SMALL_RIG.screen_width_px, 3), np.uint8)
        settle = display.model.frame_s + display.model.settle_s
        exposure = timing.shutter_lag_s + station.virtual.model.sensor.shutter_s
        clock.wait_until(display.show_nowait(frame))
        first = camera.capture_overlapped()
        download = timing.download_s(first.metadata["file_bytes"])
        start = clock.now()
        clock.wait_until(display.show_nowait(frame))      # the next frame goes up during the download
        camera.capture_overlapped()
        camera.wait_idle()
        took = clock.now() - start
    if buffered:
        assert took == pytest.approx(max(settle, download) + exposure + download, abs=1e-6)
    else:
        assert took == pytest.approx(settle + exposure + download, abs=1e-6)


def test_a_highlight_frame_is_costed_long_and_sequential():
    """The model's arithmetic for issue 12's highlight frames against the sum written out: the frame
    waits for the previous download, is exposed T times longer and downloads before the next."""
    from app.shoot.timing import PhotoStep

    timing = CameraTiming(shutter_lag_s=0.12, download_overhead_s=0.35, download_bytes_per_s=12e6, buffered=True)
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR, camera_timing=timing) as station:
        timer = ShotTimer(station, overlap=True)
        timer.file_bytes = 0.3e6
        lag, exposure, download, settle = 0.12, timer.exposure_s, timer.download_s(), timer.settle_s
        plain = [PhotoStep(1, True, 0.0), PhotoStep(1, False, 0.0)]
        highlight = [PhotoStep(1, False, 0.0, exposure_factor=4.0, overlapped=False)]
        assert download > settle
        overlapped = (lag + exposure + settle) + (lag + exposure + download) + download
        assert timer.remaining_s(plain, download_pending=False) == pytest.approx(overlapped)
        assert timer.remaining_s(plain + highlight, download_pending=False) == pytest.approx(
            overlapped - download + download + lag + 4.0 * exposure + download)
        # Sequential devices: the same frame costs settle, lag, T x exposure and its download.
        timer.overlap = False
        assert timer.remaining_s(highlight, download_pending=False) == pytest.approx(settle + lag + 4.0 * exposure + download)


def test_a_layer_already_rendered_moved_to_and_settled_costs_only_its_exposure_and_download():
    """The estimate along a shot: once the layer is rendered (real-time clock: the host's time is
    spent) and the motor has arrived with its first frame up since before the move, its first photo
    waits for nothing; a highlight frame last leaves no download pending (it waited for its own)."""
    from app.shoot.timing import PhotoStep

    timing = CameraTiming(shutter_lag_s=0.12, download_overhead_s=0.35, download_bytes_per_s=12e6, buffered=True)
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR, camera_timing=timing) as station:
        timer = ShotTimer(station, overlap=True)
        timer.file_bytes = 0.3e6
        timer.realtime, timer.host_render_s = True, [0.4]
        lag, exposure, download, settle = 0.12, timer.exposure_s, timer.download_s(), timer.settle_s
        fresh = PhotoStep(1, True, 0.0)
        assert timer.remaining_s([fresh], download_pending=False) == pytest.approx(lag + exposure + settle + 0.4 + download)
        done = PhotoStep(1, True, 0.0, rendered=True, settled=True)
        assert timer.remaining_s([done], download_pending=False) == pytest.approx(lag + exposure + download)


def test_a_kept_look_s_layers_are_estimated_with_their_own_host_time():
    """A layer whose host time the look's last shot measured (ShotTimer.layer_render_s) is counted
    at it; another at the mean of the layers rendered so far."""
    from app.shoot.timing import PhotoStep

    timing = CameraTiming(shutter_lag_s=0.12, download_overhead_s=0.35, download_bytes_per_s=12e6, buffered=True)
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR, camera_timing=timing) as station:
        timer = ShotTimer(station, overlap=False)
        timer.file_bytes = 0.3e6
        timer.realtime, timer.host_render_s = True, [0.4]
        steps = [PhotoStep(1, True, 0.0), PhotoStep(2, True, 0.0)]
        plain = timer.remaining_s(steps, download_pending=False)
        timer.layer_render_s = {2: 1.5}
        assert timer.remaining_s(steps, download_pending=False) == pytest.approx(plain - 0.4 + 1.5)
        # Not on a clock that does not run in real time (the host's time is not the station's).
        timer.realtime = False
        assert timer.remaining_s(steps, download_pending=False) == pytest.approx(plain - 0.8)


def test_a_layer_expected_to_bracket_is_estimated_with_its_split_until_rendered():
    """A layer the pin-hole image expects to take highlight frames (``brackets_expected``) costs
    the mean host time and BRACKET_HOST_FACTOR of it more (its split and frames); a layer the
    look's last shot measured keeps its own figure; off the real-time clock the host costs nothing."""
    from app.shoot.timing import BRACKET_HOST_FACTOR, PhotoStep

    timing = CameraTiming(shutter_lag_s=0.12, download_overhead_s=0.35, download_bytes_per_s=12e6, buffered=True)
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR, camera_timing=timing) as station:
        timer = ShotTimer(station, overlap=False)
        timer.file_bytes = 0.3e6
        timer.realtime, timer.host_render_s = True, [0.4]
        plain = timer.remaining_s([PhotoStep(1, True, 0.0), PhotoStep(2, True, 0.0)], download_pending=False)
        flagged = [PhotoStep(1, True, 0.0), PhotoStep(2, True, 0.0, brackets_expected=True)]
        assert timer.remaining_s(flagged, download_pending=False) == pytest.approx(plain + BRACKET_HOST_FACTOR * 0.4)
        timer.layer_render_s = {2: 1.5}
        assert timer.remaining_s(flagged, download_pending=False) == pytest.approx(plain - 0.4 + 1.5)
        timer.realtime = False
        assert timer.remaining_s(flagged, download_pending=False) == pytest.approx(plain - 0.8)


def test_a_layer_made_ahead_overlaps_the_previous_layers_last_photo():
    """render_ahead: the next layer's host time (and a digital layer's before it) is waited for
    together with the last photo's settle and the previous download, not after the last photo; the
    first layer still to render is made before any photo."""
    from app.shoot.timing import PhotoStep

    timing = CameraTiming(shutter_lag_s=0.12, download_overhead_s=0.35, download_bytes_per_s=12e6, buffered=True)
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR, camera_timing=timing) as station:
        timer = ShotTimer(station, overlap=True)
        timer.file_bytes = 0.3e6
        timer.realtime, timer.host_render_s, timer.digital_render_s = True, [0.4], 0.7
        timer.layer_render_s = {3: 1.5}
        lag, exposure, download, settle = 0.12, timer.exposure_s, timer.download_s(), timer.settle_s
        shot = lag + exposure
        steps = [PhotoStep(1, True, 0.0), PhotoStep(1, False, 0.0), PhotoStep(3, True, 0.0), PhotoStep(3, False, 0.0)]
        # Without: layer 1 made, then its photos; the digital layer 2 and layer 3 after them.
        assert timer.remaining_s(steps, download_pending=False, digital_layers=1, digital_numbers=(2,)) == \
            pytest.approx(0.7 + (shot + settle + 0.4) + (shot + max(settle, download)) + (shot + max(settle + 1.5, download))
                          + (shot + max(settle, download)) + download)
        timer.render_ahead = True
        assert timer.remaining_s(steps, download_pending=False, digital_layers=1, digital_numbers=(2,)) == \
            pytest.approx((shot + settle + 0.4) + (shot + max(settle, download, 0.7 + 1.5)) + (shot + max(settle, download))
                          + (shot + max(settle, download)) + download)


def run_and_check_estimate(station, scene, gl_context, f_number=2.8, **request):
    events = []
    session = ShotSession(station, ShotRequest(scene=scene, lens=VirtualLens(50.0, f_number, scene.focus_m, 23.7),
                                               output=OUTPUT, **request), on_event=events.append, gl_context=gl_context)
    start = station.clock.now()
    result = session.run()
    duration = station.clock.now() - start
    progress = [e for e in events if isinstance(e, ShotProgress)]
    # From the first capture on (before it, the file size and the plates' source are guesses).
    first = next(i for i, e in enumerate(progress) if e.photo_number >= 1)
    worst = max(abs(e.elapsed_s + e.remaining_s - duration) / duration for e in progress[first:])
    assert worst <= ESTIMATE_TOLERANCE, (worst, duration, result.record["plates"])
    return result, duration


def test_the_remaining_time_ends_within_ten_percent_of_the_duration(scene, gl_context):
    with open_virtual_station("realistic", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        run_and_check_estimate(station, scene, gl_context)                              # photographs its plates
        run_and_check_estimate(station, scene, gl_context, overlap_devices=False)      # devices one after another
        refresh_plates_when_idle(station, BACKGROUNDS)
        # Stored plates, checked by a check photo (as where the first layer fills the frame).
        result, _ = run_and_check_estimate(station, scene, gl_context, check_plates_in_layer=False)
        assert result.record["plates"]["source"] == "stored"
        assert result.record["plates"]["checked_on"] == "check photo"
        # Stored plates checked on the first layer's own photo, a shared highlight frame and a
        # layer at its own gain (f/1.8: the estimate assumes no check photo until that layer is seen).
        result, _ = run_and_check_estimate(station, scene, gl_context, f_number=1.8)
        assert result.record["plates"]["checked_on"] == "first layer's empty area"
        assert [h["frames"] for h in result.record["highlight_layers"]] == [1] and result.record["layer_gains"]


def test_realtime_waits_overlap_the_hosts_work():
    """On a real-time clock a wait for an action that began earlier (a download) is shortened by
    what the host did meanwhile; a plain sleep is not."""
    import time

    from app.hardware.clock import VirtualClock

    clock = VirtualClock(realtime=True)
    clock.sleep(0.01)
    ends = clock.now() + 0.5
    time.sleep(0.4)                           # the host renders while the photo downloads
    wall = time.monotonic()
    clock.wait_until(ends)
    assert time.monotonic() - wall < 0.3      # about 0.1 s left; 0.5 s if the wait did not overlap
    assert clock.now() == pytest.approx(ends)


def test_a_download_runs_on_the_host_while_the_modelled_clock_stands_still():
    """A download starts at its exposure's end on the host too: the host renders (the modelled
    clock does not move), then the motor turns (it does), and the capture that waits for the
    download waits only for what is left of it on the host, not for what is left on the modelled
    clock since the motor's move."""
    import time

    from app.hardware.clock import VirtualClock

    clock = VirtualClock(realtime=True)
    exposed_host, exposed = time.monotonic(), clock.now()
    download = 0.5
    time.sleep(0.4)                           # the host renders the next layer
    clock.sleep(0.2)                          # then the focus moves (0.3 s of the download left on the model)
    wall = time.monotonic()
    clock.wait_until(exposed + download, host_deadline=exposed_host + download)
    assert time.monotonic() - wall < 0.15     # done on the host by now; 0.3 s if only the model's anchor counted
    assert clock.now() == pytest.approx(exposed + download)


BACKGROUNDS = ShotRequest(scene=None).background_colours()


@pytest.mark.parametrize("brackets", [True, False])
def test_the_estimate_counts_highlight_brackets_as_long_sequential_photos(scene, gl_context, brackets):
    """Issue 12's highlight frames are exposed T times longer and taken one after another; the
    estimate (whole schedule, and along the way) stays within the tolerance with them on and off."""
    from app.shoot.fidelity import FidelityOptions

    fidelity = FidelityOptions(highlight_brackets=brackets)
    with open_virtual_station("realistic", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        events = []
        session = ShotSession(station, ShotRequest(scene=scene, lens=VirtualLens(50.0, 1.8, scene.focus_m, 23.7),
                                                   output=OUTPUT, fidelity=fidelity),
                              on_event=events.append, gl_context=gl_context)
        start = station.clock.now()
        session.run()
        duration = station.clock.now() - start
        bracketed = [step for step in session._photo_steps if not step.overlapped]
        assert bool(bracketed) == brackets          # room-spheres' lights exceed the display's white
        assert all(step.exposure_factor >= 1.0 for step in bracketed)      # T is at least the base exposure
        # The whole schedule as the model sees it once every layer is known (from the start of
        # the first layer's photos: homing and the approach are measured apart).
        timer = ShotTimer(station, overlap=True)
        timer.file_bytes = station.typical_file_bytes
        homing_and_approach = sum(t.device_s for t in session.timings if t.step in ("homing", "approach"))
        predicted = timer.remaining_s(list(session._photo_steps), download_pending=False)
        # The model and the virtual devices share their figures: 2 % leaves room for the motor's
        # polling (the old model, highlight frames as ordinary photos, was 7 % low here).
        assert predicted == pytest.approx(duration - homing_and_approach, rel=0.02)
        progress = [e for e in events if isinstance(e, ShotProgress)]
        # Along the way, from the first capture on: layers not yet rendered count the highlight
        # frames the scene's all-in-focus image predicts for them.
        first = next(i for i, e in enumerate(progress) if e.photo_number >= 1)
        worst = max(abs(e.elapsed_s + e.remaining_s - duration) / duration for e in progress[first:])
        assert worst <= ESTIMATE_TOLERANCE, (worst, duration)


def test_a_host_slower_than_the_model_is_added_to_every_photo_left():
    """Virtual rig in real time: the measured host lag per photo is added to each photo left, beside
    the rendering per layer."""
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        timer = ShotTimer(station, overlap=True)
        timer.realtime = True
        photos = [PhotoStep(1, True, 0.0), PhotoStep(1, False, 0.0), PhotoStep(2, True, 100.0)]
        plain = timer.remaining_s(photos, download_pending=False)
        timer.saw_render(0.8)                       # rendering not hidden: added at each layer
        with_render = timer.remaining_s(photos, download_pending=False)
        assert with_render > plain
        timer.saw_host_excess(host_s=10.0, modelled_s=4.0, photos=4)      # 1.5 s a photo beyond the model
        assert timer.remaining_s(photos, download_pending=False) == pytest.approx(with_render + 3 * 1.5)
        assert station.host_excess_per_photo == pytest.approx(1.5)        # the next shot starts from it
        following = ShotTimer(station, overlap=True)
        assert following.host_excess_per_photo == pytest.approx(1.5)
        following.saw_host_excess(host_s=2.0, modelled_s=1.0, photos=1)     # one photo: the prior weighs 4
        assert following.host_excess_per_photo == pytest.approx((4 * 1.5 + 1.0) / 5)
        timer.saw_host_excess(host_s=3.0, modelled_s=4.0, photos=4)       # a host faster than the model adds nothing
        assert timer.remaining_s(photos, download_pending=False) == pytest.approx(with_render)
        # A digital in-focus layer still to render: several layer renders until one is measured.
        from app.shoot.timing import DIGITAL_RENDER_FACTOR, DIGITAL_VIEW_FACTOR

        assert timer.remaining_s(photos, download_pending=False, digital_layers=1) == pytest.approx(
            with_render + DIGITAL_RENDER_FACTOR * 0.8)
        # ... and each further jittered view (digital_jitter_views) a share of one more.
        jittered = ShotTimer(station, overlap=True, digital_views=8)
        jittered.realtime = True
        jittered.saw_render(0.8)
        jittered.host_excess_per_photo = None
        assert jittered.remaining_s(photos, download_pending=False, digital_layers=1) == pytest.approx(
            jittered.remaining_s(photos, download_pending=False) + (DIGITAL_RENDER_FACTOR + 7 * DIGITAL_VIEW_FACTOR) * 0.8)
        timer.saw_digital_render(2.5)
        assert timer.remaining_s(photos, download_pending=False, digital_layers=1) == pytest.approx(with_render + 2.5)


def test_a_plain_photo_is_priced_at_its_share_of_the_host_lag():
    """A clean plate or check photo (a plain frame: no convolution, a small file) costs the host
    ``plain_share`` of a photo with content, in the estimate and in what a shot measures."""
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        station.host_plain_share = 0.25
        timer = ShotTimer(station, overlap=True)
        timer.realtime = True
        shots = [PhotoStep(1, True, 0.0), PhotoStep(1, False, 0.0)]
        plates = [PhotoStep(1, True, 0.0, plain=True), PhotoStep(1, False, 0.0, plain=True)]
        base_shots = timer.remaining_s(shots, download_pending=False)
        base_plates = timer.remaining_s(plates, download_pending=False)
        # 2 photos with content and 2 plates took 5 s beyond the model: 2 s per photo with content.
        timer.saw_host_excess(host_s=9.0, modelled_s=4.0, photos=4, plain=2)
        assert timer.host_excess_per_photo == pytest.approx(5.0 / 2.5)
        assert timer.remaining_s(shots, download_pending=False) == pytest.approx(base_shots + 2 * 2.0)
        assert timer.remaining_s(plates, download_pending=False) == pytest.approx(base_plates + 2 * 0.5)


def test_the_schedule_marks_the_plates_and_the_check_photo_plain(scene, gl_context):
    """The session's photo steps: a layer's plates (photographed in the shot) are plain, its shots
    not; with stored plates only a check photo (where the first layer's own area cannot check
    them) is."""
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        request = ShotRequest(scene=scene, lens=VirtualLens(50.0, 2.8, scene.focus_m, 23.7), output=OUTPUT)
        session = ShotSession(station, request, gl_context=gl_context)
        assert session.run().record["plates"]["source"] == "photographed"
        for number in sorted({step.layer_number for step in session._photo_steps}):
            own = [step.plain for step in session._photo_steps if step.layer_number == number]
            assert own[:4] == [True, True, False, False] and not any(own[4:])
        refresh_plates_when_idle(station, request.background_colours())
        stored = ShotSession(station, request, gl_context=gl_context)
        assert stored.run().record["plates"]["source"] == "stored"
        plain = [step.plain for step in stored._photo_steps]
        assert plain == [bool(stored._check_photo)] + [False] * (len(plain) - 1)


@pytest.mark.parametrize("realtime", [False, True])
def test_the_session_measures_the_host_lag_only_in_real_time(scene, gl_context, realtime):
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR, realtime=realtime) as station:
        events = []
        ShotSession(station, ShotRequest(scene=scene, lens=VirtualLens(50.0, 2.8, scene.focus_m, 23.7), output=OUTPUT),
                    on_event=events.append, gl_context=gl_context).run()
        progress = [e for e in events if isinstance(e, ShotProgress)]
        if realtime:
            # Measured (≥ 0 by construction; its size depends on the host), and the screen's elapsed
            # time is the host's, which is at least the modelled time of the shot so far.
            assert station.host_excess_per_photo is not None and station.host_excess_per_photo >= 0.0
        else:
            assert station.host_excess_per_photo is None
        assert all(b.elapsed_s >= a.elapsed_s for a, b in zip(progress, progress[1:]))


def test_a_real_time_virtual_station_starts_from_one_photos_simulation():
    """Before its first shot has measured anything, a virtual station in real time knows what one
    photo's simulation costs the host (the estimate's first figure for the lag per photo): all of
    it where the camera blocks until its file is on the host, only what exceeds the modelled
    download where the body buffers (the camera's thread makes the file meanwhile); an instant one
    adds nothing for the host."""
    blocking = CameraTiming(shutter_lag_s=0.12, download_overhead_s=0.35, download_bytes_per_s=12e6, buffered=False)
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR, realtime=True, camera_timing=blocking) as station:
        assert station.host_excess_per_photo is not None and station.host_excess_per_photo > 0.0
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR, realtime=True) as station:
        # A 600 x 400 photo's simulation takes a few ms, its download at least the 0.35 s overhead.
        assert station.host_excess_per_photo == 0.0
        assert station.virtual.display.frames_shown == 0          # timed off the display: nothing shown
        assert ShotTimer(station, overlap=True).host_excess_per_photo == station.host_excess_per_photo
        # A plain frame's (a plate's) share of one with content: timed, so only its range is
        # certain here (0.84 measured on a quiet host; a loaded one gave 1, the clamp).
        assert 0.0 < station.host_plain_share <= 1.0
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        assert station.host_excess_per_photo is None and station.host_plain_share == 1.0
