"""What the focus screen shows and decides, without Qt: the pin-hole preview, tap-to-focus, the
approximate blur preview and the feasibility check.

- The preview is the scene's pin-hole image and axial depth map (:meth:`LayerRenderer.render_pinhole`)
  at a small size (:data:`PREVIEW_WIDTH_PX` wide, the output's aspect ratio), rendered in the
  preview worker's own headless GL context.
- A tap at ``(x, y)`` (fractions of the image's width and height, top-left origin) focuses on the
  median finite depth in a disc of :data:`TAP_RADIUS_FRACTION` of the image width around it: a
  fingertip covers several preview pixels and an edge between near and far should not flip the
  focus by a pixel's difference. A tap on the open background (no finite depth there) focuses
  on the farthest visible surface.
- The blur preview is an image-space bokeh of the pin-hole preview at the chosen focus, at the
  preview size: the COC is computed for that size (eq 3 in output pixels scales with the width),
  so it looks like the picture scaled down. It keeps the pin-hole image of the first focus (focus
  breathing, a few per cent, is ignored): approximate by design, it shows the visitor *what* will
  be sharp. It is the layered gather :func:`app.render.peers.gather_bokeh` with ``seamless``:
  the plain gather (the preview until issue 12) cuts a curved surface that spans several radius
  nodes (a sphere near focus) into rings blurred by different discs, whose blurred coverages do
  not add up to one at each seam, and the disoccluded background behind shows through as light
  contour rings; ``seamless`` splits pixels between neighbouring nodes and lets a surface's
  slices occlude by their summed coverage. ``[fidelity] seamless_preview = false`` brings the
  plain gather back for comparison (``make bench`` section "Focus preview" measures the plain
  and the seamless gather and the scatter). The gather, not the scatter, because only it
  estimates what lies behind a blurred foreground (a fence over a sharp subject).
- Feasibility: the layer plan (:func:`app.optics.plan.plan_layers`) for the real output size over
  the depth range visible in the preview says whether the rig can make the look at that focus.

Units: depths in millimetres (as the renderer gives them), focus distances in metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.errors import InvalidParameterError
from app.optics.lens import OutputFormat, Rig, VirtualLens

PREVIEW_WIDTH_PX = 480
TAP_RADIUS_FRACTION = 0.02
# The nearest a tap may focus: a little beyond the virtual lens's focal length (nothing nearer
# has a real image); scenes are far beyond it in practice.
_MIN_FOCUS_OVER_FOCAL = 1.05


def preview_format(output: OutputFormat, width_px: int = PREVIEW_WIDTH_PX) -> OutputFormat:
    """The output format scaled to ``width_px`` wide (same aspect ratio, σ and l̇ scaled alike)."""
    width = min(width_px, output.width_px)
    scale = width / output.width_px
    height = max(1, round(output.height_px * scale))
    return OutputFormat(width_px=width, height_px=height, sigma_px=output.sigma_px * scale, ldot=output.ldot)


def _check_depth(depth_mm) -> np.ndarray:
    depth = np.asarray(depth_mm)
    if depth.ndim != 2 or depth.size == 0:
        raise InvalidParameterError(f"depth map must be a non-empty H×W array, got shape {depth.shape}")
    return depth


def visible_depth_range_m(depth_mm) -> tuple[float, float]:
    """(nearest, farthest) visible depth in metres; farthest is ``inf`` where the background shows."""
    depth = _check_depth(depth_mm)
    finite = depth[np.isfinite(depth)]
    if finite.size == 0:
        raise InvalidParameterError("the preview shows no geometry (every depth is infinite)")
    far = math.inf if finite.size < depth.size else float(finite.max()) / 1000.0
    return float(finite.min()) / 1000.0, far


def focus_from_tap_m(depth_mm, x_fraction: float, y_fraction: float, *,
                     radius_fraction: float = TAP_RADIUS_FRACTION) -> float:
    """The focus distance (m) a tap at ``(x_fraction, y_fraction)`` of the image asks for."""
    depth = _check_depth(depth_mm)
    if not (0.0 <= x_fraction <= 1.0 and 0.0 <= y_fraction <= 1.0):
        raise InvalidParameterError(f"tap at ({x_fraction:.3f}, {y_fraction:.3f}) is outside the picture")
    height, width = depth.shape
    cx = min(width - 1, int(x_fraction * width))
    cy = min(height - 1, int(y_fraction * height))
    radius = max(1.0, radius_fraction * width)
    r = int(math.ceil(radius))
    y0, y1, x0, x1 = max(0, cy - r), min(height, cy + r + 1), max(0, cx - r), min(width, cx + r + 1)
    ys, xs = np.mgrid[y0:y1, x0:x1]
    window = depth[y0:y1, x0:x1][(ys - cy) ** 2 + (xs - cx) ** 2 <= radius * radius]
    finite = window[np.isfinite(window)]
    # Most of the disc on the background: the visitor pointed at the far distance.
    if finite.size * 2 < window.size:
        finite_all = depth[np.isfinite(depth)]
        if finite_all.size == 0:
            raise InvalidParameterError("the preview shows no geometry to focus on")
        return float(finite_all.max()) / 1000.0
    return float(np.median(finite)) / 1000.0


def lens_with_focus(lens: VirtualLens, focus_m: float) -> VirtualLens:
    """``lens`` focused at ``focus_m``, kept beyond the focal length."""
    focus_m = max(float(focus_m), lens.focal_mm * _MIN_FOCUS_OVER_FOCAL / 1000.0)
    return VirtualLens(lens.focal_mm, lens.f_number, focus_m, lens.sensor_width_mm)


@dataclass(frozen=True)
class Feasibility:
    feasible: bool
    layer_count: int
    reasons: tuple[str, ...] = ()


def check_feasible(lens: VirtualLens, output: OutputFormat, rig: Rig, depth_range_m: tuple[float, float]
                   ) -> Feasibility:
    """Whether the rig can make this look at this focus over the preview's depth range."""
    from app.optics.plan import plan_layers

    near, far = depth_range_m
    near = max(near, lens.focal_mm * _MIN_FOCUS_OVER_FOCAL / 1000.0)
    plan = plan_layers(lens, output, rig, near_m=near, far_m=max(far, near))
    return Feasibility(plan.feasible, len(plan.layers), tuple(plan.infeasible_reasons()))


def blur_preview_srgb8(pinhole_linear: np.ndarray, depth_mm: np.ndarray, lens: VirtualLens,
                       preview: OutputFormat, *, seamless: bool = True) -> np.ndarray:
    """The approximate picture at ``lens``'s focus, sRGB 8-bit: a layered gather of the pin-hole
    preview, ``seamless`` unless asked otherwise (see the module docstring)."""
    from app.colour import linear_to_srgb8
    from app.render.peers import gather_bokeh

    # At the preview's size COCs stay far below the gather's limit (160 px) for every bundled look;
    # beyond it gather_bokeh raises InvalidParameterError and the worker shows the pin-hole image.
    return linear_to_srgb8(gather_bokeh(pinhole_linear, depth_mm, lens, preview, seamless=seamless))


class PreviewRenderer:
    """Pin-hole previews of scenes, on the thread that creates it (it owns a headless GL context)."""

    def __init__(self):
        from app.render.gl import create_headless_context

        self._ctx = create_headless_context()

    def render(self, scene, lens: VirtualLens, preview: OutputFormat) -> tuple[np.ndarray, np.ndarray]:
        """(pin-hole image, linear float32 H×W×3; axial depth, mm float32 H×W)."""
        from app.render.layers import LayerRenderer

        with LayerRenderer(self._ctx, scene, preview, lens, msaa=4) as renderer:
            rgb, depth = renderer.render_pinhole()
        return rgb, depth

    def close(self) -> None:
        if self._ctx is not None:
            self._ctx.release()
            self._ctx = None
