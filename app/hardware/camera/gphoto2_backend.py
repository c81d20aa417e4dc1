"""A still camera on USB through libgphoto2 (python-gphoto2).

Conventions:

- Frames are RGB, H×W×3: ``uint8`` from the camera's JPEG (its tone curve still applied,
  ``linear=False``), or ``uint16`` linear from a raw file demosaiced by rawpy (``linear=True``).
  EXIF orientation is ignored on purpose: the rig's geometry is calibrated in sensor orientation.
- Exposure settings are matched to the nearest choice the camera offers, in stops (log2), and
  what was actually set is reported in each frame's metadata (``settings_applied``); settings the
  camera has no widget for are listed in ``settings_unavailable``.
- Every libgphoto2 call for one camera runs on that camera's own thread (libgphoto2 is not safe
  to call for one camera from several threads); the caller waits for it with a timeout, so a hung
  USB transfer becomes :class:`app.errors.DeviceTimeoutError` instead of a hung kiosk.
- A camera that went to sleep or was unplugged answers with I/O or "device not found" errors. Only
  those (``TRANSIENT_GP_ERRORS``) are retried: the camera is closed, re-opened after a delay spent
  on the injected clock (bounded backoff), the settings re-applied and the action run again; the
  operator is told through ``on_status(message)``. Every other error is mapped at once to a
  :class:`app.errors.CameraError` that says what to do.

python-gphoto2 is import-guarded: without it :func:`gphoto2_available` says why and
:class:`GphotoCamera` raises a :class:`CameraError`; importing this module never fails.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import datetime
import io
import logging
import math
import os
import queue
import re
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence

import cv2
import numpy as np

from app.errors import CameraError, DeviceTimeoutError
from app.hardware.camera.base import Camera, CameraFrame, CameraSettings
from app.hardware.clock import Clock, RealClock

try:
    import gphoto2 as gp
    _GPHOTO2_IMPORT_ERROR: ImportError | None = None
except ImportError as _error:  # the backend then reports itself unavailable
    gp = None
    _GPHOTO2_IMPORT_ERROR = _error

log = logging.getLogger(__name__)

# Error codes of libgphoto2 (gphoto2-result.h / gphoto2-port-result.h), spelled out so that this
# module imports without python-gphoto2.
GP_ERROR = -1
GP_ERROR_BAD_PARAMETERS = -2
GP_ERROR_NO_MEMORY = -3
GP_ERROR_LIBRARY = -4
GP_ERROR_UNKNOWN_PORT = -5
GP_ERROR_NOT_SUPPORTED = -6
GP_ERROR_IO = -7
GP_ERROR_TIMEOUT = -10
GP_ERROR_IO_INIT = -31
GP_ERROR_IO_READ = -34
GP_ERROR_IO_WRITE = -35
GP_ERROR_IO_UPDATE = -37
GP_ERROR_IO_USB_CLEAR_HALT = -51
GP_ERROR_IO_USB_FIND = -52
GP_ERROR_IO_USB_CLAIM = -53
GP_ERROR_IO_LOCK = -60
GP_ERROR_MODEL_NOT_FOUND = -105
GP_ERROR_FILE_NOT_FOUND = -108
GP_ERROR_CAMERA_BUSY = -110
GP_ERROR_CAMERA_ERROR = -113
GP_ERROR_NO_SPACE = -115

#: Errors that a camera which fell asleep, was power-cycled or had its cable pulled and pushed
#: back produces; worth a reconnect. Everything else is a fault to report, not to retry.
TRANSIENT_GP_ERRORS = frozenset({
    GP_ERROR_IO, GP_ERROR_TIMEOUT, GP_ERROR_IO_INIT, GP_ERROR_IO_READ, GP_ERROR_IO_WRITE,
    GP_ERROR_IO_USB_CLEAR_HALT, GP_ERROR_IO_USB_FIND, GP_ERROR_MODEL_NOT_FOUND,
    GP_ERROR_CAMERA_BUSY,
})

#: Default reconnect backoff: four attempts over 7.5 s of (injected) clock time.
DEFAULT_RECONNECT_DELAYS_S = (0.5, 1.0, 2.0, 4.0)

RAW_FILE_EXTENSIONS = frozenset({
    ".cr2", ".cr3", ".crw", ".nef", ".nrw", ".arw", ".srf", ".sr2", ".raf", ".orf", ".rw2",
    ".pef", ".dng", ".srw", ".x3f", ".3fr", ".iiq", ".erf", ".kdc", ".mrw",
})

_USB_REMEDY = "check the USB cable and that the camera is on (and its auto power-off disabled)"
_GVFS_REMEDY = ("stop the program that holds it: on a desktop, gvfs-gphoto2-volume-monitor "
                "(the appliance image masks it)")


def gphoto2_available() -> tuple[bool, str]:
    """Whether python-gphoto2 can be used, and if not, why."""
    if gp is None:
        return False, (f"python-gphoto2 is not installed ({_GPHOTO2_IMPORT_ERROR}): "
                       "pip install gphoto2")
    return True, f"python-gphoto2 {gp.__version__}, libgphoto2 {gp.gp_library_version(0)[0]}"


def camera_error_for(error: Exception, action: str, *, hint: str | None = None) -> CameraError:
    """The :class:`CameraError` (message and remedy) for a libgphoto2 error during ``action``."""
    code = getattr(error, "code", GP_ERROR)
    detail = f"{action}: {error}"
    if code == GP_ERROR_MODEL_NOT_FOUND:
        message, remedy = f"camera not found while {detail}", _USB_REMEDY
    elif code == GP_ERROR_IO_USB_FIND:
        message, remedy = f"camera not found on its USB port (unplugged or asleep) while {detail}", _USB_REMEDY
    elif code == GP_ERROR_IO_USB_CLAIM:
        message = (f"could not claim the USB device: another program (gvfs-gphoto2) holds the "
                   f"camera, while {detail}")
        remedy = _GVFS_REMEDY
    elif code == GP_ERROR_IO_LOCK:
        message, remedy = f"could not lock the camera: another program uses it, while {detail}", _GVFS_REMEDY
    elif code in (GP_ERROR_IO, GP_ERROR_IO_READ, GP_ERROR_IO_WRITE, GP_ERROR_IO_INIT,
                  GP_ERROR_IO_UPDATE, GP_ERROR_IO_USB_CLEAR_HALT):
        message, remedy = f"USB I/O error while {detail}", _USB_REMEDY
    elif code == GP_ERROR_TIMEOUT:
        message, remedy = f"the camera did not answer in time while {detail}", _USB_REMEDY
    elif code == GP_ERROR_CAMERA_BUSY:
        message, remedy = f"the camera is busy while {detail}", "wait for it to finish, then try again"
    elif code in (GP_ERROR_NO_MEMORY, GP_ERROR_NO_SPACE):
        message = f"the camera's storage is full (or it ran out of memory) while {detail}"
        remedy = "free the memory card, or set the camera to capture into its internal RAM"
    elif code == GP_ERROR_NOT_SUPPORTED:
        message, remedy = f"the camera does not support this while {detail}", ""
    elif code == GP_ERROR_LIBRARY:
        message = f"libgphoto2 could not load its drivers while {detail}"
        remedy = "reinstall python-gphoto2; check the IOLIBS and CAMLIBS environment variables"
    elif code == GP_ERROR_CAMERA_ERROR:
        message = f"the camera refused while {detail}"
        remedy = "check that it is in manual (M) mode, the lens is on and on MF, and the card is in"
    else:
        message, remedy = f"camera error while {detail}", "switch the camera off and on, then try again"
    if hint:
        message = f"{message}; {hint}"
    return CameraError(message, remedy=remedy)


# ---------------------------------------------------------------------------------------------
# Choosing widget values: pure functions on the choice strings cameras offer.

def parse_f_number(text: str) -> float | None:
    """``"f/5.6"``, ``"f5.6"``, ``"5.6"`` → 5.6; anything else (``"implicit auto"``) → None."""
    match = re.fullmatch(r"\s*(?:f\s*/?\s*)?(\d+(?:\.\d+)?)\s*", text, flags=re.IGNORECASE)
    return float(match.group(1)) if match else None


def parse_shutter_s(text: str) -> float | None:
    """Exposure time in seconds from a shutter-speed choice; ``None`` for bulb/auto/other.

    Handles ``"1/100"``, ``"1/100s"``, ``"0.0100s"`` (libgphoto2 PTP), ``"0.3"``, ``"30"`` and
    Sony's ``'30"'``.
    """
    t = text.strip().lower().rstrip('s"').strip()
    match = re.fullmatch(r"(\d+(?:\.\d+)?)\s*/\s*(\d+(?:\.\d+)?)", t)
    if match:
        denominator = float(match.group(2))
        return float(match.group(1)) / denominator if denominator else None
    match = re.fullmatch(r"\d+(?:\.\d+)?", t)
    if match:
        value = float(t)
        return value if value > 0 else None
    return None


def parse_iso(text: str) -> float | None:
    """``"100"``, ``"ISO 100"`` → 100; ``"Auto"`` → None."""
    match = re.fullmatch(r"\s*(?:iso\s*)?(\d+)\s*", text, flags=re.IGNORECASE)
    return float(match.group(1)) if match and int(match.group(1)) > 0 else None


def nearest_choice_in_stops(choices: Iterable[str], target: float,
                            parse: Callable[[str], float | None]) -> tuple[str, float] | None:
    """The choice whose parsed value is nearest to ``target`` in stops (|log2 ratio|).

    Returns ``(choice, value)``, or ``None`` when no choice parses to a positive value.
    """
    if not target > 0:
        raise ValueError(f"target must be positive, got {target!r}")
    best = None
    for choice in choices:
        value = parse(choice)
        if value is None or value <= 0:
            continue
        distance = abs(math.log2(value / target))
        if best is None or distance < best[0]:
            best = (distance, choice, value)
    return None if best is None else (best[1], best[2])


_RAW_MARKERS = ("raw", "nef", "cr2", "cr3", "arw", "dng", "orf", "raf", "rw2", "pef")


def choose_image_format_choice(choices: Iterable[str], image_format: str) -> str | None:
    """The image-format/quality choice for ``"jpeg"`` (largest, finest) or ``"raw"`` (full raw).

    Combined settings ("RAW + Large Fine JPEG", "NEF+Fine") are never chosen: a capture must
    produce exactly one file.
    """
    if image_format not in ("jpeg", "raw"):
        raise ValueError(f"image_format must be 'jpeg' or 'raw', got {image_format!r}")
    best = None
    for choice in choices:
        low = choice.lower()
        if "+" in low:
            continue
        is_raw = any(marker in low for marker in _RAW_MARKERS)
        if image_format == "raw":
            if not is_raw or "jpeg" in low or "jpg" in low:
                continue
            # Reduced raws (cRAW/mRAW/sRAW) lose resolution or bit depth.
            score = -1 if re.search(r"\b[cms]raw\b", low) or low.startswith(("craw", "mraw", "sraw")) else 0
        else:
            if is_raw:
                continue
            score = 0
            if "extra fine" in low or "x.fine" in low:
                score += 3
            elif "fine" in low:
                score += 2
            if "large" in low or re.match(r"^l\b", low):
                score += 1
            if any(word in low for word in ("small", "medium", "basic", "normal", "standard")):
                score -= 1
            if re.match(r"^(s|m)\d?\b", low):
                score -= 1
        if best is None or score > best[0]:
            best = (score, choice)
    return None if best is None else best[1]


#: Widget names per setting, in the order tried (Nikon/virtual PTP, Canon, Sony, others).
APERTURE_WIDGETS = ("f-number", "aperture", "fnumber")
SHUTTER_WIDGETS = ("shutterspeed", "shutterspeed2", "exposuretime")
ISO_WIDGETS = ("iso", "isospeed")
IMAGE_FORMAT_WIDGETS = ("imageformat", "imagequality")


# ---------------------------------------------------------------------------------------------
# One thread owns the camera.

class _DeviceThread:
    """Runs every call for one device on one daemon thread, in order; callers wait with a timeout."""

    def __init__(self, name: str):
        self._queue: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            function, future = item
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(function())
            except BaseException as error:  # handed to the waiting caller, not swallowed
                future.set_exception(error)

    def call(self, function: Callable, *, timeout_s: float | None, action: str):
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._queue.put((function, future))
        try:
            return future.result(timeout=timeout_s)
        except concurrent.futures.TimeoutError as error:
            future.cancel()
            raise DeviceTimeoutError(
                f"the camera did not finish {action} within {timeout_s:g} s",
                remedy="check the camera; it may need to be switched off and on") from error

    def stop(self, *, join_timeout_s: float) -> None:
        self._queue.put(None)
        if threading.current_thread() is not self._thread:
            self._thread.join(join_timeout_s)


@contextlib.contextmanager
def _environment_set(variables: Mapping[str, str] | None):
    """Set environment variables for the duration of a block (libgphoto2 reads them at init)."""
    if not variables:
        yield
        return
    previous = {name: os.environ.get(name) for name in variables}
    os.environ.update(variables)
    try:
        yield
    finally:
        for name, value in previous.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


# ---------------------------------------------------------------------------------------------

class GphotoCamera(Camera):
    """A USB camera through libgphoto2, opened at construction (raises :class:`CameraError`).

    Parameters:
        model, port: which camera (``"Canon EOS 600D"``, ``"usb:001,004"``); by default the first
            one libgphoto2 finds.
        settings: the exposure to set at open (and after every reconnect).
        clock: where reconnect delays are spent (a ``VirtualClock`` makes tests instant).
        on_status: called with a message for the operator when the camera is lost/reconnected.
        reconnect_delays_s: one delay per reconnect attempt; empty disables reconnecting.
        manual_focus: switch autofocus off where a widget allows it (the focus motor focuses).
        environment: environment variables set around each init (how libgphoto2 is pointed at
            its virtual camera: ``IOLIBS``, ``VCAMERADIR``); restored afterwards.
        camera_factory: makes the ``gp.Camera`` object (injection point for tests).
        failure_hint: ``hint(error_code, action) -> str | None`` appended to error messages
            (the virtual-camera bridge explains its file-size rule this way).
        after_connect: ``check(gp_camera)`` run after each init; may raise :class:`CameraError`
            (the virtual-camera bridge checks that the emulator serves its folder).
        open_timeout_s: how long opening may take.
    """

    name = "gphoto2"

    def __init__(self, *, model: str | None = None, port: str | None = None,
                 settings: CameraSettings | None = None, clock: Clock | None = None,
                 on_status: Callable[[str], None] | None = None,
                 reconnect_delays_s: Sequence[float] = DEFAULT_RECONNECT_DELAYS_S,
                 manual_focus: bool = True, environment: Mapping[str, str] | None = None,
                 camera_factory: Callable[[], object] | None = None,
                 failure_hint: Callable[[int, str], str | None] | None = None,
                 after_connect: Callable[[object], None] | None = None,
                 open_timeout_s: float = 30.0):
        available, reason = gphoto2_available()
        if not available:
            raise CameraError(f"the gphoto2 camera backend is not available: {reason}",
                              remedy="pip install gphoto2") from _GPHOTO2_IMPORT_ERROR
        if any(d < 0 for d in reconnect_delays_s):
            raise ValueError(f"reconnect delays must be >= 0 s, got {tuple(reconnect_delays_s)}")
        self._model = model
        self._port = port
        self._settings = settings or CameraSettings()
        self._clock = clock or RealClock()
        self._on_status = on_status or (lambda message: log.warning("%s", message))
        self._reconnect_delays_s = tuple(float(d) for d in reconnect_delays_s)
        self._manual_focus = manual_focus
        self._environment = dict(environment) if environment else None
        self._camera_factory = camera_factory or gp.Camera
        self._failure_hint = failure_hint
        self._after_connect = after_connect
        self._gp_camera = None
        self._closed = False
        self._reconnects = 0
        self._camera_model = None
        self._port_path = None
        self._applied: dict = {}
        self._unavailable: list[str] = []
        self._focus_note = ""
        self._thread = _DeviceThread(f"gphoto2-camera-{id(self):x}")
        try:
            self._thread.call(self._open_once, timeout_s=open_timeout_s, action="opening the camera")
        except BaseException:
            self._thread.call(self._drop_connection, timeout_s=5.0, action="closing the camera")
            self._thread.stop(join_timeout_s=1.0)
            self._closed = True
            raise

    # -- public ----------------------------------------------------------------------------

    @property
    def camera_model(self) -> str | None:
        return self._camera_model

    @property
    def settings_applied(self) -> dict:
        """Widget name → value read back after setting, from the latest (re)connect/configure."""
        return dict(self._applied)

    @property
    def settings_unavailable(self) -> list[str]:
        """Settings the camera has no (writable) widget for, from the latest (re)connect/configure."""
        return list(self._unavailable)

    @property
    def reconnect_count(self) -> int:
        return self._reconnects

    def configure(self, settings: CameraSettings) -> None:
        self._settings = settings
        self._run("configuring the exposure", self._apply_settings, timeout_s=30.0)

    def capture(self, *, timeout_s: float = 20.0) -> CameraFrame:
        path, data, trigger_s, downloaded_s, deleted = self._run(
            "capturing", self._capture_and_download, timeout_s=timeout_s)
        pixels, linear = decode_image_bytes(data, path.name, self._settings.image_format)
        metadata = {
            "backend": self.name,
            "camera_model": self._camera_model,
            "port": self._port_path,
            "folder": path.folder,
            "file_name": path.name,
            "file_bytes": len(data),
            "deleted_from_camera": deleted,
            "settings_requested": dataclasses.asdict(self._settings),
            "settings_applied": dict(self._applied),
            "settings_unavailable": list(self._unavailable),
            "focus": self._focus_note,
            "trigger_clock_s": trigger_s,
            "downloaded_clock_s": downloaded_s,
            "captured_at_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(),
            "reconnects": self._reconnects,
        }
        return CameraFrame(pixels=pixels, linear=linear, metadata=metadata)

    def preview(self) -> np.ndarray | None:
        """A live-view frame (RGB uint8), or ``None`` where the camera answers "Unsupported operation"."""
        data = self._thread.call(self._preview_once, timeout_s=10.0, action="taking a preview")
        if data is None:
            return None
        pixels, _ = decode_image_bytes(data, "preview.jpg", "jpeg")
        return pixels

    def widget_value(self, name: str) -> str | None:
        """The current value of the camera's configuration widget ``name``; None if it has none."""
        def read(camera):
            found = _find_widget(camera, (name,))
            return None if found is None else found[1].get_value()
        return self._run(f"reading the {name!r} setting", read, timeout_s=10.0)

    def reconnect(self) -> None:
        """Close and re-open the session now (settings are re-applied)."""
        def again():
            self._check_open()
            self._drop_connection()
            self._connect()
        self._thread.call(again, timeout_s=30.0, action="reconnecting")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._thread.call(self._drop_connection, timeout_s=10.0, action="closing the camera")
        except DeviceTimeoutError as error:
            log.warning("camera did not close cleanly: %s", error)
        finally:
            self._thread.stop(join_timeout_s=1.0)

    # -- on the camera's thread ----------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise CameraError("the camera is closed", remedy="open it again")

    def _run(self, action: str, function: Callable, *, timeout_s: float):
        self._check_open()
        return self._thread.call(lambda: self._with_reconnect(action, function),
                                 timeout_s=timeout_s, action=action)

    def _error(self, error: Exception, action: str) -> CameraError:
        hint = self._failure_hint(getattr(error, "code", GP_ERROR), action) if self._failure_hint else None
        return camera_error_for(error, action, hint=hint)

    def _open_once(self) -> None:
        try:
            self._connect()
        except gp.GPhoto2Error as error:
            raise self._error(error, "opening the camera") from _without_traceback(error)

    def _with_reconnect(self, action: str, function: Callable):
        """Run ``function(gp_camera)``; on a transient error reconnect (backoff) and run it again.

        A capture that failed during download is taken again rather than fetched from the card:
        the rig's scene stands still, and a fresh shot needs no bookkeeping of half-done ones.
        """
        attempt = 0
        while True:
            self._check_open()
            try:
                if self._gp_camera is None:
                    self._connect()
                result = function(self._gp_camera)
            except gp.GPhoto2Error as error:
                _without_traceback(error)
                if error.code not in TRANSIENT_GP_ERRORS:
                    raise self._error(error, action) from error
                self._drop_connection()
                if attempt >= len(self._reconnect_delays_s):
                    lost = self._error(error, action)
                    raise CameraError(
                        f"camera lost and not back after {attempt} reconnect attempts over "
                        f"{sum(self._reconnect_delays_s[:attempt]):g} s: {lost.args[0]}",
                        remedy=_USB_REMEDY) from error
                delay = self._reconnect_delays_s[attempt]
                attempt += 1
                self._on_status(f"camera not answering while {action} ({error}); reconnecting in "
                                f"{delay:g} s (attempt {attempt} of {len(self._reconnect_delays_s)})")
                self._clock.sleep(delay)
                continue
            if attempt:
                self._reconnects += 1
                self._on_status(f"camera reconnected after {attempt} attempt(s); {action} done")
            return result

    def _connect(self) -> None:
        """Open a fresh libgphoto2 session and apply focus mode and exposure.

        A new ``gp.Camera`` each time: calling into an exited camera object is not safe
        (libgphoto2's virtual camera even crashes the process).
        """
        with _environment_set(self._environment):
            camera = self._camera_factory()
            port = self._port
            if self._model:
                abilities = gp.CameraAbilitiesList()
                abilities.load()
                camera.set_abilities(abilities[abilities.lookup_model(self._model)])
                if port is None:
                    port = self._port_of_model(self._model)
            if port:
                ports = gp.PortInfoList()
                ports.load()
                camera.set_port_info(ports[ports.lookup_path(port)])
            camera.init()
        if self._after_connect is not None:
            try:
                self._after_connect(camera)
            except BaseException:
                camera.exit()
                del camera  # not kept alive by the traceback (see _without_traceback)
                raise
        self._gp_camera = camera
        self._camera_model = camera.get_abilities().model
        self._port_path = camera.get_port_info().get_path()
        self._apply_settings(camera)

    @staticmethod
    def _port_of_model(model: str) -> str:
        detected = gp.Camera.autodetect()
        found = [(detected.get_name(i), detected.get_value(i)) for i in range(detected.count())]
        for name, port in found:
            if name == model:
                return port
        raise CameraError(f"camera {model!r} not found; libgphoto2 found {found or 'no camera'}",
                          remedy=_USB_REMEDY)

    def _drop_connection(self) -> None:
        camera, self._gp_camera = self._gp_camera, None
        if camera is None:
            return
        try:
            camera.exit()
        except gp.GPhoto2Error as error:  # the camera is gone already; nothing more to release
            log.info("camera exit reported %s", error)

    def _apply_settings(self, camera) -> None:
        applied: dict = {}
        unavailable: list[str] = []
        notes: list[str] = []
        settings = self._settings
        # Image format first: on some cameras it changes which exposure choices exist.
        requests = [
            ("image_format", IMAGE_FORMAT_WIDGETS,
             lambda choices: choose_image_format_choice(choices, settings.image_format)),
        ]
        if settings.aperture is not None:
            requests.append(("aperture", APERTURE_WIDGETS,
                             lambda choices: _first(nearest_choice_in_stops(choices, settings.aperture, parse_f_number))))
        if settings.shutter_s is not None:
            requests.append(("shutter_s", SHUTTER_WIDGETS,
                             lambda choices: _first(nearest_choice_in_stops(choices, settings.shutter_s, parse_shutter_s))))
        if settings.iso is not None:
            requests.append(("iso", ISO_WIDGETS,
                             lambda choices: _first(nearest_choice_in_stops(choices, settings.iso, parse_iso))))
        for setting, names, choose in requests:
            found = _find_widget(camera, names)
            if found is None:
                unavailable.append(setting)
                continue
            name, widget = found
            if widget.get_readonly():
                notes.append(f"{name} is read-only (is the camera in manual mode?)")
                unavailable.append(setting)
                continue
            choice = choose(list(widget.get_choices()))
            if choice is None:
                unavailable.append(setting)
                continue
            widget.set_value(choice)
            camera.set_single_config(name, widget)
            applied[name] = camera.get_single_config(name).get_value()
        focus_note = ""
        if self._manual_focus:
            focus_note = _set_manual_focus(camera, applied)
        if notes:
            self._on_status("camera settings: " + "; ".join(notes))
        self._applied, self._unavailable, self._focus_note = applied, unavailable, focus_note

    def _capture_and_download(self, camera):
        trigger_s = self._clock.now()
        path = camera.capture(gp.GP_CAPTURE_IMAGE)
        camera_file = camera.file_get(path.folder, path.name, gp.GP_FILE_TYPE_NORMAL)
        data = bytes(memoryview(camera_file.get_data_and_size()))
        downloaded_s = self._clock.now()
        deleted = True
        try:
            camera.file_delete(path.folder, path.name)
        except gp.GPhoto2Error as error:
            if error.code in TRANSIENT_GP_ERRORS:
                raise
            # The picture is safe on this side; a card that refuses deletion only fills up.
            deleted = False
            log.warning("could not delete %s/%s from the camera: %s", path.folder, path.name, error)
        return path, data, trigger_s, downloaded_s, deleted

    def _preview_once(self):
        self._check_open()
        if self._gp_camera is None:
            raise CameraError("the camera is not connected", remedy=_USB_REMEDY)
        try:
            camera_file = self._gp_camera.capture_preview()
        except gp.GPhoto2Error as error:
            if error.code == GP_ERROR_NOT_SUPPORTED:
                return None
            raise self._error(error, "taking a preview") from error
        return bytes(memoryview(camera_file.get_data_and_size()))


def _without_traceback(error: BaseException) -> BaseException:
    """Drop the frames of a libgphoto2 error: they hold the ``gp.Camera`` object it came from.

    libgphoto2's virtual camera re-reads its folder at ``init()`` only once every earlier camera
    object using it has been freed, so an exception kept by a caller (a log, a test report) must
    not keep an old session alive. The frames show nothing beyond the call into the C library.
    """
    return error.with_traceback(None)


def _first(pair):
    return None if pair is None else pair[0]


def _find_widget(camera, names: Iterable[str]):
    """``(name, widget)`` for the first of ``names`` the camera has, else None."""
    for name in names:
        try:
            return name, camera.get_single_config(name)
        except gp.GPhoto2Error as error:
            if error.code not in (GP_ERROR_BAD_PARAMETERS, GP_ERROR_NOT_SUPPORTED):
                raise
    return None


def _set_manual_focus(camera, applied: dict) -> str:
    """Switch autofocus off where the camera lets us; say what happened (for the metadata)."""
    found = _find_widget(camera, ("focusmode", "focusmode2"))
    if found is not None:
        name, widget = found
        manual = [c for c in widget.get_choices() if c.strip().lower() in ("manual", "mf", "manual focus")]
        if widget.get_readonly() or not manual:
            return f"{name} is {widget.get_value()!r} and cannot be set: set the lens to MF"
        widget.set_value(manual[0])
        camera.set_single_config(name, widget)
        applied[name] = camera.get_single_config(name).get_value()
        return f"{name}={applied[name]}"
    found = _find_widget(camera, ("autofocus",))
    if found is not None:
        name, widget = found
        off = [c for c in widget.get_choices() if c.strip().lower() == "off"]
        if widget.get_readonly() or not off:
            return f"{name} is {widget.get_value()!r} and cannot be switched off: set the lens to MF"
        widget.set_value(off[0])
        camera.set_single_config(name, widget)
        applied[name] = camera.get_single_config(name).get_value()
        return f"{name}={applied[name]}"
    return "no focus-mode widget: set the lens to MF"


def decode_image_bytes(data: bytes, file_name: str, image_format: str) -> tuple[np.ndarray, bool]:
    """Decode a downloaded file to ``(RGB pixels, linear)``.

    JPEG (recognised by its start-of-image marker) → RGB ``uint8``, EXIF orientation ignored.
    Raw files (by extension) → linear RGB ``uint16`` through rawpy (camera white balance, no
    auto-brightening, gamma 1).
    """
    if data[:2] == b"\xff\xd8":
        # A file cut short (a download interrupted, padded with zeros) still decodes, with garbage
        # rows: without its end-of-image marker it is refused.
        if data.rfind(b"\xff\xd9") < 2:
            raise CameraError(f"the JPEG {file_name!r} ({len(data)} bytes) is truncated: no end-of-image marker",
                              remedy="try again; if it persists, check the camera's card and USB cable")
        flags = cv2.IMREAD_COLOR_RGB | cv2.IMREAD_IGNORE_ORIENTATION
        rgb = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
        if rgb is None:
            raise CameraError(f"could not decode the JPEG {file_name!r} ({len(data)} bytes)",
                              remedy="try again; if it persists, check the camera's card")
        return rgb, False
    extension = os.path.splitext(file_name)[1].lower()
    if extension in RAW_FILE_EXTENSIONS or image_format == "raw":
        return _decode_raw(data, file_name), True
    raise CameraError(f"the camera sent {file_name!r} ({len(data)} bytes), neither JPEG nor a known raw "
                      f"format", remedy="set the camera to JPEG or raw (not video or HEIF)")


def _decode_raw(data: bytes, file_name: str) -> np.ndarray:
    try:
        import rawpy
    except ImportError as error:
        raise CameraError(f"the camera sent a raw file ({file_name!r}) but rawpy is not installed",
                          remedy="pip install rawpy, or set image_format='jpeg'") from error
    try:
        with rawpy.imread(io.BytesIO(data)) as raw:
            return raw.postprocess(gamma=(1, 1), no_auto_bright=True, output_bps=16,
                                   use_camera_wb=True, user_flip=0)
    except (rawpy.LibRawError, ValueError) as error:
        raise CameraError(f"could not decode the raw file {file_name!r} ({len(data)} bytes): {error}",
                          remedy="try again; if it persists, check the camera's card") from error
