"""A station does one thing at a time: a second shot is refused with StationBusyError, which its
callers can still catch as the InvalidParameterError it used to be."""

from __future__ import annotations

import pytest

from app.errors import InvalidParameterError, StationBusyError
from app.shoot.session import ShotRequest, ShotSession
from app.shoot.station import open_virtual_station


def test_a_busy_station_refuses_a_second_shot_and_stays_usable():
    with open_virtual_station("ideal", sensor_px=(300, 200)) as station:
        assert station.lock.acquire(blocking=False)        # stands for a shot in progress
        try:
            with pytest.raises(StationBusyError, match="already running") as caught:
                ShotSession(station, ShotRequest(scene="room-spheres")).run()
            assert isinstance(caught.value, InvalidParameterError)
            assert "busy" in caught.value.visitor_message
        finally:
            station.lock.release()
        assert station.lock.acquire(blocking=False)        # the refusal took nothing
        station.lock.release()
