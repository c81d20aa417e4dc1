"""The camera interface every camera backend implements.

A capture is a decoded frame plus metadata. Frames are RGB, H×W×3, ``uint8`` for JPEG (the
camera's tone curve still applied: linearise in :mod:`app.compose`) or ``uint16``/``float32`` for
raw-derived linear data; ``CameraFrame.linear`` says which.
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CameraSettings:
    """Fixed exposure for a whole shot. ``None`` leaves a setting as the camera has it."""

    aperture: float | None = None          # f-number
    shutter_s: float | None = None         # exposure time, seconds
    iso: int | None = None
    image_format: str = "jpeg"             # "jpeg" or "raw"


@dataclass(frozen=True)
class CameraTiming:
    """How long a camera's capture takes, per camera model (configuration ``[devices] camera_*``).

    A photo costs ``shutter_lag_s`` + the exposure, then the file's download,
    ``download_overhead_s + bytes / download_bytes_per_s``. ``buffered``: the body keeps the
    capture in its buffer and the host fetches it while the motor turns and the display changes
    (true of DSLRs tethered through gphoto2 whose capture returns before the transfer is done;
    false for bodies that block until the file is on the host). The virtual camera spends these
    times; the shot's time estimate predicts with them on any camera.
    """

    shutter_lag_s: float = 0.12
    download_overhead_s: float = 0.35
    download_bytes_per_s: float = 12e6
    buffered: bool = True

    def download_s(self, size_bytes: float) -> float:
        return self.download_overhead_s + size_bytes / self.download_bytes_per_s

    @staticmethod
    def from_config(config) -> "CameraTiming":
        return CameraTiming(shutter_lag_s=config.get("devices", "camera_shutter_lag_s"),
                            download_overhead_s=config.get("devices", "camera_download_overhead_s"),
                            download_bytes_per_s=config.get("devices", "camera_download_mb_per_s") * 1e6,
                            buffered=config.get("devices", "camera_buffered"))


@dataclass
class CameraFrame:
    """One still: the pixels and what the camera said about them."""

    pixels: np.ndarray
    linear: bool = False
    metadata: dict = field(default_factory=dict)


class PendingFrame:
    """A capture whose pixels may still be on their way (:meth:`Camera.capture_pending`): the
    exposure has been made; :meth:`result` waits for the frame (its download, its decoding) and
    raises what the capture raised. Safe to call from any thread, and again (the same frame)."""

    def __init__(self, finish, metadata=None):
        self._finish = finish
        self._metadata = metadata      # what the camera says of the file before it is decoded, where it can
        self._frame: CameraFrame | None = None
        self._error: BaseException | None = None
        self._lock = threading.Lock()

    @staticmethod
    def complete(frame: CameraFrame) -> "PendingFrame":
        pending = PendingFrame(None)
        pending._frame = frame
        return pending

    @property
    def metadata(self) -> dict:
        """The frame's metadata (waits for the file, not for its decoding, where the camera can)."""
        if self._metadata is not None and self._frame is None:
            return self._metadata()
        return self.result().metadata

    def result(self) -> CameraFrame:
        with self._lock:
            if self._frame is None and self._error is None:
                try:
                    self._frame = self._finish()
                except BaseException as error:    # kept: a second caller gets the same error
                    self._error = error
                self._finish = None
        if self._error is not None:
            raise self._error
        assert self._frame is not None
        return self._frame


class Camera(ABC):
    """A still camera. Use as a context manager; ``close()`` is safe to call twice."""

    name = "camera"

    @abstractmethod
    def configure(self, settings: CameraSettings) -> None:
        ...

    @abstractmethod
    def capture(self, *, timeout_s: float = 20.0) -> CameraFrame:
        ...

    def capture_overlapped(self, *, timeout_s: float = 20.0) -> CameraFrame:
        """A capture whose download may continue after it returns, where the body buffers its
        captures: the motor and the display can then work while the file comes over USB, and the
        next capture (or :meth:`wait_idle`) waits for it. The frame returned is complete either
        way. This default cannot overlap: it is :meth:`capture`."""
        return self.capture(timeout_s=timeout_s)

    def capture_pending(self, *, timeout_s: float = 20.0) -> PendingFrame:
        """A capture that returns once the exposure is made, where the camera can hand the frame
        over later: the host renders the next layer while the body (or the virtual rig's
        simulation of it) makes the file. This default returns the complete
        :meth:`capture_overlapped`."""
        return PendingFrame.complete(self.capture_overlapped(timeout_s=timeout_s))

    def wait_idle(self) -> None:
        """Wait until the last capture's download has finished (nothing to wait for by default)."""

    def preview(self) -> np.ndarray | None:
        """A quick low-resolution frame, or ``None`` where the camera offers none."""
        return None

    @abstractmethod
    def close(self) -> None:
        ...

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
