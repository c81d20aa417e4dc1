"""The operator's side: the PIN keypad with its lockout, the generated settings, the status page."""

from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QLineEdit, QPushButton

from app import config as configuration
from app.ui.controller import State
from app.ui.pin import FIRST_LOCKOUT_S, verify_pin
from tests.ui.conftest import OPERATOR_PIN
from tests.ui.test_flow import press


def type_pin(qtbot, window, pin: str) -> None:
    for digit in pin:
        press(qtbot, window, f"key-{digit}")
    press(qtbot, window, "key-ok")


def log_in(qtbot, window) -> None:
    press(qtbot, window, "staff")
    assert window.controller.state is State.OPERATOR_LOGIN
    type_pin(qtbot, window, OPERATOR_PIN)
    assert window.controller.state is State.OPERATOR


def test_wrong_pins_lock_the_keypad_and_the_right_one_waits(qtbot, kiosk, pin_clock):
    controller = kiosk.controller
    press(qtbot, kiosk, "staff")
    screen = kiosk.current_screen()
    for _ in range(3):
        type_pin(qtbot, kiosk, "1111")
    assert controller.state is State.OPERATOR_LOGIN
    assert "Locked" in screen.message.text()
    type_pin(qtbot, kiosk, OPERATOR_PIN)                      # refused unchecked while locked
    assert controller.state is State.OPERATOR_LOGIN
    pin_clock.now += FIRST_LOCKOUT_S + 0.1
    type_pin(qtbot, kiosk, OPERATOR_PIN)
    assert controller.state is State.OPERATOR


def test_status_page_shows_the_rig_and_the_precise_last_failure(qtbot, kiosk, station):
    from tests.ui.test_flow import walk_to_focus, wait_for_state

    controller = kiosk.controller
    station.camera.fail_at_capture = station.camera.captures + 1
    walk_to_focus(qtbot, kiosk, look="wide-35")
    press(qtbot, kiosk, "take")
    wait_for_state(qtbot, controller, State.FAILSAFE)
    qtbot.waitUntil(lambda: not controller.shot_running, timeout=10_000)
    press(qtbot, kiosk, "failsafe-ok")
    log_in(qtbot, kiosk)
    operator = kiosk.current_screen()
    status = operator.status_text.toPlainText()
    assert "virtual camera" in status
    assert "did not answer (simulated unplug)" in status
    assert "calibration: virtual truth" in status
    operator.tabs.setCurrentIndex(2)
    assert "did not answer" in operator.logs.toPlainText()


def test_settings_are_generated_from_the_schema_and_saved(qtbot, kiosk, settings_file):
    controller = kiosk.controller
    log_in(qtbot, kiosk)
    operator = kiosk.current_screen()
    operator.tabs.setCurrentIndex(1)
    keys = {(row.item.section, row.item.key) for row in operator.rows}
    assert ("kiosk", "idle_return_s") in keys and ("kiosk", "operator_pin_hash") not in keys
    # Edit idle_return_s with the on-screen number pad.
    edit = operator.findChild(QPushButton, "edit-kiosk-idle_return_s")
    qtbot.mouseClick(edit, Qt.MouseButton.LeftButton)
    pad = operator.number_pad
    pad.clear()
    for key in "45.5":
        qtbot.mouseClick(pad.keys[key], Qt.MouseButton.LeftButton)
    qtbot.mouseClick(pad.ok, Qt.MouseButton.LeftButton)
    assert operator.findChild(QLineEdit, "setting-kiosk-idle_return_s").text() == "45.5"
    qtbot.mouseClick(operator.findChild(QPushButton, "setting-shot-clean_plates"), Qt.MouseButton.LeftButton)
    qtbot.mouseClick(operator.findChild(QPushButton, "save-settings"), Qt.MouseButton.LeftButton)
    assert "Saved 2 settings" in operator.settings_message.text()
    assert "Restart" in operator.settings_message.text()      # clean_plates applies after a restart
    saved = configuration.load([settings_file])
    assert saved.get("kiosk", "idle_return_s") == 45.5
    assert saved.get("shot", "clean_plates") is False
    assert controller.idle_return_s == 45.5                    # the live one applies at once


def test_a_bad_setting_is_refused_with_its_reason(qtbot, kiosk, settings_file):
    log_in(qtbot, kiosk)
    operator = kiosk.current_screen()
    before = settings_file.read_text(encoding="utf-8")
    operator.findChild(QLineEdit, "setting-shot-width_px").setText("5")
    qtbot.mouseClick(operator.findChild(QPushButton, "save-settings"), Qt.MouseButton.LeftButton)
    assert "Not saved" in operator.settings_message.text() and "below the minimum" in operator.settings_message.text()
    assert settings_file.read_text(encoding="utf-8") == before


def test_changing_the_pin_stores_a_new_salted_hash(qtbot, kiosk, settings_file):
    controller = kiosk.controller
    log_in(qtbot, kiosk)
    press(qtbot, kiosk, "change-pin")
    type_pin(qtbot, kiosk, "13579")
    type_pin(qtbot, kiosk, "13579")
    text = settings_file.read_text(encoding="utf-8")
    assert "13579" not in text
    assert verify_pin("13579", configuration.load([settings_file]).get("kiosk", "operator_pin_hash"))
    press(qtbot, kiosk, "logout")
    assert controller.state is State.ATTRACT
    press(qtbot, kiosk, "staff")
    type_pin(qtbot, kiosk, OPERATOR_PIN)                      # the old PIN no longer opens it
    assert controller.state is State.OPERATOR_LOGIN
    type_pin(qtbot, kiosk, "13579")
    assert controller.state is State.OPERATOR


def test_idle_logs_the_operator_out(qtbot, kiosk):
    log_in(qtbot, kiosk)
    kiosk.controller.idle_timeout()
    assert kiosk.controller.state is State.ATTRACT


def test_only_the_operator_can_quit(qtbot, kiosk):
    controller = kiosk.controller
    with qtbot.assertNotEmitted(controller.quit_requested):
        controller.request_quit()                              # from the attract screen: nothing
    log_in(qtbot, kiosk)
    with qtbot.waitSignal(controller.quit_requested, timeout=1000):
        press(qtbot, kiosk, "quit")


def test_last_shot_page_shows_the_kept_photos_and_alpha_maps(qtbot, kiosk):
    from tests.ui.test_flow import walk_to_focus, wait_for_state

    controller = kiosk.controller
    log_in(qtbot, kiosk)
    press(qtbot, kiosk, "keep-photos")
    assert controller.keep_diagnostics
    press(qtbot, kiosk, "logout")
    walk_to_focus(qtbot, kiosk, look="wide-35")
    press(qtbot, kiosk, "take")
    wait_for_state(qtbot, controller, State.RESULT)
    written = sorted(p.stem for p in controller.last_diagnostics_dir.glob("*.png"))
    assert any(name.endswith("-alpha") for name in written) and any("shot_1" in name for name in written)
    press(qtbot, kiosk, "done")
    log_in(qtbot, kiosk)
    operator = kiosk.current_screen()
    shown = sorted(tile.objectName().removeprefix("diagnostic-")
                   for tile in operator.diagnostics_host.findChildren(QPushButton)
                   if tile.objectName().startswith("diagnostic-"))
    assert shown == written
    assert "Wide and bright" in operator.shot_summary.text()


def test_the_operator_calibrates_the_rig_and_the_result_is_stored_and_used(qtbot, kiosk, station, tmp_path, monkeypatch):
    """The calibration wizard runs the real calibration in a worker on the virtual rig."""
    from app.shoot import calibration_store
    from app.shoot.calibration import rig_fingerprint

    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    window = kiosk
    log_in(qtbot, window)
    assert station.calibration.source == "virtual truth"
    with qtbot.waitSignal(window.controller.calibration_finished, timeout=240_000) as finished:
        assert window.controller.run_calibration()
        assert not window.controller.run_calibration()      # one at a time
    message, ok = finished.args
    assert ok, message
    assert "in use" in message and station.calibration.source != "virtual truth"
    stored = calibration_store.load_calibration(tmp_path / "data" / "bokeh-booth" / "calibration",
                                                fingerprint=rig_fingerprint(station))
    assert stored.calibration.calibration_id == station.calibration.calibration_id
    qtbot.waitUntil(lambda: not window.controller.calibration_running())
