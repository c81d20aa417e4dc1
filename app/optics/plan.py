"""The layer plan: which discrete layers a scene needs, their depth ranges (eq 4–6), and for
each the physical focus and photo scale that make its blur on this rig (eq 7–18).

Discrete layer ``l`` (0 in focus) covers continuous layers ``[l - 0.5, l + 0.5)``; its
transitive (dissolve) range is ``[l + 0.5, l + 0.5 + ldot)``. No layer lies beyond the layer of
infinity ``l(inf)``; the farthest layer's back end is infinity (it takes whatever lies behind it,
the scene's background included) and it has no transitive range.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from app.errors import InvalidParameterError
from app.optics import units
from app.optics.lens import OutputFormat, Rig, VirtualLens
from app.optics.physical import FocusSolution, physical_focus_for_screen_blur, standard_setting_mm
from app.optics.thin_lens import distance_of_layer_mm, layer_of_distance, layer_of_infinity

# First zero of a disc's transfer function 2 J1(x) / x is at x = 3.8317: a disc blur of radius
# 0.6098 p removes the fundamental of a pixel grid of pitch p (and damps its harmonics below the
# jinc's first side lobe, -17.6 dB). That is the least defocus that removes the moire between
# screen pixels and sensor pixels.
ANTIMOIRE_RADIUS_IN_PITCHES = 3.8317059702 / (2.0 * math.pi)


# Share of the camera's view of the screen a picture may use: the rest absorbs the camera's
# misalignment and the magnification change of refocusing (eq 17, a few per cent).
CAMERA_VIEW_FILL = 0.9


def fit_screen_px_per_output_px(rig: Rig, output: OutputFormat, margin_output_px: float) -> float:
    """Display pixels per output pixel such that the picture and its margin fill the part of the
    screen the camera sees at the standard focus (and fit on the screen)."""
    u_s, v_s = standard_setting_mm(focal_mm=rig.lens_focal_mm, sensor_to_screen_mm=rig.sensor_to_screen_mm)
    magnification = v_s / u_s
    visible_w = min(rig.sensor_width_mm / (magnification * rig.screen_pitch_mm), rig.screen_width_px)
    visible_h = min(rig.sensor_height_mm / (magnification * rig.screen_pitch_mm), rig.screen_height_px)
    return CAMERA_VIEW_FILL * min(visible_w / (output.width_px + 2 * margin_output_px),
                                  visible_h / (output.height_px + 2 * margin_output_px))


def margin_output_px(max_coc_px: float) -> int:
    """Output pixels of scene to render beyond each edge, so the largest blur reaching into the
    picture from outside is photographed (EQUATIONS.md §2: the real lens sees more than a pin-hole)."""
    return int(math.ceil(max_coc_px)) + 2


def antimoire_screen_blur_mm(rig: Rig) -> float:
    """The blur radius, in the screen plane, given to a layer that would otherwise be shot in
    exact focus (EQUATIONS.md §2: an exactly focused photo of a screen shows moire)."""
    return ANTIMOIRE_RADIUS_IN_PITCHES * rig.screen_pitch_mm


@dataclass(frozen=True)
class Layer:
    """One discrete layer. Distances in mm from the virtual lens (``inf`` allowed)."""

    index: int
    front_mm: float
    centre_mm: float
    back_mm: float
    transitive_end_mm: float
    coc_px: float                 # signed virtual COC it is photographed at (its centre's or its content's), output px
    screen_blur_mm: float         # signed blur the rig must make, in the screen plane
    focus: FocusSolution
    # The boundary behind this layer and the dissolve behind it, in continuous layers (eq 4):
    # ``index + 0.5`` and the output's ldot (eq 6), unless scene-aware seams moved them
    # (app.optics.seams); ``seam_reason`` says why.
    back_layer: float | None = None
    dissolve_layers: float | None = None
    seam_reason: str = ""
    digital: bool = False         # composited from the renderer, not photographed (|COC| under a pixel)
    centre_coc_px: float | None = None   # its centre's COC where coc_px is its content's (plan_layers' content_weights)

    @property
    def centre_coc(self) -> float:
        """The signed COC at the layer's centre (output px), whichever COC it is photographed at."""
        return self.coc_px if self.centre_coc_px is None else self.centre_coc_px

    @property
    def feasible(self) -> bool:
        return self.focus.feasible

    @property
    def back_boundary(self) -> float:
        """The boundary behind this layer, in continuous layers (eq 6's ``index + 0.5`` unless
        scene-aware seams moved it)."""
        return self.index + 0.5 if self.back_layer is None else self.back_layer

    def to_json(self) -> dict:
        def metres(value_mm: float):
            return None if math.isinf(value_mm) else value_mm / 1000.0

        f = self.focus
        return {
            "index": self.index,
            "front_m": metres(self.front_mm),
            "centre_m": metres(self.centre_mm),
            "back_m": metres(self.back_mm),
            "transitive_end_m": metres(self.transitive_end_mm),
            "coc_px": self.coc_px,
            "screen_blur_mm": self.screen_blur_mm,
            "physical_focus_m": None if f.focus_mm is None else f.focus_mm / 1000.0,
            "physical_focus_from_sensor_m": None if f.focus_from_sensor_mm is None else f.focus_from_sensor_mm / 1000.0,
            "scale": f.scale,
            "feasible": f.feasible,
            "reason": f.reason or None,
            "back_layer": self.back_layer,
            "dissolve_layers": self.dissolve_layers,
            "seam": self.seam_reason or None,
            "digital": self.digital,
            "centre_coc_px": self.centre_coc_px,
        }


@dataclass(frozen=True)
class LayerPlan:
    """Layers front-most first, with everything they were planned from."""

    lens: VirtualLens
    output: OutputFormat
    rig: Rig
    near_mm: float
    far_mm: float
    layer_of_infinity: float
    sigma_mm: float
    layers: tuple[Layer, ...] = field(default_factory=tuple)

    @property
    def feasible(self) -> bool:
        return all(layer.feasible for layer in self.layers)

    def infeasible_reasons(self) -> list[str]:
        return [f"layer {layer.index}: {layer.focus.reason}" for layer in self.layers if not layer.feasible]

    def layer_of(self, distance_mm) -> np.ndarray:
        """Eq 4 for this plan's virtual camera (continuous layer of each distance)."""
        return layer_of_distance(distance_mm, focal_mm=self.lens.focal_mm, aperture_mm=self.lens.aperture_mm,
                                 focus_mm=self.lens.focus_mm, sigma_mm=self.sigma_mm)

    def to_json(self) -> dict:
        return {
            "lens": self.lens.to_dict(),
            "output": self.output.to_dict(),
            "rig": self.rig.to_dict(),
            "near_m": self.near_mm / 1000.0,
            "far_m": None if math.isinf(self.far_mm) else self.far_mm / 1000.0,
            "layer_of_infinity": self.layer_of_infinity,
            "feasible": self.feasible,
            "layers": [layer.to_json() for layer in self.layers],
        }


def plan_layers(lens: VirtualLens, output: OutputFormat, rig: Rig, *, near_m: float, far_m: float = math.inf,
                antimoire: bool = True, depth_mm: np.ndarray | None = None, seam_tolerance_layers: float = 0.25,
                seam_dissolve: bool = True, seam_dissolve_wide_only: bool = True, digital_coc_px: float = 0.0,
                content_weights: np.ndarray | None = None, joined: bool = False) -> LayerPlan:
    """Plan the layers a scene spanning ``near_m`` to ``far_m`` (``inf`` for an open background) needs.

    A rig with ``screen_px_per_output_px == 0`` gets it fitted to this picture; the plan's ``rig``
    carries the value used.

    ``antimoire`` gives any layer whose blur would be smaller than
    :func:`antimoire_screen_blur_mm` that blur instead (the in-focus layer, usually).

    ``depth_mm``, the scene's pin-hole axial depth map, makes the seams scene-aware
    (:func:`app.optics.seams.choose_seams`, within ``seam_tolerance_layers``; ``seam_dissolve``:
    eq 6's dissolve where a surface crosses a seam everywhere, else a clean cut there too;
    ``seam_dissolve_wide_only``: that dissolve only where the crossing surface is mostly wide;
    ``joined``: the slices of crossing surfaces are added in the blend, every crossed seam a clean
    cut, and the plan says so); without it the seams are eq 6's. Layers whose centre COC radius is under ``digital_coc_px`` are marked
    ``digital`` (composited from the renderer instead of photographed).

    ``content_weights`` (with ``depth_mm``, the same size: the pin-hole image's light per pixel,
    :func:`content_weights`): each photographed layer is photographed at the weighted median COC
    of the pixels the pin-hole view shows in its range, not at its centre's. A layer holding one
    surface (a wall with lights on it) then gets that surface's own blur instead of one up to half
    a layer off, which showed as rings on the bokeh discs of bright lights; the weights make the
    median the blur of the light the picture's error is made of. The centre's COC is kept in
    ``centre_coc_px``; the digital decision stays the centre's.
    """
    try:
        near_mm, far_mm = float(near_m) * 1000.0, float(far_m) * 1000.0
    except (TypeError, ValueError) as e:
        raise InvalidParameterError(f"near_m and far_m must be numbers, got {near_m!r}, {far_m!r}") from e
    if math.isnan(near_mm) or math.isnan(far_mm):
        raise InvalidParameterError(f"near_m and far_m must not be NaN, got {near_m!r}, {far_m!r}")
    if not near_mm > lens.focal_mm:
        raise InvalidParameterError(
            f"near_m {near_m:g} m is inside the virtual lens's focal length {lens.focal_mm:g} mm: "
            "nothing there has a real image")
    if math.isinf(near_mm):
        raise InvalidParameterError("near_m must be finite")
    if not far_mm >= near_mm:
        raise InvalidParameterError(f"far_m {far_m:g} m is nearer than near_m {near_m:g} m")

    sigma_mm = units.virtual_mm_from_output_px(output.sigma_px, lens, output)
    optics = dict(focal_mm=lens.focal_mm, aperture_mm=lens.aperture_mm, focus_mm=lens.focus_mm, sigma_mm=sigma_mm)
    l_inf = layer_of_infinity(**optics)
    l_near = float(layer_of_distance(near_mm, **optics))
    l_far = l_inf if math.isinf(far_mm) else float(layer_of_distance(far_mm, **optics))
    first, last = math.floor(l_near + 0.5), math.floor(l_far + 0.5)
    if last - first + 1 > 256:
        raise InvalidParameterError(
            f"the plan would need {last - first + 1} layers (more than 256): raise sigma_px or narrow the depth range")

    indices = range(first, last + 1)
    # The farthest layer's centre can lie beyond infinity (index > l_inf): its content then sits
    # between its front end and infinity, so its blur is that of infinity.
    cocs_px = {index: min(float(index), l_inf) * output.sigma_px for index in indices}
    if rig.screen_px_per_output_px == 0:
        # The margin by the centres' COCs (a content's is at most half a layer more, within the
        # margin's two spare pixels at the paper's σ): the display's layout, and with it the
        # sharpness of the in-focus layer, does not move with a scene's content.
        k = fit_screen_px_per_output_px(rig, output, margin_output_px(max(abs(c) for c in cocs_px.values())))
        rig = dataclasses.replace(rig, screen_px_per_output_px=k)
    antimoire_mm = antimoire_screen_blur_mm(rig) if antimoire else 0.0
    seams, layer_map = {}, None
    if depth_mm is not None:
        from app.optics.seams import choose_seams

        depth = np.asarray(depth_mm, np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            layer_map = np.where(depth > 0, layer_of_distance(np.where(depth > 0, depth, 1.0), **optics), np.nan)
        seams = {s.index: s for s in choose_seams(layer_map, list(indices), ldot=output.ldot,
                                                  tolerance=seam_tolerance_layers, layer_of_infinity=l_inf,
                                                  dissolve=seam_dissolve, joined=joined,
                                                  wide_only_sigma_px=output.sigma_px if seam_dissolve_wide_only else None)}
    # Each layer's range in continuous layers: eq 4's boundaries, or the scene-aware seams.
    ranges = {}
    for index in indices:
        before, seam = seams.get(index - 1), seams.get(index)
        ranges[index] = (before.position if before else index - 0.5, seam.position if seam else index + 0.5)
    photographed_cocs = dict(cocs_px)
    if content_weights is not None and layer_map is not None:
        weights = np.asarray(content_weights, np.float64)
        if weights.shape != layer_map.shape:
            raise InvalidParameterError(
                f"content_weights {weights.shape} and the depth map {layer_map.shape} differ in size")
        for index in indices:
            if abs(cocs_px[index]) < digital_coc_px:
                continue
            front_l, back_l = ranges[index]
            inside = (layer_map >= front_l) & ((layer_map < back_l) | (index == last))
            median = _weighted_median(layer_map[inside], weights[inside])
            if median is not None:
                photographed_cocs[index] = min(median, l_inf) * output.sigma_px
    layers = []
    for index in indices:
        seam = seams.get(index)
        front_l, back_l = ranges[index]
        dissolve = seam.dissolve if seam else output.ldot
        front, centre, back, transitive_end = (
            float(distance_of_layer_mm(value, **optics)) for value in (front_l, index, back_l, back_l + dissolve))
        if index == last:
            # The farthest layer takes everything behind it, the background at infinity included
            # (the scene's clear colour is a surface at infinity, drawn in this layer only).
            back = transitive_end = math.inf
        coc_px = photographed_cocs[index]
        blur_mm = float(units.screen_mm_from_output_px(coc_px, rig))
        if abs(blur_mm) < antimoire_mm:
            blur_mm = antimoire_mm if blur_mm >= 0 else -antimoire_mm
        layers.append(Layer(index=index, front_mm=front, centre_mm=centre, back_mm=back,
                            transitive_end_mm=transitive_end, coc_px=coc_px, screen_blur_mm=blur_mm,
                            focus=physical_focus_for_screen_blur(blur_mm, rig),
                            back_layer=None if index == last else back_l,
                            dissolve_layers=None if index == last else dissolve,
                            seam_reason="" if index == last else (seam.reason if seam else "eq 6 (l + 0.5, dissolve l̇)"),
                            digital=abs(cocs_px[index]) < digital_coc_px,
                            centre_coc_px=cocs_px[index] if coc_px != cocs_px[index] else None))
    return LayerPlan(lens=lens, output=output, rig=rig, near_mm=near_mm, far_mm=far_mm, layer_of_infinity=l_inf,
                     sigma_mm=sigma_mm, layers=tuple(layers))


def content_weights(pinhole_linear: np.ndarray) -> np.ndarray:
    """:func:`plan_layers`' ``content_weights`` from the pin-hole image (linear, H×W×3): each
    pixel's light (the mean of its channels). A blur that is off puts an error into the picture in
    proportion to the content's light: bright lights and lit walls decide the median, not the dark
    street around them (night-street's far layer: the plain median sat on its dark near end, and
    its bright far windows were blurred too little). Light squared and cubed measured a little
    worse (issue-12 note)."""
    return np.asarray(pinhole_linear, np.float64).mean(axis=2)


def _weighted_median(values: np.ndarray, weights: np.ndarray) -> float | None:
    """The weighted median of ``values`` (the plain one where the weights sum to 0; None where
    there are no values)."""
    if values.size == 0:
        return None
    order = np.argsort(values, kind="stable")
    cumulative = np.cumsum(weights[order])
    if not cumulative[-1] > 0:
        return float(np.median(values))
    return float(values[order][np.searchsorted(cumulative, 0.5 * cumulative[-1])])

