"""Broken operator settings files (issue 11, class 5), built at test time: (kind, file content,
words the set-aside message must contain)."""

from __future__ import annotations

import base64

from app import config as configuration

_SALT = base64.b64encode(bytes(range(16))).decode()
_HASH = base64.b64encode(bytes(range(32))).decode()


def _hash(n: int, r: int, p: int) -> str:
    return f"scrypt${n}${r}${p}${_SALT}${_HASH}"


def _kiosk(line: str) -> str:
    return f"schema_version = {configuration.SCHEMA_VERSION}\n[kiosk]\n{line}\n"


BROKEN_SETTINGS = [
    ("garbage PIN hash", _kiosk('operator_pin_hash = "garbage"'), "operator_pin_hash is not a"),
    ("scrypt n = 2^20", _kiosk(f'operator_pin_hash = "{_hash(2**20, 8, 1)}"'), "n must be a power of two"),
    ("scrypt p = 2000", _kiosk(f'operator_pin_hash = "{_hash(2**14, 8, 2000)}"'), "p must be 1 to"),
    ("scrypt n not a power of two", _kiosk(f'operator_pin_hash = "{_hash(1000, 8, 1)}"'), "power of two"),
    ("scrypt memory beyond the window", _kiosk(f'operator_pin_hash = "{_hash(2**16, 16, 1)}"'), "memory"),
    ("scrypt n of 400 digits", _kiosk(f'operator_pin_hash = "{_hash(10**400, 8, 1)}"'), "malformed"),
    ("TOML nested 100 000 deep", f"schema_version = 1\nx = {'[' * 100_000}{']' * 100_000}\n", "nested too deeply"),
    ("a string where a number belongs", _kiosk('idle_return_s = "soon"'), "idle_return_s must be float"),
    ("a section that is a number", "schema_version = 1\nkiosk = 5\n", "kiosk must be a section"),
    ("schema_version = true", "schema_version = true\n", "schema_version True"),
    ("schema_version = 1.0", "schema_version = 1.0\n", "schema_version 1.0"),
    ("not UTF-8", b"schema_version = 1\n# \xff\xfe\n", "cannot be read"),
    ("not TOML", "schema_version = 1\n[kiosk\n", "not valid TOML"),
    ("2 MB of comments", "schema_version = 1\n" + "#" * (2 * 2**20) + "\n", "more than a settings file may have"),
    ("an unknown key", _kiosk("open_sesame = true"), "unknown key kiosk.open_sesame"),
]
