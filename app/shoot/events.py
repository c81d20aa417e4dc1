"""What a running shot tells its watchers (the UI, the command line, the logs).

A :class:`~app.shoot.session.ShotSession` calls its ``on_event`` callback, from the thread that
runs the shot, with one of these immutable events. The UI re-emits them as Qt signals; nothing
here knows about Qt.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from app.errors import InvalidParameterError

# The phases a shot goes through; ShotProgress.phase is one of these. (Saving
# the picture is the caller's, after ShotFinished: see app.shoot.kiosk_job.)
PHASES = ("planning", "homing", "rendering", "focusing", "showing", "capturing", "compositing")


@dataclass(frozen=True)
class ShotProgress:
    """Where the shot is: layer i of M, photo j of the shot's photos, and what it is doing."""

    phase: str
    layer_number: int          # 1-based; 0 before the first layer
    layer_count: int
    photo_number: int          # 1-based; 0 before the first photo
    photo_count: int
    elapsed_s: float           # on the station's clock (modelled time on the virtual rig)
    remaining_s: float         # predicted from the shot's timing model
    message: str = ""

    def __post_init__(self):
        if self.phase not in PHASES:
            raise InvalidParameterError(f"unknown shot phase {self.phase!r}; one of {', '.join(PHASES)}")

    @property
    def fraction(self) -> float:
        total = self.elapsed_s + self.remaining_s
        return 0.0 if total <= 0 else min(1.0, self.elapsed_s / total)


@dataclass(frozen=True)
class PartialResult:
    """The composite after ``layers_done`` of ``layer_count`` layers (front to back), sRGB 8-bit."""

    layers_done: int
    layer_count: int
    image: np.ndarray = field(repr=False)


@dataclass(frozen=True)
class ShotFinished:
    """The finished picture, its linear float version and the shot record (JSON-able)."""

    image: np.ndarray = field(repr=False)          # H×W×3 uint8 sRGB
    linear: np.ndarray = field(repr=False)         # H×W×3 float32 linear
    record: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ShotFailed:
    """The shot ended without a picture. ``operator_message`` is precise; ``visitor_message`` kind."""

    visitor_message: str
    operator_message: str
    cancelled: bool = False
    error: BaseException | None = field(default=None, repr=False)
