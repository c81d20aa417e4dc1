"""What each extra layer adds, on the layer-exact path (issue 12, σ halving): no camera, no
matting; the renderer's exact layers (premultiplied pair from eq 6 over black and white, with the
picture's margin), each blurred by a disc of its centre COC and blended front to back (eq 22),
against the converged thin-lens reference, at σ, σ/2, σ/4 (the paper's 5 px at 1203 px scaled
to the size), PSNR overall / occlusion boundaries / in focus:

- ``paper``: eq 6 layers as they were (``hide_interiors`` and ``seam_fill`` off);
- ``hide``: ``hide_interiors`` on;
- ``hide+fill``: both on (the defaults at the paper's σ);
- ``hide+join``: ``hide_interiors`` and ``surface_join`` (by default only where σ is at most half
  the paper's, ``surface_join_below_sigma_px``; here at every σ): crossed seams clean cuts,
  the front slice punched out of the back layer, the slices of a surface added in the blend;
- ``planar exact``: the ``hide+fill`` layers composited per aperture ray instead of blurred and
  blended: for each of N aperture points each unblurred layer is shifted by its COC times the
  point and the shifted layers are blended; the mean over the points. What planar layers can do
  at best: the gap to ``hide+fill`` is the blend's error (the over of blurred layers), the gap to
  the reference is the layers' (COC quantisation, planarity).

Cheap and deterministic (no virtual camera): ``python -m tests.bench.bench_layering``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

import cv2
import numpy as np

from app.compose.blending import IncrementalCompositor
from app.optics import OutputFormat, Rig
from app.render.layers import LayerRenderer, margin_padding_px
from app.render.reference import aperture_samples_mm
from app.shoot.fidelity import FidelityOptions, SeamFill, SurfaceJoinMasks, plan_for_scene
from tests.bench.bench_fidelity import Fidelity, _reference_code_hash
from tests.bench.quality_tools import LOOKS, ReferenceCache, psnr_db, srgb8
from tests.shoot.layer_exact import blur_and_blend

MARGIN = 0.12
RAY_SAMPLES = 32
#: (label, hide_interiors, seam_fill, surface_join)
VARIANTS = (("paper", False, False, False), ("hide", True, False, False), ("hide+fill", True, True, False),
            ("hide+join", True, False, True))


def exact_layers(ctx, scene, lens, plan, *, hide: bool, fill: bool, punch: bool = False):
    """[(layer, premultiplied colour, alpha, (pad_x, pad_y))] with the margin."""
    pad = margin_padding_px(plan.output, MARGIN)
    layers = []
    with LayerRenderer(ctx, scene, plan.output, lens) as renderer:
        masks = SeamFill(renderer, plan, MARGIN)
        for layer in plan.layers:
            black, white = renderer.render_layer(plan, layer, ((0, 0, 0), (1, 1, 1)), encode=False, margin=MARGIN,
                                                 fill_mask=masks.mask_for(layer) if fill else None,
                                                 hide_interiors=hide, fill_punch=punch)
            alpha = np.clip(1.0 - (white - black).mean(axis=2), 0.0, 1.0).astype(np.float32)
            layers.append((layer, black.astype(np.float32), alpha, pad))
    return layers


def join_masks(ctx, scene, lens, plan) -> SurfaceJoinMasks:
    """The plan's surface-join masks at the output's pixels, from a depth map with the margin."""
    with LayerRenderer(ctx, scene, plan.output, lens, msaa=0) as renderer:
        depth = renderer.render_depth(margin=MARGIN)
    return SurfaceJoinMasks(plan, depth, margin_padding_px(plan.output, MARGIN))


def planar_exact(layers, size, samples: int = RAY_SAMPLES):
    w, h = size
    colour_sum = np.zeros((h, w, 3), np.float32)
    alpha_sum = np.zeros((h, w), np.float32)
    for ax, ay in aperture_samples_mm(1.0, samples):
        blend = IncrementalCompositor(h, w)
        for layer, colour, alpha, (px, py) in layers:
            shift = np.float32([[1, 0, layer.coc_px * ax - px], [0, 1, layer.coc_px * ay - py]])
            pair = cv2.warpAffine(np.dstack([colour, alpha]), shift, (w, h), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REPLICATE)
            blend.add(np.ascontiguousarray(pair[..., :3]), np.ascontiguousarray(pair[..., 3]))
        colour_sum += blend.colour
        alpha_sum += blend.alpha
    return colour_sum / np.maximum(alpha_sum, 1e-6)[..., None]


def run(bench, *, scenes=("room-spheres", "fence", "holiday"), size=(300, 200)) -> None:
    from app.render.gl import create_headless_context

    ctx = create_headless_context()
    cache = ReferenceCache(ctx, Path(os.environ.get("BENCH_REFERENCE_CACHE", bench.out_dir / "cache")))
    cache.code = _reference_code_hash()
    w, h = size
    output = OutputFormat(w, h, sigma_px=5.0 * w / 1203.0)
    fid = Fidelity(ctx, cache, output, None, None, first=32, cap=256)
    started = time.perf_counter()
    bench.section(f"Layering without the camera (issue 12, σ halving): {w} × {h}, σ {output.sigma_px:.3g} px, "
                  f"margin {MARGIN:g}, planar exact {RAY_SAMPLES} aperture points; load {os.getloadavg()[0]:.1f}")
    rows = []
    for name in scenes:
        t = fid.truth(name, LOOKS[0])
        series = {label: [] for label, *_ in VARIANTS}
        for divisor in (1, 2, 4):
            sized = dataclasses.replace(output, sigma_px=output.sigma_px / divisor)
            # The plan differs with surface_join (its crossed seams are clean cuts); the fill's rows
            # have the join's default rule off, so they are the fill at every σ.
            plans = {join: plan_for_scene(t["scene"], t["lens"], sized, Rig(),
                                          FidelityOptions(surface_join=join, surface_join_below_sigma_px=0.0),
                                          ctx=ctx) for join in (False, True)}
            row = [name, round(sized.sigma_px, 3), len(plans[False].layers)]
            for label, hide, fill, join in VARIANTS:
                plan = plans[join]
                layers = exact_layers(ctx, t["scene"], t["lens"], plan, hide=hide, fill=fill or join, punch=join)
                image8 = srgb8(blur_and_blend(layers, (w, h), join_masks(ctx, t["scene"], t["lens"], plan) if join else None))
                s = (psnr_db(image8, t["reference8"]), psnr_db(image8, t["reference8"], t["boundary"]))
                series[label].append(s[0])
                row.append(f"{s[0]:.2f} / {s[1]:.2f}")
                if label == "hide+fill":
                    fill_layers = layers
            image8 = srgb8(planar_exact(fill_layers, (w, h)))
            row.append(f"{psnr_db(image8, t['reference8']):.2f} / {psnr_db(image8, t['reference8'], t['boundary']):.2f}")
            rows.append(row)
            print(f"  {name} σ/{divisor}: {row[3:]}", flush=True)
        rows.append([name, "monotone?", ""] + ["yes" if all(b >= a - 0.05 for a, b in zip(v, v[1:])) else "NO"
                                               for v in series.values()] + [""])
    bench.text("PSNR dB overall / occlusion boundaries against the converged reference:")
    bench.table(["scene", "σ px", "M", *(label for label, *_ in VARIANTS), "planar exact"], rows)
    bench.text(f"Layering bench: {time.perf_counter() - started:.0f} s wall.")
    ctx.release()


def main() -> int:
    from tests.bench.harness import Bench

    parser = argparse.ArgumentParser(prog="python -m tests.bench.bench_layering")
    parser.add_argument("--scene", action="append")
    parser.add_argument("--size", default="300x200")
    parser.add_argument("--out", default="bench-results", type=Path)
    args = parser.parse_args()
    bench = Bench(args.out)
    w, h = (int(v) for v in args.size.lower().split("x"))
    run(bench, scenes=tuple(args.scene) if args.scene else ("room-spheres", "fence", "holiday", "bust", "night-street",
                                                             "still-life"), size=(w, h))
    print(f"report: {bench.write('layering.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
