"""Issue 11, class 7: configured directories are absolute or relative to the data directory and
never a system folder; a world-writable settings file is refused; ``schema_version`` is a strict
integer (the last also in tests/hostile/settings_corpus.py)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from app import config as configuration
from app.errors import ConfigError
from tests.hostile.harness import assert_refused, run_app


def _file(tmp_path: Path, body: str, name: str = "config.toml") -> Path:
    path = tmp_path / name
    path.write_text(f"schema_version = 1\n{body}\n")
    return path


@pytest.mark.parametrize("directory, words", [
    ("../../../../etc", "may not use '..'"),
    ("pictures/../../etc", "may not use '..'"),
    ("~/gallery", "may not use '..' or '~'"),
    ("/", "is a system folder"),
    ("/etc", "inside the system folder /etc"),
    ("/etc/bokeh-booth/gallery", "inside the system folder /etc"),
    ("/usr/share/pictures", "inside the system folder /usr"),
    ("/var/tmp/gallery", "inside the system folder /var"),
    ("/proc/self", "inside the system folder /proc"),
    ("/home", "is a system folder"),
    ("/tmp", "is a system folder"),
    ("/tmp/../etc", "inside the system folder /etc"),
])
def test_a_gallery_directory_that_is_a_system_folder_is_refused(tmp_path, directory, words):
    path = _file(tmp_path, f'[gallery]\ndirectory = "{directory}"')
    with pytest.raises(ConfigError, match=words.replace("(", r"\(").replace(")", r"\)")):
        configuration.load([path])


@pytest.mark.parametrize("directory, expected", [
    ("", "DATA/gallery"),
    ("pictures", "DATA/pictures"),                      # relative: to the data directory, not the cwd
    ("/var/lib/bokeh-booth/gallery", "/var/lib/bokeh-booth/gallery"),
    ("/media/usb/gallery", "/media/usb/gallery"),
])
def test_allowed_gallery_directories_and_where_they_are(tmp_path, directory, expected):
    config = configuration.load([_file(tmp_path, f'[gallery]\ndirectory = "{directory}"')])
    data = tmp_path / "data"
    assert configuration.gallery_directory(config, data) == Path(expected.replace("DATA", str(data)))


def test_a_world_writable_settings_file_is_refused_and_a_group_writable_one_warned(tmp_path, caplog):
    path = _file(tmp_path, "[kiosk]\nidle_return_s = 40.0")
    os.chmod(path, 0o666)
    with pytest.raises(ConfigError, match="refused: the file is world-writable"):
        configuration.load([path])
    os.chmod(path, 0o664)
    assert configuration.load([path]).get("kiosk", "idle_return_s") == 40.0
    assert "group-writable" in caplog.text


def test_a_world_writable_operator_file_is_set_aside_by_the_kiosk(tmp_path, monkeypatch):
    overrides = tmp_path / "xdg" / "bokeh-booth" / "config.toml"
    overrides.parent.mkdir(parents=True)
    overrides.write_text("schema_version = 1\n[kiosk]\nidle_return_s = 40.0\n")
    os.chmod(overrides, 0o666)
    monkeypatch.delenv(configuration.ENV_CONFIG, raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))
    monkeypatch.setattr(configuration, "SYSTEM_CONFIG", tmp_path / "no-system.toml")
    monkeypatch.setattr(configuration, "APPLIANCE_OVERRIDES", tmp_path / "no-appliance" / "config.toml")
    config = configuration.load(set_aside_broken_overrides=True)
    assert "world-writable" in config.problems[0] and not overrides.exists()
    assert config.get("kiosk", "idle_return_s") == configuration.SCHEMA["kiosk"]["idle_return_s"].default


def test_doctor_refuses_a_system_folder_as_gallery(tmp_path):
    path = _file(tmp_path, '[gallery]\ndirectory = "../../../../etc"')
    outcome = run_app(["doctor", "--config", str(path)], tmp_path=tmp_path, bound_s=30)
    assert_refused(outcome, code=2, names="may not use '..'", bound_s=30, bound_bytes=1 << 30)
