"""What the station knows about its own rig, and where it comes from.

A :class:`RigCalibration` holds what the shot needs beyond the thin-lens model:

- ``camera_from_display``: the homography from display pixels to camera pixels with the lens
  focused on the screen (the standard setting, eq 13–14). Refocusing scales the camera image
  about the optical centre by ``1 / lambda`` (eq 17–18); the session composes that in.
- ``response``: the camera's inverse tone curve (8-bit → linear).
- ``gain``: the camera's linear signal for the display's peak white, per camera pixel (or one
  number): exposure times vignetting and screen non-uniformity.
- ``black_level``: the display's black relative to its white (1 / contrast).
- ``focus_map``: focus distance → motor steps (:class:`ThinLensFocusMap` from the helicoid's
  nominal pitch, or :class:`MeasuredFocusMap`, the table a calibration measured).

On the virtual rig the truth is known: :func:`calibration_from_virtual_truth` reads it off the
simulation (what a perfect calibration would measure); tests of the calibration routines hold
their measurements to it.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field

import numpy as np

from app.compose.photometry import CameraResponse
from app.errors import InvalidParameterError
from app.optics.physical import image_distance_for_focus_mm, screen_blur_for_focus_mm


@dataclass(frozen=True)
class ThinLensFocusMap:
    """Motor steps for a focus distance from the helicoid's nominal pitch.

    ``steps = extension_mm * steps_per_mm + backlash_steps / 2``: positions are always approached
    from below (the ring then lags the motor by half the backlash).
    """

    focal_mm: float
    steps_per_mm: float
    backlash_steps: int
    max_steps: int

    def steps_for_focus_mm(self, focus_mm: float) -> int:
        extension = image_distance_for_focus_mm(focus_mm, focal_mm=self.focal_mm) - self.focal_mm
        steps = round(extension * self.steps_per_mm + self.backlash_steps / 2.0)
        if not 0 <= steps <= self.max_steps:
            raise InvalidParameterError(
                f"focus {focus_mm / 1000:.3f} m needs motor position {steps}, outside 0..{self.max_steps}")
        return steps

    @property
    def approach_margin_steps(self) -> int:
        """How far below a target to go first when coming from above (takes up the backlash)."""
        return 2 * self.backlash_steps + 10


@dataclass(frozen=True, eq=False)
class MeasuredFocusMap:
    """Motor steps for a focus distance from a measured table (:mod:`app.shoot.calibrate`).

    The table runs over motor positions ``positions_steps`` (increasing), each *approached from
    below* (as the shot approaches its layers), and gives there

    - ``coc_px``: the signed blur radius in the plane of the screen, in display pixels (> 0
      background blur: the lens focused in front of the screen; < 0 foreground blur; 0 at the
      standard focus), increasing with the position;
    - ``scale``: the screen's magnification relative to the standard focus, ``m / m_s`` (eq 17;
      eq 18's lambda is its inverse).

    ``steps_for_focus_mm(u_f)`` turns the planner's focus distance back into the blur it was
    solved for (the thin-lens relation of the rig description, ``R = A (u / u_f - 1)``, the same
    one the planner inverted), then finds the position whose measured blur is that ``R``: the
    table, not the nominal model, decides where the motor goes. Interpolation is linear between
    table rows (calibration stores a dense, smoothed table).
    """

    positions_steps: np.ndarray
    coc_px: np.ndarray
    scale: np.ndarray
    backlash_steps: float
    max_steps: int
    focal_mm: float
    f_number: float
    sensor_to_screen_mm: float
    screen_pitch_mm: float
    source: str = "focus sweep"

    def __post_init__(self):
        positions = np.asarray(self.positions_steps, np.float64)
        coc = np.asarray(self.coc_px, np.float64)
        scale = np.asarray(self.scale, np.float64)
        if positions.ndim != 1 or positions.size < 2 or coc.shape != positions.shape or scale.shape != positions.shape:
            raise InvalidParameterError(
                f"a focus table needs matching 1-D rows of at least 2 positions, got shapes {positions.shape}, "
                f"{coc.shape}, {scale.shape}")
        if not (np.isfinite(positions).all() and np.isfinite(coc).all() and np.isfinite(scale).all()):
            raise InvalidParameterError("a focus table must be finite")
        if (np.diff(positions) <= 0).any():
            raise InvalidParameterError("focus table positions must increase")
        if (np.diff(coc) <= 0).any():
            raise InvalidParameterError(
                f"the measured blur must increase with the motor position, got {np.round(coc, 2).tolist()}")
        if (scale <= 0).any():
            raise InvalidParameterError("focus table scales must be positive")
        if not (self.backlash_steps >= 0 and math.isfinite(self.backlash_steps)):
            raise InvalidParameterError(f"backlash_steps must be >= 0, got {self.backlash_steps!r}")
        for name, value in (("positions_steps", positions), ("coc_px", coc), ("scale", scale)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    # -- the table -------------------------------------------------------------------------
    def coc_px_at(self, steps: float) -> float:
        return float(np.interp(steps, self.positions_steps, self.coc_px))

    def scale_at(self, steps: float) -> float:
        return float(np.interp(steps, self.positions_steps, self.scale))

    def steps_for_coc_px(self, coc_px: float) -> float:
        """The (fractional) position whose measured blur is ``coc_px``."""
        low, high = self.coc_px[0], self.coc_px[-1]
        if not low - 1e-9 <= coc_px <= high + 1e-9:
            raise InvalidParameterError(
                f"a blur of {coc_px:.2f} display px is outside the measured range {low:.2f}..{high:.2f} px")
        return float(np.interp(coc_px, self.coc_px, self.positions_steps))

    @property
    def standard_steps(self) -> float:
        """Where the screen is sharp (the standard setting, eq 13–14)."""
        return self.steps_for_coc_px(0.0)

    def screen_blur_px_for_focus_mm(self, focus_mm: float) -> float:
        from app.optics.lens import Rig

        rig = Rig(lens_focal_mm=self.focal_mm, lens_f_number=self.f_number, min_focus_m=1e-3,
                  sensor_to_screen_mm=self.sensor_to_screen_mm, screen_pitch_mm=self.screen_pitch_mm)
        return screen_blur_for_focus_mm(focus_mm, rig) / self.screen_pitch_mm

    # -- the interface the shot uses -----------------------------------------------------------
    def steps_for_focus_mm(self, focus_mm: float) -> int:
        blur = self.screen_blur_px_for_focus_mm(focus_mm)
        try:
            steps = round(self.steps_for_coc_px(blur))
        except InvalidParameterError as e:
            raise InvalidParameterError(f"focus {focus_mm / 1000:.3f} m: {e}") from None
        if not 0 <= steps <= self.max_steps:
            raise InvalidParameterError(
                f"focus {focus_mm / 1000:.3f} m needs motor position {steps}, outside 0..{self.max_steps}")
        return steps

    def photo_scale_for_focus_mm(self, focus_mm: float) -> float:
        """Eq 18's lambda as measured: the inverse of the magnification change at that focus."""
        return 1.0 / self.scale_at(self.steps_for_focus_mm(focus_mm))

    @property
    def approach_margin_steps(self) -> int:
        """How far below a target to go first when coming from above (takes up the backlash)."""
        return 2 * int(math.ceil(self.backlash_steps)) + 10

    # -- persistence -------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"kind": "measured", "positions_steps": self.positions_steps.tolist(), "coc_px": self.coc_px.tolist(),
                "scale": self.scale.tolist(), "backlash_steps": float(self.backlash_steps),
                "max_steps": int(self.max_steps), "focal_mm": self.focal_mm, "f_number": self.f_number,
                "sensor_to_screen_mm": self.sensor_to_screen_mm, "screen_pitch_mm": self.screen_pitch_mm,
                "source": self.source}

    @staticmethod
    def from_dict(data: dict) -> "MeasuredFocusMap":
        try:
            return MeasuredFocusMap(
                positions_steps=np.asarray(data["positions_steps"], np.float64), coc_px=np.asarray(data["coc_px"], np.float64),
                scale=np.asarray(data["scale"], np.float64), backlash_steps=float(data["backlash_steps"]),
                max_steps=int(data["max_steps"]), focal_mm=float(data["focal_mm"]), f_number=float(data["f_number"]),
                sensor_to_screen_mm=float(data["sensor_to_screen_mm"]), screen_pitch_mm=float(data["screen_pitch_mm"]),
                source=str(data.get("source", "focus sweep")))
        except (KeyError, TypeError, ValueError) as e:
            raise InvalidParameterError(f"not a measured focus table: {e!r}") from e

    def __repr__(self) -> str:
        digest = hashlib.sha256(np.concatenate([self.positions_steps, self.coc_px, self.scale]).tobytes()).hexdigest()[:12]
        return (f"MeasuredFocusMap(rows={self.positions_steps.size}, steps={self.positions_steps[0]:g}.."
                f"{self.positions_steps[-1]:g}, coc_px={self.coc_px[0]:.2f}..{self.coc_px[-1]:.2f}, "
                f"backlash_steps={self.backlash_steps:.2f}, source={self.source!r}, table={digest})")


@dataclass(frozen=True)
class RigCalibration:
    camera_from_display: np.ndarray
    response: CameraResponse
    gain: np.ndarray | float
    black_level: float
    focus_map: ThinLensFocusMap | MeasuredFocusMap
    source: str = "nominal"
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        h = np.asarray(self.camera_from_display, np.float64)
        if h.shape != (3, 3) or not np.isfinite(h).all():
            raise InvalidParameterError(f"camera_from_display must be a finite 3×3 matrix, got {h!r}")
        if not 0 <= self.black_level < 1:
            raise InvalidParameterError(f"black_level must be in [0, 1), got {self.black_level}")

    @property
    def calibration_id(self) -> str:
        """A short fingerprint of the calibration's content (for the shot record)."""
        digest = hashlib.sha256()
        digest.update(np.asarray(self.camera_from_display, np.float64).tobytes())
        digest.update(self.response.lut.tobytes())
        digest.update(np.asarray(self.gain, np.float32).tobytes())
        digest.update(json.dumps([self.black_level, self.source, repr(self.focus_map)]).encode())
        return digest.hexdigest()[:12]

    def describe(self) -> dict:
        return {"source": self.source, "id": self.calibration_id, "black_level": self.black_level,
                "focus_map": type(self.focus_map).__name__, **self.extra}


def calibration_from_virtual_truth(station) -> RigCalibration:
    """The calibration a perfect measurement of the virtual ``station`` would give."""
    from app.hardware.virtual.imaging import camera_from_screen, natural_vignetting

    model = station.model
    sensor, lens = model.sensor, model.lens
    m_s = station.standard_magnification
    misalignment = None if model.misalignment is None else np.array(model.misalignment)
    h = camera_from_screen(screen_size=(model.display.width_px, model.display.height_px), oversample=1,
                           pitch_mm=model.display.pitch_mm, magnification=m_s, sensor=sensor,
                           standard_magnification=m_s, misalignment=misalignment)
    if sensor.tone == "srgb":
        response = CameraResponse.srgb()
    else:
        response = CameraResponse.gamma(float(sensor.tone))
    v_s = lens.focal_mm * (1.0 + m_s)
    gain: np.ndarray | float = sensor.exposure
    if sensor.natural_vignetting:
        gain = (sensor.exposure * natural_vignetting(sensor, v_s)).astype(np.float32)
    focus_map = ThinLensFocusMap(focal_mm=lens.focal_mm, steps_per_mm=lens.steps_per_mm,
                                 backlash_steps=lens.backlash_steps, max_steps=station.focus.limits.max_steps)
    return RigCalibration(camera_from_display=h, response=response, gain=gain, black_level=model.display.black_level,
                          focus_map=focus_map, source="virtual truth")


def nominal_calibration(rig, focus_map: ThinLensFocusMap) -> RigCalibration:
    """What an uncalibrated real station starts from, only to be calibrated: the thin-lens focus
    map from the configured helicoid pitch, an sRGB camera, no vignetting, and no geometry (an
    identity homography). The session refuses to shoot with it (``source`` says "nominal")."""
    return RigCalibration(camera_from_display=np.eye(3), response=CameraResponse.srgb(), gain=0.85,
                          black_level=1.0 / 350.0, focus_map=focus_map, source="nominal (not calibrated)")


def rig_fingerprint(station) -> str:
    """A hash of what a calibration is valid for, as the station describes itself: the rig
    description (lens, d_IS, screen, sensor), the camera model and its image size, the display's
    size and the focus drive. (``screen_px_per_output_px`` is a rendering choice, not part of the
    rig.) What the description cannot say — a moved camera, another copy of a lens — the photos of
    :func:`app.shoot.calibrate.quick_check` find."""
    rig = dict(station.rig.to_dict())
    rig.pop("screen_px_per_output_px", None)
    description = {"rig": rig, "camera": getattr(station.camera, "name", type(station.camera).__name__),
                   "camera_size": list(station.camera_size()), "display_size": list(station.display.size),
                   "focus": getattr(station.focus, "name", type(station.focus).__name__)}
    return hashlib.sha256(json.dumps(description, sort_keys=True).encode()).hexdigest()[:16]
