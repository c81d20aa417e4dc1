"""The focus screen's blur preview (issue 12, item 3: "the focus preview shows rings too").

Per bundled scene × look, at the preview's size (:func:`app.ui.focus_preview.preview_format`,
480 px wide): the pin-hole preview blurred by the plain layered gather (the preview until issue
12), by the seamless gather (the default now) and by the depth-sorted scatter, against a
converged thin-lens reference of the same size. Columns:

- PSNR (sRGB 8-bit) over the whole preview;
- PSNR over *smooth* pixels: where the reference's luminance gradient is under
  ``SMOOTH_GRADIENT`` codes per pixel, away from occlusion boundaries. Contour rings are errors
  exactly there (shading that should be smooth);
- ring pixels: the share of smooth pixels more than ``RING_CODES`` codes off the reference;
- the time of one preview, and its ratio to the plain gather's (same run).

``python -m tests.bench --only preview`` runs it alone (``--quick``: one look, three scenes).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import cv2
import numpy as np

from app.optics.lens import OutputFormat
from app.render.scene import bundled_scene_names, load_scene
from app.colour import linear_to_srgb8
from app.render.peers import scatter_bokeh
from app.ui.focus_preview import blur_preview_srgb8, preview_format
from tests.bench.quality_tools import LOOKS, ReferenceCache, converged_reference, look_lens, occlusion_boundary_mask, psnr_db, srgb8

SMOOTH_GRADIENT = 2.0    # codes per pixel (Sobel on luminance, divided by its gain 8)
RING_CODES = 6
CONVERGED_DB = 45.0
OUTPUT = OutputFormat(1203, 800, sigma_px=5.0)   # the product's picture; the preview is its 480-px copy


def smooth_mask(reference8: np.ndarray, depth_mm: np.ndarray, lens, preview: OutputFormat) -> np.ndarray:
    luminance = cv2.cvtColor(reference8, cv2.COLOR_RGB2GRAY).astype(np.float32)
    gradient = np.hypot(cv2.Sobel(luminance, cv2.CV_32F, 1, 0), cv2.Sobel(luminance, cv2.CV_32F, 0, 1)) / 8.0
    return (gradient < SMOOTH_GRADIENT) & ~occlusion_boundary_mask(depth_mm, lens, preview)


def run(bench) -> None:
    from app.render.gl import create_headless_context
    from app.render.layers import LayerRenderer

    ctx = create_headless_context()
    cache = ReferenceCache(ctx, Path(os.environ.get("BENCH_REFERENCE_CACHE", bench.out_dir / "cache")))
    preview = preview_format(OUTPUT)
    scenes = ["fence", "holiday", "room-spheres"] if bench.quick else bundled_scene_names()
    looks = LOOKS[:1] if bench.quick else LOOKS
    methods = {
        "gather": lambda p, d, lens: blur_preview_srgb8(p, d, lens, preview, seamless=False),
        "seamless": lambda p, d, lens: blur_preview_srgb8(p, d, lens, preview),
        "scatter": lambda p, d, lens: linear_to_srgb8(scatter_bokeh(p, d, lens, preview)),
    }
    bench.section(f"Focus preview (issue 12): plain gather, seamless gather (default), scatter, {preview.width_px} × {preview.height_px}, "
                  f"load {os.getloadavg()[0]:.1f}")
    rows = []
    totals: dict[str, list] = {method: [] for method in methods}
    for name in scenes:
        scene = load_scene(name)
        for look in looks:
            lens = look_lens(look, scene.focus_m)
            with LayerRenderer(ctx, scene, preview, lens, msaa=4) as renderer:
                pinhole, depth = renderer.render_pinhole()
            reference = converged_reference(cache, name, scene, lens, preview, first=32, cap=512,
                                            threshold_db=CONVERGED_DB)
            reference8 = srgb8(reference.image)
            smooth = smooth_mask(reference8, depth, lens, preview)
            row = [name, look[0], reference.samples, f"{100 * smooth.mean():.0f} %"]
            seconds = {}
            for method, make in methods.items():
                started = time.perf_counter()
                image8 = make(pinhole, depth, lens)
                seconds[method] = time.perf_counter() - started
                off = np.abs(image8.astype(np.int16) - reference8.astype(np.int16)).max(axis=2)
                rings = float((off[smooth] > RING_CODES).mean()) if smooth.any() else 0.0
                overall, in_smooth = psnr_db(image8, reference8), psnr_db(image8, reference8, smooth)
                totals[method].append((overall, in_smooth, rings))
                row += [f"{overall:.2f}", f"{in_smooth:.2f}", f"{100 * rings:.2f} %"]
            row += [f"{seconds['gather']:.2f}"] + [f"{seconds[m] / seconds['gather']:.2f}" for m in methods if m != "gather"]
            rows.append(row)
    header = ["scene", "look", "ref samples", "smooth px"]
    for method in methods:
        header += [f"{method} dB", f"{method} smooth dB", f"{method} ring px"]
    header += ["gather s"] + [f"{m}/gather time" for m in methods if m != "gather"]
    bench.table(header, rows)
    for method, values in totals.items():
        worst = min(v[1] for v in values)
        bench.text(f"{method}: mean {np.mean([v[0] for v in values]):.2f} dB overall, smooth areas mean "
                   f"{np.mean([v[1] for v in values]):.2f} dB (worst {worst:.2f}), ring pixels mean "
                   f"{100 * np.mean([v[2] for v in values]):.2f} %")
    ctx.release()
