"""The virtual rig: screen, lens, camera and focus motor simulated behind the real interfaces.

The display is a :class:`~app.hardware.virtual.display.VirtualDisplay`; the focus motor is the
real Tic driver (:class:`app.hardware.focus.tic.TicFocusDrive`) talking I²C bytes to the Tic
emulator; the lens's helicoid follows the emulated motor shaft (with backlash); the camera
(:class:`VirtualCamera`) photographs whatever the display shows through the lens as it stands:
what the sensor sees is taken at the exposure, and the photo is simulated on the camera's own
thread, as a body makes its file while the host goes on.
Every action spends its modelled duration on the rig's clock, so a shot's timings predict the
real station's.

``VirtualRigModel.preset(name)`` gives the standard rigs: ``ideal`` (disc PSF, no noise, no
vignetting, aligned), ``realistic`` (noise, natural vignetting, a misaligned camera) and
``aberrated`` (realistic plus a 7-blade aperture, spherical aberration, cat's eye and
longitudinal colour).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from app.errors import CameraError, DeviceTimeoutError, FocusError, InvalidParameterError
from app.hardware.camera.base import Camera, CameraFrame, CameraSettings, PendingFrame
from app.hardware.clock import Clock, VirtualClock
from app.hardware.virtual.display import DisplayModel, VirtualDisplay
from app.hardware.virtual.imaging import blurred_screen, misalignment_homography
from app.hardware.virtual.lens import Helicoid, LensModel
from app.hardware.virtual.sensor import SensorModel, decode_jpeg
from app.optics.lens import Rig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class VirtualRigModel:
    """Everything physical about a virtual station."""

    rig: Rig = field(default_factory=Rig)
    display: DisplayModel = field(default_factory=DisplayModel)
    lens: LensModel = field(default_factory=LensModel)
    sensor: SensorModel = field(default_factory=SensorModel)
    misalignment: tuple | None = None   # 3×3 homography in camera px (row-major nested tuples)
    noise: bool = True
    seed: int = 0
    # The camera simulated this many sensor rows at a time (warp, vignetting, noise, tone curve):
    # the same pixels and noise as the whole frame at once (0), without its float32 temporaries
    # (2 × 72 MB at 3008 × 2000).
    band_rows: int = 250

    def __post_init__(self):
        # numpy's generators take seeds 0 .. 2^128-1; a negative one fails deep inside a capture.
        if isinstance(self.band_rows, bool) or not isinstance(self.band_rows, int) or self.band_rows < 0:
            raise InvalidParameterError(f"band_rows must be a whole number of sensor rows (0: the whole frame), "
                                        f"got {self.band_rows!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2**63:
            raise InvalidParameterError(f"the virtual camera's noise seed must be an integer from 0 to 2^63-1, "
                                        f"got {self.seed!r}")
        if abs(self.rig.lens_focal_mm - self.lens.focal_mm) > 1e-9 or abs(self.rig.lens_f_number - self.lens.f_number) > 1e-9:
            raise InvalidParameterError(
                f"the rig description's lens ({self.rig.lens_focal_mm} mm f/{self.rig.lens_f_number}) differs from "
                f"the simulated lens ({self.lens.focal_mm} mm f/{self.lens.f_number})")
        if abs(self.rig.screen_pitch_mm - self.display.pitch_mm) > 1e-12:
            raise InvalidParameterError("the rig description's screen pitch differs from the simulated display's")

    @staticmethod
    def preset(name: str, *, rig: Rig | None = None, sensor_px: tuple[int, int] | None = None, seed: int = 0,
               **display_options) -> "VirtualRigModel":
        rig = rig or Rig()
        lens = LensModel(focal_mm=rig.lens_focal_mm, f_number=rig.lens_f_number, min_focus_m=rig.min_focus_m)
        sensor = SensorModel(width_mm=rig.sensor_width_mm, height_mm=rig.sensor_height_mm)
        if sensor_px:
            sensor = dataclasses.replace(sensor, width_px=sensor_px[0], height_px=sensor_px[1])
        display = DisplayModel(width_px=rig.screen_width_px, height_px=rig.screen_height_px,
                               pitch_mm=rig.screen_pitch_mm, **display_options)
        if name == "ideal":
            return VirtualRigModel(rig, display, lens, dataclasses.replace(sensor, natural_vignetting=False,
                                                                          jpeg_quality=100),
                                   noise=False, seed=seed)
        misaligned = misalignment_homography(rotation_deg=0.35, shift_px=(0.012 * sensor.width_px, -0.008 * sensor.height_px),
                                             tilt=(1.5e-6 * 3008 / sensor.width_px, -1.0e-6 * 3008 / sensor.width_px),
                                             size=(sensor.width_px, sensor.height_px))
        as_tuple = tuple(tuple(float(v) for v in row) for row in misaligned)
        if name == "realistic":
            return VirtualRigModel(rig, display, lens, sensor, misalignment=as_tuple, noise=True, seed=seed)
        if name == "aberrated":
            lens = dataclasses.replace(lens, aperture_blades=7, blade_rotation_deg=10.0, spherical_aberration=0.4,
                                       cats_eye=0.35, longitudinal_colour_mm=0.02)
            return VirtualRigModel(rig, display, lens, sensor, misalignment=as_tuple, noise=True, seed=seed)
        raise InvalidParameterError(f"unknown virtual rig {name!r}; choose ideal, realistic or aberrated")


@dataclass(frozen=True)
class SensorView:
    """What one exposure records (:meth:`VirtualStation.what_the_sensor_sees`): the display's frame
    and panel, the lens's extension (mm), the motor's shaft position and the station clock's time
    at the exposure."""

    frame: np.ndarray
    panel: DisplayModel
    extension_mm: float
    motor_steps: int
    time_s: float


class VirtualCamera(Camera):
    """A camera that photographs the virtual display through the virtual lens."""

    name = "virtual camera"

    def __init__(self, station: "VirtualStation"):
        self.station = station
        self.settings = CameraSettings()
        self.captures = 0
        self.fail_at_capture: int | None = None      # fault injection: capture number k (0-based) fails
        self.hang_at_capture: int | None = None      # fault injection: capture k never returns in time
        self.corrupt_at_capture: int | None = None   # fault injection: capture k's file arrives cut short
        self.last_jpeg: bytes | None = None
        self._ready_at = 0.0                         # station clock: the last download is done
        self._making = None                          # the last capture's file being made, and its exposure's end
        self._ready_host: float | None = None        # time.monotonic(): the last download is done (real time)
        self._executor: ThreadPoolExecutor | None = None   # the body's processor (one file at a time)
        self._closed = False

    def configure(self, settings: CameraSettings) -> None:
        self.settings = settings

    def capture(self, *, timeout_s: float = 20.0) -> CameraFrame:
        frame = self.capture_overlapped(timeout_s=timeout_s)
        self.wait_idle()
        return frame

    def wait_idle(self) -> None:
        self._file_made()
        self.station.clock.wait_until(self._ready_at, host_deadline=self._ready_host)

    def _file_made(self) -> None:
        """Wait for the body to have made the last capture's file: its size says when its modelled
        download ends (a capture's download starts at the end of its exposure)."""
        making, self._making = self._making, None
        if making is not None:
            future, exposed_at, exposed_host = making
            jpeg, _ = future.result()
            download = self.station.model.sensor.download_s(len(jpeg))
            self._ready_at = exposed_at + download
            self._ready_host = exposed_host + download

    def capture_overlapped(self, *, timeout_s: float = 20.0) -> CameraFrame:
        """Exposure now; the download's modelled time runs on after the return when the body
        buffers its captures (``SensorModel.buffered``): the next capture first waits for it. The
        pixels are what the camera will deliver (from what the display showed during the
        exposure)."""
        return self.capture_pending(timeout_s=timeout_s).result()

    def capture_pending(self, *, timeout_s: float = 20.0) -> PendingFrame:
        """:meth:`capture_overlapped` whose photo is simulated on the camera's own thread, as a real
        body develops and encodes its file on its own processor: what the sensor sees (the frame
        on show, the panel, the lens as it stands) is taken now, on the calling thread; the optics,
        the sensor and the JPEG file are made behind the host's next work, one capture after
        another in order; the pending frame's :meth:`~PendingFrame.result` decodes the file on the
        thread that wants the pixels (the host's work on a real station). The photo, its file and
        every modelled time are the same as made in line."""
        if self._closed:
            raise CameraError("the camera is closed")
        self.wait_idle()
        k = self.captures
        self.captures += 1
        if self.fail_at_capture is not None and k == self.fail_at_capture:
            raise CameraError(f"capture {k} failed: the camera did not answer (simulated unplug)",
                              remedy="check the camera's USB cable and battery")
        if self.hang_at_capture is not None and k == self.hang_at_capture:
            self.station.clock.sleep(timeout_s)
            raise DeviceTimeoutError(f"capture {k} did not finish within {timeout_s:g} s")
        model = self.station.model
        clock = self.station.clock
        # ``settings.shutter_s`` sets the exposure time; the sensor's ``exposure`` is what its
        # nominal ``shutter_s`` collects, and the signal scales with the time (calibration's
        # exposure bracketing). ``None`` keeps the nominal time.
        shutter_s = model.sensor.shutter_s if self.settings.shutter_s is None else float(self.settings.shutter_s)
        if not shutter_s > 0:
            raise InvalidParameterError(f"shutter_s must be positive, got {self.settings.shutter_s!r}")
        clock.sleep(model.sensor.shutter_lag_s + shutter_s)
        exposed_host = time.monotonic()       # the download runs from here, on the host too (real time)
        seen = self.station.what_the_sensor_sees()
        cut_short = self.corrupt_at_capture is not None and k == self.corrupt_at_capture

        def make_file() -> tuple[bytes, dict]:
            rgb, metadata = self.station.photograph(capture_index=k, exposure_scale=shutter_s / model.sensor.shutter_s,
                                                    seen=seen)
            jpeg = model.sensor.encode_jpeg(rgb)
            if cut_short:
                jpeg = jpeg[:len(jpeg) // 2]             # a transfer broken off half-way
            self.last_jpeg = jpeg
            metadata.update(shutter_s=shutter_s, file_bytes=len(jpeg), camera=self.name)
            return jpeg, metadata

        future = self._processor().submit(make_file)
        self._making = (future, seen.time_s, exposed_host)
        if not model.sensor.buffered:
            self.wait_idle()

        def delivered() -> CameraFrame:
            jpeg, metadata = future.result()
            if clock.realtime:
                # The file reaches the host at the end of its modelled download, not when the
                # simulation has made it: the compositor waits for it as a real station's would.
                delay = exposed_host + model.sensor.download_s(len(jpeg)) - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            return CameraFrame(pixels=decode_jpeg(jpeg), linear=False, metadata=dict(metadata))

        return PendingFrame(delivered, metadata=lambda: dict(future.result()[1]))

    def _processor(self) -> ThreadPoolExecutor:
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="virtual-camera")
        return self._executor

    def close(self) -> None:
        self._closed = True
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None


class VirtualCameraThroughGphoto2(Camera):
    """The virtual rig's photographs passed through libgphoto2's own virtual PTP camera: each
    capture renders what the virtual camera sees, hands it to
    :class:`app.hardware.camera.gphoto2_virtual.GphotoVirtualCamera`, and returns what libgphoto2
    downloaded, so a whole shot runs through the real gphoto2 backend and PTP stack."""

    name = "virtual rig through libgphoto2"

    def __init__(self, station: "VirtualStation"):
        from app.hardware.camera.gphoto2_virtual import GphotoVirtualCamera

        self.station = station
        self.captures = 0
        self.settings = CameraSettings()
        sensor = station.model.sensor
        self._inner = GphotoVirtualCamera(self._next_frame, frame_shape=(sensor.height_px, sensor.width_px, 3),
                                          quality=sensor.jpeg_quality, clock=station.clock)

    def _shutter_s(self) -> float:
        return self.settings.shutter_s or self.station.model.sensor.shutter_s

    def _next_frame(self) -> np.ndarray:
        # The exposure time scales the signal, as on VirtualCamera (highlight brackets use it).
        scale = self._shutter_s() / self.station.model.sensor.shutter_s
        rgb, _ = self.station.photograph(capture_index=self.captures, exposure_scale=scale)
        return rgb

    def configure(self, settings: CameraSettings) -> None:
        self.settings = settings
        self._inner.configure(settings)

    def capture(self, *, timeout_s: float = 20.0) -> CameraFrame:
        sensor = self.station.model.sensor
        self.station.clock.sleep(sensor.shutter_lag_s + self._shutter_s())
        frame = self._inner.capture(timeout_s=timeout_s)
        frame.metadata["shutter_s"] = self._shutter_s()
        self.captures += 1
        self.station.clock.sleep(sensor.download_s(int(frame.metadata.get("file_bytes", frame.pixels.nbytes // 8))))
        return frame

    def close(self) -> None:
        self._inner.close()


class _SamplingBus:
    """Passes I²C transfers to the Tic emulator and, after each, lets the helicoid follow the
    motor shaft (the driver polls while it waits, so the ring is sampled along every move)."""

    def __init__(self, emulator, helicoid: Helicoid):
        self.emulator = emulator
        self.helicoid = helicoid

    def i2c_rdwr(self, *msgs):
        try:
            return self.emulator.i2c_rdwr(*msgs)
        finally:
            self.helicoid.follow(self.emulator.true_position_steps)


class VirtualStation:
    """One virtual rig's devices: ``display``, ``focus`` (the real Tic driver on the emulator),
    ``camera``, sharing one ``clock``."""

    def __init__(self, model: VirtualRigModel | None = None, *, clock: Clock | None = None,
                 camera: str = "virtual"):
        from app.hardware.focus.virtual import virtual_focus_drive

        self.model = model or VirtualRigModel.preset("ideal")
        self.clock = clock or VirtualClock()
        self.display = VirtualDisplay(self.model.display, self.clock)
        from app.hardware.virtual.imaging import DefocusMemo

        self._defocus_memo = DefocusMemo()
        self._optics_lock = threading.Lock()
        self.helicoid = Helicoid(self.model.lens)
        lens = self.model.lens
        # The drive may go a little past the close-focus stop (the ring then stops, the motor
        # would slip): the limits leave room for the backlash on top of the lens's travel.
        self.focus, self.tic = virtual_focus_drive(
            self.clock, travel_steps=lens.travel_steps + 2 * lens.backlash_steps,
            bus_wrapper=lambda emulator: _SamplingBus(emulator, self.helicoid))
        # The appliance's heartbeat thread, in virtual time: the Tic's command timeout never trips
        # while the application is alive.
        self._heartbeat = self.clock.call_every(0.25, self._keep_alive) if isinstance(self.clock, VirtualClock) else None
        if camera == "virtual":
            self.camera = VirtualCamera(self)
        elif camera == "gphoto2-virtual":
            self.camera = VirtualCameraThroughGphoto2(self)
        else:
            raise InvalidParameterError(f"the virtual rig's camera is 'virtual' or 'gphoto2-virtual', got {camera!r}")

    def _keep_alive(self) -> None:
        # As the appliance's heartbeat thread: a failing heartbeat is logged, not raised into
        # whichever device happens to be spending virtual time (the next focus call reports it).
        try:
            self.focus.keep_alive()
        except FocusError as e:
            log.warning("focus heartbeat failed: %s", e)

    @property
    def standard_magnification(self) -> float:
        """Magnification with the lens focused on the screen (eq 15)."""
        from app.optics.physical import standard_setting_mm

        u_s, v_s = standard_setting_mm(focal_mm=self.model.lens.focal_mm,
                                       sensor_to_screen_mm=self.model.rig.sensor_to_screen_mm)
        return v_s / u_s

    # -- what the camera sees -------------------------------------------------------------
    def what_the_sensor_sees(self, frame: np.ndarray | None = None) -> "SensorView":
        """What an exposure now records, taken apart from making the photo (the camera's thread
        makes it later): the frame on show (or ``frame``), the panel as it is, the lens's
        extension where the helicoid stands, the motor and the clock."""
        self.helicoid.follow(self.tic.true_position_steps)
        return SensorView(frame=self.display.frame if frame is None else frame, panel=self.display.model,
                          extension_mm=self.helicoid.extension_mm, motor_steps=self.tic.true_position_steps,
                          time_s=self.clock.now())

    def photograph(self, *, capture_index: int, exposure_scale: float = 1.0,
                   frame: np.ndarray | None = None, seen: "SensorView | None" = None) -> tuple[np.ndarray, dict]:
        """What the camera records now, or of ``seen`` (:meth:`what_the_sensor_sees`, taken at
        the exposure); ``exposure_scale`` multiplies the sensor's nominal exposure (a longer or
        shorter shutter time); ``frame``: of this display frame instead of the one on show
        (:meth:`host_photo_s`). Any thread: one photo is made at a time."""
        model = self.model
        if seen is None:
            seen = self.what_the_sensor_sees(frame)
        with self._optics_lock:      # the defocus memo is shared
            screen = self._blurred_screen(seen)
            sensor = model.sensor
            rng = np.random.default_rng([model.seed, capture_index]) if model.noise else None
            # Without noise (the ideal rig) the sensor is made in one pass where it can be.
            rgb = screen.encoded_noiseless(exposure_scale) if rng is None else None
            if rgb is None:
                rgb = np.empty((sensor.height_px, sensor.width_px, 3), np.uint8)
                band = model.band_rows or sensor.height_px
                # Band by band, top to bottom: the noise generator's stream is drawn in the same
                # order as for the whole frame at once, so the photo is the same.
                for y0 in range(0, sensor.height_px, band):
                    y1 = min(sensor.height_px, y0 + band)
                    irradiance = screen.irradiance((y0, y1))
                    if exposure_scale != 1.0:
                        irradiance *= np.float32(exposure_scale)
                    rgb[y0:y1] = sensor.expose(irradiance, rng) if rng is not None else sensor.expose_noiseless(irradiance)
        extension = seen.extension_mm
        blur_mm = model.lens.screen_blur_mm(extension, model.rig.sensor_to_screen_mm)
        return rgb, {"extension_mm": extension, "screen_blur_mm": blur_mm,
                     "focus_from_sensor_mm": _focus_from_sensor(model.lens, extension),
                     "motor_steps": seen.motor_steps, "time_s": seen.time_s}

    def irradiance(self) -> tuple[np.ndarray, float]:
        """The sensor's irradiance now (relative to the display's peak white, before exposure,
        noise and the tone curve: the camera's mean signal divided by its exposure), and the
        lens's extension in mm."""
        seen = self.what_the_sensor_sees()
        with self._optics_lock:
            return self._blurred_screen(seen).irradiance(), seen.extension_mm

    def host_photo_s(self, *, plain: bool = False) -> float:
        """The host seconds one photo's simulation takes (the optics, the sensor, the JPEG file and
        its decoding), timed on a frame of the display's size with content, or ``plain`` (one
        colour, a clean plate's: no convolution, a small file): what the virtual rig in real time
        adds to such a photo beyond the modelled camera, known before a shot has measured it."""
        frame = np.zeros((self.model.display.height_px, self.model.display.width_px, 3), np.uint8)
        if plain:
            frame[:] = (4, 8, 40)
        else:
            frame[::2, ::2] = 255
        times = []
        for _ in range(2):     # the first pays the kernels' loading and first allocations: the faster one
            started = time.perf_counter()
            rgb, _ = self.photograph(capture_index=2**31, frame=frame)
            decode_jpeg(self.model.sensor.encode_jpeg(rgb))
            times.append(time.perf_counter() - started)
        return min(times)

    def _blurred_screen(self, seen: "SensorView"):
        model = self.model
        misalignment = None if model.misalignment is None else np.array(model.misalignment)
        oversample = 3 if model.display.subpixel_stripes else 1
        frame, panel = seen.frame, seen.panel      # the display's own panel (its brightness may drift: plate checks)
        radiance = panel.radiance_with_stripes(frame, oversample) if oversample > 1 else panel.radiance(frame)
        return blurred_screen(radiance, lens=model.lens, extension_mm=seen.extension_mm,
                              sensor_to_screen_mm=model.rig.sensor_to_screen_mm, pitch_mm=model.display.pitch_mm,
                              sensor=model.sensor, oversample=oversample, misalignment=misalignment,
                              standard_magnification=self.standard_magnification, memo=self._defocus_memo,
                              codes=None if oversample > 1 else frame)

    def describe(self) -> dict:
        m = self.model
        return {"preset_lens": dataclasses.asdict(m.lens), "sensor_px": [m.sensor.width_px, m.sensor.height_px],
                "display_px": [m.display.width_px, m.display.height_px], "noise": m.noise, "seed": m.seed,
                "misaligned": m.misalignment is not None, "subpixel_stripes": m.display.subpixel_stripes}

    def close(self) -> None:
        if self._heartbeat is not None:
            self.clock.cancel_timer(self._heartbeat)
        for device in (self.camera, self.focus, self.display):
            device.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _focus_from_sensor(lens: LensModel, extension_mm: float) -> float:
    u_f = lens.focus_for_extension_mm(extension_mm)
    return math.inf if math.isinf(u_f) else u_f + lens.focal_mm + extension_mm
