"""The small typed descriptions the optics work on: the visitor's virtual lens, the output
format, and the physical rig. Each validates itself and names a bad value."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from app.errors import InvalidParameterError
from app.optics.thin_lens import aperture_radius_mm, require_positive


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise InvalidParameterError(f"{name} must be a positive whole number, got {value!r}")
    return value


# What a (virtual) lens can be: a wide range around real lenses (fisheyes to 2 m mirror lenses,
# f/0.5 to pinholes, sensors from phones to 8x10 inch), so nothing real is refused.
LENS_RANGES = {"focal_mm": (1.0, 2000.0), "f_number": (0.5, 256.0), "sensor_width_mm": (1.0, 300.0)}
# Output: the COC step between layers in output pixels (a tenth of a pixel makes thousands of
# layers; a thousand pixels, one layer for any scene).
SIGMA_PX_RANGE = (0.1, 1000.0)
MAX_FOCUS_M = 1.0e6


@dataclass(frozen=True)
class VirtualLens:
    """The lens the visitor chose: a thin lens focused at ``focus_m`` on a sensor ``sensor_width_mm`` wide.

    Values far outside any lens (:data:`LENS_RANGES`) are refused: finite but absurd numbers
    (``1e-300`` mm) would otherwise plan "1 layer at 0.000 m" or centres at infinity.
    """

    focal_mm: float
    f_number: float
    focus_m: float
    sensor_width_mm: float = 36.0

    def __post_init__(self):
        require_positive("focal_mm", self.focal_mm)
        require_positive("f_number", self.f_number)
        require_positive("focus_m", self.focus_m)
        require_positive("sensor_width_mm", self.sensor_width_mm)
        for name, (low, high) in LENS_RANGES.items():
            value = getattr(self, name)
            if not low <= value <= high:
                raise InvalidParameterError(f"{name} = {value:g} is outside what a lens can be ({low:g} to {high:g})")
        if self.focus_m > MAX_FOCUS_M:
            raise InvalidParameterError(f"focus_m = {self.focus_m:g} m is beyond {MAX_FOCUS_M:g} m, where every lens "
                                        "is focused at infinity")
        if not self.focus_m * 1000.0 > self.focal_mm:
            raise InvalidParameterError(
                f"focus_m {self.focus_m:g} m is inside the focal length {self.focal_mm:g} mm: "
                "a lens cannot focus there")

    @property
    def focus_mm(self) -> float:
        return self.focus_m * 1000.0

    @property
    def aperture_mm(self) -> float:
        """Aperture radius A (eq 2)."""
        return aperture_radius_mm(self.focal_mm, self.f_number)

    def horizontal_fov_rad(self) -> float:
        return 2.0 * math.atan(self.sensor_width_mm / (2.0 * self.focal_mm))

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class OutputFormat:
    """The picture to make: its size, the COC step between layers and the dissolve width."""

    width_px: int = 1203
    height_px: int = 800
    sigma_px: float = 5.0
    ldot: float = 0.25

    def __post_init__(self):
        _positive_int("width_px", self.width_px)
        _positive_int("height_px", self.height_px)
        if self.width_px > 16384 or self.height_px > 16384:
            raise InvalidParameterError(
                f"output size {self.width_px}x{self.height_px} is larger than 16384 px on a side")
        require_positive("sigma_px", self.sigma_px)
        if not SIGMA_PX_RANGE[0] <= self.sigma_px <= SIGMA_PX_RANGE[1]:
            raise InvalidParameterError(f"sigma_px = {self.sigma_px:g} is outside {SIGMA_PX_RANGE[0]:g} to "
                                        f"{SIGMA_PX_RANGE[1]:g} px (the COC step between layers)")
        if not (isinstance(self.ldot, (int, float)) and math.isfinite(self.ldot) and 0 <= self.ldot <= 1):
            raise InvalidParameterError(f"ldot must be between 0 and 1 (a fraction of a layer), got {self.ldot!r}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Rig:
    """The physical station: the real lens and camera, and the screen they photograph.

    ``min_focus_m`` is the lens's minimum focus distance as lens makers state it: from the
    sensor (focal) plane. ``sensor_to_screen_mm`` is d_IS. ``screen_px_per_output_px`` is how
    many display pixels show one output pixel; 0 means "as many as fill the camera's view of the
    screen" (resolved per picture by the planner, :func:`app.optics.plan.fit_screen_px_per_output_px`).
    """

    lens_focal_mm: float = 50.0
    lens_f_number: float = 1.8
    min_focus_m: float = 0.45
    sensor_to_screen_mm: float = 1000.0
    screen_pitch_mm: float = 0.258
    screen_px_per_output_px: float = 0.0
    sensor_width_mm: float = 23.7
    sensor_height_mm: float = 15.6
    screen_width_px: int = 1920
    screen_height_px: int = 1080

    def __post_init__(self):
        for name in ("lens_focal_mm", "lens_f_number", "min_focus_m", "sensor_to_screen_mm",
                     "screen_pitch_mm", "sensor_width_mm", "sensor_height_mm"):
            require_positive(name, getattr(self, name))
        if self.screen_px_per_output_px != 0:
            require_positive("screen_px_per_output_px", self.screen_px_per_output_px)
        _positive_int("screen_width_px", self.screen_width_px)
        _positive_int("screen_height_px", self.screen_height_px)
        if self.sensor_to_screen_mm < 4.0 * self.lens_focal_mm:
            raise InvalidParameterError(
                f"sensor_to_screen_mm {self.sensor_to_screen_mm:g} is less than 4 x the lens focal length "
                f"{self.lens_focal_mm:g} mm: the lens cannot focus on the screen (eq 14 needs d_IS >= 4f)")
        if self.min_focus_m * 1000.0 > self.sensor_to_screen_mm:
            raise InvalidParameterError(
                f"min_focus_m {self.min_focus_m:g} m is farther than the screen "
                f"({self.sensor_to_screen_mm:g} mm from the sensor): the lens cannot focus on it")

    @property
    def lens_aperture_mm(self) -> float:
        return aperture_radius_mm(self.lens_focal_mm, self.lens_f_number)

    def to_dict(self) -> dict:
        return asdict(self)
