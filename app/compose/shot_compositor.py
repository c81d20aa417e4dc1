"""Turning a shot's photos into the picture, one photo at a time (the worker thread's job).

For each layer the camera delivers two photos (over the two backgrounds) and, where the shot uses
them, two clean plates (the plain backgrounds, same focus and exposure). Each photo is processed
the moment it arrives, so that after the last capture only one photo, one matte and one blend
remain:

1. linearise: undo the camera's tone curve (calibration's response table);
2. register: warp into the output frame with ``output_from_display @ display_from_camera``, where
   the camera-from-display homography is the calibrated one at the standard focus composed with
   the focus's magnification change about the optical centre (eq 17–18: a scale of ``1/lambda``);
3. when the layer is complete, matte (eq 21) against the plates (photographed in the shot or
   stored by the station, :meth:`ShotCompositor.add_stored_plates`), or against the backgrounds as
   the calibration predicts the camera sees them; convert to the scene's linear premultiplied
   colour (black level and gain, as :func:`app.compose.photometry.scene_from_camera`), undo the
   scene gain the layers were shown with (headroom for scenes brighter than the display's white);
   blend under the layers before it (eq 22). The three are one fused pass
   (:func:`app.compose.kernels.matte_scene_under`), and the picture and its sRGB encoding another
   (:func:`app.compose.kernels.picture`): the work left after the last capture.

Memory: only registered, output-sized float images are kept (at most four per layer), never the
camera-sized ones.
"""

from __future__ import annotations

import cv2
import numpy as np

from app.compose import kernels
from app.compose.blending import IncrementalCompositor
from app.colour import srgb8_boundaries
from app.compose.brackets import HighlightMerge
from app.compose.photometry import camera_from_display_value
from app.compose.registration import area_reduction, check_homography, scale_about, warp_reduced, warp_to_output
from app.compose.surface_join import SurfaceJoin
from app.errors import CameraError, InvalidParameterError

PHOTO_ROLES = ("shot_1", "shot_2", "plate_1", "plate_2", "highlight", "highlight_1", "highlight_2", "highlight_rung2")
MIN_SEPARATION = 1e-4      # squared linear distance of the backgrounds below which alpha is undetermined (matting)
PLATE_SMOOTHING_PX = 4.0   # Gaussian sigma, output px: far below vignetting's scale, averages ~200 px of noise
# A highlight photo's black is measured on at least this many of its pixels outside its reach.
MIN_BLACK_PIXELS = 1000


def _black_scale_as_photographed(frame: np.ndarray, black_camera: np.ndarray, reach: np.ndarray, exposure: float):
    """The display's black as a highlight photo recorded it, as three factors on the calibrated
    ``g b`` (``black_camera``, 3-D as :func:`app.compose.kernels.sums_outside` takes it): the
    photo's own mean outside its ``reach`` (H×W), where the display showed only black, over the
    calibrated one's there at the exposure. At ``T`` times the exposure the pedestal is one 8-bit
    code rounded (the camera's quantisation, not shared by the calibration's ``T g b``); merged at
    weight ``E / T`` that code was a disc of light around each lamp (night-street: 0.04 of white
    around its 499× lamps; the measure took it from 29.29 to 29.60 dB). Too few such pixels: the
    calibrated one as is (factors 1)."""
    measured, predicted, count = kernels.sums_outside(frame, reach, black_camera, exposure)
    if count < MIN_BLACK_PIXELS:
        return np.ones(3, np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(predicted > 0, measured / predicted, 1.0)
    # A photo far off its calibrated black is not quantisation: keep the calibration's.
    return np.where((scale > 0.5) & (scale < 2.0), scale, 1.0).astype(np.float32)


def _as_3d(value: np.ndarray) -> np.ndarray:
    """A number, a triple or an H×W×C map as a float32 3-D array (length-1 axes where one value
    serves all), the shape the fused kernels index."""
    value = np.asarray(value, np.float32)
    if value.ndim == 0:
        return value.reshape(1, 1, 1)
    if value.ndim == 1:
        return value.reshape(1, 1, -1)
    return np.ascontiguousarray(value)


class ShotCompositor:
    """Composites one shot. ``backgrounds`` are the two linear colours the display showed."""

    def __init__(self, *, output_size: tuple[int, int], output_from_display: np.ndarray, calibration,
                 backgrounds: tuple, use_plates: bool, camera_size: tuple[int, int], scene_gain: float = 1.0,
                 surface_join: bool = False):
        self.width, self.height = output_size
        self.output_from_display = np.asarray(output_from_display, np.float64)
        self.calibration = calibration
        self.backgrounds = tuple(np.asarray(b, np.float32).reshape(3) for b in backgrounds)
        if float(np.sum((self.backgrounds[0] - self.backgrounds[1]) ** 2)) < MIN_SEPARATION:
            raise InvalidParameterError(
                f"the two backgrounds are too alike to matte against ({self.backgrounds[0].tolist()} and "
                f"{self.backgrounds[1].tolist()}): choose backgrounds that differ")
        self.use_plates = use_plates
        if not scene_gain > 0:
            raise InvalidParameterError(f"scene_gain must be positive, got {scene_gain!r}")
        self.scene_gain = float(scene_gain)
        self.camera_width, self.camera_height = camera_size
        self.blend = IncrementalCompositor(self.height, self.width)
        # Slices of one surface added, not laid over each other (issue 12, app.compose.surface_join):
        # each layer's ``join`` says where it continues the surface of the layer before it.
        self.join = SurfaceJoin(self.height, self.width) if surface_join else None
        self._pending: dict[int, dict[str, np.ndarray]] = {}
        self._gain_cache: dict[float, np.ndarray | float] = {}
        self.last_alpha: np.ndarray | None = None
        self._picture: tuple[np.ndarray, np.ndarray] | None = None
        # reserve_layer: the layers up to the reserved one, while the layers after it are blended
        # into ``blend`` (a segment of their own).
        self._front: IncrementalCompositor | None = None
        self._reserved_came = False

    # -- geometry ------------------------------------------------------------------------
    def output_from_camera(self, scale: float) -> np.ndarray:
        """For a photo taken at a focus whose eq-18 factor is ``scale`` (lambda)."""
        centre = (self.camera_width / 2.0 - 0.5, self.camera_height / 2.0 - 0.5)
        camera_from_display = scale_about(1.0 / scale, centre) @ np.asarray(self.calibration.camera_from_display)
        return self.output_from_display @ np.linalg.inv(camera_from_display)

    def _gain(self, scale: float):
        gain = self.calibration.gain
        if np.ndim(gain) == 0:
            return float(gain)
        if scale not in self._gain_cache:
            warped = warp_to_output(np.asarray(gain, np.float32), self.output_from_camera(scale),
                                    (self.width, self.height))
            self._gain_cache[scale] = np.maximum(warped, 1e-6)[..., None]
        return self._gain_cache[scale]

    # -- the photos ----------------------------------------------------------------------
    def register(self, pixels: np.ndarray, scale: float) -> np.ndarray:
        """Linearise and warp one camera frame into the output frame."""
        pixels = np.asarray(pixels)
        if pixels.ndim != 3 or pixels.shape[:2] != (self.camera_height, self.camera_width):
            # What the camera delivered is wrong (a changed image-size setting, a bad download).
            raise CameraError(
                f"a photo of shape {pixels.shape} does not come from this camera "
                f"({self.camera_width}x{self.camera_height} RGB)",
                remedy="check the camera's image size setting, or recalibrate after changing it")
        # One fused pass (numpy's per-channel lookup makes three). The whole frame is linearised:
        # cropping it to the picture's footprint would move the area reduction's sampling grid,
        # which measurably changes the sharpest layers (35.5 -> 32.9 dB in the all-sharp test).
        output_from_camera = check_homography(self.output_from_camera(scale))
        reduction = area_reduction(output_from_camera, (self.camera_width, self.camera_height))
        if reduction is None:
            linear = kernels.linearise(pixels, self.calibration.response.lut)
            return warp_to_output(linear, output_from_camera, (self.width, self.height))
        # Linearised and area-reduced in one pass (the camera-sized float image is never made:
        # measured 29 against 50 ms for the two apart, at 3008 × 2000 to 1203 × 800), then warped.
        size, output_from_reduced = reduction
        reduced = kernels.linearise_reduced(pixels, self.calibration.response.lut, size)
        return warp_reduced(reduced, output_from_reduced, (self.width, self.height))

    def add_photo(self, layer_key: int, role: str, pixels: np.ndarray, scale: float, *, highlight=None,
                  support=None, layer_gain: float = 1.0, join=None):
        """Take one photo; when its layer is complete, matte and blend it.

        ``highlight``, a tuple of :class:`~app.compose.brackets.HighlightMerge` on a layer's photos,
        says it has highlight photos (roles ``highlight_1``, ``highlight_2``: one per background;
        ``highlight``, ``highlight_rung2``, …: shared by both shots, the excess split off the
        layer's own light and cut into rungs), each merged with its weight into the shots it
        serves before matting (:func:`app.compose.brackets.merge_highlight`; the last tuple given
        counts: the session gives the exposures the camera used). A photo's ``reach``, an H×W
        map of where its content can reach (grown by the blur, output frame), merges it only
        there: elsewhere the frame is black and its photo only camera noise, which the weight
        ``E / T`` would amplify into the layer. ``layer_gain``: the
        layer was shown that much dimmer than the scene (its own highlights under white); it is
        divided out with the scene gain. ``support``
        (H×W in the output frame, 0..1) is where the layer can have content: its matte is zeroed
        elsewhere (the matting's error where the layer is empty would otherwise add up over layers).
        ``join`` (with ``surface_join``): ``(mask, cover)`` of
        :meth:`app.compose.surface_join.SurfaceJoin.before` for this layer, or None (nowhere).

        Returns ``(colour, alpha)`` of the layer (scene-linear, premultiplied) once it is complete,
        else ``None``.
        """
        if role not in PHOTO_ROLES:
            raise InvalidParameterError(f"photo role must be one of {PHOTO_ROLES}, got {role!r}")
        photos = self._pending.setdefault(layer_key, {})
        if highlight is not None:
            if not all(isinstance(merge, HighlightMerge) and merge.role in PHOTO_ROLES for merge in highlight):
                raise InvalidParameterError(f"highlight must be HighlightMerge entries with photo roles, got {highlight!r}")
            photos["_highlight"] = tuple(highlight)
        if layer_gain != 1.0:
            if not layer_gain > 0:
                raise InvalidParameterError(f"layer_gain must be positive, got {layer_gain!r}")
            photos["_gain"] = float(layer_gain)
        if support is not None:
            photos["_support"] = support
        if join is not None:
            photos["_join"] = join
        registered = self.register(pixels, scale)
        if role.startswith("plate"):
            # A plate is a uniform background seen through the lens: only slow variations
            # (vignetting, screen non-uniformity, black level) are signal; its pixel noise would
            # enter the matte, so it is low-passed (as it arrives, not after the last photo).
            registered = cv2.GaussianBlur(registered, (0, 0), PLATE_SMOOTHING_PX)
        photos[role] = registered
        needed = ["shot_1", "shot_2"] + (["plate_1", "plate_2"] if self.use_plates else []) \
            + [merge.role for merge in photos.get("_highlight", ())]
        if not all(r in photos for r in needed):
            return None
        del self._pending[layer_key]
        return self._matte_and_blend(photos, scale)

    def add_stored_plates(self, layer_key: int, plate_1: np.ndarray, plate_2: np.ndarray,
                          camera_from_stored: np.ndarray, scale: float) -> None:
        """A layer's two clean plates from the station's store (:mod:`app.shoot.plates`): linear
        camera frames sampled coarser than the photos (``camera_from_stored`` maps their pixels to
        camera pixels). Registered and low-passed as a photographed plate is, ahead of the layer's
        shots (the worker does it while the camera works)."""
        if self._pending.get(layer_key, {}).keys() & {"plate_1", "plate_2"}:
            raise InvalidParameterError(f"layer {layer_key} already has clean plates")
        output_from_stored = self.output_from_camera(scale) @ np.asarray(camera_from_stored, np.float64)
        photos = self._pending.setdefault(layer_key, {})
        for role, plate in (("plate_1", plate_1), ("plate_2", plate_2)):
            registered = warp_to_output(np.asarray(plate, np.float32), output_from_stored, (self.width, self.height))
            photos[role] = cv2.GaussianBlur(registered, (0, 0), PLATE_SMOOTHING_PX)

    def _matte_and_blend(self, photos: dict, scale: float):
        gain = self._gain(scale)
        black = self.calibration.black_level
        if self.use_plates:
            k1, k2 = photos["plate_1"], photos["plate_2"]
        else:
            k1, k2 = (self.calibration.response.as_recorded(camera_from_display_value(b, gain=gain, black_level=black))
                      for b in self.backgrounds)
            if np.ndim(gain) == 0:
                k1, k2 = k1.reshape(3), k2.reshape(3)
            else:
                k1, k2 = (np.ascontiguousarray(np.broadcast_to(k, photos["shot_1"].shape)) for k in (k1, k2))
        shots = [photos["shot_1"], photos["shot_2"]]
        if photos.get("_highlight"):
            # The highlight photos merged into the shots before matting (the fused pass mattes
            # the merged shots), in place: the registered shots are this layer's own arrays.
            black_camera = _as_3d(camera_from_display_value(0.0, gain=gain, black_level=black))
            shots = [np.require(shot, np.float32, ["C", "W"]) for shot in shots]
            for merge in photos["_highlight"]:
                frame = photos[merge.role]
                reach = None if merge.reach is None else np.ascontiguousarray(merge.reach, np.float32)
                black_scale = (np.ones(3, np.float32) if reach is None
                               else _black_scale_as_photographed(frame, black_camera, reach, merge.exposure))
                kernels.merge_highlight_inside(tuple(shots[n] if n in merge.serves else None for n in (0, 1)), frame,
                                               reach, black_camera, black_scale, weight=merge.weight,
                                               exposure=merge.exposure)
        # Eq 21, the scene's colour (scene_from_camera, the scene gain undone, the support mask
        # applied) and eq 22 in one pass: this is the work left after the last capture.
        k1, k2 = (np.ascontiguousarray(np.asarray(k, np.float32).reshape(-1, 1, 3) if np.ndim(k) == 1 else k)
                  for k in (k1, k2))
        gain_map = np.ascontiguousarray(np.asarray(gain, np.float32).reshape(1, 1) if np.ndim(gain) == 0
                                        else np.asarray(gain, np.float32)[..., 0])
        self._join_before(photos.get("_join"))
        premultiplied, alpha = kernels.matte_scene_under(
            shots[0], shots[1], k1, k2, gain_map, black_level=black, scale=1.0 / (self.scene_gain * photos.get("_gain", 1.0)),
            min_separation=MIN_SEPARATION, acc_colour=self.blend.colour, acc_alpha=self.blend.alpha,
            support=photos.get("_support"))
        self._join_after(premultiplied, alpha)
        self.blend.layers_added += 1
        self._picture = None
        self.last_alpha = alpha
        return premultiplied, alpha

    def add_layer(self, premultiplied: np.ndarray, alpha: np.ndarray, join=None):
        """A layer that was not photographed (composited from the renderer: scene-linear
        premultiplied colour and coverage in the output frame), blended in its turn (eq 22)."""
        premultiplied, alpha = self._check_digital(premultiplied, alpha)
        self._join_before(join)
        self.blend.add(premultiplied, alpha)
        self._join_after(premultiplied, alpha)
        self._picture = None     # the cached picture is the one before this layer
        self.last_alpha = alpha
        return premultiplied, alpha

    def _check_digital(self, premultiplied, alpha):
        premultiplied = np.asarray(premultiplied, np.float32)
        alpha = np.asarray(alpha, np.float32)
        if premultiplied.shape != (self.height, self.width, 3) or alpha.shape != (self.height, self.width):
            raise InvalidParameterError(
                f"a digital layer must be {self.height}x{self.width} (colour and alpha), got {premultiplied.shape} "
                f"and {alpha.shape}")
        return premultiplied, alpha

    @property
    def can_reserve(self) -> bool:
        """Whether :meth:`reserve_layer` may be called now."""
        return self.join is None and self._front is None

    @property
    def reserved(self) -> bool:
        """A layer's place is held and the layer has not come yet."""
        return self._front is not None and not self._reserved_came

    @property
    def layers_added(self) -> int:
        return self.blend.layers_added + (self._front.layers_added if self._front is not None else 0)

    def reserve_layer(self) -> None:
        """The next layer in front-to-back order comes later (a digital layer made on a thread of
        its own): the layers after it are blended into an accumulator of their own (a segment),
        :meth:`add_reserved_layer` puts the layer behind the layers before it whenever it comes,
        and the picture is the front part *under* the segment. Eq 22's *under* is associative
        (``(A under D) under S = A under (D under S)``): the in-order picture to float rounding,
        and always the same grouping, however late the layer comes (the same shot gives the same
        picture bit for bit). Once a shot, and not with surface joins (they read the layers
        before each join in order). Until the layer comes, the picture so far (:meth:`picture`)
        is the layers before it."""
        if not self.can_reserve:
            raise InvalidParameterError("a layer can be reserved once a shot and without surface joins")
        self._front, self.blend = self.blend, IncrementalCompositor(self.height, self.width)
        self._reserved_came = False
        self._picture = None

    def add_reserved_layer(self, premultiplied: np.ndarray, alpha: np.ndarray):
        """The layer :meth:`reserve_layer` held a place for (as :meth:`add_layer`)."""
        if not self.reserved:
            raise InvalidParameterError("no layer is reserved")
        premultiplied, alpha = self._check_digital(premultiplied, alpha)
        self._front.add(premultiplied, alpha)
        self._reserved_came = True
        self._picture = None
        self.last_alpha = alpha
        return premultiplied, alpha

    def _accumulated(self) -> tuple[np.ndarray, np.ndarray]:
        """All layers blended so far: the front part under the segment where a layer was
        reserved (the front alone until it came)."""
        if self._front is None:
            return self.blend.colour, self.blend.alpha
        if not self._reserved_came:
            return self._front.colour, self._front.alpha
        colour, alpha = self._front.colour.copy(), self._front.alpha.copy()
        kernels.accumulate_under(colour, alpha, self.blend.colour, self.blend.alpha)
        return colour, alpha

    def _join_before(self, join) -> None:
        if self.join is not None:
            self.join.before(self.blend.colour, self.blend.alpha, *(join if join is not None else (None,)))

    def _join_after(self, premultiplied, alpha) -> None:
        if self.join is not None:
            self.join.after(self.blend.colour, self.blend.alpha, premultiplied, alpha)

    # -- results -------------------------------------------------------------------------
    def picture(self) -> tuple[np.ndarray, np.ndarray]:
        """The picture so far (eq 23, uncovered pixels black, clipped at 0) and its 8-bit sRGB
        encoding, from one pass; computed once per layer added. Do not modify them."""
        if self._picture is None:
            colour, alpha = self._accumulated()
            if self.join is not None:
                colour, alpha = self.join.closed(colour, alpha)
            self._picture = kernels.picture(colour, alpha, srgb8_boundaries())
        return self._picture

    def linear_image(self) -> np.ndarray:
        return self.picture()[0]

    def srgb_image(self) -> np.ndarray:
        return self.picture()[1]

