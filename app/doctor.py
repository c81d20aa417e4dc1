"""``python -m app doctor``: what this station has, and what to do about what is missing.

Each check looks at one thing (cameras per backend, I²C buses, the Tic focus controller, screens,
OpenGL, the configuration, the gallery folder, calibration) and says ``ok``, ``warning`` or
``missing``, what it found, and a remedy line. A check is *essential* when the configured
backends need it (``devices.camera = "gphoto2"`` makes the gphoto2 camera essential, and so on);
the doctor passes (exit status 0) when every essential check is ``ok``. With the default,
virtual configuration only OpenGL and the gallery folder are essential.

Device paths are injectable (``i2c_glob``, ``open_i2c_bus``), and :func:`probe_tic` takes any
bus with smbus2's ``i2c_rdwr``, so the same probe runs against the real bus and against the
Tic emulator in tests. The screen check runs Qt in a child process: Qt aborts a process that
cannot reach its display server, and the doctor must still report.
"""

from __future__ import annotations

import errno
import glob as globbing
import json
import os
import re
import shutil
import struct
import subprocess
import sys
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

from app.assembly import gallery_budget_bytes
from app.config import data_directory, gallery_directory
from app.errors import DisplayError

OK, WARNING, MISSING = "ok", "warning", "missing"
STATUSES = (OK, WARNING, MISSING)

MIN_FREE_BYTES = 500 * 1024 * 1024                   # below this the gallery soon refuses pictures
SCREEN_PROBE_TIMEOUT_S = 30.0
TRANSIENT_RETRIES = 2                               # extra tries of a Tic probe after EIO/ETIMEDOUT/EAGAIN

_I2C_GROUP_REMEDY = ("install system/udev/70-bokeh-booth.rules (group i2c, mode 0660) and add the "
                     "user to the i2c group (sudo usermod -aG i2c $USER; log in again)")
_GPHOTO2_REMEDY = ("connect the camera by USB and switch it on (PTP/'PC connect' mode); make sure "
                   "gvfs-gphoto2-volume-monitor is masked so it does not hold the camera, and that the "
                   "user is in the plugdev group (system/udev/70-bokeh-booth.rules)")
_LIBCAMERA_REMEDY = ("on a Raspberry Pi: Raspberry Pi OS provides python3-picamera2 (sudo apt install "
                     "python3-picamera2; it is not on PyPI for this machine); check the camera ribbon cable")


@dataclass(frozen=True)
class Check:
    """One finding: ``status`` is ok, warning or missing; ``remedy`` says what to do (empty if ok)."""

    name: str
    status: str
    summary: str
    remedy: str = ""
    essential: bool = False
    details: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.status not in STATUSES:
            raise ValueError(f"a check's status is one of {STATUSES}, got {self.status!r}")


@dataclass
class DoctorReport:
    checks: list[Check]

    @property
    def ok(self) -> bool:
        """Every check the configured backends need passed."""
        return all(check.status == OK for check in self.checks if check.essential)

    def check(self, name: str) -> Check:
        for check in self.checks:
            if check.name == name:
                return check
        raise KeyError(f"no check named {name!r}; checks: {', '.join(c.name for c in self.checks)}")

    def to_json(self) -> dict:
        return {"ok": self.ok, "checks": [asdict(check) for check in self.checks]}

    def format(self) -> str:
        width = max(len(check.name) for check in self.checks)
        lines = []
        for check in self.checks:
            tag = {OK: "ok", WARNING: "WARNING", MISSING: "MISSING"}[check.status]
            need = "" if check.essential or check.status == OK else "  (not needed by this configuration)"
            lines.append(f"{tag:>8}  {check.name:<{width}}  {check.summary}{need}")
            if check.remedy and check.status != OK:
                lines.append(f"{'':>8}  {'':<{width}}  -> {check.remedy}")
        essential = [c for c in self.checks if c.essential]
        failed = [c.name for c in essential if c.status != OK]
        lines.append("")
        lines.append(f"all {len(essential)} checks the configuration needs passed" if not failed
                     else f"{len(failed)} of {len(essential)} checks the configuration needs failed: {', '.join(failed)}")
        return "\n".join(lines)


# ------------------------------------------------------------------------------- cameras
def check_cameras(config, *, find_cameras: Callable[[], list[dict]] | None = None) -> list[Check]:
    """One check per camera backend, from :func:`app.hardware.camera.discovery.find_cameras`."""
    if find_cameras is None:
        from app.hardware.camera.discovery import find_cameras
    configured = config.get("devices", "camera")
    entries = find_cameras()
    checks = []
    remedies = {"gphoto2": _GPHOTO2_REMEDY, "libcamera": _LIBCAMERA_REMEDY,
                "gphoto2-virtual": "pip install gphoto2 (it ships libgphoto2 and its virtual camera)"}
    for backend in ("gphoto2", "libcamera", "gphoto2-virtual"):
        found = [e for e in entries if e.get("backend") == backend]
        cameras = [e for e in found if e.get("available")]
        essential = configured == backend
        name = f"camera: {backend}"
        if cameras:
            described = "; ".join(" ".join(str(e[k]) for k in ("model", "port", "location") if e.get(k))
                                  + (f" ({e['note']})" if e.get("note") else "") for e in cameras)
            checks.append(Check(name, OK, f"{len(cameras)} found: {described}", essential=essential,
                                details={"cameras": cameras}))
        else:
            reason = "; ".join(e.get("reason", "not available") for e in found) or "not reported by discovery"
            checks.append(Check(name, MISSING, reason, remedy=remedies[backend], essential=essential,
                                details={"entries": found}))
    return checks


# ------------------------------------------------------------------------- I²C and the Tic
@dataclass(frozen=True)
class TicProbe:
    """What answered a read of the Tic's variables 0x00..0x03 (operation state, flags, errors)."""

    answered: bool
    operation_state: int | None = None
    misc_flags: int | None = None
    error_status: int | None = None
    problem: str = ""
    remedy: str = ""

    @property
    def looks_like_a_tic(self) -> bool:
        from app.hardware.focus.tic import OPERATION_STATES

        return self.answered and self.operation_state in OPERATION_STATES


def probe_tic(bus, address: int) -> TicProbe:
    """Read the Tic's operation state, misc flags and error status through ``bus.i2c_rdwr``.

    One combined transfer: write ``[0xA1 (get variable), 0x00 (operation state)]``, repeated
    start, read 4 bytes (little-endian: u8 state, u8 flags, u16 error status), tried again up to
    ``TRANSIENT_RETRIES`` times after the I²C errors the focus drive also retries. Never raises for
    an I²C failure: a device that does not acknowledge, a bus error and the all-0xFF reply of a
    master that mishandles clock stretching are each reported with what to do.
    """
    from smbus2 import i2c_msg

    from app.hardware.focus.tic import _CLOCK_STRETCH_REMEDY, CMD_GET_VARIABLE, TRANSIENT_ERRNOS, VAR_OPERATION_STATE

    for attempt in range(1 + TRANSIENT_RETRIES):
        write = i2c_msg.write(address, [CMD_GET_VARIABLE, VAR_OPERATION_STATE])
        read = i2c_msg.read(address, 4)
        try:
            bus.i2c_rdwr(write, read)
            break
        except OSError as e:
            if e.errno not in TRANSIENT_ERRNOS or attempt == TRANSIENT_RETRIES:
                return _probe_failure(e, address)
    data = bytes(read)
    if data == b"\xff" * 4:
        return TicProbe(True, problem="the reply is all 0xFF bytes", remedy=_CLOCK_STRETCH_REMEDY)
    state, flags, error_status = struct.unpack("<BBH", data)
    return TicProbe(True, operation_state=state, misc_flags=flags, error_status=error_status)


def _probe_failure(e: OSError, address: int) -> TicProbe:
    if isinstance(e, PermissionError):
        return TicProbe(False, problem=f"no permission to use the I²C bus: {e}", remedy=_I2C_GROUP_REMEDY)
    if e.errno in (errno.EREMOTEIO, errno.ENXIO):
        return TicProbe(False, problem=f"nothing acknowledges address 0x{address:02X} ({e})",
                        remedy="check the Tic's power, the SDA/SCL/GND wiring, and that devices.tic_address "
                               "matches the Tic's I²C address setting (default 14)")
    return TicProbe(False, problem=f"I²C transfer failed: {e}",
                    remedy="check the wiring and pull-ups; on a Raspberry Pi use the i2c-gpio overlay")


def _open_smbus(path: str):
    from smbus2 import SMBus

    return SMBus(path)


def check_i2c_and_tic(config, *, i2c_glob: str = "/dev/i2c-*",
                      open_i2c_bus: Callable[[str], object] = _open_smbus) -> list[Check]:
    """The I²C buses present, and the Tic at ``devices.tic_address`` on ``devices.i2c_bus``."""
    from app.hardware.focus.tic import (ERROR_COMMAND_TIMEOUT, ERROR_INTENTIONALLY_DEENERGIZED,
                                        ERROR_SAFE_START_VIOLATION, FLAG_ENERGIZED, OPERATION_STATES,
                                        STATE_NORMAL, describe_errors)

    essential = config.get("devices", "focus") == "tic"
    number, address = config.get("devices", "i2c_bus"), config.get("devices", "tic_address")
    paths = sorted(globbing.glob(i2c_glob), key=lambda p: [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p)])
    buses = {}
    for path in paths:
        match = re.search(r"(\d+)$", path)
        if match:
            buses[int(match.group(1))] = path
    bus_name = f"I²C bus {number}"
    tic_name = f"Tic at 0x{address:02X}"
    if not buses:
        bus = Check(bus_name, MISSING, f"no I²C buses ({i2c_glob} matches nothing)",
                    remedy="enable I²C: on a Raspberry Pi the i2c-gpio overlay (system/boot/config.txt.d/"
                           "i2c-gpio.txt), and load i2c-dev (system/modules-load.d)", essential=essential)
        return [bus, Check(tic_name, MISSING, "not probed: no I²C bus", remedy=bus.remedy, essential=essential)]
    found = ", ".join(buses.values())
    if number not in buses:
        bus = Check(bus_name, MISSING, f"devices.i2c_bus = {number}, but the buses are {found}",
                    remedy="set devices.i2c_bus to the bus the Tic is wired to (3 with the i2c-gpio overlay)",
                    essential=essential, details={"buses": list(buses.values())})
        return [bus, Check(tic_name, MISSING, f"not probed: no bus {number}", remedy=bus.remedy, essential=essential)]
    path = buses[number]
    try:
        handle = open_i2c_bus(path)
    except PermissionError as e:
        bus = Check(bus_name, MISSING, f"{path} exists but cannot be opened: {e}", remedy=_I2C_GROUP_REMEDY,
                    essential=essential, details={"buses": list(buses.values())})
        return [bus, Check(tic_name, MISSING, "not probed: no permission for the bus", remedy=_I2C_GROUP_REMEDY,
                           essential=essential)]
    except OSError as e:
        bus = Check(bus_name, MISSING, f"{path} cannot be opened: {e}",
                    remedy="check that the i2c-dev module is loaded", essential=essential)
        return [bus, Check(tic_name, MISSING, "not probed: the bus cannot be opened", remedy=bus.remedy,
                           essential=essential)]
    bus = Check(bus_name, OK, f"{path} (all buses: {found})", essential=essential,
                details={"buses": list(buses.values())})
    try:
        probe = probe_tic(handle, address)
    finally:
        close = getattr(handle, "close", None)
        if close is not None:
            close()
    where = f"on {path}"
    if not probe.answered or probe.problem:
        return [bus, Check(tic_name, MISSING, f"{where}: {probe.problem}", remedy=probe.remedy, essential=essential)]
    details = {"operation_state": probe.operation_state, "misc_flags": probe.misc_flags,
               "error_status": probe.error_status}
    if not probe.looks_like_a_tic:
        return [bus, Check(tic_name, WARNING, f"{where}: a device answers, but its operation state "
                                              f"{probe.operation_state} is not a Tic's",
                           remedy="check devices.tic_address: another device may sit at this address",
                           essential=essential, details=details)]
    state = OPERATION_STATES[probe.operation_state]
    energised = "energised" if probe.misc_flags & FLAG_ENERGIZED else "not energised"
    errors = describe_errors(probe.error_status)
    # At rest a Tic in I²C mode is de-energised and waits for "exit safe start" (after a command
    # timeout too): the focus drive clears those itself. Anything else needs the operator.
    serious = describe_errors(probe.error_status & ~(ERROR_INTENTIONALLY_DEENERGIZED | ERROR_SAFE_START_VIOLATION
                                                     | ERROR_COMMAND_TIMEOUT))
    text = f"{where}: operation state {state}, {energised}" + (
        f"; errors: {', '.join(what for what, _ in errors)}" if errors else "")
    if serious:
        return [bus, Check(tic_name, WARNING, text, remedy="; ".join(remedy for _, remedy in serious),
                           essential=essential, details=details)]
    if probe.operation_state != STATE_NORMAL and not errors:
        return [bus, Check(tic_name, WARNING, text, remedy="wait for the Tic to finish starting up, or reset it",
                           essential=essential, details=details)]
    return [bus, Check(tic_name, OK, text, essential=essential, details=details)]


# -------------------------------------------------------------------------------- screens
def screen_probe_command() -> list[str]:
    """The child process that prints the screens as JSON (the bundle runs its own executable)."""
    if getattr(sys, "frozen", False):
        return [sys.executable, "doctor", "--list-screens-json"]
    return [sys.executable, "-m", "app.hardware.display.qt_display", "--list-screens"]


def check_screens(config, *, environ: dict | None = None, command: list[str] | None = None) -> Check:
    """The screens Qt sees, and whether the configured secondary display is among them."""
    from app.hardware.display.qt_display import ScreenInfo, describe_screens, select_screen

    environ = dict(os.environ if environ is None else environ)
    essential = config.get("devices", "display") == "qt"
    name = "screens"
    platform = environ.get("QT_QPA_PLATFORM", "")
    if not platform and not environ.get("DISPLAY") and not environ.get("WAYLAND_DISPLAY"):
        return Check(name, MISSING, "no display server: DISPLAY and WAYLAND_DISPLAY are unset",
                     remedy="run inside the kiosk session (sway), an X session, or under xvfb-run for tests",
                     essential=essential)
    try:
        done = subprocess.run(command or screen_probe_command(), env=environ, capture_output=True, text=True,
                              timeout=SCREEN_PROBE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return Check(name, MISSING, f"listing the screens took over {SCREEN_PROBE_TIMEOUT_S:g} s",
                     remedy="check that the display server responds", essential=essential)
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode != 0 or not lines:
        errors = [line for line in done.stderr.splitlines() if line.strip()]
        why = next((line for line in errors if "could not connect" in line), errors[0] if errors else "")
        return Check(name, MISSING, f"Qt could not start (exit status {done.returncode}): {why}".rstrip(": "),
                     remedy="check DISPLAY / WAYLAND_DISPLAY and the Qt platform libraries (make setup)",
                     essential=essential)
    listing = json.loads(lines[-1])
    fields = ScreenInfo.__dataclass_fields__
    screens = [ScreenInfo(**{k: v for k, v in s.items() if k in fields}) for s in listing["screens"]]
    platform = listing["platform"]
    details = {"platform": platform, "screens": listing["screens"]}
    found = f"Qt platform {platform}: {describe_screens(screens)}"
    if platform in ("offscreen", "minimal"):
        return Check(name, MISSING, f"{found} (not real screens; no OpenGL windows)",
                     remedy="unset QT_QPA_PLATFORM=offscreen to use the real screens", essential=essential,
                     details=details)
    try:
        chosen = select_screen(screens, config.get("devices", "display_screen"),
                               development=config.get("kiosk", "development"))
    except DisplayError as e:
        return Check(name, MISSING, f"Qt platform {platform}: {e.args[0]}", remedy=e.remedy, essential=essential,
                     details=details)
    details["secondary"] = chosen.index
    return Check(name, OK, f"{found}; secondary display: screen {chosen.index} ({chosen.name})",
                 essential=essential, details=details)


def check_outputs(config, screens: Check) -> Check:
    """The two monitors by connector (``devices.ui_output``, ``devices.layer_output``): the layer
    output present, scale 1, at the layer display's configured size, with a known refresh rate
    (the kiosk's start-up checks, :mod:`app.appliance.outputs`, on the screens Qt listed)."""
    from app.appliance.outputs import layer_output_problems
    from app.hardware.display.qt_display import ScreenInfo

    name = "monitors (connectors)"
    essential = config.get("devices", "display") == "qt"
    ui, layer = config.get("devices", "ui_output"), config.get("devices", "layer_output")
    wanted = f"UI on {ui}, layer display on {layer}"
    listed = screens.details.get("screens")
    if listed is None:
        return Check(name, MISSING, f"{wanted}: the screens could not be listed ({screens.summary})",
                     remedy=screens.remedy, essential=essential)
    fields = ScreenInfo.__dataclass_fields__
    infos = [ScreenInfo(**{k: v for k, v in s.items() if k in fields}) for s in listed]
    rig = config.rig()
    problems = layer_output_problems(infos, layer_output=layer, ui_output=ui,
                                     layer_size=(rig.screen_width_px, rig.screen_height_px))
    connectors = ", ".join(f"{s.name} {s.native_width}x{s.native_height}"
                           + (f"@{s.refresh_hz:g}Hz" if s.refresh_hz else "") for s in infos) or "none"
    details = {"ui_output": ui, "layer_output": layer, "connected": [s.name for s in infos],
               "problems": [str(p) for p in problems]}
    blocking = [p for p in problems if p.blocking]
    if blocking:
        return Check(name, MISSING, f"{wanted}; connected: {connectors}; " + "; ".join(p.message for p in blocking),
                     remedy="; ".join(dict.fromkeys(p.remedy for p in blocking)), essential=essential, details=details)
    if problems:
        return Check(name, WARNING, f"{wanted}; connected: {connectors}; " + "; ".join(p.message for p in problems),
                     remedy="; ".join(dict.fromkeys(p.remedy for p in problems)), essential=essential, details=details)
    return Check(name, OK, f"{wanted}; connected: {connectors}", essential=essential, details=details)


# ------------------------------------------------------------------------------- OpenGL
def check_opengl() -> Check:
    """A headless OpenGL context through EGL, as the layer renderer makes one."""
    from app.errors import BokehBoothError
    from app.render.gl import create_headless_context

    try:
        ctx = create_headless_context()
    except BokehBoothError as e:
        return Check("OpenGL (EGL)", MISSING, e.args[0], remedy=e.remedy, essential=True)
    try:
        info = ctx.info
        renderer, version, vendor = info["GL_RENDERER"], info["GL_VERSION"], info["GL_VENDOR"]
    finally:
        ctx.release()
    software = "llvmpipe" in renderer or "softpipe" in renderer
    summary = f"{renderer} ({vendor}), OpenGL {version}" + (", software rendering" if software else "")
    return Check("OpenGL (EGL)", OK, summary, essential=True,
                 details={"renderer": renderer, "version": version, "vendor": vendor})


# ------------------------------------------------------------------- configuration, storage
def check_configuration(config) -> Check:
    devices = {key: config.get("devices", key) for key in ("camera", "focus", "display")}
    backends = ", ".join(f"{key} {value}" for key, value in devices.items())
    return Check("configuration", OK, f"{' + '.join(config.sources)}; backends: {backends}",
                 essential=True, details={"sources": list(config.sources), "backends": devices})


def check_gallery(config, data_dir: Path, *, min_free_bytes: int = MIN_FREE_BYTES) -> Check:
    """The gallery folder: writable (a real test write) with free space; created later if absent."""
    folder = gallery_directory(config, data_dir)
    name = "gallery folder"
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        return Check(name, MISSING, f"{folder}: {existing} is not a folder",
                     remedy="set gallery.directory to a folder", essential=True)
    try:
        with tempfile.NamedTemporaryFile(dir=existing, prefix=".doctor-", delete=True) as probe:
            probe.write(b"x")
            probe.flush()
            os.fsync(probe.fileno())
    except OSError as e:
        return Check(name, MISSING, f"{folder}: cannot write in {existing}: {e.strerror or e}",
                     remedy="give the kiosk user write access (system/tmpfiles.d) or set gallery.directory",
                     essential=True)
    usage = shutil.disk_usage(existing)
    budget = gallery_budget_bytes(config)
    free = f"{usage.free / 2**30:.1f} GiB free of {usage.total / 2**30:.1f} GiB"
    where = str(folder) + ("" if folder.exists() else " (will be created)")
    details = {"path": str(folder), "free_bytes": usage.free, "budget_bytes": budget}
    if usage.free < min_free_bytes:
        return Check(name, WARNING, f"{where}: only {free}", remedy="free disk space or move the gallery",
                     essential=True, details=details)
    note = "" if usage.free >= budget else f"; less than the gallery budget of {config.get('gallery', 'budget_mb'):g} MB"
    return Check(name, OK, f"{where}: writable, {free}{note}", essential=True, details=details)


def check_calibration(config, data_dir: Path) -> Check:
    """Whether calibration files exist (their content is checked by the calibration code)."""
    folder = data_dir / "calibration"
    files = sorted(p.name for p in folder.glob("*.json")) if folder.is_dir() else []
    virtual = config.get("devices", "camera") == "virtual"
    if files:
        return Check("calibration", OK, f"{len(files)} file(s) in {folder}: {', '.join(files)}",
                     details={"path": str(folder), "files": files})
    if virtual:
        return Check("calibration", OK, "not needed: the virtual rig's calibration is known exactly",
                     details={"path": str(folder), "files": []})
    return Check("calibration", WARNING, f"no calibration found in {folder}",
                 remedy="run `python -m app calibrate` (the thin-lens model is used until then)",
                 details={"path": str(folder), "files": []})


# ------------------------------------------------------------------------------ the doctor
def run_doctor(config, *, data_dir: Path | None = None, i2c_glob: str = "/dev/i2c-*",
               open_i2c_bus: Callable[[str], object] = _open_smbus,
               find_cameras: Callable[[], list[dict]] | None = None,
               environ: dict | None = None, screen_command: list[str] | None = None) -> DoctorReport:
    """Run every check for ``config``; the keyword arguments stand in for the machine in tests."""
    data_dir = data_directory(environ) if data_dir is None else Path(data_dir)
    checks: list[Check] = [check_configuration(config)]
    checks += check_cameras(config, find_cameras=find_cameras)
    checks += check_i2c_and_tic(config, i2c_glob=i2c_glob, open_i2c_bus=open_i2c_bus)
    screens = check_screens(config, environ=environ, command=screen_command)
    checks.append(screens)
    checks.append(check_outputs(config, screens))
    checks.append(check_opengl())
    checks.append(check_gallery(config, data_dir))
    checks.append(check_calibration(config, data_dir))
    return DoctorReport(checks)
