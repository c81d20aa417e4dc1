"""Switches for the fidelity measures beyond the paper (issue 12), each off-able for comparison.

- ``dither``: every layer is dithered by one 8-bit code before the display's quantisation (the
  same pattern over both backgrounds, so matting cancels it), instead of plain rounding, which
  leaves contour rings in smooth shading.
- ``scene_seams``: layer boundaries moved into gaps of the scene's pin-hole depth histogram
  (within ``seam_tolerance_layers`` of eq 4's ``l + 0.5``); where a surface crosses a seam
  everywhere in that range, eq 6's dissolve there (``seam_dissolve``), or without it a clean cut
  whose crack the seam fill closes (:mod:`app.optics.seams`).
- ``digital_in_focus``: layers whose COC radius is under ``digital_coc_px`` output pixels are not
  photographed; their colour and coverage come straight from the renderer at output resolution
  (what an ideal lens would make of them: no blur), so in-focus edges are as sharp as the
  renderer's. ``digital_texture_filter``: the digital layer's render, made at
  :data:`DIGITAL_SUPERSAMPLE` × the output's pixels for its edges' coverage, filters textures for
  the output's pixel (the mip level the pin-hole render and the reference at the output's size
  use); without it, texture detail finer than an output pixel came out with more contrast than
  the renderer gives it (fence's crate, 300 × 200: in-focus pixels 28.6 → 37.2 dB, the gather 36.0).
  It cannot always: llvmpipe (Mesa 22.3) ignores a mip bias where it filters anisotropically (the
  layer renderers' default, wherever a pixel's footprint on the texture is elongated), and there
  the option reaches only mirrored-repeat textures, whose gradients are scaled instead (checked
  at 1200 × 800: fence's pin-hole render bit-identical with and without it, still-life's differs
  in 0.2 % of its pixels); and a box average of finer samples is a little softer than one sample
  of the right level.
  ``digital_pinhole_interior``: so inside the layer's surfaces (the pixel wholly the layer's,
  no other layer's surface beside it in the pin-hole view) its colour is the pin-hole render's at
  the output's size (made for planning anyway) where its COC is well under a pixel, the
  supersampled render's where it nears half a pixel (:data:`PINHOLE_UNTIL_COC_PX`); the
  supersampled render gives the edges' coverage. Off by default since references integrate each
  pixel's area (jittered views): the pin-hole render's one shading sample per pixel matched the
  old centre-sampled reference by construction, and against the pixels' true means it loses
  (600 × 400, ideal rig, in-focus pixels: fence 35.12 → 40.33 dB off, bust 35.52 → 37.39,
  overall fence 40.34 → 42.09; the other four scenes within ±0.1 dB overall).
  ``digital_jitter_views``: a digital layer is the mean of that many renders, each pixel sampled
  at another point of its area and textures read finer (:func:`digital_layer`), as the jittered
  reference integrates a pixel: shading detail under a pixel (bust's normal- and roughness-mapped
  marble, fence's crate) comes out as its area mean instead of a mip level's.
- ``layer_support``: where the renderer drew nothing of a layer (beyond its blur's reach), its
  matte is zero instead of the matting's error (camera quantisation and noise over two dark
  backgrounds, ~1 % of alpha): with M layers that leak adds up M times, and it is what made more
  layers (smaller σ) worse.
- ``seamless_preview``: the focus screen's blur preview is the layered gather made seamless (soft
  node weights, summed coverage) instead of the plain gather, whose seams within a curved surface
  show as contour rings
  (:mod:`app.ui.focus_preview`; not a shot option, kept here with the other issue-12 switches).
- ``hide_interiors``: a layer does not draw the inside of an object whose outside the pin-hole
  view sees there (clipping the object's front at the layer's front end uncovers it; no ray of
  the real lens reaches it): the layer shows what lies behind the object instead, as the lens
  sees it round the object's blurred edge. Without it, an object cut by a seam (a sphere, a
  rail) shows its inside through its blurred edge, more the more layers cut it.
- ``seam_fill``: where a continuous surface crosses a seam (a floor, a sphere cut in two), the
  back layer repeats the front slice's surface near the crossing, opaque, behind the front
  slice's blurred edge; the "over" of two blurred slices otherwise leaves a crack
  ``α_front α_back`` at every seam, through which whatever lies behind the surface shows.
- ``surface_join``: where a continuous surface crosses a seam, its slices are *added* in the
  blend (eq 22's "over" with the transmittance in front of the surface, :mod:`app.compose.surface_join`)
  instead of the back layer repeating the front slice (``seam_fill``, then unused): the back layer
  holds its own slice only (the front slice drawn there transparent, hiding what lies behind it),
  and a seam a surface crosses is a clean cut (no eq 6 dissolve). "Over" of two blurred slices of
  one surface leaves a crack, which the fill closes with the front slice's colour: once the slices
  are narrower than the blur (σ halved), the front slices weigh ever more. ``surface_join`` uses
  it at every σ; ``surface_join_below_sigma_px`` (2.5) uses it where the layers' σ, scaled to a
  picture 1203 px wide (the paper's σ is 5 px there; the same layers at any size), is at most
  that (0: only with ``surface_join``). Measured on the σ series (600 × 400, default rig, ideal,
  overall dB, join against the fill): at the paper's σ bust -0.12, room-spheres -0.18,
  still-life +0.25, the others 0; at σ/2 +0.30 to +3.55 (bust, fence, holiday, room-spheres,
  still-life), night-street 0; at σ/4 +0.02 to +3.57, holiday 0. At 300 × 200 the same sign
  pattern at the paper's σ and σ/2. It adds about 30 ms after the last capture at 1203 × 800.
- ``highlight_brackets``: a layer whose light exceeds the display's white is shown as a base
  frame (clipped at white) and highlight frames (the excess scaled into range) photographed with
  proportionally longer exposure, merged in linear light before matting; the scene gain is then 1
  (:mod:`app.shoot.highlights`). ``shared_highlight``: one highlight frame per bracketed layer,
  the excess of the layer's own light (the same over both backgrounds), instead of one per
  background. ``highlight_gain_max_excess``: a layer whose light exceeds white by at most this
  (times white) is shown at its own gain (matted, then scaled back) instead of bracketed: no
  photo more (0: every such layer is bracketed). ``highlight_support``: a highlight photo is
  merged only where its frame's content can reach (grown by the layer's blur); elsewhere its
  photo is the display's black and camera noise, which the merge's weight ``E / T`` amplifies.
  ``highlight_ladder_weight`` ``W``: a shared highlight frame that would be merged at a weight
  over ``W`` is cut into rungs, the first carrying the excess up to ``W`` × white, the next ones
  the rest (a layer with a few very bright lights and large, mildly bright areas: one photo more;
  0: one frame).
- ``content_coc`` (with ``scene_seams``): each photographed layer is photographed at the median
  COC of what the pin-hole view shows in its range, each pixel weighted by its light,
  not at its centre's (:func:`app.optics.plan.plan_layers`' ``content_weights``): a layer that
  holds one lit wall gets that wall's blur, not one up to half a layer off (rings on its light
  discs).
- ``display_fine_textures``: a photographed layer's frames read their metallic-roughness and
  normal textures as finely as the jittered reference does
  (:data:`app.render.reference.JITTER_TEXTURE_FOOTPRINT` of an output pixel, isotropic:
  :func:`display_texture_filter`), not filtered for the display's pixel: the camera's blur, at
  least a pixel on every photographed layer (where it is not, the option does not apply:
  :data:`FINE_TEXTURES_FROM_COC_PX`), then averages their shading as the reference's views do,
  where a mip level's averaged roughness and normals shade one lobe that no pixel's mean of lobes
  is. Colour textures keep the display's filtering: light is linear in them, so their mip levels
  are the exact mean, and read finer, a regular pattern (room-spheres' checkered floor) aliases
  into low frequencies no blur removes (all textures fine: room-spheres 41.74 → 41.41 dB, and
  39.74 → 38.79 at 35 mm f/1.4). Night-street's wet asphalt (glossy puddles in rough asphalt, at
  a grazing angle) was 26 % too bright in its pin-hole render against the pixel's mean (22.4 dB on
  the street); measured at 600 × 400 (paper σ, jittered references, ideal rig) night-street
  30.31 → 35.10 dB, room-spheres 41.74 and 39.74 (35 mm f/1.4) unchanged.

Defaults are what measured best (see the issue-12 note).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np

from app.errors import InvalidParameterError
from app.optics.seams import silhouette_distance

#: The most views a jittered digital layer takes (``digital_jitter_views``).
MAX_DIGITAL_JITTER_VIEWS = 64

#: The paper's picture width (px): ``surface_join_below_sigma_px`` is a σ at this width, so that a
#: picture of any size with the same layers decides alike.
PAPER_WIDTH_PX = 1203


@dataclass(frozen=True)
class FidelityOptions:
    dither: bool = True
    scene_seams: bool = True
    seam_tolerance_layers: float = 0.25
    seam_dissolve: bool = True
    seam_dissolve_wide_only: bool = True
    digital_in_focus: bool = True
    digital_coc_px: float = 1.0
    digital_texture_filter: bool = True
    digital_pinhole_interior: bool = False
    digital_jitter_views: int = 8
    display_fine_textures: bool = True
    content_coc: bool = True
    highlight_brackets: bool = True
    max_highlight_exposure: float = 64.0
    layer_support: bool = True
    seamless_preview: bool = True
    shared_highlight: bool = True
    highlight_support: bool = True
    highlight_gain_max_excess: float = 3.0
    highlight_ladder_weight: float = 8.0
    hide_interiors: bool = True
    seam_fill: bool = True
    surface_join: bool = False
    surface_join_below_sigma_px: float = 2.5

    def __post_init__(self):
        if not 0.0 <= self.seam_tolerance_layers <= 0.5:
            raise InvalidParameterError(
                f"seam_tolerance_layers must be between 0 and 0.5 layers, got {self.seam_tolerance_layers!r}")
        if isinstance(self.digital_jitter_views, bool) or not isinstance(self.digital_jitter_views, int) \
                or not 0 <= self.digital_jitter_views <= MAX_DIGITAL_JITTER_VIEWS:
            raise InvalidParameterError(f"digital_jitter_views must be a whole number from 0 to "
                                        f"{MAX_DIGITAL_JITTER_VIEWS}, got {self.digital_jitter_views!r}")
        if not 0.0 <= self.digital_coc_px <= 5.0:
            raise InvalidParameterError(f"digital_coc_px must be between 0 and 5 px, got {self.digital_coc_px!r}")
        if not 0.0 <= self.highlight_gain_max_excess <= 64.0:
            raise InvalidParameterError(
                f"highlight_gain_max_excess must be 0..64 times the display's white, got {self.highlight_gain_max_excess!r}")
        if not (self.highlight_ladder_weight == 0.0 or 1.0 <= self.highlight_ladder_weight <= 1024.0):
            raise InvalidParameterError(
                f"highlight_ladder_weight must be 0 (one frame) or 1..1024, got {self.highlight_ladder_weight!r}")
        if not 0.0 <= self.surface_join_below_sigma_px <= 50.0:
            raise InvalidParameterError(f"surface_join_below_sigma_px must be between 0 and 50 px (at 1203 px wide), "
                                        f"got {self.surface_join_below_sigma_px!r}")
        if not 1.0 <= self.max_highlight_exposure <= 1024.0:
            raise InvalidParameterError(
                f"max_highlight_exposure must be 1..1024 times the shot's exposure, got {self.max_highlight_exposure!r}")

    @property
    def digital_views(self) -> int:
        """The renders a digital layer is the mean of (``digital_jitter_views``; 0 and 1: one,
        unjittered): :func:`digital_renderer`'s ``jittered`` is ``digital_views > 1``."""
        return max(1, self.digital_jitter_views)

    def joins_surfaces(self, output) -> bool:
        """Whether a shot of ``output`` adds the slices of the surfaces its seams cut
        (``surface_join``, or its σ at 1203 px wide at most ``surface_join_below_sigma_px``)."""
        at_paper_width = output.sigma_px * PAPER_WIDTH_PX / output.width_px
        return self.surface_join or at_paper_width <= self.surface_join_below_sigma_px + 1e-9

    @classmethod
    def off(cls) -> "FidelityOptions":
        """Everything as the paper does it (for comparison)."""
        return cls(dither=False, scene_seams=False, digital_in_focus=False, digital_texture_filter=False,
                   digital_pinhole_interior=False, digital_jitter_views=0, display_fine_textures=False,
                   content_coc=False, highlight_brackets=False, layer_support=False, seamless_preview=False,
                   hide_interiors=False, seam_fill=False, surface_join=False, surface_join_below_sigma_px=0.0)

    @classmethod
    def from_config(cls, config) -> "FidelityOptions":
        return cls(**{f.name: config.get("fidelity", f.name) for f in dataclasses.fields(cls)})

    @classmethod
    def from_overrides(cls, items) -> "FidelityOptions":
        """``["dither=false", "digital_coc_px=0.5", …]`` over the defaults (benchmarks); ``"off"``
        as the first item starts from :meth:`off`."""
        items = list(items)
        base = cls()
        if items and items[0] == "off":
            base, items = cls.off(), items[1:]
        fields = {f.name: f.type for f in dataclasses.fields(cls)}
        changes = {}
        for item in items:
            key, _, value = item.partition("=")
            key = key.removeprefix("fidelity.")
            if key not in fields:
                raise InvalidParameterError(f"unknown fidelity option {key!r}; choose from {', '.join(fields)}")
            kind = fields[key]
            if kind in (bool, "bool"):
                if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise InvalidParameterError(f"fidelity option {key} must be true or false, got {value!r}")
                changes[key] = value.lower() in ("true", "1", "yes")
            elif kind in (int, "int"):
                changes[key] = int(value)
            else:
                changes[key] = float(value)
        return dataclasses.replace(base, **changes)


__all__ = ["FidelityOptions", "layer_support_mask", "seam_fill_mask", "SeamFill", "surface_join_mask",
           "SurfaceJoinMasks"]


# --------------------------------------------------------------------------- the shot's use of them

def plan_for_shot(ctx, scene, lens, request, rig, options: FidelityOptions, *, depth_mm=None, pinhole=None):
    """The layer plan of a shot (:func:`plan_for_scene` with the request's settings)."""
    return plan_for_scene(scene, lens, request.output, rig, options, near_m=request.near_m, far_m=request.far_m,
                          antimoire=request.antimoire, ctx=ctx, depth_mm=depth_mm, pinhole=pinhole)


def plan_for_scene(scene, lens, output, rig, options: FidelityOptions, *, near_m=None, far_m=None,
                   antimoire: bool = True, ctx=None, depth_mm=None, pinhole=None):
    """The layer plan for a scene: the depth range from its pin-hole depth map (unless given),
    scene-aware seams from the same map, layers under ``digital_coc_px`` marked digital, each
    photographed layer at its content's blur (``content_coc``, from the pin-hole image's light).
    ``depth_mm``: that map (:func:`app.render.layers.scene_depth_map_mm` at ``output``'s size),
    where it is already rendered; ``pinhole``: the pin-hole image rendered with it (the shot's
    :meth:`~app.render.layers.LayerRenderer.render_pinhole`). Without them, and with
    ``content_coc``, both are rendered here the way the shot renders them, so the plan the CLI
    shows is the plan a shot photographs."""
    from app.optics.plan import content_weights, plan_layers
    from app.render.layers import depth_range_m_of, scene_depth_map_mm, scene_pinhole

    joined = options.joins_surfaces(output)
    if joined:
        # The slices of a surface are added (app.compose.surface_join), not cross-faded: a seam a
        # surface crosses is a clean cut (eq 6's dissolve would put its range in both layers).
        output = dataclasses.replace(output, ldot=0.0)
    depth = depth_mm
    content = options.content_coc and options.scene_seams
    if content and (pinhole is None or depth is None):
        pinhole, depth = scene_pinhole(scene, lens, output, ctx=ctx)
    if depth is None and (near_m is None or far_m is None or options.scene_seams):
        depth = scene_depth_map_mm(scene, lens, output, ctx=ctx)
    if near_m is None or far_m is None:
        scene_near, scene_far = depth_range_m_of(depth, scene.name)
        near_m = scene_near if near_m is None else near_m
        far_m = scene_far if far_m is None else far_m
    return plan_layers(lens, output, rig, near_m=near_m, far_m=far_m, antimoire=antimoire,
                       depth_mm=depth if options.scene_seams else None,
                       seam_tolerance_layers=options.seam_tolerance_layers, seam_dissolve=options.seam_dissolve,
                       seam_dissolve_wide_only=options.seam_dissolve_wide_only,
                       digital_coc_px=options.digital_coc_px if options.digital_in_focus else 0.0,
                       content_weights=content_weights(pinhole) if content else None, joined=joined)


def disc_kernel(radius_px: float) -> np.ndarray:
    """A normalised disc of ``radius_px`` (pixel coverage by 8×8 supersampling: an antialiased
    edge), the thin lens's blur of a plane (eq 3)."""
    r = abs(float(radius_px))
    half = int(np.ceil(r + 0.5))
    sub = (np.arange(8) + 0.5) / 8.0 - 0.5
    offsets = np.arange(-half, half + 1)
    xs = (offsets[:, None] + sub[None, :]).reshape(-1)
    inside = (xs[:, None] ** 2 + xs[None, :] ** 2 <= r * r).astype(np.float64)
    n = offsets.size
    kernel = inside.reshape(n, 8, n, 8).mean(axis=(1, 3))
    return (kernel / kernel.sum()).astype(np.float32)


#: A digital layer is rendered at this many pixels per output pixel across (with 4× multisampling:
#: 16 coverage samples per output pixel). An in-focus edge against a background brighter than white
#: (room-spheres' window, 8-14×) shows any coverage error multiplied by that brightness: at one
#: pixel (4 samples) the silhouettes of in-focus objects came out 8-12 codes off the reference.
DIGITAL_SUPERSAMPLE = 2


#: The least blur (COC radius, output px) of a shot's photographed layers for which their frames
#: read textures finely (``display_fine_textures``): below it the camera would not average the
#: texture detail that the display's pixels then alias (a layer photographed in focus, with
#: ``digital_in_focus`` off, or under a small ``digital_coc_px``).
FINE_TEXTURES_FROM_COC_PX = 1.0


def display_texture_filter(options: FidelityOptions, display_px_per_output_px: float, least_blur_px: float) -> dict:
    """The :class:`app.render.layers.LayerRenderer` arguments of a shot's display frames
    (``display_fine_textures``): the metallic-roughness and normal textures read at the jittered
    reference's footprint of an output pixel, in the display's pixels (clamped to the renderer's
    finest, 1/64; isotropically, as ``data_texture_footprint`` does), where the least blur of the shot's
    photographed layers (``least_blur_px``, output px) is at least :data:`FINE_TEXTURES_FROM_COC_PX`;
    none otherwise, or where the option is off."""
    from app.render.reference import JITTER_TEXTURE_FOOTPRINT

    if not options.display_fine_textures or not least_blur_px >= FINE_TEXTURES_FROM_COC_PX:
        return {}
    footprint = min(1.0, max(1.0 / 64.0, JITTER_TEXTURE_FOOTPRINT * float(display_px_per_output_px)))
    return {"data_texture_footprint": footprint}


def digital_renderer(ctx, scene, output, lens, *, bands: int = 1, output_texture_filter: bool = True,
                     jittered: bool = False):
    """The renderer for a shot's digital layers (at :data:`DIGITAL_SUPERSAMPLE` × the output;
    ``bands``: :class:`app.render.layers.LayerRenderer`'s, to bound its targets' memory).
    ``output_texture_filter``: textures filtered for the output's pixel, not the render's
    (``texture_footprint``; the ``digital_texture_filter`` option, see the module doc).
    ``jittered``: for :func:`digital_layer`'s jittered views instead, textures read as the
    jittered reference reads them (isotropic, for :data:`app.render.reference.JITTER_TEXTURE_FOOTPRINT`
    of an output pixel; ``output_texture_filter`` then does not apply)."""
    from app.optics.lens import OutputFormat
    from app.render.layers import LayerRenderer
    from app.render.reference import JITTER_TEXTURE_FOOTPRINT

    big = OutputFormat(width_px=output.width_px * DIGITAL_SUPERSAMPLE, height_px=output.height_px * DIGITAL_SUPERSAMPLE,
                       sigma_px=output.sigma_px * DIGITAL_SUPERSAMPLE, ldot=output.ldot)
    if jittered:
        return LayerRenderer(ctx, scene, big, lens, bands=bands, anisotropic=False,
                             texture_footprint=DIGITAL_SUPERSAMPLE * JITTER_TEXTURE_FOOTPRINT)
    texture_footprint = float(DIGITAL_SUPERSAMPLE) if output_texture_filter else 1.0
    return LayerRenderer(ctx, scene, big, lens, bands=bands, texture_footprint=texture_footprint)


def digital_layer(renderer, plan, layer, *, fill: "SeamFill | None" = None, hide_interiors: bool = False,
                  fill_punch: bool = False, picture=None, views: int = 1,
                  last_fill: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A layer composited from the renderer (``digital``): its premultiplied scene-linear colour
    and coverage at output resolution, from eq 6 over black and over white (``c_k = 0`` gives
    ``α c_s``, the difference of the two gives ``1 − α``), each pixel blurred by its own COC radius
    (eq 3 from the depth of what the layer shows there): the thin lens's own blur of the layer,
    where a photographed layer gets its centre's blur everywhere. ``picture``: the pin-hole colour
    and depth (mm) at the output's size, whose colour the layer takes inside its surfaces
    (:func:`pinhole_interior`) where its COC is small (:data:`PINHOLE_UNTIL_COC_PX`).

    ``views`` > 1 (the ``digital_jitter_views`` option; a renderer from :func:`digital_renderer`
    with ``jittered``): the pair is the mean of that many renders, each pixel sampled at another
    point of its area (:func:`app.render.reference.pixel_jitter`, in the render's pixels) with
    textures read finer, as the jittered reference integrates the pixel: shading detail under a
    pixel (a roughness or normal map) comes out as its area mean, which no mip level gives.

    ``last_fill``: no other layer needs ``fill``'s maps: they are let go once this layer's mask is
    made, before its render (at twice the output's pixels they are ~50 MB of the shot's peak)."""

    from app.render.reference import pixel_jitter

    offsets = pixel_jitter(views) if views > 1 else ((0.0, 0.0),)
    # Rendered at ``factor``× the output's pixels (see DIGITAL_SUPERSAMPLE) and box-averaged as it
    # is read: exact for eq 6's premultiplied pair, which is linear in coverage.
    factor = renderer.output.width_px // plan.output.width_px
    fill_mask = None if fill is None else fill.mask_for(layer)
    if fill is not None and last_fill:
        fill.release()
    over_black, over_white = renderer.render_layer_mean(
        plan, layer, ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)), offsets, fill_mask=fill_mask,
        hide_interiors=hide_interiors, fill_punch=fill_punch, reduce=max(1, factor))
    depth = renderer.render_depth(near_mm=layer.front_mm)
    if factor > 1:
        # Depth: the nearest of the block (an edge pixel takes the blur of the surface that covers
        # part of it), over strided views, not a reshaped array's axes (11 against 80 ms at 2406 × 1600).
        h, w = plan.output.height_px, plan.output.width_px
        blocks = depth[:h * factor, :w * factor]
        depth = functools.reduce(np.minimum, (blocks[i::factor, j::factor] for i in range(factor) for j in range(factor)))
    alpha = np.clip(1.0 - (over_white - over_black).mean(axis=2), 0.0, 1.0).astype(np.float32)
    colour = np.ascontiguousarray(over_black, np.float32)
    # The depth map shows the first surface beyond the front end; only where that surface is the
    # layer's own (before its transitive end) is it the depth of the layer's content.
    own = np.isfinite(depth) & (depth < layer.transitive_end_mm)
    radius = np.where(own, coc_radius_px(plan, depth), np.nan)
    if picture is not None:
        inside = pinhole_interior(picture[1], layer, alpha)
        blend = np.clip((np.nan_to_num(radius[inside], nan=0.0) - PINHOLE_UNTIL_COC_PX)
                        / (SUPERSAMPLED_FROM_COC_PX - PINHOLE_UNTIL_COC_PX), 0.0, 1.0)[:, None]
        colour[inside] = (1.0 - blend) * picture[0][inside] + blend * colour[inside]
    return blur_by_own_coc(colour, alpha, radius)


#: Inside a digital layer's surfaces (:func:`pinhole_interior`), its colour is the pin-hole
#: render's where the pixel's COC radius is under PINHOLE_UNTIL_COC_PX, the supersampled render's
#: from SUPERSAMPLED_FROM_COC_PX on, mixed linearly in between. The reference's aperture rays
#: meet the surface within that radius of the pixel's centre: well inside a pixel they see what
#: the pin-hole render samples at the centre; by half a pixel they average about the pixel's area,
#: as the 2x render's four samples do (and the single centre sample aliases shading detail).
#: Measured on bust at 600 x 400 (in-focus MSE by COC radius, pin-hole vs supersampled colour):
#: under 0.2 px 0.8-1.3 vs 5-9, 0.2-0.3 px 6.4 vs 5.9, 0.3-0.62 px 17-33 vs 7-12. The mix
#: (0.25-0.5) against the pin-hole colour everywhere, in-focus pixels, 6 scenes at 600 x 400: bust
#: +3.97 dB, holiday +0.15, still-life +0.21, fence -0.56 (its textured crate, where the 2x
#: render's texture level differs), the others within 0.01.
PINHOLE_UNTIL_COC_PX = 0.25
SUPERSAMPLED_FROM_COC_PX = 0.5


def pinhole_interior(depth_mm: np.ndarray, layer, alpha: np.ndarray) -> np.ndarray:
    """Where a layer's colour is the pin-hole render's (H×W bool): the pin-hole view sees the
    layer's own range there (front end to back end: no dissolve), in the pixel and its 8
    neighbours (no nearer or farther layer's surface shares the pixel's area), and the layer covers
    the pixel wholly (``alpha`` 1: nothing of it transparent, hidden interiors and fills aside)."""
    import cv2

    own = ((depth_mm >= layer.front_mm) & (depth_mm < layer.back_mm)).astype(np.uint8)
    return (cv2.erode(own, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE) > 0) & (alpha >= 1.0 - 1e-5)


def coc_radius_px(plan, depth_mm: np.ndarray) -> np.ndarray:
    """|COC| radius (output px, eq 3–4: ``l(u) σ``) of each depth; NaN where no geometry."""
    with np.errstate(divide="ignore", invalid="ignore"):
        finite = np.isfinite(depth_mm) & (depth_mm > 0)
        radius = np.abs(plan.layer_of(np.where(finite, depth_mm, plan.lens.focus_mm))) * plan.output.sigma_px
    return np.where(finite, radius, np.nan).astype(np.float32)


#: Radii of the blur stack a digital layer is gathered from (output px, then linear in between).
DIGITAL_BLUR_STEP_PX = 0.5


def blur_by_own_coc(colour: np.ndarray, alpha: np.ndarray, radius_px: np.ndarray):
    """Each pixel of a layer's premultiplied pair blurred by a disc of its own radius: a stack of
    disc blurs every :data:`DIGITAL_BLUR_STEP_PX`, interpolated per pixel. Pixels without content
    (NaN radius: nothing of the layer there) take the largest radius around them, so the edge of a
    surface spreads by that surface's blur."""
    import cv2

    radius = np.asarray(radius_px, np.float32)
    known = np.isfinite(radius)
    if not known.any():
        return colour, alpha
    largest = float(np.nanmax(radius))
    reach = max(1, int(np.ceil(largest)) + 1)
    spread = cv2.dilate(np.where(known, radius, 0.0).astype(np.float32), np.ones((2 * reach + 1,) * 2, np.uint8))
    radius = np.where(known, radius, spread)
    top = int(np.ceil(largest / DIGITAL_BLUR_STEP_PX))
    if top == 0:
        return colour, alpha
    pair = np.dstack([colour, alpha[..., None]])
    position = np.clip(radius / np.float32(DIGITAL_BLUR_STEP_PX), 0.0, top)
    # The linear mix between the two levels around each pixel's position is a sum over the levels
    # weighted by hat functions (1 − |position − n|, at least 0): level by level, one blur held at
    # a time, each a multiply-add over the frame (the whole stack at once was 0.1 GB; picking each
    # level's pixels by boolean indexing took 0.22-0.32 s of a 1203 × 800 layer, this 0.07-0.08 s).
    out = pair * np.maximum(0.0, 1.0 - position)[..., None]
    for n in range(1, top + 1):
        weight = np.maximum(0.0, 1.0 - np.abs(position - np.float32(n)))
        if weight.any():
            level = cv2.filter2D(pair, -1, disc_kernel(n * DIGITAL_BLUR_STEP_PX), borderType=cv2.BORDER_REPLICATE)
            out += level * weight[..., None]
    return np.ascontiguousarray(out[..., :3]), np.ascontiguousarray(out[..., 3])


def layer_support_mask(images, backgrounds_srgb8, *, display_px_per_output_px: float, pad_px: tuple[int, int],
                       output_size: tuple[int, int], blur_px: float) -> np.ndarray:
    """Output pixels a photographed layer can reach (H×W float32, 0 or 1): where either frame of
    it (``images``, the two 8-bit frames as rendered, margin included) differs from its plain
    background, brought to the output's pixels (``display_px_per_output_px``, the margin
    ``pad_px`` in display px) and grown by the layer's blur ``blur_px`` (output px) plus 2 px."""
    import cv2

    drawn = np.zeros(images[0].shape[:2], np.uint8)
    for image, fill in zip(images, backgrounds_srgb8):
        fill = np.asarray(fill, np.uint8).reshape(3)
        drawn |= cv2.inRange(np.ascontiguousarray(image), fill, fill) == 0     # any channel off the plain fill
    k = float(display_px_per_output_px)
    h, w = drawn.shape
    small = cv2.resize(drawn.astype(np.float32), (max(1, round(w / k)), max(1, round(h / k))),
                       interpolation=cv2.INTER_AREA) > 0
    reach = int(np.ceil(abs(blur_px) * 1.1)) + 2
    if not small.any():
        grown = np.zeros(small.shape, np.uint8)
    else:
        # Grown by a disc of that radius: every pixel within ``reach`` of a drawn one (the exact
        # Euclidean distance, in time linear in the pixels; a dilation by an ellipse of a large
        # blur's radius took 0.22 s of a shot's seven layers).
        distance = cv2.distanceTransform(np.where(small, 0, 255).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        grown = (distance <= reach).astype(np.uint8)
    x0, y0 = round(pad_px[0] / k), round(pad_px[1] / k)
    width, height = output_size
    support = np.zeros((height, width), np.float32)
    crop = grown[y0:y0 + height, x0:x0 + width]
    support[:crop.shape[0], :crop.shape[1]] = crop
    return support


# --------------------------------------------------------------------------- seam fill

#: The seam fill stays this share of its reach away from silhouettes (see :func:`seam_fill_mask`);
#: on the layer-exact path (no camera, 300 × 200, σ 1.25 → 0.31 px) 0.25 and 0.5 measured alike,
#: and both +0.4 / +0.2 / +2.0 dB over none on holiday, ±0.15 dB on room-spheres.
SEAM_FILL_SOLID = 0.25


def seam_fill_mask(layer_map: np.ndarray, boundary: float, reach_px: float, *, continuity=None,
                   to_silhouette: np.ndarray | None = None) -> np.ndarray:
    """Where a layer's render repeats its front neighbour's surface (H×W bool; ``seam_fill``):
    within ``reach_px`` (image px) of a continuous surface crossing the seam between them
    (``boundary``, continuous layers, eq 4; :func:`app.optics.seams.crossing_pixels`). Only there
    does the front slice's blurred edge uncover the back slice's void; a thin object merely near
    the seam (no crossing) is left alone, so it is not drawn twice, and so is a thin slice near a
    silhouette (closer than :data:`SEAM_FILL_SOLID` × the reach). (Growing the region along the
    surface only, stopping at silhouettes, and repeating every front slice within reach measured
    the same within 0.1-0.5 dB on the bundled scenes, either way: the simple disc is kept.)

    ``continuity`` (:func:`app.optics.seams.surface_continuity`) and ``to_silhouette``
    (:func:`silhouette_distance`) of the map, where they are already made (they do not depend on
    the seam)."""
    import cv2

    from app.optics.seams import crossing_pixels

    crossing = crossing_pixels(layer_map, boundary, continuity=continuity)
    if not crossing.any():
        return crossing
    distance = cv2.distanceTransform(np.where(crossing, 0, 255).astype(np.uint8), cv2.DIST_L2, 5)
    mask = distance <= float(reach_px) + 1.0
    # Only where the front surface is solid at the scale of the blur: near a silhouette (a jump in
    # depth, or the sky) a slice is thin (fur, a light's cap), its blurred coverage stays well
    # under 1, the crack α_front α_back is small, and a copy would count the slice twice.
    if to_silhouette is None:
        to_silhouette = silhouette_distance(layer_map, continuity)
    mask &= to_silhouette > SEAM_FILL_SOLID * float(reach_px)
    return mask


def seam_maps(plan, depth_mm: np.ndarray):
    """What the seam masks of a plan need of a pin-hole depth map (mm, ``inf`` where no geometry),
    none of it depending on the seam: the continuous layer (eq 4) of each pixel (NaN where no
    geometry), its :func:`app.optics.seams.surface_continuity` and its :func:`silhouette_distance`."""
    from app.optics.seams import surface_continuity

    finite = np.isfinite(depth_mm)
    with np.errstate(invalid="ignore", divide="ignore"):
        layer_map = np.where(finite, plan.layer_of(np.where(finite, depth_mm, plan.lens.focus_mm)), np.nan)
    continuity = surface_continuity(layer_map, plan.layer_of_infinity)
    return layer_map, continuity, silhouette_distance(layer_map, continuity)


class SeamFill:
    """The seam-fill masks of one renderer's layers (``seam_fill``): the pin-hole depth at the
    renderer's image size (margin included), rendered once, turned into each layer's mask."""

    def __init__(self, renderer, plan, margin: float = 0.0):
        self.renderer, self.plan, self.margin = renderer, plan, margin
        self._layer_map = None
        self._continuity = self._to_silhouette = None     # of the layer map, for every seam

    def release(self) -> None:
        """Drop the maps (made again if another mask is asked for)."""
        self._layer_map = self._continuity = self._to_silhouette = None

    def prepare(self) -> None:
        """Make the maps every seam's mask is made from (the first mask does otherwise)."""
        if self._layer_map is None:
            # Kept: the same for every seam.
            self._layer_map, self._continuity, self._to_silhouette = seam_maps(
                self.plan, self.renderer.render_depth(margin=self.margin))

    def mask_for(self, layer) -> np.ndarray | None:
        index = self.plan.layers.index(layer)
        if index == 0:
            return None
        front = self.plan.layers[index - 1]
        self.prepare()
        boundary = front.back_boundary
        k = self.renderer.output.width_px / self.plan.output.width_px       # image px per output px
        # The front slice's edge is translucent within its blur; the copy's own edge, within this
        # layer's blur, must lie behind where the front slice is opaque again.
        reach = (abs(front.coc_px) + abs(layer.coc_px)) * k + 1.0
        mask = seam_fill_mask(self._layer_map, boundary, reach, continuity=self._continuity,
                              to_silhouette=self._to_silhouette)
        return mask if mask.any() else None


# --------------------------------------------------------------------------- surface join

def surface_join_mask(layer_map: np.ndarray, boundary: float, reach_px: float, *, continuity=None,
                      to_silhouette=None) -> np.ndarray:
    """Where the layer behind ``boundary`` (continuous layers, eq 4) continues the surface of the
    layer in front of it (H×W bool; ``surface_join``, :mod:`app.compose.surface_join`): the pixels
    reached from where a continuous surface crosses the seam (:func:`app.optics.seams.crossing_pixels`)
    within ``reach_px`` by a path that stays on continuous surface (no silhouette pixel,
    :func:`silhouette_distance`). Along the surface, not as the crow flies: an object standing on
    the floor near the crossing is not part of it, and the floor hidden behind it in the back
    layer must not be added to it. (Unlike the seam fill's copy, an addition counts nothing twice,
    so it goes right up to silhouettes.) ``continuity`` (:func:`app.optics.seams.surface_continuity`)
    and ``to_silhouette`` (:func:`silhouette_distance`) of the map, where they are already made."""
    import cv2

    from app.optics.seams import crossing_pixels

    if to_silhouette is None:
        to_silhouette = silhouette_distance(layer_map, continuity)
    allowed = (to_silhouette > 0.0).astype(np.uint8)
    region = (crossing_pixels(layer_map, boundary, continuity=continuity) & (allowed > 0)).astype(np.uint8)
    if not region.any():
        return region.astype(bool)
    # Geodesic dilation, alternating the 4- and the 8-neighbourhood (an octagon, within 8 % of a
    # disc), one pixel a step.
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    square = np.ones((3, 3), np.uint8)
    for step in range(int(np.ceil(reach_px)) + 1):
        grown = cv2.dilate(region, cross if step % 2 == 0 else square) & allowed
        if np.array_equal(grown, region):
            break
        region = grown
    return region.astype(bool)


class SurfaceJoinMasks:
    """The surface-join masks of a plan's layers at the output's pixels (``surface_join``), from
    the pin-hole depth map at that size (mm, ``inf`` where no geometry)."""

    def __init__(self, plan, depth_mm: np.ndarray, pad_px: tuple[int, int] = (0, 0)):
        # ``depth_mm`` may have a margin of ``pad_px`` (x, y) on each side: a surface that crosses
        # a seam just outside the picture joins its slices inside it too.
        self.plan, self.pad_px = plan, (int(pad_px[0]), int(pad_px[1]))
        self.layer_map, self.continuity, self.to_silhouette = seam_maps(plan, depth_mm)

    def mask_for(self, layer) -> tuple[np.ndarray, np.ndarray] | None:
        """(H×W float32, 1 where ``layer`` continues the surface of the layer in front; H×W float32,
        the least share of the blur disc that surface covers there), or None: the arguments of
        :meth:`app.compose.surface_join.SurfaceJoin.before`."""
        index = self.plan.layers.index(layer)
        if index == 0:
            return None
        front = self.plan.layers[index - 1]
        boundary = front.back_boundary
        # The front slice's blurred edge reaches its COC beyond the crossing, the back slice's its
        # own: a pixel within either sees both slices.
        reach = abs(front.coc_px) + abs(layer.coc_px) + 1.0
        mask = surface_join_mask(self.layer_map, boundary, reach, continuity=self.continuity,
                                 to_silhouette=self.to_silhouette)
        # The share of a disc of the larger blur that lies on the surface's side of its nearest
        # silhouette (a half-plane; the edge lies half a pixel beyond the silhouette pixel, which
        # is the last pixel of the surface): 1 a radius away. Measured on the layer-exact path
        # (room-spheres, 300 × 200, σ/4, before the punched fill): the edge at the silhouette
        # pixel itself 39.88 dB, half a pixel beyond 40.21, two pixels beyond 36.64 (a crack
        # closed where the surface really ends).
        radius = max(abs(front.coc_px), abs(layer.coc_px), 0.5)
        t = np.clip((self.to_silhouette + 0.5) / radius, 0.0, 1.0)
        solid = np.where(mask, 0.5 + (t * np.sqrt(1.0 - t * t) + np.arcsin(t)) / np.pi, 0.0).astype(np.float32)
        px, py = self.pad_px
        h, w = self.layer_map.shape
        mask, solid = mask[py:h - py, px:w - px], solid[py:h - py, px:w - px]
        if not mask.any():
            return None
        return mask.astype(np.float32), solid
