"""A small udisks2 client over D-Bus (jeepney): find USB sticks, mount, unmount, power off.

The kiosk has no desktop to mount a stick for it. It asks the udisks2 daemon on the *system* bus
(``org.freedesktop.UDisks2``), which a polkit rule on the appliance allows for the kiosk user
(see ``system/``). Every call passes ``auth.no_user_interaction`` so a missing rule fails at once
instead of waiting for a password dialog that the kiosk cannot show.

What counts as a stick (:func:`sticks_from_managed_objects`): a block device that udisks does not
hide (``Block.HintIgnore``), that is not a system device (``Block.HintSystem``), that carries the
``Filesystem`` interface with ``IdUsage == "filesystem"``, on a drive that is removable
(``Drive.Removable`` or ``Drive.MediaRemovable``) with media present. Filesystems the product writes
to: vfat (FAT32), exfat, ntfs; others are listed with ``usable=False`` and the reason.

Mounts always ask for ``nosuid,nodev,noexec``: nothing on a stick is ever run. The product never
reads what is on the stick except the files it has just written (see ``app.gallery.export``).

jeepney is import-guarded and a missing system bus (a container, a development machine) is
reported as :class:`UsbExportUnavailable`, never a crash.

D-Bus values as jeepney deserialises them, which the parser expects: a variant is a
``(signature, value)`` tuple, ``ay`` is ``bytes`` (udisks NUL-terminates paths), ``aay`` a list of
``bytes``, ``o`` and ``s`` are ``str``, ``b`` is ``bool``, ``t`` is ``int``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from app.errors import QT_TRANSLATE_NOOP, StorageError

try:  # import-guarded: the product runs (without USB export) where jeepney is missing
    from jeepney import DBusAddress, MessageType, new_method_call
    from jeepney.io.blocking import open_dbus_connection
    from jeepney.low_level import HeaderFields
except ImportError as _e:  # pragma: no cover - jeepney is a declared dependency
    _JEEPNEY_IMPORT_ERROR: ImportError | None = _e
else:
    _JEEPNEY_IMPORT_ERROR = None

__all__ = [
    "UsbExportUnavailable",
    "UdisksError",
    "StickDescription",
    "UdisksClient",
    "sticks_from_managed_objects",
    "WRITABLE_FILESYSTEMS",
    "MOUNT_OPTIONS",
]

log = logging.getLogger(__name__)

UDISKS_BUS_NAME = "org.freedesktop.UDisks2"
UDISKS_ROOT_PATH = "/org/freedesktop/UDisks2"
OBJECT_MANAGER = "org.freedesktop.DBus.ObjectManager"
BLOCK = "org.freedesktop.UDisks2.Block"
FILESYSTEM = "org.freedesktop.UDisks2.Filesystem"
DRIVE = "org.freedesktop.UDisks2.Drive"

WRITABLE_FILESYSTEMS = ("vfat", "exfat", "ntfs")
MOUNT_OPTIONS = "nosuid,nodev,noexec"
DEFAULT_CALL_TIMEOUT_S = 30.0


class UsbExportUnavailable(StorageError):
    """USB export cannot work on this machine: no jeepney, no system bus, or no udisks2 daemon."""

    visitor_message = QT_TRANSLATE_NOOP("messages", "USB export is not available on this station right now.")


class UdisksError(StorageError):
    """udisks2 refused or failed a request (not authorised, busy, already mounted, …).

    ``dbus_error`` is the D-Bus error name, e.g. ``org.freedesktop.UDisks2.Error.NotAuthorized``.
    """

    visitor_message = QT_TRANSLATE_NOOP("messages", "The USB stick could not be used. Please ask a member of staff.")

    def __init__(self, message: str, *, dbus_error: str = "", remedy: str | None = None):
        super().__init__(message, remedy=remedy)
        self.dbus_error = dbus_error


@dataclass(frozen=True)
class StickDescription:
    """One filesystem on a removable drive, as udisks2 describes it.

    ``object_path``: the udisks block object (what Mount/Unmount are called on); ``device``:
    e.g. ``/dev/sdb1``; ``size_bytes``: the block device's size; ``mount_points``: where it is
    mounted now (empty if not); ``usable``: whether the product will write to it, else
    ``reason`` says why not.
    """

    object_path: str
    device: str
    label: str
    fs_type: str
    uuid: str
    size_bytes: int
    read_only: bool
    drive_object_path: str
    vendor: str
    model: str
    serial: str
    connection_bus: str
    can_power_off: bool
    mount_points: tuple[str, ...]
    usable: bool
    reason: str = ""

    @property
    def display_name(self) -> str:
        """What the operator's screen calls the stick: its label, else vendor and model."""
        if self.label:
            return self.label
        name = " ".join(part for part in (self.vendor, self.model) if part)
        return name or self.device


def _unvariant(value: Any) -> Any:
    # jeepney gives a variant as (signature, value); property dicts map names to variants.
    if isinstance(value, tuple) and len(value) == 2 and isinstance(value[0], str):
        return value[1]
    return value


def _props(interfaces: Mapping[str, Mapping[str, Any]], name: str) -> dict[str, Any] | None:
    properties = interfaces.get(name)
    if properties is None:
        return None
    return {key: _unvariant(value) for key, value in properties.items()}


def _bytes_path(value: Any) -> str:
    """A udisks ``ay`` path (NUL-terminated bytes) as text."""
    if isinstance(value, (bytes, bytearray)):
        return bytes(value).rstrip(b"\0").decode("utf-8", errors="surrogateescape")
    if isinstance(value, (list, tuple)):  # some bindings give a list of ints
        return bytes(value).rstrip(b"\0").decode("utf-8", errors="surrogateescape")
    return str(value or "")


def sticks_from_managed_objects(objects: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> list[StickDescription]:
    """Parse the body of udisks2's ``GetManagedObjects`` reply into removable filesystems.

    ``objects`` maps object path → interface name → property name → variant (signature
    ``a{oa{sa{sv}}}``, see the module docstring for the Python types). Returns the filesystems on
    removable drives with media, sorted by device name; unusable ones are included with
    ``usable=False`` and a reason, hidden and system devices are left out.
    """
    sticks: list[StickDescription] = []
    for object_path, interfaces in objects.items():
        block = _props(interfaces, BLOCK)
        filesystem = _props(interfaces, FILESYSTEM)
        if block is None or filesystem is None:
            continue  # whole disks with a partition table, drives, jobs, the manager …
        if block.get("HintIgnore", False) or block.get("HintSystem", False):
            continue
        if block.get("IdUsage", "") != "filesystem":
            continue
        drive_path = str(block.get("Drive", "/"))
        drive = _props(objects.get(drive_path, {}), DRIVE) if drive_path != "/" else None
        if drive is None:
            continue  # loop devices and other drive-less blocks are not sticks
        if not (drive.get("Removable", False) or drive.get("MediaRemovable", False)):
            continue
        if not drive.get("MediaAvailable", True):
            continue
        fs_type = str(block.get("IdType", ""))
        read_only = bool(block.get("ReadOnly", False))
        reason = ""
        if fs_type not in WRITABLE_FILESYSTEMS:
            reason = f"filesystem {fs_type or 'unknown'!r} is not supported (use FAT32 or exFAT)"
        elif read_only:
            reason = "the stick is read-only (write-protect switch?)"
        sticks.append(StickDescription(
            object_path=str(object_path),
            device=_bytes_path(block.get("PreferredDevice") or block.get("Device", b"")),
            label=str(block.get("IdLabel", "")),
            fs_type=fs_type,
            uuid=str(block.get("IdUUID", "")),
            size_bytes=int(block.get("Size", 0)),
            read_only=read_only,
            drive_object_path=drive_path,
            vendor=str(drive.get("Vendor", "")).strip(),
            model=str(drive.get("Model", "")).strip(),
            serial=str(drive.get("Serial", "")),
            connection_bus=str(drive.get("ConnectionBus", "")),
            can_power_off=bool(drive.get("CanPowerOff", False)),
            mount_points=tuple(_bytes_path(p) for p in filesystem.get("MountPoints", [])),
            usable=not reason,
            reason=reason,
        ))
    sticks.sort(key=lambda s: (s.device, s.object_path))
    return sticks


def _standard_options(**extra: tuple[str, Any]) -> dict[str, tuple[str, Any]]:
    return {"auth.no_user_interaction": ("b", True), **extra}


def mount_call(object_path: str):
    """The ``Filesystem.Mount`` method call for ``object_path`` (nosuid, nodev, noexec)."""
    _require_jeepney()
    address = DBusAddress(object_path, bus_name=UDISKS_BUS_NAME, interface=FILESYSTEM)
    return new_method_call(address, "Mount", "a{sv}", (_standard_options(options=("s", MOUNT_OPTIONS)),))


def unmount_call(object_path: str, *, force: bool = False):
    """The ``Filesystem.Unmount`` method call for ``object_path``."""
    _require_jeepney()
    address = DBusAddress(object_path, bus_name=UDISKS_BUS_NAME, interface=FILESYSTEM)
    options = _standard_options(force=("b", True)) if force else _standard_options()
    return new_method_call(address, "Unmount", "a{sv}", (options,))


def power_off_call(drive_object_path: str):
    """The ``Drive.PowerOff`` method call for ``drive_object_path``."""
    _require_jeepney()
    address = DBusAddress(drive_object_path, bus_name=UDISKS_BUS_NAME, interface=DRIVE)
    return new_method_call(address, "PowerOff", "a{sv}", (_standard_options(),))


def managed_objects_call():
    """The ``ObjectManager.GetManagedObjects`` call on udisks2's root object."""
    _require_jeepney()
    address = DBusAddress(UDISKS_ROOT_PATH, bus_name=UDISKS_BUS_NAME, interface=OBJECT_MANAGER)
    return new_method_call(address, "GetManagedObjects")


def _require_jeepney() -> None:
    if _JEEPNEY_IMPORT_ERROR is not None:
        raise UsbExportUnavailable(f"USB export unavailable: jeepney is not installed ({_JEEPNEY_IMPORT_ERROR})",
                                   remedy="install the jeepney package")


_REMEDIES = {
    "NotAuthorized": "install the polkit rule from system/ that lets the kiosk user mount removable drives",
    "NotAuthorizedCanObtain": "install the polkit rule from system/ that lets the kiosk user mount removable drives",
    "NotAuthorizedDismissed": "install the polkit rule from system/ that lets the kiosk user mount removable drives",
    "DeviceBusy": "close whatever uses the stick, then try again",
    "OptionNotPermitted": "udisks refused the mount options; check /etc/udisks2/mount_options.conf",
}


class UdisksClient:
    """A connection to udisks2; a context manager, ``close()`` safe twice.

    ``bus`` is ``"SYSTEM"`` (the appliance) or a D-Bus address such as ``"unix:path=/run/…"``
    (tests run a private bus). Opening raises :class:`UsbExportUnavailable` when there is no bus.
    """

    def __init__(self, bus: str = "SYSTEM", *, timeout_s: float = DEFAULT_CALL_TIMEOUT_S):
        _require_jeepney()
        self.bus = bus
        self.timeout_s = timeout_s
        try:
            self._connection = open_dbus_connection(bus=bus)
        except (OSError, ValueError, KeyError, TimeoutError) as e:
            raise UsbExportUnavailable(
                f"USB export unavailable: cannot reach the D-Bus {'system bus' if bus == 'SYSTEM' else bus} ({e})",
                remedy="on the appliance, check that dbus and udisks2 are running",
            ) from e

    def __enter__(self) -> "UdisksClient":
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        connection, self._connection = getattr(self, "_connection", None), None
        if connection is not None:
            connection.close()

    def _call(self, message, *, what: str) -> tuple:
        if self._connection is None:
            raise UsbExportUnavailable(f"USB export unavailable: the udisks2 client is closed ({what})")
        try:
            reply = self._connection.send_and_get_reply(message, timeout=self.timeout_s)
        except TimeoutError as e:
            raise UdisksError(f"udisks2 did not answer {what} within {self.timeout_s} s") from e
        except OSError as e:
            raise UsbExportUnavailable(f"USB export unavailable: the D-Bus connection failed during {what} ({e})") from e
        if reply.header.message_type == MessageType.error:
            name = str(reply.header.fields.get(HeaderFields.error_name, ""))
            detail = reply.body[0] if reply.body else ""
            if name in ("org.freedesktop.DBus.Error.ServiceUnknown", "org.freedesktop.DBus.Error.NameHasNoOwner"):
                raise UsbExportUnavailable(f"USB export unavailable: udisks2 is not running ({detail})",
                                           remedy="install and enable udisks2 on the appliance")
            short = name.rsplit(".", 1)[-1]
            raise UdisksError(f"udisks2 refused {what}: {short}: {detail}", dbus_error=name,
                              remedy=_REMEDIES.get(short))
        return tuple(reply.body)

    def list_sticks(self) -> list[StickDescription]:
        """Removable filesystems now attached (see :func:`sticks_from_managed_objects`)."""
        (objects,) = self._call(managed_objects_call(), what="listing drives")
        return sticks_from_managed_objects(objects)

    def find(self, object_path: str) -> StickDescription | None:
        """The stick with this udisks object path, or None if it is gone (pulled)."""
        return next((s for s in self.list_sticks() if s.object_path == object_path), None)

    def mount(self, object_path: str) -> Path:
        """Mount the filesystem (nosuid, nodev, noexec) and return its mount point.

        A filesystem that is already mounted is not mounted again: its first mount point is
        returned.
        """
        try:
            (mount_path,) = self._call(mount_call(object_path), what=f"mounting {object_path}")
        except UdisksError as e:
            if not e.dbus_error.endswith(".AlreadyMounted"):
                raise
            stick = self.find(object_path)
            if stick is None or not stick.mount_points:
                raise
            return Path(stick.mount_points[0])
        return Path(mount_path)

    def unmount(self, object_path: str, *, force: bool = False) -> None:
        """Unmount (flushes the stick); a filesystem that is not mounted is not an error."""
        try:
            self._call(unmount_call(object_path, force=force), what=f"unmounting {object_path}")
        except UdisksError as e:
            if not e.dbus_error.endswith(".NotMounted"):
                raise

    def power_off(self, drive_object_path: str) -> None:
        """Power the drive off so it can be pulled (only where udisks allows it)."""
        self._call(power_off_call(drive_object_path), what=f"powering off {drive_object_path}")
