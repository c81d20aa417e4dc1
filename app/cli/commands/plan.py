"""``python -m app plan``: the layer plan for a look and a scene, as a table or JSON."""

from __future__ import annotations

import json
import math

from app.cli.args import add_look_arguments, config_from_args, lens_from_args, output_from_args, rig_from_args
from app.errors import InvalidParameterError

HELP = "print the layer plan for a look and a scene"


def add_arguments(parser) -> None:
    add_look_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument("--strict", action="store_true", help="exit 1 when a layer is not feasible on this rig")


def plan_from_args(args):
    """Everything ``plan`` (and the commands built on it) needs: ``(plan, scene or None, config)``."""
    from app.optics.plan import plan_layers

    config = config_from_args(args)
    rig = rig_from_args(args, config)
    output = output_from_args(args, config)
    scene = None
    if getattr(args, "scene", None):
        from app.render.scene import load_scene, resolve_scene

        from app import assembly
        from app.shoot.fidelity import plan_for_scene

        scene = load_scene(resolve_scene(args.scene))
        lens = lens_from_args(args, default_focus_m=scene.focus_m)
        # As a shot plans it: depth range and scene-aware seams from the pin-hole depth map.
        plan = plan_for_scene(scene, lens, output, rig, assembly.fidelity_options(config), near_m=args.near_m,
                              far_m=args.far_m)
        return plan, scene, config
    else:
        lens = lens_from_args(args)
        if args.near_m is None:
            raise InvalidParameterError("give --scene, or --near-m (and --far-m) for a plan without a scene")
        near, far = args.near_m, args.far_m if args.far_m is not None else math.inf
    return plan_layers(lens, output, rig, near_m=near, far_m=far), scene, config
def format_plan_table(plan) -> str:
    def metres(mm: float) -> str:
        return "inf" if math.isinf(mm) else f"{mm / 1000:.3f}"

    lens = plan.lens
    lines = [
        f"virtual lens {lens.focal_mm:g} mm f/{lens.f_number:g} focused at {lens.focus_m:g} m "
        f"({lens.sensor_width_mm:g} mm sensor), output {plan.output.width_px}x{plan.output.height_px}, "
        f"sigma {plan.output.sigma_px:g} px, ldot {plan.output.ldot:g}",
        f"rig: {plan.rig.lens_focal_mm:g} mm f/{plan.rig.lens_f_number:g}, d_IS {plan.rig.sensor_to_screen_mm:g} mm, "
        f"screen pitch {plan.rig.screen_pitch_mm:g} mm; scene {plan.near_mm / 1000:.3f} m to {metres(plan.far_mm)} m; "
        f"layer of infinity {plan.layer_of_infinity:.2f}",
        f"{len(plan.layers)} layers, front-most first:",
        f"{'layer':>5} {'front m':>8} {'centre m':>8} {'back m':>8} {'fade to m':>9} {'COC px':>7} "
        f"{'focus m':>8} {'scale':>7}  feasible",
    ]
    for layer in plan.layers:
        f = layer.focus
        focus = f"{f.focus_from_sensor_mm / 1000:8.3f}" if f.feasible else f"{'-':>8}"
        scale = f"{f.scale:7.4f}" if f.feasible else f"{'-':>7}"
        lines.append(
            f"{layer.index:>5} {metres(layer.front_mm):>8} {metres(layer.centre_mm):>8} {metres(layer.back_mm):>8} "
            f"{metres(layer.transitive_end_mm):>9} {layer.coc_px:7.2f} {focus} {scale}  "
            + ("yes" if f.feasible else f"NO: {f.reason}"))
    lines.append("(focus m: physical focus from the sensor, as the lens's focus scale reads)")
    return "\n".join(lines)


def run(args) -> int:
    plan, _, _ = plan_from_args(args)
    if args.json:
        print(json.dumps(plan.to_json(), indent=2, allow_nan=False))
    else:
        print(format_plan_table(plan))
    return 0 if plan.feasible or not args.strict else 1
