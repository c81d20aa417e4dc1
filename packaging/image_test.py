"""``make image-test``: boot the built appliance disk image in QEMU and check it from outside.

    python packaging/image_test.py [--image build/bokeh-booth.img] [--out build/image-test]

The image is booted as a visitor's station would be, with nothing inside changed but the data
partition's operator settings (the virtual rig at a small output size, ``devices.ui_output`` /
``layer_output`` = QEMU's ``Virtual-1`` / ``Virtual-2``, the layer display's idle frame = the
pixel test pattern): UEFI (OVMF), one virtio-gpu with two
heads of ``--head-size``, a USB tablet for input, no network. TCG: KVM only with
``IMAGE_TEST_KVM=1`` (on the development machine KVM stops with "emulation failure"). QEMU's VNC server on a local
socket is the display back end per head, and a minimal VNC client on each asks for the head's
size (RFB SetDesktopSize): without that QEMU reports only the first head connected.

What is checked, each a milestone with its time since power-on (the serial console carries the
kernel's and, through journald's ForwardToConsole, the journal's messages):

1. ``graphical.target`` reached; ``bokeh-booth-kiosk.service`` started — a ``Type=notify`` unit
   is "Started" only on READY=1 from the application;
2. no unit failed ("Failed to start", "Failed with result" in the log);
3. the root file system read-only and the data partition read-write, as the kiosk's session
   reads them from /proc/self/mountinfo at start;
4. per-head screendumps (QMP ``screendump`` with ``device`` and ``head``): the layer head equal,
   pixel for pixel, to the test pattern; the UI head the attract screen (not black, not the
   pattern);
5. a whole shot through the touch UI, driven by QMP ``input-send-event`` (absolute pointer) at
   button positions computed from the same widgets at the same size (tests/appliance/ui_map.py):
   attract → scene → look → focus → shooting → result;
6. a hard reset (``system_reset``, a power cut for the file systems) and the picture still in the
   gallery after the reboot (the kiosk logs its gallery's count at start);
7. the application killed (SIGKILL, by a test-only unit that the serial port triggers; it is put
   into this test's copy of the root file system only) and back without staff.

The test's copy also stretches the kiosk's watchdog to 300 s (a drop-in): TCG's software OpenGL
is about 100 times slower than a station's GPU, and a 30 s watchdog killed the kiosk mid-visit
during a preview render on the first boots.

Artefacts in ``--out``: serial.log, screendumps (PNG), report.json with the milestones' times.
Exit status 0 only if every milestone was reached.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

OVMF_CODE = Path("/usr/share/OVMF/OVMF_CODE.fd")
OVMF_VARS = Path("/usr/share/OVMF/OVMF_VARS.fd")
KIOSK_UNIT = "bokeh-booth-kiosk.service"
KILL_UNIT = "bokeh-booth-image-test-kill.service"
ABS_MAX = 0x7FFF


def log(message: str) -> None:
    print(f"image-test: {message}", flush=True)


# ------------------------------------------------------------------------ the disk image copy
def partitions(image: Path) -> list[dict]:
    table = json.loads(subprocess.run(["sfdisk", "--json", str(image)], check=True, capture_output=True,
                                      text=True).stdout)["partitiontable"]
    sector = table.get("sectorsize", 512)
    return [{"name": p.get("name", ""), "start": p["start"] * sector, "size": p["size"] * sector}
            for p in table["partitions"]]


def _extract(image: Path, part: dict, target: Path) -> None:
    subprocess.run(["dd", f"if={image}", f"of={target}", "bs=1M", f"skip={part['start']}", f"count={part['size']}",
                    "iflag=skip_bytes,count_bytes", "conv=sparse", "status=none"], check=True)


def _put_back(image: Path, part: dict, source: Path) -> None:
    subprocess.run(["dd", f"if={source}", f"of={image}", "bs=1M", f"seek={part['start']}", "oflag=seek_bytes",
                    "conv=notrunc,sparse", "status=none"], check=True)


def debugfs(fs: Path, *commands: str) -> None:
    script = "\n".join(commands) + "\n"
    done = subprocess.run(["debugfs", "-w", "-f", "-", str(fs)], input=script, capture_output=True, text=True)
    if done.returncode != 0 or "debugfs: " in done.stderr and "error" in done.stderr.lower():
        raise RuntimeError(f"debugfs on {fs}: {done.stderr}")


def kiosk_ids(rootfs: Path) -> tuple[int, int]:
    for line in (rootfs / "etc/passwd").read_text().splitlines():
        fields = line.split(":")
        if fields[0] == "bokehbooth":
            return int(fields[2]), int(fields[3])
    raise RuntimeError(f"no kiosk user in {rootfs}/etc/passwd")


def settings_text(head: tuple[int, int]) -> str:
    return f"""schema_version = 1
# make image-test: the virtual rig on QEMU's two virtio-gpu heads
[rig]
screen_width_px = {head[0]}
screen_height_px = {head[1]}
[kiosk]
idle_return_s = 900.0
[devices]
ui_output = "Virtual-1"
layer_output = "Virtual-2"
layer_idle_frame = "test-pattern"
# TCG's software OpenGL: presenting one 800x600 frame took over 5 s (seen), the station's default
display_timeout_s = 120.0
[shot]
width_px = 160
height_px = 106
clean_plates = false
"""


KILL_UNIT_TEXT = """[Unit]
Description=make image-test only: kill the kiosk application when the host says so on ttyS1
After=bokeh-booth-kiosk.service
[Service]
Type=simple
# One line "kill" from the host on the second serial port: SIGKILL to the kiosk application (the
# session's child named bokeh-booth with the argument "kiosk"), as a crash would.
ExecStart=/bin/sh -c 'stty -F /dev/ttyS1 raw -echo; while read -r line </dev/ttyS1; do [ "$line" = kill ] || continue; for p in /proc/[0-9]*; do if tr "\\\\0" " " <"$p/cmdline" 2>/dev/null | grep -q "^/opt/bokeh-booth/bokeh-booth kiosk"; then kill -KILL "$${p#/proc/}" && echo "image-test: killed the kiosk application $${p#/proc/}" >/dev/console; fi; done; done'
[Install]
WantedBy=multi-user.target
"""


# Seen on the first boots: under TCG, Mesa's software OpenGL is some 100 times slower than a station's
# GPU, and one focus-preview render held Python's GIL for over 30 s, so the watchdog (30 s) killed
# the kiosk mid-visit (faulthandler's stacks in the journal showed where). The test's copy of the
# image gives the emulator the time; the image itself keeps 30 s.
WATCHDOG_DROP_IN = """[Service]
# make image-test only (TCG is far slower than the station): see packaging/image_test.py
WatchdogSec=300s
TimeoutStartSec=600s
"""


# The kernel's one line on a process killed by a fault it did not handle ("bokeh-booth[123]:
# segfault at 0 ip ... in swrast_dri.so[...]": the faulting thread, the library) is logged at
# KERN_INFO, below the console level that "quiet" sets, and journald forwards no kernel messages
# to the console: the test's copy prints info messages on the serial console. The kiosk's own
# faulthandler handles SIGSEGV (it prints every Python thread's stack, then re-raises), so for
# the kiosk that line does not come (seen: three focus-screen crashes, no kernel line); its
# "Fatal Python error" and the session's "exited with status -11" are collected instead.
SYSCTL_TEXT = """# make image-test only: kernel info messages (unhandled signals) on the serial console
kernel.printk = 7 4 1 7
debug.exception-trace = 1
"""
SYSCTL_FILE = "99-image-test.conf"

#: What serial.log says of a process that died of a signal (collected into report.json).
NATIVE_FAULT = re.compile(r"^.*(?:segfault at|traps: |general protection fault|Fatal Python error: |"
                          r"the kiosk exited with status -(?!9;|15;)|"
                          r"bokeh-booth-kiosk\.service: Main process exited, code=(?:dumped|killed), "
                          r"status=(?!9/|15/)).*$", re.MULTILINE)    # not the test's own SIGKILL, nor a stop


def native_faults(serial_text: str) -> list[str]:
    """The serial log's lines on processes killed by a fault (the kernel's and systemd's)."""
    return [m.group(0).strip() for m in NATIVE_FAULT.finditer(serial_text)]


def prepare_disk(image: Path, out: Path, rootfs: Path, head: tuple[int, int]) -> Path:
    """A copy of the image with the test's settings on the data partition, and on the root the kill
    hook and the emulator's longer watchdog (this copy only)."""
    disk = out / "disk.img"
    subprocess.run(["cp", "--sparse=always", str(image), str(disk)], check=True)
    parts = partitions(disk)
    by_name = {p["name"]: p for p in parts}
    root_part, data_part = by_name.get("bokeh-root", parts[1]), by_name.get("bokeh-data", parts[2])
    uid, gid = kiosk_ids(rootfs)
    data_fs, root_fs = out / "data.ext4", out / "root.ext4"
    settings = out / "config.toml"
    settings.write_text(settings_text(head))
    _extract(disk, data_part, data_fs)
    debugfs(data_fs, "rm config.toml", f"write {settings} config.toml", f"sif config.toml uid {uid}",
            f"sif config.toml gid {gid}", "sif config.toml mode 0100600")
    _put_back(disk, data_part, data_fs)
    kill_unit = out / KILL_UNIT
    kill_unit.write_text(KILL_UNIT_TEXT)
    _extract(disk, root_part, root_fs)
    drop_in = out / "image-test.conf"
    drop_in.write_text(WATCHDOG_DROP_IN)
    sysctl = out / SYSCTL_FILE
    sysctl.write_text(SYSCTL_TEXT)
    debugfs(root_fs, "cd /usr/lib/systemd/system", f"write {kill_unit} {KILL_UNIT}",
            "cd /etc/systemd/system/multi-user.target.wants",
            f"symlink {KILL_UNIT} /usr/lib/systemd/system/{KILL_UNIT}",
            f"mkdir /etc/systemd/system/{KIOSK_UNIT}.d",
            f"cd /etc/systemd/system/{KIOSK_UNIT}.d", f"write {drop_in} image-test.conf",
            "cd /usr/lib/sysctl.d", f"write {sysctl} {SYSCTL_FILE}")
    _put_back(disk, root_part, root_fs)
    data_fs.unlink()
    root_fs.unlink()
    return disk


# ------------------------------------------------------------------------------------- QEMU
class Qmp:
    def __init__(self, path: Path, timeout_s: float = 60.0):
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                self.sock.connect(str(path))
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self.sock.settimeout(120)
        self.file = self.sock.makefile("rw")
        self._read()  # greeting
        self.execute("qmp_capabilities")

    def _read(self) -> dict:
        while True:
            message = json.loads(self.file.readline())
            if "event" not in message:
                return message

    def execute(self, command: str, **arguments) -> dict:
        self.file.write(json.dumps({"execute": command, "arguments": arguments}) + "\n")
        self.file.flush()
        reply = self._read()
        if "error" in reply:
            raise RuntimeError(f"QMP {command}: {reply['error']}")
        return reply.get("return", {})


#: QEMU's CPU model for the test: all of TCG's features but AVX (see qemu_command).
DEFAULT_CPU = "max,avx=off,avx2=off"


def qemu_command(disk: Path, out: Path, head: tuple[int, int], vars_file: Path) -> list[str]:
    accel = "kvm" if os.access("/dev/kvm", os.R_OK | os.W_OK) and os.environ.get("IMAGE_TEST_KVM") == "1" else "tcg"
    # IMAGE_TEST_CPU: the emulated CPU model (QEMU's -cpu). Without AVX by default: under QEMU
    # 7.2's TCG the kiosk's llvmpipe segfaults now and then in its AVX code path (the focus
    # preview's copy_framebuffer), never on a real CPU (packaging/README.md, "The crash on the
    # focus screen"). "max" brings the crash back.
    cpu = os.environ.get("IMAGE_TEST_CPU", DEFAULT_CPU)
    return ["qemu-system-x86_64", "-machine", f"q35,accel={accel}", "-cpu", cpu, "-smp", str(min(4, os.cpu_count() or 2)),
            "-m", "3072",
            "-drive", f"if=pflash,format=raw,readonly=on,file={OVMF_CODE}",
            "-drive", f"if=pflash,format=raw,file={vars_file}",
            "-drive", f"file={disk},format=raw,if=virtio",
            "-device", f"virtio-gpu-pci,id=video0,max_outputs=2,xres={head[0]},yres={head[1]}",
            # A display back end per head (VNC on local sockets, nobody connects): a head without
            # one stays disconnected for the guest, and -display none enables none but the first.
            "-vnc", f"unix:{out / 'vnc-head0.sock'},display=video0,head=0",
            "-vnc", f"unix:{out / 'vnc-head1.sock'},display=video0,head=1,id=head1",
            "-device", "qemu-xhci", "-device", "usb-tablet,id=tablet0",
            "-vga", "none", "-nic", "none",   # no default VGA: the virtio-gpu is the only GPU
            "-serial", f"file:{out / 'serial.log'}",
            "-serial", f"unix:{out / 'ttyS1.sock'},server=on,wait=off",
            "-qmp", f"unix:{out / 'qmp.sock'},server=on,wait=off",
            "-no-user-config"]


def connect_head(path: Path, size: tuple[int, int], timeout_s: float = 60.0) -> socket.socket:
    """A minimal VNC (RFB 3.8) client on one head's server that asks for a desktop of ``size``
    (SetDesktopSize, after announcing the ExtendedDesktopSize pseudo-encoding): QEMU passes that
    on to the virtio-gpu as the head's preferred mode and reports the head connected to the guest.
    Without it only head 0 is connected. The socket must stay open while the VM runs."""
    import struct

    deadline = time.monotonic() + timeout_s
    while True:
        vnc = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            vnc.connect(str(path))
            break
        except OSError:
            vnc.close()
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    vnc.settimeout(60)

    def receive(count: int) -> bytes:
        data = b""
        while len(data) < count:
            chunk = vnc.recv(count - len(data))
            if not chunk:
                raise RuntimeError(f"the VNC server on {path} closed the connection")
            data += chunk
        return data

    receive(12)                                         # "RFB 003.008\n"
    vnc.sendall(b"RFB 003.008\n")
    types = receive(receive(1)[0])
    if 1 not in types:
        raise RuntimeError(f"the VNC server on {path} wants authentication (types {list(types)})")
    vnc.sendall(b"\x01")                                # security: none
    if struct.unpack(">I", receive(4))[0] != 0:
        raise RuntimeError(f"the VNC server on {path} refused the connection")
    vnc.sendall(b"\x01")                                # ClientInit: shared
    receive(20)
    receive(struct.unpack(">I", receive(4))[0])         # ServerInit: size, pixel format, name
    encodings = (0, -308)                               # raw; ExtendedDesktopSize
    vnc.sendall(struct.pack(">BxH", 2, len(encodings)) + b"".join(struct.pack(">i", e) for e in encodings))
    width, height = size
    vnc.sendall(struct.pack(">BxHHBx", 251, width, height, 1) + struct.pack(">IHHHHI", 0, 0, 0, width, height, 0))
    return vnc


class Boot:
    """The running VM: serial log, QMP, milestones."""

    def __init__(self, out: Path, command: list[str], head: tuple[int, int]):
        self.out = out
        self.serial = out / "serial.log"
        self.process = subprocess.Popen(command, stdout=open(out / "qemu.log", "w"), stderr=subprocess.STDOUT)
        self.t0 = time.monotonic()
        self.qmp = Qmp(out / "qmp.sock")
        self.heads = [connect_head(out / f"vnc-head{i}.sock", head) for i in (0, 1)]
        self.milestones: dict[str, float | None] = {}
        self.notes: dict[str, str] = {}

    def text(self) -> str:
        return self.serial.read_text(errors="replace") if self.serial.exists() else ""

    def elapsed(self) -> float:
        return round(time.monotonic() - self.t0, 1)

    def wait(self, pattern: str, timeout_s: float, *, after: int = 0) -> re.Match | None:
        deadline = time.monotonic() + timeout_s
        regex = re.compile(pattern)
        while time.monotonic() < deadline:
            match = regex.search(self.text(), after)
            if match:
                return match
            if self.process.poll() is not None:
                return None
            time.sleep(0.5)
        return None

    def milestone(self, name: str, reached: bool, note: str = "") -> bool:
        self.milestones[name] = self.elapsed() if reached else None
        if note:
            self.notes[name] = note
        log(f"{'REACHED' if reached else 'MISSED '} {name} at {self.elapsed():.0f} s{': ' + note if note else ''}")
        return reached

    def screendump(self, head: int, name: str) -> Path:
        path = self.out / f"{name}.png"
        self.qmp.execute("screendump", filename=str(path), device="video0", head=head, format="png")
        return path

    def click(self, x: int, y: int, size: tuple[int, int]) -> None:
        ax = round(x * ABS_MAX / max(1, size[0] - 1))
        ay = round(y * ABS_MAX / max(1, size[1] - 1))
        move = [{"type": "abs", "data": {"axis": "x", "value": ax}}, {"type": "abs", "data": {"axis": "y", "value": ay}}]
        self.qmp.execute("input-send-event", events=move)
        time.sleep(0.3)
        self.qmp.execute("input-send-event", events=[{"type": "btn", "data": {"down": True, "button": "left"}}])
        time.sleep(0.15)
        self.qmp.execute("input-send-event", events=[{"type": "btn", "data": {"down": False, "button": "left"}}])

    def stop(self) -> None:
        for vnc in self.heads:
            vnc.close()
        if self.process.poll() is None:
            try:
                self.qmp.execute("quit")
            except (OSError, RuntimeError):
                pass
            try:
                self.process.wait(20)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


def plate_frames(head) -> dict:
    """The clean-plate frames the layer head may show between visitors: one matting background's
    sRGB code over the whole head, for the default backgrounds (the test's settings keep them)."""
    import numpy as np

    from app.colour import linear_to_srgb8
    from app.compose.backgrounds import BACKGROUNDS, DEFAULT_BACKGROUNDS

    frames = {}
    for name in DEFAULT_BACKGROUNDS:
        code = linear_to_srgb8(np.array([[BACKGROUNDS[name]]], np.float32))[0, 0]
        frames[f"a clean plate ({name})"] = np.broadcast_to(code, (head[1], head[0], 3))
    return frames


def read_png(path: Path):
    import numpy as np
    from PIL import Image

    with Image.open(path) as image:
        return np.asarray(image.convert("RGB")).copy()


def failed_units(text: str) -> list[str]:
    return sorted(set(re.findall(r"Failed to start (.+?)\.?\r?$", text, re.M))
                  | set(re.findall(r"(\S+\.service): Failed with result", text)))


def run(args) -> int:
    import numpy as np

    from app.hardware.display.qt_display import pixel_pattern

    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    image = Path(args.image)
    if not image.is_file():
        log(f"no disk image at {image}: run `make image` first")
        return 2
    for tool in ("qemu-system-x86_64", "sfdisk", "debugfs"):
        if shutil.which(tool) is None:
            log(f"{tool} not found (apt-get install qemu-system-x86 ovmf fdisk e2fsprogs)")
            return 2
    head = tuple(int(v) for v in args.head_size.lower().split("x"))
    prepared = time.monotonic()
    disk = prepare_disk(image, out, Path(args.rootfs), head)
    vars_file = out / "OVMF_VARS.fd"
    shutil.copy(OVMF_VARS, vars_file)
    log(f"disk prepared in {time.monotonic() - prepared:.0f} s; booting (TCG unless KVM works)")
    boot = Boot(out, qemu_command(disk, out, head, vars_file), head)
    slow = args.timeout_scale
    try:
        boot.milestone("systemd started", boot.wait(r"systemd\[1\]: ", 300 * slow) is not None)
        boot.milestone("data partition mounted", boot.wait(r"Mounted var-lib-bokeh\\x2dbooth\.mount", 300 * slow) is not None)
        boot.milestone("graphical.target reached", boot.wait(r"Reached target graphical\.target", 600 * slow) is not None)
        ready = boot.wait(r"Started bokeh-booth-kiosk\.service", 600 * slow)
        boot.milestone("kiosk unit active and READY (Type=notify: Started)", ready is not None)
        check = boot.wait(r"start-up check: (.*)", 300 * slow)
        boot.milestone("start-up checks passed", check is not None and "pixel for pixel" in check.group(1),
                       check.group(1)[:200] if check else "no start-up check line")
        time.sleep(5)
        failures = failed_units(boot.text())
        boot.milestone("no failed units", not failures, ", ".join(failures))
        mounts = re.search(r"session: (/ \S+ \(\S+\), /var/lib/bokeh-booth \S+ \(\S+\))", boot.text())
        boot.milestone("root read-only, data partition read-write",
                       bool(mounts) and mounts.group(1) == "/ ro (ext4), /var/lib/bokeh-booth rw (ext4)",
                       mounts.group(1) if mounts else "no mount line from the session")

        # Screendumps per head (the layer window may still be coming up: a few tries). Between
        # visitors the layer head shows the idle frame, or a clean plate while the station builds
        # its plate grid in the attract state (issue 13): a whole frame of one matting
        # background's sRGB code. Either is checked pixel for pixel.
        pattern = pixel_pattern(head[0], head[1], seed=0)
        plates = plate_frames(head)
        wrong, shown = -1, ""
        deadline = time.monotonic() + 120 * slow
        while time.monotonic() < deadline:
            layer = read_png(boot.screendump(1, "head1-layer-idle"))
            if layer.shape == pattern.shape:
                candidates = {"the idle frame": pattern, **plates}
                shown, expected = min(candidates.items(),
                                      key=lambda item: np.count_nonzero(np.any(layer != item[1], axis=2)))
                wrong = int(np.count_nonzero(np.any(layer != expected, axis=2)))
            if wrong == 0:
                break
            time.sleep(5)
        boot.milestone("layer head shows the idle frame or a clean plate pixel for pixel", wrong == 0,
                       f"{shown}" if wrong == 0 else (f"{wrong} pixels differ from {shown}" if wrong > 0
                                                      else f"screendump {layer.shape}"))
        ui = read_png(boot.screendump(0, "head0-ui-attract"))
        ui_ok = ui.shape == pattern.shape and ui.std() > 5 and not np.array_equal(ui, pattern)
        boot.milestone("UI head shows the UI", bool(ui_ok), f"std {ui.std():.1f}")

        # A whole shot by input injection.
        shot_ok = shoot(boot, head, slow)
        boot.milestone("a whole shot through the touch UI", shot_ok)
        if shot_ok:
            boot.screendump(0, "head0-ui-result")
        pictures = re.findall(r"kiosk started \(.*?: (\d+) pictures\)", boot.text())
        # A hard reset, then the picture still there.
        mark = len(boot.text())
        boot.qmp.execute("system_reset")
        started = boot.wait(r"kiosk started \(.*?: (\d+) pictures\)", 900 * slow, after=mark)
        count = int(started.group(1)) if started else -1
        boot.milestone("picture kept across a reboot", shot_ok and count >= 1,
                       f"gallery after the reboot: {count} picture(s) (before the shot: {pictures[0] if pictures else '?'})")
        # The application killed, back without staff.
        mark = len(boot.text())
        boot.wait(r"start-up check: ", 300 * slow, after=mark)   # the kiosk settled after the reboot
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as tty:
            tty.connect(str(out / "ttyS1.sock"))
            tty.sendall(b"kill\n")
        killed = boot.wait(r"image-test: killed the kiosk application", 60 * slow, after=mark)
        back = killed and boot.wait(r"kiosk started \(", 600 * slow, after=killed.end())
        boot.milestone("killed application back without staff", bool(killed and back),
                       "" if killed else "the kill hook did not report")
        if back:
            boot.wait(r"start-up check: ", 300 * slow, after=back.end())
            boot.screendump(0, "head0-ui-after-kill")
    finally:
        boot.stop()
        faults = native_faults(boot.text())
        for line in faults:
            log(f"native fault: {line}")
        report = {"milestones_s": boot.milestones, "notes": boot.notes, "head_size": list(head),
                  "native_faults": faults,
                  "accelerator": "kvm" if "accel=kvm" in " ".join(qemu_command(disk, out, head, vars_file)) else "tcg"}
        (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
        for leftover in ("disk.img", "OVMF_VARS.fd"):
            (out / leftover).unlink(missing_ok=True)
    missed = [name for name, t in boot.milestones.items() if t is None]
    log(f"{len(boot.milestones) - len(missed)} of {len(boot.milestones)} milestones reached; report {out / 'report.json'}")
    return 1 if missed else 0


def shoot(boot: Boot, head: tuple[int, int], slow: float) -> bool:
    from PySide6.QtWidgets import QApplication

    from app import config as configuration
    from tests.appliance.ui_map import metrics_from_log, visit_button_centres

    app = QApplication.instance() or QApplication(["image-test"])
    width, height, dpi = metrics_from_log(boot.text())
    settings = configuration.load([boot.out / "config.toml"])
    centres = visit_button_centres(settings, width, height, dpi)
    del app
    def visit() -> str:
        """One visit from the attract screen to the shot's end: "result", "failsafe", "restarted"
        (the kiosk started again meanwhile: begin anew) or "stuck"."""
        start = len(boot.text())

        def restarted() -> bool:
            return re.search(r"kiosk started \(", boot.text()[start:]) is not None

        steps = [("attract", (width // 2, height // 2), r"attract -> scene"),
                 ("scene", centres["scene"], r"scene -> look"), ("look", centres["look"], r"look -> focus")]
        for name, point, expect in steps:
            for _ in range(3):
                mark = len(boot.text())
                boot.click(*point, (width, height))
                if boot.wait(expect, 60 * slow, after=mark):
                    break
                if restarted():
                    return "restarted"
            else:
                log(f"the {name} screen did not move on ({expect!r})")
                return "stuck"
        deadline = time.monotonic() + 300 * slow
        mark = len(boot.text())
        while time.monotonic() < deadline:
            boot.click(*centres["take"], (width, height))
            if boot.wait(r"focus -> shooting", 10, after=mark):
                break
            if restarted():
                return "restarted"
        else:
            log("the take-the-picture button did not start the shot")
            return "stuck"
        done = boot.wait(r"shooting -> (result|failsafe)|kiosk started \(", 900 * slow, after=mark)
        if done is None:
            return "stuck"
        return done.group(1) or "restarted"

    for attempt in range(3):
        outcome = visit()
        log(f"visit {attempt + 1}: {outcome}")
        if outcome != "restarted":
            return outcome == "result"
        starts = [m.end() for m in re.finditer(r"kiosk started \(", boot.text())]
        boot.wait(r"start-up check: ", 300 * slow, after=starts[-1] if starts else 0)
    return False


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--image", default=str(REPO / "build" / "bokeh-booth.img"))
    parser.add_argument("--rootfs", default=str(REPO / "build" / "rootfs"), help="the image's root tree (the kiosk's uid)")
    parser.add_argument("--out", default=str(REPO / "build" / "image-test"))
    parser.add_argument("--head-size", default="800x600", help="each virtio-gpu head's mode (WIDTHxHEIGHT)")
    parser.add_argument("--timeout-scale", type=float, default=1.0, help="multiply every wait (a loaded machine)")
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
