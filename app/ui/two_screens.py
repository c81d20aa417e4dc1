"""The kiosk on its two monitors: the touch UI on ``devices.ui_output``, the layer display on
``devices.layer_output`` (the Qt side of :mod:`app.appliance`).

- :func:`show_ui_window` puts the kiosk window full screen on the UI's output (``setScreen``
  before ``showFullScreen``; sway's rules by title do the same, HARDWARE-NOTES.md).
- :func:`attach_layer_window`: on the virtual rig the camera photographs a simulated screen with
  no window; the kiosk adds one showing the same frames: full screen on the layer output (a
  :class:`~app.ui.layer_display.ReconnectingDisplay`, so unplugging and plugging
  the monitor back needs no restart), or in development a second ordinary window, so a newcomer
  sees both halves of the station. On real hardware the station's display is that window already.
- :func:`startup_problems`: the checks of :mod:`app.appliance.outputs` on the live screens.
"""

from __future__ import annotations

import logging

from app.appliance.outputs import OutputProblem, layer_output_problems
from app.appliance.sway import LAYER_WINDOW_TITLE, UI_WINDOW_TITLE
from app.errors import DisplayError

log = logging.getLogger(__name__)

__all__ = ["UI_WINDOW_TITLE", "LAYER_WINDOW_TITLE", "show_ui_window", "attach_layer_window", "startup_problems",
           "idle_frame", "show_idle_frame"]


def _qscreen(name: str):
    from PySide6.QtGui import QGuiApplication

    return next((screen for screen in QGuiApplication.screens() if screen.name() == name), None)


def ui_screen(config):
    """The QScreen of ``devices.ui_output``, or None when it is not connected."""
    return _qscreen(config.get("devices", "ui_output"))


def show_ui_window(window, config, *, development: bool) -> None:
    window.setWindowTitle(UI_WINDOW_TITLE)
    window.show_kiosk(None if development else ui_screen(config))


def attach_layer_window(config, station, *, development: bool):
    """Give the virtual rig's display a window (see the module docstring); returns it (to close at
    the end), or None on real hardware or where no window can be made in development."""
    if station.virtual is None:
        return None
    from app.hardware.display.mirror import MirroredDisplay

    size = tuple(station.display.size)
    try:
        if development:
            from app.hardware.display.qt_display import QtSecondaryDisplay

            window = QtSecondaryDisplay(development=True, window_size=size, settle_s=0.0, title=LAYER_WINDOW_TITLE)
        else:
            from app.ui.layer_display import ReconnectingDisplay

            window = ReconnectingDisplay(config.get("devices", "layer_output"), size, settle_s=0.0,
                                         title=LAYER_WINDOW_TITLE)
            window.idle_frame = idle_frame(config, size)
    except DisplayError as e:
        if not development:
            raise
        log.warning("development: no layer window (%s); the virtual display is not shown", e)
        return None
    station.display = MirroredDisplay(station.display, window,
                                      min_timeout_s=config.get("devices", "display_timeout_s"))
    return window


def _layer_window(display):
    """The QtSecondaryDisplay that shows the layer frames, if one is open."""
    display = getattr(display, "mirror", display)
    return getattr(display, "window", display) if hasattr(display, "unavailable_reason") else display


def startup_problems(config, station) -> list[OutputProblem]:
    """What stops this station's layer display from being pixel for pixel on its output."""
    from PySide6.QtGui import QGuiApplication

    from app.hardware.display.qt_display import _screen_info

    screens = [_screen_info(i, s) for i, s in enumerate(QGuiApplication.screens())]
    window = _layer_window(station.display)
    sizer = getattr(window, "window_device_size", None)
    window_size = sizer() if callable(sizer) else None
    layer_output = config.get("devices", "layer_output")
    if station.virtual is None and getattr(window, "screen", None) is not None:
        layer_output = window.screen.name        # real hardware: the screen devices.display_screen chose
    return layer_output_problems(screens, layer_output=layer_output, ui_output=config.get("devices", "ui_output"),
                                 layer_size=tuple(station.display.size), window_size=window_size)


def idle_frame(config, size: tuple[int, int]):
    """What the layer display shows between shots (``devices.layer_idle_frame``): black, or the
    pixel test pattern (:func:`app.hardware.display.qt_display.pixel_pattern`, seed 0)."""
    import numpy as np

    width, height = size
    if config.get("devices", "layer_idle_frame") == "test-pattern":
        from app.hardware.display.qt_display import pixel_pattern

        return pixel_pattern(width, height, seed=0)
    return np.zeros((height, width, 3), np.uint8)


def show_idle_frame(config, station) -> None:
    """Show the idle frame now (at start and after every shot); a missing display is only logged:
    the start-up checks and the shot's refusal tell the operator."""
    from app.errors import BokehBoothError

    if getattr(station.display, "unavailable_reason", None):
        return
    try:
        station.display.show(idle_frame(config, tuple(station.display.size)), timeout_s=5.0)
    except BokehBoothError as e:
        log.warning("the layer display's idle frame could not be shown: %s", e)
