"""The virtual secondary display: what light the screen emits for the frame it shows.

Radiance is relative to the display's peak white (1.0 = ``peak_nits``), linear light. A frame's
8-bit code values go through the display's transfer curve (sRGB by default, or a pure gamma) and
its black level: ``L = black + (1 - black) * EOTF(code)``, ``black = 1 / contrast``.

Optionally the pixel structure: each pixel is three vertical sub-pixel stripes (R, G, B) with a
dark gap between them, which is what makes a sharp photo of a screen show moiré.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from app.colour import srgb_to_linear
from app.errors import DisplayError, InvalidParameterError
from app.hardware.clock import Clock
from app.hardware.display.base import Display


@dataclass(frozen=True)
class DisplayModel:
    width_px: int = 1920
    height_px: int = 1080
    pitch_mm: float = 0.258
    transfer: str | float = "srgb"     # "srgb" or a gamma exponent
    contrast: float = 350.0
    peak_nits: float = 200.0
    subpixel_stripes: bool = False
    stripe_fill: float = 0.8           # fraction of each sub-pixel column that emits
    settle_s: float = 0.1              # after the swap: the panel's response and a frame of latency
    frame_s: float = 1.0 / 60.0
    brightness: float = 1.0            # output relative to the white it had at calibration (ageing, warm-up)
    _table: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        if self.width_px <= 0 or self.height_px <= 0:
            raise InvalidParameterError(f"display size must be positive, got {self.width_px}x{self.height_px}")
        if not self.contrast > 1:
            raise InvalidParameterError(f"display contrast must exceed 1, got {self.contrast!r}")
        if not (self.transfer == "srgb" or (isinstance(self.transfer, (int, float)) and self.transfer > 0)):
            raise InvalidParameterError(f"display transfer must be 'srgb' or a positive gamma, got {self.transfer!r}")
        if not self.brightness > 0:
            raise InvalidParameterError(f"display brightness must be positive, got {self.brightness!r}")
        if not 0 < self.stripe_fill <= 1:
            raise InvalidParameterError(f"stripe_fill must be in (0, 1], got {self.stripe_fill!r}")

    @property
    def black_level(self) -> float:
        return 1.0 / self.contrast

    def eotf(self, codes: np.ndarray) -> np.ndarray:
        """8-bit codes → relative linear output before the black level."""
        if self.transfer == "srgb":
            return srgb_to_linear(codes)
        return (np.asarray(codes, np.float32) / 255.0) ** np.float32(self.transfer)

    def radiance(self, frame: np.ndarray) -> np.ndarray:
        """Relative radiance (float32 H×W×3) the screen emits for ``frame``: for 8-bit frames
        one table lookup per value (the same float32 arithmetic per code as below)."""
        frame = np.asarray(frame)
        if frame.dtype == np.uint8:
            if self._table is None:
                object.__setattr__(self, "_table", self.radiance_per_code(np.arange(256, dtype=np.uint8)).reshape(256, 1))
            return cv2.LUT(frame, self._table)
        return self.radiance_per_code(frame)

    def radiance_per_code(self, frame: np.ndarray) -> np.ndarray:
        black = np.float32(self.black_level)
        radiance = black + (1.0 - black) * self.eotf(frame)
        if self.brightness != 1.0:
            radiance *= np.float32(self.brightness)
        return radiance

    def radiance_with_stripes(self, frame: np.ndarray, oversample: int = 3) -> np.ndarray:
        """The radiance at ``oversample`` samples per pixel in x (and y), with the sub-pixel stripes:
        each pixel column split in three, each third emitting one primary over ``stripe_fill`` of its
        width. Energy per pixel is preserved (each primary ×3 over a third of the area)."""
        if oversample % 3:
            raise InvalidParameterError(f"oversample must be a multiple of 3 for RGB stripes, got {oversample}")
        base = self.radiance(frame)
        h, w, _ = base.shape
        big = np.repeat(np.repeat(base, oversample, axis=0), oversample, axis=1)
        per = oversample // 3
        lit = max(1, round(per * self.stripe_fill))
        offset = np.arange(oversample)
        weights = np.zeros((oversample, 3), np.float32)
        for channel in range(3):
            inside = (offset >= channel * per) & (offset < channel * per + lit)
            # The primary's whole pixel energy comes out of its stripe.
            weights[inside, channel] = oversample / inside.sum()
        mask = np.tile(weights, (w, 1))
        return big * mask[None, :, :]


class VirtualDisplay(Display):
    """The virtual rig's screen: keeps the frame on show; ``show`` spends the settle time."""

    name = "virtual display"

    def __init__(self, model: DisplayModel, clock: Clock):
        self.model = model
        self.clock = clock
        self._frame = np.zeros((model.height_px, model.width_px, 3), np.uint8)
        self.frames_shown = 0
        self.fail_after: int | None = None   # fault injection: the window is lost after N frames
        self._closed = False

    @property
    def size(self) -> tuple[int, int]:
        return self.model.width_px, self.model.height_px

    def show(self, frame: np.ndarray, *, timeout_s: float = 5.0) -> None:
        self.clock.sleep(self.show_nowait(frame) - self.clock.now())

    def show_nowait(self, frame: np.ndarray) -> float:
        """The frame is on the glass at once; it has settled a frame and ``settle_s`` later (the
        panel's response does not need the rest of the rig, so the motor may turn meanwhile)."""
        if self._closed:
            raise DisplayError("the secondary display is closed")
        if self.fail_after is not None and self.frames_shown >= self.fail_after:
            raise DisplayError("the secondary display window was lost",
                               remedy="check the display cable and that the display is on")
        frame = np.asarray(frame)
        expected = (self.model.height_px, self.model.width_px, 3)
        if frame.shape != expected or frame.dtype != np.uint8:
            raise InvalidParameterError(
                f"a display frame must be uint8 {expected} (pixel for pixel, no scaling), got {frame.dtype} {frame.shape}")
        self._frame = frame.copy()
        self.frames_shown += 1
        return self.clock.now() + self.model.frame_s + self.model.settle_s

    @property
    def frame(self) -> np.ndarray:
        return self._frame

    def close(self) -> None:
        self._closed = True
