"""Highlights beyond the display's white (issue 12, item 4): bracketed frames instead of a dimmed
scene.

The display clips at its white (1.0, linear). Without brackets the whole scene is shown dimmer by
the scene gain (at most 8×), which costs the shadows most of their 8-bit levels. With brackets the
scene is shown at gain 1 and a layer whose light ``c`` (eq 6, linear, over either background)
exceeds white becomes

- a *base* frame ``min(c, 1)``, photographed as usual, and
- a *highlight* frame ``max(c − 1, 0) / E`` with ``E`` the layer's peak excess (the frame uses
  the display's whole range), photographed with ``T`` times the shot's exposure time, where ``T``
  is as long as the camera allows without clipping the *blurred* highlight: a small light spread
  by its bokeh disc is faint on the sensor, so ``T`` goes up to ``E`` (the excess recorded at its
  own scale, far above the camera's noise and quantisation); a large bright area stays bright
  after the blur, so ``T`` stays near 1 and the frame is scaled by ``E / T`` after capture.

Merge, in the camera's linear light before matting (eq 19 holds for the sum because the lens's
blur is linear): with ``g`` the camera's signal for the display's white and ``b`` the display's
black level, ``base = g (b + (1 − b) x_b)`` and ``highlight = T g (b + (1 − b) x_h)``, so
``base + (E / T)(highlight − T g b) = g (b + (1 − b)(x_b + E x_h))``: the photo of a display that
could show ``x_b + E x_h`` — the layer's light, unclipped.

Only layers with such light pay, and since issue 13 one photo, not two: the excess is split off
the layer's own premultiplied light ``F`` (``h = max(F − α, 0)``, the same over either
background) instead of off ``c`` over each background, so one highlight frame serves both shots
(:func:`bracket_frames`, ``shared``). A layer whose excess is small is not bracketed at all but
shown at its own gain (the compositor divides it out): measured in ``tests/bench/bench_fidelity.py``
(the highlight policies), switchable in ``[fidelity]`` (``shared_highlight``,
``highlight_gain_max_excess``). The frames and their exposure are chosen here, numpy only.

A ladder of highlight frames (``highlight_ladder_weight``, shared frames only): one frame's weight
``E / T`` is set by the layer's brightest light and the exposure its largest bright area allows.
Night-street's lamps (499 × white) and its lit windows (2-8 × white, blurred over large areas,
``T`` ≈ 5) share a layer: its one frame was merged at weight 105, so the frame's one-code dither
and 8-bit steps, at the windows' small excess, came out at ±0.2 of white per pixel (speckle and
dark rims). With a ladder the excess is cut into bands: the first frame carries the excess up to
``W`` × white (weight at most ``W``, since ``T`` ≥ 1), the second the excess above ``W`` (only the
lamps: small, so a long ``T``). Each rung is merged with its own weight; their sum is the excess:
``h = Σ_r s_r clip((h − f_r) / s_r, 0, 1)`` with floors ``f_r`` and widths ``s_r``. Only layers
whose one frame would be merged at more than ``W`` pay the photo more.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from app.compose.brackets import merge_highlight  # noqa: F401  (the merge, in the compositor's layer)
from app.colour import linear_to_srgb
from app.errors import InvalidParameterError
from app.halves import in_two_halves

#: Below this much light over white (linear) a layer is shown as it is (half an 8-bit code at white).
EXCESS_THRESHOLD = 0.5 / 255.0
#: The blurred highlight is exposed to at most this share of the camera's range (headroom for the
#: blur estimate, the camera's vignetting and noise).
CAMERA_HEADROOM = 0.7


@dataclass(frozen=True)
class Rung:
    """A shared highlight frame above the first (a ladder, module docstring): display value ``v``
    in it is ``floor + v × scale`` over white, where the excess exceeds ``floor``."""
    frame: np.ndarray       # uint8, black around
    floor: float            # excess (× white) at which this frame starts
    scale: float            # its width: display value 1 = ``floor + scale`` over white
    exposure: float         # its T, multiples of the shot's exposure


@dataclass(frozen=True)
class HighlightPhoto:
    """One highlight photo to take for a layer: its compositor role, the frame to show, and how it
    is merged (``weight`` = scale / exposure) into which of the layer's two shots."""
    role: str
    frame: np.ndarray
    scale: float
    exposure: float
    serves: tuple[int, ...]     # the shots it is merged into: (0, 1) shared, (0,) or (1,) per background

    @property
    def weight(self) -> float:
        return self.scale / self.exposure


@dataclass(frozen=True)
class Brackets:
    base: tuple[np.ndarray, np.ndarray]         # uint8 frames over background 1 and 2
    highlight: tuple[np.ndarray, ...] | None    # uint8 excess frames (black around): one per background, or one
                                                # shared by both; None: no highlight frame
    excess_scale: float                         # E: display value 1 in a highlight frame = E over white
    exposure: float                             # T: the highlight frames' exposure, multiples of the shot's
    gain: float = 1.0                           # the layer shown this much dimmer (its own gain, no frames)
    rungs: tuple[Rung, ...] = ()                # a ladder's shared frames above the first (its floor: E)

    @property
    def shared(self) -> bool:
        """One highlight frame for both backgrounds (:func:`bracket_frames`' ``shared``)."""
        return self.highlight is not None and len(self.highlight) == 1

    @property
    def weight(self) -> float:
        """The factor the (first) highlight photo's linear light is scaled by: ``E / T``."""
        return self.excess_scale / self.exposure

    @property
    def peak_excess(self) -> float:
        """The layer's largest excess over white that the frames carry (× white)."""
        return self.rungs[-1].floor + self.rungs[-1].scale if self.rungs else self.excess_scale

    def photos(self) -> tuple[HighlightPhoto, ...]:
        """The highlight photos to take, in order (none without highlight frames)."""
        if self.highlight is None:
            return ()
        if not self.shared:
            return tuple(HighlightPhoto(f"highlight_{n + 1}", frame, self.excess_scale, self.exposure, (n,))
                         for n, frame in enumerate(self.highlight))
        first = HighlightPhoto("highlight", self.highlight[0], self.excess_scale, self.exposure, (0, 1))
        return (first, *(HighlightPhoto(f"highlight_rung{n}", rung.frame, rung.scale, rung.exposure, (0, 1))
                         for n, rung in enumerate(self.rungs, start=2)))


@functools.lru_cache(maxsize=4)
def dither_pattern(height: int, width: int) -> np.ndarray:
    """The renderer's per-pixel dither values in [0, 1) (interleaved gradient noise), H×W
    (read-only: made once per size, every layer of a shot uses the same)."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    # gl_FragCoord counts rows from the bottom; the images here are top row first.
    fy = (height - 1 - y) + 0.5
    fx = x + 0.5
    inner = np.mod(fx * 0.06711056 + fy * 0.00583715, 1.0)
    pattern = np.mod(52.9829189 * inner, 1.0).astype(np.float32)
    pattern.flags.writeable = False
    return pattern


def encode8(linear: np.ndarray, dither: np.ndarray | None) -> np.ndarray:
    """Linear light in [0, 1] → 8-bit sRGB for the display, with the renderer's dither. A large
    frame is encoded in two halves at once (numpy lets go of the interpreter lock in its loops, so
    the second core works too; the same values, element by element)."""
    linear = np.asarray(linear)
    out = np.empty(linear.shape, np.uint8)

    def rows(y0: int, y1: int) -> None:
        encoded = linear_to_srgb(linear[y0:y1]) * np.float32(255.0)
        if dither is not None:
            encoded += dither[y0:y1, ..., None] - np.float32(0.5)
        out[y0:y1] = np.clip(np.rint(encoded), 0, 255)

    if linear.ndim < 2 or linear.size < _SPLIT_ENCODE_VALUES:
        rows(0, linear.shape[0])
    else:
        in_two_halves(rows, linear.shape[0])
    return out


#: Frames with at least this many values are encoded in two halves at once (:func:`encode8`).
_SPLIT_ENCODE_VALUES = 1 << 20


def blurred_peak(frame_linear: np.ndarray, blur_radius_px: float) -> float:
    """An estimate of the brightest value of ``frame_linear`` (H×W×3) after a disc blur of
    ``blur_radius_px``: the maximum of a box mean over a square of the disc's area (exact for
    anything much smaller or much larger than the disc; the exposure keeps headroom for the rest)."""
    peak_map = frame_linear.max(axis=2).astype(np.float32)
    r = abs(float(blur_radius_px))
    if r < 0.5:
        return float(peak_map.max())
    side = max(1, int(math.floor(math.sqrt(math.pi) * r)))     # the square of the disc's area
    return float(cv2.blur(peak_map, (side, side), borderType=cv2.BORDER_CONSTANT).max())


def split_layer(over_1: np.ndarray, over_2: np.ndarray, backgrounds) -> tuple[np.ndarray, np.ndarray]:
    """The layer's premultiplied light ``F`` and coverage ``α`` (H×W×3, H×W×1) from its linear
    renders over the two backgrounds: eq 21 on exact values (``c_k = F + (1 − α) B_k``, eq 6 and 19)."""
    b1, b2 = (np.asarray(b, np.float32).reshape(3) for b in backgrounds)
    separation = b1 - b2
    norm = float(separation @ separation)
    if norm < 1e-8:
        raise InvalidParameterError(f"the backgrounds {b1.tolist()} and {b2.tolist()} are too alike to split a layer")
    uncovered = np.clip(((over_1 - over_2) @ separation) / np.float32(norm), 0.0, 1.0)[..., None]
    premultiplied = np.maximum(0.5 * ((over_1 + over_2) - uncovered * (b1 + b2)), 0.0)
    return premultiplied.astype(np.float32), (1.0 - uncovered).astype(np.float32)


def layer_gain_to_fit(over_1: np.ndarray, over_2: np.ndarray, backgrounds) -> float:
    """The largest gain ``g ≤ 1`` on the layer's own light with ``g F + (1 − α) B_k ≤ 1`` over both
    backgrounds (the backgrounds are shown as they are, so the matte is unchanged), from its
    renders over them (:func:`excess_and_room`'s pass)."""
    return _gain_within_range(excess_and_room(over_1, over_2, backgrounds)[1])


def _gain_within_range(room: float) -> float:
    """A layer's gain from its least room ratio: at most 1 (a layer under white is shown as it is),
    at least 1e-3."""
    return max(min(1.0, float(room)), 1e-3)


def excess_and_room(over_1: np.ndarray, over_2: np.ndarray, backgrounds) -> tuple[float, float]:
    """In one pass, without :func:`split_layer`'s full-size arrays: the layer's peak excess over
    white ``max(F − α, 0)`` and :func:`layer_gain_to_fit`'s gain before its clamp (the least
    ``(1 − (1 − α) B_k) / F`` over lit values), from its renders over the two backgrounds. Most
    bright layers need no more than these (they are shown at their own gain); the split itself is
    made only for a layer that is bracketed. Float32 steps as in :func:`split_layer` (the colour
    difference's dot product summed left to right; NumPy's may round its last bit differently)."""
    b1, b2 = (np.asarray(b, np.float32).reshape(3) for b in backgrounds)
    separation = b1 - b2
    norm = float(separation @ separation)
    if norm < 1e-8:
        raise InvalidParameterError(f"the backgrounds {b1.tolist()} and {b2.tolist()} are too alike to split a layer")
    if over_1.shape != over_2.shape or over_1.ndim != 3 or over_1.shape[2] != 3:
        raise InvalidParameterError(f"the two renders must be H×W×3 alike: {over_1.shape} vs {over_2.shape}")
    colours = np.ascontiguousarray(np.stack([b1, b2]), np.float32)
    excess, room = _excess_and_room(np.ascontiguousarray(over_1, np.float32).reshape(-1, 3),
                                    np.ascontiguousarray(over_2, np.float32).reshape(-1, 3),
                                    separation, np.float32(norm), colours)
    return float(excess), float(room)


def load_kernels() -> None:
    """Load this module's compiled pass now (its first call in a process loads it from numba's
    cache: 0.05 s, up to 0.5 s where it is the process's first compiled code), so a shot's first
    bright layer does not pay it (a shot calls this before its first render)."""
    pixel = np.zeros((1, 1, 3), np.float32)
    excess_and_room(pixel, pixel, ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)))


@numba.njit(nogil=True, cache=True)
def _excess_and_room(over_1, over_2, separation, norm, backgrounds):
    zero, half, one = np.float32(0.0), np.float32(0.5), np.float32(1.0)
    lit = np.float32(1e-6)
    excess = zero
    least = np.float32(np.inf)
    for i in range(over_1.shape[0]):
        dot = zero
        for c in range(3):
            dot += (over_1[i, c] - over_2[i, c]) * separation[c]
        uncovered = min(max(dot / norm, zero), one)
        alpha = one - uncovered
        for c in range(3):
            value = max(half * ((over_1[i, c] + over_2[i, c]) - uncovered * (backgrounds[0, c] + backgrounds[1, c])),
                        zero)
            excess = max(excess, value - alpha)
            if value > lit:
                for k in range(backgrounds.shape[0]):
                    ratio = (one - uncovered * backgrounds[k, c]) / value
                    if ratio < least:
                        least = ratio
    return excess, least


def bracket_frames(over_1: np.ndarray, over_2: np.ndarray, *, blur_radius_px: float, max_exposure: float,
                   dither: bool, backgrounds=None, shared: bool = False, gain_max_excess: float = 0.0,
                   frames_at_gain=None, ladder_weight: float = 0.0) -> Brackets | None:
    """The frames for a layer whose light over the two backgrounds is ``over_1``, ``over_2``
    (linear float, H×W×3, at the display's resolution); ``highlight`` is ``None`` where it fits
    under white (the base frames are then the layer as it is).

    ``blur_radius_px``: the layer's blur on the display, display pixels (for the exposure);
    ``max_exposure``: the longest highlight exposure, multiples of the shot's.

    ``shared`` (needs ``backgrounds``, the two linear colours): one highlight frame for both
    backgrounds. The layer's own light is split, not its light over each background: with
    ``c_k = F + (1 − α) B_k``, ``h = max(F − α, 0)`` (per channel) does not depend on the
    background and ``base_k = c_k − h = min(F, α) + (1 − α) B_k ≤ α + (1 − α) = 1``, so the base
    frames fit under white and ``base_k + h = c_k`` exactly. The one photo of ``h / E`` (over
    black) is merged into both shots.

    ``gain_max_excess`` (needs ``backgrounds``): a layer whose peak excess ``E`` (of ``h``) is at
    most this is not bracketed but shown at its own gain (:func:`layer_gain_to_fit`, in
    ``Brackets.gain``; the compositor divides it out): no photo more, at the cost of
    ``log2(1 + E)`` bits of its 8 that the dither and the lens's blur mostly hide.
    ``frames_at_gain(gain)``, where given, makes those frames (the renderer's
    :meth:`~app.render.layers.LayerRenderer.frames_again_at_gain`: the same formula encoded on the
    GPU from the layer's exact premultiplied light, within one code of the encoding here).

    ``ladder_weight`` ``W`` (shared frames only; 0: one frame): where the one frame would be merged
    at a weight ``E / T`` over ``W``, the excess is cut into rungs (module docstring): the first
    frame carries it up to ``W`` × white, a second the rest.
    """
    if over_1.shape != over_2.shape or over_1.ndim != 3:
        raise InvalidParameterError(f"the two renders differ in shape: {over_1.shape} vs {over_2.shape}")
    if not max_exposure >= 1.0:
        raise InvalidParameterError(f"max_exposure must be at least 1, got {max_exposure!r}")
    if (shared or gain_max_excess > 0.0) and backgrounds is None:
        raise InvalidParameterError("a shared highlight frame or a layer's own gain needs the two backgrounds")
    pattern = dither_pattern(*over_1.shape[:2]) if dither else None
    peak = max(float(over_1.max()), float(over_2.max()))
    if peak <= 1.0 + EXCESS_THRESHOLD:
        return Brackets(base=(encode8(over_1, pattern), encode8(over_2, pattern)), highlight=None, excess_scale=0.0,
                        exposure=1.0)
    if shared or gain_max_excess > 0.0:
        excess_scale, room = excess_and_room(over_1, over_2, backgrounds)
        if excess_scale <= gain_max_excess:
            gain = _gain_within_range(room)          # layer_gain_to_fit's, from the same pass
            if frames_at_gain is not None:
                return Brackets(base=tuple(frames_at_gain(gain)), highlight=None, excess_scale=0.0, exposure=1.0,
                                gain=gain)
            premultiplied, alpha = split_layer(over_1, over_2, backgrounds)
            base = tuple(encode8(np.minimum(gain * premultiplied + (1.0 - alpha) * np.asarray(b, np.float32), 1.0),
                                 pattern) for b in backgrounds)
            return Brackets(base=base, highlight=None, excess_scale=0.0, exposure=1.0, gain=gain)
    if shared:
        if excess_scale <= EXCESS_THRESHOLD:     # over white only by the split's rounding
            return Brackets(base=tuple(encode8(np.minimum(over, 1.0), pattern) for over in (over_1, over_2)),
                            highlight=None, excess_scale=0.0, exposure=1.0)
        # Bracketed: the excess itself is needed, as an image.
        premultiplied, alpha = split_layer(over_1, over_2, backgrounds)
        excess = np.maximum(premultiplied - alpha, 0.0)
        excess_scale = float(excess.max())
        base_linear = [np.clip(over - excess, 0.0, 1.0) for over in (over_1, over_2)]
        base = tuple(encode8(b, pattern) for b in base_linear)
        bands = _ladder(excess, excess_scale, blur_radius_px, max_exposure, ladder_weight)
        (frame, _, scale, exposure), upper = bands[0], bands[1:]
        return Brackets(base=base, highlight=(encode8(frame, pattern),), excess_scale=scale, exposure=exposure,
                        rungs=tuple(Rung(encode8(f, pattern), floor, width, t) for f, floor, width, t in upper))
    excess_scale = peak - 1.0
    highlights = [np.maximum(over - 1.0, 0.0) * np.float32(1.0 / excess_scale) for over in (over_1, over_2)]
    base_linear = [np.minimum(over, 1.0) for over in (over_1, over_2)]
    exposure = _exposure_for(highlights, excess_scale, blur_radius_px, max_exposure)
    base = tuple(encode8(b, pattern) for b in base_linear)
    frames = tuple(encode8(h, pattern) for h in highlights)
    return Brackets(base=base, highlight=frames, excess_scale=excess_scale, exposure=exposure)


def _exposure_for(highlights, scale: float, blur_radius_px: float, max_exposure: float) -> float:
    """T for highlight frames (linear, display range) of width ``scale``: the camera records about
    T × their blurred peak of what it records of the display's white, kept under the headroom, and
    no longer than ``scale`` (the excess at its own size) or ``max_exposure``."""
    spread = max(blurred_peak(h, blur_radius_px) for h in highlights)
    return float(np.clip(CAMERA_HEADROOM / max(spread, 1e-9), 1.0, max(1.0, min(scale, max_exposure))))


def _ladder(excess: np.ndarray, peak: float, blur_radius_px: float, max_exposure: float,
            ladder_weight: float) -> list[tuple[np.ndarray, float, float, float]]:
    """The rungs ``(frame linear, floor, width, T)`` that carry ``excess`` (up to ``peak``): one
    frame while its weight ``width / T`` is at most ``ladder_weight`` (or the ladder is off); else
    a rung of width ``ladder_weight`` and one for the rest above it, where that at least halves
    the weight on the light below the cut (the one that the weight's noise hurts: a window at 3 ×
    white beside a lamp at 500; the lamp's rung may stay heavy, its light is far above that noise,
    and its photo is merged only where the lamp can reach), and where the light under the cut
    covers at least as many pixels as the light above it. A small dense light keeps one frame
    (:func:`bracket_frames`)."""
    def rung(floor: float, width: float):
        frame = np.clip((excess - np.float32(floor)) * np.float32(1.0 / width), 0.0, 1.0)
        return frame, floor, width, _exposure_for([frame], width, blur_radius_px, max_exposure)

    whole = rung(0.0, peak)
    weight = whole[2] / whole[3]
    if ladder_weight <= 0.0 or weight <= ladder_weight or peak <= ladder_weight:
        return [whole]
    # The light the cut helps: pixels whose excess stays under it, at least as many as those above.
    peak_map = excess.max(axis=2)
    above = int(np.count_nonzero(peak_map > ladder_weight))
    below = int(np.count_nonzero((peak_map > EXCESS_THRESHOLD) & (peak_map <= ladder_weight)))
    if below < above:
        return [whole]
    first = rung(0.0, float(ladder_weight))
    if first[2] / first[3] > 0.5 * weight:
        return [whole]
    return [first, rung(float(ladder_weight), peak - ladder_weight)]


def light_energies(shot_linear: np.ndarray, reference_linear: np.ndarray, pinhole_linear: np.ndarray,
                   depth_mm: np.ndarray, lens, output, *, min_value: float = 0.8, margin_px: float = 2.0) -> list[dict]:
    """Light in each isolated light source's bokeh disc, shot vs reference (the holiday test).

    Light sources: connected regions of the pin-hole image at least ``min_value`` of the brightest
    pixel. Each one's disc: centred on its centroid, radius its COC radius (eq 3, from its median
    depth) plus ``margin_px``; sources whose discs overlap another's are left out (their light
    would be shared). Energy: the sum of linear light over the disc.
    """
    from app.render.peers import coc_px_from_depth

    brightness = pinhole_linear.max(axis=2)
    bright = (brightness >= min_value * float(brightness.max())).astype(np.uint8)
    count, labels, stats, centroids = cv2.connectedComponentsWithStats(bright, connectivity=8)
    lights = []
    for k in range(1, count):
        member = labels == k
        depth = float(np.median(depth_mm[member]))
        if not math.isfinite(depth):
            continue
        radius = abs(float(coc_px_from_depth(np.array([[depth]], np.float32), lens, output)[0, 0])) + margin_px
        lights.append((centroids[k], radius))
    height, width = brightness.shape
    ys, xs = np.mgrid[0:height, 0:width]
    result = []
    for i, (centre, radius) in enumerate(lights):
        overlapping = any(j != i and math.dist(centre, other) < radius + other_r for j, (other, other_r) in enumerate(lights))
        cx, cy = centre
        inside_frame = radius <= cx <= width - 1 - radius and radius <= cy <= height - 1 - radius
        if overlapping or not inside_frame:
            continue
        disc = (xs - cx) ** 2 + (ys - cy) ** 2 <= radius * radius
        reference = float(reference_linear[disc].sum())
        shot = float(shot_linear[disc].sum())
        result.append({"centre": (float(cx), float(cy)), "radius_px": radius, "reference": reference, "shot": shot,
                       "error": shot / reference - 1.0 if reference > 0 else math.nan})
    return result


def layers_expected_to_bracket(pinhole_linear: np.ndarray, depth_mm: np.ndarray,
                               ranges_mm: list[tuple[float, float]], *, min_excess: float = 0.0) -> list[bool]:
    """Before a layer is rendered, whether it will likely need highlight frames: the scene's
    all-in-focus image (linear, H×W×3) exceeds white at a depth (mm, ``inf`` for the background)
    within the layer's ``[front, end)`` range (its front end to the end of its dissolve, eq 6).

    An estimate for the shot's time only (the shooting screen's remaining time): a light hidden
    behind nearer geometry in the pin-hole image, or spread under white by the layer's own render,
    is decided when the layer is rendered (:func:`bracket_frames`). ``min_excess``: light at most
    this far over white is shown at the layer's own gain (``bracket_frames``' ``gain_max_excess``).
    A layer counts only with at least :data:`EXPECT_MIN_BRIGHT_PX` such pixels: a glint of a
    pixel or two falls differently on the layer's own render at the display's resolution (on
    room-spheres at 50 mm f/1.8, a layer with 2 pixels at 6.8× white in the pin-hole image peaked
    at 2.9× in its render, shown at its own gain: expected, it made the estimate a photo long)."""
    if pinhole_linear.ndim != 3 or pinhole_linear.shape[:2] != depth_mm.shape:
        raise InvalidParameterError(f"the image {pinhole_linear.shape} and depth map {depth_mm.shape} differ in size")
    bright = pinhole_linear.max(axis=2) > 1.0 + max(EXCESS_THRESHOLD, float(min_excess))
    depths = depth_mm[bright]
    return [int(np.count_nonzero((depths >= front) & (depths < end))) >= EXPECT_MIN_BRIGHT_PX
            for front, end in ranges_mm]


#: The pixels over white (at the output's size) that make a layer expected to take highlight frames.
EXPECT_MIN_BRIGHT_PX = 4


def base_shutter_s(camera) -> float | None:
    """The shot's exposure time: the camera's fixed setting, or the virtual camera's nominal one;
    ``None`` where it is not known (brackets then fall back to the scene gain)."""
    settings = getattr(camera, "settings", None)
    if settings is not None and getattr(settings, "shutter_s", None):
        return float(settings.shutter_s)
    station = getattr(camera, "station", None)
    model = getattr(station, "model", None)
    sensor = getattr(model, "sensor", None)
    return float(sensor.shutter_s) if sensor is not None else None


def capture_with_exposure(camera, base_s: float, factor: float):
    """One capture at ``factor`` times the shot's exposure time, the camera set back after it;
    returns ``(frame, the factor actually used)`` (a real camera picks the nearest time it offers)."""
    import dataclasses

    from app.hardware.camera.base import CameraSettings

    settings = getattr(camera, "settings", None) or CameraSettings()
    camera.configure(dataclasses.replace(settings, shutter_s=base_s * factor))
    try:
        frame = camera.capture()
    finally:
        camera.configure(settings)
    taken = float(frame.metadata.get("shutter_s", base_s * factor))
    return frame, taken / base_s


__all__ = ["Rung", "HighlightPhoto", "split_layer", "layer_gain_to_fit", "base_shutter_s", "layers_expected_to_bracket", "capture_with_exposure", "Brackets", "bracket_frames", "merge_highlight", "light_energies", "dither_pattern", "encode8"]
