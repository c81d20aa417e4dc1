"""Fixtures of the shot tests: the bundled room-spheres scene and a small ideal virtual station
(the end-to-end shots' small rig, tests/shoot/test_session.py). A module that needs another
scene or station defines its own fixture of the same name."""

import pytest

from app.render.scene import load_scene
from app.shoot.station import open_virtual_station
from tests.shoot.test_session import SENSOR, SMALL_RIG


@pytest.fixture(scope="module")
def scene():
    return load_scene("room-spheres")


@pytest.fixture
def station():
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as s:
        yield s
