"""Issue 11, class 5 (without Qt; the kiosk's side is tests/ui/test_broken_settings.py): every kind
of broken operator settings file is set aside and named, and the station runs on the rest; scrypt
parameters are bounded on reading and writing, so a PIN check stays cheap; ``set-pin`` without a
terminal says so."""

from __future__ import annotations

import time

import pytest

from app import config as configuration
from app import pin_hash
from app.errors import ConfigError
from app.ui.pin import PinGate, PinOutcome, hash_pin
from tests.hostile.harness import assert_refused, run_app
from tests.hostile.settings_corpus import BROKEN_SETTINGS

# The window's most expensive check does 4x the product's work (~40 ms on a quiet machine): bounded
# by 2 s, or by 8x the product's own check in the same run when the machine is loaded (the
# issue's p = 2000 took 78 s).
PIN_CHECK_BOUND_S = 2.0


@pytest.fixture
def operator_files(tmp_path, monkeypatch):
    """The system and operator files of a station in ``tmp_path`` (the default paths)."""
    system = tmp_path / "etc" / "config.toml"
    system.parent.mkdir()
    system.write_text("schema_version = 1\n[kiosk]\nidle_return_s = 45.0\n")
    overrides = tmp_path / "xdg" / "bokeh-booth" / "config.toml"
    overrides.parent.mkdir(parents=True)
    monkeypatch.delenv(configuration.ENV_CONFIG, raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))
    monkeypatch.setattr(configuration, "SYSTEM_CONFIG", system)
    monkeypatch.setattr(configuration, "APPLIANCE_OVERRIDES", tmp_path / "no-appliance" / "config.toml")
    return system, overrides


@pytest.mark.parametrize("kind, content, words", BROKEN_SETTINGS, ids=[b[0] for b in BROKEN_SETTINGS])
def test_a_broken_settings_file_is_set_aside_and_named(operator_files, kind, content, words):
    _, overrides = operator_files
    (overrides.write_bytes if isinstance(content, bytes) else overrides.write_text)(content)
    start = time.monotonic()
    config = configuration.load(set_aside_broken_overrides=True)
    assert time.monotonic() - start <= 5.0
    assert len(config.problems) == 1 and words.lower() in config.problems[0].lower(), config.problems
    assert "\n" not in config.problems[0]
    assert not overrides.exists()
    assert len(list(overrides.parent.glob("config.toml.broken-*"))) == 1
    assert config.get("kiosk", "idle_return_s") == 45.0          # the system file still applies
    assert config.get("kiosk", "operator_pin_hash") == ""
    with pytest.raises(ConfigError):     # without set-aside (a command, not the kiosk) it is an error
        overrides.write_bytes(content if isinstance(content, bytes) else content.encode())
        configuration.load()


def test_scrypt_parameters_are_bounded_on_reading_and_writing():
    for n, r, p in [(2**20, 8, 1), (2**14, 8, 2000), (2**9, 8, 1), (2**14, 0, 1), (2**16, 16, 1), (2**16, 8, 4)]:
        with pytest.raises(ConfigError, match="unsafe scrypt parameters"):
            pin_hash.check_scrypt_parameters(n, r, p)
    pin_hash.check_scrypt_parameters(pin_hash.SCRYPT_N, pin_hash.SCRYPT_R, pin_hash.SCRYPT_P)
    stored = hash_pin("2468")                                   # written inside the window
    assert pin_hash.StoredPin.parse(stored).n == pin_hash.SCRYPT_N


def test_the_most_expensive_allowed_hash_is_checked_quickly():
    import base64
    import hashlib

    n, r, p = 2**16, 8, 1           # 64 MiB: the window's corner (work 4x the product's)
    salt = bytes(16)
    digest = hashlib.scrypt(b"2468", salt=salt, n=n, r=r, p=p, dklen=32, maxmem=2 * pin_hash.MAX_MEMORY_BYTES)
    stored = f"scrypt${n}${r}${p}${base64.b64encode(salt).decode()}${base64.b64encode(digest).decode()}"
    gate, ours = PinGate(stored), PinGate(hash_pin("2468"))
    start = time.monotonic()
    assert ours.attempt("2468").outcome is PinOutcome.ACCEPTED
    ours_s = time.monotonic() - start
    start = time.monotonic()
    assert gate.attempt("2468").outcome is PinOutcome.ACCEPTED
    assert time.monotonic() - start <= max(PIN_CHECK_BOUND_S, 8 * ours_s)


def test_set_pin_without_a_terminal_says_so(tmp_path):
    target = tmp_path / "overrides.toml"
    outcome = run_app(["set-pin", "--file", str(target)], tmp_path=tmp_path, bound_s=10)
    assert_refused(outcome, code=2, names="terminal", bound_s=10,
                   bound_bytes=1 << 30, outputs=[target])


def test_set_pin_from_empty_standard_input_says_so(tmp_path):
    target = tmp_path / "overrides.toml"
    outcome = run_app(["set-pin", "--stdin", "--file", str(target)], tmp_path=tmp_path, input="", bound_s=10)
    assert_refused(outcome, code=2, names="digits", bound_s=10, bound_bytes=1 << 30, outputs=[target])
