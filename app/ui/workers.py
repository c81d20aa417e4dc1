"""Work that must not run on the GUI thread, reporting back through Qt signals.

Each worker is a plain Python thread plus a ``QObject`` living in the GUI thread whose signals the
thread emits. Qt queues a signal emitted from another thread to the receiver's thread, so the
receivers (methods of the :class:`~app.ui.controller.KioskController`, a ``QObject`` in the GUI
thread) always run on the GUI thread. Connect these signals only to methods of ``QObject``\\ s (a
bare function or lambda has no thread and would be called on the worker's thread).

- :class:`ShotWorker`: one shot (:class:`app.shoot.session.ShotSession`; it owns its headless GL
  context in this thread) and then saving the picture in the gallery. Signals: ``progress``
  (ShotProgress), ``partial`` (PartialResult), ``saved`` (GalleryEntry), ``failed`` (ShotFailed),
  ``ended`` (always last).
- :class:`PreviewWorker`: the focus screen's pin-hole preview and blur preview (its own GL
  context, made in its thread); requests coalesce: only the newest of each kind is done.
- :class:`ExportWorker`: one USB export (mount, copy, verify, unmount).
- :class:`StickWatcher`: polls for USB sticks (a D-Bus call can take seconds when udisks2 is slow).

Every worker has ``stop()`` (asks it to end) and ``join(timeout_s)``; the controller joins all of
them at shutdown, so no thread outlives the kiosk.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable

from PySide6.QtCore import QObject, Signal

from app.errors import BokehBoothError, CancelledError, StationBusyError
from app.shoot.events import PartialResult, ShotFailed, ShotFinished, ShotProgress

log = logging.getLogger(__name__)


class _Threaded(QObject):
    """A QObject in the GUI thread that runs ``_run`` in a Python thread."""

    ended = Signal()

    def __init__(self, name: str, parent: QObject | None = None):
        super().__init__(parent)
        self._name = name
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError(f"{self._name} was started already")
        self._thread = threading.Thread(target=self._main, name=self._name, daemon=True)
        self._thread.start()

    def _main(self) -> None:
        try:
            self._run()
        finally:
            self.ended.emit()

    def _run(self) -> None:
        raise NotImplementedError

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> None:
        self._stop.set()

    def join(self, timeout_s: float | None = None) -> bool:
        """Wait for the thread; True when it has ended."""
        if self._thread is None:
            return True
        self._thread.join(timeout_s)
        return not self._thread.is_alive()


# ------------------------------------------------------------------------------------ shot

class ShotWorker(_Threaded):
    """Runs one shot and saves its picture with the shot record (plus ``extra_record``)."""

    progress = Signal(object)
    partial = Signal(object)
    saved = Signal(object)
    failed = Signal(object)

    def __init__(self, station, request, store, *, extra_record: dict | None = None, after=None,
                 parent: QObject | None = None):
        super().__init__("shot", parent)
        self.station = station
        self.request = request
        self.store = store
        self.extra_record = dict(extra_record or {})
        self.cancel_event = threading.Event()
        self._failure_reported = False
        # A look preparation (LookWorker) the shot waits for, in its own thread, before it starts:
        # the visitor already sees the shooting screen; the shot then reuses what it made.
        self.after = after

    def stop(self) -> None:
        super().stop()
        self.cancel_event.set()

    def _on_event(self, event) -> None:
        if isinstance(event, ShotProgress):
            self.progress.emit(event)
        elif isinstance(event, PartialResult):
            self.partial.emit(event)
        elif isinstance(event, ShotFailed):
            self._failure_reported = True
            self.failed.emit(event)
        elif isinstance(event, ShotFinished):
            pass  # reported as ``saved`` once the picture is in the gallery

    def _wait_for_look(self) -> None:
        """Let the look preparation before this shot end: it is making this shot's own work (the
        kiosk stopped it if it was for another focus), so waiting costs nothing that the shot
        would not spend itself, and the two never compute side by side (on the booted image under
        emulation a preparation took 77 s; a shot going on beside it after a fixed wait made both
        slower). A cancelled shot, or a preparation still running after :data:`LOOK_WAIT_S`, stops
        it; it stops between layers."""
        look = self.after
        if look is None:
            return
        started = time.monotonic()
        while not look.join(0.1):
            if self.cancel_event.is_set() or time.monotonic() - started > LOOK_WAIT_S:
                if not self.cancel_event.is_set():
                    log.warning("the look preparation did not end within %g s: stopped, the shot makes the rest",
                                LOOK_WAIT_S)
                look.stop()
                look.join(LOOK_WAIT_S)
                return

    def _report(self, error: BaseException, visitor: str, operator: str) -> None:
        if not self._failure_reported:
            self._failure_reported = True
            self.failed.emit(ShotFailed(visitor_message=visitor, operator_message=operator,
                                        cancelled=isinstance(error, CancelledError), error=error))

    def _run(self) -> None:
        from app.shoot.kiosk_job import shoot_and_save

        self._wait_for_look()
        try:
            entry = shoot_and_save(self.station, self.request, self.store, on_event=self._on_event,
                                   cancel=self.cancel_event, extra_record=self.extra_record)
            log.info("picture %s saved in the gallery (%s)", entry.id,
                     self.extra_record.get("look", {}).get("name", ""))
            self.saved.emit(entry)
        except CancelledError as e:
            log.info("shot cancelled: %s", e)
            self._report(e, e.visitor_message, str(e))
        except BokehBoothError as e:
            log.error("shot failed: %s: %s", type(e).__name__, e)
            self._report(e, e.visitor_message, f"{type(e).__name__}: {e}")
        except Exception as e:  # the thread's top: an unexpected error must reach the screen, not vanish
            log.exception("unexpected error in the shot worker")
            self._report(e, BokehBoothError.visitor_message, f"unexpected {type(e).__name__}: {e}")


#: The longest a shot waits for the look preparation before it, which is making the shot's own work:
#: under a second with a GPU, 3 s on a 2-core machine's llvmpipe, 77 s on the booted image under
#: emulation; a safety net only (a preparation stops between layers when told).
LOOK_WAIT_S = 300.0


class LookWorker(_Threaded):
    """Makes the scene-only work of the look the visitor is choosing
    (:meth:`app.shoot.session.ShotSession.prepare_look`: the plan, the seam-fill masks, the
    digital layers) while they look at the focus preview, so their shot reuses it; no device is
    used. ``stop()`` ends it between layers. A failure is only logged: the shot then makes the work
    itself, and says what is wrong if it is the shot's problem too."""

    def __init__(self, station, request, parent: QObject | None = None):
        super().__init__("look preparation", parent)
        self.station = station
        self.request = request

    def _run(self) -> None:
        from app.shoot.session import ShotSession

        try:
            started = time.perf_counter()
            made = ShotSession(self.station, self.request, cancel=self._stop).prepare_look()
            log.info("look prepared for the next shot in %.1f s" if made else "look already prepared",
                     *([time.perf_counter() - started] if made else []))
        except CancelledError:
            log.info("look preparation stopped (another focus, or the visit ended)")
        except BokehBoothError as e:
            log.warning("preparing the look failed (the shot will make it): %s", e)
        except Exception as e:  # the thread's top (see ShotWorker)
            log.exception("unexpected error while preparing the look: %s", e)


# --------------------------------------------------------------------------------- preview

@dataclass(frozen=True)
class PinholePreview:
    """A rendered preview: ``token`` of the request, sRGB 8-bit image, depth (mm)."""

    token: int
    image: object        # H×W×3 uint8
    depth_mm: object     # H×W float32
    preview_format: object
    error: str = ""


@dataclass(frozen=True)
class BlurPreview:
    token: int
    focus_m: float
    image: object | None  # H×W×3 uint8, or None when it could not be made
    error: str = ""


class PreviewWorker(_Threaded):
    """Pin-hole and blur previews. ``request_scene`` then any number of ``request_blur``."""

    pinhole_ready = Signal(object)
    blur_ready = Signal(object)

    def __init__(self, renderer_factory: Callable | None = None, parent: QObject | None = None):
        super().__init__("preview", parent)
        self._renderer_factory = renderer_factory
        self._lock = threading.Condition()
        self._scene_job = None
        self._blur_job = None
        self._linear = None
        self._depth = None
        self._preview_format = None
        self._token = -1

    def request_scene(self, token: int, scene, lens, preview_format) -> None:
        with self._lock:
            self._scene_job = (token, scene, lens, preview_format)
            self._blur_job = None
            self._lock.notify()

    def request_blur(self, token: int, lens, *, seamless: bool = True) -> None:
        """The blur preview at ``lens``'s focus (``seamless``: ``[fidelity] seamless_preview``)."""
        with self._lock:
            self._blur_job = (token, lens, seamless)
            self._lock.notify()

    def stop(self) -> None:
        super().stop()
        with self._lock:
            self._lock.notify()

    def _next_job(self):
        with self._lock:
            while not self._stop.is_set() and self._scene_job is None and self._blur_job is None:
                self._lock.wait()
            if self._stop.is_set():
                return None
            if self._scene_job is not None:
                job, self._scene_job = ("scene", self._scene_job), None
            else:
                job, self._blur_job = ("blur", self._blur_job), None
            return job

    def _run(self) -> None:
        from app.colour import linear_to_srgb8
        from app.ui.focus_preview import PreviewRenderer, blur_preview_srgb8

        try:
            renderer = (self._renderer_factory or PreviewRenderer)()
        except BokehBoothError as e:
            log.error("no preview renderer: %s", e)
            self._fail_all(str(e))
            return
        try:
            while (job := self._next_job()) is not None:
                kind, args = job
                if kind == "scene":
                    token, scene, lens, preview_format = args
                    try:
                        linear, depth = renderer.render(scene, lens, preview_format)
                    except BokehBoothError as e:
                        log.error("preview of %s failed: %s", getattr(scene, "name", scene), e)
                        self.pinhole_ready.emit(PinholePreview(token, None, None, preview_format, str(e)))
                        continue
                    self._linear, self._depth, self._preview_format, self._token = linear, depth, preview_format, token
                    self.pinhole_ready.emit(PinholePreview(token, linear_to_srgb8(linear), depth, preview_format))
                else:
                    token, lens, seamless = args
                    if token != self._token or self._linear is None:
                        continue  # for a scene that is no longer shown
                    try:
                        image = blur_preview_srgb8(self._linear, self._depth, lens, self._preview_format,
                                                   seamless=seamless)
                        self.blur_ready.emit(BlurPreview(token, lens.focus_m, image))
                    except BokehBoothError as e:
                        log.warning("blur preview at %.2f m failed: %s", lens.focus_m, e)
                        self.blur_ready.emit(BlurPreview(token, lens.focus_m, None, str(e)))
        finally:
            renderer.close()

    def _fail_all(self, message: str) -> None:
        while (job := self._next_job()) is not None:
            kind, args = job
            if kind == "scene":
                self.pinhole_ready.emit(PinholePreview(args[0], None, None, args[3], message))


# ---------------------------------------------------------------------------------- export

class ExportWorker(_Threaded):
    """One export of gallery entries to a removable medium."""

    progress = Signal(object)   # ExportProgress
    done = Signal(object)       # ExportReport
    failed = Signal(object)     # the StorageError (visitor_message, str)

    def __init__(self, entries, media, store, parent: QObject | None = None):
        super().__init__("export", parent)
        self.entries = list(entries)
        self.media = media
        self.store = store

    def _progress(self, report) -> None:
        if self._stop.is_set():
            raise CancelledError("the export was stopped (the kiosk is shutting down)")
        self.progress.emit(report)

    def _run(self) -> None:
        from app.gallery.export import export

        try:
            report = export(self.entries, self.media, store=self.store, progress=self._progress)
            log.info("export: %s", report.message)
            self.done.emit(report)
        except BokehBoothError as e:
            log.error("export to %s failed: %s", getattr(self.media, "label", self.media), e)
            self.failed.emit(e)
        except Exception as e:  # the thread's top (see ShotWorker)
            log.exception("unexpected error in the export worker")
            self.failed.emit(BokehBoothError(f"unexpected {type(e).__name__}: {e}"))


# ------------------------------------------------------------------------------ calibration

class CalibrationWorker(_Threaded):
    """Calibrates the station (:func:`app.shoot.calibrate.calibrate`), stores the result and puts it
    in use. Holds the station's lock, so no shot can start meanwhile."""

    progress = Signal(str)
    done = Signal(object)       # the calibration report (dict)
    failed = Signal(object)     # the BokehBoothError

    def __init__(self, station, parent: QObject | None = None):
        super().__init__("calibration", parent)
        self.station = station

    def _run(self) -> None:
        from app.config import calibration_directory
        from app.shoot import calibration_store
        from app.shoot.calibrate import calibrate

        if not self.station.lock.acquire(blocking=False):
            self.failed.emit(StationBusyError("the station is busy (a shot is running): calibrate afterwards"))
            return
        try:
            result = calibrate(self.station, progress=self.progress.emit, cancel=self._stop)
            path = calibration_store.save_calibration(calibration_directory(), result.calibration,
                                                      fingerprint=result.fingerprint, report=result.report)
            self.station.calibration = result.calibration
            log.info("calibration written to %s and in use", path)
            self.done.emit(result.report)
        except BokehBoothError as e:
            log.error("calibration failed: %s", e)
            self.failed.emit(e)
        except Exception as e:  # the thread's top (see ShotWorker)
            log.exception("unexpected error in the calibration worker")
            self.failed.emit(BokehBoothError(f"unexpected {type(e).__name__}: {e}"))
        finally:
            self.station.lock.release()


class PlateWorker(_Threaded):
    """Rebuilds the station's stored clean plates while the kiosk is idle
    (:func:`app.shoot.plates.refresh_plates_when_idle`); ``stop()`` interrupts it between photos."""

    done = Signal(str)          # what it did, for the log and the operator

    def __init__(self, station, backgrounds, parent: QObject | None = None):
        super().__init__("clean plates", parent)
        self.station = station
        self.backgrounds = backgrounds

    def _run(self) -> None:
        from app.shoot.plates import refresh_plates_when_idle

        try:
            outcome = refresh_plates_when_idle(self.station, self.backgrounds, cancel=self._stop)
        except CancelledError:
            outcome = "interrupted (a visitor came)"
        except BokehBoothError as e:
            log.warning("photographing the clean plates failed: %s", e)
            outcome = f"failed: {e}"
        except Exception as e:  # the thread's top (see ShotWorker)
            log.exception("unexpected error in the clean-plate worker")
            outcome = f"failed: unexpected {type(e).__name__}: {e}"
        log.info("clean plates: %s", outcome)
        self.done.emit(outcome)


# ------------------------------------------------------------------------------ USB sticks

def udisks_sticks() -> list:
    """The usable USB sticks udisks2 sees; none where udisks2 is unavailable (logged once)."""
    from app.gallery.export import find_usb_sticks
    from app.gallery.udisks import UdisksError, UsbExportUnavailable

    try:
        return find_usb_sticks()
    except (UsbExportUnavailable, UdisksError) as e:
        if not getattr(udisks_sticks, "_warned", False):
            udisks_sticks._warned = True  # type: ignore[attr-defined]
            log.warning("USB export unavailable: %s", e)
        return []


class StickWatcher(_Threaded):
    """Calls ``provider()`` every ``interval_s`` and emits ``changed(list)`` when the sticks change."""

    changed = Signal(list)

    def __init__(self, provider: Callable[[], list], *, interval_s: float = 2.0, parent: QObject | None = None):
        super().__init__("usb-sticks", parent)
        self.provider = provider
        self.interval_s = interval_s
        self._poll_now = threading.Event()

    def poll_now(self) -> None:
        self._poll_now.set()

    def stop(self) -> None:
        super().stop()
        self._poll_now.set()

    def _run(self) -> None:
        last: tuple | None = None
        while not self._stop.is_set():
            try:
                sticks = list(self.provider())
            except BokehBoothError as e:
                log.warning("looking for USB sticks failed: %s", e)
                sticks = []
            key = tuple(repr(s) for s in sticks)
            if key != last:
                last = key
                self.changed.emit(sticks)
            self._poll_now.wait(self.interval_s)
            self._poll_now.clear()
