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
setting as the layers it is compared with); there is no sub-pixel jitter. ``supersample`` renders
the views at a multiple of the output's pixels and averages them down (pixel sampling converged
too; see :func:`render_reference`).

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
_GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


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


def render_reference(ctx, scene: Scene, lens: VirtualLens, output: OutputFormat, *, samples: int = DEFAULT_SAMPLES,
                     seed: int = 0, progress=None, msaa: int = DEFAULT_MSAA, margin: float = 0.0,
                     renderer: LayerRenderer | None = None, supersample: int = 1) -> np.ndarray:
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
    """
    if isinstance(supersample, bool) or not isinstance(supersample, int) or not 1 <= supersample <= MAX_SUPERSAMPLE:
        raise InvalidParameterError(f"supersample must be a whole number from 1 to {MAX_SUPERSAMPLE}, got {supersample!r}")
    if supersample > 1:
        if renderer is not None or margin:
            raise InvalidParameterError("a supersampled reference makes its own renderer and has no margin")
        fine = dataclasses.replace(output, width_px=output.width_px * supersample,
                                   height_px=output.height_px * supersample)
        image = render_reference(ctx, scene, lens, fine, samples=samples, seed=seed, progress=progress, msaa=msaa)
        # A whole-number reduction by area is the S × S block mean (as the digital layers average down).
        return cv2.resize(image, (output.width_px, output.height_px), interpolation=cv2.INTER_AREA)
    points_m = aperture_samples_mm(lens.aperture_mm, samples, seed=seed) / 1000.0
    own = renderer is None
    if own:
        renderer = LayerRenderer(ctx, scene, output, lens, msaa=msaa)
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
            for k, (sx, sy) in enumerate(points_m):
                renderer._premultiplied_pass(targets, mode=_MODE_PINHOLE, near_mm=1.0, margin=margin,
                                             clear=(*scene.background_linear, 1.0), lens_offset_m=(sx, sy))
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
