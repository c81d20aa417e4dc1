"""The thin-lens ground truth by accumulation (Haeberli & Akeley 1990).

For each of N deterministic, stratified points ``s`` on the aperture disc (radius ``A = f/(2N)``,
eq 2, in the lens plane; millimetres converted to scene metres), the eye moves by ``s`` in the
lens plane and the view frustum is sheared so that the focus plane ``u = u_f`` projects where it
does from the lens centre (:meth:`LayerRenderer.projection`); the N pin-hole images are averaged in
linear light in a float32 accumulation target. A point at axial depth ``u`` then spreads over a disc
of radius ``F_px · A · |1/u_f − 1/u|`` output pixels, which with the thin-lens camera geometry of
:mod:`app.render.layers` (``F_px = width_px · v_f / sensor_width_mm``) is exactly eq 3's COC
converted with :func:`app.optics.units.output_px_from_virtual_mm`. Shading (specular highlights) is
evaluated from each aperture point, as a real lens sees it.

Aperture samples: a Vogel (golden-angle) spiral, point ``i`` at radius ``A sqrt((i + 0.5)/N)`` and
angle ``i · 137.5° + θ₀`` — equal-area stratified over the disc, deterministic; ``seed`` picks the
rotation ``θ₀`` (seed 0: ``θ₀ = 0``). Antialiasing is the :class:`LayerRenderer`'s ``msaa`` (the same
setting as the layers it is compared with). ``jitter`` moves each view's pixel sampling point
over the pixel, and ``supersample`` renders the views at a multiple of the output's pixels and
averages them down: two ways to converge pixel sampling too (see :func:`render_reference`).

Default N: :data:`DEFAULT_SAMPLES` = 256, from a convergence measurement at 1203 × 800 with
50 mm f/1.8, MSAA 4 (PSNR of the N-sample image against the 2N-sample one, linear light clipped
to [0, 1]): room-spheres 47.1 dB (128 vs 256), 55.2 dB (256 vs 512), 63.1 dB (512 vs 1024);
holiday 63.3, 68.1, 72.1 dB. 256 keeps ~10 dB above the 45 dB aim on the harder scene.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from app.errors import InvalidParameterError
from app.optics.lens import OutputFormat, VirtualLens
from app.render.layers import DEFAULT_MSAA, LayerRenderer, _MODE_PINHOLE
from app.render.scene import Scene

DEFAULT_SAMPLES = 256
MAX_SAMPLES = 65536
MAX_SUPERSAMPLE = 8
# A jittered reference's views pick the mip level of a pixel this fraction of the output's pixel
# across: its samples, spread over the pixel, then average shading computed from the texture at
# (nearly) full detail instead of shading the pixel's pre-averaged texels once. Night-street's
# asphalt (normal and roughness maps many texels to a pixel at a grazing angle) keeps changing
# down to 1/32: one 600 x 400 view differs from the next finer footprint in 19 % of its pixels
# from 1/8 to 1/16, 8 % from 1/16 to 1/32, 3 % (only the far road) from 1/32 to 1/64.
JITTER_TEXTURE_FOOTPRINT = 1.0 / 32.0
_GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))
# Roberts' R2 sequence: the fractional parts of i·(1/g, 1/g²), g the plastic number (the root of
# g³ = g + 1), a low-discrepancy sequence over the unit square whose every prefix is well spread.
_PLASTIC = 1.324717957244746
_R2_STEP = np.array([1.0 / _PLASTIC, 1.0 / _PLASTIC ** 2])


def aperture_samples_mm(aperture_mm: float, samples: int, *, seed: int = 0) -> np.ndarray:
    """``samples`` × 2 points (mm) on the aperture disc of radius ``aperture_mm``: a Vogel spiral
    (equal-area stratified), rotated by an angle drawn from ``seed`` (0: no rotation)."""
    if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= MAX_SAMPLES:
        raise InvalidParameterError(f"samples must be a whole number from 1 to {MAX_SAMPLES}, got {samples!r}")
    if not (math.isfinite(aperture_mm) and aperture_mm > 0):
        raise InvalidParameterError(f"aperture_mm must be a finite positive number, got {aperture_mm!r}")
    rotation = 0.0 if seed == 0 else float(np.random.default_rng(seed).uniform(0.0, 2.0 * math.pi))
    i = np.arange(samples, dtype=np.float64)
    r = aperture_mm * np.sqrt((i + 0.5) / samples)
    theta = i * _GOLDEN_ANGLE + rotation
    return np.column_stack([r * np.cos(theta), r * np.sin(theta)])


def pixel_jitter(samples: int, *, seed: int = 0) -> np.ndarray:
    """``samples`` × 2 sub-pixel offsets in [−0.5, 0.5)² (x right, y up, in pixels): the R2
    sequence, shifted by a vector drawn from ``seed`` (0: by ½, centring the first point)."""
    if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= MAX_SAMPLES:
        raise InvalidParameterError(f"samples must be a whole number from 1 to {MAX_SAMPLES}, got {samples!r}")
    shift = np.full(2, 0.5) if seed == 0 else np.random.default_rng(seed).uniform(0.0, 1.0, 2)
    i = np.arange(samples, dtype=np.float64)[:, None]
    return np.mod(shift + i * _R2_STEP, 1.0) - 0.5


def render_reference(ctx, scene: Scene, lens: VirtualLens, output: OutputFormat, *, samples: int = DEFAULT_SAMPLES,
                     seed: int = 0, progress=None, msaa: int = DEFAULT_MSAA, margin: float = 0.0,
                     renderer: LayerRenderer | None = None, supersample: int = 1,
                     jitter: bool = False) -> np.ndarray:
    """The thin-lens image of ``scene`` (``float32`` linear H×W×3, top row first).

    ``progress(done, total)`` is called after each aperture sample. ``renderer`` reuses an existing
    :class:`LayerRenderer` for this scene, lens and output (its ``msaa`` then applies).

    ``supersample`` S > 1 renders every view at S × the output's pixels (its textures filtered for
    those pixels) and averages each S × S block: the image converged in pixel sampling as well
    as in aperture sampling. One view shades each pixel once (MSAA samples coverage, not
    shading), with textures filtered over the pixel's footprint, so where the shading varies
    within a pixel (a roughness map's puddles beside dry asphalt) the plain reference depends on
    its own resolution: night-street's at 600 × 400 moved by 34.9 dB PSNR from S = 1 to S = 2.
    It costs S² as much.

    ``jitter`` integrates the pixel's area at no extra cost instead: view ``i`` samples every
    pixel at the offset :func:`pixel_jitter` gives it (R2 points, a sequence of their own beside
    the aperture spiral), with textures filtered isotropically for a pixel
    :data:`JITTER_TEXTURE_FOOTPRINT` across (see :class:`LayerRenderer`'s ``anisotropic``), so the
    views' average is the pixel's area mean of the shading as well as the aperture's mean (as a
    distributed ray tracer samples pixel and lens together; Cook, Porter & Carpenter 1984).
    Night-street needs many views that way (its asphalt sparkles under the lamps): 1024 against
    2048 agree to 39.0 dB only.
    """
    if isinstance(supersample, bool) or not isinstance(supersample, int) or not 1 <= supersample <= MAX_SUPERSAMPLE:
        raise InvalidParameterError(f"supersample must be a whole number from 1 to {MAX_SUPERSAMPLE}, got {supersample!r}")
    if supersample > 1:
        if renderer is not None or margin or jitter:
            raise InvalidParameterError("a supersampled reference makes its own renderer, has no margin and no jitter")
        fine = dataclasses.replace(output, width_px=output.width_px * supersample,
                                   height_px=output.height_px * supersample)
        image = render_reference(ctx, scene, lens, fine, samples=samples, seed=seed, progress=progress, msaa=msaa)
        # A whole-number reduction by area is the S × S block mean (as the digital layers average down).
        return cv2.resize(image, (output.width_px, output.height_px), interpolation=cv2.INTER_AREA)
    points_m = aperture_samples_mm(lens.aperture_mm, samples, seed=seed) / 1000.0
    offsets_px = pixel_jitter(samples, seed=seed) if jitter else np.zeros((samples, 2))
    own = renderer is None
    if own:
        renderer = LayerRenderer(ctx, scene, output, lens, msaa=msaa,
                                 texture_footprint=JITTER_TEXTURE_FOOTPRINT if jitter else 1.0, anisotropic=not jitter)
    elif jitter:
        raise InvalidParameterError("a jittered reference makes its own renderer (its textures filtered finer)")
    elif renderer.scene is not scene or renderer.lens != lens or renderer.output != output:
        raise InvalidParameterError("the renderer given was made for another scene, lens or output")
    elif renderer.bands != 1:
        raise InvalidParameterError("the reference renderer needs an unbanded LayerRenderer (bands=1)")
    try:
        size = renderer.image_size(margin)
        targets = renderer._targets_for(size)
        accumulation_texture = ctx.texture(size, 4, dtype="f4")
        accumulation = ctx.framebuffer([accumulation_texture])
        try:
            accumulation.clear(0.0, 0.0, 0.0, 0.0)
            zero = (0.0, 0.0, 0.0)
            for k, ((sx, sy), offset) in enumerate(zip(points_m, offsets_px)):
                renderer._premultiplied_pass(targets, mode=_MODE_PINHOLE, near_mm=1.0, margin=margin,
                                             clear=(*scene.background_linear, 1.0), lens_offset_m=(sx, sy),
                                             pixel_offset=offset)
                renderer._composite(targets, (zero, zero), encode=False, fbo=accumulation, blend_add=True)
                if progress is not None:
                    progress(k + 1, samples)
            total = renderer._read(accumulation, 0, 3, "f4")
        finally:
            renderer.restore_framebuffer()
            accumulation.release()
            accumulation_texture.release()
    finally:
        if own:
            renderer.release()
    return (total / np.float32(samples)).astype(np.float32)
