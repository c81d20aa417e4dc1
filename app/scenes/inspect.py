"""What the operator sees of a scene file before it reaches a visitor: the validation result in
one line, its size against the scene budget, its depth range and a suggested focus, and a
thumbnail rendered by the product's own renderer.

Depths are axial distances from the virtual camera in metres (:mod:`app.render.layers`). The
suggested focus is ``extras.focus_m`` when the file has one; otherwise the median depth of the
geometry seen in the middle fifth of the picture (what a photographer would focus on first),
or of everything seen when the middle shows only sky.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.errors import BokehBoothError, SceneError

THUMBNAIL_SIZE = (320, 213)
# The look the thumbnail and the depth range are made with (the bundled looks' classic 50 mm).
INSPECTION_FOCAL_MM, INSPECTION_F_NUMBER, INSPECTION_SENSOR_MM = 50.0, 1.8, 23.7
DEPTH_SIZE = (240, 160)


@dataclass(frozen=True)
class SceneReport:
    """The inspection of one file. ``ok`` false: ``message`` says in one line why it is refused."""

    path: Path
    ok: bool
    message: str
    display_name: str = ""
    file_bytes: int = 0
    triangles: int = 0
    draw_calls: int = 0                        # one per material in use (the renderer batches by material)
    textures: int = 0
    lights: int = 0
    near_m: float | None = None
    far_m: float | None = None                 # inf: the background at infinity shows
    focus_m: float | None = None
    focus_from_file: bool = False
    camera_from_file: bool = True
    thumbnail_png: bytes = field(default=b"", repr=False)

    def summary(self) -> str:
        """One line for a list: the verdict, the size, the depth range and the focus."""
        if not self.ok:
            return f"refused: {self.message}"
        far = "infinity" if self.far_m is not None and math.isinf(self.far_m) else f"{self.far_m:.1f} m"
        focus = f"focus {self.focus_m:.2f} m ({'from the file' if self.focus_from_file else 'suggested'})"
        camera = "" if self.camera_from_file else ", camera framed automatically"
        return (f"ok: {self.triangles} triangles, {self.draw_calls} draw calls, {self.textures} textures, "
                f"{self.file_bytes / 1e6:.1f} MB; depth {self.near_m:.2f} m to {far}; {focus}{camera}")


def suggested_focus_m(depth_mm: np.ndarray) -> float:
    """The median finite depth (m) in the middle fifth of a depth map, else of all of it."""
    h, w = depth_mm.shape
    middle = depth_mm[2 * h // 5: 3 * h // 5 + 1, 2 * w // 5: 3 * w // 5 + 1]
    for region in (middle, depth_mm):
        finite = region[np.isfinite(region)]
        if finite.size:
            return float(np.median(finite)) / 1000.0
    raise SceneError("no geometry is visible from the scene's camera")


def inspect_scene(path: Path | str, *, ctx=None) -> SceneReport:
    """Load, check and preview a scene file; never raises for a bad file (the report says why).

    ``ctx`` is a GL context owned by the calling thread (default: a fresh headless one, released).
    """
    from PIL import Image

    from app.colour import linear_to_srgb8
    from app.optics import OutputFormat, VirtualLens
    from app.render.gl import create_headless_context
    from app.render.layers import LayerRenderer
    from app.render.scene import load_scene

    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as e:
        return SceneReport(path, False, f"{path.name} cannot be read: {e.strerror or e}")
    try:
        scene = load_scene(path)
    except BokehBoothError as e:
        return SceneReport(path, False, _without_file_name(str(e), path), file_bytes=size)
    textures = {id(t.rgba8) for p in scene.parts for t in p.material.textures().values() if t is not None}
    own = ctx is None
    try:
        ctx = ctx or create_headless_context()
        try:
            probe = VirtualLens(INSPECTION_FOCAL_MM, INSPECTION_F_NUMBER, scene.focus_m or 2.0, INSPECTION_SENSOR_MM)
            with LayerRenderer(ctx, scene, OutputFormat(*DEPTH_SIZE), probe, msaa=0) as r:
                depth = r.render_depth()
            focus_m = scene.focus_m or suggested_focus_m(depth)
            lens = VirtualLens(INSPECTION_FOCAL_MM, INSPECTION_F_NUMBER, max(focus_m, 0.2), INSPECTION_SENSOR_MM)
            with LayerRenderer(ctx, scene, OutputFormat(*THUMBNAIL_SIZE), lens) as r:
                rgb, _ = r.render_pinhole(depth=False)
        finally:
            if own and ctx is not None:
                ctx.release()
    except BokehBoothError as e:
        return SceneReport(path, False, _without_file_name(str(e), path), file_bytes=size)
    finite = depth[np.isfinite(depth)]
    if finite.size == 0:
        return SceneReport(path, False, f"{path.name}: no geometry is visible from the scene's camera", file_bytes=size)
    buf = io.BytesIO()
    Image.fromarray(linear_to_srgb8(rgb)).save(buf, format="PNG")
    return SceneReport(
        path, True, "ok", display_name=scene.display_name, file_bytes=size, triangles=scene.triangle_count,
        draw_calls=len({id(p.material) for p in scene.parts}), textures=len(textures), lights=len(scene.lights),
        near_m=float(finite.min()) / 1000.0, far_m=math.inf if finite.size < depth.size else float(finite.max()) / 1000.0,
        focus_m=float(focus_m), focus_from_file=scene.focus_m is not None, camera_from_file=scene.camera_from_file,
        thumbnail_png=buf.getvalue())


def _without_file_name(message: str, path: Path) -> str:
    """The loader's message without its leading ``<file name>: `` (the report is shown beside the name)."""
    prefix = f"{path.name}: "
    return message[len(prefix):] if message.startswith(prefix) else message
