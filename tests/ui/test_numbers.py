"""The museum's numbers after a scripted day of visits on the virtual rig, and their CSV on a stick.

The test keeps its own tally of what it did (visits, pictures by scene and look, a cancel, a
camera failure, an export, the time on the failure screen by the wall clock) and compares the
counters, the file a restarted kiosk reads, the operator's page and the CSV written to the
(folder-backed) stick, read back with the csv module, against that tally.
"""

from __future__ import annotations

import csv
import datetime
import io
import time

import pytest

from app.stats.counters import DailyCounters
from app.ui.controller import State
from tests.ui.conftest import SHOT_TIMEOUT_MS
from tests.ui.test_flow import press, wait_for_state, walk_to_focus
from tests.ui.test_operator import log_in


def test_a_scripted_day_is_counted_shown_and_exported(qtbot, kiosk, store, stick, station, tmp_path):
    controller = kiosk.controller
    tally = {"sessions": 0, "pictures": {}, "cancelled": 0, "failed": {}, "exports": 0, "exported": 0}

    def picture(scene, look):
        walk_to_focus(qtbot, kiosk, scene=scene, look=look)
        tally["sessions"] += 1
        press(qtbot, kiosk, "take")
        wait_for_state(qtbot, controller, State.RESULT)
        key = f"{scene}/{look}"
        tally["pictures"][key] = tally["pictures"].get(key, 0) + 1

    # Visit 1: a picture, copied to the stick.
    picture("room-spheres", "portrait")
    stick.mkdir()
    controller.refresh_sticks()
    result = kiosk.current_screen()
    qtbot.waitUntil(lambda: result.export.isVisible(), timeout=5_000)
    press(qtbot, kiosk, "export")
    qtbot.waitUntil(lambda: "remove the stick" in result.export_text.text(), timeout=10_000)
    tally["exports"] += 1
    tally["exported"] += 1
    press(qtbot, kiosk, "done")

    # Visit 2: a cancelled shot, then a picture with another scene and look, then another one.
    walk_to_focus(qtbot, kiosk, scene="fence", look="classic-50")
    tally["sessions"] += 1
    press(qtbot, kiosk, "take")
    qtbot.waitUntil(lambda: controller.last_progress is not None, timeout=20_000)
    press(qtbot, kiosk, "cancel")
    wait_for_state(qtbot, controller, State.FOCUS)
    qtbot.waitUntil(lambda: not controller.shot_running, timeout=SHOT_TIMEOUT_MS)
    tally["cancelled"] += 1
    press(qtbot, kiosk, "take")
    wait_for_state(qtbot, controller, State.RESULT)
    tally["pictures"]["fence/classic-50"] = 1
    press(qtbot, kiosk, "new-picture")
    press(qtbot, kiosk, "scene-fence")
    press(qtbot, kiosk, "look-classic-50")
    qtbot.waitUntil(lambda: controller.can_take_picture, timeout=20_000)
    press(qtbot, kiosk, "take")
    wait_for_state(qtbot, controller, State.RESULT)
    tally["pictures"]["fence/classic-50"] += 1
    controller.go_home()

    # Visit 3: the camera fails mid-shot; the visitor reads the failure screen, then taps OK.
    station.camera.fail_at_capture = station.camera.captures + 2
    walk_to_focus(qtbot, kiosk, look="wide-35")
    tally["sessions"] += 1
    press(qtbot, kiosk, "take")
    wait_for_state(qtbot, controller, State.FAILSAFE)
    entered = time.time()
    tally["failed"]["CameraError"] = 1
    qtbot.wait(700)
    qtbot.waitUntil(lambda: not controller.shot_running, timeout=10_000)
    left_before = time.time()
    press(qtbot, kiosk, "failsafe-ok")
    left_after = time.time()

    # Visit 4: someone only looks at the gallery.
    press(qtbot, kiosk, "attract-gallery")
    tally["sessions"] += 1
    press(qtbot, kiosk, "gallery-done")

    today = controller.counters.last_days(1)[0]
    assert today.day == datetime.date.today()
    assert today.sessions == tally["sessions"] == 4
    assert today.pictures == tally["pictures"] and today.pictures_total == len(store.entries()) == 3
    assert today.cancelled == tally["cancelled"] and today.failed == tally["failed"]
    assert (today.exports, today.exported_pictures) == (tally["exports"], tally["exported"])
    assert today.waits == 3 and 0 < today.average_wait_s < 60
    # On the failure screen from when the test saw it until OK (the screen was entered just before).
    assert left_before - entered - 0.5 <= today.failsafe_s <= left_after - entered + 0.5
    # The same numbers in the file a restarted kiosk reads.
    assert DailyCounters(controller.counters.path).last_days(1)[0].to_json() == today.to_json()

    # The operator's page: 30 days, today's bars, the totals; then the CSV on the stick.
    log_in(qtbot, kiosk)
    operator = kiosk.current_screen()
    operator.tabs.setCurrentWidget(operator.stats)
    panel = operator.stats
    days = panel.chart.days
    assert len(days) == 30 and days[-1].to_json() == today.to_json() and all(d.sessions == 0 for d in days[:-1])
    heights = panel.chart.bar_heights(100.0)
    assert heights[-1] == (pytest.approx(100.0), pytest.approx(75.0))   # 4 sessions, 3 pictures
    assert "4 sessions, 3 pictures, 1 cancelled, 1 failed, 1 exports (1 pictures)" in panel.summary.text()
    assert "CameraError 1" in panel.summary.text()
    press(qtbot, kiosk, "stats-export")
    qtbot.waitUntil(lambda: "Written:" in panel.message.text() or "Not written" in panel.message.text(),
                    timeout=10_000)
    assert "Written:" in panel.message.text(), panel.message.text()
    files = sorted((stick / "BokehBooth").glob("*.csv"))
    assert [f.name for f in files] == [panel.csv_name()]
    rows = list(csv.DictReader(io.StringIO(files[0].read_text(encoding="utf-8"))))
    assert len(rows) == 30 and rows[-1]["date"] == datetime.date.today().isoformat()
    last = rows[-1]
    assert int(last["sessions"]) == tally["sessions"] and int(last["pictures"]) == 3
    assert int(last["pictures room-spheres/portrait"]) == 1 and int(last["pictures fence/classic-50"]) == 2
    assert int(last["cancelled"]) == 1 and int(last["failed"]) == 1 and int(last["failed CameraError"]) == 1
    assert (int(last["exports"]), int(last["exported_pictures"])) == (1, 1)
    assert float(last["average_wait_s"]) == pytest.approx(today.average_wait_s, abs=0.05)
    assert float(last["failsafe_s"]) == pytest.approx(today.failsafe_s, abs=0.05)
    assert all(int(r["sessions"]) == 0 and r["average_wait_s"] == "" for r in rows[:-1])
    assert store.entries()[0].id not in files[0].read_text()             # nothing about a picture
