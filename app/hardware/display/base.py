"""The secondary-display interface: show one frame pixel for pixel, know when it is on the glass.

A frame is H×W×3 ``uint8``, already encoded for the display's transfer curve (the renderer does
that), exactly the display's resolution: no scaling, no colour management.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np


class Display(ABC):
    """A screen the camera photographs. ``close()`` is safe to call twice."""

    name = "display"

    @property
    @abstractmethod
    def size(self) -> tuple[int, int]:
        """(width, height) in display pixels."""
        ...

    @abstractmethod
    def show(self, frame: np.ndarray, *, timeout_s: float = 5.0) -> None:
        """Present ``frame`` and return once it is known to be on the glass (swap + settle)."""
        ...

    def show_nowait(self, frame: np.ndarray) -> float | None:
        """Present ``frame`` without waiting for it to settle, where the display can say when it
        will have: returns that time on the station's clock, and the caller waits for it before a
        capture (it can turn the focus motor meanwhile). This default cannot, so it waits
        (:meth:`show`) and returns None."""
        self.show(frame)
        return None

    @abstractmethod
    def close(self) -> None:
        ...

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
