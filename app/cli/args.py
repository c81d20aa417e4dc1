"""The flags several commands share, their value parsers, and what they turn into.

A bad value is an ``argparse.ArgumentTypeError`` (usage message, exit status 2); a look or a
configuration that the flags leave incomplete is an ``InvalidParameterError`` (also exit 2).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from app import config as configuration
from app.errors import InvalidParameterError
from app.optics.lens import OutputFormat, Rig, VirtualLens

# The virtual rigs app.hardware.virtual.rig.VirtualRigModel.preset knows (kept here so that
# ``--help`` does not import the simulation).
VIRTUAL_RIGS = ("ideal", "realistic", "aberrated")


# ------------------------------------------------------------------------------ value parsers
MAX_FINITE_DISTANCE_M = 1.0e6


def distance_m(text: str) -> float:
    """A distance in metres; ``inf`` allowed (an open background)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a distance in metres: {text!r}") from None
    if math.isnan(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"a distance must be positive, got {text!r}")
    if math.isfinite(value) and value > MAX_FINITE_DISTANCE_M:
        # Beyond this every lens is focused at infinity; a finite 1e300 m planned "centre 1e300 m".
        raise argparse.ArgumentTypeError(f"a distance beyond {MAX_FINITE_DISTANCE_M:g} m is infinity for any lens: "
                                         f"give inf, got {text!r}")
    return value


def positive(kind: Callable):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a {kind.__name__}: {text!r}") from None
        if not (value > 0) or (isinstance(value, float) and math.isinf(value)):
            raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text!r}")
        return value
    parse.__name__ = kind.__name__
    return parse


def size_px(text: str) -> tuple[int, int]:
    """A ``WIDTHxHEIGHT`` flag value (``--sensor-px 3008x2000``)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"sizes must be positive, got {text!r}")
    return w, h


def fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be between 0 and 1, got {text!r}")
    return value


# ------------------------------------------------------------------------------ shared flags
def add_config_argument(parser) -> None:
    parser.add_argument("--config", help="configuration file (instead of the system and operator files)")


def add_virtual_rig_argument(parser, *, default: str | None, help: str) -> None:
    parser.add_argument("--virtual-rig", default=default, choices=VIRTUAL_RIGS, help=help)


def add_sensor_px_argument(parser) -> None:
    parser.add_argument("--sensor-px", type=size_px, help="virtual camera resolution WxH (default 3008x2000)")


def add_look_arguments(parser: argparse.ArgumentParser, *, scene: bool = True) -> None:
    """The flags every picture-making command shares: look, output, rig, scene or depth range."""
    look = parser.add_argument_group("look (the virtual lens)")
    look.add_argument("--preset", help="a look from assets/presets/looks.json (lens flags override it)")
    look.add_argument("--lens-mm", type=positive(float), help="focal length of the virtual lens (mm)")
    look.add_argument("--f-number", type=positive(float), help="f-number of the virtual lens")
    look.add_argument("--focus-m", type=distance_m, help="focus distance (m); default: the scene's")
    look.add_argument("--sensor-width-mm", type=positive(float), help="virtual sensor width (mm, default 36)")
    out = parser.add_argument_group("output")
    out.add_argument("--width", type=positive(int), help="output width (px, default 1203)")
    out.add_argument("--height", type=positive(int), help="output height (px, default 800)")
    out.add_argument("--sigma-px", type=positive(float), help="COC step between layers (output px, default 5)")
    out.add_argument("--ldot", type=fraction, help="dissolve width in layers (default 0.25)")
    rig = parser.add_argument_group("rig (default: from the configuration)")
    add_config_argument(rig)
    rig.add_argument("--rig-distance-mm", type=positive(float), help="sensor-to-screen distance d_IS (mm)")
    rig.add_argument("--rig-lens-mm", type=positive(float), help="focal length of the real lens (mm)")
    rig.add_argument("--rig-f-number", type=positive(float), help="f-number of the real lens")
    rig.add_argument("--screen-pitch-mm", type=positive(float), help="display pixel pitch (mm)")
    depth = parser.add_argument_group("scene")
    if scene:
        depth.add_argument("--scene", help="a bundled scene name or a .glb/.gltf file")
    depth.add_argument("--near-m", type=distance_m, help="nearest depth (m), for a plan without a scene")
    depth.add_argument("--far-m", type=distance_m, help="farthest depth (m, 'inf' for an open background)")


# ------------------------------------------------------------------------- what flags become
def config_from_args(args, *, set_aside_broken_overrides: bool = False) -> configuration.Config:
    return configuration.load_config(getattr(args, "config", None),
                                     set_aside_broken_overrides=set_aside_broken_overrides)


def rig_from_args(args, config: configuration.Config) -> Rig:
    return config.with_overrides(
        "rig", sensor_to_screen_mm=args.rig_distance_mm, lens_focal_mm=args.rig_lens_mm,
        lens_f_number=args.rig_f_number, screen_pitch_mm=args.screen_pitch_mm).rig()


def output_from_args(args, config: configuration.Config) -> OutputFormat:
    def pick(flag, key):
        if flag is None:
            return config.get("shot", key)
        # A flag obeys the configuration's range for its setting, as a settings file does.
        name = {"width_px": "--width", "height_px": "--height", "sigma_px": "--sigma-px", "ldot": "--ldot"}[key]
        return configuration.SCHEMA["shot"][key].check(flag, name)

    return OutputFormat(width_px=pick(args.width, "width_px"), height_px=pick(args.height, "height_px"),
                        sigma_px=pick(args.sigma_px, "sigma_px"), ldot=pick(args.ldot, "ldot"))


def lens_from_args(args, *, default_focus_m: float | None = None) -> VirtualLens:
    """The virtual lens: a preset, then explicit flags over it."""
    focal, f_number, sensor = None, None, 36.0
    if args.preset:
        from app.optics.presets import get_look

        look = get_look(args.preset)
        focal, f_number, sensor = look.focal_mm, look.f_number, look.sensor_width_mm
    focal = args.lens_mm if args.lens_mm is not None else focal
    f_number = args.f_number if args.f_number is not None else f_number
    sensor = args.sensor_width_mm if args.sensor_width_mm is not None else sensor
    focus = args.focus_m if args.focus_m is not None else default_focus_m
    missing = [flag for flag, value in (("--lens-mm", focal), ("--f-number", f_number), ("--focus-m", focus))
               if value is None]
    if missing:
        raise InvalidParameterError(
            f"the look is incomplete: give --preset or {', '.join(missing)}"
            + (" (or a --scene with a recommended focus)" if "--focus-m" in missing else ""))
    return VirtualLens(focal_mm=focal, f_number=f_number, focus_m=focus, sensor_width_mm=sensor)


def scene_and_lens_from_args(args):
    """The scene (loaded) and the look at its recommended focus unless --focus-m says otherwise:
    ``(scene, lens, output format, config)``."""
    from app.render.scene import load_scene, resolve_scene

    if not args.scene:
        raise InvalidParameterError("--scene is required")
    config = config_from_args(args)
    scene = load_scene(resolve_scene(args.scene))
    lens = lens_from_args(args, default_focus_m=scene.focus_m)
    return scene, lens, output_from_args(args, config), config
