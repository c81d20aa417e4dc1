"""The appliance root file system inspection (packaging/image/inspect_rootfs.py), on a real staging.

The tree under test is made by the real staging step of the image build,
packaging/image/stage-rootfs.sh (bundle copy, system/install.sh with ``systemctl --root`` and
``systemd-sysusers --root``, ``systemd-tmpfiles --root`` for the data partition), run into an
temporary root holding only this machine's systemd units (as tests/system/ does). Two things differ from a real image and are said where they matter:
- the bundle is a stand-in (a folder with a shell script as ``bokeh-booth``): the real one is
  hundreds of megabytes and is checked by packaging/smoke-bundle.sh;
- no Debian packages: the checks that need them (``debian=True``: sway, seatd, udisks, polkitd, the
  nologin shell) are shown to report their absence here, and run for real in
  packaging/build-image.sh after debootstrap (results recorded in packaging/README.md).
Each negative test breaks one property of a passing tree and expects a problem that names it:
the independent truth is the property, stated in the test, not the inspector's own text.
Needs root (systemd-tmpfiles chowns the data folders to the kiosk user), like tests/system/.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
STAGE = REPO / "packaging" / "image" / "stage-rootfs.sh"
INSPECTOR_PATH = REPO / "packaging" / "image" / "inspect_rootfs.py"


def load_inspector():
    # By path: the folder is not an importable package (a top-level `packaging` package would
    # shadow the PyPI library of that name).
    spec = importlib.util.spec_from_file_location("bokeh_booth_inspect_rootfs", INSPECTOR_PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


inspector = load_inspector()
PATHS = inspector.load_paths()


def stand_in_bundle(folder: Path) -> Path:
    """Stands in for dist/bokeh-booth (the PyInstaller one-folder bundle): its layout, tiny."""
    bundle = folder / "bokeh-booth"
    (bundle / "_internal" / "assets").mkdir(parents=True)
    (bundle / "_internal" / "assets" / "looks.json").write_text("{}\n")
    exe = bundle / Path(PATHS["executable"]).name
    exe.write_text("#!/bin/sh\necho 'bokeh-booth (stand-in)'\n")
    exe.chmod(0o755)
    return bundle


@pytest.fixture(scope="module")
def staged(tmp_path_factory) -> tuple[Path, Path]:
    """(rootfs, data tree) after the real staging step, made once; tests copy it before changing it."""
    base = tmp_path_factory.mktemp("staged")
    root, data = base / "rootfs", base / "data"
    # The part of a Debian base the staging needs: the units systemd ships (install.sh enables
    # the kiosk for graphical.target and makes it the default), copied from this machine.
    shutil.copytree("/usr/lib/systemd/system", root / "usr/lib/systemd/system", symlinks=True)
    seatd = root / "usr/lib/systemd/system/seatd.service"   # Debian's seatd ships it in the image
    if not seatd.exists():
        seatd.write_text("[Service]\nExecStart=/bin/true\n[Install]\nWantedBy=multi-user.target\n")
    result = subprocess.run([STAGE, root, stand_in_bundle(base), data], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return root, data


@pytest.fixture
def tree(staged, tmp_path) -> tuple[Path, Path]:
    root, data = tmp_path / "rootfs", tmp_path / "data"
    shutil.copytree(staged[0], root, symlinks=True)
    shutil.copytree(staged[1], data, symlinks=True)
    for path in [staged[1], *staged[1].rglob("*")]:  # copytree keeps modes, not owners
        info = path.lstat()
        os.lchown(data / path.relative_to(staged[1]), info.st_uid, info.st_gid)
    return root, data


def problems_of(root: Path, data: Path | None = None, **kwargs) -> list[str]:
    return inspector.inspect_rootfs(root, data=data, debian=False, **kwargs)


def edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"{path} no longer contains {old!r}: update the test"
    path.write_text(text.replace(old, new))


def test_the_staged_tree_passes(staged):
    root, data = staged
    assert problems_of(root, data, expect_root_owned=os.geteuid() == 0) == []


def test_the_staged_tree_has_what_the_appliance_needs(staged):
    """The facts themselves, read straight from the tree (not through the inspector)."""
    root, data = staged
    unit = "bokeh-booth-kiosk.service"
    wants = root / "etc/systemd/system/graphical.target.wants" / unit
    assert wants.is_symlink() and os.readlink(wants) == f"/usr/lib/systemd/system/{unit}"
    passwd = {line.split(":")[0]: line.split(":") for line in (root / "etc/passwd").read_text().splitlines()}
    kiosk = passwd[PATHS["kiosk_user"]]
    assert kiosk[6] == "/usr/sbin/nologin" and kiosk[5] == PATHS["data_dir"]
    exe = root / PATHS["executable"].lstrip("/")
    assert exe.stat().st_mode & 0o111 == 0o111 and not exe.stat().st_mode & 0o022
    assert os.readlink(root / "etc/systemd/system/getty@tty1.service") == "/dev/null"
    assert os.readlink(root / "etc/systemd/user/gvfs-gphoto2-volume-monitor.service") == "/dev/null"
    assert (root / "usr/share/polkit-1/rules.d/50-bokeh-booth-udisks.rules").is_file()
    assert (root / "usr/lib/udev/rules.d/70-bokeh-booth.rules").is_file()
    fstab_root = [line.split() for line in (root / "etc/fstab").read_text().splitlines()
                  if line.split()[1:2] == ["/"] and not line.startswith("#")]
    assert "ro" in fstab_root[0][3].split(",")
    gallery = data / "gallery"
    assert stat.S_IMODE(gallery.stat().st_mode) == 0o750 and gallery.stat().st_uid == int(kiosk[2])
    # The mount point stays, empty: the data partition is mounted over it.
    assert list((root / PATHS["data_dir"].lstrip("/")).iterdir()) == []


BREAKAGES = {
    "kiosk not enabled": (lambda r, d: (r / "etc/systemd/system/graphical.target.wants/bokeh-booth-kiosk.service").unlink(),
                          "the kiosk is not enabled"),
    "kiosk has a shell": (lambda r, d: edit(r / "etc/passwd", ":/usr/sbin/nologin", ":/bin/bash"), "login shell"),
    "kiosk home elsewhere": (lambda r, d: edit(r / "etc/passwd", f":{PATHS['data_dir']}:", ":/home/kiosk:"), "home"),
    "root has a password": (lambda r, d: _add_root_with_password(r), "root has a usable password"),
    "kiosk not in i2c": (lambda r, d: _drop_member(r / "etc/group", "i2c", PATHS["kiosk_user"]), "not a member of 'i2c'"),
    "getty on tty1": (lambda r, d: (r / "etc/systemd/system/getty@tty1.service").unlink(), "getty@tty1"),
    "gvfs monitor unmasked": (lambda r, d: (r / "etc/systemd/user/gvfs-gphoto2-volume-monitor.service").unlink(),
                              "gvfs-gphoto2-volume-monitor"),
    "default target": (lambda r, d: _relink(r / "etc/systemd/system/default.target",
                                             "/usr/lib/systemd/system/multi-user.target"), "graphical.target"),
    "executable not executable": (lambda r, d: (r / PATHS["executable"].lstrip("/")).chmod(0o644), "not executable"),
    "bundle writable": (lambda r, d: (r / PATHS["install_dir"].lstrip("/") / "_internal/assets/looks.json").chmod(0o666),
                        "writable by group or others"),
    "bundle missing": (lambda r, d: shutil.rmtree(r / PATHS["install_dir"].lstrip("/")), "missing"),
    "polkit rule missing": (lambda r, d: (r / "usr/share/polkit-1/rules.d/50-bokeh-booth-udisks.rules").unlink(),
                            "50-bokeh-booth-udisks.rules: missing"),
    "udev rules missing": (lambda r, d: (r / "usr/lib/udev/rules.d/70-bokeh-booth.rules").unlink(),
                           "70-bokeh-booth.rules: missing"),
    "root mounted rw": (lambda r, d: edit(r / "etc/fstab", "ro,noatime,errors", "rw,noatime,errors"), "read-only"),
    "data partition exec": (lambda r, d: edit(r / "etc/fstab", "rw,noexec,", "rw,"), "noexec"),
    "no mount point": (lambda r, d: (r / PATHS["data_dir"].lstrip("/")).rmdir(), "no mount point"),
    "gallery open to all": (lambda r, d: (d / "gallery").chmod(0o777), "mode 0777"),
    "calibration folder missing": (lambda r, d: (d / "calibration").rmdir(), f"{PATHS['calibration_dir']} (data partition): missing"),
}


def _drop_member(group_file: Path, group: str, user: str) -> None:
    lines = []
    for line in group_file.read_text().splitlines():
        fields = line.split(":")
        if fields[0] == group:
            fields[3] = ",".join(m for m in fields[3].split(",") if m and m != user)
        lines.append(":".join(fields))
    group_file.write_text("\n".join(lines) + "\n")


def _add_root_with_password(root: Path) -> None:
    with open(root / "etc/passwd", "a") as passwd:
        passwd.write("root:x:0:0:root:/root:/bin/sh\n")
    with open(root / "etc/shadow", "a") as shadow:
        shadow.write("root:$6$salt$hash:19000:0:99999:7:::\n")


def _relink(link: Path, target: str) -> None:
    link.unlink()
    link.symlink_to(target)


@pytest.mark.parametrize("breakage", sorted(BREAKAGES))
def test_each_breakage_is_named(tree, breakage):
    root, data = tree
    change, expected = BREAKAGES[breakage]
    change(root, data)
    problems = problems_of(root, data)
    assert any(expected in problem for problem in problems), problems


def test_debian_checks_name_the_programs_a_bare_tree_lacks(staged):
    root, _ = staged
    problems = inspector.inspect_rootfs(root, debian=True, expect_root_owned=False)
    assert any(p.startswith("/usr/bin/sway:") for p in problems), problems
    assert any(p.startswith("/usr/sbin/seatd:") for p in problems), problems
    assert any(p.startswith("/usr/sbin/nologin:") for p in problems), problems


def readelf_needed(path: Path) -> list[str]:
    """binutils' readelf: the independent reader of an ELF file's DT_NEEDED entries."""
    import re

    done = subprocess.run(["readelf", "-d", str(path)], capture_output=True, text=True, check=True)
    return re.findall(r"\(NEEDED\)\s+Shared library: \[(.*?)\]", done.stdout)


@pytest.mark.parametrize("program", ["/usr/bin/jq", "/usr/bin/sway", sys.executable])
def test_elf_reader_agrees_with_readelf(program):
    path = Path(program).resolve()
    assert inspector.elf_dynamic(path)[0] == readelf_needed(path)


def test_elf_reader_ignores_what_is_not_a_dynamic_elf(tmp_path):
    (tmp_path / "script").write_text("#!/bin/sh\n")
    assert inspector.elf_dynamic(tmp_path / "script") is None


def test_every_library_the_bundle_links_must_be_in_the_image(tree):
    """A real ELF file in the bundle: each DT_NEEDED library must be found in the bundle or the
    image's library folders; on the build host it would be found anyway (the fault seen on the
    booted image: libGL.so.1 missing, the smoke test passing on the host)."""
    root, _ = tree
    program = Path("/usr/bin/jq").resolve()
    needed = readelf_needed(program)
    assert needed
    install = root / PATHS["install_dir"].lstrip("/")
    shutil.copy2(program, install / "_internal" / "jq-like")
    missing = inspector._check_bundle_libraries(root, PATHS)
    assert sorted(p.split(":")[0] for p in missing) == sorted(needed), missing
    libdir = root / "usr/lib/x86_64-linux-gnu"
    libdir.mkdir(parents=True, exist_ok=True)
    for name in needed[1:]:
        (libdir / name).write_bytes(b"stands in for the image's library")
    (install / "_internal" / needed[0]).write_bytes(b"a library the bundle carries itself")
    assert inspector._check_bundle_libraries(root, PATHS) == []


def test_a_state_directory_on_the_read_only_root_is_named(tree):
    root, _ = tree
    assert inspector._check_state_directories(root) == []
    unit = root / "usr/lib/systemd/system/needs-state.service"
    unit.write_text("[Service]\nExecStart=/bin/true\nStateDirectory=needs-state\n")
    problems = inspector._check_state_directories(root)
    assert any("StateDirectory=needs-state" in p for p in problems), problems


def test_links_resolve_inside_the_image_not_on_the_host(tmp_path):
    (tmp_path / "etc").mkdir()
    (tmp_path / "usr/lib").mkdir(parents=True)
    (tmp_path / "usr/lib/os-release").write_text("ID=image\n")
    (tmp_path / "etc/os-release").symlink_to("/usr/lib/os-release")  # absolute: means the image's
    (tmp_path / "etc/loop").symlink_to("loop")
    assert inspector.resolve_in_root(tmp_path, "/etc/os-release") == "/usr/lib/os-release"
    assert inspector.resolve_in_root(tmp_path, "/etc/loop") is None


def test_command_line_exit_status(staged, tmp_path):
    root, data = staged
    ok = subprocess.run([sys.executable, INSPECTOR_PATH, root, "--data", data, "--no-debian"],
                        capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    bad = subprocess.run([sys.executable, INSPECTOR_PATH, tmp_path, "--no-debian"], capture_output=True, text=True)
    assert bad.returncode == 1 and f"{PATHS['executable']}: missing" in bad.stderr
