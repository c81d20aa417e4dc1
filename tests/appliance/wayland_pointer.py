"""A virtual pointer for the headless sway tests: a minimal Wayland client speaking the wire protocol.

Headless sway has no input devices (``WLR_LIBINPUT_NO_DEVICES=1``), and ``swaymsg seat … cursor``
does nothing for clients while the seat has no pointer: the seat advertises no wl_pointer. sway
implements wlroots' ``zwlr_virtual_pointer_manager_v1`` (what ``wlrctl`` and ``wayvnc`` use; no
Debian 12 package wraps it), so this client creates a real input device in the compositor: it
gets the seat's pointer capability, is subject to the configuration's ``map_to_output``, and sway
routes its events to whatever surface is under the cursor — the path a USB mouse's events take.

Wire format (wayland.freedesktop.org, "Wire Format"): each message is the object id (u32), then
``size << 16 | opcode`` (u32), then arguments: uint/int 4 bytes, string = length with NUL (u32)
+ bytes padded to 4, new_id of an untyped bind = interface string, version, id. Little-endian on
this machine (the protocol uses host byte order).
"""

from __future__ import annotations

import os
import socket
import struct
import time

DISPLAY_ID = 1
# wl_display requests: sync = 0, get_registry = 1; events: error = 0, delete_id = 1
# wl_registry requests: bind = 0; events: global = 0, global_remove = 1
# wl_callback events: done = 0
# zwlr_virtual_pointer_manager_v1 requests: create_virtual_pointer(seat, id) = 0
# zwlr_virtual_pointer_v1 requests: motion = 0, motion_absolute = 1, button = 2, axis = 3, frame = 4
MANAGER = "zwlr_virtual_pointer_manager_v1"
BTN_LEFT = 0x110
PRESSED, RELEASED = 1, 0


def _string(text: str) -> bytes:
    data = text.encode() + b"\0"
    return struct.pack("<I", len(data)) + data + b"\0" * (-len(data) % 4)


class VirtualPointer:
    """``VirtualPointer(socket_path)``: ``click(x, y, extent)`` in the layout's pixel coordinates."""

    def __init__(self, socket_path: str, *, timeout_s: float = 10.0):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout_s)
        self.sock.connect(socket_path)
        self._next_id = 2
        self._buffer = b""
        registry = self._new_id()
        self._send(DISPLAY_ID, 1, struct.pack("<I", registry))
        globals_ = self._roundtrip(registry)
        if MANAGER not in globals_:
            raise RuntimeError(f"the compositor offers no {MANAGER} (globals: {sorted(globals_)})")
        name, version = globals_[MANAGER]
        self.manager = self._new_id()
        self._send(registry, 0, struct.pack("<I", name) + _string(MANAGER) + struct.pack("<II", 1, self.manager))
        self.pointer = self._new_id()
        self._send(self.manager, 0, struct.pack("<II", 0, self.pointer))   # seat: null = the default seat
        self._roundtrip(registry)

    def _new_id(self) -> int:
        self._next_id += 1
        return self._next_id - 1

    def _send(self, object_id: int, opcode: int, args: bytes = b"") -> None:
        self.sock.sendall(struct.pack("<II", object_id, (8 + len(args)) << 16 | opcode) + args)

    def _roundtrip(self, registry: int) -> dict[str, tuple[int, int]]:
        """wl_display.sync and read events until its callback: the registry's globals meanwhile."""
        callback = self._new_id()
        self._send(DISPLAY_ID, 0, struct.pack("<I", callback))
        found: dict[str, tuple[int, int]] = {}
        while True:
            while len(self._buffer) < 8:
                chunk = self.sock.recv(65536)
                if not chunk:
                    raise RuntimeError("the compositor closed the connection")
                self._buffer += chunk
            object_id, word = struct.unpack("<II", self._buffer[:8])
            size, opcode = word >> 16, word & 0xFFFF
            while len(self._buffer) < size:
                self._buffer += self.sock.recv(65536)
            body, self._buffer = self._buffer[8:size], self._buffer[size:]
            if object_id == DISPLAY_ID and opcode == 0:
                _, code = struct.unpack("<II", body[:8])
                message = body[12:].split(b"\0")[0].decode()
                raise RuntimeError(f"Wayland protocol error {code}: {message}")
            if object_id == registry and opcode == 0:
                name, length = struct.unpack("<II", body[:8])
                interface = body[8:8 + length - 1].decode()
                version = struct.unpack("<I", body[8 + length + (-length % 4):][:4])[0]
                found[interface] = (name, version)
            if object_id == callback and opcode == 0:
                return found

    @staticmethod
    def _ms() -> int:
        return int(time.monotonic() * 1000) & 0xFFFFFFFF

    def move_to(self, x: int, y: int, extent: tuple[int, int]) -> None:
        """Absolute motion to (x, y) out of ``extent`` (width, height): sway maps the extent to the
        output the pointer is mapped to, or to the whole layout."""
        self._send(self.pointer, 1, struct.pack("<IIIII", self._ms(), x, y, extent[0], extent[1]))
        self._send(self.pointer, 4)

    def click(self, x: int, y: int, extent: tuple[int, int], *, hold_s: float = 0.05) -> None:
        self.move_to(x, y, extent)
        time.sleep(0.05)
        self._send(self.pointer, 2, struct.pack("<III", self._ms(), BTN_LEFT, PRESSED))
        self._send(self.pointer, 4)
        time.sleep(hold_s)
        self._send(self.pointer, 2, struct.pack("<III", self._ms(), BTN_LEFT, RELEASED))
        self._send(self.pointer, 4)

    def close(self) -> None:
        try:
            self._send(self.pointer, 8)           # zwlr_virtual_pointer_v1.destroy
        except OSError:
            pass
        self.sock.close()


def wayland_socket(runtime_dir: str) -> str:
    names = sorted(n for n in os.listdir(runtime_dir) if n.startswith("wayland-") and not n.endswith(".lock"))
    if not names:
        raise FileNotFoundError(f"no Wayland socket in {runtime_dir}")
    return os.path.join(runtime_dir, names[0])
