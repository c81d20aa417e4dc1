"""The kiosk's attract state is the station's idle time: it rebuilds the stored clean plates there
(issue 13), on the virtual rig, through the real controller and its worker thread."""

import app.ui.controller as controller_module


def test_the_attract_state_builds_the_plate_grid_and_a_shot_then_uses_it(qtbot, kiosk, station, monkeypatch):
    from app.shoot.session import ShotRequest

    controller = kiosk.controller
    assert station.plates.grid is None                     # a fresh station
    monkeypatch.setattr(controller_module, "PLATE_REFRESH_DELAY_S", 0.05)
    controller.start_visit()
    controller.go_home()                                   # back in the attract loop: idle
    qtbot.waitUntil(lambda: controller.last_plates_outcome != "", timeout=120_000)
    assert controller.last_plates_outcome.startswith("refreshed: no clean plates"), controller.last_plates_outcome
    backgrounds = ShotRequest(scene=None).background_colours()
    assert station.plates.usable_grid(station, backgrounds) == (station.plates.grid, None)
    # Nothing to do the next time the kiosk is idle.
    assert station.plates.needs_refresh(station, backgrounds) is None
