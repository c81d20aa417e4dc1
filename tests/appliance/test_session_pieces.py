"""The pure parts of the kiosk session: sway's configuration from the settings, the start-up checks
of the outputs, the mount report. The configuration is also run by the real sway in
test_sway_session.py; here each rule is checked against the setting it comes from."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pytest

from app import config as configuration
from app.appliance.outputs import layer_output_problems
from app.appliance.session import describe_mounts, gles2_renderer_usable
from app.appliance.sway import LAYER_WINDOW_TITLE, UI_WINDOW_TITLE, SessionOutputs, sway_config
from app.errors import ConfigError


def settings(**devices):
    text = "schema_version = 1\n[rig]\nscreen_width_px = 1280\nscreen_height_px = 1024\n[devices]\n" + \
        "".join(f'{key} = "{value}"\n' for key, value in devices.items())
    return configuration.Config({**configuration.defaults(), **{
        name: {**configuration.defaults()[name], **items}
        for name, items in configuration.parse(text, "test").items()}})


def test_sway_config_follows_the_settings():
    text = sway_config(SessionOutputs.from_config(settings(ui_output="DP-1", layer_output="HDMI-A-2",
                                                           touch_input="1267:9472:ELAN_Touchscreen")))
    lines = set(text.splitlines())
    assert "workspace ui output DP-1" in lines and "workspace layers output HDMI-A-2" in lines
    assert f'assign [title="^{UI_WINDOW_TITLE}$"] workspace ui' in lines
    assert f'assign [title="^{LAYER_WINDOW_TITLE}$"] workspace layers' in lines
    assert "output HDMI-A-2 scale 1 mode 1280x1024" in lines          # the layer display's size, 1:1
    assert "input 1267:9472:ELAN_Touchscreen map_to_output DP-1" in lines
    assert "input type:touch map_to_output DP-1" in lines
    assert "xwayland disable" in lines and not any(line.startswith("bindsym") for line in lines)


def test_defaults_name_two_hdmi_connectors():
    outputs = SessionOutputs.from_config(settings())
    assert (outputs.ui, outputs.layers, outputs.touch) == ("HDMI-A-1", "HDMI-A-2", "type:touch")
    assert sway_config(outputs).count("map_to_output HDMI-A-1") == 3     # touch, tablet, pointer: no duplicate


def test_one_monitor_for_both_is_refused():
    with pytest.raises(ConfigError, match="need a monitor each"):
        sway_config(SessionOutputs.from_config(settings(ui_output="HDMI-A-1", layer_output="HDMI-A-1")))


@pytest.mark.parametrize("value", ["HDMI A", 'HDMI"1', "DP-1\nexec sh", ""])
def test_a_connector_name_that_would_break_the_sway_configuration_is_refused(value):
    with pytest.raises(ConfigError, match="layer_output"):
        configuration.parse("schema_version = 1\n[devices]\nlayer_output = " + json.dumps(value) + "\n", "test")


@dataclass
class Screen:
    name: str
    native_width: int
    native_height: int
    device_pixel_ratio: float = 1.0
    refresh_hz: float = 60.0


GOOD = [Screen("HDMI-A-1", 1920, 1080), Screen("HDMI-A-2", 1280, 1024)]


def problems(screens, window_size=(1280, 1024)):
    return layer_output_problems(screens, layer_output="HDMI-A-2", ui_output="HDMI-A-1", layer_size=(1280, 1024),
                                 window_size=window_size)


def test_outputs_as_configured_pass():
    assert problems(GOOD) == []


@pytest.mark.parametrize(("screens", "window", "expected"), [
    ([GOOD[0]], None, "is not connected"),
    ([GOOD[0], Screen("HDMI-A-2", 1280, 1024, device_pixel_ratio=2.0)], (1280, 1024), "scaled 2"),
    ([GOOD[0], Screen("HDMI-A-2", 1920, 1080)], (1920, 1080), "runs at 1920x1080"),
    (GOOD, (1280, 1000), "framebuffer is 1280x1000"),
    ([GOOD[0], Screen("HDMI-A-2", 1280, 1024, refresh_hz=0.0)], (1280, 1024), "no refresh rate"),
])
def test_each_layer_output_fault_blocks_shooting(screens, window, expected):
    found = problems(screens, window)
    assert any(expected in str(p) and p.blocking for p in found), found


def test_a_missing_ui_monitor_is_reported_but_does_not_block():
    found = problems([GOOD[1]])
    assert [p.blocking for p in found] == [False] and "ui_output" in str(found[0])


def test_the_mount_report_reads_mountinfo(tmp_path):
    mountinfo = tmp_path / "mountinfo"
    mountinfo.write_text(
        "22 1 254:2 / / ro,noatime shared:1 - ext4 /dev/vda2 ro,errors=remount-ro\n"
        "30 22 254:3 / /var/lib/bokeh-booth rw,nosuid,nodev,noexec,noatime shared:12 - ext4 /dev/vda3 rw\n"
        "31 30 254:3 /journal /var/log/journal rw,nosuid shared:12 - ext4 /dev/vda3 rw\n")
    assert describe_mounts(mountinfo) == "/ ro (ext4), /var/lib/bokeh-booth rw (ext4)"
    assert describe_mounts(Path("/proc/self/mountinfo")).startswith("/ ")


def test_the_gles2_renderer_needs_a_render_node_and_a_virtio_gpu_with_3d(tmp_path):
    dri, sysfs = tmp_path / "dri", tmp_path / "sys"
    dri.mkdir()
    (dri / "card0").touch()
    assert not gles2_renderer_usable(dri, sysfs)                 # KMS only: kms_swrast
    (dri / "renderD128").touch()
    (sysfs / "renderD128" / "device").mkdir(parents=True)
    (sysfs / "renderD128" / "device" / "driver").symlink_to("../../bus/pci/drivers/i915")
    assert gles2_renderer_usable(dri, sysfs)                     # a real GPU's render node
    (sysfs / "renderD128" / "device" / "driver").unlink()
    (sysfs / "renderD128" / "device" / "driver").symlink_to("../../bus/virtio/drivers/virtio_gpu")
    # A virtio-gpu whose 3D features cannot be read (here: not a DRM device) counts as none.
    assert not gles2_renderer_usable(dri, sysfs)
    assert gles2_renderer_usable(tmp_path / "no-dri", sysfs)     # headless: the caller decides
