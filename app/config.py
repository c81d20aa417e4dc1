"""The product's one typed configuration.

Sources, later ones overriding earlier ones key by key:

1. the defaults in :data:`SCHEMA`;
2. the system file ``/etc/bokeh-booth/config.toml`` (the appliance image installs it);
3. the operator's overrides, written by the kiosk's settings screen
   (``/var/lib/bokeh-booth/config.toml`` on the appliance, ``~/.config/bokeh-booth/config.toml``
   elsewhere);
4. ``$BOKEH_BOOTH_CONFIG``: a file that replaces 2 and 3 (tests, development).

Every file carries ``schema_version``; unknown sections or keys, wrong types and out-of-range
values are errors that name the file, the key and the value. The schema is data, so the settings
screen is generated from it.
"""

from __future__ import annotations

import datetime
import logging
import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from app.errors import ConfigError, InvalidParameterError
from app.compose.backgrounds import BACKGROUNDS, CLEAN_PLATES_BY_DEFAULT, DEFAULT_BACKGROUNDS
from app.optics.lens import OutputFormat, Rig

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
SYSTEM_CONFIG = Path("/etc/bokeh-booth/config.toml")
APPLIANCE_DATA_DIR = Path("/var/lib/bokeh-booth")          # the data partition (system/paths.toml)
APPLIANCE_OVERRIDES = APPLIANCE_DATA_DIR / "config.toml"
ENV_CONFIG = "BOKEH_BOOTH_CONFIG"
# A settings file holds a few dozen keys; a megabyte is damage (or an attack), not settings.
MAX_FILE_CHARS = 1 << 20


def data_directory(environ: dict | None = None) -> Path:
    """Where pictures, calibration and logs live: the appliance's data partition when it exists,
    else ``$XDG_DATA_HOME/bokeh-booth`` (development machines)."""
    environ = os.environ if environ is None else environ
    if APPLIANCE_DATA_DIR.is_dir():
        return APPLIANCE_DATA_DIR
    base = environ.get("XDG_DATA_HOME") or str(Path(environ.get("HOME", str(Path.home()))) / ".local" / "share")
    return Path(base) / "bokeh-booth"


def gallery_directory(config: "Config", data_dir: Path | None = None) -> Path:
    """``gallery.directory``: empty means ``<data dir>/gallery``; a relative path is relative to the
    data directory (never to the working directory); an absolute one is used as it is. Either
    was checked when the configuration was read (:func:`check_directory_setting`)."""
    configured = config.get("gallery", "directory")
    base = data_dir or data_directory()
    if not configured:
        return base / "gallery"
    path = Path(configured)
    return path if path.is_absolute() else base / path


# Folders of the operating system: a configured directory may not be one of these or lie inside one
# (a relative "../../etc" would otherwise be resolved against the working directory and written to).
SYSTEM_FOLDERS = ("/bin", "/boot", "/dev", "/etc", "/lib", "/lib32", "/lib64", "/libx32", "/proc", "/root",
                  "/run", "/sbin", "/sys", "/usr", "/var", "/opt", "/snap")
# Inside /var, these are the product's own (the appliance's data partition and its logs).
ALLOWED_UNDER_SYSTEM = ("/var/lib/bokeh-booth", "/var/log/bokeh-booth", "/run/media", "/media", "/mnt")


def check_directory_setting(value: str) -> None:
    """A configured directory: empty, a relative path without ``..`` (taken relative to the data
    directory), or an absolute path that is not a system folder (:data:`SYSTEM_FOLDERS`). ``~``
    is not expanded (the kiosk's home is not the operator's): write the absolute path."""
    if not value:
        return
    if "\x00" in value:
        raise ConfigError("a directory may not contain a NUL character")
    path = Path(value)
    if not path.is_absolute():
        if ".." in path.parts or value.startswith("~"):
            raise ConfigError(f"directory {value!r}: a relative directory is relative to the data directory and "
                              "may not use '..' or '~'; give an absolute path instead")
        return
    normal = os.path.normpath(value)
    if normal == "/" or normal in ("/home", "/tmp"):
        raise ConfigError(f"directory {value!r} is a system folder; choose a folder of its own")
    if any(normal == allowed or normal.startswith(allowed + "/") for allowed in ALLOWED_UNDER_SYSTEM):
        return
    for folder in SYSTEM_FOLDERS:
        if normal == folder or normal.startswith(folder + "/"):
            raise ConfigError(f"directory {value!r} is inside the system folder {folder}; choose a folder of its own "
                              f"(e.g. under /var/lib/bokeh-booth or a home folder)")


def calibration_directory(data_dir: Path | None = None) -> Path:
    return (data_dir or data_directory()) / "calibration"


@dataclass(frozen=True)
class Setting:
    """One configurable value: its type, default, allowed range or choices, and what it means."""

    key: str
    type: type
    default: Any
    doc: str
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple | None = None
    operator_editable: bool = True
    validate: Callable[[Any], None] | None = None     # a further check (raises ConfigError)
    pattern: str | None = None          # a string value must match this regular expression whole

    def check(self, value, where: str):
        if self.type is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if self.type is float and isinstance(value, str) and value.strip().lower() in ("inf", "infinity"):
            value = math.inf
        if isinstance(value, bool) != (self.type is bool) or not isinstance(value, self.type):
            raise ConfigError(f"{where}: {self.key} must be {self.type.__name__}, got {value!r}")
        if self.type is float and math.isnan(value):
            raise ConfigError(f"{where}: {self.key} must not be NaN")
        if self.minimum is not None and value < self.minimum:
            raise ConfigError(f"{where}: {self.key} = {value!r} is below the minimum {self.minimum:g}")
        if self.maximum is not None and value > self.maximum:
            raise ConfigError(f"{where}: {self.key} = {value!r} is above the maximum {self.maximum:g}")
        if self.choices is not None and value not in self.choices:
            raise ConfigError(f"{where}: {self.key} = {value!r} is not one of {', '.join(map(str, self.choices))}")
        if self.validate is not None:
            try:
                self.validate(value)
            except ConfigError as e:
                raise ConfigError(f"{where}: {e}") from e
        if self.pattern is not None and not re.fullmatch(self.pattern, value):
            raise ConfigError(f"{where}: {self.key} = {value!r} is not a valid name ({self.pattern_doc()})")
        return value

    def pattern_doc(self) -> str:
        return f"letters, digits and {' '.join(sorted(set(self.pattern) & set('._:-/')))}" if self.pattern else ""


def _check_pin_hash(value: str) -> None:
    from app.pin_hash import check_pin_hash_setting

    check_pin_hash_setting(value)


def _section(*settings: Setting) -> dict[str, Setting]:
    return {s.key: s for s in settings}


_RIG = Rig()


def _language_codes() -> tuple[str, ...]:
    """The kiosk's languages: English (its texts' own) and every translation in
    ``assets/translations/bokeh_booth_<code>.ts`` (a dropped file adds its code here)."""
    from app.resources import assets_dir

    found = {p.stem.removeprefix("bokeh_booth_") for p in (assets_dir() / "translations").glob("bokeh_booth_*.ts")}
    return ("en", *sorted(found - {"en"}))
_OUTPUT = OutputFormat()
# Names that go into the generated sway configuration verbatim: no spaces, quotes or newlines.
_CONNECTOR = r"[A-Za-z0-9._-]+"
_INPUT_ID = r"[A-Za-z0-9._:/-]+"

SCHEMA: dict[str, dict[str, Setting]] = {
    "rig": _section(
        Setting("lens_focal_mm", float, _RIG.lens_focal_mm, "Focal length of the real lens (mm)", 5, 800),
        Setting("lens_f_number", float, _RIG.lens_f_number, "f-number the real lens is used at", 0.7, 64),
        Setting("min_focus_m", float, _RIG.min_focus_m, "Minimum focus distance of the real lens, from the sensor (m)", 0.01, 100),
        Setting("sensor_to_screen_mm", float, _RIG.sensor_to_screen_mm, "Sensor-to-screen distance d_IS, measured (mm)", 20, 20000),
        Setting("screen_pitch_mm", float, _RIG.screen_pitch_mm, "Pixel pitch of the secondary display (mm)", 0.01, 5),
        Setting("screen_px_per_output_px", float, _RIG.screen_px_per_output_px,
                "Display pixels per output pixel (0: fill the camera's view)", 0, 16),
        Setting("screen_width_px", int, _RIG.screen_width_px, "Secondary display width (px)", 64, 16384),
        Setting("screen_height_px", int, _RIG.screen_height_px, "Secondary display height (px)", 64, 16384),
        Setting("sensor_width_mm", float, _RIG.sensor_width_mm, "Width of the real camera's sensor (mm)", 1, 100),
        Setting("sensor_height_mm", float, _RIG.sensor_height_mm, "Height of the real camera's sensor (mm)", 1, 100),
    ),
    "devices": _section(
        Setting("camera", str, "virtual", "Camera backend", choices=("virtual", "gphoto2", "gphoto2-virtual", "libcamera")),
        Setting("focus", str, "virtual", "Focus backend", choices=("virtual", "tic", "libcamera")),
        Setting("display", str, "virtual", "Secondary display backend", choices=("virtual", "qt")),
        Setting("i2c_bus", int, 1, "I²C bus number of the Tic focus controller (/dev/i2c-N)", 0, 255),
        Setting("tic_address", int, 14, "7-bit I²C address of the Tic", 8, 119),
        Setting("display_screen", str, "", "Screen for the secondary display: name or index; empty = the second screen"),
        # The appliance's monitors by connector (sway's output names, `swaymsg -t get_outputs`;
        # /sys/class/drm/card*-NAME); the sway session is generated from these at every start.
        Setting("ui_output", str, "HDMI-A-1", "Connector of the touchscreen monitor (the visitor's UI), e.g. HDMI-A-1",
                pattern=_CONNECTOR),
        Setting("layer_output", str, "HDMI-A-2", "Connector of the layer display the camera photographs, e.g. HDMI-A-2",
                pattern=_CONNECTOR),
        Setting("touch_input", str, "type:touch", "The touchscreen as sway names it (`swaymsg -t get_inputs`: an "
                "identifier, or type:touch for every touchscreen); mapped to the UI's monitor",
                pattern=_INPUT_ID),
        Setting("layer_idle_frame", str, "black", "What the layer display shows between shots: black, or the pixel test "
                "pattern (installation: any scaling or colour change on the way to the panel shows in it)",
                choices=("black", "test-pattern")),
        Setting("display_timeout_s", float, 5.0, "Longest wait for the layer display to show a frame before the shot "
                "fails (s); raise it only for slow software rendering (an emulator)", 0.5, 600,
                operator_editable=False),
        Setting("display_settle_s", float, 0.1, "Wait after the frame is swapped before the capture (s)", 0, 5),
        Setting("focus_travel_steps", int, 4800, "Motor steps from the infinity stop to the close-focus stop", 10, 10_000_000),
        Setting("helicoid_steps_per_mm", float, 600.0, "Motor steps per mm of lens extension (nominal, before calibration)", 1, 1_000_000),
        Setting("backlash_steps", int, 12, "Backlash of the focus drive (nominal, before calibration)", 0, 100_000),
        # The camera's timing (app.hardware.camera.base.CameraTiming): what the shooting screen's
        # time estimate and the virtual rig's camera use. Defaults: the virtual camera's model;
        # figures gphoto2 users report for real bodies are in the shot benchmark's report.
        Setting("camera_shutter_lag_s", float, 0.12, "Camera: trigger to exposure start (s)", 0, 10),
        Setting("camera_download_overhead_s", float, 0.35, "Camera: fixed time per downloaded file (s)", 0, 30),
        Setting("camera_download_mb_per_s", float, 12.0, "Camera: download rate over USB (MB/s)", 0.1, 1000),
        Setting("camera_buffered", bool, True, "Camera: buffers captures (motor and display work during a download)"),
    ),
    "shot": _section(
        Setting("background_1", str, DEFAULT_BACKGROUNDS[0], "First matting background", choices=tuple(BACKGROUNDS)),
        Setting("background_2", str, DEFAULT_BACKGROUNDS[1], "Second matting background", choices=tuple(BACKGROUNDS)),
        Setting("clean_plates", bool, CLEAN_PLATES_BY_DEFAULT, "Photograph clean background plates at each focus (twice the photos; measured better mattes)"),
        Setting("reuse_plates", bool, True, "Reuse clean plates photographed while idle (checked at each shot; half the photos)"),
        Setting("plate_check_in_layer", bool, True, "Check stored plates on the first layer's empty area (a check photo only where it has too little)"),
        Setting("plate_max_age_h", float, 4.0, "Photograph the stored clean plates again after this long (h)", 0.01, 10_000),
        Setting("sigma_px", float, _OUTPUT.sigma_px, "COC step between layers (output px)", 0.5, 50),
        Setting("ldot", float, _OUTPUT.ldot, "Dissolve width between layers (layers)", 0.0, 1.0),
        Setting("width_px", int, _OUTPUT.width_px, "Output width (px)", 16, 8192),
        Setting("height_px", int, _OUTPUT.height_px, "Output height (px)", 16, 8192),
    ),
    # Issue 12's measures beyond the paper (app.shoot.fidelity), each off-able for comparison.
    "fidelity": _section(
        Setting("dither", bool, True, "Dither each layer by one 8-bit code before the display (no contour rings)"),
        Setting("scene_seams", bool, True, "Layer boundaries moved into gaps of the scene's depth"),
        Setting("seam_tolerance_layers", float, 0.25, "How far a boundary may move (layers): COC error at most (0.5 + this) sigma", 0.0, 0.5),
        Setting("seam_dissolve", bool, True, "Where a surface crosses a boundary, the paper's cross-fade into both layers "
                "(off: a clean cut, which the seam fill closes; with scene_seams)"),
        Setting("seam_dissolve_wide_only", bool, True, "The cross-fade only where the surface crossing the boundary "
                "is mostly wide (walls, floors, spheres), a clean cut where it is mostly near silhouettes (leaves)"),
        Setting("content_coc", bool, True, "Each layer photographed at the blur of what the scene shows in it (its median COC, "
                "weighted by its light), not its centre's (with scene_seams)"),
        Setting("digital_in_focus", bool, True, "Layers under digital_coc_px of blur composited from the renderer, not photographed"),
        Setting("digital_coc_px", float, 1.0, "COC radius below which a layer is composited digitally (output px)", 0.0, 5.0),
        Setting("digital_pinhole_interior", bool, False, "Inside a digital layer's surfaces its colour is the pin-hole render's at the output's size where its COC is under a quarter pixel (the supersampled render's from half a pixel, and at edges); off: the supersampled render's, nearer the pixels' true means"),
        Setting("digital_jitter_views", int, 8, "A digital layer is the mean of this many renders, each pixel sampled at another point of its area with textures read finer (its shading's area mean, as the reference integrates it); 0 or 1: one render", 0, 64),
        Setting("digital_texture_filter", bool, True, "A digital layer's textures filtered for the output's pixel, as the renderer does at the picture's size (off: one mip level finer, from its supersampling)"),
        Setting("display_fine_textures", bool, True, "A photographed layer's frames read their roughness and normal textures as finely as the reference does (1/32 of an output pixel, isotropically; the camera's blur averages their shading), not filtered for the display's pixel"),
        Setting("highlight_brackets", bool, True, "Light above the display's white shown as extra frames with longer exposure"),
        Setting("max_highlight_exposure", float, 64.0, "Longest highlight exposure, times the shot's", 1.0, 1024.0),
        Setting("layer_support", bool, True, "Zero each layer's matte where the renderer drew nothing of it (no matting leak)"),
        Setting("seamless_preview", bool, True, "Focus preview by the seamless layered gather (off: the plain gather, which shows contour rings)"),
        Setting("shared_highlight", bool, True, "One highlight frame per bracketed layer (the layer's own excess), not one per background"),
        Setting("highlight_support", bool, True, "Merge a highlight photo only where its content can reach (no amplified camera noise elsewhere)"),
        Setting("highlight_gain_max_excess", float, 3.0, "Layers at most this far over white (x white) shown at their own gain, not bracketed (0: always bracket)", 0.0, 64.0),
        Setting("highlight_ladder_weight", float, 8.0, "A bracketed layer whose highlight photo would be scaled up more than this gets "
                "more frames: the first carries its light up to this many whites over white, the next the rest (0: one frame)", 0.0, 1024.0),
        Setting("hide_interiors", bool, True, "A layer does not draw the inside of an object cut open at its front end"),
        Setting("seam_fill", bool, True, "Where a surface crosses a seam, the back layer repeats it behind the front layer's blurred edge (when surface_join is off)"),
        Setting("surface_join", bool, False, "Where a surface crosses a seam, its slices are added in the blend instead of laid over each other, at every sigma; such seams are clean cuts"),
        Setting("surface_join_below_sigma_px", float, 2.5, "Join surfaces (as surface_join) where sigma, scaled to a picture 1203 px wide, is at most this; 0 = only with surface_join", 0.0, 50.0),
    ),
    # How a shot spends memory and time (app.shoot.performance), each off-able for comparison.
    "performance": _section(
        Setting("digital_render_bands", int, 8, "A digital layer is rendered in this many bands (smaller render "
                "targets; 1: all at once)", 1, 64, operator_editable=False),
        Setting("free_render_targets", bool, True, "Free the layer renderer's targets once a layer's frames are read "
                "back unless the next layer is photographed too, and the digital renderer after the last digital "
                "layer", operator_editable=False),
        Setting("allocator_mmap_threshold_mb", float, 4.0, "Memory blocks at least this large get their own map, "
                "returned when freed (0: the C library's default, which lets the heap keep them)", 0.0, 32.0,
                operator_editable=False),
        Setting("parallel_kernels", bool, False, "The compositor's kernels use several threads (slower on a "
                "busy 2-core machine: they wait for each other)", operator_editable=False),
        Setting("threaded_after_last_capture", bool, True, "The work left after the last photo (its layer's "
                "matte and blend, the picture) uses several threads: nothing else of the shot runs then",
                operator_editable=False),
        Setting("render_ahead", bool, True, "The next layer is rendered before this layer's last photo, while "
                "the previous photo downloads, not after it", operator_editable=False),
        Setting("keep_look", bool, True, "The station keeps the last look's plan, digital layers and seam-fill "
                "masks, and the next shot of the same scene and look reuses them", operator_editable=False),
        Setting("digital_on_own_thread", bool, True, "A shot's digital in-focus layers are rendered on a thread "
                "of their own beside the photos, not between two layers' photos", operator_editable=False),
        Setting("half_float_display", bool, True, "The photographed layers' frames are rendered through 16-bit "
                "float targets (half the memory; finer than a code of the 8-bit frames)", operator_editable=False),
    ),
    "kiosk": _section(
        Setting("idle_return_s", float, 90.0, "Back to the attract loop after this long without a touch (s)", 10, 3600),
        Setting("language", str, "en", "Language each visitor starts in (a visitor can change it on the first screen)",
                choices=_language_codes()),
        Setting("development", bool, False, "Both windows on one screen, as ordinary windows", operator_editable=False),
        Setting("operator_pin_hash", str, "", "Salted hash of the operator PIN (set from the operator screen)",
                operator_editable=False, validate=_check_pin_hash),
    ),
    "gallery": _section(
        Setting("directory", str, "", "Where pictures are stored: empty = the data directory's gallery/; a relative "
                "path is relative to the data directory; never a system folder", operator_editable=False,
                validate=check_directory_setting),
        Setting("budget_mb", float, 4096.0, "Disk space the gallery may use (MB)", 10, 10_000_000),
    ),
}


@dataclass
class Config:
    """Validated values: ``config.get("rig", "lens_focal_mm")``; ``config.rig()`` as a :class:`Rig`."""

    values: dict[str, dict[str, Any]]
    sources: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)   # settings files that were set aside

    def get(self, section: str, key: str):
        try:
            return self.values[section][key]
        except KeyError as e:
            raise ConfigError(f"no setting {section}.{key}") from e

    def rig(self) -> Rig:
        return Rig(**self.values["rig"])

    def with_overrides(self, section: str, **overrides) -> "Config":
        """A copy with some values changed (validated like a file's)."""
        values = {name: dict(items) for name, items in self.values.items()}
        for key, value in overrides.items():
            if value is None:
                continue
            setting = SCHEMA[section].get(key)
            if setting is None:
                raise ConfigError(f"unknown setting {section}.{key}")
            values[section][key] = setting.check(value, "override")
        return Config(values, self.sources + [f"overrides of [{section}]"], list(self.problems))


def defaults() -> dict[str, dict[str, Any]]:
    return {name: {key: s.default for key, s in section.items()} for name, section in SCHEMA.items()}


def parse(text: str, where: str) -> dict[str, dict[str, Any]]:
    """Parse and validate one TOML document (all of its keys are optional)."""
    if len(text) > MAX_FILE_CHARS:
        raise ConfigError(f"{where}: {len(text)} characters, more than a settings file may have ({MAX_FILE_CHARS})")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{where}: not valid TOML: {e}") from e
    except RecursionError:
        # tomllib's parser recurses once per nesting level: 100 000 nested arrays exhaust Python's stack.
        raise ConfigError(f"{where}: not valid TOML: nested too deeply") from None
    version = data.pop("schema_version", None)
    if version is None:
        raise ConfigError(f"{where}: schema_version is missing (this software reads version {SCHEMA_VERSION})")
    if type(version) is not int or version != SCHEMA_VERSION:       # not true, not 1.0
        raise ConfigError(f"{where}: schema_version {version!r} is not {SCHEMA_VERSION}, the one this software reads")
    result: dict[str, dict[str, Any]] = {}
    for name, items in data.items():
        if name not in SCHEMA:
            raise ConfigError(f"{where}: unknown section [{name}] (known: {', '.join(SCHEMA)})")
        if not isinstance(items, dict):
            raise ConfigError(f"{where}: {name} must be a section, got {items!r}")
        for key, value in items.items():
            setting = SCHEMA[name].get(key)
            if setting is None:
                raise ConfigError(f"{where}: unknown key {name}.{key} (known: {', '.join(SCHEMA[name])})")
            result.setdefault(name, {})[key] = setting.check(value, f"{where}: [{name}]")
    return result


def default_override_path() -> Path:
    if APPLIANCE_OVERRIDES.parent.is_dir() and os.access(APPLIANCE_OVERRIDES.parent, os.W_OK):
        return APPLIANCE_OVERRIDES
    return Path(os.environ.get("XDG_CONFIG_HOME", Path.home() / ".config")) / "bokeh-booth" / "config.toml"


def load(paths: list[Path] | None = None, *, set_aside_broken_overrides: bool = False) -> Config:
    """Defaults, then each existing file of ``paths`` (default: see the module docstring).

    ``set_aside_broken_overrides`` (the kiosk): an operator override file that does not parse or
    validate does not stop the station. It is renamed ``config.toml.broken-<UTC time>``, the error
    is logged and kept in ``config.problems``, and the station runs on the other files; a broken
    system file is still an error (the image is broken, not a setting).
    """
    default_paths = paths is None
    if paths is None:
        env = os.environ.get(ENV_CONFIG)
        paths = [Path(env)] if env else [SYSTEM_CONFIG, default_override_path()]
        if env and not Path(env).is_file():
            raise ConfigError(f"${ENV_CONFIG} names {env}, which is not a file")
    overrides = default_override_path() if default_paths else None
    values = defaults()
    sources = ["defaults"]
    problems: list[str] = []
    for path in paths:
        path = Path(path)
        if not path.is_file():
            continue
        try:
            _check_file_permissions(path)
            try:
                text = path.read_text(encoding="utf-8")
            except (OSError, UnicodeDecodeError) as e:
                raise ConfigError(f"{path}: cannot be read: {e}") from e
            parsed = parse(text, str(path))
            candidate = {name: dict(items) for name, items in values.items()}
            for name, items in parsed.items():
                candidate[name].update(items)
            Config(candidate).rig()
        except ConfigError as e:
            if not (set_aside_broken_overrides and overrides is not None and path == overrides):
                raise
            problems.append(_set_aside(path, e))
            continue
        except InvalidParameterError as e:   # the rig's own cross-field checks (d_IS >= 4f, ...)
            error = ConfigError(f"{path}: the [rig] section is inconsistent: {e}")
            if not (set_aside_broken_overrides and overrides is not None and path == overrides):
                raise error from e
            problems.append(_set_aside(path, error))
            continue
        values = candidate
        sources.append(str(path))
    return Config(values, sources, problems)


def load_config(config_file: str | Path | None = None, *, set_aside_broken_overrides: bool = False) -> Config:
    """The configuration a command runs with: ``config_file`` alone where one is named (it must
    exist), else the system and operator files (:func:`load`)."""
    if not config_file:
        return load(None, set_aside_broken_overrides=set_aside_broken_overrides)
    path = Path(config_file)
    if not path.is_file():
        raise InvalidParameterError(f"--config {config_file}: no such file")
    return load([path], set_aside_broken_overrides=set_aside_broken_overrides)


def _check_file_permissions(path: Path) -> None:
    """Refuse a settings file anyone on the machine may change (it holds the operator PIN's hash
    and where pictures go); warn about one its group may change."""
    import stat

    try:
        mode = path.stat().st_mode
    except OSError as e:
        raise ConfigError(f"{path}: cannot be read: {e}") from e
    if mode & stat.S_IWOTH:
        raise ConfigError(f"{path}: refused: the file is world-writable (mode {stat.S_IMODE(mode):o}), so anyone on "
                          f"this machine could change the station's settings", remedy=f"chmod o-w {path}")
    if mode & stat.S_IWGRP:
        log.warning("%s is group-writable (mode %o): its group can change the station's settings",
                    path, stat.S_IMODE(mode))


def _set_aside(path: Path, error: ConfigError) -> str:
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    aside = path.with_name(f"{path.name}.broken-{stamp}")
    try:
        os.replace(path, aside)
        where = f"moved to {aside}"
    except OSError as e:
        where = f"could not be moved aside ({e})"
    message = f"the operator's settings file was ignored: {error}; {where}; running on the other settings"
    log.error("%s", message)
    return message


def to_toml(values: dict[str, dict[str, Any]]) -> str:
    """Write values as a TOML document (for the operator's override file)."""
    lines = [f"schema_version = {SCHEMA_VERSION}"]
    for name, items in values.items():
        if not items:
            continue
        lines.append(f"\n[{name}]")
        for key, value in items.items():
            if isinstance(value, bool):
                text = "true" if value else "false"
            elif isinstance(value, str):
                text = '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
            elif isinstance(value, float) and math.isinf(value):
                text = "inf"
            else:
                text = repr(value)
            lines.append(f"{key} = {text}")
    return "\n".join(lines) + "\n"
