#!/usr/bin/env python3
"""Inspect an appliance root file system: is it the image system/ and packaging/ describe?

    python3 packaging/image/inspect_rootfs.py ROOTFS [--data DATA_TREE] [--no-debian]

``inspect_rootfs(root)`` returns a list of problems, each naming the path and what is wrong;
empty means the tree passes. packaging/build-image.sh runs it on every real build (and stops on a
problem); tests/packaging/test_image_rootfs.py runs it on a tree made by system/install.sh.

Checked (paths from system/paths.toml; symbolic links resolved inside ROOTFS, never on the host):
- the bundle: the executable is a regular executable file; nothing in the install folder is
  writable by group or others (or, with ``expect_root_owned``, owned by anyone but root);
- the kiosk account: in /etc/passwd with a no-login shell, home on the data partition, a system
  uid, a locked password in /etc/shadow, member of the groups its sysusers.d file lists;
  root has no usable password either (no console login at all);
- the kiosk unit is enabled (a link in the ``.wants`` folder of each ``WantedBy=`` target),
  ``default.target`` is ``graphical.target``, ``getty@tty1`` is masked, gvfs's gphoto2 (and MTP)
  volume monitors are masked for user sessions;
- the polkit rule, udev rules, PAM service, sysusers/tmpfiles files are in their standard places
  and not writable by group or others;
- /etc/fstab mounts / read-only and the data partition read-write, noexec, nosuid, nodev;
  the mount point exists;
- every ``StateDirectory=`` of the image's services exists or is on a writable mount;
- with ``debian=True`` (a real build): the programs the unit runs, sway, seatd and the kiosk's
  shell exist; every ELF file in the bundle finds each library it needs (``DT_NEEDED``) in the
  bundle, on its RPATH/RUNPATH or in the image's library folders;
- with ``data``: the data partition's tree has the data folders, owned by the kiosk user, 0750.

Standard library only: it runs with the build machine's python3, outside the venv.
"""

from __future__ import annotations

import argparse
import os
import shlex
import stat
import sys
import tomllib
from pathlib import Path, PurePosixPath

REPO = Path(__file__).resolve().parents[2]
PATHS_TOML = REPO / "system" / "paths.toml"
UNIT = "bokeh-booth-kiosk.service"
UNIT_DIR = "usr/lib/systemd/system"
NOLOGIN_SHELLS = ("/usr/sbin/nologin", "/sbin/nologin", "/bin/false", "/usr/bin/false")
MASKED_USER_UNITS = ("gvfs-gphoto2-volume-monitor.service", "gvfs-mtp-volume-monitor.service")
INSTALLED_FILES = (
    f"{UNIT_DIR}/{UNIT}",
    "usr/lib/sysusers.d/bokeh-booth.conf",
    "usr/lib/tmpfiles.d/bokeh-booth.conf",
    "usr/lib/udev/rules.d/70-bokeh-booth.rules",
    "usr/share/polkit-1/rules.d/50-bokeh-booth-udisks.rules",
    "etc/fstab",
)
DATA_FOLDER_KEYS = ("data_dir", "gallery_dir", "calibration_dir", "log_dir")


def load_paths(paths_toml: Path = PATHS_TOML) -> dict[str, str]:
    return tomllib.loads(paths_toml.read_text(encoding="utf-8"))


def in_root(root: Path, path: str | PurePosixPath) -> Path:
    """``/etc/fstab`` → ``ROOT/etc/fstab`` (no resolution)."""
    return root / str(path).lstrip("/")


def resolve_in_root(root: Path, path: str) -> str | None:
    """The absolute in-image path ``path`` leads to, following links as the image would
    (absolute targets are inside ROOT); ``None`` for a link loop."""
    parts = list(PurePosixPath("/" + path.lstrip("/")).parts[1:])
    done = PurePosixPath("/")
    hops = 0
    while parts:
        part = parts.pop(0)
        if part in ("", "."):
            continue
        if part == "..":
            done = done.parent
            continue
        candidate = done / part
        host = in_root(root, candidate)
        if host.is_symlink():
            hops += 1
            if hops > 40:
                return None
            target = PurePosixPath(os.readlink(host))
            if target.is_absolute():
                done = PurePosixPath("/")
            parts = list(target.parts[1:] if target.is_absolute() else target.parts) + parts
        else:
            done = candidate
    return str(done)


def colon_file(path: Path) -> dict[str, list[str]]:
    """/etc/passwd, group or shadow: name → fields."""
    if not path.is_file():
        return {}
    entries = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        if line and not line.startswith("#"):
            fields = line.split(":")
            entries[fields[0]] = fields
    return entries


def unit_values(text: str, section: str, key: str) -> list[str]:
    """Every whitespace-separated word of ``key=`` lines in ``[section]`` (no continuation lines)."""
    values, current = [], None
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith("[") and line.endswith("]"):
            current = line[1:-1]
        elif current == section and "=" in line and not line.startswith(("#", ";")):
            name, _, value = line.partition("=")
            if name.strip() == key:
                values.extend(value.split())
    return values


def writable_by_others(mode: int) -> bool:
    return bool(mode & (stat.S_IWGRP | stat.S_IWOTH))


def is_masked(root: Path, unit_path: str) -> bool:
    link = in_root(root, unit_path)
    return link.is_symlink() and os.readlink(link) == "/dev/null"


def fstab_entries(root: Path) -> dict[str, list[str]]:
    """Mount point → [device, type, options]."""
    entries = {}
    path = in_root(root, "/etc/fstab")
    if path.is_file():
        for line in path.read_text(encoding="utf-8").splitlines():
            fields = line.split()
            if len(fields) >= 4 and not fields[0].startswith("#"):
                entries[fields[1]] = [fields[0], fields[2], fields[3]]
    return entries


def _check_bundle(root: Path, paths, expect_root_owned: bool) -> list[str]:
    problems = []
    exe = in_root(root, paths["executable"])
    if not exe.is_file() or exe.is_symlink():
        return [f"{paths['executable']}: missing (or not a regular file)"]
    mode = exe.stat().st_mode
    if mode & 0o111 != 0o111:
        problems.append(f"{paths['executable']}: not executable by everyone (mode {stat.filemode(mode)})")
    install = in_root(root, paths["install_dir"])
    for dirpath, dirnames, filenames in os.walk(install):
        for name in [*dirnames, *filenames]:
            path = Path(dirpath, name)
            info = path.lstat()
            shown = "/" + str(path.relative_to(root))
            if not stat.S_ISLNK(info.st_mode) and writable_by_others(info.st_mode):
                problems.append(f"{shown}: writable by group or others (mode {stat.filemode(info.st_mode)})")
            if expect_root_owned and info.st_uid != 0:
                problems.append(f"{shown}: owned by uid {info.st_uid}, not root")
    return problems


def _check_accounts(root: Path, paths) -> list[str]:
    problems = []
    user, group = paths["kiosk_user"], paths["kiosk_group"]
    passwd = colon_file(in_root(root, "/etc/passwd"))
    groups = colon_file(in_root(root, "/etc/group"))
    shadow = colon_file(in_root(root, "/etc/shadow"))
    entry = passwd.get(user)
    if entry is None or len(entry) < 7:
        return [f"/etc/passwd: no entry for the kiosk user {user!r}"]
    uid, gid, home, shell = entry[2], entry[3], entry[5], entry[6]
    if shell not in NOLOGIN_SHELLS:
        problems.append(f"/etc/passwd: {user} has the login shell {shell!r}, wanted one of {NOLOGIN_SHELLS}")
    if home != paths["data_dir"]:
        problems.append(f"/etc/passwd: {user}'s home is {home!r}, wanted the data partition {paths['data_dir']!r}")
    if not uid.isdigit() or not 0 < int(uid) < 1000:
        problems.append(f"/etc/passwd: {user} has uid {uid!r}, wanted a system uid (1-999)")
    if groups.get(group, [None, None, None])[2] != gid:
        problems.append(f"/etc/group: {user}'s primary group {gid} is not {group!r}")
    for name in (user, "root"):
        if name not in passwd:
            continue
        password = shadow.get(name, [name, ""])[1]
        if not password.startswith(("!", "*")):
            problems.append(f"/etc/shadow: {name} has a usable password (or no entry): wanted a locked one")
    sysusers = in_root(root, "/usr/lib/sysusers.d/bokeh-booth.conf")
    if sysusers.is_file():
        for line in sysusers.read_text(encoding="utf-8").splitlines():
            fields = line.split()
            if len(fields) >= 3 and fields[0] == "m" and fields[1] == user:
                members = groups.get(fields[2], ["", "", "", ""])[3].split(",")
                if user not in members:
                    problems.append(f"/etc/group: {user} is not a member of {fields[2]!r}")
    return problems


def _check_units(root: Path) -> list[str]:
    problems = []
    unit_file = in_root(root, f"/{UNIT_DIR}/{UNIT}")
    if not unit_file.is_file():
        return [f"/{UNIT_DIR}/{UNIT}: missing"]
    targets = unit_values(unit_file.read_text(encoding="utf-8"), "Install", "WantedBy")
    if not targets:
        problems.append(f"/{UNIT_DIR}/{UNIT}: no WantedBy= in [Install]; nothing would start it")
    for target in targets:
        link = f"/etc/systemd/system/{target}.wants/{UNIT}"
        if resolve_in_root(root, link) != f"/{UNIT_DIR}/{UNIT}":
            problems.append(f"{link}: missing or not a link to /{UNIT_DIR}/{UNIT}: the kiosk is not enabled")
    default = resolve_in_root(root, "/etc/systemd/system/default.target")
    if default is None or PurePosixPath(default).name != "graphical.target":
        problems.append(f"/etc/systemd/system/default.target: leads to {default}, wanted graphical.target")
    if not is_masked(root, "/etc/systemd/system/getty@tty1.service"):
        problems.append("/etc/systemd/system/getty@tty1.service: not masked (a login prompt on the kiosk's tty1)")
    for name in MASKED_USER_UNITS:
        if not is_masked(root, f"/etc/systemd/user/{name}"):
            problems.append(f"/etc/systemd/user/{name}: not masked (it claims the camera)")
    return problems


def _check_installed_files(root: Path) -> list[str]:
    problems = []
    for relative in INSTALLED_FILES:
        path = root / relative
        if not path.is_file():
            problems.append(f"/{relative}: missing")
        elif writable_by_others(path.stat().st_mode):
            problems.append(f"/{relative}: writable by group or others")
    return problems


def _check_fstab(root: Path, paths) -> list[str]:
    problems = []
    mounts = fstab_entries(root)
    root_entry = mounts.get("/")
    if root_entry is None:
        problems.append("/etc/fstab: no entry for /")
    elif "ro" not in root_entry[2].split(","):
        problems.append(f"/etc/fstab: / is mounted {root_entry[2]!r}, wanted read-only (ro)")
    data = mounts.get(paths["data_dir"])
    if data is None:
        problems.append(f"/etc/fstab: no entry for the data partition {paths['data_dir']}")
    else:
        options = set(data[2].split(","))
        missing = {"rw", "noexec", "nosuid", "nodev"} - options
        if missing:
            problems.append(f"/etc/fstab: {paths['data_dir']} lacks {sorted(missing)} (has {data[2]!r})")
    if not in_root(root, paths["data_dir"]).is_dir():
        problems.append(f"{paths['data_dir']}: no mount point for the data partition")
    return problems


def _check_debian(root: Path, paths) -> list[str]:
    problems = []
    unit_file = in_root(root, f"/{UNIT_DIR}/{UNIT}")
    text = unit_file.read_text(encoding="utf-8") if unit_file.is_file() else ""
    programs = []
    for key in ("ExecStartPre", "ExecStart"):
        for raw in text.splitlines():
            name, _, value = raw.partition("=")
            if name.strip() == key and value.strip():
                program = shlex.split(value)[0].lstrip("-+!@:")
                programs.append(program)
    entry = colon_file(in_root(root, "/etc/passwd")).get(paths["kiosk_user"])
    if entry and len(entry) >= 7:
        programs.append(entry[6])
    # sway and seatd: the session the unit's ExecStart runs (app/appliance/session.py) starts sway,
    # which gets its seat from seatd.service.
    for program in [*programs, "/usr/bin/sway", "/usr/sbin/seatd", "/usr/bin/udisksctl", "/usr/lib/polkit-1/polkitd"]:
        resolved = resolve_in_root(root, program)
        host = in_root(root, resolved) if resolved else None
        if host is None or not host.is_file() or not os.access(host, os.X_OK):
            problems.append(f"{program}: not an executable in the image (a Debian package missing?)")
    return problems


# ------------------------------------------------------------------ ELF dependencies of the bundle
_PT_LOAD, _PT_DYNAMIC = 1, 2
_DT_NULL, _DT_NEEDED, _DT_STRTAB, _DT_RPATH, _DT_RUNPATH = 0, 1, 5, 15, 29
# Where the image's dynamic loader looks (Debian's multiarch folders; /lib is /usr/lib on a
# merged-/usr system, resolved inside the root), besides /etc/ld.so.conf.d.
_LIBRARY_DIRS = ("/lib/x86_64-linux-gnu", "/usr/lib/x86_64-linux-gnu", "/lib/aarch64-linux-gnu",
                 "/usr/lib/aarch64-linux-gnu", "/lib64", "/lib", "/usr/lib", "/usr/local/lib")


def elf_dynamic(path: Path) -> tuple[list[str], list[str]] | None:
    """(DT_NEEDED names, RPATH/RUNPATH folders) of a 64-bit little-endian ELF file; None if ``path``
    is not one (or has no dynamic section: static, or not a program or library)."""
    import struct

    with open(path, "rb") as f:
        head = f.read(64)
        if len(head) < 64 or head[:4] != b"\x7fELF" or head[4] != 2 or head[5] != 1:
            return None
        phoff, = struct.unpack_from("<Q", head, 0x20)
        phentsize, phnum = struct.unpack_from("<HH", head, 0x36)
        f.seek(phoff)
        table = f.read(phentsize * phnum)
        loads, dynamic = [], None
        for i in range(phnum):
            p_type, _flags, p_offset, p_vaddr, _paddr, p_filesz = struct.unpack_from("<IIQQQQ", table, i * phentsize)
            if p_type == _PT_LOAD:
                loads.append((p_vaddr, p_offset, p_filesz))
            elif p_type == _PT_DYNAMIC:
                dynamic = (p_offset, p_filesz)
        if dynamic is None:
            return None
        f.seek(dynamic[0])
        raw = f.read(dynamic[1])
        entries = []
        for i in range(0, len(raw) - 15, 16):
            tag, value = struct.unpack_from("<qQ", raw, i)
            if tag == _DT_NULL:
                break
            entries.append((tag, value))
        strtab = next((v for tag, v in entries if tag == _DT_STRTAB), None)
        offset = next((off + strtab - vaddr for vaddr, off, size in loads if vaddr <= (strtab or -1) < vaddr + size), None)
        if offset is None:
            return None

        def string(index: int) -> str:
            f.seek(offset + index)
            data = f.read(4096)
            return data[:data.index(b"\0")].decode("utf-8", "replace") if b"\0" in data else data.decode("utf-8", "replace")

        needed = [string(v) for tag, v in entries if tag == _DT_NEEDED]
        search = [folder for tag, v in entries if tag in (_DT_RPATH, _DT_RUNPATH) for folder in string(v).split(":") if folder]
        return needed, search


def _image_library_dirs(root: Path) -> list[str]:
    dirs = list(_LIBRARY_DIRS)
    conf_dir = in_root(root, "/etc/ld.so.conf.d")
    if conf_dir.is_dir():
        for conf in sorted(conf_dir.glob("*.conf")):
            for line in conf.read_text(encoding="utf-8", errors="replace").splitlines():
                line = line.split("#", 1)[0].strip()
                if line.startswith("/"):
                    dirs.append(line)
    return dirs


def _check_bundle_libraries(root: Path, paths) -> list[str]:
    """Every library an ELF file in the bundle needs is found: beside it or anywhere in the bundle
    (PyInstaller collects them; the loader finds those already loaded by name), on its
    RPATH/RUNPATH, or in the image's library folders. The bundle's smoke test runs on the build
    machine, which has libraries the image may lack (libGL, libwayland-*: seen on a booted image)."""
    install = in_root(root, paths["install_dir"])
    if not install.is_dir():
        return []
    elves: dict[Path, tuple[list[str], list[str]]] = {}
    in_bundle: set[str] = set()
    for dirpath, _dirnames, filenames in os.walk(install):
        for name in filenames:
            path = Path(dirpath, name)
            in_bundle.add(name)
            if path.is_symlink() or not path.is_file():
                continue
            try:
                found = elf_dynamic(path)
            except (OSError, ValueError, IndexError):
                found = None
            if found is not None:
                elves[path] = found
    system_dirs = _image_library_dirs(root)
    system_cache: dict[str, bool] = {}

    def in_system(name: str) -> bool:
        if name not in system_cache:
            system_cache[name] = False
            for folder in system_dirs:
                resolved = resolve_in_root(root, f"{folder}/{name}")
                if resolved is not None and in_root(root, resolved).is_file():
                    system_cache[name] = True
                    break
        return system_cache[name]

    missing: dict[str, list[str]] = {}
    for path, (needed, search) in elves.items():
        origin = "/" + str(path.parent.relative_to(root))
        for name in needed:
            if name in in_bundle or in_system(name):
                continue
            folders = [folder.replace("$ORIGIN", origin).replace("${ORIGIN}", origin) for folder in search]
            if any((resolved := resolve_in_root(root, f"{folder}/{name}")) and in_root(root, resolved).is_file()
                   for folder in folders if folder.startswith("/")):
                continue
            missing.setdefault(name, []).append("/" + str(path.relative_to(root)))
    return [f"{name}: needed by {len(users)} file(s) of the bundle (e.g. {sorted(users)[0]}), in neither the bundle "
            "nor the image (add its Debian package to packaging/image/packages.txt)"
            for name, users in sorted(missing.items())]


def _check_state_directories(root: Path) -> list[str]:
    """Every StateDirectory= of the image's services exists on the read-only root or lies on a
    file system fstab mounts writable (tmpfs, the data partition): systemd cannot create it at
    run time on a read-only root (logind failed so: /var/lib/systemd/linger)."""
    problems = []
    writable = [point for point, (_device, kind, options) in fstab_entries(root).items()
                if "rw" in options.split(",") or kind == "tmpfs"]
    unit_dir = in_root(root, "/" + UNIT_DIR)
    units = sorted(unit_dir.glob("*.service")) if unit_dir.is_dir() else []
    for unit in units:
        if unit.is_symlink():
            continue
        for folder in unit_values(unit.read_text(encoding="utf-8", errors="replace"), "Service", "StateDirectory"):
            folder = folder.split(":", 1)[0].lstrip("-")
            path = f"/var/lib/{folder}"
            if any(path == point or path.startswith(point.rstrip("/") + "/") for point in writable if point != "/"):
                continue
            if not in_root(root, path).is_dir():
                problems.append(f"/{UNIT_DIR}/{unit.name}: StateDirectory={folder}: {path} is neither in the image nor on a "
                                "writable mount (systemd cannot create it on the read-only root)")
    return problems


def _check_data_tree(data: Path, paths, root: Path) -> list[str]:
    problems = []
    entry = colon_file(in_root(root, "/etc/passwd")).get(paths["kiosk_user"])
    uid = int(entry[2]) if entry and entry[2].isdigit() else None
    gid = int(entry[3]) if entry and entry[3].isdigit() else None
    base = PurePosixPath(paths["data_dir"])
    for key in DATA_FOLDER_KEYS:
        relative = PurePosixPath(paths[key]).relative_to(base)
        folder = data / relative
        shown = f"{paths[key]} (data partition)"
        if not folder.is_dir():
            problems.append(f"{shown}: missing")
            continue
        info = folder.stat()
        if (info.st_uid, info.st_gid) != (uid, gid):
            problems.append(f"{shown}: owned by {info.st_uid}:{info.st_gid}, wanted the kiosk user {uid}:{gid}")
        if stat.S_IMODE(info.st_mode) != 0o750:
            problems.append(f"{shown}: mode {stat.S_IMODE(info.st_mode):04o}, wanted 0750")
    return problems


def inspect_rootfs(root: Path, *, data: Path | None = None, debian: bool = True,
                   expect_root_owned: bool = True, paths: dict[str, str] | None = None) -> list[str]:
    """Problems with the appliance root file system at ``root`` (empty list: it passes)."""
    root = Path(root)
    paths = load_paths() if paths is None else paths
    if not root.is_dir():
        return [f"{root}: not a folder"]
    problems = [
        *_check_bundle(root, paths, expect_root_owned),
        *_check_accounts(root, paths),
        *_check_units(root),
        *_check_installed_files(root),
        *_check_fstab(root, paths),
    ]
    problems += _check_state_directories(root)
    if debian:
        problems += _check_debian(root, paths)
        problems += _check_bundle_libraries(root, paths)
    if data is not None:
        problems += _check_data_tree(Path(data), paths, root)
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rootfs", type=Path)
    parser.add_argument("--data", type=Path, help="the data partition's tree (build/data)")
    parser.add_argument("--no-debian", action="store_true", help="skip the checks that need the Debian packages")
    args = parser.parse_args(argv)
    problems = inspect_rootfs(args.rootfs, data=args.data, debian=not args.no_debian)
    for problem in problems:
        print(f"inspect: PROBLEM {problem}", file=sys.stderr)
    print(f"inspect: {args.rootfs}: {len(problems)} problem(s)")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
