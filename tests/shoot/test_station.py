"""Opening the station from the configuration: one place chooses every backend."""

import pytest

from app import config as configuration
from app.errors import CameraError, ConfigError


def config_with(tmp_path, **devices):
    lines = ["schema_version = 1", "[devices]"] + [f'{key} = "{value}"' for key, value in devices.items()]
    path = tmp_path / "config.toml"
    path.write_text("\n".join(lines) + "\n")
    return configuration.load([path])


def test_all_virtual_opens_the_virtual_rig(tmp_path):
    from app.shoot.station import open_station

    with open_station(config_with(tmp_path)) as station:
        assert station.kind.startswith("virtual") and station.camera.name == "virtual camera"
        assert station.describe()["calibration"]["source"] == "virtual truth"


def test_gphoto2_virtual_camera_on_the_virtual_rig(tmp_path):
    from app.shoot.station import open_station

    with open_station(config_with(tmp_path, camera="gphoto2-virtual")) as station:
        assert station.camera.name == "virtual rig through libgphoto2"


def test_mixing_virtual_and_real_parts_is_refused(tmp_path):
    from app.shoot.station import open_station

    with pytest.raises(ConfigError, match="only work together"):
        open_station(config_with(tmp_path, camera="gphoto2"))


def test_real_camera_missing_is_a_clear_camera_error(tmp_path, monkeypatch):
    """libgphoto2 (real) finds no camera on this machine: the error says so and what was found."""
    from app.shoot.station import open_station

    monkeypatch.delenv("VCAMERADIR", raising=False)
    with pytest.raises(CameraError, match="could not open the gphoto2 camera"):
        open_station(config_with(tmp_path, camera="gphoto2", focus="tic", display="qt"))


@pytest.fixture
def gphoto2_camera_on_usb(tmp_path, monkeypatch):
    """libgphoto2's virtual PTP camera stands for a camera on USB: the real gphoto2 backend opens
    it through the process environment, as on the appliance."""
    from app.hardware.camera.gphoto2_virtual import GphotoVirtualCameraFeed

    with GphotoVirtualCameraFeed(tmp_path / "camera", frame_shape=(96, 128)) as feed:
        monkeypatch.setenv("IOLIBS", feed.environment()["IOLIBS"])
        monkeypatch.setenv("VCAMERADIR", str(feed.camera_folder))
        yield feed


@pytest.fixture
def closed_devices(monkeypatch):
    """Records each real device's close() (then runs it) in the order the station closes them."""
    from app.hardware.camera.gphoto2_backend import GphotoCamera
    from app.hardware.focus.tic import TicFocusDrive

    closed: list[str] = []
    for cls, name in ((GphotoCamera, "camera"), (TicFocusDrive, "focus")):
        def close(self, _original=cls.close, _name=name):
            closed.append(_name)
            return _original(self)
        monkeypatch.setattr(cls, "close", close)
    return closed


def hardware_config(tmp_path, **devices):
    return config_with(tmp_path, camera="gphoto2", focus="tic", display="qt", **devices)


def test_a_focus_bus_that_is_not_there_closes_the_camera_already_opened(tmp_path, gphoto2_camera_on_usb,
                                                                         closed_devices):
    from app.errors import FocusError
    from app.shoot.station import open_station

    config = hardware_config(tmp_path).with_overrides("devices", i2c_bus=217)
    with pytest.raises(FocusError, match="/dev/i2c-217"):
        open_station(config)
    assert closed_devices == ["camera"]


def test_a_display_that_cannot_open_closes_focus_then_camera(tmp_path, gphoto2_camera_on_usb, closed_devices,
                                                              monkeypatch, qapp):
    """Camera and Tic open (the Tic emulator is the I²C peer of /dev/i2c-N: smbus2.SMBus(N) gives
    it); the Qt display refuses to open off the GUI thread (the station is opened from a worker
    thread here, whatever Qt platform the suite runs on): the two opened devices are closed, last
    opened first, and the display's error is the one raised."""
    import threading

    import smbus2

    from app.errors import DisplayError
    from app.hardware.clock import VirtualClock
    from app.hardware.virtual.tic_emulator import TicEmulator
    from app.shoot.station import open_station

    buses = []

    def emulated_bus(number):
        tic = TicEmulator(VirtualClock())
        tic.close = lambda: buses.append(("closed", number))        # what SMBus.close does for the drive
        buses.append(("opened", number))
        return tic

    monkeypatch.setattr(smbus2, "SMBus", emulated_bus)
    config = hardware_config(tmp_path).with_overrides("devices", i2c_bus=3)
    raised = []

    def open_off_the_gui_thread():
        try:
            open_station(config)
        except BaseException as e:  # handed to the test thread
            raised.append(e)

    worker = threading.Thread(target=open_off_the_gui_thread)
    worker.start()
    worker.join(60)
    assert len(raised) == 1 and isinstance(raised[0], DisplayError), raised
    assert "GUI thread" in str(raised[0])
    assert closed_devices == ["focus", "camera"]
    assert buses == [("opened", 3), ("closed", 3)]
