"""What the glTF PBR shading costs per layer (app/render/shading.py): for every bundled scene, the
median time of a layer pass (both backgrounds, MSAA 4, uint8) with the product's shading and with
the same geometry made unlit (base colour only: the floor without lighting), measured in the same
run; the ratio is the shading's share. The time per layer before the PBR change (Lambert plus
Blinn-Phong) is in docs/scenes/README.md, measured against the previous commit."""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

from app.optics import OutputFormat, Rig, VirtualLens, plan_layers
from app.render.gl import create_headless_context
from app.render.layers import LayerRenderer, scene_depth_range_m
from app.render.scene import load_scene
from scripts.make_scenes import SCENES


def _unlit(scene):
    parts = tuple(dataclasses.replace(p, material=dataclasses.replace(p.material, unlit=True)) for p in scene.parts)
    return dataclasses.replace(scene, parts=parts)


def run(bench) -> None:
    bench.section("Shading cost per layer (glTF PBR)")
    ctx = create_headless_context()
    bench.text(f"GL renderer: {ctx.info['GL_RENDERER']}")
    output = OutputFormat(600, 400) if bench.quick else OutputFormat()
    repeat = 2 if bench.quick else 4
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, make in SCENES.items():
            path = Path(tmp) / f"{name}.glb"
            path.write_bytes(make().glb())
            scene = load_scene(path)
            lens = VirtualLens(50.0, 1.8, scene.focus_m, 23.7)
            near, far = scene_depth_range_m(scene, lens, output, ctx=ctx)
            plan = plan_layers(lens, output, Rig(), near_m=near, far_m=far)
            times = {}
            for kind, s in (("pbr", scene), ("unlit", _unlit(scene))):
                with LayerRenderer(ctx, s, output, lens, msaa=4) as r:
                    times[kind] = bench.timeit(lambda: [r.render_layer(plan, layer) for layer in plan.layers],
                                               repeat=repeat) / len(plan.layers)
            rows.append([name, scene.triangle_count, len(scene.parts), len(scene.lights), len(plan.layers),
                         times["pbr"] * 1e3, times["unlit"] * 1e3, times["pbr"] / times["unlit"]])
    ctx.release()
    bench.text(f"{output.width_px} × {output.height_px} px, MSAA 4; times per layer are medians in ms.")
    bench.table(["scene", "triangles", "draw calls", "lights", "layers", "layer, PBR", "layer, unlit",
                 "PBR / unlit"], rows)
