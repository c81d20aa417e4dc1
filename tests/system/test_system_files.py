"""The operating-system integration in system/, checked by the tools that will read it.

Independent judges, not re-readings of our own text:
- systemd's own tools on a temporary image root: ``systemd-analyze verify`` and
  ``systemd-analyze security --offline`` (units), the real ``systemd-fstab-generator`` (fstab),
  ``systemd-sysusers`` and ``systemd-tmpfiles`` (accounts, folders: created, then inspected),
  ``systemctl --root`` (what system/install.sh enabled and masked);
- a real JavaScript engine (Node) running the polkit rule against udisks-style requests, and
  Node's bundled acorn parser in ECMAScript 5 mode (polkitd's duktape speaks ES5);
- for udev, a strict reader and evaluator of udev(7) syntax (tests/system/udev_syntax.py):
  Debian 12's udev has no ``udevadm verify``;
- system/paths.toml, the install locations packaging uses, against every unit and rule.

The image root is a temporary folder: a copy of this machine's /usr/lib/systemd/system (the
units systemd itself ships, so dependencies resolve), then system/install.sh run into it.
One executable is a stub, because this development machine does not have it installed: the
PyInstaller bundle (``executable`` in paths.toml), whose ``session`` command runs sway and the kiosk.
Every other command a unit names is copied from this machine, and a command that is neither
stubbed nor present here makes verify fail.
Needs: Debian's ``systemd`` package (systemd-analyze, systemd-sysusers, systemd-tmpfiles,
systemctl), Node.js, and root (systemd-tmpfiles chowns the folders it creates).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import stat
import subprocess
import tomllib
from pathlib import Path, PurePosixPath

import pytest

from tests.system.udev_syntax import Device, UdevSyntaxError, evaluate, parse_rules

REPO = Path(__file__).resolve().parents[2]
SYSTEM = REPO / "system"
KIOSK_UNIT = "bokeh-booth-kiosk.service"
KIOSK_SOURCE = SYSTEM / "systemd" / KIOSK_UNIT
HOST_UNITS = Path("/usr/lib/systemd/system")
FSTAB_GENERATOR = Path("/usr/lib/systemd/system-generators/systemd-fstab-generator")
TOOL_TIMEOUT_S = 60  # guards against a hang only
PATH_KEYS = {
    "install_dir", "executable", "data_dir", "gallery_dir", "calibration_dir", "log_dir",
    "system_config", "user_config", "kiosk_user", "kiosk_group",
}
# Highest acceptable `systemd-analyze security` exposure for the kiosk, times ten (2.0 = "OK").
EXPOSURE_THRESHOLD = 20


def run(argv, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(a) for a in argv],
        capture_output=True, text=True, timeout=TOOL_TIMEOUT_S, check=False, **kwargs,
    )


@pytest.fixture(scope="module")
def paths() -> dict[str, str]:
    with open(SYSTEM / "paths.toml", "rb") as f:
        return tomllib.load(f)


# --------------------------------------------------------------------------- unit file reading

def read_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """Sections → key → every value given (in order), as systemd.syntax(7) lays them out."""
    sections: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] | None = None
    pending = ""
    for raw in text.splitlines():
        line = pending + raw.strip() if pending else raw.strip()
        if line.endswith("\\"):
            pending = line[:-1] + " "
            continue
        pending = ""
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
            continue
        assert current is not None, f"assignment before any section: {line!r}"
        key, sep, value = line.partition("=")
        assert sep, f"not KEY=VALUE: {line!r}"
        current.setdefault(key.strip(), []).append(value.strip())
    return sections


def exec_command_paths(unit: dict[str, dict[str, list[str]]]) -> list[str]:
    """The program path of every Exec*= line, without systemd's prefix characters."""
    programs = []
    for key, values in unit.get("Service", {}).items():
        if key.startswith("Exec"):
            for value in values:
                programs.append(shlex.split(value)[0].lstrip("-+@:!"))
    return programs


def one(unit, section: str, key: str) -> str:
    values = unit[section].get(key, [])
    assert len(values) == 1, f"[{section}] {key}= given {len(values)} times: {values}"
    return values[0]


def words(unit, section: str, key: str) -> list[str]:
    return [w for value in unit[section].get(key, []) for w in value.split()]


def seconds(value: str) -> float:
    """A systemd time span ("30s", "2min", "500ms", "5") in seconds."""
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*(ms|s|min|h)?", value)
    assert m, f"not a time span: {value!r}"
    return float(m[1]) * {"ms": 1e-3, "s": 1.0, None: 1.0, "min": 60.0, "h": 3600.0}[m[2]]


def is_under(path: str, folder: str) -> bool:
    path_, folder_ = PurePosixPath(path), PurePosixPath(folder)
    return path_ == folder_ or folder_ in path_.parents


def colon_file(path: Path) -> dict[str, list[str]]:
    """/etc/passwd or /etc/group: name → its colon-separated fields."""
    return {line.split(":")[0]: line.split(":") for line in path.read_text().splitlines() if line}


@pytest.fixture(scope="module")
def kiosk() -> dict[str, dict[str, list[str]]]:
    return read_unit(KIOSK_SOURCE.read_text())


# --------------------------------------------------------------------------- the image root

def stubbed_executables(paths) -> dict[str, str]:
    """Commands not installed on a development machine → what the stub stands for."""
    return {
        paths["executable"]: "the PyInstaller bundle installed by packaging",
    }


def place_commands(root: Path, unit, paths) -> None:
    stubs = stubbed_executables(paths)
    for program in exec_command_paths(unit):
        target = root / program.lstrip("/")
        target.parent.mkdir(parents=True, exist_ok=True)
        if program in stubs:
            target.write_text(f"#!/bin/sh\n# stub for {stubs[program]}\nexit 0\n")
            target.chmod(0o755)
        elif Path(program).is_file():
            shutil.copy2(program, target)
        # else: leave it missing; verify must then fail.


@pytest.fixture(scope="module")
def image_root(tmp_path_factory, kiosk, paths) -> Path:
    root = tmp_path_factory.mktemp("image")
    shutil.copytree(HOST_UNITS, root / "usr/lib/systemd/system", symlinks=True)
    add_seatd_unit_stub(root)
    place_commands(root, kiosk, paths)
    result = run([SYSTEM / "install.sh", root])
    assert result.returncode == 0, result.stderr
    return root


SEATD_STUB = "[Unit]\nDescription=stand-in for Debian's seatd.service\n[Service]\nExecStart=/bin/true\n" \
             "[Install]\nWantedBy=multi-user.target\n"


def add_seatd_unit_stub(root: Path) -> None:
    """Debian's seatd package ships seatd.service in the image; a development machine may not
    have it, and install.sh enables it (a stand-in with the same [Install] section)."""
    unit = root / "usr/lib/systemd/system/seatd.service"
    if not unit.exists():
        unit.write_text(SEATD_STUB)


@pytest.fixture(scope="module")
def generated_mounts(image_root, tmp_path_factory) -> dict[str, dict[str, dict[str, list[str]]]]:
    """The mount units systemd-fstab-generator makes from the installed /etc/fstab."""
    out = tmp_path_factory.mktemp("generator")
    env = dict(os.environ, SYSTEMD_FSTAB=str(image_root / "etc/fstab"), SYSTEMD_PROC_CMDLINE="")
    result = run([FSTAB_GENERATOR, out, out, out], env=env)
    assert result.returncode == 0, result.stderr
    units = {p.name: read_unit(p.read_text()) for p in out.glob("*.mount")}
    for p in out.glob("*.mount"):
        shutil.copy2(p, image_root / "etc/systemd/system" / p.name)
    return units


def verify_problems(root: Path, *unit_names: str) -> str:
    """What `systemd-analyze verify` objects to; '' when the units are clean.

    systemd 252 exits 0 after parse warnings ("Unknown key", "Failed to parse ..., ignoring"),
    so anything it prints counts as a problem, as does a non-zero exit.
    """
    result = run([
        "systemd-analyze", "verify", "--man=no", "--generators=no", f"--root={root}", "--", *unit_names,
    ])
    problems = (result.stdout + result.stderr).strip()
    if result.returncode != 0 and not problems:
        problems = f"exit status {result.returncode}"
    return problems


# --------------------------------------------------------------------------- paths.toml

def test_paths_toml_names_every_path_once_and_absolutely(paths):
    assert set(paths) == PATH_KEYS
    for key in PATH_KEYS - {"kiosk_user", "kiosk_group"}:
        value = paths[key]
        assert value.startswith("/") and value == os.path.normpath(value), f"{key} = {value!r}"
    assert is_under(paths["executable"], paths["install_dir"])
    for key in ("gallery_dir", "calibration_dir", "log_dir", "user_config"):
        assert is_under(paths[key], paths["data_dir"]), f"{key} is not on the data partition"
    assert not is_under(paths["system_config"], paths["data_dir"])
    assert re.fullmatch(r"[a-z_][a-z0-9_-]*", paths["kiosk_user"])


# --------------------------------------------------------------------------- systemd units

def test_kiosk_unit_passes_systemd_analyze_verify(image_root):
    assert verify_problems(image_root, KIOSK_UNIT) == ""


@pytest.mark.parametrize(
    ("description", "old", "new"),
    [
        ("misspelt key", "NotifyAccess=all", "NotifyAcess=all"),
        ("bad value", "ProtectSystem=strict", "ProtectSystem=strictly"),
        ("bad time span", "WatchdogSec=30s", "WatchdogSec=thirty"),
        ("unknown service type", "Type=notify", "Type=notifyy"),
        ("executable not installed", "ExecStart=/opt/bokeh-booth/bokeh-booth", "ExecStart=/opt/bokeh-booth/bokeh-boothh"),
    ],
)
def test_verify_rejects_a_broken_copy_of_the_kiosk_unit(image_root, description, old, new):
    text = KIOSK_SOURCE.read_text()
    assert old in text, f"the breakage {description!r} no longer applies"
    name = "broken-kiosk.service"
    (image_root / "etc/systemd/system" / name).write_text(text.replace(old, new, 1))
    try:
        assert verify_problems(image_root, name) != "", description
    finally:
        (image_root / "etc/systemd/system" / name).unlink()


def test_commands_outside_the_image_are_exactly_the_documented_stubs(kiosk, paths):
    missing_here = {p for p in exec_command_paths(kiosk) if not Path(p).is_file()}
    assert missing_here <= set(stubbed_executables(paths)), missing_here


def test_kiosk_runs_the_bundles_sway_session_as_the_kiosk_user_without_a_pam_session(kiosk, paths, image_root):
    argv = shlex.split(one(kiosk, "Service", "ExecStart"))
    assert argv == [paths["executable"], "session"]
    assert one(kiosk, "Service", "User") == paths["kiosk_user"]
    assert one(kiosk, "Service", "Group") == paths["kiosk_group"]
    # No PAM session: pam_systemd would move the processes out of the unit's cgroup (READY=1 and
    # the watchdog pings dropped, seen on the booted image). The seat comes from seatd instead.
    assert "PAMName" not in kiosk["Service"]
    assert "LIBSEAT_BACKEND=seatd" in words(kiosk, "Service", "Environment")
    assert "seatd.service" in words(kiosk, "Unit", "Wants") and "seatd.service" in words(kiosk, "Unit", "After")
    assert not (image_root / "etc/pam.d/bokeh-booth-kiosk").exists()
    # XDG_RUNTIME_DIR is the unit's own runtime folder (no /run/user, so ProtectHome= holds).
    assert one(kiosk, "Service", "RuntimeDirectory") == "bokeh-booth"
    assert "XDG_RUNTIME_DIR=/run/bokeh-booth" in words(kiosk, "Service", "Environment")


def test_kiosk_unit_settings_from_the_design(kiosk):
    expected = {
        ("Service", "Type"): "notify",
        ("Service", "NotifyAccess"): "all",
        ("Service", "Restart"): "always",
        ("Service", "RuntimeDirectoryMode"): "0700",
        ("Service", "RuntimeDirectoryPreserve"): "yes",
        ("Service", "NoNewPrivileges"): "yes",
        ("Service", "ProtectSystem"): "strict",
        ("Service", "PrivateTmp"): "yes",
        ("Service", "ProtectHome"): "yes",
        ("Service", "ProtectKernelTunables"): "yes",
        ("Service", "ProtectKernelModules"): "yes",
        ("Service", "ProtectControlGroups"): "yes",
        ("Service", "RestrictSUIDSGID"): "yes",
        ("Service", "LockPersonality"): "yes",
        ("Service", "RestrictNamespaces"): "yes",
        ("Service", "SystemCallArchitectures"): "native",
        ("Service", "DevicePolicy"): "closed",
    }
    actual = {k: one(kiosk, *k) for k in expected}
    assert actual == expected
    assert one(kiosk, "Service", "StandardInput") == "null"
    assert seconds(one(kiosk, "Service", "WatchdogSec")) > 0
    assert seconds(one(kiosk, "Service", "RestartSec")) > 0
    assert int(one(kiosk, "Unit", "StartLimitBurst")) > 1
    assert "getty@tty1.service" in words(kiosk, "Unit", "Conflicts")
    assert "WLR_LIBINPUT_NO_DEVICES=1" in words(kiosk, "Service", "Environment")


def test_kiosk_writes_only_to_the_data_partition_runtime_dir_and_sticks(kiosk, paths):
    writable = [w.lstrip("-") for w in words(kiosk, "Service", "ReadWritePaths")]
    assert paths["data_dir"] in writable
    assert set(writable) <= {paths["data_dir"], "/media"}, writable
    for key in ("gallery_dir", "calibration_dir", "log_dir", "user_config"):
        assert any(is_under(paths[key], w) for w in writable), key
    for key in ("install_dir", "system_config"):
        assert not any(is_under(paths[key], w) for w in writable), key


def test_kiosk_devices_are_the_ones_the_hardware_needs(kiosk):
    allowed = {value.split()[0]: value.split()[1] for value in kiosk["Service"]["DeviceAllow"]}
    needed = {"char-drm", "char-input", "char-i2c", "char-usb_device", "char-video4linux"}
    assert needed <= set(allowed), needed - set(allowed)
    assert not any(d.startswith("block-") or "*" in d for d in allowed), allowed
    # "char-i2c" resolves only if i2c-dev is loaded before the kiosk starts.
    modules = (SYSTEM / "modules-load.d/bokeh-booth.conf").read_text().split()
    assert "i2c-dev" in [m for m in modules if not m.startswith("#")]


def test_kiosk_creates_the_data_folders_from_the_installed_tmpfiles_config(kiosk, paths, image_root):
    (pre,) = kiosk["Service"]["ExecStartPre"]
    argv = shlex.split(pre)
    assert argv[0] == "-+/usr/bin/systemd-tmpfiles"
    assert f"--prefix={paths['data_dir']}" in argv and "--create" in argv
    installed = image_root / argv[-1].lstrip("/")
    assert installed.read_text() == (SYSTEM / "tmpfiles.d/bokeh-booth.conf").read_text()


def test_kiosk_starts_after_the_data_mount_the_fstab_generates(kiosk, paths, generated_mounts):
    escaped = run(["systemd-escape", "--path", "--suffix=mount", paths["data_dir"]]).stdout.strip()
    assert escaped in generated_mounts
    assert escaped in words(kiosk, "Unit", "After")


def test_kiosk_hardening_exposure_is_low(image_root):
    result = run([
        "systemd-analyze", "security", "--offline=yes", f"--root={image_root}",
        f"--threshold={EXPOSURE_THRESHOLD}", "--no-pager", KIOSK_UNIT,
    ])
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr


def test_exposure_check_fails_without_the_sandbox(image_root):
    text = KIOSK_SOURCE.read_text()
    start, end = text.index("# --- Sandbox"), text.index("[Install]")
    name = "unsandboxed-kiosk.service"
    (image_root / "etc/systemd/system" / name).write_text(text[:start] + text[end:])
    try:
        result = run([
            "systemd-analyze", "security", "--offline=yes", f"--root={image_root}",
            f"--threshold={EXPOSURE_THRESHOLD}", "--no-pager", name,
        ])
        assert result.returncode != 0
    finally:
        (image_root / "etc/systemd/system" / name).unlink()


# --------------------------------------------------------------------------- install.sh results

def test_install_enables_the_kiosk_and_masks_what_grabs_the_camera(image_root):
    def systemctl(*args):
        return run(["systemctl", f"--root={image_root}", *args]).stdout.strip()

    assert systemctl("is-enabled", KIOSK_UNIT) == "enabled"
    assert systemctl("get-default") == "graphical.target"
    assert systemctl("is-enabled", "getty@tty1.service") == "masked"
    for monitor in ("gvfs-gphoto2-volume-monitor.service", "gvfs-mtp-volume-monitor.service"):
        assert systemctl("--global", "is-enabled", monitor) == "masked", monitor
    # No login prompt on another terminal, no reboot from Ctrl+Alt+Del.
    assert systemctl("is-enabled", "autovt@tty2.service") == "masked"
    assert (image_root / "etc/systemd/system/ctrl-alt-del.target").resolve() == Path("/dev/null")


def test_keyboards_cannot_reach_a_terminal_or_the_kernel(image_root):
    import configparser

    logind = configparser.ConfigParser()
    logind.optionxform = str
    logind.read(image_root / "usr/lib/systemd/logind.conf.d/bokeh-booth.conf")
    assert logind["Login"]["NAutoVTs"] == "0" and logind["Login"]["ReserveVT"] == "0"
    assert logind["Login"]["HandlePowerKey"] == "ignore"
    sysctl = (image_root / "usr/lib/sysctl.d/50-bokeh-booth.conf").read_text()
    assert any(line.replace(" ", "") == "kernel.sysrq=0" for line in sysctl.splitlines())


def test_install_puts_the_default_config_where_paths_toml_says(paths):
    assert f"put 0644 config/config.toml {paths['system_config']}\n" in (SYSTEM / "install.sh").read_text()


def test_every_system_file_is_installed_and_explained():
    not_shipped = {"README.md", "paths.toml", "install.sh"}
    files = sorted(str(p.relative_to(SYSTEM)) for p in SYSTEM.rglob("*") if p.is_file())
    install = (SYSTEM / "install.sh").read_text()
    readme = (SYSTEM / "README.md").read_text()
    for name in files:
        if name not in not_shipped:
            assert f" {name} " in install, f"install.sh does not install {name}"
        if name != "README.md":
            assert name in readme, f"system/README.md does not explain {name}"


# --------------------------------------------------------------------------- accounts and folders

def test_sysusers_creates_the_kiosk_account_in_the_image(image_root, paths):
    passwd = colon_file(image_root / "etc/passwd")
    user = passwd[paths["kiosk_user"]]
    assert user[5] == paths["data_dir"]  # home: Qt/Mesa caches on the writable partition
    assert user[6] == "/usr/sbin/nologin"
    assert int(user[2]) < 1000  # a system account
    groups = {name: fields[3].split(",") for name, fields in colon_file(image_root / "etc/group").items()}
    for group in ("video", "render", "input", "i2c", "plugdev"):
        assert paths["kiosk_user"] in groups[group], group
    assert paths["kiosk_group"] in groups


def test_sysusers_dry_run_accepts_ours_and_rejects_a_broken_copy(tmp_path):
    fresh = tmp_path / "root"
    fresh.mkdir()
    conf = SYSTEM / "sysusers.d/bokeh-booth.conf"
    good = run(["systemd-sysusers", f"--root={fresh}", "--dry-run", conf])
    assert good.returncode == 0, good.stderr
    assert "Creating user 'bokehbooth'" in good.stdout + good.stderr
    broken = tmp_path / "broken.conf"
    broken.write_text(conf.read_text().replace(" /var/lib/", " var/lib/"))  # relative home
    bad = run(["systemd-sysusers", f"--root={fresh}", "--dry-run", broken])
    assert bad.returncode != 0
    assert not (fresh / "etc/passwd").exists()


def test_tmpfiles_creates_the_data_folders_for_the_kiosk_user(image_root, paths):
    conf = image_root / "usr/lib/tmpfiles.d/bokeh-booth.conf"
    result = run(["systemd-tmpfiles", f"--root={image_root}", "--create", conf])
    assert result.returncode == 0, result.stderr
    uid = int(colon_file(image_root / "etc/passwd")[paths["kiosk_user"]][2])
    for key in ("data_dir", "gallery_dir", "calibration_dir", "log_dir"):
        folder = image_root / paths[key].lstrip("/")
        info = folder.stat()
        assert stat.S_ISDIR(info.st_mode), key
        assert info.st_uid == uid, key
        assert stat.S_IMODE(info.st_mode) == 0o750, (key, oct(info.st_mode))


def test_tmpfiles_config_stays_on_the_data_partition(paths):
    lines = [l.split() for l in (SYSTEM / "tmpfiles.d/bokeh-booth.conf").read_text().splitlines()
             if l.strip() and not l.startswith("#")]
    assert lines
    for fields in lines:
        assert is_under(fields[1], paths["data_dir"]), fields
        if fields[1] == f"{paths['data_dir']}/journal":   # journald's folder, bound to /var/log/journal
            assert (fields[3], fields[4]) == ("root", "systemd-journal"), fields
            continue
        assert fields[3] == paths["kiosk_user"] and fields[4] == paths["kiosk_group"], fields


def test_tmpfiles_rejects_a_broken_copy(image_root, tmp_path):
    broken = tmp_path / "broken.conf"
    text = (SYSTEM / "tmpfiles.d/bokeh-booth.conf").read_text()
    broken.write_text(text.replace(" bokehbooth ", " bokehboth ", 1))  # unknown user
    assert run(["systemd-tmpfiles", f"--root={image_root}", "--create", broken]).returncode != 0


# --------------------------------------------------------------------------- fstab

def test_fstab_mounts_root_read_only_and_data_without_exec(generated_mounts, paths, image_root):
    def options(unit):
        return one(unit, "Mount", "Options").split(",")

    data = next(u for u in generated_mounts.values() if one(u, "Mount", "Where") == paths["data_dir"])
    assert one(data, "Mount", "Type") == "ext4"
    assert {"rw", "noexec", "nosuid", "nodev"} <= set(options(data))
    root = generated_mounts["-.mount"]
    assert "ro" in options(root) and "rw" not in options(root)
    tmp = generated_mounts["tmp.mount"]
    assert one(tmp, "Mount", "Type") == "tmpfs"
    assert verify_problems(image_root, *sorted(generated_mounts)) == ""


def test_fstab_gives_state_folders_ram_and_the_journal_the_data_partition(generated_mounts, paths, image_root):
    """The boot faults seen on the booted image, at their cause: logind's StateDirectory
    (/var/lib/systemd/linger) and udisks' /var/lib/udisks2 on the read-only root; the journal lost
    at every reboot; the Pi's bootfs line on the PC image (a 90 s device timeout)."""
    by_where = {one(u, "Mount", "Where"): u for u in generated_mounts.values()}
    for folder in ("/var/lib/systemd", "/var/lib/udisks2"):
        assert one(by_where[folder], "Mount", "Type") == "tmpfs", folder
        assert (image_root / folder.lstrip("/")).is_dir(), f"no mount point {folder} in the image"
    journal = by_where["/var/log/journal"]
    assert one(journal, "Mount", "What") == f"{paths['data_dir']}/journal"
    assert "bind" in one(journal, "Mount", "Options").split(",")
    assert paths["data_dir"] in words(journal, "Unit", "RequiresMountsFor") + words(journal, "Unit", "After") or \
        any(paths["data_dir"].replace("/", "-").strip("-") in w for w in words(journal, "Unit", "After"))
    assert not any(one(u, "Mount", "Where") == "/boot/firmware" for u in generated_mounts.values())
    journald = (image_root / "usr/lib/systemd/journald.conf.d/bokeh-booth.conf").read_text()
    assert "Storage=persistent" in journald.splitlines()
    tmpfiles = (SYSTEM / "tmpfiles.d/bokeh-booth.conf").read_text()
    assert re.search(r"^d\s+/var/lib/bokeh-booth/journal\s+2755\s+root\s+systemd-journal", tmpfiles, re.M)
    # Login records go to RAM (systemd-update-utmp: "Failed to write wtmp record" on a read-only root).
    for record in ("wtmp", "btmp", "lastlog"):
        assert os.readlink(image_root / "var/log" / record) == f"/run/{record}"


def test_the_raspberry_pi_image_alone_gets_the_bootfs_line(tmp_path):
    root = tmp_path / "pi"
    (root / "boot/firmware").mkdir(parents=True)
    (root / "boot/firmware/config.txt").write_text("# firmware\n")
    for folder in ("usr/lib/systemd/system", "etc/systemd/system"):
        (root / folder).mkdir(parents=True, exist_ok=True)
    for unit in Path("/usr/lib/systemd/system").glob("*"):
        target = root / "usr/lib/systemd/system" / unit.name
        if unit.is_symlink():
            target.symlink_to(os.readlink(unit))
        elif unit.is_file():
            shutil.copy2(unit, target)
    add_seatd_unit_stub(root)
    done = run([str(SYSTEM / "install.sh"), str(root)])
    assert done.returncode == 0, done.stderr
    lines = [l.split() for l in (root / "etc/fstab").read_text().splitlines() if l.strip() and not l.startswith("#")]
    assert [l[1] for l in lines if l[0] == "LABEL=bootfs"] == ["/boot/firmware"]


# --------------------------------------------------------------------------- udev

@pytest.fixture(scope="module")
def udev_rules():
    return parse_rules((SYSTEM / "udev/70-bokeh-booth.rules").read_text())


CAMERA = {"DEVTYPE": "usb_device"}


@pytest.mark.parametrize(
    ("device", "group"),
    [
        (Device("add", "i2c-dev", "i2c-3"), "i2c"),
        (Device("add", "usb", "1-1", {**CAMERA, "ID_USB_INTERFACES": ":060101:"}), "plugdev"),
        (Device("change", "usb", "1-1", {**CAMERA, "ID_USB_INTERFACES": ":ff0000:060101:"}), "plugdev"),
        (Device("add", "usb", "1-2", {**CAMERA, "ID_GPHOTO2": "1", "ID_USB_INTERFACES": ":ffff00:"}),
         "plugdev"),
        (Device("add", "dma_heap", "linux,cma"), "video"),
        # A USB stick, a camera's interface node, a removed camera, a keyboard: left alone.
        (Device("add", "usb", "1-3", {**CAMERA, "ID_USB_INTERFACES": ":080650:"}), None),
        (Device("add", "usb", "1-1:1.0", {"DEVTYPE": "usb_interface", "ID_USB_INTERFACES": ":060101:"}),
         None),
        (Device("remove", "usb", "1-1", {**CAMERA, "ID_USB_INTERFACES": ":060101:"}), None),
        (Device("add", "input", "event3"), None),
    ],
)
def test_udev_rules_give_the_kiosk_its_devices_and_nothing_else(udev_rules, device, group):
    outcome = evaluate(udev_rules, device)
    assert outcome.group == group
    assert outcome.mode == ("0660" if group else None)
    assert "UDISKS_IGNORE" not in outcome.env


def test_udev_groups_exist_in_the_image(udev_rules, image_root):
    groups = set(colon_file(image_root / "etc/group"))
    named = {p.value for r in udev_rules for p in r.assignments if p.key == "GROUP"}
    assert named and named <= groups, named - groups


def test_no_udev_rule_hides_usb_sticks_from_udisks():
    for path in (SYSTEM / "udev").iterdir():
        for line in path.read_text().splitlines():
            if not line.lstrip().startswith("#"):
                assert "UDISKS_IGNORE" not in line and "UDISKS_AUTO" not in line, (path.name, line)


@pytest.mark.parametrize(
    "text",
    [
        'SUBSYSTEM=="i2c-dev", GROUP=="i2c"',  # match operator on an assignment key
        'SUBSYSTEM="i2c-dev", GROUP="i2c"',  # assignment to a match-only key
        'SUBSYSTEM=="i2c-dev", GRUOP="i2c"',  # unknown key
        "SUBSYSTEM==i2c-dev, GROUP=\"i2c\"",  # unquoted value
        'SUBSYSTEM=="i2c-dev" GROUP="i2c"',  # missing comma
        'SUBSYSTEM=="i2c-dev", GROUP="i2c',  # unterminated quote
        'SUBSYSTEM=="i2c-dev", GROUP="i2c",',  # trailing comma
        'ENV=="1", GROUP="plugdev"',  # ENV without {property}
        'SUBSYSTEM=="i2c-dev", MODE="rw-rw----"',  # MODE not octal
        'SUBSYSTEM=="usb"',  # matches and never assigns
        'ACTION=="remove", GOTO="nowhere"',  # GOTO without LABEL
        'LABEL="back"\nACTION=="remove", GOTO="back"',  # GOTO backwards
    ],
)
def test_udev_reader_rejects_malformed_rules(text):
    with pytest.raises(UdevSyntaxError):
        parse_rules(text)


# --------------------------------------------------------------------------- polkit

POLKIT_RULE = SYSTEM / "polkit/50-bokeh-booth-udisks.rules"
UDISKS = "org.freedesktop.udisks2."
STICK = {"drive.removable": "true", "drive.removable.bus": "usb"}
KIOSK_SUBJECT = {"user": "bokehbooth"}
POLKIT_CASES = [
    # (why, action, details, subject, answer)
    ("mount FAT32 stick", "filesystem-mount", {**STICK, "id.type": "vfat"}, KIOSK_SUBJECT, "yes"),
    ("mount exFAT stick", "filesystem-mount", {**STICK, "id.type": "exfat"}, KIOSK_SUBJECT, "yes"),
    ("mount NTFS stick", "filesystem-mount", {**STICK, "id.type": "ntfs"}, KIOSK_SUBJECT, "yes"),
    ("stick seen on another seat", "filesystem-mount-other-seat", {**STICK, "id.type": "vfat"},
     KIOSK_SUBJECT, "yes"),
    ("power off stick", "power-off-drive", STICK, KIOSK_SUBJECT, "yes"),
    ("ext4 stick", "filesystem-mount", {**STICK, "id.type": "ext4"}, KIOSK_SUBJECT, None),
    ("internal disk's FAT partition", "filesystem-mount", {"id.type": "vfat"}, KIOSK_SUBJECT, None),
    ("the Pi's own SD card", "filesystem-mount",
     {"drive.removable": "true", "drive.removable.bus": "sdio", "id.type": "vfat"}, KIOSK_SUBJECT, None),
    ("system mount", "filesystem-mount-system", {**STICK, "id.type": "vfat"}, KIOSK_SUBJECT, None),
    ("unmount another user's mount", "filesystem-unmount-others", {**STICK, "id.type": "vfat"},
     KIOSK_SUBJECT, None),
    ("power off internal drive", "power-off-drive", {}, KIOSK_SUBJECT, None),
    ("format the stick", "modify-device", {**STICK, "id.type": "vfat"}, KIOSK_SUBJECT, None),
    ("another user", "filesystem-mount", {**STICK, "id.type": "vfat"}, {"user": "visitor"}, None),
    ("another user in the kiosk's groups", "power-off-drive", STICK,
     {"user": "visitor", "groups": ["visitor", "plugdev", "bokehbooth"]}, None),
    ("reboot", None, {}, KIOSK_SUBJECT, None),
]


def run_polkit_rule(rule_path: Path, tmp_path: Path, cases) -> dict:
    cases_file = tmp_path / "cases.json"
    cases_file.write_text(json.dumps([
        {"action": (UDISKS + a) if a else "org.freedesktop.login1.reboot", "details": d, "subject": s}
        for _, a, d, s, _ in cases
    ]))
    result = run(["node", Path(__file__).with_name("polkit_harness.js"), rule_path, cases_file])
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def node_check(rule_path: Path, tmp_path: Path) -> subprocess.CompletedProcess:
    """`node --check` (syntax only); node wants a .js name for that."""
    script = tmp_path / (rule_path.name + ".js")
    shutil.copyfile(rule_path, script)
    return run(["node", "--check", script])


def test_polkit_rule_is_valid_javascript(tmp_path):
    result = node_check(POLKIT_RULE, tmp_path)
    assert result.returncode == 0, result.stderr
    broken = tmp_path / "broken.rules"
    broken.write_text(POLKIT_RULE.read_text().replace("});", "}", 1))
    assert node_check(broken, tmp_path).returncode != 0


def test_polkit_rule_is_ecmascript_5_for_polkitds_duktape(tmp_path):
    check = (
        "const acorn = require('internal/deps/acorn/acorn/dist/acorn');"
        "acorn.parse(require('fs').readFileSync(process.argv[1], 'utf8'), {ecmaVersion: 5});"
    )
    assert run(["node", "--expose-internals", "-e", check, POLKIT_RULE]).returncode == 0
    es6 = tmp_path / "es6.rules"
    es6.write_text(POLKIT_RULE.read_text().replace("var KIOSK_USER", "const KIOSK_USER"))
    assert node_check(es6, tmp_path).returncode == 0  # valid modern JS ...
    assert run(["node", "--expose-internals", "-e", check, es6]).returncode != 0  # ... but not ES5


def test_polkit_rule_allows_only_stick_export_for_the_kiosk_user(tmp_path):
    outcome = run_polkit_rule(POLKIT_RULE, tmp_path, POLKIT_CASES)
    assert outcome["rules"] == 1
    got = {why: answer for (why, *_), answer in zip(POLKIT_CASES, outcome["answers"])}
    assert got == {why: expected for why, *_, expected in POLKIT_CASES}


def test_polkit_behaviour_check_notices_a_too_generous_rule(tmp_path):
    generous = tmp_path / "generous.rules"
    anchor = "if (subject.user !== KIOSK_USER) {"
    grant_all = 'if (action.id.indexOf("udisks2") >= 0) { return polkit.Result.YES; }\n    '
    assert anchor in POLKIT_RULE.read_text()
    generous.write_text(POLKIT_RULE.read_text().replace(anchor, grant_all + anchor))
    outcome = run_polkit_rule(generous, tmp_path, POLKIT_CASES)
    assert outcome["answers"] != [expected for *_, expected in POLKIT_CASES]


# --------------------------------------------------------------------------- firmware

def test_raspberry_pi_i2c_gpio_overlay_makes_a_bus_for_the_tic():
    lines = [l.strip() for l in (SYSTEM / "boot/config.txt.d/i2c-gpio.txt").read_text().splitlines()
             if l.strip() and not l.startswith("#")]
    settings = [l.split("=", 1) for l in lines]
    assert all(len(s) == 2 for s in settings), lines
    overlays = [v for k, v in settings if k == "dtoverlay" and v.split(",")[0] == "i2c-gpio"]
    assert len(overlays) == 1
    params = dict(p.split("=") for p in overlays[0].split(",")[1:])
    sda, scl = int(params["i2c_gpio_sda"]), int(params["i2c_gpio_scl"])
    assert sda != scl and {sda, scl} <= set(range(28))
    assert int(params["bus"]) > 1  # not a hardware bus number (0 and 1)
    if {sda, scl} & {2, 3}:
        # The hardware controller owns GPIO 2/3 unless switched off.
        assert ["dtparam", "i2c_arm=off"] in settings
