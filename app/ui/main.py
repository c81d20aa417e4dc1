"""Start the kiosk: ``python -m app`` (no command) or ``python -m app kiosk [--development]``.

:func:`run_kiosk` creates the ``QApplication`` (before the station, so a Qt secondary display can
make its window in this application), opens the station once for the whole run, opens the
gallery, shows the kiosk window (full screen and undecorated unless in development mode), tells
systemd it is ready and feeds its watchdog from the Qt event loop (a hung GUI thread stops the
pings and systemd restarts the kiosk), and ends cleanly on SIGTERM/SIGINT: the shot in progress
is cancelled, workers are joined, the station is closed.

Paths: the data directory is ``/var/lib/bokeh-booth`` on the appliance (where it exists and is
writable), else ``$XDG_DATA_HOME/bokeh-booth`` (``~/.local/share/bokeh-booth``); the gallery is
``gallery.directory`` or ``<data>/gallery``; shot diagnostics go to ``<data>/diagnostics``, the
per-day counters (:mod:`app.stats.counters`) to ``<data>/stats/counters.json``.
"""

from __future__ import annotations

import logging
import signal
import socket
import sys
from pathlib import Path

from app import assembly
from app.config import data_directory

log = logging.getLogger(__name__)

STARTUP_CHECK_DELAY_MS = 1500   # after the windows are shown: sway has made them full screen


def sticks_provider(usb_folder: str | None):
    """Where USB sticks come from: a development folder, or udisks2."""
    if usb_folder:
        from app.gallery.export import FolderMedia

        folder = Path(usb_folder)
        media = FolderMedia(folder, label=f"folder {folder.name}")
        return lambda: [media] if media.present() else []
    from app.ui.workers import udisks_sticks

    return udisks_sticks


class _SignalWaker:
    """Lets Python's signal handlers run while Qt's C++ event loop sleeps: the C-level handler
    writes to a socket (``signal.set_wakeup_fd``), a ``QSocketNotifier`` wakes the loop."""

    def __init__(self, app, on_signal):
        from PySide6.QtCore import QSocketNotifier

        self._read, self._write = socket.socketpair()
        self._read.setblocking(False)
        self._write.setblocking(False)
        self._previous_fd = signal.set_wakeup_fd(self._write.fileno())
        self._notifier = QSocketNotifier(self._read.fileno(), QSocketNotifier.Type.Read, app)
        self._notifier.activated.connect(self._drain)
        self._previous = {}
        for number in (signal.SIGTERM, signal.SIGINT):
            self._previous[number] = signal.signal(number, lambda n, _f: on_signal(n))

    def _drain(self) -> None:
        try:
            while self._read.recv(64):
                pass
        except BlockingIOError:
            pass

    def close(self) -> None:
        self._notifier.setEnabled(False)
        for number, handler in self._previous.items():
            signal.signal(number, handler)
        signal.set_wakeup_fd(self._previous_fd)
        self._read.close()
        self._write.close()


def run_kiosk(config, *, development: bool = False, usb_folder: str | None = None, virtual_rig: str = "ideal",
              realtime: bool = True) -> int:
    """Run the kiosk until the operator or a signal ends it. ``config`` is the loaded configuration
    (a broken operator file already set aside); ``development`` forces ordinary windows;
    ``usb_folder`` stands for an inserted stick; ``virtual_rig`` is the simulated rig where the
    devices are virtual, in real time unless ``realtime`` is false."""
    import faulthandler

    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication

    from app import sdnotify
    from app.ui import logbuffer
    from app.ui.controller import KioskController
    from app.ui import two_screens
    from app.ui.style import Metrics
    from app.ui.window import KioskWindow

    # A watchdog abort (SIGABRT) or a crash prints every thread's Python stack to the journal.
    faulthandler.enable()

    if development:
        config = config.with_overrides("kiosk", development=True)
    development = bool(config.get("kiosk", "development"))
    # The kiosk is a service: its INFO records (state changes, pictures saved, exports) belong in
    # the journal and on the operator's log page, whatever the one-shot commands' default level.
    root = logging.getLogger()
    if root.getEffectiveLevel() > logging.INFO:
        root.setLevel(logging.INFO)
    logbuffer.install()

    if QApplication.instance() is None:
        # Before the application exists, for every window's surface: 8 bits per channel, so the
        # layer display's code values reach the glass unrounded (EGL may otherwise pick RGB565).
        from PySide6.QtGui import QSurfaceFormat

        from app.hardware.display.qt_display import eight_bit_surface_format

        QSurfaceFormat.setDefaultFormat(eight_bit_surface_format())
    app = QApplication.instance() or QApplication(sys.argv[:1])
    app.setApplicationName("bokeh-booth")
    app.setQuitOnLastWindowClosed(False)   # only the operator or a signal ends the kiosk

    data = data_directory()
    store = assembly.open_gallery(config, data)
    station = assembly.open_station(config, virtual_preset=virtual_rig, realtime=realtime)
    window = controller = waker = layer_window = None
    try:
        from app.scenes.library import SceneLibrary

        layer_window = two_screens.attach_layer_window(config, station, development=development)
        controller = KioskController(config, station, store, library=SceneLibrary(data / "scenes"),
                                     sticks_provider=sticks_provider(usb_folder),
                                     diagnostics_dir=data / "diagnostics",
                                     counters=assembly.open_counters(data))
        # Sized for the touchscreen's output (Qt's primary screen may be the layer display).
        metrics = Metrics.for_screen(two_screens.ui_screen(config) or app.primaryScreen())
        log.info("UI metrics: %dx%d px at %g dpi", metrics.screen_width_px, metrics.screen_height_px, metrics.dpi)
        window = KioskWindow(controller, development=development, metrics=metrics)
        # exit(), not quit(): Qt 6's quit() first asks every window to close, and the kiosk
        # window refuses (a visitor must not close it), which would cancel the quit.
        controller.quit_requested.connect(lambda: app.exit(0))
        two_screens.show_ui_window(window, config, development=development)
        QTimer.singleShot(0, lambda: two_screens.show_idle_frame(config, station))
        controller.shot_running_changed.connect(
            lambda running: running or two_screens.show_idle_frame(config, station))
        if not development:
            QTimer.singleShot(STARTUP_CHECK_DELAY_MS, lambda: _check_outputs(config, station, controller))

        def on_signal(number: int) -> None:
            log.info("signal %d: leaving the kiosk", number)
            app.exit(0)

        waker = _SignalWaker(app, on_signal)
        watchdog = None
        interval = sdnotify.watchdog_interval_s()
        if interval is not None:
            watchdog = QTimer(app)
            watchdog.setInterval(max(100, int(interval * 1000 / 2)))
            watchdog.timeout.connect(sdnotify.watchdog_ping)
            watchdog.start()
        sdnotify.ready()
        sdnotify.status("kiosk running")
        log.info("kiosk started (%s, gallery %s: %d pictures)", "development" if development else "full screen",
                 store.root, len(store.entries()))
        app.exec()
        if watchdog is not None:
            watchdog.stop()
        sdnotify.notify("STOPPING=1")
        return 0
    finally:
        if waker is not None:
            waker.close()
        if window is not None:
            window.shutdown()
        elif controller is not None:
            controller.shutdown()
        if layer_window is not None:
            layer_window.close()
        station.close()
        log.info("kiosk stopped")


def _check_outputs(config, station, controller) -> None:
    """The start-up checks of the two monitors; a blocking problem puts up the failsafe screen."""
    from app.ui import two_screens

    problems = two_screens.startup_problems(config, station)
    for problem in problems:
        (log.error if problem.blocking else log.warning)("start-up check: %s", problem)
    blocking = [str(problem) for problem in problems if problem.blocking]
    if blocking:
        controller.report_station_problem("The picture screen is not ready. Please ask a member of staff.",
                                          "; ".join(blocking))
    else:
        log.info("start-up check: the layer display is pixel for pixel on its output")

