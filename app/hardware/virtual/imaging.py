"""How the virtual camera sees the screen: defocus PSF in the screen plane, the sensor pixel's
footprint, magnification (eq 17) and misalignment, natural vignetting. Pure functions.

Coordinates: display pixel centres at integer + 0.5, the optical axis through the display's
centre (misalignment is a homography in camera pixels on top). A display sample at ``x_s``
(``oversample`` samples per display pixel) lies ``X = (x_s + 0.5 - W_s / 2) * pitch / oversample``
mm from the axis and is imaged at ``m X`` mm on the sensor, ``m = v / u``.
"""

from __future__ import annotations

import functools
import math

import cv2
import numba
import numpy as np

from app.compose.registration import scale_about
from app.halves import both_at_once
from app.hardware.virtual.lens import LensModel, psf_kernel
from app.hardware.virtual.sensor import SensorModel, tone_code


def camera_from_screen(*, screen_size: tuple[int, int], oversample: int, pitch_mm: float, magnification: float,
                       sensor: SensorModel, standard_magnification: float | None = None,
                       misalignment: np.ndarray | None = None) -> np.ndarray:
    """The 3×3 homography from display-sample coordinates to camera pixel coordinates.

    The misalignment is the screen's pose as the camera sees it *at the standard focus*
    (magnification ``standard_magnification``); refocusing then scales the image about the optical
    centre (the sensor's centre) by ``magnification / standard_magnification`` (eq 17), which is
    what eq 18's lambda undoes.
    """
    m_s = magnification if standard_magnification is None else standard_magnification
    w_s, h_s = screen_size[0] * oversample, screen_size[1] * oversample
    scale = m_s * pitch_mm / (oversample * sensor.pitch_mm)
    cx, cy = sensor.width_px / 2.0 - 0.5, sensor.height_px / 2.0 - 0.5
    standard = np.array([
        [scale, 0.0, scale * (0.5 - w_s / 2.0) + cx],
        [0.0, scale, scale * (0.5 - h_s / 2.0) + cy],
        [0.0, 0.0, 1.0]])
    if misalignment is not None:
        standard = np.asarray(misalignment, np.float64) @ standard
    return scale_about(magnification / m_s, (cx, cy)) @ standard


def natural_vignetting(sensor: SensorModel, image_distance_mm: float) -> np.ndarray:
    """cos^4 of the chief ray's angle at each camera pixel (H×W float32)."""
    xs = (np.arange(sensor.width_px, dtype=np.float32) + 0.5 - sensor.width_px / 2) * sensor.pitch_mm
    ys = (np.arange(sensor.height_px, dtype=np.float32) + 0.5 - sensor.height_px / 2) * sensor.pitch_mm
    tan2 = (xs[None, :] ** 2 + ys[:, None] ** 2) / np.float32(image_distance_mm ** 2)
    return (1.0 / (1.0 + tan2) ** 2).astype(np.float32)


def _convolve(image: np.ndarray, kernel: np.ndarray, footprint_sigma: float = 0.0) -> np.ndarray:
    """``image`` (H×W or H×W×C float32) correlated with ``kernel`` as OpenCV's ``filter2D`` does
    it, outside the frame dark (the display's bezel), then (``footprint_sigma`` > 0) blurred by the
    sensor pixel's Gaussian footprint of that σ (:func:`blurred_screen`). Through the spectrum the
    footprint is folded into the kernel: one transform, and the light the defocus spreads past the
    frame's edge is blurred back in as a lens would (a Gaussian blur after the crop takes it dark;
    the two differ within the Gaussian's few samples of the edge, elsewhere to float rounding)."""
    if kernel.shape[0] >= _DFT_KERNEL_SIDE and image.shape[0] >= _DFT_MIN_ROWS:
        return _correlate_by_dft(image, _with_footprint(kernel, footprint_sigma))
    if kernel.shape == (1, 1):
        out = image * kernel[0, 0]
    else:
        # Small kernels OpenCV applies directly, on every core already.
        out = cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_CONSTANT)
    return _footprint_blur(out, footprint_sigma)


def _footprint_blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """``image`` blurred by the sensor pixel's Gaussian footprint (σ in screen samples; 0: as it is),
    outside the frame dark."""
    return cv2.GaussianBlur(image, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT) if sigma > 0.0 else image


def _with_footprint(kernel: np.ndarray, sigma: float) -> np.ndarray:
    """``kernel`` convolved with the Gaussian that ``cv2.GaussianBlur`` applies to a float32 frame
    for ``sigma`` (its side ``round(8 σ + 1)``, made odd), grown by that Gaussian's reach."""
    if sigma <= 0.0:
        return kernel
    side = int(round(sigma * 8.0 + 1.0)) | 1
    taps = cv2.getGaussianKernel(side, sigma, cv2.CV_32F)
    reach = side // 2
    grown = np.pad(np.asarray(kernel, np.float32), reach)
    # sepFilter2D correlates; the Gaussian is symmetric, so this is the convolution.
    return cv2.sepFilter2D(grown, -1, taps, taps, borderType=cv2.BORDER_CONSTANT)


#: Kernels from this side up are applied through the frame's spectrum (:func:`_correlate_by_dft`),
#: on frames of at least this many rows; smaller ones by ``filter2D`` directly.
_DFT_KERNEL_SIDE = 13
_DFT_MIN_ROWS = 256


def _correlate_by_dft(image: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """The large-kernel correlation through each channel's padded real spectrum.

    Why not ``filter2D``: its DFT path keeps to one core, transforms the kernel again for every
    call and every channel, and tiles the frame. Here each channel takes a real transform (OpenCV
    keeps half of its conjugate-symmetric spectrum, packed: half the work of a complex one), the
    kernel's spectrum is kept for the layer's next photo (the same focus, the same kernel), and the
    channels are split over both cores (OpenCV's DFT lets go of the interpreter lock). Two real
    channels packed into one complex frame cost the same transform; a third, alone in its complex
    frame, cost a whole one, and the kernel's complex spectrum twice a real one: about a quarter
    of the CPU time less per photo than that packing. The same values to float32 rounding (≈ 3e-7
    of the frame's scale, against a float64 correlation)."""
    planes = [image] if image.ndim == 2 else [image[..., c] for c in range(image.shape[2])]
    h, w = planes[0].shape
    kernel = np.ascontiguousarray(kernel, np.float32)
    spectra = _kernel_spectrum(kernel.tobytes(), kernel.shape, (h, w))
    ry, rx = kernel.shape[0] // 2, kernel.shape[1] // 2
    out = np.empty_like(image)
    result = [out] if image.ndim == 2 else [out[..., c] for c in range(image.shape[2])]

    def channels(first: int, last: int) -> None:
        for c in range(first, last):
            padded = np.zeros(spectra.padded, np.float32)
            padded[:h, :w] = planes[c]
            spectrum = cv2.dft(padded)                      # packed (CCS) real spectrum
            cv2.mulSpectrums(spectrum, spectra.packed, 0, spectrum)
            back = cv2.idft(spectrum, flags=cv2.DFT_SCALE | cv2.DFT_REAL_OUTPUT)
            result[c][...] = back[ry:ry + h, rx:rx + w]

    if len(planes) == 1:
        channels(0, 1)
    else:     # the first channel(s) here, the rest on the second core
        cut = (len(planes) + 1) // 2
        both_at_once(lambda: channels(0, cut), lambda: channels(cut, len(planes)))
    return out


class _KernelSpectrum:
    def __init__(self, kernel: np.ndarray, frame: tuple[int, int]):
        kh, kw = kernel.shape
        # The linear (not circular) correlation fits: the frame plus the kernel's reach, padded to
        # a size the DFT is fast at.
        self.padded = (cv2.getOptimalDFTSize(frame[0] + kh - 1), cv2.getOptimalDFTSize(frame[1] + kw - 1))
        flipped = np.zeros(self.padded, np.float32)
        # Correlation is convolution with the kernel turned by 180° (filter2D's convention).
        flipped[:kh, :kw] = kernel[::-1, ::-1]
        self.packed = cv2.dft(flipped)


# One kept (9 MB at 1920 × 1080): a layer's photos share their focus, so their kernel.
@functools.lru_cache(maxsize=1)
def _kernel_spectrum(kernel_bytes: bytes, shape: tuple[int, int], frame: tuple[int, int]) -> _KernelSpectrum:
    kernel = np.frombuffer(kernel_bytes, np.float32).reshape(shape)
    return _KernelSpectrum(kernel, frame)


class DefocusMemo:
    """Blur once per focus position what every plain background shares: a constant channel's
    blur is the constant times the blurred screen area (the bezel around it is dark), so the
    clean plates and check photos cost no convolution. The convolution is linear: the same
    result to float rounding. (Keeping the last photo's blurred channels too, to reuse the red
    channel both backgrounds' shots share, saved a sixth of the convolutions for 77 MiB of peak
    memory: not done.) A frame is judged plain by its 8-bit codes."""

    def __init__(self):
        self._ones: tuple | None = None        # (psf key, blurred screen area)
        self.reused = 0

    def blur_constant(self, value, shape: tuple[int, int], radius_px: float, lens: LensModel,
                      footprint_sigma: float = 0.0) -> np.ndarray:
        key = (round(float(radius_px), 9), lens, shape, footprint_sigma)
        if self._ones is None or self._ones[0] != key:
            self._ones = (key, _convolve(np.ones(shape, np.float32), psf_kernel(radius_px, lens), footprint_sigma))
        self.reused += 1
        return self._ones[1] * np.float32(value)


def defocus_screen(radiance: np.ndarray, blur_px: tuple[float, float, float], lens: LensModel,
                   memo: DefocusMemo | None = None, codes: np.ndarray | None = None,
                   footprint_sigma: float = 0.0) -> np.ndarray:
    """Convolve the screen's radiance with the PSF, per channel when the radii differ
    (longitudinal colour), and varying over the field when the lens has cat's eye; then (σ > 0)
    with the sensor pixel's Gaussian footprint (:func:`_convolve`). With a ``memo`` and the
    frame's 8-bit ``codes`` (one sample per pixel), a plain frame is not convolved
    (:class:`DefocusMemo`)."""
    same = max(blur_px) - min(blur_px) < 1e-6
    if lens.cats_eye:
        # The field's blend of PSFs does not commute with the footprint: blurred after it.
        return _footprint_blur(_defocus_field_varying(radiance, blur_px, lens), footprint_sigma)
    plain = (memo is not None and codes is not None and codes.shape == radiance.shape
             and all(codes[..., c].min() == codes[..., c].max() for c in range(3)))
    if same and not plain:
        return _convolve(radiance, psf_kernel(blur_px[1], lens), footprint_sigma)
    out = np.empty_like(radiance)
    for c in range(3):
        channel = np.ascontiguousarray(radiance[..., c])
        radius = blur_px[1] if same else blur_px[c]
        if plain:
            out[..., c] = memo.blur_constant(channel.flat[0], channel.shape, radius, lens, footprint_sigma)
        else:
            out[..., c] = _convolve(channel, psf_kernel(radius, lens), footprint_sigma)
    return out


def _defocus_field_varying(radiance, blur_px, lens):
    """Cat's eye: PSFs for a 3×3 grid of field positions, blended with bilinear (hat) weights."""
    h, w, _ = radiance.shape
    fx = np.linspace(-1.0, 1.0, w, dtype=np.float32)
    fy = np.linspace(-1.0, 1.0, h, dtype=np.float32)
    out = np.zeros_like(radiance)
    for gy in (-1.0, 0.0, 1.0):
        wy = np.clip(1.0 - np.abs(fy - gy), 0, 1)
        for gx in (-1.0, 0.0, 1.0):
            wx = np.clip(1.0 - np.abs(fx - gx), 0, 1)
            weight = (wy[:, None] * wx[None, :])[..., None]
            blurred = np.empty_like(radiance)
            for c in range(3):
                blurred[..., c] = _convolve(np.ascontiguousarray(radiance[..., c]),
                                            psf_kernel(blur_px[c], lens, field=(gx, gy)))
            out += weight * blurred
    return out


class BlurredScreen:
    """The screen's light after the lens (its defocus PSF and the sensor pixel's footprint, in
    screen samples) and where it lands on the sensor: :meth:`irradiance` of the whole sensor or
    of a band of its rows (the same pixels: a band of the warp's output is the warp of the band)."""

    def __init__(self, blurred: np.ndarray, screen_from_camera: np.ndarray, sensor: SensorModel,
                 image_distance_mm: float):
        self.blurred = blurred
        self.screen_from_camera = screen_from_camera
        self.sensor = sensor
        self.image_distance_mm = image_distance_mm

    def irradiance(self, rows: tuple[int, int] | None = None) -> np.ndarray:
        """Sensor rows ``[y0, y1)`` (all of them by default), H×W_c×3 float32."""
        sensor = self.sensor
        y0, y1 = (0, sensor.height_px) if rows is None else rows
        # The inverse map (camera px → screen samples) given to OpenCV as such, shifted to the
        # band's first row: every band samples the screen where the whole frame would.
        band_from_top = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, float(y0)], [0.0, 0.0, 1.0]])
        inverse = self.screen_from_camera @ band_from_top
        size, flags = (sensor.width_px, y1 - y0), cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        if _is_affine(inverse):
            # An aligned camera (the ideal rig): no division per pixel, 1.5× faster. Both warps
            # sample at 1/32 px; their rounding differs by that step in a few per cent of pixels.
            irradiance = cv2.warpAffine(self.blurred, inverse[:2], size, flags=flags,
                                        borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        else:
            irradiance = cv2.warpPerspective(self.blurred, inverse, size, flags=flags,
                                             borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        if sensor.natural_vignetting:
            irradiance *= _vignetting_at(sensor, self.image_distance_mm)[y0:y1, :, None]
        return irradiance


    def encoded_noiseless(self, exposure_scale: float = 1.0) -> np.ndarray | None:
        """The noiseless sensor's 8-bit frame (:meth:`SensorModel.expose_noiseless` of
        :meth:`irradiance` times ``exposure_scale``) in one pass over the sensor: each pixel's
        bilinear sample of the blurred screen, its exposure and the tone curve's table, with no
        camera-sized float frame between them (72 MB written and read again at 3008 × 2000).
        Where the camera is aligned (an axis-aligned map) and without vignetting (the ideal rig); else
        ``None``. It samples where the warp does, at the exact position (OpenCV rounds it to
        1/32 px), so a code may differ by one where that rounding crosses a code's edge."""
        sensor, inverse = self.sensor, self.screen_from_camera
        if sensor.natural_vignetting or not _is_affine(inverse) or inverse[0, 1] != 0.0 or inverse[1, 0] != 0.0:
            return None
        h_s, w_s = self.blurred.shape[:2]
        if h_s < 2 or w_s < 2:
            return None
        rows, row_weights = _taps(inverse[1, 1] * np.arange(sensor.height_px) + inverse[1, 2], h_s)
        columns, column_weights = _taps(inverse[0, 0] * np.arange(sensor.width_px) + inverse[0, 2], w_s)
        out = np.empty((sensor.height_px, sensor.width_px, 3), np.uint8)
        _sample_and_encode(self.blurred, rows, row_weights, columns, column_weights, np.float32(exposure_scale),
                           np.float32(sensor.exposure), sensor.tone_table(), out)
        return out


def _is_affine(homography: np.ndarray) -> bool:
    return homography[2, 0] == 0.0 and homography[2, 1] == 0.0 and homography[2, 2] == 1.0


def _taps(position: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear taps along one axis, as index ``k`` (int64) and the weights of samples ``k`` and
    ``k + 1`` (float32), both always valid indices: a tap outside ``[0, size)`` (the dark bezel)
    has no weight, so the edge rows and columns keep only their own tap."""
    first = np.floor(position)
    frac = position - first
    first = first.astype(np.int64)
    low, high = 1.0 - frac, frac                  # weights of samples first and first + 1
    k = np.clip(first, 0, size - 2)
    weights = np.zeros((position.size, 2), np.float64)
    inside = (first >= 0) & (first <= size - 2)
    weights[inside, 0], weights[inside, 1] = low[inside], high[inside]
    before = first == -1                          # only sample 0 (= k) is on the screen
    weights[before, 0] = high[before]
    after = first == size - 1                     # only sample size - 1 (= k + 1) is
    weights[after, 1] = low[after]
    return k, weights.astype(np.float32)


@numba.njit(parallel=True, nogil=True, cache=True)
def _sample_and_encode(blurred, rows, row_weights, columns, column_weights, exposure_scale, exposure, lut, out):
    # Separable bilinear sampling (an axis-aligned map: each sensor row samples two screen rows,
    # each column two screen columns, the same for every row), then the sensor's float32 steps.
    for y in numba.prange(out.shape[0]):
        r = rows[y]
        a, b = row_weights[y, 0], row_weights[y, 1]
        for x in range(out.shape[1]):
            k = columns[x]
            p, q = column_weights[x, 0], column_weights[x, 1]
            for c in range(3):
                upper = p * blurred[r, k, c] + q * blurred[r, k + 1, c]
                lower = p * blurred[r + 1, k, c] + q * blurred[r + 1, k + 1, c]
                out[y, x, c] = tone_code((a * upper + b * lower) * exposure_scale * exposure, lut)


def blurred_screen(radiance: np.ndarray, *, lens: LensModel, extension_mm: float, sensor_to_screen_mm: float,
                   pitch_mm: float, sensor: SensorModel, oversample: int = 1, standard_magnification: float | None = None,
                   misalignment: np.ndarray | None = None, memo: DefocusMemo | None = None,
                   codes: np.ndarray | None = None) -> BlurredScreen:
    """The screen's light after the lens (``radiance``: display samples, ``oversample`` per pixel;
    the lens at ``extension_mm``), ready to be warped onto the sensor (:class:`BlurredScreen`)."""
    radiance = np.ascontiguousarray(radiance, dtype=np.float32)
    h_s, w_s, _ = radiance.shape
    blur_px = tuple(lens.screen_blur_mm(extension_mm, sensor_to_screen_mm, channel_offset_mm=offset)
                    / pitch_mm * oversample for offset in lens.channel_offsets_mm())
    m = lens.magnification(extension_mm, sensor_to_screen_mm)
    # A sensor pixel integrates over its area (and the camera's anti-aliasing filter spreads it a
    # little more): in display samples its footprint is p_c / (m pitch / oversample).
    footprint = sensor.pitch_mm / (m * pitch_mm / oversample)
    sigma = 0.45 * footprint
    blurred = defocus_screen(radiance, blur_px, lens, memo, codes, footprint_sigma=sigma if sigma > 0.3 else 0.0)
    homography = camera_from_screen(screen_size=(w_s // oversample, h_s // oversample), oversample=oversample,
                                    pitch_mm=pitch_mm, magnification=m, sensor=sensor,
                                    standard_magnification=standard_magnification, misalignment=misalignment)
    return BlurredScreen(blurred, np.linalg.inv(homography), sensor, lens.focal_mm + extension_mm)


@functools.lru_cache(maxsize=1)
def _vignetting_at(sensor: SensorModel, image_distance_mm: float) -> np.ndarray:
    # The photos of one layer share their focus: the map is made once per layer.
    map_ = natural_vignetting(sensor, image_distance_mm)
    map_.setflags(write=False)
    return map_


def misalignment_homography(*, rotation_deg: float = 0.0, shift_px: tuple[float, float] = (0.0, 0.0),
                            tilt: tuple[float, float] = (0.0, 0.0), size: tuple[int, int]) -> np.ndarray:
    """A small camera misalignment in camera pixels: rotation about the frame centre, a shift, and a
    keystone tilt (perspective terms, per pixel)."""
    w, h = size
    c, s = math.cos(math.radians(rotation_deg)), math.sin(math.radians(rotation_deg))
    to_centre = np.array([[1, 0, -w / 2], [0, 1, -h / 2], [0, 0, 1]], np.float64)
    rotate = np.array([[c, -s, 0], [s, c, 0], [tilt[0], tilt[1], 1]], np.float64)
    back = np.array([[1, 0, w / 2 + shift_px[0]], [0, 1, h / 2 + shift_px[1]], [0, 0, 1]], np.float64)
    return back @ rotate @ to_centre
