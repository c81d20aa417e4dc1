"""The operator PIN: stored only as a salted scrypt hash, checked with a lockout that grows.

Stored form (the configuration's ``kiosk.operator_pin_hash``, a string)::

    scrypt$<n>$<r>$<p>$<salt, base64>$<hash, base64>

The salt is 16 random bytes made when the PIN is set, so two stations with the same PIN store
different hashes (a per-install salt); the parameters travel with the hash so they can be raised
later without invalidating stored PINs. The PIN itself is never written anywhere.

Rate limit (:class:`PinGate`): after :data:`FREE_ATTEMPTS` wrong PINs in a row, every further
attempt is refused unchecked for a lockout that starts at :data:`FIRST_LOCKOUT_S` and doubles with
each wrong PIN after it, up to :data:`MAX_LOCKOUT_S`. A correct PIN resets the count. Times are
seconds on a monotonic clock (injected, so tests need not wait).

``python -m app set-pin`` (:mod:`app.cli.commands.set_pin`) sets the PIN from a terminal.
"""

from __future__ import annotations

import base64
import enum
import hashlib
import logging
import secrets
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from app.errors import InvalidParameterError
from app.pin_hash import HASH_BYTES, SALT_BYTES, SCHEME, SCRYPT_N, SCRYPT_P, SCRYPT_R, StoredPin

__all__ = ["StoredPin", "hash_pin", "verify_pin", "check_pin_format", "PinGate", "PinOutcome", "PinResult",
           "store_pin_hash", "SCHEME", "SCRYPT_N", "SCRYPT_R", "SCRYPT_P", "SALT_BYTES", "HASH_BYTES"]

log = logging.getLogger(__name__)

# scrypt cost (app.pin_hash): 16 MiB of memory and ~40 ms per check on this class of machine; a
# stolen hash of a short PIN is still brute-forced quickly, which is why the lockout, not the
# hash, is the guard against a visitor, and the hash only keeps the PIN out of files and backups.
MIN_PIN_DIGITS, MAX_PIN_DIGITS = 4, 12

FREE_ATTEMPTS = 3
FIRST_LOCKOUT_S = 30.0
MAX_LOCKOUT_S = 3600.0


def check_pin_format(pin: str) -> str:
    """``pin`` if it is 4 to 12 decimal digits; otherwise an error saying what is wrong."""
    if not isinstance(pin, str) or not pin.isascii() or not pin.isdigit():
        raise InvalidParameterError("a PIN is made of the digits 0-9 only")
    if not MIN_PIN_DIGITS <= len(pin) <= MAX_PIN_DIGITS:
        raise InvalidParameterError(f"a PIN has {MIN_PIN_DIGITS} to {MAX_PIN_DIGITS} digits, got {len(pin)}")
    return pin


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def hash_pin(pin: str, *, salt: bytes | None = None) -> str:
    """The stored form of ``pin`` (see the module docstring); a fresh random salt unless given."""
    check_pin_format(pin)
    salt = secrets.token_bytes(SALT_BYTES) if salt is None else salt
    digest = hashlib.scrypt(pin.encode("ascii"), salt=salt, n=SCRYPT_N, r=SCRYPT_R, p=SCRYPT_P, dklen=HASH_BYTES)
    stored = f"{SCHEME}${SCRYPT_N}${SCRYPT_R}${SCRYPT_P}${_b64(salt)}${_b64(digest)}"
    StoredPin.parse(stored)         # what is written must be inside the window it is read with
    return stored


def verify_pin(pin: str, stored: str) -> bool:
    """Whether ``pin`` is the PIN whose stored form is ``stored`` (constant-time comparison)."""
    return StoredPin.parse(stored).matches(pin)


class PinOutcome(enum.Enum):
    ACCEPTED = "accepted"
    WRONG = "wrong"
    LOCKED = "locked"          # refused unchecked: wait until the lockout ends
    NOT_SET = "not set"        # no PIN has been set on this station


@dataclass(frozen=True)
class PinResult:
    outcome: PinOutcome
    retry_in_s: float = 0.0          # LOCKED (and WRONG that started a lockout): seconds to wait
    attempts_left: int = 0           # WRONG before the first lockout: tries left before it

    @property
    def accepted(self) -> bool:
        return self.outcome is PinOutcome.ACCEPTED

    @property
    def message(self) -> str:
        """A sentence for the keypad screen."""
        if self.outcome is PinOutcome.ACCEPTED:
            return "PIN accepted."
        if self.outcome is PinOutcome.NOT_SET:
            return "No operator PIN is set on this station. Set one with `python -m app set-pin`."
        if self.retry_in_s > 0:
            return f"Wrong PIN. Locked: try again in {_duration(self.retry_in_s)}."
        return f"Wrong PIN. {self.attempts_left} more {'try' if self.attempts_left == 1 else 'tries'} before a lockout."


def _duration(seconds: float) -> str:
    seconds = max(1, round(seconds))
    if seconds < 90:
        return f"{seconds} s"
    return f"{round(seconds / 60)} min"


def lockout_s(wrong_in_a_row: int) -> float:
    """The lockout after the ``wrong_in_a_row``-th wrong PIN in a row (0 while under the free tries)."""
    if wrong_in_a_row < FREE_ATTEMPTS:
        return 0.0
    return min(MAX_LOCKOUT_S, FIRST_LOCKOUT_S * 2.0 ** (wrong_in_a_row - FREE_ATTEMPTS))


class PinGate:
    """Checks PINs against a stored hash with the lockout of the module docstring.

    ``stored_hash`` may be empty (no PIN set: every attempt is NOT_SET). ``clock`` returns
    monotonic seconds. Not thread-safe: the GUI thread owns it.
    """

    def __init__(self, stored_hash: str, *, clock: Callable[[], float] = time.monotonic):
        self._stored = StoredPin.parse(stored_hash) if stored_hash else None
        self._clock = clock
        self.wrong_in_a_row = 0
        self._locked_until = -float("inf")

    @property
    def is_set(self) -> bool:
        return self._stored is not None

    def set_stored_hash(self, stored_hash: str) -> None:
        self._stored = StoredPin.parse(stored_hash) if stored_hash else None
        self.wrong_in_a_row = 0
        self._locked_until = -float("inf")

    def locked_for_s(self) -> float:
        return max(0.0, self._locked_until - self._clock())

    def attempt(self, pin: str) -> PinResult:
        if self._stored is None:
            return PinResult(PinOutcome.NOT_SET)
        wait = self.locked_for_s()
        if wait > 0:
            return PinResult(PinOutcome.LOCKED, retry_in_s=wait)
        if self._stored.matches(pin):
            self.wrong_in_a_row = 0
            return PinResult(PinOutcome.ACCEPTED)
        self.wrong_in_a_row += 1
        lock = lockout_s(self.wrong_in_a_row)
        log.warning("wrong operator PIN (%d in a row)%s", self.wrong_in_a_row,
                    f"; locked for {lock:g} s" if lock else "")
        if lock:
            self._locked_until = self._clock() + lock
            return PinResult(PinOutcome.WRONG, retry_in_s=lock)
        return PinResult(PinOutcome.WRONG, attempts_left=FREE_ATTEMPTS - self.wrong_in_a_row)


# ------------------------------------------------------------------------ storing the hash

def store_pin_hash(stored_hash: str, path: Path | None = None) -> Path:
    """Write ``stored_hash`` into the operator's override file (atomically); return its path."""
    from app.ui.settings_form import write_overrides

    StoredPin.parse(stored_hash)
    return write_overrides({"kiosk": {"operator_pin_hash": stored_hash}}, path, allow_locked=True)
