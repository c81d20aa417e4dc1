"""USB export to a real folder standing for the stick, and the udisks2 client's pure parts.

The stick is :class:`FolderMedia` (a real folder as mount point, the same interface as udisks);
pulling it is removing or swapping that folder from the progress callback, or an ``EIO`` from the
one low-level write of the copy (``app.gallery.export.write_all``, a documented stand-in for a
device that vanished mid-write). Files on the "stick" are decoded with OpenCV and hashed with
hashlib, independently of the code under test.

udisks2: GetManagedObjects replies are built here as jeepney deserialises the real D-Bus message
(variants as ``(signature, value)``, ``ay`` as bytes), and to make sure of that, each one is
serialised into D-Bus wire format with jeepney and parsed back before use.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.errors import CancelledError, StorageError
from app.gallery import export as export_module
from app.gallery.export import (
    FAT32_MAX_FILE_BYTES,
    FolderMedia,
    StickFullError,
    StickRemovedError,
    export,
    find_usb_sticks,
    safe_file_name,
)
from app.gallery.store import GalleryStore
from app.gallery.udisks import (
    MOUNT_OPTIONS,
    UdisksClient,
    UsbExportUnavailable,
    mount_call,
    sticks_from_managed_objects,
    unmount_call,
)

SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def picture(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(40, 56, 3), dtype=np.uint8)


def decode_rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert bgr is not None, f"OpenCV could not decode {path}"
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


@pytest.fixture
def gallery(tmp_path):
    store = GalleryStore(tmp_path / "gallery", budget_bytes=None, reserve_bytes=0)
    entries = [store.add(picture(i), {"seed": i, "title": f"Scene {i}"}) for i in range(3)]
    return store, entries


@pytest.fixture
def stick(tmp_path):
    mount_point = tmp_path / "media" / "STICK"
    mount_point.mkdir(parents=True)
    return FolderMedia(mount_point, label="STICK")


def gallery_is_intact(store, entries, *, exported: bool = False) -> None:
    for entry in entries:
        checked = store.verify(entry.id)
        assert checked.exported is exported
        assert np.array_equal(decode_rgb(checked.image_path), picture(entry.record["seed"]))


# ----------------------------------------------------------------------------- success
def test_export_copies_verifies_unmounts_and_marks(gallery, stick):
    store, entries = gallery
    stages = []
    report = export(entries, stick, store=store, progress=lambda p: stages.append(p.stage))

    folder = stick.path / "BokehBooth"
    assert sorted(os.listdir(folder)) == sorted(f.name for f in report.copied)
    for entry, copied in zip(entries, report.copied):
        assert copied.name == f"BokehBooth-{entry.id}-Scene_{entry.record['seed']}.png"
        on_stick = folder / copied.name
        assert hashlib.sha256(on_stick.read_bytes()).hexdigest() == entry.image_sha256 == copied.sha256
        assert np.array_equal(decode_rgb(on_stick), picture(entry.record["seed"]))
    assert report.exported_ids == tuple(e.id for e in entries)
    assert report.unmounted and report.safe_to_remove and not stick.mounted
    assert report.message == "3 pictures copied to BokehBooth on STICK. You can remove the stick."
    assert stages[0] == "mounting" and stages[-2:] == ["unmounting", "done"]
    assert stages.count("copying") == 3 and stages.count("verifying") == 3
    assert all(store.get(e.id).exports[0].target == "STICK" for e in entries)


def test_sidecars_are_copied_when_asked(gallery, stick):
    store, entries = gallery
    report = export(entries[:1], stick, store=None, include_sidecars=True)
    names = [f.name for f in report.copied]
    assert names[1] == names[0][: -len(".png")] + ".json"
    record = json.loads((stick.path / "BokehBooth" / names[1]).read_text())
    assert record["record"] == {"seed": 0, "title": "Scene 0"}
    assert not store.get(entries[0].id).exported  # store=None marks nothing


def test_hostile_titles_and_folder_stay_inside_the_stick(tmp_path, stick):
    store = GalleryStore(tmp_path / "gallery", budget_bytes=None, reserve_bytes=0)
    titles = ["../../etc/passwd", "CON", "Ünïcødé 日本 «bokeh»", "x" * 400, "a/b\\c:d*?\"<>|", ".hidden", "\x00\x1b"]
    entries = [store.add(picture(i), {"seed": i, "title": t}) for i, t in enumerate(titles)]
    outside_before = sorted(os.listdir(tmp_path))
    report = export(entries, stick, store=store, folder="../../escape")

    assert report.folder == "escape"
    assert sorted(os.listdir(stick.path)) == ["escape"]
    assert sorted(os.listdir(tmp_path)) == outside_before
    names = [f.name for f in report.copied]
    assert sorted(os.listdir(stick.path / "escape")) == sorted(names) and len(set(names)) == len(titles)
    for name in names:
        assert SAFE_NAME.match(name) and len(name) <= 96 and name.endswith(".png"), name
    assert "etc_passwd" in names[0] and "Unicde_bokeh" in names[2]
    for entry, copied in zip(entries, report.copied):
        assert np.array_equal(decode_rgb(stick.path / "escape" / copied.name), picture(entry.record["seed"]))


@pytest.mark.parametrize("name, expected", [
    ("../../etc/passwd", "etc_passwd"),
    ("CON", "_CON"),
    ("nul.png", "_nul.png"),
    ("com1.tar.gz", "_com1.tar.gz"),
    ("Ünïcødé photo.png", "Unicde_photo.png"),
    ("日本.png", "picture.png"),
    ("..", "picture"),
    ("", "picture"),
    ("-rf .", "rf"),
    ("trailing dots...", "trailing_dots"),
])
def test_safe_file_names(name, expected):
    assert safe_file_name(name) == expected


def test_safe_file_names_are_bounded_and_keep_the_extension():
    name = safe_file_name("é" * 50 + "x" * 500 + ".png", max_length=40)
    assert len(name) == 40 and name.endswith(".png") and SAFE_NAME.match(name)


def test_nothing_on_the_stick_is_overwritten_or_followed(gallery, stick, tmp_path):
    store, entries = gallery
    folder = stick.path / "BokehBooth"
    folder.mkdir()
    precious = folder / f"BokehBooth-{entries[0].id}-Scene_0.png"
    precious.write_bytes(b"the visitor's own file")
    victim = tmp_path / "victim.txt"
    victim.write_bytes(b"outside the stick")
    (folder / f"BokehBooth-{entries[1].id}-Scene_1.png").symlink_to(victim)

    report = export(entries[:2], stick, store=store)
    assert precious.read_bytes() == b"the visitor's own file"
    assert victim.read_bytes() == b"outside the stick"
    assert [f.name for f in report.copied] == [f"BokehBooth-{entries[0].id}-Scene_0-2.png",
                                               f"BokehBooth-{entries[1].id}-Scene_1-2.png"]


def test_a_symlinked_target_folder_is_refused(gallery, stick, tmp_path):
    store, entries = gallery
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (stick.path / "BokehBooth").symlink_to(elsewhere)
    with pytest.raises(StorageError, match="symlink"):
        export(entries, stick, store=store)
    assert os.listdir(elsewhere) == []
    assert not stick.mounted  # released anyway
    gallery_is_intact(store, entries)


def test_only_the_files_just_written_are_read_back_from_the_stick(gallery, stick, monkeypatch):
    """A spy on os.open/listdir/scandir (the real calls still run) records what is opened where."""
    store, entries = gallery
    (stick.path / "autorun.inf").write_text("[autorun]\nopen=evil.exe\n")
    (stick.path / "BokehBooth").mkdir()
    (stick.path / "BokehBooth" / "evil.sh").write_text("#!/bin/sh\nrm -rf /\n")
    real_open, real_listdir, real_scandir = os.open, os.listdir, os.scandir
    reads_on_stick, listings = [], []

    def where(path, dir_fd):
        if dir_fd is not None and not os.path.isabs(path):
            return os.path.join(os.readlink(f"/proc/self/fd/{dir_fd}"), path)
        return os.fspath(path)

    def spy_open(path, flags, mode=0o777, *, dir_fd=None):
        full = where(path, dir_fd)
        is_dir = flags & os.O_DIRECTORY
        if full.startswith(str(stick.path)) and (flags & os.O_ACCMODE) == os.O_RDONLY and not is_dir:
            reads_on_stick.append(os.path.basename(full))
        return real_open(path, flags, mode, dir_fd=dir_fd)

    def spy_listdir(path="."):
        listings.append(os.fspath(path))
        return real_listdir(path)

    def spy_scandir(path="."):
        listings.append(os.fspath(path))
        return real_scandir(path)

    monkeypatch.setattr(os, "open", spy_open)
    monkeypatch.setattr(os, "listdir", spy_listdir)
    monkeypatch.setattr(os, "scandir", spy_scandir)
    report = export(entries, stick, store=store)
    monkeypatch.undo()
    assert reads_on_stick == [f.name for f in report.copied]
    assert not any(p.startswith(str(stick.path)) for p in listings)


# -------------------------------------------------------------------------- failures
def test_stick_pulled_mid_export_reports_and_leaves_the_gallery_intact(gallery, stick):
    store, entries = gallery
    copying = []

    def pull_at_second_file(p):
        if p.stage == "copying":
            copying.append(p.current_name)
            if len(copying) == 2:
                shutil.rmtree(stick.path)

    with pytest.raises(StickRemovedError, match="removed during export") as caught:
        export(entries, stick, store=store, progress=pull_at_second_file)
    assert len(caught.value.copied) == 1 and caught.value.partial == ()
    assert "the gallery is intact" in str(caught.value)
    assert "safe" in caught.value.visitor_message
    gallery_is_intact(store, entries, exported=False)

    stick.path.mkdir()  # the visitor puts it back: the station exports again
    report = export(entries, stick, store=store)
    assert len(report.copied) == 3
    gallery_is_intact(store, entries, exported=True)


def test_a_swapped_stick_folder_is_noticed(gallery, stick):
    store, entries = gallery

    def swap_at_verification(p):
        if p.stage == "verifying":
            os.rename(stick.path / "BokehBooth", stick.path / "old")
            (stick.path / "BokehBooth").mkdir()

    with pytest.raises(StickRemovedError, match="replaced"):
        export(entries, stick, store=store, progress=swap_at_verification)
    gallery_is_intact(store, entries)


def test_an_io_error_mid_file_is_a_pull_with_the_partial_file_named(gallery, stick, monkeypatch):
    store, entries = gallery
    real_write_all = export_module.write_all
    calls = []

    def device_gone_on_second_file(fd, data):
        calls.append(len(data))
        if len(calls) == 2:
            os.write(fd, memoryview(data)[:100])
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        real_write_all(fd, data)

    monkeypatch.setattr(export_module, "write_all", device_gone_on_second_file)
    with pytest.raises(StickRemovedError) as caught:
        export(entries, stick, store=store)
    assert caught.value.partial == (f"BokehBooth-{entries[1].id}-Scene_1.png",)
    assert caught.value.partial[0] in str(caught.value)
    gallery_is_intact(store, entries)


def test_a_full_stick_leaves_no_partial_file(gallery, stick, monkeypatch):
    store, entries = gallery
    real_write_all = export_module.write_all
    calls = []

    def full_on_third_file(fd, data):
        calls.append(1)
        if len(calls) == 3:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_write_all(fd, data)

    monkeypatch.setattr(export_module, "write_all", full_on_third_file)
    with pytest.raises(StickFullError, match="full") as caught:
        export(entries, stick, store=store)
    assert len(caught.value.copied) == 2
    assert sorted(os.listdir(stick.path / "BokehBooth")) == sorted(caught.value.copied)
    gallery_is_intact(store, entries)


def test_a_stick_that_returns_other_bytes_fails_verification(gallery, stick, monkeypatch):
    """Stand-in for a faulty or fake-capacity stick: the bytes that land differ from those sent."""
    store, entries = gallery
    real_write_all = export_module.write_all

    def corrupting(fd, data):
        damaged = bytearray(data)
        damaged[len(damaged) // 2] ^= 0x10
        real_write_all(fd, damaged)

    monkeypatch.setattr(export_module, "write_all", corrupting)
    with pytest.raises(StorageError, match="verification failed"):
        export(entries, stick, store=store)
    assert os.listdir(stick.path / "BokehBooth") == []  # the bad copy is removed
    gallery_is_intact(store, entries)


def test_a_damaged_gallery_picture_is_not_exported(gallery, stick):
    store, entries = gallery
    data = bytearray(entries[1].image_path.read_bytes())
    data[-20] ^= 0xFF
    entries[1].image_path.write_bytes(bytes(data))
    report = export(entries, stick, store=store)
    assert report.exported_ids == (entries[0].id, entries[2].id)
    assert [r.entry_id for r in report.refused] == [entries[1].id] and "damaged" in report.refused[0].reason
    assert len(os.listdir(stick.path / "BokehBooth")) == 2
    assert not store.get(entries[1].id).exported


def test_files_over_the_fat32_limit_are_refused_with_a_message(gallery, stick):
    store, entries = gallery
    huge = entries[0].image_path
    with open(huge, "r+b") as f:  # sparse: 4 GiB without writing 4 GiB
        f.truncate(FAT32_MAX_FILE_BYTES + 1)
    report = export(entries, stick, store=store)
    assert [r.entry_id for r in report.refused] == [entries[0].id]
    assert "4294967295-byte limit of vfat" in report.refused[0].reason and "exFAT" in report.refused[0].reason
    assert report.exported_ids == (entries[1].id, entries[2].id)
    assert "1 not copied" in report.message
    assert FolderMedia(stick.path, fs_type="exfat").max_file_bytes is None


def test_no_stick_and_a_cancelled_export(gallery, stick, tmp_path):
    store, entries = gallery
    with pytest.raises(StorageError, match="no USB stick"):
        export(entries, FolderMedia(tmp_path / "absent"), store=store)

    def cancel_at_verification(p):
        if p.stage == "verifying":
            raise CancelledError("the operator cancelled the export")

    with pytest.raises(CancelledError):
        export(entries, stick, store=store, progress=cancel_at_verification)
    assert os.listdir(stick.path / "BokehBooth") == [] and not stick.mounted
    gallery_is_intact(store, entries)


# --------------------------------------------------------------------------- udisks2
def variant_props(**props):
    """Property dict as jeepney gives it: name → (signature, value)."""
    signatures = {bool: "b", int: "t", str: "s", bytes: "ay"}
    out = {}
    for name, value in props.items():
        if isinstance(value, list):
            out[name] = ("aay", value)
        elif name == "Drive":
            out[name] = ("o", value)
        else:
            out[name] = (signatures[type(value)], value)
    return out


def through_the_wire(objects):
    """Serialise a GetManagedObjects reply with jeepney and parse it back, as a real reply would be."""
    from jeepney import DBusAddress, new_method_call, new_method_return
    from jeepney.low_level import Parser

    call = new_method_call(DBusAddress("/org/freedesktop/UDisks2", "org.freedesktop.UDisks2",
                                       "org.freedesktop.DBus.ObjectManager"), "GetManagedObjects")
    call.header.serial = 7
    reply = new_method_return(call, "a{oa{sa{sv}}}", (objects,))
    (parsed,) = Parser().feed(reply.serialise(serial=8))
    return parsed.body[0]


UD = "/org/freedesktop/UDisks2"
BLOCK, FS, DRIVE, PTABLE = ("org.freedesktop.UDisks2." + n for n in ("Block", "Filesystem", "Drive", "PartitionTable"))


def managed_objects():
    usb_drive = f"{UD}/drives/Kingston_DataTraveler_3_0_A1B2"
    card_reader = f"{UD}/drives/Generic_Card_Reader_0001"
    ssd = f"{UD}/drives/Samsung_SSD_970_S1"
    ext_drive = f"{UD}/drives/SanDisk_Cruzer_X9"

    def block(device, drive, *, usage="filesystem", fs="vfat", label="", ignore=False, system=False, size=8 << 30):
        return variant_props(Device=device.encode() + b"\0", PreferredDevice=device.encode() + b"\0", Drive=drive,
                             IdUsage=usage, IdType=fs, IdLabel=label, IdUUID="1234-ABCD", Size=size,
                             HintIgnore=ignore, HintSystem=system, ReadOnly=False)

    def drive(*, removable, media=True, vendor="Kingston", model="DataTraveler 3.0"):
        return variant_props(Removable=removable, MediaRemovable=removable, MediaAvailable=media,
                             Vendor=vendor, Model=model, Serial="A1B2", ConnectionBus="usb", CanPowerOff=True)

    return {
        usb_drive: {DRIVE: drive(removable=True)},
        card_reader: {DRIVE: drive(removable=True, media=False, vendor="Generic", model="Card Reader")},
        ssd: {DRIVE: drive(removable=False, vendor="Samsung", model="SSD 970")},
        ext_drive: {DRIVE: drive(removable=True, vendor="SanDisk", model="Cruzer")},
        f"{UD}/block_devices/sdb": {BLOCK: block("/dev/sdb", usb_drive, usage="", fs=""),
                                    PTABLE: variant_props(Type="dos")},
        f"{UD}/block_devices/sdb1": {BLOCK: block("/dev/sdb1", usb_drive, label="PHOTOS"),
                                     FS: variant_props(MountPoints=[b"/media/kiosk/PHOTOS\0"], Size=8 << 30)},
        f"{UD}/block_devices/sdc1": {BLOCK: block("/dev/sdc1", ext_drive, fs="ext4"), FS: variant_props(MountPoints=[])},
        f"{UD}/block_devices/sdb2": {BLOCK: block("/dev/sdb2", usb_drive, ignore=True), FS: variant_props(MountPoints=[])},
        f"{UD}/block_devices/sdd1": {BLOCK: block("/dev/sdd1", card_reader), FS: variant_props(MountPoints=[])},
        f"{UD}/block_devices/nvme0n1p2": {BLOCK: block("/dev/nvme0n1p2", ssd, fs="ext4", system=True),
                                          FS: variant_props(MountPoints=[b"/\0"])},
        f"{UD}/block_devices/loop0": {BLOCK: block("/dev/loop0", "/", fs="squashfs"), FS: variant_props(MountPoints=[])},
        f"{UD}/Manager": {"org.freedesktop.UDisks2.Manager": variant_props(Version="2.9.4")},
    }


def test_managed_objects_are_parsed_into_removable_filesystems():
    objects = through_the_wire(managed_objects())
    assert objects[f"{UD}/block_devices/sdb1"][BLOCK]["Device"] == ("ay", b"/dev/sdb1\0")  # as on the wire
    sticks = sticks_from_managed_objects(objects)
    assert [(s.device, s.usable) for s in sticks] == [("/dev/sdb1", True), ("/dev/sdc1", False)]
    photos, ext4 = sticks
    assert photos.object_path == f"{UD}/block_devices/sdb1" and photos.label == "PHOTOS"
    assert photos.fs_type == "vfat" and photos.size_bytes == 8 << 30 and photos.can_power_off
    assert photos.mount_points == ("/media/kiosk/PHOTOS",) and photos.display_name == "PHOTOS"
    assert photos.drive_object_path.endswith("Kingston_DataTraveler_3_0_A1B2")
    assert ext4.display_name == "SanDisk Cruzer" and "ext4" in ext4.reason


def test_mount_and_unmount_calls_ask_for_no_exec_and_no_interaction():
    from jeepney.low_level import Parser

    (mount,) = Parser().feed(mount_call(f"{UD}/block_devices/sdb1").serialise(serial=1))
    assert mount.header.fields[3] == "Mount"  # HeaderFields.member
    assert mount.body == ({"options": ("s", MOUNT_OPTIONS), "auth.no_user_interaction": ("b", True)},)
    assert set(MOUNT_OPTIONS.split(",")) == {"nosuid", "nodev", "noexec"}
    (unmount,) = Parser().feed(unmount_call(f"{UD}/block_devices/sdb1").serialise(serial=2))
    assert unmount.header.fields[3] == "Unmount" and unmount.body == ({"auth.no_user_interaction": ("b", True)},)


def test_no_system_bus_means_usb_export_unavailable(tmp_path, monkeypatch):
    monkeypatch.setenv("DBUS_SYSTEM_BUS_ADDRESS", f"unix:path={tmp_path / 'no_bus_here'}")
    with pytest.raises(UsbExportUnavailable, match="USB export unavailable"):
        UdisksClient()
    with pytest.raises(UsbExportUnavailable, match="USB export unavailable"):
        find_usb_sticks()


# ---------------------------------------------------------- udisks2 over a D-Bus socket
class UdisksOnABus:
    """Stand-in for the system bus with udisksd on it: a D-Bus peer on a Unix socket.

    It speaks the real wire protocol (SASL EXTERNAL handshake, jeepney-serialised messages),
    answers the bus's Hello and udisks2's GetManagedObjects, Filesystem.Mount/Unmount and
    Drive.PowerOff the way udisksd does (mount point returned as a string, D-Bus error names
    for AlreadyMounted, NotMounted, NotAuthorized*), and "mounts" by creating a real folder.
    It stands for udisksd because udisksd cannot run here (no system bus, no block devices).
    """

    def __init__(self, folder: Path, objects):
        import socket
        import threading

        self.address_path = folder / "bus"
        self.media_root = folder / "run-media"
        self.media_root.mkdir()
        self.objects = objects
        self.calls: list[tuple[str, str, tuple]] = []
        self.authorized = True
        self.udisks_running = True
        self._server = socket.socket(socket.AF_UNIX)
        self._server.bind(str(self.address_path))
        self._server.listen()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    @property
    def address(self) -> str:
        return f"unix:path={self.address_path}"

    def close(self):
        import socket

        try:
            self._server.shutdown(socket.SHUT_RDWR)  # wakes the accept() of the serving thread
        except OSError:
            pass
        self._server.close()
        self._thread.join(timeout=5)

    def _serve(self):
        while True:
            try:
                connection, _ = self._server.accept()
            except OSError:
                return
            with connection:
                try:
                    self._converse(connection)
                except OSError:
                    pass

    def _converse(self, connection):
        from jeepney.low_level import Parser

        buffer = b""

        def read_until(marker: bytes) -> bool:
            nonlocal buffer
            while marker not in buffer:
                chunk = connection.recv(4096)
                if not chunk:
                    return False
                buffer += chunk
            return True

        # SASL: "\0AUTH EXTERNAL <hex uid>\r\n" → "OK <guid>\r\n" → "BEGIN\r\n", then messages.
        if not read_until(b"\r\n"):
            return
        connection.sendall(b"OK 0123456789abcdef0123456789abcdef\r\n")
        if not read_until(b"BEGIN\r\n"):
            return
        parser = Parser()
        leftover = buffer.split(b"BEGIN\r\n", 1)[1]
        serial = 1000
        pending = parser.feed(leftover) if leftover else []
        while True:
            for message in pending:
                reply = self._answer(message)
                serial += 1
                connection.sendall(reply.serialise(serial=serial))
            chunk = connection.recv(65536)
            if not chunk:
                return
            pending = parser.feed(chunk)

    def _answer(self, message):
        from jeepney import new_error, new_method_return
        from jeepney.low_level import HeaderFields

        fields = message.header.fields
        path, member = fields.get(HeaderFields.path), fields.get(HeaderFields.member)
        self.calls.append((path, member, message.body))
        if member == "Hello":
            return new_method_return(message, "s", (":1.42",))
        if not self.udisks_running:
            return new_error(message, "org.freedesktop.DBus.Error.ServiceUnknown", "s",
                             ("The name org.freedesktop.UDisks2 was not provided by any .service files",))
        if member == "GetManagedObjects":
            return new_method_return(message, "a{oa{sa{sv}}}", (self.objects,))
        if not self.authorized:
            return new_error(message, "org.freedesktop.UDisks2.Error.NotAuthorizedCanObtain", "s",
                             ("Not authorized to perform operation",))
        if path not in self.objects:
            return new_error(message, "org.freedesktop.DBus.Error.UnknownObject", "s", (f"No such object {path}",))
        if member == "Mount":
            mount_points = self.objects[path][FS]["MountPoints"][1]
            if mount_points:
                return new_error(message, "org.freedesktop.UDisks2.Error.AlreadyMounted", "s",
                                 (f"Device is already mounted at `{mount_points[0][:-1].decode()}'.",))
            label = self.objects[path][BLOCK]["IdLabel"][1]
            mount_point = self.media_root / label
            mount_point.mkdir()
            self.objects[path][FS]["MountPoints"] = ("aay", [str(mount_point).encode() + b"\0"])
            return new_method_return(message, "s", (str(mount_point),))
        if member == "Unmount":
            if not self.objects[path][FS]["MountPoints"][1]:
                return new_error(message, "org.freedesktop.UDisks2.Error.NotMounted", "s", ("not mounted",))
            self.objects[path][FS]["MountPoints"] = ("aay", [])
            return new_method_return(message)
        if member == "PowerOff":
            for object_path in [p for p, ifaces in self.objects.items()
                                if p == path or ifaces.get(BLOCK, {}).get("Drive", (None, None))[1] == path]:
                del self.objects[object_path]  # the drive and its block devices go away
            return new_method_return(message)
        return new_error(message, "org.freedesktop.DBus.Error.UnknownMethod", "s", (member,))


@pytest.fixture
def udisks_bus(tmp_path):
    objects = managed_objects()
    objects[f"{UD}/block_devices/sdb1"][FS]["MountPoints"] = ("aay", [])  # not mounted yet
    bus = UdisksOnABus(tmp_path, objects)
    yield bus
    bus.close()


def test_export_through_udisks_mounts_copies_unmounts_and_powers_off(udisks_bus, gallery):
    store, entries = gallery
    (media,) = find_usb_sticks(bus=udisks_bus.address)
    assert media.label == "PHOTOS" and media.fs_type == "vfat" and media.present()
    report = export(entries, media, store=store)

    mount_point = udisks_bus.media_root / "PHOTOS"
    for copied, entry in zip(report.copied, entries):
        assert hashlib.sha256((mount_point / "BokehBooth" / copied.name).read_bytes()).hexdigest() == entry.image_sha256
    members = [(member, body) for _path, member, body in udisks_bus.calls if member not in ("Hello",)]
    mount_body = next(body for member, body in members if member == "Mount")
    assert mount_body == ({"options": ("s", "nosuid,nodev,noexec"), "auth.no_user_interaction": ("b", True)},)
    assert [m for m, _ in members].count("Unmount") == 1 and members[-1][0] == "PowerOff"
    assert report.safe_to_remove and report.message.endswith("You can remove the stick.")
    assert not media.present()  # powered off: udisks no longer lists it
    gallery_is_intact(store, entries, exported=True)


def test_udisks_errors_say_what_to_do(udisks_bus):
    with UdisksClient(udisks_bus.address) as client:
        path = f"{UD}/block_devices/sdb1"
        first = client.mount(path)
        assert client.mount(path) == first  # AlreadyMounted: the existing mount point
        client.unmount(path)
        client.unmount(path)  # NotMounted is not an error
        udisks_bus.authorized = False
        with pytest.raises(StorageError, match="NotAuthorizedCanObtain") as caught:
            client.mount(path)
        assert "polkit" in caught.value.remedy
        udisks_bus.udisks_running = False
        with pytest.raises(UsbExportUnavailable, match="udisks2 is not running"):
            client.list_sticks()
    client.close()  # safe twice


# ------------------------------------------------------------------- a document (the CSV)
def test_a_document_is_written_checked_never_overwritten_and_unmounted(stick):
    from app.gallery.export import export_document

    data = "date,sessions\r\n2026-03-01,4\r\n".encode("utf-8")
    first = export_document(stick, "numbers/../2026.csv", data)
    second = export_document(stick, "numbers/../2026.csv", b"other")
    assert SAFE_NAME.match(first) and second != first and not stick.mounted
    folder = stick.path / "BokehBooth"
    assert sorted(os.listdir(folder)) == sorted([first, second])
    assert (folder / first).read_bytes() == data and (folder / second).read_bytes() == b"other"


def test_a_document_on_a_full_stick_leaves_nothing(stick, monkeypatch):
    from app.gallery.export import export_document

    def full(fd, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(export_module, "write_all", full)
    with pytest.raises(StickFullError, match="full"):
        export_document(stick, "numbers.csv", b"x" * 100)
    assert os.listdir(stick.path / "BokehBooth") == [] and not stick.mounted


def test_a_document_without_a_stick_is_a_clear_error(tmp_path):
    from app.gallery.export import export_document

    with pytest.raises(StorageError, match="no USB stick"):
        export_document(FolderMedia(tmp_path / "absent", label="GONE"), "numbers.csv", b"x")
