"""Fidelity beyond the paper (issue 12): per bundled scene × look, PSNR (sRGB 8-bit) of the shot and
both image-space peers against the converged thin-lens reference, over the whole picture, inside
the occlusion-boundary mask and over the in-focus pixels (reference COC radius under 1 px), on the
ideal and the realistic rig; the σ-halving series (5 → 2.5 → 1.25 px) on every scene; the
holiday scene's light energies; a banding count.

The references are jittered (:func:`app.render.reference.render_reference`'s ``jitter``): each
aperture view samples the pixels at another point of their area, textures read for 1/32 of a
pixel, so a reference converges in pixel sampling as well as in aperture sampling (a plain one,
``--plain-reference``, shades each pixel once from mip-averaged textures: night-street's moved by
up to 35 dB with its own resolution).

``make bench`` runs it at full size (1203 × 800, default rig, ~1 h on a shared 2-core machine).
A reduced run for measuring one change at a time::

    python -m tests.bench.bench_fidelity --size 300x200 --small-rig --scene room-spheres --look 0 \
        --cap 256 [--rig ideal] [--no-sigma] [--set fidelity.dither=false ...]

``--set KEY=VALUE`` overrides a :class:`app.shoot.fidelity.FidelityOptions` field, so the same
run measures a change switched off (before) and on (after).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import time
from pathlib import Path

import numpy as np

from app.optics import OutputFormat
from app.render.layers import LayerRenderer
from app.render.peers import coc_px_from_depth, gather_bokeh, scatter_bokeh
from app.render.scene import bundled_scene_names, load_scene
from tests.bench.quality_tools import (LOOKS, SMALL_RIG, SMALL_SENSOR_PX, ReferenceCache, converged_reference,
                                      look_lens, occlusion_boundary_mask, psnr_db, run_shot, srgb8)

CONVERGED_DB = 45.0
TARGET_DB = 36.0
TARGET_AHEAD_DB = 3.0
TARGET_AHEAD_BOUNDARY_DB = 5.0
IN_FOCUS_COC_PX = 1.0


def _reference_code_hash() -> str:
    import hashlib

    import app.render.reference
    import app.render.scene

    digest = hashlib.sha1()
    for module in (app.render.reference, app.render.scene):
        digest.update(Path(module.__file__).read_bytes())
    return "r" + digest.hexdigest()[:7]


def in_focus_mask(depth_mm, lens, output) -> np.ndarray:
    """Pixels whose reference COC radius is under a pixel (H×W bool)."""
    return np.abs(coc_px_from_depth(depth_mm, lens, output)) < IN_FOCUS_COC_PX


def _with_sigma(output: OutputFormat, sigma_px: float) -> OutputFormat:
    return dataclasses.replace(output, sigma_px=sigma_px)


def _three(image8, reference8, boundary, focus) -> tuple[float, float, float]:
    return (psnr_db(image8, reference8), psnr_db(image8, reference8, boundary),
            psnr_db(image8, reference8, focus) if focus.any() else math.nan)


def _fmt(v: float) -> str:
    return "–" if math.isnan(v) else ("inf" if math.isinf(v) else f"{v:.2f}")


class Fidelity:
    def __init__(self, ctx, cache, output, rig, sensor_px, *, first, cap, fidelity=None):
        self.ctx, self.cache, self.output, self.rig, self.sensor_px = ctx, cache, output, rig, sensor_px
        self.first, self.cap, self.fidelity = first, cap, fidelity
        self._truth: dict = {}

    def truth(self, name, look, output=None):
        output = output or self.output
        key = (name, look, output.width_px, output.height_px)
        if key not in self._truth:
            scene = load_scene(name)
            lens = look_lens(look, scene.focus_m)
            with LayerRenderer(self.ctx, scene, output, lens) as renderer:
                pinhole, depth = renderer.render_pinhole()
            reference = converged_reference(self.cache, name, scene, lens, output, first=self.first, cap=self.cap,
                                            threshold_db=CONVERGED_DB)
            self._truth[key] = dict(scene=scene, lens=lens, pinhole=pinhole, depth=depth, reference=reference,
                                    reference8=srgb8(reference.image),
                                    boundary=occlusion_boundary_mask(depth, lens, output),
                                    focus=in_focus_mask(depth, lens, output))
        return self._truth[key]

    def shot(self, name, look, *, preset="ideal", sigma_px=None):
        t = self.truth(name, look)
        output = self.output if sigma_px is None else _with_sigma(self.output, sigma_px)
        extra = {} if self.fidelity is None else {"fidelity": self.fidelity}
        shot, session, wall = run_shot(self.ctx, t["scene"], t["lens"], output, preset=preset, rig=self.rig,
                                       sensor_px=self.sensor_px, **extra)
        return shot, session, wall, _three(shot.image, t["reference8"], t["boundary"], t["focus"])

    def peers(self, name, look):
        t = self.truth(name, look)
        return {peer_name: _three(srgb8(peer(t["pinhole"], t["depth"], t["lens"], self.output)), t["reference8"],
                                  t["boundary"], t["focus"])
                for peer_name, peer in (("gather", gather_bokeh), ("scatter", scatter_bokeh))}


def _reference_note(reference) -> str:
    """The reference's samples R and how far R/2 agrees with it: a PSNR against a reference that
    has not converged measures the reference's own noise as well (night-street's lamps did so
    until their lights were moved into the bulbs)."""
    verdict = "" if reference.converged else f", NOT converged (< {CONVERGED_DB:g} dB)"
    return f"{reference.samples} ({reference.check_db:.1f} dB{verdict})"


def quality_table(bench, fid: Fidelity, scenes, looks, rigs) -> list[dict]:
    rows, results = [], []
    for name in scenes:
        for look in looks:
            peers = fid.peers(name, look)
            for preset in rigs:
                shot, session, wall, s = fid.shot(name, look, preset=preset)
                best = max(peers["gather"][0], peers["scatter"][0])
                best_b = max(peers["gather"][1], peers["scatter"][1])
                gather_f = peers["gather"][2]
                results.append(dict(scene=name, look=look, rig=preset, shot=s, peers=peers, record=shot.record))
                rows.append([name, look[0], preset, len(session.plan.layers), shot.record["photos"],
                             *(_fmt(v) for v in s), *(_fmt(v) for v in peers["gather"]),
                             *(_fmt(v) for v in peers["scatter"]), f"{s[0] - best:+.2f}", f"{s[1] - best_b:+.2f}",
                             f"{s[2] - gather_f:+.2f}" if not math.isnan(gather_f) else "–",
                             round(shot.record["device_time_s"], 1), round(wall, 1),
                             _reference_note(fid.truth(name, look)["reference"])])
                print(f"  {name} {look[0]} {preset}: shot {_fmt(s[0])}/{_fmt(s[1])}/{_fmt(s[2])} dB", flush=True)
    bench.text("PSNR dB (sRGB 8-bit) against the converged reference: overall / occlusion boundaries / in focus "
               f"(reference |COC| < {IN_FOCUS_COC_PX:g} px); Δ = shot − best peer (in focus: − gather); reference: its "
               f"samples R (PSNR of R/2 against R; converged above {CONVERGED_DB:g} dB):")
    bench.table(["scene", "look", "rig", "M", "photos", "shot", "shot bnd", "shot focus", "gather", "gather bnd",
                 "gather focus", "scatter", "scatter bnd", "scatter focus", "Δ overall", "Δ bnd", "Δ focus vs gather",
                 "device s", "wall s", "reference"], rows)
    if results:
        n = len(results)
        over = [r["shot"][0] - max(r["peers"]["gather"][0], r["peers"]["scatter"][0]) for r in results]
        bnd = [r["shot"][1] - max(r["peers"]["gather"][1], r["peers"]["scatter"][1]) for r in results]
        foc = [r["shot"][2] - r["peers"]["gather"][2] for r in results if not math.isnan(r["shot"][2])]
        bench.text(f"Targets: ≥ {TARGET_DB:g} dB in {sum(r['shot'][0] >= TARGET_DB for r in results)}/{n} "
                   f"(worst {min(r['shot'][0] for r in results):.2f}); ≥ {TARGET_AHEAD_DB:g} dB over the best peer in "
                   f"{sum(v >= TARGET_AHEAD_DB for v in over)}/{n} (worst {min(over):+.2f}); ≥ "
                   f"{TARGET_AHEAD_BOUNDARY_DB:g} dB at boundaries in {sum(v >= TARGET_AHEAD_BOUNDARY_DB for v in bnd)}/{n} "
                   f"(worst {min(bnd):+.2f}); in focus ≥ gather in {sum(v >= 0 for v in foc)}/{len(foc)}"
                   + (f" (worst {min(foc):+.2f})." if foc else "."))
    return results


def sigma_table(bench, fid: Fidelity, scenes, look, sigmas=None) -> None:
    s0 = fid.output.sigma_px
    sigmas = sigmas or (s0, s0 / 2, s0 / 4)
    rows = []
    for name in scenes:
        series = []
        for sigma in sigmas:
            shot, session, wall, s = fid.shot(name, look, sigma_px=sigma)
            series.append(s[0])
            rows.append([name, look[0], round(sigma, 3), len(session.plan.layers), *(_fmt(v) for v in s), round(wall, 1)])
            print(f"  σ {sigma}: {name} {_fmt(s[0])} dB", flush=True)
        monotone = all(b >= a - 0.05 for a, b in zip(series, series[1:]))
        rows.append([name, "", "monotone?", "", "yes" if monotone else "NO", "", "", ""])
    bench.text("σ halving (ideal rig): PSNR overall / boundary / in focus; monotone allows 0.05 dB of noise:")
    bench.table(["scene", "look", "σ px", "M", "PSNR", "bnd", "focus", "wall s"], rows)


def highlight_table(bench, fid: Fidelity, look) -> None:
    from app.shoot.highlights import light_energies

    t = fid.truth("holiday", look)
    shot, session, wall, s = fid.shot("holiday", look)
    # The disc: the light's COC plus the layers' blur quantisation (σ/2) and 4 px for the
    # antialiasing, the camera's and the resampling's spread.
    margin = 0.5 * fid.output.sigma_px + 4.0
    energies = light_energies(shot.linear, t["reference"].image, t["pinhole"], t["depth"], t["lens"], fid.output,
                              margin_px=margin)
    rows = [[i, f"({e['centre'][0]:.0f}, {e['centre'][1]:.0f})", f"{e['radius_px']:.1f}", f"{e['reference']:.4g}",
             f"{e['shot']:.4g}", f"{100 * e['error']:+.1f} %"] for i, e in enumerate(energies)]
    bench.text(f"Holiday lights ({look[0]}): light in each isolated light's bokeh disc (COC + {margin:.1f} px), shot vs "
               "reference "
               f"(scene gain {shot.record['scene_gain']:.3g}, {shot.record['photos']} photos, highlight layers "
               f"{shot.record.get('highlight_layers', [])}, device {shot.record['device_time_s']:.1f} s):")
    bench.table(["light", "centre px", "disc radius px", "reference", "shot", "error"], rows)
    errors = [abs(e["error"]) for e in energies]
    if errors:
        bench.text(f"Within 5 %: {sum(e <= 0.05 for e in errors)}/{len(errors)} lights (worst {100 * max(errors):.1f} %, "
                   f"mean {100 * float(np.mean([e['error'] for e in energies])):+.1f} %).")


def distinct_levels(image8: np.ndarray, mask: np.ndarray | None = None, channel: int = 1) -> int:
    """Distinct 8-bit values of one channel (over ``mask``): a smooth gradient has one per code it
    spans; a banded one far fewer."""
    values = image8[..., channel] if mask is None else image8[..., channel][mask]
    return int(np.unique(values).size)


def smooth_mask(reference8: np.ndarray) -> np.ndarray:
    """Pixels where the reference's green changes by at most 2 codes per pixel (smooth shading,
    away from edges and texture), eroded by 2 px."""
    import cv2

    g = reference8[..., 1].astype(np.float32)
    gx, gy = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8.0, cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    smooth = (np.hypot(gx, gy) <= 2.0).astype(np.uint8)
    return cv2.erode(smooth, np.ones((5, 5), np.uint8)).astype(bool)


RUN_PX = 24


def local_levels(image8: np.ndarray, mask: np.ndarray, channel: int = 1, run_px: int = RUN_PX) -> int:
    """Distinct 8-bit values summed over short row segments (``run_px`` pixels, all in ``mask``):
    a gentle gradient rendered with every level steps through one code at a time; a banded one
    (a few dozen levels stretched out) skips codes, so each segment holds fewer distinct values."""
    total = 0
    values = image8[..., channel]
    for y in range(values.shape[0]):
        row, inside = values[y], mask[y]
        for x0 in range(0, row.size - run_px + 1, run_px):
            if inside[x0:x0 + run_px].all():
                total += np.unique(row[x0:x0 + run_px]).size
    return total


def banding_table(bench, fid: Fidelity) -> None:
    rows = []
    for name in ("room-spheres",):
        t = fid.truth(name, LOOKS[0])
        shot, session, wall, s = fid.shot(name, LOOKS[0])
        mask = smooth_mask(t["reference8"])
        ref_levels, shot_levels = local_levels(t["reference8"], mask), local_levels(shot.image, mask)
        rows.append([name, f"{100 * mask.mean():.0f} %", ref_levels, shot_levels, f"{shot_levels / max(ref_levels, 1):.2f}",
                     _fmt(psnr_db(shot.image, t["reference8"], mask)), f"{shot.record['scene_gain']:.3g}"])
    bench.text(f"Banding: distinct 8-bit green levels per {RUN_PX}-px row segment, summed over the smooth-shaded "
               "pixels (reference gradient ≤ 2 codes/px), shot vs reference (a banded picture has fewer), PSNR there:")
    bench.table(["scene", "smooth pixels", "reference levels", "shot levels", "ratio", "PSNR smooth dB", "scene gain"],
                rows)


def _settings(quick: bool):
    if quick:
        return dict(output=OutputFormat(300, 200), rig=SMALL_RIG, sensor_px=SMALL_SENSOR_PX, looks=LOOKS[:1],
                    first=32, cap=512, rigs=("ideal", "realistic"))
    return dict(output=OutputFormat(1203, 800), rig=None, sensor_px=None, looks=LOOKS, first=64, cap=1024,
                rigs=("ideal", "realistic"))


def run(bench, *, scenes=None, looks=None, rigs=None, output=None, small_rig=None, cap=None, first=None,
        fidelity=None, parts=("quality", "sigma", "highlights", "banding"), sensor_px=None, supersample: int = 1,
        jitter: bool = True) -> None:
    from app.render.gl import create_headless_context

    settings = _settings(bench.quick)
    if output is not None:
        settings["output"] = output
    if small_rig is not None:
        settings["rig"], settings["sensor_px"] = (SMALL_RIG, SMALL_SENSOR_PX) if small_rig else (None, None)
    if sensor_px is not None:
        settings["sensor_px"] = sensor_px
    ctx = create_headless_context()
    cache = ReferenceCache(ctx, Path(os.environ.get("BENCH_REFERENCE_CACHE", bench.out_dir / "cache")),
                           supersample=supersample, jitter=jitter and supersample == 1)
    # References depend on the reference renderer and the scenes, not on the layer shaders this
    # issue changes: keyed on those two only, so before/after runs share them.
    cache.code = _reference_code_hash()
    fid = Fidelity(ctx, cache, settings["output"], settings["rig"], settings["sensor_px"],
                   first=first or settings["first"], cap=cap or settings["cap"], fidelity=fidelity)
    scenes = scenes or list(bundled_scene_names())
    looks = looks or settings["looks"]
    started = time.perf_counter()
    out = settings["output"]
    bench.section(f"Fidelity (issue 12): {out.width_px} × {out.height_px}, σ {out.sigma_px:g} px, rig "
                  f"{'small' if settings['rig'] is not None else 'default'}, camera "
                  f"{'x'.join(map(str, settings['sensor_px'])) if settings['sensor_px'] else '3008x2000'}, reference cap "
                  f"{fid.cap}{f', views at {supersample} x the pixels' if supersample > 1 else ''}"
                  f"{', views jittered over the pixel' if cache.jitter else ', views sampling pixel centres'}; options "
                  f"{fidelity or 'defaults'}; load {os.getloadavg()[0]:.1f}")
    if "quality" in parts:
        quality_table(bench, fid, scenes, looks, rigs or settings["rigs"])
    if "sigma" in parts:
        sigma_table(bench, fid, scenes, looks[0])
    if "highlights" in parts and "holiday" in scenes:
        highlight_table(bench, fid, looks[0])
    if "banding" in parts and "room-spheres" in scenes:
        banding_table(bench, fid)
    bench.text(f"Fidelity bench: {time.perf_counter() - started:.0f} s wall; load at the end {os.getloadavg()[0]:.1f}.")
    ctx.release()


def main() -> int:
    from app.shoot.fidelity import FidelityOptions
    from tests.bench.harness import Bench

    parser = argparse.ArgumentParser(prog="python -m tests.bench.bench_fidelity")
    parser.add_argument("--size", default="300x200")
    parser.add_argument("--small-rig", action="store_true")
    parser.add_argument("--sensor-px", default=None, help="the virtual camera's WxH (default: the rig's 3008x2000)")
    parser.add_argument("--scene", action="append")
    parser.add_argument("--look", action="append", type=int)
    parser.add_argument("--rig", action="append")
    parser.add_argument("--cap", type=int, default=256)
    parser.add_argument("--supersample", type=int, default=1,
                        help="render each reference view at S x the output's pixels and average them down (S² the "
                             "cost; views sample pixel centres, not jittered)")
    parser.add_argument("--plain-reference", action="store_true",
                        help="references sample each pixel at its centre (default: each view jittered over the "
                             "pixel with textures read finer, the pixel's area integrated)")
    parser.add_argument("--paper-sigma", action="store_true",
                        help="σ 5 px of the paper's 1203 px width, scaled to --size (the same layers as full size)")
    parser.add_argument("--first", type=int, default=32)
    parser.add_argument("--part", action="append")
    parser.add_argument("--set", action="append", default=[], help="FIELD=VALUE of FidelityOptions")
    parser.add_argument("--out", default="bench-results", type=Path)
    args = parser.parse_args()
    w, h = (int(v) for v in args.size.lower().split("x"))
    options = FidelityOptions.from_overrides(args.set) if args.set else None
    bench = Bench(args.out, quick=False)
    sigma = 5.0 * w / 1203.0 if args.paper_sigma else 5.0
    run(bench, scenes=args.scene, looks=[LOOKS[i] for i in args.look] if args.look else LOOKS[:1], rigs=args.rig,
        output=OutputFormat(w, h, sigma_px=sigma), small_rig=args.small_rig, cap=args.cap, first=args.first, fidelity=options,
        parts=tuple(args.part) if args.part else ("quality", "sigma", "highlights", "banding"),
        sensor_px=tuple(int(v) for v in args.sensor_px.lower().split("x")) if args.sensor_px else None,
        supersample=args.supersample,
        jitter=not args.plain_reference)
    print(f"report: {bench.write('fidelity.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
