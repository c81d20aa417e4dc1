"""``python -m app doctor``: each check against something real where this machine has it.

- The Tic probe talks to the byte-level Tic emulator (the same ``i2c_rdwr`` the focus drive
  uses), with its fault injection for a missing device, a bus error, transient errors and the
  all-0xFF reads of a master that mishandles clock stretching.
- The bus is opened with the real smbus2 where that can be shown (a path that is no I²C device);
  ``/dev/i2c-*`` is replaced by a glob over a temporary folder.
- The screen check runs the real Qt child process (offscreen platform); a two-screen machine,
  which CI does not have, is the JSON that child prints, given by a stand-in command.
- Camera discovery is the real one for libgphoto2's virtual camera; a machine with a USB camera
  or a Raspberry Pi camera is discovery's documented entry format, given by a stand-in.
- OpenGL and the gallery folder are real (Mesa EGL; a temporary folder).
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import subprocess
import sys

import pytest

from app import config as configuration
from app import doctor
from app.cli.commands import doctor as doctor_command
from app.hardware.clock import VirtualClock
from app.hardware.virtual.tic_emulator import TicEmulator


@pytest.fixture
def defaults():
    return configuration.load([])


@pytest.fixture
def machine(tmp_path):
    """A machine with no devices and no display server, its data folder under tmp_path."""
    (tmp_path / "dev").mkdir()
    return {"data_dir": tmp_path / "data", "i2c_glob": str(tmp_path / "dev" / "i2c-*"),
            "environ": {"HOME": str(tmp_path)}, "find_cameras": lambda: []}


def with_devices(config, **devices):
    return config.with_overrides("devices", **devices)


# ------------------------------------------------------------------------------ report
def test_the_default_virtual_configuration_passes_here(defaults, machine):
    report = doctor.run_doctor(defaults, **machine)
    assert report.ok, report.format()
    names = [check.name for check in report.checks]
    assert names == ["configuration", "camera: gphoto2", "camera: libcamera", "camera: gphoto2-virtual",
                     "I²C bus 1", "Tic at 0x0E", "screens", "monitors (connectors)", "OpenGL (EGL)", "gallery folder", "calibration"]
    assert {c.name for c in report.checks if c.essential} == {"configuration", "OpenGL (EGL)", "gallery folder"}
    assert "not needed by this configuration" in report.format()


def test_the_json_report_has_one_entry_per_check_with_status_and_remedy(defaults, machine):
    data = json.loads(json.dumps(doctor.run_doctor(defaults, **machine).to_json()))
    assert data["ok"] is True
    for entry in data["checks"]:
        assert set(entry) == {"name", "status", "summary", "remedy", "essential", "details"}
        assert entry["status"] in ("ok", "warning", "missing")
        assert entry["summary"]
        assert entry["status"] == "ok" or entry["remedy"], entry


def test_a_missing_essential_device_fails_the_doctor(defaults, machine):
    report = doctor.run_doctor(with_devices(defaults, focus="tic"), **machine)
    assert not report.ok
    assert report.check("I²C bus 1").essential and report.check("I²C bus 1").status == "missing"
    assert "checks the configuration needs failed: I²C bus 1, Tic at 0x0E" in report.format()


def test_run_prints_json_and_exits_0_for_a_configuration_file_that_passes(tmp_path, monkeypatch, capsys):
    config_file = tmp_path / "config.toml"
    config_file.write_text(f'schema_version = 1\n[gallery]\ndirectory = "{tmp_path / "pictures"}"\n')
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "share"))
    parser = argparse.ArgumentParser()
    doctor_command.add_arguments(parser)
    assert doctor_command.run(parser.parse_args(["--config", str(config_file), "--json"])) == 0
    data = json.loads(capsys.readouterr().out)
    configuration_check = next(c for c in data["checks"] if c["name"] == "configuration")
    assert configuration_check["details"]["sources"] == ["defaults", str(config_file)]
    gallery = next(c for c in data["checks"] if c["name"] == "gallery folder")
    assert gallery["details"]["path"] == str(tmp_path / "pictures")


def test_run_exits_1_when_the_configured_focus_controller_is_missing(tmp_path, monkeypatch, capsys):
    config_file = tmp_path / "config.toml"
    config_file.write_text('schema_version = 1\n[devices]\nfocus = "tic"\ni2c_bus = 250\n')
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "share"))
    parser = argparse.ArgumentParser()
    doctor_command.add_arguments(parser)
    assert doctor_command.run(parser.parse_args(["--config", str(config_file)])) == 1
    out = capsys.readouterr().out
    assert "MISSING" in out and "I²C bus 250" in out


# ------------------------------------------------------------------------- the Tic probe
@pytest.fixture
def tic():
    return TicEmulator(VirtualClock())


def test_probe_reads_the_tics_state_through_i2c_rdwr(tic):
    probe = doctor.probe_tic(tic, 14)
    assert probe.answered and probe.looks_like_a_tic and not probe.problem
    # A Tic in I²C mode after power-up: waiting for "exit safe start" (soft error), bit 7 set.
    assert probe.operation_state == 4 and probe.error_status & (1 << 7)
    assert tic.command_log[-1][1] == bytes([0xA1, 0x00])


def test_probe_of_an_address_nobody_answers(tic):
    probe = doctor.probe_tic(tic, 15)
    assert not probe.answered
    assert "nothing acknowledges address 0x0F" in probe.problem and "tic_address" in probe.remedy


def test_probe_retries_transient_errors_only_a_bounded_number_of_times(tic):
    tic.fail_next_transfers(doctor.TRANSIENT_RETRIES, errno.EIO)
    assert doctor.probe_tic(tic, 14).looks_like_a_tic
    assert tic.transfer_count == doctor.TRANSIENT_RETRIES + 1
    tic.fail_next_transfers(doctor.TRANSIENT_RETRIES + 1, errno.EIO)
    probe = doctor.probe_tic(tic, 14)
    assert not probe.answered and "I²C transfer failed" in probe.problem


def test_probe_names_the_clock_stretching_fix_for_all_ff_replies(tic):
    tic.garble_next_reads(1)
    probe = doctor.probe_tic(tic, 14)
    assert "0xFF" in probe.problem and "i2c-gpio" in probe.remedy


def _dev_folder(tmp_path, *numbers):
    folder = tmp_path / "dev"
    folder.mkdir(exist_ok=True)
    for number in numbers:
        (folder / f"i2c-{number}").touch()
    return str(folder / "i2c-*")


def test_a_tic_on_the_configured_bus_is_found(defaults, tmp_path, tic):
    opened = []
    config = with_devices(defaults, focus="tic", i2c_bus=3)

    def open_bus(path):  # the emulator stands where smbus2.SMBus(path) stands
        opened.append(path)
        return tic

    bus, found = doctor.check_i2c_and_tic(config, i2c_glob=_dev_folder(tmp_path, 1, 3, 10), open_i2c_bus=open_bus)
    assert opened == [str(tmp_path / "dev" / "i2c-3")]
    assert bus.status == "ok" and "i2c-1" in bus.summary and "i2c-10" in bus.summary
    assert found.status == "ok" and found.essential
    assert "operation state soft error" in found.summary and "safe start violation" in found.summary


def test_a_tic_with_a_driver_fault_is_a_warning_with_the_fix(defaults, tmp_path, tic):
    tic.set_driver_fault(True)
    _, found = doctor.check_i2c_and_tic(with_devices(defaults, focus="tic", i2c_bus=1),
                                        i2c_glob=_dev_folder(tmp_path, 1), open_i2c_bus=lambda path: tic)
    assert found.status == "warning"
    assert "motor driver error" in found.summary and "current limit" in found.remedy


def test_a_configured_bus_that_does_not_exist_lists_the_buses(defaults, tmp_path):
    bus, found = doctor.check_i2c_and_tic(with_devices(defaults, i2c_bus=1), i2c_glob=_dev_folder(tmp_path, 3))
    assert bus.status == "missing" and "devices.i2c_bus = 1" in bus.summary and "i2c-3" in bus.summary
    assert found.status == "missing" and not found.essential


def test_a_bus_the_user_may_not_open_gets_the_group_fix(defaults, tmp_path):
    def refuse(path):  # what the kernel answers a user outside group i2c (tests run as root here)
        raise PermissionError(errno.EACCES, "Permission denied", path)

    bus, found = doctor.check_i2c_and_tic(defaults, i2c_glob=_dev_folder(tmp_path, 1), open_i2c_bus=refuse)
    assert bus.status == "missing" and "Permission denied" in bus.summary
    assert "usermod -aG i2c" in bus.remedy and "70-bokeh-booth.rules" in bus.remedy
    assert found.status == "missing"


def test_a_path_that_is_not_an_i2c_device_is_refused_by_smbus2(defaults, tmp_path):
    bus, _ = doctor.check_i2c_and_tic(defaults, i2c_glob=_dev_folder(tmp_path, 1))  # the real smbus2.SMBus
    assert bus.status == "missing" and "cannot be opened" in bus.summary


# --------------------------------------------------------------------------------- cameras
def test_libgphoto2s_virtual_camera_is_found_by_the_real_discovery(defaults):
    checks = {c.name: c for c in doctor.check_cameras(with_devices(defaults, camera="gphoto2-virtual"))}
    virtual = checks["camera: gphoto2-virtual"]
    assert virtual.status == "ok" and virtual.essential and "virtual PTP camera" in virtual.summary


DISCOVERED = [  # discovery's entry format (app/hardware/camera/discovery.py) on a station with a DSLR
    {"backend": "gphoto2", "available": True, "model": "Canon EOS 600D", "port": "usb:001,004", "virtual": False},
    {"backend": "libcamera", "available": False,
     "reason": "not available because picamera2 is not installed (No module named 'picamera2')"},
    {"backend": "gphoto2-virtual", "available": True, "model": "libgphoto2 virtual PTP camera"},
]


def test_cameras_found_and_missing_per_backend(defaults):
    checks = {c.name: c for c in doctor.check_cameras(with_devices(defaults, camera="libcamera"),
                                                      find_cameras=lambda: DISCOVERED)}
    assert checks["camera: gphoto2"].status == "ok"
    assert "Canon EOS 600D usb:001,004" in checks["camera: gphoto2"].summary
    libcamera = checks["camera: libcamera"]
    assert libcamera.status == "missing" and libcamera.essential
    assert "picamera2 is not installed" in libcamera.summary and "python3-picamera2" in libcamera.remedy


# --------------------------------------------------------------------------------- screens
def test_no_display_server_is_said_plainly(defaults):
    check = doctor.check_screens(with_devices(defaults, display="qt"), environ={"HOME": "/tmp"})
    assert check.status == "missing" and check.essential and "DISPLAY and WAYLAND_DISPLAY are unset" in check.summary


def test_qts_offscreen_platform_is_not_a_screen(defaults):
    environ = {k: v for k, v in os.environ.items() if not k.startswith("QT_")}
    environ["QT_QPA_PLATFORM"] = "offscreen"
    check = doctor.check_screens(defaults, environ=environ)  # the real child process
    assert check.status == "missing" and "Qt platform offscreen" in check.summary
    assert check.details["platform"] == "offscreen" and len(check.details["screens"]) == 1


def _screen(index, name, x, width, height):
    return {"index": index, "name": name, "x": x, "y": 0, "width": width, "height": height,
            "device_pixel_ratio": 1.0, "physical_width_mm": 154.0, "physical_height_mm": 86.0, "dpi": 160.0,
            "manufacturer": "", "model": ""}


TWO_SCREENS = {"platform": "wayland", "screens": [_screen(0, "DSI-1", 0, 800, 480), _screen(1, "HDMI-A-1", 800, 1920, 1080)]}
# Stands for the Qt child on a station with a touchscreen and the secondary display.
PRINT_TWO_SCREENS = [sys.executable, "-c", f"print({json.dumps(json.dumps(TWO_SCREENS))})"]


def test_the_configured_secondary_screen_is_found(defaults):
    config = with_devices(defaults, display="qt", display_screen="HDMI-A-1")
    check = doctor.check_screens(config, environ={"WAYLAND_DISPLAY": "wayland-0"}, command=PRINT_TWO_SCREENS)
    assert check.status == "ok" and check.essential
    assert "secondary display: screen 1 (HDMI-A-1)" in check.summary and "0: DSI-1 800x480" in check.summary


def test_an_absent_secondary_screen_lists_the_screens(defaults):
    config = with_devices(defaults, display="qt", display_screen="HDMI-A-2")
    check = doctor.check_screens(config, environ={"WAYLAND_DISPLAY": "wayland-0"}, command=PRINT_TWO_SCREENS)
    assert check.status == "missing" and "'HDMI-A-2'" in check.summary and "1: HDMI-A-1 1920x1080" in check.summary
    assert "display_screen" in check.remedy


def _connectors(layer_size=(1280, 1024), refresh=60.0):
    listing = {"platform": "wayland", "screens": [
        {**_screen(0, "HDMI-A-1", 0, 1920, 1080), "refresh_hz": 60.0},
        {**_screen(1, "HDMI-A-2", 1920, *layer_size), "refresh_hz": refresh}]}
    return [sys.executable, "-c", f"print({json.dumps(json.dumps(listing))})"]


@pytest.mark.parametrize(("command", "status", "said"), [
    (_connectors(), "ok", "UI on HDMI-A-1, layer display on HDMI-A-2; connected: HDMI-A-1 1920x1080@60Hz"),
    (_connectors((1920, 1080)), "missing", "runs at 1920x1080, but the layer display is configured as 1280x1024"),
    (_connectors(refresh=0.0), "missing", "reports no refresh rate"),
    (PRINT_TWO_SCREENS, "missing", "devices.layer_output = 'HDMI-A-2' is not connected"),
])
def test_the_monitors_are_checked_by_connector(defaults, command, status, said):
    config = with_devices(defaults, display="qt", display_screen="HDMI-A-2")
    config = config.with_overrides("rig", screen_width_px=1280, screen_height_px=1024)
    screens = doctor.check_screens(config, environ={"WAYLAND_DISPLAY": "wayland-0"}, command=command)
    check = doctor.check_outputs(config, screens)
    assert check.status == status and check.essential, check
    assert said in check.summary, check.summary


def test_a_qt_child_that_cannot_reach_the_display_is_reported(defaults):
    environ = {k: v for k, v in os.environ.items() if not k.startswith("QT_") and k != "WAYLAND_DISPLAY"}
    environ.update(DISPLAY=":4242", QT_QPA_PLATFORM="xcb")  # no X server listens there
    check = doctor.check_screens(defaults, environ=environ)
    assert check.status == "missing" and "could not connect to display :4242" in check.summary


# ------------------------------------------------------------------- OpenGL, storage, calibration
def test_opengl_reports_the_renderer():
    check = doctor.check_opengl()
    assert check.status == "ok" and check.essential
    assert check.details["renderer"] and check.details["version"] in check.summary


def test_the_gallery_folder_is_test_written_and_its_free_space_reported(defaults, tmp_path):
    check = doctor.check_gallery(defaults, tmp_path / "data")
    assert check.status == "ok" and "(will be created)" in check.summary and "GiB free" in check.summary
    assert check.details["path"] == str(tmp_path / "data" / "gallery")
    assert [p.name for p in tmp_path.iterdir()] == []  # the test write left nothing behind
    assert doctor.check_gallery(defaults, tmp_path / "data", min_free_bytes=1 << 62).status == "warning"


def test_a_gallery_path_under_a_file_is_missing(defaults, tmp_path):
    (tmp_path / "taken").write_text("not a folder")
    config = defaults.with_overrides("gallery", directory=str(tmp_path / "taken" / "gallery"))
    check = doctor.check_gallery(config, tmp_path)
    assert check.status == "missing" and "is not a folder" in check.summary


def test_calibration_state(defaults, tmp_path):
    real = with_devices(defaults, camera="gphoto2")
    assert doctor.check_calibration(defaults, tmp_path).status == "ok"  # virtual rig: known exactly
    missing = doctor.check_calibration(real, tmp_path)
    assert missing.status == "warning" and "no calibration found" in missing.summary and "calibrate" in missing.remedy
    (tmp_path / "calibration").mkdir()
    (tmp_path / "calibration" / "rig-1a2b.json").write_text("{}")
    found = doctor.check_calibration(real, tmp_path)
    assert found.status == "ok" and "rig-1a2b.json" in found.summary


# ------------------------------------------------------------------------- command line
def test_the_module_fits_the_command_line_contract(tmp_path, monkeypatch, capsys):
    """``python -m app doctor`` as app/cli runs the module app.cli.commands.COMMANDS names."""
    from app import cli
    from app.cli.commands import COMMANDS

    assert COMMANDS["doctor"] is doctor_command
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "share"))
    config_file = tmp_path / "config.toml"
    config_file.write_text("schema_version = 1\n")
    assert cli.main(["doctor", "--json", "--config", str(config_file)]) == 0
    assert json.loads(capsys.readouterr().out)["ok"] is True


def test_the_bundles_screen_probe_prints_the_screen_listing():
    """``bokeh-booth doctor --list-screens-json``: what the frozen bundle runs as its Qt child."""
    environ = {k: v for k, v in os.environ.items() if not k.startswith("QT_")}
    environ["QT_QPA_PLATFORM"] = "offscreen"
    code = ("import argparse, sys; from app.cli.commands import doctor; p = argparse.ArgumentParser(); "
            "doctor.add_arguments(p); sys.exit(doctor.run(p.parse_args(['--list-screens-json'])))")
    done = subprocess.run([sys.executable, "-c", code], env=environ, capture_output=True, text=True, timeout=60,
                          cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert done.returncode == 0, done.stderr
    listing = json.loads(done.stdout.strip().splitlines()[-1])
    assert listing["platform"] == "offscreen" and listing["screens"][0]["native_width"] > 0
