"""The layer display on a named output that can be unplugged and plugged back while the kiosk runs.

:class:`ReconnectingDisplay` owns a :class:`~app.hardware.display.qt_display.QtSecondaryDisplay`
on the output ``devices.layer_output`` names, while that output exists:

- absent at start, or unplugged later (Qt's ``screenRemoved``): the window is closed and
  :attr:`unavailable_reason` says why; ``show`` raises :class:`DisplayError`, so a shot is refused
  instead of landing on the wrong screen;
- plugged back (``screenAdded`` with that name): a new window is opened on it after a short
  delay (the compositor's mode-set), its size checked against the layer display's configured
  size, and shooting works again — no restart.

Everything here runs on the Qt GUI thread (the screen signals arrive there; ``show`` from a worker
is marshalled by the inner display).
"""

from __future__ import annotations

import logging

import numpy as np

from app.errors import DisplayError
from app.hardware.display.base import Display

log = logging.getLogger(__name__)

REOPEN_DELAY_MS = 500
_VISITOR = "The picture screen is not connected. Please ask a member of staff."


class ReconnectingDisplay(Display):
    name = "layer display"

    def __init__(self, output: str, size: tuple[int, int], *, settle_s: float = 0.1,
                 title: str = "Bokeh Booth — layers"):
        from PySide6.QtGui import QGuiApplication

        self.output = output
        self._size = (int(size[0]), int(size[1]))
        self.settle_s = settle_s
        self.title = title
        self._display = None
        self._reason: str | None = "not opened yet"
        self._closed = False
        self.reopened = 0                     # windows opened after a reconnection (diagnostics, tests)
        # Shown on a window opened after a reconnection (a shot cannot have been running: it failed
        # when the output went away); the kiosk sets it to its idle frame.
        self.idle_frame: np.ndarray | None = None
        self._app = QGuiApplication.instance()
        self._app.screenAdded.connect(self._on_screen_added)
        self._app.screenRemoved.connect(self._on_screen_removed)
        self._open()

    # ------------------------------------------------------------------------ interface
    @property
    def size(self) -> tuple[int, int]:
        return self._size

    @property
    def unavailable_reason(self) -> str | None:
        """Why frames cannot be shown now (None: they can)."""
        return self._reason

    @property
    def window(self):
        """The open :class:`QtSecondaryDisplay`, or None."""
        return self._display

    def show(self, frame: np.ndarray, *, timeout_s: float = 5.0) -> None:
        display, reason = self._display, self._reason
        if reason is not None or display is None:
            raise DisplayError(reason or "the layer display is not open", visitor_message=_VISITOR,
                               remedy=f"connect the layer display to {self.output} and switch it on")
        display.show(frame, timeout_s=timeout_s)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for signal, slot in ((self._app.screenAdded, self._on_screen_added),
                             (self._app.screenRemoved, self._on_screen_removed)):
            try:
                signal.disconnect(slot)
            except (RuntimeError, TypeError):
                pass
        self._close_window()
        self._reason = "the layer display is closed"

    # ------------------------------------------------------------------------ internals
    def _open(self) -> None:
        from PySide6.QtGui import QGuiApplication

        from app.hardware.display.qt_display import QtSecondaryDisplay

        if self._closed or self._display is not None:
            return
        names = [screen.name() for screen in QGuiApplication.screens()]
        if self.output not in names:
            self._reason = (f"the layer display's output {self.output} is not connected "
                            f"(outputs: {', '.join(names) or 'none'})")
            log.error("%s", self._reason)
            return
        try:
            display = QtSecondaryDisplay(screen=self.output, settle_s=self.settle_s, title=self.title)
        except DisplayError as e:
            self._reason = f"the layer display on {self.output} cannot open: {e}"
            log.error("%s", self._reason)
            return
        self._display = display
        if display.size != self._size:
            self._reason = (f"the layer output {self.output} runs at {display.size[0]}x{display.size[1]}, the layer "
                            f"display is configured as {self._size[0]}x{self._size[1]}")
            log.error("%s", self._reason)
            return
        self._reason = None
        log.info("layer display open on %s (%dx%d)", self.output, *self._size)

    def _close_window(self) -> None:
        display, self._display = self._display, None
        if display is not None:
            display.close()

    def _on_screen_removed(self, qscreen) -> None:
        if qscreen.name() != self.output:
            return
        self._reason = f"the layer display's output {self.output} was disconnected"
        log.error("%s: shooting is refused until it is back", self._reason)
        self._close_window()

    def _on_screen_added(self, qscreen) -> None:
        if qscreen.name() != self.output or self._closed:
            return
        from PySide6.QtCore import QTimer

        log.info("the layer display's output %s is back: reopening the layer window", self.output)

        def reopen():
            self._close_window()      # a window of the wrong size from before
            self._open()
            if self._reason is None:
                self.reopened += 1
                if self.idle_frame is not None:
                    try:
                        self._display.show(self.idle_frame)
                    except DisplayError as e:
                        log.warning("the layer display's idle frame could not be shown: %s", e)

        QTimer.singleShot(REOPEN_DELAY_MS, reopen)
