"""Start-up checks of the two monitors: can the layer display be shown pixel for pixel?

The same checks run in the kiosk (a failed one puts the failsafe screen up with the operator's
message instead of letting a shot land on the wrong screen) and in ``doctor``. They take the
screens as :class:`app.hardware.display.qt_display.ScreenInfo` (any object with ``name``,
``native_width``, ``native_height``, ``device_pixel_ratio`` and ``refresh_hz``), so they run on
what a Qt child process printed as well as on the live screens.

A problem is *blocking* when shooting must be refused: the layer output is missing, scaled, at
another size than the layer display's configured size (``rig.screen_width_px`` ×
``screen_height_px``), its window's framebuffer is not the output's mode, or its refresh rate is
unknown (the display's settle time assumes a known frame period). A missing UI output is not
blocking: sway then shows the UI on the other monitor, which lets the operator see the message.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence


@dataclass(frozen=True)
class OutputProblem:
    message: str
    remedy: str
    blocking: bool = True

    def __str__(self) -> str:
        return f"{self.message} ({self.remedy})" if self.remedy else self.message


def _listing(screens: Sequence) -> str:
    return ", ".join(f"{s.name} {s.native_width}x{s.native_height}" for s in screens) or "none"


def layer_output_problems(screens: Sequence, *, layer_output: str, ui_output: str, layer_size: tuple[int, int],
                          window_size: tuple[int, int] | None = None) -> list[OutputProblem]:
    """What stops the layer display from being shown pixel for pixel on ``layer_output``.

    ``layer_size``: the layer display's configured (width, height) in pixels; ``window_size``: the
    layer window's framebuffer in device pixels, when it is open. Empty list: all is well.
    """
    problems: list[OutputProblem] = []
    by_name = {screen.name: screen for screen in screens}
    if ui_output not in by_name:
        problems.append(OutputProblem(
            f"the touch UI's monitor devices.ui_output = {ui_output!r} is not connected (outputs: {_listing(screens)})",
            "connect it, or set devices.ui_output to the connector it is on", blocking=False))
    screen = by_name.get(layer_output)
    if screen is None:
        problems.append(OutputProblem(
            f"the layer display devices.layer_output = {layer_output!r} is not connected (outputs: {_listing(screens)})",
            "connect the layer display and switch it on, or set devices.layer_output to its connector"))
        return problems
    width, height = layer_size
    if abs(screen.device_pixel_ratio - 1.0) > 1e-9:
        problems.append(OutputProblem(
            f"the layer output {layer_output} is scaled {screen.device_pixel_ratio:g}: frames would not be pixel for pixel",
            "set its scale to 1 (the kiosk session does; QT_SCALE_FACTOR must be unset)"))
    if (screen.native_width, screen.native_height) != (width, height):
        problems.append(OutputProblem(
            f"the layer output {layer_output} runs at {screen.native_width}x{screen.native_height}, but the layer display "
            f"is configured as {width}x{height} (rig.screen_width_px x rig.screen_height_px)",
            "set rig.screen_width_px and rig.screen_height_px to the monitor's native mode, or use a monitor with that mode"))
    if window_size is not None and tuple(window_size) != (screen.native_width, screen.native_height):
        problems.append(OutputProblem(
            f"the layer window's framebuffer is {window_size[0]}x{window_size[1]}, the output {layer_output}'s mode is "
            f"{screen.native_width}x{screen.native_height}: it is not full screen on its output",
            "check that the kiosk session (sway) runs the kiosk; restart the kiosk"))
    refresh = getattr(screen, "refresh_hz", 0.0) or 0.0
    if not refresh > 0:
        problems.append(OutputProblem(
            f"the layer output {layer_output} reports no refresh rate: the time a frame takes to reach the glass is unknown",
            "use a monitor that reports its mode (EDID), or a mode with a refresh rate"))
    return problems
