"""Quality against the thin-lens ground truth (issue 4): for every bundled scene and the paper's
three looks (50 mm f/1.8, 50 mm f/2.8, 35 mm f/1.4 on a 23.7 mm sensor, focused at the scene's
focus), PSNR and SSIM (sRGB 8-bit) of

- this product: a whole shot on the *ideal* virtual rig (disc PSF, no noise, aligned), with the
  configuration's defaults (dark-blue / dark-green backgrounds, clean plates);
- the image-space peers ``gather_bokeh`` and ``scatter_bokeh`` on the pin-hole image and depth;
- the accumulation method given the same wall time as the product's shot (as many samples as fit,
  its cost per sample measured in the same run), and given 2M samples (the product's 2M
  layer renderings);

over the whole picture and inside the occlusion-boundary mask
(:func:`tests.bench.quality_tools.occlusion_boundary_mask`). Then: the samples accumulation needs
to equal the product (ratio to 2M), the product's PSNR as σ halves, the background pairs and
clean plates on the *realistic* rig (noise, vignetting, misalignment), and one side-by-side
picture per scene in ``bench-results/``.

References: the smallest power-of-two sample count R with PSNR(R/2 vs R) > 45 dB (sRGB 8-bit),
cached in ``bench-results/cache/`` (a rerun only re-shoots). Full: 1203 × 800, the default rig
and its 3008 × 2000 camera. Quick: 300 × 200 on a small rig (same optics, 480 × 270 screen of 4×
the pitch, 600 × 400 camera), one look.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from app.optics import OutputFormat
from app.render.layers import LayerRenderer
from app.render.peers import gather_bokeh, scatter_bokeh
from app.render.reference import render_reference
from app.render.scene import bundled_scene_names, load_scene
from tests.bench.quality_tools import (LOOKS, SMALL_RIG, SMALL_SENSOR_PX, ReferenceCache, converged_reference,
                                      look_lens, look_slug, occlusion_boundary_mask, run_shot, samples_to_match,
                                      scores, srgb8, write_side_by_side)

CONVERGED_DB = 45.0
TARGET_AHEAD_DB = 3.0
TARGET_AHEAD_BOUNDARY_DB = 5.0
TARGET_PRODUCT_DB = 34.0
TARGET_SAMPLE_RATIO = 20.0
MEASURABLE_DB = 0.2


def _settings(quick: bool) -> dict:
    if quick:
        return {"output": OutputFormat(300, 200), "rig": SMALL_RIG, "sensor_px": SMALL_SENSOR_PX, "looks": LOOKS[:1],
                "first": 32, "cap": 512, "background_cases": [("room-spheres", LOOKS[0])]}
    return {"output": OutputFormat(1203, 800), "rig": None, "sensor_px": None, "looks": LOOKS,
            "first": 64, "cap": 1024, "background_cases": [("room-spheres", LOOKS[0]), ("fence", LOOKS[1])]}


def _with_sigma(output: OutputFormat, sigma_px: float) -> OutputFormat:
    return OutputFormat(width_px=output.width_px, height_px=output.height_px, sigma_px=sigma_px, ldot=output.ldot)


def _equal_time_accumulation(ctx, scene, lens, output, budget_s: float):
    """Accumulation given ``budget_s`` of wall time: its set-up and per-sample costs are measured
    now (one warm-up sample, then 8 timed), and the sample count that fits is rendered and timed
    (not cached: the count changes from run to run with the machine's load)."""
    started = time.perf_counter()
    renderer = LayerRenderer(ctx, scene, output, lens)
    try:
        setup_s = time.perf_counter() - started
        render_reference(ctx, scene, lens, output, samples=1, renderer=renderer)
        started = time.perf_counter()
        render_reference(ctx, scene, lens, output, samples=8, renderer=renderer)
        per_sample_s = (time.perf_counter() - started) / 8
    finally:
        renderer.release()
    samples = max(1, int((budget_s - setup_s) / per_sample_s))
    started = time.perf_counter()
    image = render_reference(ctx, scene, lens, output, samples=samples)
    rendered_s = time.perf_counter() - started
    return image, samples, per_sample_s, rendered_s


def _fmt_db(value: float) -> str:
    return "inf" if math.isinf(value) else f"{value:.2f}"


def _verdict(value: float, target: float, unit: str = "dB") -> str:
    gap = value - target
    return f"met (+{gap:.2f} {unit})" if gap >= 0 else f"MISSED by {-gap:.2f} {unit}"


def run(bench) -> None:
    from app.render.gl import create_headless_context

    settings = _settings(bench.quick)
    output, rig, sensor_px = settings["output"], settings["rig"], settings["sensor_px"]
    ctx = create_headless_context()
    cache = ReferenceCache(ctx, bench.out_dir / "cache")
    started = time.perf_counter()
    load_before = os.getloadavg()
    bench.section(f"Quality against the thin-lens reference ({output.width_px} × {output.height_px}, σ = "
                  f"{output.sigma_px:g} px{', quick' if bench.quick else ''})")
    camera = "3008 × 2000 (default)" if sensor_px is None else f"{sensor_px[0]} × {sensor_px[1]}"
    bench.text(f"GL renderer: {ctx.info['GL_RENDERER']}; rig: {'default' if rig is None else 'small (quick)'}, "
               f"camera {camera}; load average at start {load_before[0]:.1f} (2 cores; other work shares them, "
               "so wall times here are inflated by about that factor).")

    cases = []
    for name in bundled_scene_names():
        scene = load_scene(name)
        for look in settings["looks"]:
            lens = look_lens(look, scene.focus_m)
            with LayerRenderer(ctx, scene, output, lens) as renderer:
                pinhole, depth = renderer.render_pinhole()
            mask = occlusion_boundary_mask(depth, lens, output)
            reference = converged_reference(cache, name, scene, lens, output, first=settings["first"],
                                            cap=settings["cap"], threshold_db=CONVERGED_DB)
            reference8 = srgb8(reference.image)
            shot, session, shot_wall = run_shot(ctx, scene, lens, output, rig=rig, sensor_px=sensor_px)
            layers = len(session.plan.layers)
            peer_images, peer_wall = {}, {}
            for peer_name, peer in (("gather", gather_bokeh), ("scatter", scatter_bokeh)):
                t0 = time.perf_counter()
                peer_images[peer_name] = peer(pinhole, depth, lens, output)
                peer_wall[peer_name] = time.perf_counter() - t0
            equal_image, equal_samples, per_sample_s, equal_rendered_s = _equal_time_accumulation(
                ctx, scene, lens, output, shot_wall)
            passes_image = cache.get(name, scene, lens, output, 2 * layers)
            images8 = {"product": shot.image, "gather": srgb8(peer_images["gather"]),
                       "scatter": srgb8(peer_images["scatter"]), "accumulation, equal time": srgb8(equal_image),
                       "accumulation, 2M samples": srgb8(passes_image)}
            result = {name_: scores(image, reference8, mask) for name_, image in images8.items()}
            match = samples_to_match(cache, name, scene, lens, output, reference, result["product"].psnr)
            cases.append({"scene": name, "look": look, "lens": lens, "layers": layers, "mask": mask,
                          "reference": reference, "scores": result, "images8": images8, "reference8": reference8,
                          "shot_wall": shot_wall, "device_s": shot.record["device_time_s"], "peer_wall": peer_wall,
                          "equal_samples": equal_samples, "per_sample_s": per_sample_s,
                          "equal_rendered_s": equal_rendered_s, "match": match, "shot": shot})
            print(f"  [{time.perf_counter() - started:.0f} s] {name} {look[0]}: product "
                  f"{result['product'].psnr:.2f} dB, M = {layers}, shot {shot_wall:.1f} s", flush=True)

    _report_references(bench, cases)
    _report_quality(bench, cases)
    _report_samples_to_match(bench, cases)
    _report_targets(bench, cases)
    _write_pictures(bench, cases)
    _report_sigma(bench, ctx, cases, output, rig, sensor_px)
    _report_backgrounds(bench, ctx, cache, output, rig, sensor_px, settings)
    ctx.release()
    bench.text(f"Quality bench: {time.perf_counter() - started:.0f} s wall in all ({cache.rendered} reference samples "
               f"rendered in {cache.render_s:.0f} s, {cache.loaded} references from the cache); load average at the "
               f"end {os.getloadavg()[0]:.1f}.")


def _report_references(bench, cases) -> None:
    bench.text(f"References: the smallest power-of-two sample count R with PSNR(R/2 vs R) > {CONVERGED_DB:g} dB "
               "(sRGB 8-bit), Vogel-spiral aperture samples, msaa 4 like the layers. Occlusion-boundary mask: pixels "
               "within ceil(max |COC|) + 1 px of a pair of 4-neighbours of the pin-hole depth whose COC radii differ "
               "by more than 1 px (a COC disc there straddles the depth discontinuity).")
    rows = []
    for c in cases:
        ref = c["reference"]
        rows.append([c["scene"], c["look"][0], ref.samples, _fmt_db(ref.check_db), "yes" if ref.converged else "NO (cap)",
                     c["per_sample_s"] * 1e3, f"{100 * c['mask'].mean():.1f} %"])
    bench.table(["scene", "look", "reference samples R", "PSNR R/2 vs R dB", "converged", "ms / sample (this run)",
                 "boundary mask"], rows)


def _report_quality(bench, cases) -> None:
    methods = ["product", "gather", "scatter", "accumulation, equal time", "accumulation, 2M samples"]
    for title, key_psnr, key_ssim in (("whole picture", "psnr", "ssim"),
                                      ("occlusion-boundary mask", "psnr_boundary", "ssim_boundary")):
        bench.text(f"PSNR dB / SSIM against the reference, {title} (product: ideal virtual rig, dark-blue/dark-green "
                   "with clean plates; accumulation, equal time: n samples in the product shot's wall time):")
        rows = []
        for c in cases:
            row = [c["scene"], c["look"][0], c["layers"]]
            for m in methods:
                s = c["scores"][m]
                row.append(f"{_fmt_db(getattr(s, key_psnr))} / {getattr(s, key_ssim):.4f}")
            row.append(c["equal_samples"])
            rows.append(row)
        bench.table(["scene", "look", "M", *methods, "n (equal time)"], rows)
    rows = []
    for c in cases:
        rendered = c["equal_rendered_s"]
        rows.append([c["scene"], c["look"][0], c["shot_wall"], c["device_s"], c["peer_wall"]["gather"],
                     c["peer_wall"]["scatter"], c["equal_samples"],
                     rendered])
    bench.text("Wall times in this run, s (the product's shot includes the virtual camera's simulation; "
               "'device' is the modelled time on the real station):")
    bench.table(["scene", "look", "product shot wall", "product device (modelled)", "gather", "scatter",
                 "equal-time samples", "equal-time render wall"], rows)


def _report_samples_to_match(bench, cases) -> None:
    bench.text("Accumulation samples to equal the product's PSNR (geometric series N = 1, 2, 4, …, crossing "
               f"interpolated in dB against log2 N), as a ratio to the product's 2M layer renderings "
               f"(target ≥ {TARGET_SAMPLE_RATIO:g}×):")
    rows = []
    for c in cases:
        match, passes = c["match"], 2 * c["layers"]
        series = ", ".join(f"{n}: {db:.1f}" for n, db in match["series"])
        if match["estimate"] is None:
            needed, ratio, verdict = f"> {match['lower_bound']}", f"> {match['lower_bound'] / passes:.1f}", "met (bound)" \
                if match["lower_bound"] / passes >= TARGET_SAMPLE_RATIO else "undecided (reference too noisy)"
        else:
            ratio_value = match["estimate"] / passes
            needed, ratio = f"{match['estimate']:.1f}", f"{ratio_value:.2f}"
            verdict = _verdict(ratio_value, TARGET_SAMPLE_RATIO, "×")
        rows.append([c["scene"], c["look"][0], _fmt_db(c["scores"]["product"].psnr), series, needed, passes, ratio,
                     verdict])
    bench.table(["scene", "look", "product dB", "accumulation N: dB", "N to match", "2M", "N / 2M", "target ≥ 20×"],
                rows)


def _best_peer(c, key: str) -> tuple[str, float]:
    name = max(("gather", "scatter"), key=lambda p: getattr(c["scores"][p], key))
    return name, getattr(c["scores"][name], key)


def _report_targets(bench, cases) -> None:
    rows = []
    ahead, ahead_boundary, absolute = [], [], []
    for c in cases:
        product = c["scores"]["product"]
        peer, peer_db = _best_peer(c, "psnr")
        peer_b, peer_b_db = _best_peer(c, "psnr_boundary")
        ahead.append(product.psnr - peer_db)
        ahead_boundary.append(product.psnr_boundary - peer_b_db)
        absolute.append(product.psnr)
        rows.append([c["scene"], c["look"][0], f"{peer} {peer_db:.2f}", f"{product.psnr - peer_db:+.2f}",
                     _verdict(product.psnr - peer_db, TARGET_AHEAD_DB),
                     f"{peer_b} {peer_b_db:.2f}", f"{product.psnr_boundary - peer_b_db:+.2f}",
                     _verdict(product.psnr_boundary - peer_b_db, TARGET_AHEAD_BOUNDARY_DB),
                     _verdict(product.psnr, TARGET_PRODUCT_DB)])
    bench.text("Targets per scene and look (product PSNR minus the best image-space peer's):")
    bench.table(["scene", "look", "best peer dB", "product − peer", f"≥ {TARGET_AHEAD_DB:g} dB",
                 "best peer, boundary dB", "product − peer, boundary", f"≥ {TARGET_AHEAD_BOUNDARY_DB:g} dB",
                 f"product ≥ {TARGET_PRODUCT_DB:g} dB"], rows)
    n = len(cases)
    bench.text(f"Summary: ahead ≥ {TARGET_AHEAD_DB:g} dB in {sum(a >= TARGET_AHEAD_DB for a in ahead)}/{n} "
               f"(mean {np.mean(ahead):+.2f}, worst {min(ahead):+.2f} dB); ahead ≥ {TARGET_AHEAD_BOUNDARY_DB:g} dB at "
               f"boundaries in {sum(a >= TARGET_AHEAD_BOUNDARY_DB for a in ahead_boundary)}/{n} (mean "
               f"{np.mean(ahead_boundary):+.2f}, worst {min(ahead_boundary):+.2f} dB); product ≥ {TARGET_PRODUCT_DB:g} dB "
               f"in {sum(a >= TARGET_PRODUCT_DB for a in absolute)}/{n} (mean {np.mean(absolute):.2f}, worst "
               f"{min(absolute):.2f} dB).")


def _write_pictures(bench, cases) -> None:
    written = []
    for c in cases:
        if c["look"] != cases[0]["look"]:
            continue
        peer, peer_db = _best_peer(c, "psnr")
        product = c["scores"]["product"]
        path = bench.out_dir / f"side-by-side-{c['scene']}-{look_slug(c['look'])}.png"
        write_side_by_side(path, [
            (f"reference ({c['reference'].samples} samples)", c["reference8"]),
            (f"product, ideal rig ({c['layers']} layers): {product.psnr:.2f} dB", c["images8"]["product"]),
            (f"best peer ({peer}): {peer_db:.2f} dB", c["images8"][peer]),
        ], c["mask"])
        written.append(path.name)
    bench.text(f"Side-by-side pictures ({cases[0]['look'][0]}; top: whole picture, bottom: the quarter-size window "
               f"where the product and the peer err most inside the boundary mask, enlarged): {', '.join(written)}")


def _report_sigma(bench, ctx, cases, output, rig, sensor_px) -> None:
    name, look = "room-spheres", LOOKS[0]
    base = next(c for c in cases if c["scene"] == name and c["look"] == look)
    scene = load_scene(name)
    lens = base["lens"]
    rows = []
    for sigma in (5.0, 2.5, 1.25):
        if sigma == output.sigma_px:
            s, layers, wall, device = base["scores"]["product"], base["layers"], base["shot_wall"], base["device_s"]
        else:
            shot, session, wall = run_shot(ctx, scene, lens, _with_sigma(output, sigma), rig=rig, sensor_px=sensor_px)
            s = scores(shot.image, base["reference8"], base["mask"])
            layers, device = len(session.plan.layers), shot.record["device_time_s"]
        rows.append([sigma, layers, _fmt_db(s.psnr), s.ssim, _fmt_db(s.psnr_boundary), wall, device])
    bench.section(f"Product PSNR as σ halves ({name}, {look[0]}, ideal rig, {output.width_px} × {output.height_px})")
    bench.table(["σ px", "layers M", "PSNR dB", "SSIM", "boundary PSNR dB", "shot wall s", "device s (modelled)"], rows)
    bench.text(f"σ = 5 target ≥ {TARGET_PRODUCT_DB:g} dB here: {_verdict(float(rows[0][2]), TARGET_PRODUCT_DB)}.")


def _report_backgrounds(bench, ctx, cache, output, rig, sensor_px, settings) -> None:
    bench.section("Matting backgrounds and clean plates on the realistic rig (noise, vignetting, misalignment)")
    configurations = [(("dark-blue", "dark-green"), True), (("dark-blue", "dark-green"), False),
                      (("black", "white"), True), (("black", "white"), False)]
    rows, by_case, ssim_by_case = [], {}, {}
    for name, look in settings["background_cases"]:
        scene = load_scene(name)
        lens = look_lens(look, scene.focus_m)
        with LayerRenderer(ctx, scene, output, lens) as renderer:
            _, depth = renderer.render_pinhole()
        mask = occlusion_boundary_mask(depth, lens, output)
        reference8 = srgb8(converged_reference(cache, name, scene, lens, output, first=settings["first"],
                                               cap=settings["cap"], threshold_db=CONVERGED_DB).image)
        for backgrounds, plates in configurations:
            shot, session, wall = run_shot(ctx, scene, lens, output, preset="realistic", rig=rig, sensor_px=sensor_px,
                                           backgrounds=backgrounds, clean_plates=plates)
            s = scores(shot.image, reference8, mask)
            by_case.setdefault((backgrounds, plates), []).append(s.psnr)
            ssim_by_case.setdefault((backgrounds, plates), []).append(s.ssim)
            rows.append([name, look[0], "/".join(backgrounds), "yes" if plates else "no", shot.record["photos"],
                         _fmt_db(s.psnr), s.ssim, _fmt_db(s.psnr_boundary), s.ssim_boundary, wall,
                         shot.record["device_time_s"]])
    bench.table(["scene", "look", "backgrounds", "clean plates", "photos", "PSNR dB", "SSIM", "boundary PSNR dB",
                 "boundary SSIM", "wall s", "device s (modelled)"], rows)
    means = {key: float(np.mean(values)) for key, values in by_case.items()}
    lines = ", ".join(f"{'/'.join(k[0])} {'with' if k[1] else 'without'} plates {v:.2f} dB" for k, v in means.items())
    bench.text(f"Mean PSNR over the cases: {lines}.")
    ssim_means = {key: float(np.mean(values)) for key, values in ssim_by_case.items()}
    best = max(means, key=means.get)
    default = (("dark-blue", "dark-green"), True)
    pair = best[0]
    # Plates judged for the better pair; a difference counts only above the spread of one noise seed.
    plates_gain = means[(pair, True)] - means[(pair, False)]
    other = (("black", "white") if pair == ("dark-blue", "dark-green") else ("dark-blue", "dark-green"))
    pair_gain = max(means[(pair, p)] for p in (True, False)) - max(means[(other, p)] for p in (True, False))
    bench.text("Mean SSIM: " + ", ".join(f"{'/'.join(k[0])} {'with' if k[1] else 'without'} plates {v:.4f}"
                                        for k, v in ssim_means.items()) + ".")
    bench.text(f"Decision (a PSNR difference counts above {MEASURABLE_DB:g} dB): best of the four is {'/'.join(best[0])} "
               f"{'with' if best[1] else 'without'} plates ({means[best]:.2f} dB); {'/'.join(pair)} is "
               f"{pair_gain:.2f} dB ahead of {'/'.join(other)} at their best"
               f"{'' if pair_gain > MEASURABLE_DB else ' (within noise)'}; for {'/'.join(pair)}, clean plates change "
               f"PSNR by {plates_gain:+.2f} dB (SSIM {ssim_means[(pair, True)] - ssim_means[(pair, False)]:+.4f}) "
               "for twice the photos: "
               + ("keep them." if plates_gain > MEASURABLE_DB else "not measurably better: turning them off halves the photos.")
               + (" The configured default is confirmed." if best == default else " The configured default "
                  "(dark-blue/dark-green with plates) is not the best here."))
