"""Issue 11, class 5 in the kiosk: whatever the operator's settings file holds, the kiosk starts on
the attract screen, the file is set aside, and the operator's status page says why (pytest-qt).

The station's files are the default paths in the test's folder: a system file (the appliance
image's, with the operator PIN and the small test shots) and the operator's override file, broken
in each way of tests/hostile/settings_corpus.py; loaded as ``run_kiosk`` loads them.
"""

from __future__ import annotations

import pytest

from app import config as configuration
from app.ui.controller import State
from tests.hostile.settings_corpus import BROKEN_SETTINGS
from tests.ui.test_operator import log_in


@pytest.fixture(params=BROKEN_SETTINGS, ids=[b[0] for b in BROKEN_SETTINGS])
def broken(request, tmp_path, monkeypatch, operator_pin_hash):
    kind, content, words = request.param
    system = tmp_path / "etc" / "config.toml"
    system.parent.mkdir()
    system.write_text("schema_version = 1\n[shot]\nwidth_px = 160\nheight_px = 106\n"
                      f'[kiosk]\nidle_return_s = 30.0\noperator_pin_hash = "{operator_pin_hash}"\n')
    overrides = tmp_path / "xdg" / "bokeh-booth" / "config.toml"
    overrides.parent.mkdir(parents=True)
    (overrides.write_bytes if isinstance(content, bytes) else overrides.write_text)(content)
    monkeypatch.delenv(configuration.ENV_CONFIG, raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))
    monkeypatch.setattr(configuration, "SYSTEM_CONFIG", system)
    monkeypatch.setattr(configuration, "APPLIANCE_OVERRIDES", tmp_path / "no-appliance" / "config.toml")
    return overrides, words


@pytest.fixture
def kiosk_config(broken):
    # As run_kiosk loads it without --config: the default paths, a broken override set aside.
    return configuration.load(None, set_aside_broken_overrides=True)


def test_the_kiosk_starts_on_the_attract_screen_and_the_status_page_says_why(qtbot, broken, kiosk):
    overrides, words = broken
    assert kiosk.controller.state is State.ATTRACT
    assert not overrides.exists() and list(overrides.parent.glob("config.toml.broken-*"))
    log_in(qtbot, kiosk)                                  # the system file's PIN still holds
    status = kiosk.current_screen().status_text.toPlainText()
    settings_lines = [line for line in status.splitlines() if line.startswith("Settings: ")]
    assert len(settings_lines) == 1, status
    assert "settings file was ignored" in settings_lines[0] and words.lower() in settings_lines[0].lower()
    assert "config.toml.broken-" in settings_lines[0]
