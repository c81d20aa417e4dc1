"""The image-space bokeh peers: a layered *gather* and a depth-sorted *scatter* (pure numpy/OpenCV).

They are what the product's quality is measured against (PSNR/SSIM vs. a converged thin-lens
reference). Both take a pin-hole image and its depth map and blur every pixel with the
anti-aliased disc of its own circle of confusion (COC), as the paper's literature review sorts
them (``shared/seed``, Sec. 2):

- :func:`scatter_bokeh`, the scatter method [PC81] (Potmesil & Chakravarty 1981) mixed front to
  back [Dem04] (Demers, GPU Gems 2004): every pixel distributes its light over its own disc;
  pixels are bucketed into thin depth slices, splats within a slice add up, slices are
  composited front to back with "under".
- :func:`gather_bokeh`, the multi-layer gather [KLO06, KB07, KS07], done as Kraus & Strengert
  (2007) do it: the image is matted into depth sub-images, the pixels hidden by nearer
  sub-images are *culled* and *disoccluded* (filled by pyramidal pull-push interpolation of the
  sub-image and everything behind it), every sub-image is blurred with the one disc of its
  depth, and the blurred sub-images are blended with "over".

Both share one visibility rule (:class:`_FrontToBackCompositor`): depth slices 0.5 px of COC
wide, where a slice occludes only what lies more than ``surface_tolerance_px`` (2 px) of COC
behind it. Thin slices of one slanted surface (a floor, a wall) would otherwise occlude each
other at every seam: measured on a plane whose COC runs from −6 to +6 px, that costs about
42 dB (scatter, 77 → 34 dB) and 23 dB (gather, 57 → 35 dB) against the exact per-pixel splat.

Why this gather and not a per-pixel one. A gather that uses the *receiving* pixel's COC for its
neighbourhood leaks sharp foreground into blurred background and vice versa (the classic error).
The per-pixel "scatter-as-gather" (each output pixel sums the neighbours whose own disc covers
it, with a depth test) avoids that, but (a) it loops over every integer offset inside the largest
COC: π·25.5² ≈ 2000 full-image passes at 25 px, measured at 19 ms each in numpy at 1203×800
(≈ 40 s), and (b) a
*normalised* sum of weights cannot express occlusion: at a blurred foreground edge over a sharp
background it gives the foreground ⅓ of the weight where a thin lens gives it ½. Sub-images
composited with "over" get both cost (one DFT blur per sub-image) and visibility right, and the
disocclusion gives the background a plausible continuation behind the foreground, which is what
KS07 add over the earlier layered methods (without it, silhouettes go dark or transparent).

How the two stay honestly distinct:

- scatter: each pixel's energy goes out with **its own** radius (the disc of radius ``r`` is
  interpolated between the discs of the two neighbouring radius nodes, weight linear in ``r``);
  the nearer slices occlude the farther ones by the coverage they splat. There is **no
  information behind the foreground**: where a blurred foreground edge is partly transparent,
  the only light there is what the visible pixels splat, renormalised. Partial occlusion (seeing
  the background through the blurred rim of a foreground object) cannot be reproduced: this is
  the known failure of every single-image method, and exactly what the product's layered shots
  get right.
- gather: each sub-image has **one** radius (its node; pixels are assigned to the nearest node),
  every receiving pixel collects the sub-image's neighbours within that radius, and the hidden
  background is *estimated* by interpolation (disocclusion), not known.

Conventions:

- Images are H×W×3 ``float32`` **linear** light (:mod:`app.colour`); outputs likewise.
- ``depth_mm``: H×W distance of the surface seen at each pixel from the lens, along the optical
  axis (the ``u`` of eq 1–3), millimetres; ``inf`` is the open background at infinity.
- COC radii are signed output-image pixels (eq 3, converted with
  :func:`app.optics.units.output_px_from_virtual_mm`): < 0 in front of the focal plane, > 0
  behind it. Depth order equals signed-COC order (eq 3 is increasing in ``u``), so both peers sort
  by the signed radius.
- The disc PSF is the exact area of a disc of radius ``|r|`` over each pixel square (anti-aliased
  edge), normalised to sum 1: energy ``1 / (π r²)`` per unit area, so a constant plane keeps its
  brightness and every point keeps its energy. ``|r| < 0.5`` px lies inside one pixel: no blur.
- Outside the image there is nothing (no light is splatted in from beyond the border); near the
  border each result is renormalised by the coverage that arrived, so it stays a weighted mean.

References: [PC81] Potmesil, Chakravarty, "A lens and aperture camera model for synthetic image
generation", SIGGRAPH 1981. [Dem04] Demers, "Depth of field: a survey of techniques", GPU Gems,
2004. [KLO06] Kass, Lefohn, Owens, "Interactive depth of field using simulated diffusion", 2006.
[KB07] Kosloff, Barsky, "An algorithm for rendering generalized depth of field effects based on
simulated heat diffusion", 2007. [KS07] Kraus, Strengert, "Depth-of-field rendering by pyramidal
image processing", Eurographics 2007.
"""

from __future__ import annotations

import math
from collections import deque
from functools import lru_cache

import cv2
import numpy as np

from app.errors import InvalidParameterError
from app.optics.lens import OutputFormat, VirtualLens
from app.optics.thin_lens import coc_radius_mm
from app.optics.units import output_px_from_virtual_mm

#: Largest COC radius (output px) the peers accept: beyond it the number of depth slices and the
#: kernel sizes grow past what a benchmark peer should spend (a point that close to the lens is
#: a scene error, not a look).
MAX_COC_PX = 160.0

#: Default relative spacing of the radius nodes: neighbouring nodes differ by 5 %. On a plane
#: of white-noise or 4-px-tile texture the result then stays above 60 dB (scatter) and 47 dB
#: (gather, whose one radius per sub-image is off by up to 2.5 %) PSNR from the exact disc blur
#: for every radius from 0.6 to 12 px; 10 % saves 10–20 % of the time and gives 54 and 41 dB.
DEFAULT_NODE_RATIO = 0.05

#: Width of the depth slices, in signed COC radius (output px): the visibility grain.
SLICE_WIDTH_PX = 0.5

#: Surfaces closer than this in COC radius (output px) count as one surface: they add instead of
#: occluding each other (see _FrontToBackCompositor).
DEFAULT_SURFACE_TOLERANCE_PX = 2.0

_NO_BLUR_RADIUS_PX = 0.5      # a disc this small lies inside its own pixel
_DIRECT_FILTER_MAX_SIZE = 9   # kernels up to 9×9 are filtered directly, larger ones by DFT
_COVERAGE_EPS = 1e-6


# --------------------------------------------------------------------------- COC (eq 3)

def coc_px_from_depth(depth_mm, lens: VirtualLens, output: OutputFormat) -> np.ndarray:
    """Signed COC radius in output pixels (eq 3) of every pixel of a depth map, ``float32`` H×W.

    ``depth_mm`` may hold ``inf`` (the background at infinity: ``r_c(inf) = A f / (u_f - f)``);
    NaN, zero, negative or ``-inf`` depths are errors.
    """
    depth = _validated_depth(depth_mm)
    radius_mm = coc_radius_mm(depth, focal_mm=lens.focal_mm, aperture_mm=lens.aperture_mm,
                              focus_mm=lens.focus_mm)
    return np.asarray(output_px_from_virtual_mm(radius_mm, lens, output), dtype=np.float32)


# --------------------------------------------------------------------------- the peers

def scatter_bokeh(image_linear, depth_mm, lens: VirtualLens, output: OutputFormat, *,
                  node_ratio: float = DEFAULT_NODE_RATIO,
                  surface_tolerance_px: float = DEFAULT_SURFACE_TOLERANCE_PX) -> np.ndarray:
    """Depth-sorted scatter [PC81] with front-to-back mixing [Dem04]; H×W×3 ``float32`` linear.

    Every pixel ``q`` splats its colour over its own anti-aliased disc ``K_{|r_q|}`` (energy
    ``1/(π r²)`` per unit area): with ``r = ρ_n + t (ρ_{n+1} - ρ_n)`` between two radius nodes
    (:class:`RadiusNodes`) it splats ``(1 - t) K_{|ρ_n|} + t K_{|ρ_{n+1}|}``, its own radius to
    first order. Pixels are bucketed into depth slices (``SLICE_WIDTH_PX`` of signed radius);
    within a slice splats add (colour ``S_c``, coverage ``S_a``), and slices are composited front
    to back with "under" (``C += T · S_c``, ``A += T · S_a``, ``T *= 1 - S_a``) where a slice
    occludes only what lies more than ``surface_tolerance_px`` behind it (see
    :class:`_FrontToBackCompositor`); the result is ``C / A`` (the shape of eq 22–23). No light
    is known behind the foreground (see the module docstring).
    """
    image, radius, nodes, tolerance = _validated_inputs(
        image_linear, depth_mm, lens, output, node_ratio, surface_tolerance_px)
    height, width = radius.shape
    lower_node, toward_upper = nodes.bracket(radius)
    premultiplied = np.concatenate([image, np.ones((height, width, 1), np.float32)], axis=2)
    compositor = _FrontToBackCompositor(height, width, tolerance)
    for v, rows, cols in _groups(_slice_of(radius)):       # nearest slice first
        lower, t = lower_node[rows, cols], toward_upper[rows, cols]
        reach = _kernel_half_size(max(abs(nodes.radius(int(lower.min()))), abs(nodes.radius(int(lower.max()) + 1))))
        box = _grown_box(rows, cols, reach, height, width)
        local_rows, local_cols = rows - box[0], cols - box[2]
        source = premultiplied[box[0]:box[1], box[2]:box[3]]
        terms = []
        for n in np.union1d(lower, lower + 1):             # one disc per node the slice touches
            weight = np.zeros(_box_shape(box), np.float32)
            from_below, from_above = lower == n, lower + 1 == n
            weight[local_rows[from_below], local_cols[from_below]] = 1.0 - t[from_below]
            weight[local_rows[from_above], local_cols[from_above]] += t[from_above]
            if weight.any():
                terms.append((source * weight[..., None], abs(nodes.radius(int(n)))))
        splat = _blur_sum(terms)
        compositor.add(v, box, splat[..., :3], splat[..., 3])
    return compositor.result(image)


def gather_bokeh(image_linear, depth_mm, lens: VirtualLens, output: OutputFormat, *,
                 node_ratio: float = DEFAULT_NODE_RATIO,
                 surface_tolerance_px: float = DEFAULT_SURFACE_TOLERANCE_PX,
                 seamless: bool = False) -> np.ndarray:
    """Layered gather in the manner of Kraus & Strengert [KS07]; H×W×3 ``float32`` linear.

    1. Matting: each pixel belongs to the sub-image of its nearest radius node ``ρ_n``
       (:class:`RadiusNodes`); sub-images are grouped into depth slices (``SLICE_WIDTH_PX`` of
       signed radius).
    2. Culling and disocclusion, per slice: pixels more than ``surface_tolerance_px`` nearer than
       the slice are culled, and their colour and COC radius are filled in by pyramidal pull-push
       interpolation from the rest (the slice and everything behind it); filled pixels whose
       interpolated radius falls in the slice join it (the estimated hidden part of a surface).
    3. Blur each premultiplied sub-image (colour × matte, matte) with the one disc ``K_{|ρ_n|}``
       of its node: every receiving pixel gathers the sub-image's neighbours within ``|ρ_n|``.
    4. Blend: KS07 composite back to front with "over"; the same sum is taken front to back here
       ("under", :class:`_FrontToBackCompositor`), so that a slice occludes only what lies more
       than the tolerance behind it. The result is ``C / A``.

    ``seamless`` (off for the benchmark peer, which stays KS07's; on for the focus preview) removes
    the two places where this cuts one smooth surface into pieces whose blurred coverages do not
    add up to one, so that the disoccluded background behind it shows through as contour rings:
    a pixel is split between its two neighbouring nodes with weights linear in its radius (as the
    scatter does) instead of going to the nearest, so neighbouring sub-images overlap smoothly; and
    slices occlude what lies behind them by their *summed* coverage (clamped to one) instead of
    the product of their transmittances: the slices of one surface are disjoint pieces, whose
    coverages add (two halves of 0.5 each at a seam cover it, the product lets 25 % through).
    """
    image, radius, nodes, tolerance = _validated_inputs(
        image_linear, depth_mm, lens, output, node_ratio, surface_tolerance_px)
    height, width = radius.shape
    slice_index = _slice_of(radius)
    max_abs_radius = float(np.abs(radius).max())
    compositor = _FrontToBackCompositor(height, width, tolerance, additive=seamless)
    for v, rows, cols in _groups(slice_index):             # nearest slice first
        slice_near = v * SLICE_WIDTH_PX
        node_lo = int(nodes.nearest(np.float32(slice_near)))
        node_hi = int(nodes.nearest(np.float32(slice_near + SLICE_WIDTH_PX)))
        reach = _kernel_half_size(max(abs(nodes.radius(node_lo)), abs(nodes.radius(node_hi))))
        # The hidden part of a surface can show through a nearer blurred rim up to that rim's
        # radius away, and is then blurred by its own radius.
        box = _grown_box(rows, cols, 2 * reach + int(math.ceil(max_abs_radius)) + 2, height, width)
        window = np.s_[box[0]:box[1], box[2]:box[3]]
        colour_box, radius_box = image[window], radius[window]
        culled = radius_box < slice_near - tolerance
        if culled.any():
            colour_box, radius_box = _disoccluded(colour_box, radius_box, culled)
            in_slice = _slice_of(radius_box) == v          # known pixels keep their radius
        else:
            in_slice = slice_index[window] == v
        premultiplied = np.concatenate([colour_box, np.ones(colour_box.shape[:2] + (1,), np.float32)], axis=2)
        terms = []
        if seamless:
            lower, toward_upper = nodes.bracket(radius_box)
            for n in np.unique(np.r_[lower[in_slice], lower[in_slice] + 1]):
                matte = (np.where(in_slice & (lower == n), 1.0 - toward_upper, 0.0)
                         + np.where(in_slice & (lower + 1 == n), toward_upper, 0.0)).astype(np.float32)
                if matte.any():
                    terms.append((premultiplied * matte[..., None], abs(nodes.radius(int(n)))))
        else:
            node_box = nodes.nearest(radius_box)
            for n in np.unique(node_box[in_slice]):
                matte = (in_slice & (node_box == n)).astype(np.float32)
                terms.append((premultiplied * matte[..., None], abs(nodes.radius(int(n)))))
        blurred = _blur_sum(terms)
        compositor.add(v, box, blurred[..., :3], blurred[..., 3])
    return compositor.result(image)


class _FrontToBackCompositor:
    """"Under" compositing of depth slices taken front to back [Dem04], with a same-surface rule.

    Slice ``v`` (signed radii ``[v w, (v + 1) w)``, ``w = SLICE_WIDTH_PX``) adds ``T · S_c`` to
    the colour and ``T · S_a`` to the coverage, where ``T`` is the transmittance of the slices
    lying more than ``tolerance_px`` in front of it; nearer ones add without occluding. Without
    the tolerance a continuous slanted surface, cut into slices, would occlude itself at every
    seam (the blurred coverage of the nearer strip over the farther one), which biases the blur
    toward the near side everywhere on floors and walls (34 dB on a slanted plane instead of
    77 / 57 dB). A slanted surface needs a tolerance of about its COC slope times its radius
    (a floor in the benchmark scene: 0.05 px/px × 25 px). The price: a surface less than the
    tolerance behind a sharp edge can spread over it, by its own radius at most. ``result`` divides by the coverage (eq 23), which also normalises where slices
    within the tolerance overlap.
    """

    def __init__(self, height: int, width: int, tolerance_px: float, *, additive: bool = False):
        self.colour = np.zeros((height, width, 3), np.float32)
        self.coverage = np.zeros((height, width), np.float32)
        self.transmittance = np.ones((height, width), np.float32)
        self.lag = 1 + int(math.ceil(tolerance_px / SLICE_WIDTH_PX - 1e-9))
        self.pending: deque = deque()
        # ``additive``: occluders cover by their summed coverage (see gather_bokeh's ``seamless``).
        self.occluded = np.zeros((height, width), np.float32) if additive else None

    def add(self, slice_index: int, box, colour_premultiplied: np.ndarray, coverage: np.ndarray) -> None:
        while self.pending and self.pending[0][0] <= slice_index - self.lag:
            _, occluder_box, alpha = self.pending.popleft()
            occluder = np.s_[occluder_box[0]:occluder_box[1], occluder_box[2]:occluder_box[3]]
            if self.occluded is None:
                self.transmittance[occluder] *= 1.0 - alpha
            else:
                self.occluded[occluder] += alpha
                self.transmittance[occluder] = 1.0 - np.minimum(self.occluded[occluder], 1.0)
        window = np.s_[box[0]:box[1], box[2]:box[3]]
        seen = self.transmittance[window]
        self.colour[window] += colour_premultiplied * seen[..., None]
        self.coverage[window] += coverage * seen
        self.pending.append((slice_index, box, np.clip(coverage, 0.0, 1.0)))

    def result(self, fallback: np.ndarray) -> np.ndarray:
        return _normalised(self.colour, self.coverage, fallback)


# --------------------------------------------------------------------------- radius nodes

class RadiusNodes:
    """The signed COC radii at which discs are built: ``0, ±0.5, ±0.5 (1 + q), ±0.5 (1 + q)², …``.

    Node ``n`` has radius ``sign(n) · 0.5 · (1 + q)^(|n| - 1)`` (node 0: radius 0). The spacing
    is geometric because a disc's shape changes with its *relative* radius: a blurred edge's
    profile scales with ``r``, so a fixed relative error looks the same at every blur size, and
    small blurs get the fine steps they need (a 1 px disc differs from a 1.25 px one far more
    than a 20 px from a 20.25 px one). Below 0.5 px a disc lies in its own pixel (no blur), so
    ``0`` and ``±0.5`` bracket every in-focus radius exactly.
    """

    def __init__(self, ratio: float):
        self.log_growth = math.log1p(ratio)

    def radius(self, n: int) -> float:
        return 0.0 if n == 0 else math.copysign(0.5 * math.exp((abs(n) - 1) * self.log_growth), n)

    def radii(self, n: np.ndarray) -> np.ndarray:
        magnitude = 0.5 * np.exp((np.abs(n) - 1) * self.log_growth)
        return np.where(n == 0, 0.0, np.sign(n) * magnitude)

    def coordinate(self, radius: np.ndarray) -> np.ndarray:
        """Continuous node coordinate: linear up to ±0.5 px, logarithmic beyond."""
        r = np.abs(radius.astype(np.float64))
        magnitude = np.where(r <= 0.5, 2.0 * r, 1.0 + np.log(np.maximum(r, 0.5) / 0.5) / self.log_growth)
        return np.sign(radius) * magnitude

    def bracket(self, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The lower node ``k`` of each radius and ``t`` in [0, 1], with ``r = ρ_k + t (ρ_{k+1} - ρ_k)``."""
        lower = np.floor(self.coordinate(radius)).astype(np.int64)
        rho_lo, rho_hi = self.radii(lower), self.radii(lower + 1)
        t = np.clip((radius - rho_lo) / (rho_hi - rho_lo), 0.0, 1.0)
        return lower, t.astype(np.float32)

    def nearest(self, radius: np.ndarray) -> np.ndarray:
        """The node nearest to each radius (in pixels, not in node coordinate)."""
        lower, t = self.bracket(radius)
        return lower + (t > 0.5)


# --------------------------------------------------------------------------- validation

def _validated_depth(depth_mm) -> np.ndarray:
    try:
        depth = np.asarray(depth_mm, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise InvalidParameterError(f"depth_mm must be an array of numbers, got {type(depth_mm).__name__}") from e
    if depth.ndim != 2:
        raise InvalidParameterError(f"depth_mm must be H×W, got shape {depth.shape}")
    nan_count = int(np.isnan(depth).sum())
    if nan_count:
        raise InvalidParameterError(f"depth_mm contains NaN at {nan_count} pixel(s)")
    bad = ~(depth > 0)
    if bad.any():
        raise InvalidParameterError(
            f"depth_mm must be positive (in front of the lens), got min {depth.min():g} "
            f"at {int(bad.sum())} pixel(s)")
    return depth


def _validated_inputs(image_linear, depth_mm, lens, output, node_ratio, surface_tolerance_px):
    if not isinstance(lens, VirtualLens):
        raise InvalidParameterError(f"lens must be a VirtualLens, got {type(lens).__name__}")
    if not isinstance(output, OutputFormat):
        raise InvalidParameterError(f"output must be an OutputFormat, got {type(output).__name__}")
    try:
        image = np.asarray(image_linear, dtype=np.float32)
    except (TypeError, ValueError) as e:
        raise InvalidParameterError(
            f"image_linear must be an array of numbers, got {type(image_linear).__name__}") from e
    if image.ndim != 3 or image.shape[2] != 3:
        raise InvalidParameterError(f"image_linear must be H×W×3 (linear RGB), got shape {image.shape}")
    bad_colour = int((~np.isfinite(image)).any(axis=2).sum())
    if bad_colour:
        raise InvalidParameterError(f"image_linear contains NaN or infinite values at {bad_colour} pixel(s)")
    depth = _validated_depth(depth_mm)
    if depth.shape != image.shape[:2]:
        raise InvalidParameterError(
            f"depth_mm has shape {depth.shape} but image_linear is {image.shape[:2]}: they must match")
    if image.shape[:2] != (output.height_px, output.width_px):
        raise InvalidParameterError(
            f"image is {image.shape[1]}x{image.shape[0]} px but the output format is "
            f"{output.width_px}x{output.height_px}: COC radii are in output pixels, so they must match")
    ratio = float(node_ratio) if isinstance(node_ratio, (int, float)) and not isinstance(node_ratio, bool) else math.nan
    if not (math.isfinite(ratio) and 0.01 <= ratio <= 1.0):
        raise InvalidParameterError(f"node_ratio must be between 0.01 and 1, got {node_ratio!r}")
    tolerance = (float(surface_tolerance_px) if isinstance(surface_tolerance_px, (int, float))
                 and not isinstance(surface_tolerance_px, bool) else math.nan)
    if not (math.isfinite(tolerance) and 0.0 <= tolerance <= 20.0):
        raise InvalidParameterError(
            f"surface_tolerance_px must be between 0 and 20 px, got {surface_tolerance_px!r}")
    radius = coc_px_from_depth(depth, lens, output)
    largest = float(np.abs(radius).max())
    if largest > MAX_COC_PX:
        where = np.unravel_index(int(np.abs(radius).argmax()), radius.shape)
        raise InvalidParameterError(
            f"COC radius {largest:.1f} px at depth {depth[where]:g} mm (pixel {where[::-1]}) is larger "
            f"than the {MAX_COC_PX:g} px the image-space peers support")
    return np.ascontiguousarray(image), radius, RadiusNodes(ratio), tolerance


# --------------------------------------------------------------------------- discs and blurs

def _kernel_half_size(radius_px: float) -> int:
    """Half-width of the kernel of a disc of ``radius_px``: pixel ``i`` is touched iff ``|i| - 0.5 < r``."""
    return 0 if radius_px < _NO_BLUR_RADIUS_PX else int(math.ceil(radius_px + 0.5))


@lru_cache(maxsize=512)
def _disc_kernel(radius_px: float) -> np.ndarray:
    """Anti-aliased disc PSF: area of the disc over each pixel square, normalised to sum 1.

    The area is integrated along ``y`` (32 midpoint samples per pixel) with the chord's overlap
    with each pixel column exact in ``x``.
    """
    half = _kernel_half_size(radius_px)
    if half == 0:
        return np.ones((1, 1), np.float32)
    samples = 32
    centres = np.arange(-half, half + 1, dtype=np.float64)
    y = (np.arange((2 * half + 1) * samples, dtype=np.float64) + 0.5) / samples - half - 0.5
    chord_half = np.sqrt(np.maximum(radius_px * radius_px - y * y, 0.0))[:, None]
    overlap = np.clip(np.minimum(chord_half, centres + 0.5) - np.maximum(-chord_half, centres - 0.5), 0.0, 1.0)
    area = overlap.reshape(2 * half + 1, samples, 2 * half + 1).mean(axis=1)
    kernel = (area / area.sum()).astype(np.float32)
    kernel.setflags(write=False)   # shared through the cache
    return kernel


def _blur_sum(terms: list[tuple[np.ndarray, float]]) -> np.ndarray:
    """``Σ layer_i ⊛ K_{r_i}`` for h×w×4 layers, zero outside the layer (same-size output)."""
    height, width = terms[0][0].shape[:2]
    half = max(_kernel_half_size(r) for _, r in terms)
    if half == 0:
        return sum(layer for layer, _ in terms).astype(np.float32)
    if 2 * half + 1 <= _DIRECT_FILTER_MAX_SIZE:
        total = np.zeros_like(terms[0][0])
        for layer, r in terms:
            total += cv2.filter2D(layer, -1, _disc_kernel(r), borderType=cv2.BORDER_CONSTANT)
        return total
    # Circular convolution on a frame at least h + half tall and w + half wide: the wrap-around
    # then only reads zeros, which is the linear convolution the same-size result needs.
    frame_h = cv2.getOptimalDFTSize(height + half)
    frame_w = cv2.getOptimalDFTSize(width + half)
    channels = terms[0][0].shape[2]
    spectra = [np.zeros((frame_h, frame_w), np.float32) for _ in range(channels)]
    frame = np.zeros((frame_h, frame_w), np.float32)
    for layer, r in terms:
        kernel_spectrum = _kernel_spectrum(r, frame_h, frame_w)
        for c in range(channels):
            frame[:height, :width] = layer[..., c]
            spectra[c] += cv2.mulSpectrums(cv2.dft(frame, nonzeroRows=height), kernel_spectrum, 0)
    out = np.empty((height, width, channels), np.float32)
    for c in range(channels):
        out[..., c] = cv2.idft(spectra[c], flags=cv2.DFT_SCALE | cv2.DFT_REAL_OUTPUT)[:height, :width]
    return out


def _kernel_spectrum(radius_px: float, frame_h: int, frame_w: int) -> np.ndarray:
    kernel = _disc_kernel(radius_px)
    half = kernel.shape[0] // 2
    frame = np.zeros((frame_h, frame_w), np.float32)
    offsets = np.arange(-half, half + 1)
    frame[np.ix_(offsets % frame_h, offsets % frame_w)] = kernel   # centre at (0, 0), wrapped
    return cv2.dft(frame)


# --------------------------------------------------------------------------- helpers

def _disoccluded(colour: np.ndarray, radius: np.ndarray, unknown: np.ndarray):
    """Fill the unknown pixels of colour (h×w×3) and radius (h×w) by pyramidal pull-push [KS07].

    Pull: average premultiplied values and the known-weight down a Gaussian pyramid. Push: from
    the coarsest level up, ``F_l = P_l + (1 - W_l) · up(F_{l+1})`` (``P`` premultiplied, ``W``
    the fraction known), a convex mix that keeps known pixels exactly and fills holes from ever
    larger neighbourhoods. Returns the filled colour and radius (copies).
    """
    known = (~unknown).astype(np.float32)
    level = np.empty(colour.shape[:2] + (5,), np.float32)
    np.multiply(colour, known[..., None], out=level[..., :3])
    np.multiply(radius, known, out=level[..., 3])
    level[..., 4] = known
    pyramid = [level]
    while max(pyramid[-1].shape[:2]) > 1:
        pyramid.append(_pyr_down(pyramid[-1]))
    top = pyramid[-1]
    filled = top[..., :4] / np.maximum(top[..., 4:5], _COVERAGE_EPS)
    for finer in reversed(pyramid[:-1]):
        up = _pyr_up(filled, finer.shape[:2])
        up *= 1.0 - np.clip(finer[..., 4:5], 0.0, 1.0)
        up += finer[..., :4]
        filled = up
    colour_out = np.where(unknown[..., None], filled[..., :3], colour)
    radius_out = np.where(unknown, filled[..., 3], radius)
    return colour_out, radius_out


def _pyr_down(image: np.ndarray) -> np.ndarray:
    # cv2 pyramids take at most 4 channels: split the 5-channel stack.
    return np.concatenate([cv2.pyrDown(image[..., :4]), cv2.pyrDown(image[..., 4])[..., None]], axis=2)


def _pyr_up(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    size = (shape[1], shape[0])
    return cv2.pyrUp(np.ascontiguousarray(image), dstsize=size).reshape(shape + (image.shape[2],))


def _slice_of(radius) -> np.ndarray:
    """Depth slice index of each signed radius (slices ``SLICE_WIDTH_PX`` wide; larger = farther)."""
    return np.floor(np.asarray(radius, dtype=np.float64) / SLICE_WIDTH_PX).astype(np.int64)


def _groups(index: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """``(value, rows, cols)`` of the pixels of each value of an integer image, by increasing value."""
    order = np.argsort(index, axis=None, kind="stable")
    values = index.ravel()[order]
    starts = np.flatnonzero(np.r_[True, values[1:] != values[:-1]])
    ends = np.r_[starts[1:], values.size]
    width = index.shape[1]
    return [(int(values[a]), order[a:b] // width, order[a:b] % width) for a, b in zip(starts, ends)]


def _grown_box(rows: np.ndarray, cols: np.ndarray, margin: int, height: int, width: int):
    """Bounding box ``(top, bottom, left, right)`` of the pixels, grown by ``margin``, in the image."""
    return (max(int(rows.min()) - margin, 0), min(int(rows.max()) + margin + 1, height),
            max(int(cols.min()) - margin, 0), min(int(cols.max()) + margin + 1, width))


def _box_shape(box) -> tuple[int, int]:
    return box[1] - box[0], box[3] - box[2]


def _normalised(colour_sum: np.ndarray, coverage: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """``colour / coverage`` (eq 23's division); the unblurred pixel where nothing arrived."""
    arrived = coverage > _COVERAGE_EPS
    out = np.where(arrived[..., None], colour_sum / np.maximum(coverage, _COVERAGE_EPS)[..., None], fallback)
    return out.astype(np.float32)
