"""Fused per-pixel loops, compiled with numba: one pass over memory where numpy needs several.

Measured on 3008×2000 float32 (make bench): numpy's expression for the "under" blend takes about
6× a copy of the layer's bytes (it allocates and streams temporaries); the fused loop about 1×.

Each kernel is compiled twice from one loop: single-threaded (the default) and with numba's
threads over its rows (:func:`set_parallel`). The compositor's kernels stream memory; on this
2-core machine, shared with the camera simulation and other work, the threaded ones took 1.7-4×
a copy of the bytes they touch against 0.2-1.3× single-threaded (their threads wait for each
other whenever one is descheduled), so threads are off unless asked for
(``[performance] parallel_kernels``).
"""

from __future__ import annotations

import contextlib
import types

import numba
import numpy as np

_parallel = False


def set_parallel(enabled: bool) -> None:
    """Run the kernels below with numba's threads (``True``) or in the calling thread."""
    global _parallel
    _parallel = bool(enabled)


@contextlib.contextmanager
def threaded(enabled: bool = True):
    """Within the block, the kernels run with numba's threads where ``enabled`` (else as
    :func:`set_parallel` chose). Process-wide: for work nothing else competes with (a shot's
    last layer, once the camera and the renderer are done)."""
    global _parallel
    before = _parallel
    _parallel = before or bool(enabled)
    try:
        yield
    finally:
        _parallel = before


def _kernel(*, fastmath: bool):
    """Compile ``loop`` single-threaded and threaded (``prange`` is ``range`` in the first); the
    call runs the one :func:`set_parallel` chose. Both are cached apart (their own names)."""
    def decorate(loop):
        serial = numba.njit(fastmath=fastmath, cache=True, nogil=True)(loop)
        twin = types.FunctionType(loop.__code__, loop.__globals__, loop.__name__ + "_threads", loop.__defaults__,
                                  loop.__closure__)
        twin.__qualname__ = loop.__qualname__ + "_threads"
        threaded = numba.njit(parallel=True, fastmath=fastmath, cache=True, nogil=True)(twin)

        def run(*args):
            return (threaded if _parallel else serial)(*args)

        run.serial, run.threaded, run.__name__, run.__doc__ = serial, threaded, loop.__name__, loop.__doc__
        return run
    return decorate


@_kernel(fastmath=True)
def _accumulate_under(acc_colour, acc_alpha, colour, alpha):
    height, width = acc_alpha.shape
    for y in numba.prange(height):
        for x in range(width):
            transmittance = 1.0 - acc_alpha[y, x]
            acc_colour[y, x, 0] += transmittance * colour[y, x, 0]
            acc_colour[y, x, 1] += transmittance * colour[y, x, 1]
            acc_colour[y, x, 2] += transmittance * colour[y, x, 2]
            acc_alpha[y, x] += transmittance * alpha[y, x]


def accumulate_under(acc_colour: np.ndarray, acc_alpha: np.ndarray, colour: np.ndarray, alpha: np.ndarray) -> None:
    """In place: put the premultiplied layer ``(colour, alpha)`` under the accumulators (eq 22).

    All four arrays float32 and C-contiguous, ``acc_colour``/``colour`` H×W×3, the alphas H×W.
    """
    _accumulate_under(acc_colour, acc_alpha, colour, alpha)


@_kernel(fastmath=True)
def _matte_plates(c1, c2, k1, k2, min_separation, colour, alpha):
    height, width = alpha.shape
    for y in numba.prange(height):
        for x in range(width):
            d0 = k1[y, x, 0] - k2[y, x, 0]
            d1 = k1[y, x, 1] - k2[y, x, 1]
            d2 = k1[y, x, 2] - k2[y, x, 2]
            separation = d0 * d0 + d1 * d1 + d2 * d2
            if separation >= min_separation:
                a = 1.0 - ((c1[y, x, 0] - c2[y, x, 0]) * d0 + (c1[y, x, 1] - c2[y, x, 1]) * d1
                           + (c1[y, x, 2] - c2[y, x, 2]) * d2) / separation
                a = min(1.0, max(0.0, a))
            else:
                a = 1.0
            alpha[y, x] = a
            t = 1.0 - a
            for c in range(3):
                colour[y, x, c] = 0.5 * ((c1[y, x, c] + c2[y, x, c]) - t * (k1[y, x, c] + k2[y, x, c]))


@_kernel(fastmath=True)
def _matte_colours(c1, c2, k1, k2, colour, alpha):
    d0, d1, d2 = k1[0] - k2[0], k1[1] - k2[1], k1[2] - k2[2]
    inverse = 1.0 / (d0 * d0 + d1 * d1 + d2 * d2)
    s0, s1, s2 = k1[0] + k2[0], k1[1] + k2[1], k1[2] + k2[2]
    height, width = alpha.shape
    for y in numba.prange(height):
        for x in range(width):
            a = 1.0 - ((c1[y, x, 0] - c2[y, x, 0]) * d0 + (c1[y, x, 1] - c2[y, x, 1]) * d1
                       + (c1[y, x, 2] - c2[y, x, 2]) * d2) * inverse
            a = min(1.0, max(0.0, a))
            alpha[y, x] = a
            t = 1.0 - a
            colour[y, x, 0] = 0.5 * ((c1[y, x, 0] + c2[y, x, 0]) - t * s0)
            colour[y, x, 1] = 0.5 * ((c1[y, x, 1] + c2[y, x, 1]) - t * s1)
            colour[y, x, 2] = 0.5 * ((c1[y, x, 2] + c2[y, x, 2]) - t * s2)


def matte_least_squares(c1, c2, k1, k2, *, min_separation: float):
    """Eq 21 in one fused pass. ``k1``/``k2`` are both H×W×3 plates or both length-3 colours
    (whose separation the caller has checked). Returns ``(colour, alpha)``, alpha clamped."""
    height, width, _ = c1.shape
    colour = np.empty((height, width, 3), np.float32)
    alpha = np.empty((height, width), np.float32)
    if k1.ndim == 1:
        _matte_colours(c1, c2, k1, k2, colour, alpha)
    else:
        _matte_plates(c1, c2, k1, k2, np.float32(min_separation), colour, alpha)
    return colour, alpha


@numba.njit(parallel=True, nogil=True, cache=True)
def _all_finite(a):
    # Without fastmath: NaN and infinity tests must not be optimised away.
    flat = a.reshape(-1)
    n = flat.size
    chunks = 64
    step = (n + chunks - 1) // chunks
    bad = np.zeros(chunks, np.bool_)
    for k in numba.prange(chunks):
        for i in range(k * step, min(n, (k + 1) * step)):
            v = flat[i]
            if not (v - v == 0.0):
                bad[k] = True
                break
    return not bad.any()


def all_finite(a: np.ndarray) -> bool:
    """Whether a C-contiguous float32 array holds no NaN or infinity: one pass, no temporaries."""
    return bool(_all_finite(np.ascontiguousarray(a)))


@_kernel(fastmath=False)
def _linearise(pixels, lut, out):
    height, width, _ = pixels.shape
    for y in numba.prange(height):
        for x in range(width):
            out[y, x, 0] = lut[0, pixels[y, x, 0]]
            out[y, x, 1] = lut[1, pixels[y, x, 1]]
            out[y, x, 2] = lut[2, pixels[y, x, 2]]


def linearise(pixels: np.ndarray, lut: np.ndarray) -> np.ndarray:
    """``out[..., c] = lut[c, pixels[..., c]]`` for uint8 H×W×3 ``pixels`` (a view is fine) and a
    float32 3×256 table, in one parallel pass."""
    out = np.empty(pixels.shape, np.float32)
    _linearise(pixels, lut, out)
    return out


def area_weights(source: int, target: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The area reduction of ``source`` samples to ``target`` (``target`` ≤ ``source``), as
    OpenCV's ``INTER_AREA`` does it: output sample ``k`` is the mean of the input over
    ``[k s, (k + 1) s)`` (``s = source / target``), each input sample weighted by its overlap.
    Returns ``(first, count, weights)``: output ``k`` reads inputs ``first[k] .. first[k] +
    count[k] - 1`` with ``weights[k, :count[k]]`` (they sum to 1)."""
    if not 0 < target <= source:
        raise ValueError(f"an area reduction needs 0 < target <= source, got {target} and {source}")
    scale = source / target
    starts = np.arange(target, dtype=np.float64) * scale
    ends = starts + scale
    first = np.floor(starts).astype(np.int64)
    last = np.minimum(np.ceil(ends).astype(np.int64), source) - 1
    count = last - first + 1
    weights = np.zeros((target, int(count.max())), np.float32)
    for k in range(target):
        j = np.arange(first[k], last[k] + 1)
        overlap = np.minimum(j + 1, ends[k]) - np.maximum(j, starts[k])
        weights[k, :count[k]] = overlap / scale
    return first, count, weights


@_kernel(fastmath=True)
def _linearise_reduced(pixels, lut, x_first, x_count, x_weights, y_first, y_count, y_weights, out):
    height, width, _ = out.shape
    source_width = pixels.shape[1]
    for y in numba.prange(height):
        linear = np.empty((source_width, 3), np.float32)   # one input row, linearised
        acc = np.zeros((width, 3), np.float32)
        for i in range(y_count[y]):
            source = pixels[y_first[y] + i]
            for j in range(source_width):
                linear[j, 0] = lut[0, source[j, 0]]
                linear[j, 1] = lut[1, source[j, 1]]
                linear[j, 2] = lut[2, source[j, 2]]
            wy = y_weights[y, i]
            for x in range(width):
                j0 = x_first[x]
                r = np.float32(0.0)
                g = np.float32(0.0)
                b = np.float32(0.0)
                for j in range(x_count[x]):
                    w = x_weights[x, j]
                    r += w * linear[j0 + j, 0]
                    g += w * linear[j0 + j, 1]
                    b += w * linear[j0 + j, 2]
                acc[x, 0] += wy * r
                acc[x, 1] += wy * g
                acc[x, 2] += wy * b
        for x in range(width):
            out[y, x, 0] = acc[x, 0]
            out[y, x, 1] = acc[x, 1]
            out[y, x, 2] = acc[x, 2]


_AREA_WEIGHTS: dict = {}


def linearise_reduced(pixels: np.ndarray, lut: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """:func:`linearise` followed by an area reduction to ``size`` = (width, height) (OpenCV's
    ``INTER_AREA``, :func:`area_weights`) in one pass: the camera-sized float image (72 MB at
    3008 × 2000) is never made. Each input row is linearised and reduced across once per output
    row it falls in (about 1.4 times at a 2.5× reduction)."""
    height, width = pixels.shape[:2]
    key = (width, height, *size)
    if key not in _AREA_WEIGHTS:
        if len(_AREA_WEIGHTS) >= 4:
            _AREA_WEIGHTS.clear()   # a camera's output and stored-plate sizes, in practice
        _AREA_WEIGHTS[key] = (*area_weights(width, size[0]), *area_weights(height, size[1]))
    out = np.empty((size[1], size[0], 3), np.float32)
    _linearise_reduced(pixels, lut, *_AREA_WEIGHTS[key], out)
    return out


@_kernel(fastmath=True)
def _matte_scene_under(c1, c2, k1, k2, gain, support, black, inverse_white, min_separation,
                       acc_colour, acc_alpha, colour_out, alpha_out):
    height, width = alpha_out.shape
    k_map = k1.shape[0] > 1
    g_map = gain.shape[0] > 1
    s_map = support.shape[0] > 1
    zero = np.int64(0)
    for y in numba.prange(height):
        for x in range(width):
            ky = np.int64(y) if k_map else zero     # int64 both ways (numba would unify them to float)
            kx = np.int64(x) if k_map else zero
            d0 = k1[ky, kx, 0] - k2[ky, kx, 0]
            d1 = k1[ky, kx, 1] - k2[ky, kx, 1]
            d2 = k1[ky, kx, 2] - k2[ky, kx, 2]
            separation = d0 * d0 + d1 * d1 + d2 * d2
            if separation >= min_separation:
                a = 1.0 - ((c1[y, x, 0] - c2[y, x, 0]) * d0 + (c1[y, x, 1] - c2[y, x, 1]) * d1
                           + (c1[y, x, 2] - c2[y, x, 2]) * d2) / separation
                a = min(1.0, max(0.0, a))
            else:
                a = 1.0
            t = 1.0 - a
            g = gain[y, x] if g_map else gain[zero, zero]
            inverse_gain = 1.0 / g
            # The layer's support mask (1 where it can have content) scales alpha and the
            # scene's premultiplied colour alike: scene_from_camera is linear in (colour, alpha).
            s = support[y, x] if s_map else support[zero, zero]
            transmittance = 1.0 - acc_alpha[y, x]
            for c in range(3):
                camera = 0.5 * ((c1[y, x, c] + c2[y, x, c]) - t * (k1[ky, kx, c] + k2[ky, kx, c]))
                scene = (camera * inverse_gain - a * black) * inverse_white * s
                colour_out[y, x, c] = scene
                acc_colour[y, x, c] += transmittance * scene
            alpha_out[y, x] = a * s
            acc_alpha[y, x] += transmittance * a * s


def matte_scene_under(c1, c2, k1, k2, gain, *, black_level: float, scale: float, min_separation: float,
                      acc_colour, acc_alpha, support=None):
    """Eq 21, then the scene's premultiplied colour (:func:`app.compose.photometry.scene_from_camera`,
    times ``scale``), then under the accumulators (eq 22): one pass for a layer's last step.

    ``k1``/``k2`` H×W×3 (plates) or 1×1×3 (colours); ``gain`` H×W or 1×1; ``support`` H×W (0..1,
    the layer's support mask: alpha and colour multiplied by it) or ``None`` (everywhere). Returns
    the layer's ``(colour, alpha)``. The caller has validated the inputs (the compositor's own arrays)."""
    height, width, _ = c1.shape
    colour = np.empty((height, width, 3), np.float32)
    alpha = np.empty((height, width), np.float32)
    support = np.ones((1, 1), np.float32) if support is None else np.ascontiguousarray(support, np.float32)
    _matte_scene_under(c1, c2, k1, k2, gain, support, np.float32(black_level), np.float32(scale / (1.0 - black_level)),
                       np.float32(min_separation), acc_colour, acc_alpha, colour, alpha)
    return colour, alpha


@numba.njit(nogil=True, cache=True)
def _sums_outside(frame, reach, black, exposure):
    height, width, _ = frame.shape
    by_map, bx_map, bc_map = black.shape[0] > 1, black.shape[1] > 1, black.shape[2] > 1
    zero = np.int64(0)
    measured = np.zeros(3, np.float64)
    predicted = np.zeros(3, np.float64)
    count = 0
    for y in range(height):
        by = np.int64(y) if by_map else zero
        for x in range(width):
            if reach[y, x] > 0:
                continue
            bx = np.int64(x) if bx_map else zero
            count += 1
            for c in range(3):
                measured[c] += frame[y, x, c]
                predicted[c] += exposure * black[by, bx, np.int64(c) if bc_map else zero]
    return measured, predicted, count


def sums_outside(frame: np.ndarray, reach: np.ndarray, black: np.ndarray, exposure: float):
    """Over the pixels where ``reach`` (H×W float32) is not positive: the per-channel sums of
    ``frame`` (H×W×3) and of ``exposure × black`` (``black`` 3-D, each axis of length 1 where it
    is one value for all: 1×1×1, 1×1×3, H×W×1, H×W×3), in float64, and their count. One pass,
    no boolean-indexed copies (the black a highlight photo recorded is measured with it)."""
    return _sums_outside(frame, reach, black, np.float32(exposure))


@_kernel(fastmath=False)
def _merge_highlight_inside(shot_a, shot_b, serves_a, serves_b, frame, reach, reach_map, black, black_scale,
                            weight, exposure):
    height, width, _ = frame.shape
    by_map, bx_map, bc_map = black.shape[0] > 1, black.shape[1] > 1, black.shape[2] > 1
    zero = np.int64(0)
    for y in numba.prange(height):
        by = np.int64(y) if by_map else zero
        for x in range(width):
            if reach_map and not reach[y, x] > 0:
                continue
            bx = np.int64(x) if bx_map else zero
            for c in range(3):
                black_here = black[by, bx, np.int64(c) if bc_map else zero] * black_scale[c]
                excess = weight * (frame[y, x, c] - exposure * black_here)
                if serves_a:
                    shot_a[y, x, c] += excess
                if serves_b:
                    shot_b[y, x, c] += excess


def merge_highlight_inside(shots: tuple, frame: np.ndarray, reach, black: np.ndarray, black_scale,
                           *, weight: float, exposure: float) -> None:
    """In place, :func:`app.compose.brackets.merge_highlight` fused into one pass: each of the
    two ``shots`` (H×W×3 float32 C-contiguous, or None: not served) gains ``weight (frame −
    exposure · black · black_scale)`` where ``reach`` (H×W float32) is positive, or everywhere
    (``reach`` None). Outside the reach the frame counts as exactly its black and adds nothing,
    so those pixels are not touched. ``black`` 3-D as in :func:`sums_outside`; ``black_scale``
    three factors."""
    unused = np.zeros((1, 1, 3), np.float32)
    shot_a, shot_b = (unused if shot is None else shot for shot in shots)
    _merge_highlight_inside(shot_a, shot_b, shots[0] is not None, shots[1] is not None, frame,
                            np.zeros((1, 1), np.float32) if reach is None else reach, reach is not None, black,
                            np.asarray(black_scale, np.float32).reshape(3), np.float32(weight), np.float32(exposure))


@_kernel(fastmath=False)   # no fastmath: the codes must match linear_to_srgb8 exactly
def _picture(acc_colour, acc_alpha, min_alpha, boundaries, start_codes, linear_out, srgb_out):
    height, width = acc_alpha.shape
    buckets = start_codes.size - 1
    for y in numba.prange(height):
        for x in range(width):
            a = acc_alpha[y, x]
            covered = a >= min_alpha
            for c in range(3):
                # In float32 throughout, as eq 23 in numpy (normalise) computes it.
                linear_out[y, x, c] = acc_colour[y, x, c] / a if covered else 0
                if linear_out[y, x, c] < 0:
                    linear_out[y, x, c] = 0
                v = linear_out[y, x, c]
                # The 8-bit code: the number of decision boundaries at or below v. A table over
                # [0, 1] gives a code at most that (the bucket below v's), the boundaries the rest.
                bucket = min(np.int64(v * buckets), buckets)
                code = start_codes[max(bucket - 1, 0)]
                while code < 255 and boundaries[code] <= v:
                    code += 1
                srgb_out[y, x, c] = code


def picture(acc_colour, acc_alpha, boundaries, *, min_alpha: float = 1e-6):
    """Eq 23 with the accumulators' uncovered pixels black, clipped at 0, and its 8-bit sRGB
    encoding, in one pass: ``(linear, srgb8)``. ``boundaries[k]`` is the smallest linear value
    that encodes to code ``k + 1`` (:func:`app.colour.srgb8_boundaries`)."""
    height, width = acc_alpha.shape
    linear = np.empty((height, width, 3), np.float32)
    srgb = np.empty((height, width, 3), np.uint8)
    _picture(acc_colour, acc_alpha, np.float32(min_alpha), boundaries, _start_codes(boundaries), linear, srgb)
    return linear, srgb


_START_CODES: dict = {}


def _start_codes(boundaries: np.ndarray, buckets: int = 16384) -> np.ndarray:
    """``table[i]``: the code of the value ``i / buckets`` (a lower bound for any larger value).
    The buckets (6e-5) are narrower than the closest two boundaries (3e-4, on the linear toe),
    so at most two comparisons remain per value."""
    key = boundaries.tobytes()
    if key not in _START_CODES:
        edges = (np.arange(buckets + 1, dtype=np.float64) / buckets).astype(np.float32)
        _START_CODES[key] = np.searchsorted(boundaries, edges, side="right").astype(np.int64)
    return _START_CODES[key]
