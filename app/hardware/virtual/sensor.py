"""The virtual camera body: sensor, exposure, noise, tone curve and JPEG.

Irradiance arrives relative to the display's peak white. ``exposure`` scales it to the sensor's
full well (1.0 = saturation); shot noise is Poisson in electrons (Gaussian approximation, exact in
variance), read noise Gaussian; then the camera's tone curve (sRGB by default, or a gamma) and
8-bit JPEG encoding, as a camera's JPEG output is. The noise is seeded: the same seed and the
same sequence of captures give the same files.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numba
import numpy as np

from app.colour import linear_to_srgb
from app.errors import CameraError, InvalidParameterError


@dataclass(frozen=True)
class SensorModel:
    width_mm: float = 23.7
    height_mm: float = 15.6
    width_px: int = 3008
    height_px: int = 2000
    exposure: float = 0.85            # display peak white → this fraction of full well
    full_well_electrons: float = 20000.0
    read_noise_electrons: float = 6.0
    tone: str | float = "srgb"        # "srgb" or a gamma (encoded = linear ** (1/gamma))
    jpeg_quality: int = 95
    natural_vignetting: bool = True   # cos^4 falloff of the image plane illumination
    shutter_lag_s: float = 0.12
    shutter_s: float = 1.0 / 30.0
    download_bytes_per_s: float = 12e6
    download_overhead_s: float = 0.35
    buffered: bool = True             # the body takes the next action while a file downloads
    _lut8: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        if self.width_px <= 0 or self.height_px <= 0 or self.width_px > 12000 or self.height_px > 12000:
            raise InvalidParameterError(f"sensor resolution must be 1..12000 px, got {self.width_px}x{self.height_px}")
        if not (0 < self.exposure and self.full_well_electrons > 0 and self.read_noise_electrons >= 0):
            raise InvalidParameterError(f"bad sensor exposure/noise settings: {self}")
        if not 1 <= self.jpeg_quality <= 100:
            raise InvalidParameterError(f"jpeg_quality must be 1..100, got {self.jpeg_quality}")

    @property
    def pitch_mm(self) -> float:
        return self.width_mm / self.width_px

    def tone_curve(self, linear: np.ndarray) -> np.ndarray:
        """Linear signal (0..1 of full well) → encoded 0..1."""
        if self.tone == "srgb":
            return linear_to_srgb(linear)
        return np.clip(linear, 0, 1) ** np.float32(1.0 / float(self.tone))

    def _encode8(self, signal: np.ndarray) -> np.ndarray:
        """Linear signal → 8-bit camera values through a 16-bit lookup table of the tone curve.
        Consumes ``signal`` (scaled in place): at 3008×2000 a float pipeline of the curve would
        hold several 72 MB temporaries per photo. 1/65535 steps are finer than one 8-bit code
        anywhere on the curve (the finest, at black, is 20 steps)."""
        lut = self._lut()
        signal *= np.float32(65535.0)
        np.clip(signal, 0.0, 65535.0, out=signal)
        np.add(signal, np.float32(0.5), out=signal)
        return lut[signal.astype(np.uint16)]

    def tone_table(self) -> np.ndarray:
        """The tone curve as 8-bit codes for 16-bit linear signal (0..65535 of full well); shared: not to be written."""
        return self._lut()

    def _lut(self) -> np.ndarray:
        if self._lut8 is None:
            ramp = np.arange(65536, dtype=np.float32) / np.float32(65535.0)
            object.__setattr__(self, "_lut8", np.round(self.tone_curve(ramp) * 255.0).astype(np.uint8))
        return self._lut8

    def expose(self, irradiance: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Relative irradiance (float32 H×W×3) → 8-bit RGB as the camera writes it, before JPEG.

        Shot noise (variance = electrons) and read noise in one Gaussian draw of their summed
        variance, then the tone curve through a 16-bit table (:meth:`_encode8`): one fused pass
        over the frame after the draw (:func:`_expose_kernel`, the same float32 arithmetic in the
        same order as :meth:`expose_reference`, so the same files)."""
        irradiance = np.ascontiguousarray(irradiance, dtype=np.float32)
        noise = rng.standard_normal(irradiance.shape, dtype=np.float32)
        out = np.empty(irradiance.shape, np.uint8)
        _expose_kernel(irradiance.reshape(-1), noise.reshape(-1), np.float32(self.exposure * self.full_well_electrons),
                       np.float32(self.read_noise_electrons ** 2), np.float32(1.0 / self.full_well_electrons),
                       self._lut(), out.reshape(-1))
        return out

    def expose_reference(self, irradiance: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """:meth:`expose` in numpy, step by step (the tests hold the fused kernel to it)."""
        signal = np.multiply(irradiance, np.float32(self.exposure * self.full_well_electrons), dtype=np.float32)
        # Shot noise (variance = electrons) and read noise, in one draw: their sum is Gaussian with
        # the summed variance. Two temporaries at most (in place below).
        noise = rng.standard_normal(signal.shape, dtype=np.float32)
        sigma = np.maximum(signal, np.float32(0.0))
        sigma += np.float32(self.read_noise_electrons ** 2)
        np.sqrt(sigma, out=sigma)
        noise *= sigma
        del sigma
        signal += noise
        del noise
        signal *= np.float32(1.0 / self.full_well_electrons)
        return self._encode8(signal)

    def expose_noiseless(self, irradiance: np.ndarray) -> np.ndarray:
        """As :meth:`expose` without noise (the ideal rig), in one pass."""
        irradiance = np.ascontiguousarray(irradiance, dtype=np.float32)
        out = np.empty(irradiance.shape, np.uint8)
        _encode_kernel(irradiance.reshape(-1), np.float32(self.exposure), self._lut(), out.reshape(-1))
        return out

    def expose_noiseless_reference(self, irradiance: np.ndarray) -> np.ndarray:
        return self._encode8(np.multiply(irradiance, np.float32(self.exposure), dtype=np.float32))

    def encode_jpeg(self, rgb: np.ndarray) -> bytes:
        ok, data = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                                [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise InvalidParameterError("JPEG encoding failed")
        return data.tobytes()

    def download_s(self, size_bytes: int) -> float:
        return self.download_overhead_s + size_bytes / self.download_bytes_per_s


@numba.njit(inline="always", nogil=True, cache=True)    # no fastmath: the same float32 steps in every kernel
def tone_code(signal, lut):
    """A pixel's recorded 8-bit value: its exposed signal (float32, 1 = full well) as the 16-bit
    code the converter makes (clipped, rounded), through the tone table. The one encoding step of
    every sensor kernel (here, and the one-pass sensor in :mod:`app.hardware.virtual.imaging`)."""
    top = np.float32(65535.0)
    code = min(max(signal * top, np.float32(0.0)), top) + np.float32(0.5)
    return lut[np.int64(np.uint16(code))]


@numba.njit(parallel=True, nogil=True, cache=True)    # no fastmath: bit for bit what expose_reference computes
def _expose_kernel(irradiance, noise, electrons_per_unit, read_variance, per_electron, lut, out):
    zero = np.float32(0.0)
    for i in numba.prange(irradiance.size):
        signal = irradiance[i] * electrons_per_unit
        sigma = np.float32(np.sqrt(max(signal, zero) + read_variance))
        out[i] = tone_code((signal + noise[i] * sigma) * per_electron, lut)


@numba.njit(parallel=True, nogil=True, cache=True)
def _encode_kernel(irradiance, exposure, lut, out):
    for i in numba.prange(irradiance.size):
        out[i] = tone_code(irradiance[i] * exposure, lut)


def decode_jpeg(data: bytes) -> np.ndarray:
    """JPEG bytes → RGB uint8; a corrupt file is a camera error (what the camera delivered is bad)."""
    # Decoded straight into RGB (OpenCV ≥ 4.10): no channel swap of a 6-Mpx frame after it.
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR_RGB)
    if image is None:
        raise CameraError(f"the camera's file is not a decodable JPEG ({len(data)} bytes)",
                          remedy="try again; if it persists, check the camera")
    return image
