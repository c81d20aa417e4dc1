"""The kiosk unit's main process (``bokeh-booth session``): sway, and the kiosk inside it.

What it does, in order:

1. writes sway's configuration, generated from the product's configuration
   (:mod:`app.appliance.sway`), into the runtime folder (``$RUNTIME_DIRECTORY``, systemd's
   ``RuntimeDirectory=``, a tmpfs: the root file system is read-only);
2. starts sway with that folder as ``XDG_RUNTIME_DIR`` and waits for its Wayland socket;
3. starts the kiosk (this executable with no command) on that socket with
   ``QT_QPA_PLATFORM=wayland``;
4. waits: when the kiosk exits, sway is stopped and the session exits with the kiosk's status
   (systemd's ``Restart=always`` brings both back); when sway exits, the kiosk is stopped.
   SIGTERM/SIGINT stop the kiosk first (it leaves the devices safe), then sway.

Why a process of our own as the unit's main process (not sway): the kiosk is then this
process's child, so the ``$WATCHDOG_PID`` systemd gives us is the kiosk's parent, which
:func:`app.sdnotify.watchdog_interval_s` accepts; under sway's ``exec`` the kiosk would be
re-parented away from sway and its watchdog pings refused. The seat comes from seatd
(``LIBSEAT_BACKEND=seatd`` in the unit), not a PAM session: ``pam_systemd`` would move every
process into a ``session-N.scope`` and systemd would drop the kiosk's READY=1 and pings.

Renderer: wlroots' GLES2 renderer crashes on Mesa's ``kms_swrast`` (a GPU without 3D, e.g.
QEMU's virtio-gpu without virgl, or no render node at all): the session then starts sway with
``WLR_RENDERER=pixman`` (:func:`gles2_renderer_usable`). Should sway still die by a signal, the
session records it in the runtime folder (kept across restarts: ``RuntimeDirectoryPreserve=``)
and the next start uses pixman too. An explicit ``WLR_RENDERER`` is respected.
"""

from __future__ import annotations

import logging
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

log = logging.getLogger(__name__)

SOCKET_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 10.0
PIXMAN_MARKER = "use-pixman-renderer"


def kiosk_command(extra: list[str]) -> list[str]:
    """This program's kiosk: the bundle's executable, or ``python -m app`` in a checkout."""
    if getattr(sys, "frozen", False):
        return [sys.executable, "kiosk", *extra]
    return [sys.executable, "-m", "app", "kiosk", *extra]


def _virtio_gpu_has_3d(render_node: Path) -> bool:
    """Whether a virtio-gpu render node has 3D (virgl): ``DRM_IOCTL_VIRTGPU_GETPARAM`` with
    ``VIRTGPU_PARAM_3D_FEATURES`` (linux/virtio_gpu_drm.h). False when it cannot be asked."""
    import ctypes
    import fcntl

    value = ctypes.c_int(0)
    # struct drm_virtgpu_getparam { __u64 param; __u64 value (a user pointer) };
    # DRM_IOWR(DRM_COMMAND_BASE + DRM_VIRTGPU_GETPARAM = 0x43, 16 bytes).
    request = (3 << 30) | (16 << 16) | (ord("d") << 8) | 0x43
    argument = ctypes.create_string_buffer(16)
    ctypes.memmove(argument, (ctypes.c_uint64 * 2)(1, ctypes.addressof(value)), 16)
    try:
        with open(render_node, "rb", buffering=0) as device:
            fcntl.ioctl(device.fileno(), request, argument)
    except OSError:
        return False
    return value.value != 0


def _drm_driver_name(node: Path) -> str:
    """The kernel driver of a DRM device node (``DRM_IOCTL_VERSION``), or "" if it cannot be asked."""
    import ctypes
    import fcntl

    class DrmVersion(ctypes.Structure):  # struct drm_version (drm.h), 64 bytes on 64-bit Linux
        _fields_ = [("major", ctypes.c_int), ("minor", ctypes.c_int), ("patch", ctypes.c_int),
                    ("name_len", ctypes.c_size_t), ("name", ctypes.c_char_p),
                    ("date_len", ctypes.c_size_t), ("date", ctypes.c_char_p),
                    ("desc_len", ctypes.c_size_t), ("desc", ctypes.c_char_p)]

    name = ctypes.create_string_buffer(64)
    version = DrmVersion(name_len=63, name=ctypes.cast(name, ctypes.c_char_p))
    request = (3 << 30) | (ctypes.sizeof(DrmVersion) << 16) | (ord("d") << 8) | 0x00   # DRM_IOWR(0x00)
    try:
        with open(node, "rb", buffering=0) as device:
            fcntl.ioctl(device.fileno(), request, version)
    except OSError:
        return ""
    return name.value.decode("ascii", "replace")


def gles2_renderer_usable(dev_dri: Path = Path("/dev/dri"), sys_class_drm: Path = Path("/sys/class/drm")) -> bool:
    """Whether wlroots' GLES2 renderer can run here; where not, Mesa would fall back to
    ``kms_swrast``, on which it crashes (signal 11, seen in QEMU). Needs a render node, and on a
    virtio-gpu (virtual machines) one with 3D. Without ``/dev/dri`` (headless) nothing is known:
    True, the caller's ``WLR_RENDERER`` decides."""
    if not dev_dri.is_dir():
        return True
    for node in sorted(dev_dri.glob("renderD*")):
        driver = sys_class_drm / node.name / "device" / "driver"
        name = _drm_driver_name(node) or (Path(os.readlink(driver)).name if driver.is_symlink() else "")
        if name.replace("-", "_") not in ("virtio_gpu", "virtio_pci") or _virtio_gpu_has_3d(node):
            return True
    return False


def describe_mounts(mountinfo: Path = Path("/proc/self/mountinfo")) -> str:
    """"/ ro (ext4), /var/lib/bokeh-booth rw (ext4)": how the appliance's two file systems are
    mounted, for the journal (the serial console in the field)."""
    from app.config import APPLIANCE_DATA_DIR

    wanted = {"/": None, str(APPLIANCE_DATA_DIR): None}
    try:
        for line in mountinfo.read_text().splitlines():
            fields = line.split()
            point = fields[4]
            if point in wanted:
                options = fields[5].split(",")
                kind = fields[fields.index("-") + 1]
                wanted[point] = f"{'ro' if 'ro' in options else 'rw'} ({kind})"
    except (OSError, ValueError, IndexError) as e:
        return f"mounts unknown: {e}"
    return ", ".join(f"{point} {state or 'not mounted'}" for point, state in wanted.items())


def _wayland_sockets(folder: Path) -> set[str]:
    return {p.name for p in folder.glob("wayland-*") if not p.name.endswith(".lock")}


def _stop(process: subprocess.Popen | None, name: str) -> None:
    if process is None or process.poll() is not None:
        return
    process.terminate()
    try:
        process.wait(STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        log.warning("%s did not stop within %g s: killed", name, STOP_TIMEOUT_S)
        process.kill()
        process.wait()


def run_session(config, *, runtime_dir: str | None = None, sway: str = "sway", kiosk_args: list[str] = ()) -> int:
    """Run sway and the kiosk until one of them ends (see the module docstring); the exit status.

    ``runtime_dir``: default ``$RUNTIME_DIRECTORY``, else ``$XDG_RUNTIME_DIR``. ``sway``: the
    command, split like a shell's (tests wrap it in runuser: sway refuses to run as root).
    ``kiosk_args``: passed on to the kiosk (``--config``, ``--virtual-rig``, ``--instant``).
    """
    from app.appliance.sway import write_sway_config
    from app.errors import ConfigError

    folder = runtime_dir or os.environ.get("RUNTIME_DIRECTORY", "").split(":")[0] or os.environ.get("XDG_RUNTIME_DIR")
    if not folder:
        raise ConfigError("no runtime folder: give --runtime-dir, or run under systemd (RuntimeDirectory=)")
    runtime = Path(folder)
    runtime.mkdir(mode=0o700, parents=True, exist_ok=True)
    conf = write_sway_config(config, runtime / "sway.conf")

    env = dict(os.environ, XDG_RUNTIME_DIR=str(runtime))
    env.pop("WAYLAND_DISPLAY", None)
    env.pop("DISPLAY", None)
    marker = runtime / PIXMAN_MARKER
    if "WLR_RENDERER" not in env and (marker.exists() or not gles2_renderer_usable()):
        env["WLR_RENDERER"] = "pixman"
    log.info("session: %s", describe_mounts())
    log.info("session: sway -c %s (renderer %s)", conf, env.get("WLR_RENDERER", "wlroots' default"))

    stopping = {"signal": None}

    def on_signal(number, _frame):
        stopping["signal"] = number

    previous = {n: signal.signal(n, on_signal) for n in (signal.SIGTERM, signal.SIGINT)}
    # The runtime folder outlives a session (RuntimeDirectoryPreserve=): a crashed sway leaves its
    # sockets, and the next sway would take the same name, so clear them first.
    for stale in [*runtime.glob("wayland-*"), *runtime.glob("sway-ipc.*.sock")]:
        stale.unlink(missing_ok=True)
    before: set[str] = set()
    sway_process = kiosk = None
    started = time.monotonic()
    try:
        sway_process = subprocess.Popen([*shlex.split(sway), "-c", str(conf)], env=env)
        socket = None
        while socket is None and stopping["signal"] is None:
            if sway_process.poll() is not None:
                return _sway_ended(sway_process.returncode, marker, env, kiosk_started=False)
            new = sorted(_wayland_sockets(runtime) - before)
            if new:
                socket = new[0]
            elif time.monotonic() - started > SOCKET_TIMEOUT_S:
                log.error("session: sway made no Wayland socket in %s within %g s", runtime, SOCKET_TIMEOUT_S)
                return 1
            else:
                time.sleep(0.05)
        if stopping["signal"] is not None:
            return 0
        kiosk_env = dict(env, WAYLAND_DISPLAY=socket, QT_QPA_PLATFORM="wayland",
                         QT_WAYLAND_DISABLE_WINDOWDECORATION="1")
        ipc = sorted(runtime.glob("sway-ipc.*.sock"), key=lambda p: p.stat().st_mtime)
        if ipc:
            kiosk_env["SWAYSOCK"] = str(ipc[-1])
        kiosk = subprocess.Popen(kiosk_command(list(kiosk_args)), env=kiosk_env)
        log.info("session: sway %d on %s, kiosk %d", sway_process.pid, socket, kiosk.pid)
        while stopping["signal"] is None:
            if kiosk.poll() is not None:
                log.error("session: the kiosk exited with status %s; ending the session (systemd restarts it)",
                          kiosk.returncode)
                return kiosk.returncode if kiosk.returncode > 0 else 1
            if sway_process.poll() is not None:
                return _sway_ended(sway_process.returncode, marker, env, kiosk_started=True)
            time.sleep(0.2)
        log.info("session: signal %d: stopping the kiosk, then sway", stopping["signal"])
        return 0
    finally:
        _stop(kiosk, "the kiosk")
        _stop(sway_process, "sway")
        for number, handler in previous.items():
            signal.signal(number, handler)


def _sway_ended(returncode: int, marker: Path, env: dict, *, kiosk_started: bool) -> int:
    if returncode < 0 and env.get("WLR_RENDERER") != "pixman":
        # A crash, not an exit: most likely wlroots' GLES2 renderer on a GPU without 3D.
        marker.write_text("sway died by signal %d with the default renderer\n" % -returncode)
        log.error("session: sway died by signal %d; the next start uses WLR_RENDERER=pixman", -returncode)
    else:
        log.error("session: sway exited with status %d%s", returncode, " under the kiosk" if kiosk_started else "")
    return 1
