"""The operator PIN: a salted hash only, checked by scrypt itself, with a growing lockout."""

from __future__ import annotations

import argparse
import base64
import hashlib
import io

import pytest

from app import config as configuration
from app.errors import ConfigError, InvalidParameterError
from app.cli.commands import set_pin as set_pin_command
from app.ui.pin import (
    FIRST_LOCKOUT_S,
    MAX_LOCKOUT_S,
    PinGate,
    PinOutcome,
    StoredPin,
    hash_pin,
    lockout_s,
    verify_pin,
)


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_stored_form_is_scrypt_of_the_pin_with_its_own_salt():
    stored = hash_pin("4711")
    assert "4711" not in stored
    scheme, n, r, p, salt, digest = stored.split("$")
    assert scheme == "scrypt"
    # Recompute with hashlib directly: the stored hash is scrypt(PIN, salt) and nothing else.
    expected = hashlib.scrypt(b"4711", salt=base64.b64decode(salt), n=int(n), r=int(r), p=int(p), dklen=32)
    assert base64.b64decode(digest) == expected


def test_same_pin_gets_a_different_salt_and_hash_each_time():
    first, second = hash_pin("4711"), hash_pin("4711")
    assert first != second
    assert verify_pin("4711", first) and verify_pin("4711", second)


def test_verify_rejects_other_pins():
    stored = hash_pin("4711")
    assert not verify_pin("4712", stored)
    assert not verify_pin("", stored)
    assert not verify_pin("47110", stored)


@pytest.mark.parametrize("bad", ["123", "1234567890123", "12a4", "١٢٣٤", " 1234"])
def test_pin_format_is_4_to_12_ascii_digits(bad):
    with pytest.raises(InvalidParameterError):
        hash_pin(bad)


@pytest.mark.parametrize("stored", ["plain1234", "scrypt$16384$8$1$c2FsdA==", "md5$1$1$1$AAAA$AAAA",
                                    "scrypt$1000$8$1$c2FsdHNhbHQ=$" + "A" * 44])
def test_malformed_stored_hash_is_a_config_error(stored):
    with pytest.raises(ConfigError):
        StoredPin.parse(stored)


def test_lockout_starts_after_three_wrong_and_doubles():
    assert [lockout_s(n) for n in range(1, 7)] == [0, 0, FIRST_LOCKOUT_S, 2 * FIRST_LOCKOUT_S,
                                                   4 * FIRST_LOCKOUT_S, 8 * FIRST_LOCKOUT_S]
    assert lockout_s(100) == MAX_LOCKOUT_S


def test_gate_refuses_even_the_right_pin_while_locked():
    clock = Clock()
    gate = PinGate(hash_pin("2468"), clock=clock)
    results = [gate.attempt("0000") for _ in range(3)]
    assert [r.outcome for r in results] == [PinOutcome.WRONG] * 3
    assert [r.attempts_left for r in results[:2]] == [2, 1]
    assert results[2].retry_in_s == FIRST_LOCKOUT_S
    clock.now += FIRST_LOCKOUT_S - 1
    locked = gate.attempt("2468")
    assert locked.outcome is PinOutcome.LOCKED and locked.retry_in_s == pytest.approx(1.0)
    clock.now += 1.5
    assert gate.attempt("2468").accepted
    # Success resets the count: three more wrong tries before the next lockout.
    assert gate.attempt("1111").attempts_left == 2


def test_gate_lockout_grows_with_each_wrong_pin_after_it():
    clock = Clock()
    gate = PinGate(hash_pin("2468"), clock=clock)
    for _ in range(3):
        gate.attempt("0000")
    clock.now += FIRST_LOCKOUT_S
    fourth = gate.attempt("0000")
    assert fourth.outcome is PinOutcome.WRONG and fourth.retry_in_s == 2 * FIRST_LOCKOUT_S
    assert "Locked" in fourth.message


def test_gate_without_a_stored_hash_says_not_set():
    gate = PinGate("")
    assert gate.attempt("1234").outcome is PinOutcome.NOT_SET
    assert not gate.is_set


def test_set_pin_command_stores_only_the_hash(tmp_path, monkeypatch):
    target = tmp_path / "override.toml"
    target.write_text('schema_version = 1\n\n[kiosk]\nidle_return_s = 45.0\n', encoding="utf-8")
    parser = argparse.ArgumentParser()
    set_pin_command.add_arguments(parser)
    args = parser.parse_args(["--file", str(target), "--stdin"])
    monkeypatch.setattr("sys.stdin", io.StringIO("97531\n"))
    assert set_pin_command.run(args) == 0
    text = target.read_text(encoding="utf-8")
    assert "97531" not in text
    loaded = configuration.load([target])
    assert verify_pin("97531", loaded.get("kiosk", "operator_pin_hash"))
    assert loaded.get("kiosk", "idle_return_s") == 45.0      # the rest of the file survives
