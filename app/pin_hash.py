"""The stored form of the operator PIN and the window its scrypt parameters must lie in.

Stored form (the configuration's ``kiosk.operator_pin_hash``)::

    scrypt$<n>$<r>$<p>$<salt, base64>$<hash, base64>

The parameters travel with the hash, so a settings file can name any cost: one with n = 2²⁰ makes
every check fail for memory, one with p = 2000 makes each take minutes, and either locks the
operator out. So they are bounded, on reading and on writing, to a window around the product's
own (n = 2¹⁴, r = 8, p = 1: 16 MiB, ~40 ms a check): n a power of two in [2¹⁰, 2¹⁶], r in [1, 16],
p in [1, 4], memory ``128·r·n`` at most 64 MiB and work ``n·r·p`` at most four times the
product's (~0.2 s a check). Kept out of ``app/ui`` because the configuration checks it when it
reads a settings file: a file with an unusable hash is set aside like any other broken file.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
from dataclasses import dataclass

from app.errors import ConfigError

SCHEME = "scrypt"
SCRYPT_N, SCRYPT_R, SCRYPT_P = 2**14, 8, 1
SALT_BYTES = 16
HASH_BYTES = 32

MIN_N, MAX_N = 2**10, 2**16
MAX_R, MAX_P = 16, 4
MAX_MEMORY_BYTES = 64 * 2**20
MAX_WORK = 4 * SCRYPT_N * SCRYPT_R * SCRYPT_P
SALT_RANGE, HASH_RANGE = (8, 64), (16, 64)

_REMEDY = "set the PIN again with `python -m app set-pin`"


def check_scrypt_parameters(n: int, r: int, p: int) -> None:
    """ConfigError unless ``n, r, p`` lie in the window of the module docstring."""
    problems = []
    if not (MIN_N <= n <= MAX_N and n & (n - 1) == 0):
        problems.append(f"n must be a power of two from {MIN_N} to {MAX_N}")
    if not 1 <= r <= MAX_R:
        problems.append(f"r must be 1 to {MAX_R}")
    if not 1 <= p <= MAX_P:
        problems.append(f"p must be 1 to {MAX_P}")
    if not problems and 128 * r * n > MAX_MEMORY_BYTES:
        problems.append(f"memory 128·r·n = {128 * r * n} bytes is more than {MAX_MEMORY_BYTES}")
    if not problems and n * r * p > MAX_WORK:
        problems.append(f"work n·r·p = {n * r * p} is more than {MAX_WORK}")
    if problems:
        raise ConfigError(f"kiosk.operator_pin_hash has unsafe scrypt parameters n={n} r={r} p={p}: "
                          + "; ".join(problems), remedy=_REMEDY)


@dataclass(frozen=True)
class StoredPin:
    """A parsed stored hash whose parameters are inside the window."""

    n: int
    r: int
    p: int
    salt: bytes
    digest: bytes

    @classmethod
    def parse(cls, stored: str) -> "StoredPin":
        parts = stored.split("$") if isinstance(stored, str) else []
        if len(parts) != 6 or parts[0] != SCHEME:
            raise ConfigError(f"kiosk.operator_pin_hash is not a '{SCHEME}$n$r$p$salt$hash' string "
                              f"(it has {len(parts)} '$'-separated parts)", remedy=_REMEDY)
        try:
            if not all(v.isascii() and v.isdigit() and len(v) <= 9 for v in parts[1:4]):
                raise ValueError("n, r and p must be decimal integers of at most 9 digits")
            n, r, p = (int(v) for v in parts[1:4])
            salt, digest = base64.b64decode(parts[4], validate=True), base64.b64decode(parts[5], validate=True)
        except (ValueError, binascii.Error) as e:
            raise ConfigError(f"kiosk.operator_pin_hash is malformed: {e}", remedy=_REMEDY) from e
        check_scrypt_parameters(n, r, p)
        if not (SALT_RANGE[0] <= len(salt) <= SALT_RANGE[1] and HASH_RANGE[0] <= len(digest) <= HASH_RANGE[1]):
            raise ConfigError(f"kiosk.operator_pin_hash has a {len(salt)}-byte salt and a {len(digest)}-byte hash "
                              f"(need {SALT_RANGE[0]}-{SALT_RANGE[1]} and {HASH_RANGE[0]}-{HASH_RANGE[1]})",
                              remedy=_REMEDY)
        return cls(n, r, p, salt, digest)

    def matches(self, pin: str) -> bool:
        if not isinstance(pin, str) or not pin.isascii():
            return False
        candidate = hashlib.scrypt(pin.encode("ascii"), salt=self.salt, n=self.n, r=self.r, p=self.p,
                                   dklen=len(self.digest), maxmem=2 * MAX_MEMORY_BYTES)
        return hmac.compare_digest(candidate, self.digest)


def check_pin_hash_setting(value: str) -> None:
    """The configuration's check of ``kiosk.operator_pin_hash`` (empty: no PIN set)."""
    if value:
        StoredPin.parse(value)
