"""The station: the devices a shot uses, opened from the configuration in one place.

A station is long-lived (the kiosk opens it once): ``display``, ``focus``, ``camera``, the
``clock`` their actions are timed on, the rig description and its calibration. ``prepare()``
energises and homes the focus motor when needed; ``make_safe()`` leaves the devices safe after a
failure (motor halted, display dark) so the next shot can start.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from app.errors import BokehBoothError, ConfigError
from app.hardware.camera.base import Camera, CameraTiming
from app.hardware.clock import Clock
from app.hardware.display.base import Display
from app.hardware.focus.base import FocusDrive
from app.optics.lens import Rig
from app.shoot.calibration import RigCalibration
from app.shoot.looks import LookCache

if TYPE_CHECKING:
    from app.hardware.virtual.rig import VirtualStation
    from app.shoot.plates import PlateKeeper

log = logging.getLogger(__name__)


@dataclass
class Station:
    rig: Rig
    display: Display
    focus: FocusDrive
    camera: Camera
    clock: Clock
    calibration: RigCalibration
    kind: str = "virtual"
    virtual: VirtualStation | None = None   # the simulation behind the devices, on the virtual rig
    plates: PlateKeeper | None = None       # clean plates kept between shots
    camera_timing: CameraTiming | None = None  # for the time estimate
    typical_file_bytes: float | None = None  # the last photo's file size (the next shot's first estimate)
    host_excess_per_photo: float | None = None  # virtual rig in real time: the last shot's host lag per photo
    host_plain_share: float = 1.0               # a plain photo's host lag (a clean plate's) against one with content
    digital_render_s: float | None = None       # the last digital in-focus layer's render (host s)
    looks: LookCache = field(default_factory=LookCache)   # the last look's scene-only work (app.shoot.looks)
    lock: threading.Lock = field(default_factory=threading.Lock)
    _homed: bool = False

    def prepare(self, *, cancel: threading.Event | None = None) -> None:
        """Energise and home the focus motor if it is not ready (idempotent)."""
        if not self._homed:
            self.focus.energize()
            self.focus.home(timeout_s=60.0, cancel=cancel)
            self._homed = True

    def camera_size(self) -> tuple[int, int]:
        """(width, height) of the camera's photos: the simulated sensor's, the calibration's, or
        (an uncalibrated real camera) that of one test photo."""
        if self.virtual is not None:
            sensor = self.virtual.model.sensor
            return sensor.width_px, sensor.height_px
        size = self.calibration.extra.get("camera_size")
        if not size:
            frame = self.camera.capture().pixels
            size = (frame.shape[1], frame.shape[0])
            self.calibration.extra["camera_size"] = list(size)
        return int(size[0]), int(size[1])

    def make_safe(self, error: BaseException | None = None) -> None:
        """After a failure: show a dark screen; after a focus failure, home again before the next
        shot (the motor's position can no longer be trusted). Never raises."""
        from app.errors import FocusError

        if isinstance(error, FocusError):
            self._homed = False
        try:
            width, height = self.display.size
            self.display.show(np.zeros((height, width, 3), np.uint8))
        except BokehBoothError as e:
            log.warning("could not clear the display: %s", e)

    def describe(self) -> dict:
        """Status for the operator screen and the shot record."""
        def name(device):
            return getattr(device, "name", type(device).__name__)

        info = {"kind": self.kind, "display": name(self.display), "display_size": list(self.display.size),
                "focus": name(self.focus), "camera": name(self.camera), "rig": self.rig.to_dict(),
                "calibration": self.calibration.describe()}
        if self.virtual is not None:
            info["virtual_rig"] = self.virtual.describe()
        return info

    def close(self) -> None:
        if self.virtual is not None:
            self.virtual.close()
            return
        for device in (self.camera, self.focus, self.display):
            try:
                device.close()
            except BokehBoothError as e:
                log.warning("closing %s: %s", getattr(device, "name", device), e)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def open_virtual_station(preset: str = "ideal", *, rig: Rig | None = None, realtime: bool = False,
                         sensor_px: tuple[int, int] | None = None, seed: int = 0, camera: str = "virtual",
                         camera_timing=None, plates=None, **display_options) -> Station:
    """A station on the virtual rig (``ideal``, ``realistic`` or ``aberrated``). ``camera`` is
    ``virtual`` (photos straight from the simulation) or ``gphoto2-virtual`` (the same photos
    through libgphoto2's virtual camera and the real gphoto2 backend). ``camera_timing`` (a
    :class:`~app.hardware.camera.base.CameraTiming`) replaces the virtual camera's; ``plates`` is
    the station's :class:`~app.shoot.plates.PlateKeeper` (default: one in memory, no grid yet)."""
    import dataclasses

    from app.hardware.camera.base import CameraTiming
    from app.hardware.clock import VirtualClock
    from app.hardware.virtual.rig import VirtualRigModel, VirtualStation
    from app.shoot.calibration import calibration_from_virtual_truth
    from app.shoot.plates import PlateKeeper

    model = VirtualRigModel.preset(preset, rig=rig, sensor_px=sensor_px, seed=seed, **display_options)
    if camera_timing is not None:
        model = dataclasses.replace(model, sensor=dataclasses.replace(
            model.sensor, shutter_lag_s=camera_timing.shutter_lag_s, download_overhead_s=camera_timing.download_overhead_s,
            download_bytes_per_s=camera_timing.download_bytes_per_s, buffered=camera_timing.buffered))
    sensor = model.sensor
    timing = CameraTiming(shutter_lag_s=sensor.shutter_lag_s, download_overhead_s=sensor.download_overhead_s,
                          download_bytes_per_s=sensor.download_bytes_per_s,
                          buffered=sensor.buffered and camera == "virtual")
    virtual = VirtualStation(model, clock=VirtualClock(realtime=realtime), camera=camera)
    # In real time the visitor waits for the host's simulation of a photo where it takes longer
    # than the photo's modelled download: the camera's thread makes the file while the download
    # runs (VirtualCamera.capture_pending). One photo's simulation, timed now, less the download
    # of a typical file, is the remaining-time estimate's first figure for that lag
    # (app.shoot.timing; each shot then measures its own).
    host_excess, plain_share = None, 1.0
    if realtime:
        from app.shoot.timing import DEFAULT_BYTES_PER_PX

        photo_s = virtual.host_photo_s()
        if virtual.camera.__class__.capture_pending is not Camera.capture_pending and timing.buffered:
            width, height = virtual.model.sensor.width_px, virtual.model.sensor.height_px
            host_excess = max(0.0, photo_s - timing.download_s(DEFAULT_BYTES_PER_PX * width * height))
        else:
            host_excess = photo_s
        # A plain frame (a plate) is simulated faster: half of a fresh station's photos are.
        plain_share = min(1.0, virtual.host_photo_s(plain=True) / max(photo_s, 1e-6))
    return Station(rig=model.rig, display=virtual.display, focus=virtual.focus, camera=virtual.camera,
                   clock=virtual.clock, calibration=calibration_from_virtual_truth(virtual), kind=f"virtual ({preset})",
                   virtual=virtual, plates=PlateKeeper() if plates is None else plates, camera_timing=timing,
                   host_excess_per_photo=host_excess, host_plain_share=plain_share)


def open_station(config, *, virtual_preset: str = "ideal", realtime: bool = False, calibration=None,
                 require_calibration: bool = True) -> Station:
    """Open the devices the configuration names (``[devices]``), in one place.

    - camera, focus and display all ``virtual``: the virtual rig;
    - camera ``gphoto2-virtual`` with a virtual focus and display: the virtual rig photographed
      through libgphoto2's virtual camera;
    - real devices (camera ``gphoto2``/``libcamera``, focus ``tic``/``libcamera``, display ``qt``):
      the station, with ``calibration`` or the stored one made for this rig (its fingerprint);
      without one it is an error, unless ``require_calibration`` is false (opening the station to
      calibrate it: it then has the nominal, thin-lens calibration).

    A virtual camera cannot photograph a real display (and so on): mixing is refused.
    """
    backends = {key: config.get("devices", key) for key in ("camera", "focus", "display")}
    virtual_parts = {key for key, value in backends.items() if value == "virtual"}
    if backends["focus"] == "virtual" and backends["display"] == "virtual":
        if backends["camera"] in ("virtual", "gphoto2-virtual"):
            from app.hardware.camera.base import CameraTiming

            return open_virtual_station(virtual_preset, rig=config.rig(), realtime=realtime, camera=backends["camera"],
                                        camera_timing=CameraTiming.from_config(config), plates=_plate_keeper(config, None))
    if virtual_parts:
        raise ConfigError(
            f"[devices] {backends}: the virtual rig's parts only work together; make camera, focus and display all "
            "virtual, or all real")
    return _open_hardware_station(config, backends, calibration, require_calibration)


def _plate_keeper(config, folder):
    from app.shoot.plates import PlateKeeper

    return PlateKeeper(folder, max_age_s=config.get("shot", "plate_max_age_h") * 3600.0,
                       enabled=config.get("shot", "reuse_plates"))


def _load_stored_calibration(station: Station, required: bool) -> None:
    from app.config import calibration_directory
    from app.errors import CalibrationError
    from app.shoot import calibration_store
    from app.shoot.calibration import rig_fingerprint

    try:
        stored = calibration_store.load_calibration(calibration_directory(), fingerprint=rig_fingerprint(station))
    except CalibrationError:
        if required:
            raise
        log.warning("no calibration for this rig: running on the nominal (thin-lens) one, for calibrating")
        return
    station.calibration = stored.calibration


def _open_hardware_station(config, backends: dict, calibration, require_calibration: bool) -> Station:
    from app.hardware.camera.discovery import open_camera
    from app.hardware.clock import RealClock
    from app.hardware.focus.base import FocusLimits

    clock = RealClock()
    opened: list = []
    try:
        camera = open_camera(backends["camera"], clock=clock)
        opened.append(camera)
        if backends["focus"] == "tic":
            from app.hardware.focus.tic import TicFocusDrive

            focus = TicFocusDrive.open_i2c(config.get("devices", "i2c_bus"), clock=clock,
                                           limits=FocusLimits(0, config.get("devices", "focus_travel_steps")),
                                           address=config.get("devices", "tic_address"))
        elif backends["focus"] == "libcamera":
            if not hasattr(camera, "lens_focus"):
                raise ConfigError("focus = \"libcamera\" needs camera = \"libcamera\" (the lens is the camera module's)")
            focus = camera.lens_focus()
        else:
            raise ConfigError(f"unknown focus backend {backends['focus']!r}")
        opened.append(focus)
        from app.hardware.display.qt_display import QtSecondaryDisplay

        rig = config.rig()
        display = QtSecondaryDisplay.from_config(config, window_size=(rig.screen_width_px, rig.screen_height_px))
        opened.append(display)
        from app.shoot.calibration import ThinLensFocusMap, nominal_calibration

        focus_map = ThinLensFocusMap(focal_mm=rig.lens_focal_mm, steps_per_mm=config.get("devices", "helicoid_steps_per_mm"),
                                     backlash_steps=config.get("devices", "backlash_steps"),
                                     max_steps=focus.limits.max_steps)
        from app.config import calibration_directory
        from app.hardware.camera.base import CameraTiming

        station = Station(rig=rig, display=display, focus=focus, camera=camera, clock=clock,
                          calibration=calibration or nominal_calibration(rig, focus_map), kind="hardware",
                          plates=_plate_keeper(config, calibration_directory()),
                          camera_timing=CameraTiming.from_config(config))
        if calibration is None:
            _load_stored_calibration(station, require_calibration)
        return station
    except BaseException:
        for device in reversed(opened):
            try:
                device.close()
            except BokehBoothError as e:
                log.warning("closing %s after a failed open: %s", getattr(device, "name", device), e)
        raise


__all__ = ["Station", "open_station", "open_virtual_station"]
