"""Fixtures for the kiosk's tests (pytest-qt).

Widgets run on Qt's ``offscreen`` platform unless a display is there (``make test`` runs the
suite under Xvfb); nothing here needs OpenGL *widgets* (the previews and shots render in their
own headless EGL contexts).

``no_leaked_threads_or_timers`` (autouse, like napari's ``dangling_qthreads``/``qtimers``): a
test fails if it leaves a ``QTimer`` running, a ``QThread`` running, or a Python thread alive
that it started. It is set up first and so torn down last, after the kiosk fixture has shut the
kiosk down: a leak is then the kiosk's fault, not the test's.

The kiosk runs the real shot session on the virtual rig (``ideal``) at 160×106 output pixels with
a 640×426-pixel simulated camera, so a shot takes about two seconds.
"""

from __future__ import annotations

import os
import threading
import time
import weakref

if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import pytest
import shiboken6
from PySide6.QtCore import QThread, QTimer

from app import config as configuration
from app.gallery.export import FolderMedia
from app.gallery.store import GalleryStore
from app.ui.pin import hash_pin

OPERATOR_PIN = "2468"
SHOT_TIMEOUT_MS = 60_000


@pytest.fixture(autouse=True)
def no_leaked_threads_or_timers(monkeypatch, qapp):
    timers: list[weakref.ref] = []
    qthreads: list[weakref.ref] = []
    original_timer_start, original_thread_start = QTimer.start, QThread.start

    def timer_start(self, *args):
        timers.append(weakref.ref(self))
        return original_timer_start(self, *args)

    def thread_start(self, *args):
        qthreads.append(weakref.ref(self))
        return original_thread_start(self, *args)

    monkeypatch.setattr(QTimer, "start", timer_start)
    monkeypatch.setattr(QThread, "start", thread_start)
    # app.halves' one helper thread lives as long as the process (by design, not a leak): started
    # before the count, so that a test that happens to use it first is not blamed for it.
    from app.halves import helper

    helper()
    threads_before = set(threading.enumerate())
    yield
    qapp.processEvents()
    deadline = time.monotonic() + 2.0
    new_threads = [t for t in threading.enumerate() if t not in threads_before and t.is_alive()]
    while new_threads and time.monotonic() < deadline:
        time.sleep(0.02)
        new_threads = [t for t in new_threads if t.is_alive()]
    running_timers = [t for t in (ref() for ref in timers) if t is not None and shiboken6.isValid(t) and t.isActive()]
    running_qthreads = [t for t in (ref() for ref in qthreads) if t is not None and shiboken6.isValid(t)
                        and t.isRunning()]
    problems = []
    if running_timers:
        problems.append(f"{len(running_timers)} QTimer(s) still running: "
                        + ", ".join(f"{t.objectName() or 'unnamed'} parent {type(t.parent()).__name__}"
                                    for t in running_timers))
    if running_qthreads:
        problems.append(f"{len(running_qthreads)} QThread(s) still running")
    if new_threads:
        problems.append("Python thread(s) still alive: " + ", ".join(t.name for t in new_threads))
    for timer in running_timers:
        timer.stop()
    if problems:
        pytest.fail("the test leaked: " + "; ".join(problems))


@pytest.fixture(scope="session")
def operator_pin_hash() -> str:
    return hash_pin(OPERATOR_PIN)


@pytest.fixture
def settings_file(tmp_path, monkeypatch):
    """The operator's override file of this test (``$BOKEH_BOOTH_CONFIG``)."""
    path = tmp_path / "config.toml"
    path.write_text(f"schema_version = {configuration.SCHEMA_VERSION}\n", encoding="utf-8")
    monkeypatch.setenv(configuration.ENV_CONFIG, str(path))
    return path


@pytest.fixture
def kiosk_config(operator_pin_hash):
    return (configuration.load([])
            .with_overrides("shot", width_px=160, height_px=106)
            # At this size the in-focus layer holds most of the picture and would be composited
            # digitally, without a photo (issue 12); these tests need the photos (camera faults,
            # kept photos and alpha maps).
            .with_overrides("fidelity", digital_in_focus=False)
            .with_overrides("kiosk", operator_pin_hash=operator_pin_hash, idle_return_s=30.0))


@pytest.fixture
def station():
    from app.shoot.station import open_virtual_station

    with open_virtual_station("ideal", sensor_px=(640, 426)) as station:
        yield station


@pytest.fixture
def store(tmp_path):
    return GalleryStore(tmp_path / "gallery", budget_bytes=None, reserve_bytes=None)


@pytest.fixture
def stick(tmp_path):
    """A folder standing for a USB stick; it is "inserted" while the folder exists."""
    return tmp_path / "stick"


class FakeClock:
    """Stands for ``time.monotonic`` in the PIN lockout: tests move it instead of waiting."""

    def __init__(self):
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def pin_clock():
    return FakeClock()


@pytest.fixture(scope="session")
def scenes():
    """The bundled scenes, loaded once for the session (they are immutable)."""
    from app.ui.controller import bundled_scenes

    return bundled_scenes()


@pytest.fixture
def kiosk(qtbot, kiosk_config, station, store, stick, settings_file, pin_clock, scenes, tmp_path):
    """The kiosk window and its controller, on the virtual rig; shut down after the test."""
    from app.ui.controller import KioskController
    from app.ui.style import Metrics
    from app.ui.window import KioskWindow

    def sticks():
        return [FolderMedia(stick, label="TEST STICK")] if stick.is_dir() else []

    from app.stats.counters import DailyCounters

    controller = KioskController(kiosk_config, station, store, sticks_provider=sticks,
                                 settings_path=settings_file, diagnostics_dir=tmp_path / "diagnostics",
                                 pin_clock=pin_clock, scenes=scenes,
                                 counters=DailyCounters(tmp_path / "stats" / "counters.json"))
    window = KioskWindow(controller, metrics=Metrics(96.0, 1280, 800), development=True)
    qtbot.addWidget(window)
    window.resize(1280, 800)
    window.show()
    yield window
    window.shutdown()
