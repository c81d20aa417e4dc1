"""A display shown twice: the virtual rig's screen, and a window that shows the same frames.

On the virtual rig the camera photographs :class:`~app.hardware.virtual.display.VirtualDisplay`,
which has no window. The kiosk wraps it with a window (the layer display's full-screen window on
the appliance, an ordinary second window in development) so both halves of the station are
visible and the layer output can be checked pixel for pixel against the renderer's frame.
"""

from __future__ import annotations

import numpy as np

from app.hardware.display.base import Display


class MirroredDisplay(Display):
    """``show`` presents on ``mirror`` (the window), then on ``primary`` (what the camera sees).

    The window first: when it is gone (its output unplugged) the frame is refused before the
    simulated camera could photograph it, as on the real rig. ``close`` closes the window only:
    the primary belongs to its station.
    """

    def __init__(self, primary: Display, mirror: Display, *, min_timeout_s: float = 0.0):
        if tuple(primary.size) != tuple(mirror.size):
            from app.errors import DisplayError

            raise DisplayError(f"the layer window is {mirror.size[0]}x{mirror.size[1]} px, the virtual display "
                               f"{primary.size[0]}x{primary.size[1]}: frames could not be shown pixel for pixel",
                               remedy="set rig.screen_width_px and rig.screen_height_px to the layer output's mode")
        self.primary = primary
        self.mirror = mirror
        self.min_timeout_s = min_timeout_s      # devices.display_timeout_s: the window may be slow
        self.name = f"{primary.name}, shown on {mirror.name}"

    @property
    def size(self) -> tuple[int, int]:
        return self.primary.size

    @property
    def unavailable_reason(self) -> str | None:
        return getattr(self.mirror, "unavailable_reason", None)

    def show(self, frame: np.ndarray, *, timeout_s: float = 5.0) -> None:
        self.mirror.show(frame, timeout_s=max(timeout_s, self.min_timeout_s))
        self.primary.show(frame, timeout_s=timeout_s)

    def close(self) -> None:
        self.mirror.close()
