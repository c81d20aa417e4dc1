"""Security from the outside: the USB stick is write-only for the product, the operator PIN is a
salted hash behind a rate limit, and the kiosk user has no way out of the kiosk.

What is added here beyond the gallery's, the PIN's and system/'s own tests:

- the export watched through the interpreter's audit hooks (PEP 578): every file it opens, every
  folder it lists, every program it starts, while a stick full of traps (an autorun file, a
  script, a FIFO that would block a reader, symlinks into the gallery and to /etc) is plugged in;
- hostile picture titles end up as safe names inside the export folder;
- the PIN's lockout bounds a patient attacker to a few dozen tries a day, and survives leaving
  and re-entering the keypad screen;
- the kiosk session: sway without key bindings (no VT switch, no exit), the account's password locked (sysusers into a
  scratch root), the window's quit keys swallowed, and no code path in the kiosk's packages that
  starts a program, opens a file dialog or a browser.
"""

from __future__ import annotations

import ast
import os

if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")   # before pytest-qt makes the QApplication

import hashlib
import re
import shlex
import stat
import subprocess
from pathlib import Path

import pytest

from app.errors import StorageError
from app.io.atomic import is_temporary_name
from app.gallery.export import FolderMedia, export
from tests.reliability.conftest import GalleryState, assert_gallery_intact, earlier_picture

REPO = Path(__file__).resolve().parents[2]
SYSTEM = REPO / "system"
SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,95}$")


# ------------------------------------------------------------------------------ the stick

def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def trapped_stick(tmp_path, gallery):
    """A stick someone prepared: files the product must neither read nor run, and symlinks that a
    careless writer would follow into the gallery or the system."""
    root = tmp_path / "stick"
    folder = root / "BokehBooth"
    folder.mkdir(parents=True)
    (root / "autorun.inf").write_text("[autorun]\nopen=evil.exe\n")
    script = root / "run-me.sh"
    script.write_text("#!/bin/sh\ntouch /tmp/pwned\n")
    script.chmod(0o755)
    os.mkfifo(folder / "pipe")                      # a reader would block here for ever
    entries = gallery.entries()
    victim = entries[0]
    # The exact names the export will use for two of the pictures, pointing into the gallery
    # and at a system file: writing through them would destroy a picture or /etc/hostname.
    (folder / f"BokehBooth-{victim.id}-earlier_picture_0.png").symlink_to(victim.image_path)
    (folder / f"BokehBooth-{entries[1].id}-earlier_picture_1.png").symlink_to("/etc/hostname")
    (folder / "..hidden").symlink_to(gallery.root)
    traps = {p: (_sha(p) if p.is_file() and not p.is_symlink() and not stat.S_ISFIFO(p.lstat().st_mode) else None)
             for p in root.rglob("*")}
    return FolderMedia(root, label="TRAPPED"), traps


@pytest.mark.timeout(60)   # a reader of the FIFO would block: fail instead of hanging
def test_export_reads_only_what_it_just_wrote_and_runs_nothing(gallery, trapped_stick, audit_log):
    media, traps = trapped_stick
    before = GalleryState.of(gallery)
    hostname = Path("/etc/hostname").read_bytes() if Path("/etc/hostname").exists() else None
    with audit_log.recording():
        report = export(gallery.entries(), media, store=gallery, include_sidecars=True)
    assert report.safe_to_remove and len(report.exported_ids) == len(before.ids)
    copied = {c.name for c in report.copied}
    assert audit_log.started_programs() == []
    listed = [args[0] for event, args in audit_log.events if event in ("os.listdir", "os.scandir")]
    assert not [p for p in listed if isinstance(p, int) or not str(p).startswith(str(gallery.root))], \
        f"the stick was listed: {listed}"
    stick_root, folder = str(media.path), report.folder
    for event, args in audit_log.events:
        if event != "open":
            continue
        path, flags = os.fsdecode(args[0]) if not isinstance(args[0], int) else args[0], args[2]
        if isinstance(path, int):
            continue
        if os.path.isabs(path):
            if path == str(gallery.root) or path.startswith(str(gallery.root) + os.sep):
                # Reads, and the store's own atomic rewrite of the sidecars it marks exported.
                assert flags & os.O_ACCMODE == os.O_RDONLY or is_temporary_name(Path(path).name), \
                    f"wrote to the gallery: {path}"
            else:
                assert path == stick_root and flags & os.O_DIRECTORY, f"opened {path} (flags {flags:#o})"
        elif path == folder:
            assert flags & os.O_DIRECTORY and flags & os.O_NOFOLLOW
        elif flags & os.O_CREAT:
            assert flags & os.O_EXCL and flags & os.O_NOFOLLOW and flags & os.O_ACCMODE == os.O_WRONLY, path
        else:
            assert path in copied and flags & os.O_NOFOLLOW and flags & os.O_ACCMODE == os.O_RDONLY, \
                f"read {path} from the stick, which the export did not write"
    # The traps are as they were, and the gallery is intact.
    for path, digest in traps.items():
        assert path.is_symlink() or path.exists(), path
        if digest is not None:
            assert _sha(path) == digest, f"{path} changed"
    if hostname is not None:
        assert Path("/etc/hostname").read_bytes() == hostname
    assert_gallery_intact(gallery, before, exports_marked=True)
    assert all(e.exported for e in gallery.entries())
    # Clashing names got a counter instead of being written through.
    assert all(not (media.path / folder / name).is_symlink() for name in copied)
    assert any(name.endswith("-2.png") for name in copied)


def test_a_symlinked_export_folder_into_the_gallery_is_refused(gallery, tmp_path):
    root = tmp_path / "stick"
    root.mkdir()
    (root / "BokehBooth").symlink_to(gallery.root)
    before = GalleryState.of(gallery)
    with pytest.raises(StorageError, match="symlink"):
        export(gallery.entries(), FolderMedia(root), store=gallery)
    assert GalleryState.of(gallery) == before
    assert_gallery_intact(gallery, before)


@pytest.mark.parametrize("title", [
    "../../../../etc/passwd", "/etc/shadow", "CON", "nul.txt", ".bashrc", "-rf --no-preserve-root",
    "Ünïcødé ☃ picture", "a" * 400, "x\x00y\nz\tq", "COM1.png", "..", "\\\\server\\share", "$(reboot)",
])
def test_hostile_titles_become_safe_names_inside_the_export_folder(tmp_path, title):
    from app.gallery.store import GalleryStore

    store = GalleryStore(tmp_path / "gallery", budget_bytes=None, reserve_bytes=None)
    store.add(earlier_picture(0), {"title": title})
    root = tmp_path / "stick"
    root.mkdir()
    report = export(store.entries(), FolderMedia(root), store=store, include_sidecars=True)
    written = sorted(p for p in root.rglob("*"))
    assert written[0] == root / report.folder
    for path in written[1:]:
        assert path.parent == root / report.folder and path.is_file() and not path.is_symlink()
        assert SAFE_NAME.match(path.name), path.name
        assert path.name.split(".")[0].upper() not in {"CON", "PRN", "AUX", "NUL", "COM1", "LPT1"}
    assert len(written) == 3
    outside = [p for p in tmp_path.rglob("*") if not (p.is_relative_to(root) or p.is_relative_to(store.root))]
    assert outside == [], outside


# ------------------------------------------------------------------------------------ PIN

def test_the_pin_is_stored_as_a_salted_scrypt_hash_only(tmp_path):
    """The stored form, recomputed with hashlib.scrypt from its own fields; the PIN appears
    nowhere in the file."""
    import base64

    from app.ui.pin import hash_pin, store_pin_hash, verify_pin

    pin = "97531864"
    path = store_pin_hash(hash_pin(pin), tmp_path / "config.toml")
    text = path.read_text()
    assert pin not in text
    stored = re.search(r'operator_pin_hash = "([^"]+)"', text).group(1)
    scheme, n, r, p, salt, digest = stored.split("$")
    assert scheme == "scrypt" and int(n) >= 2**14 and len(base64.b64decode(salt)) >= 16
    assert hashlib.scrypt(pin.encode(), salt=base64.b64decode(salt), n=int(n), r=int(r), p=int(p),
                          dklen=len(base64.b64decode(digest))) == base64.b64decode(digest)
    assert verify_pin(pin, stored) and not verify_pin("97531865", stored)


def test_a_patient_guesser_gets_a_few_dozen_tries_a_day():
    """An attacker who types a wrong PIN whenever the keypad lets them, for 24 hours."""
    from app.ui.pin import PinGate, PinOutcome, hash_pin

    now = [0.0]
    gate = PinGate(hash_pin("97531864"), clock=lambda: now[0])
    tries = 0
    while now[0] < 24 * 3600:
        result = gate.attempt(f"{tries % 10000:04d}")
        assert result.outcome is not PinOutcome.ACCEPTED
        if result.outcome is PinOutcome.WRONG:
            tries += 1
        now[0] += max(1.0, gate.locked_for_s())
    assert tries <= 40, tries
    # ... and while locked, even the right PIN is refused unchecked.
    assert gate.attempt("0000").outcome is PinOutcome.WRONG
    assert gate.attempt("97531864").outcome is PinOutcome.LOCKED


def test_the_lockout_survives_leaving_and_reentering_the_keypad(qapp, station, gallery):
    from app import config as configuration
    from app.ui.controller import KioskController, State
    from app.ui.pin import PinOutcome, hash_pin

    now = [1000.0]
    config = configuration.load([]).with_overrides("kiosk", operator_pin_hash=hash_pin("97531864"))
    controller = KioskController(config, station, gallery, scenes=[], pin_clock=lambda: now[0],
                                 start_workers=False)
    try:
        controller.request_operator()
        for _ in range(3):
            controller.submit_pin("1111")
        controller.go_home()
        controller.request_operator()
        assert controller.submit_pin("97531864").outcome is PinOutcome.LOCKED
        assert controller.state is State.OPERATOR_LOGIN
        # The keypad answers only on its own screen.
        controller.go_home()
        now[0] += 3600.0
        assert controller.submit_pin("97531864").outcome is PinOutcome.WRONG
        assert controller.state is State.ATTRACT
    finally:
        controller.shutdown()


# ----------------------------------------------------------------------------- the session

def _unit_values(text: str, key: str) -> list[str]:
    return [line.split("=", 1)[1].strip() for line in text.splitlines() if line.startswith(key + "=")]


def test_the_session_runs_only_the_application_and_sway_has_no_key_bindings():
    unit = (SYSTEM / "systemd/bokeh-booth-kiosk.service").read_text()
    (exec_start,) = _unit_values(unit, "ExecStart")
    argv = shlex.split(exec_start)
    assert argv[1:] == ["session"], "the unit runs the bundle's session (sway and the kiosk), nothing else"
    shells = {"sh", "bash", "dash", "zsh", "busybox", "env", "python3", "python"}
    for key in ("ExecStart", "ExecStartPre", "ExecStartPost", "ExecStop", "ExecReload"):
        for value in _unit_values(unit, key):
            program = shlex.split(value.lstrip("-+!@:"))[0]
            assert Path(program).name not in shells, f"{key} runs a shell or interpreter: {value}"
    # sway's configuration as the session generates it: no key binding (no VT switch, no exit, no
    # terminal), no exec of other programs, no Xwayland, no bar.
    from app import config as configuration
    from app.appliance.sway import SessionOutputs, sway_config

    lines = [line.split()[0] for line in sway_config(SessionOutputs.from_config(configuration.load([]))).splitlines()
             if line.strip() and not line.startswith("#")]
    for forbidden in ("bindsym", "bindcode", "bindswitch", "exec", "exec_always", "bar", "include"):
        assert forbidden not in lines, forbidden
    assert "xwayland" in lines


def test_the_kiosk_account_has_no_shell_and_a_locked_password(tmp_path):
    (tmp_path / "etc").mkdir()
    result = subprocess.run(["systemd-sysusers", f"--root={tmp_path}", SYSTEM / "sysusers.d/bokeh-booth.conf"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    passwd = {line.split(":")[0]: line.split(":") for line in (tmp_path / "etc/passwd").read_text().splitlines()}
    shadow = {line.split(":")[0]: line.split(":") for line in (tmp_path / "etc/shadow").read_text().splitlines()}
    assert passwd["bokehbooth"][6] in ("/usr/sbin/nologin", "/sbin/nologin", "/bin/false")
    assert passwd["bokehbooth"][1] == "x"
    assert shadow["bokehbooth"][1].startswith("!"), "the kiosk account must have a locked password"


@pytest.mark.parametrize("key, modifiers, swallowed", [
    ("Key_Escape", (), True), ("Key_F4", ("AltModifier",), True), ("Key_Q", ("ControlModifier",), True),
    ("Key_W", ("ControlModifier",), True), ("Key_A", (), False), ("Key_5", (), False),
])
def test_the_kiosk_window_swallows_the_keys_that_close_or_quit(qapp, key, modifiers, swallowed):
    from PySide6.QtCore import QEvent, Qt
    from PySide6.QtGui import QKeyEvent

    from app.ui.window import is_escape_key

    flags = Qt.KeyboardModifier.NoModifier
    for name in modifiers:
        flags |= getattr(Qt.KeyboardModifier, name)
    event = QKeyEvent(QEvent.Type.KeyPress, getattr(Qt.Key, key), flags)
    assert is_escape_key(event) is swallowed


# Calls that start programs, open a shell, a file dialog or a browser: none may be reachable from
# the kiosk. ``app/doctor.py`` runs its screen probe only from the operator's command line.
FORBIDDEN_CALLS = {"system", "popen", "Popen", "run", "call", "check_call", "check_output", "execv", "execve",
                   "execl", "execlp", "execvp", "spawnv", "spawnl", "posix_spawn", "startfile", "startDetached",
                   "getOpenFileName", "getSaveFileName", "getExistingDirectory", "openUrl", "open_new", "open_new_tab"}
FORBIDDEN_MODULES = {"subprocess", "webbrowser", "pty", "code", "pdb"}
FORBIDDEN_NAMES = {"QProcess", "QFileDialog", "QDesktopServices", "QInputDialog"}
KIOSK_PACKAGES = ("app/ui", "app/gallery", "app/shoot", "app/compose", "app/render", "app/optics", "app/hardware")


def _kiosk_modules():
    for package in KIOSK_PACKAGES:
        yield from sorted((REPO / package).rglob("*.py"))


def forbidden_uses(source: str, where: str) -> list[str]:
    """Imports and calls of ``source`` that start a program or open a dialog or a browser."""
    problems = []
    for node in ast.walk(ast.parse(source, where)):
        at = f"{where}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, ast.Import):
            problems += [f"{at} imports {a.name}" for a in node.names if a.name.split(".")[0] in FORBIDDEN_MODULES]
        elif isinstance(node, ast.ImportFrom):
            if (node.module or "").split(".")[0] in FORBIDDEN_MODULES:
                problems.append(f"{at} imports from {node.module}")
            problems += [f"{at} imports {a.name}" for a in node.names if a.name in FORBIDDEN_NAMES]
        elif isinstance(node, ast.Attribute) and node.attr in FORBIDDEN_NAMES:
            problems.append(f"{at} uses {node.attr}")
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and isinstance(node.func.value, ast.Name) and node.func.value.id in ("os", "subprocess", "webbrowser")
              and node.func.attr in FORBIDDEN_CALLS):
            problems.append(f"{at} calls {node.func.value.id}.{node.func.attr}")
    return problems


def test_no_kiosk_code_starts_programs_or_opens_dialogs():
    problems = []
    for path in _kiosk_modules():
        problems += forbidden_uses(path.read_text(encoding="utf-8"), str(path.relative_to(REPO)))
    assert problems == [], problems


@pytest.mark.parametrize("source", [
    "import subprocess\n", "from subprocess import run\n", "import os\nos.system('sh')\n",
    "import os\nos.execv('/bin/sh', ['sh'])\n", "from PySide6.QtCore import QProcess\n",
    "from PySide6 import QtWidgets\nQtWidgets.QFileDialog.getOpenFileName()\n", "import webbrowser\n",
])
def test_the_static_check_notices_each_way_out(source):
    assert forbidden_uses(source, "example.py") != []
