"""The settings screen's model: generated from the schema, written like a configuration file."""

from __future__ import annotations

import pytest

from app import config as configuration
from app.ui.pin import hash_pin
from app.errors import ConfigError, InvalidParameterError
from app.ui.settings_form import editable_settings, write_overrides


def by_name():
    return {f"{s.section}.{s.key}": s for s in editable_settings()}


def test_only_operator_editable_settings_are_offered():
    names = by_name()
    assert "kiosk.idle_return_s" in names and "rig.sensor_to_screen_mm" in names
    assert "kiosk.operator_pin_hash" not in names
    assert "kiosk.development" not in names
    assert "gallery.directory" not in names


def test_editor_kinds_follow_the_schema_types():
    names = by_name()
    assert names["shot.clean_plates"].editor == "toggle"
    assert names["devices.camera"].editor == "choice"
    assert names["shot.width_px"].editor == "number"
    assert names["devices.display_screen"].editor == "text"


def test_number_text_is_parsed_and_range_checked():
    names = by_name()
    assert names["kiosk.idle_return_s"].parse(" 45 ") == 45.0
    assert names["shot.width_px"].parse("640") == 640
    with pytest.raises(ConfigError, match="above the maximum"):
        names["rig.lens_f_number"].parse("inf")
    with pytest.raises(ConfigError, match="below the minimum"):
        names["kiosk.idle_return_s"].parse("2")
    with pytest.raises(ConfigError, match="whole number"):
        names["shot.width_px"].parse("64.5")


def test_overrides_merge_into_the_file_and_read_back(tmp_path):
    path = tmp_path / "override.toml"
    kept = hash_pin("2468")      # a real hash: the configuration checks its form and parameters
    path.write_text(f'schema_version = 1\n\n[kiosk]\noperator_pin_hash = "{kept}"\n', encoding="utf-8")
    write_overrides({"kiosk": {"idle_return_s": 42.0}, "shot": {"clean_plates": False}}, path)
    text = path.read_text(encoding="utf-8")
    assert f'operator_pin_hash = "{kept}"' in text
    loaded = configuration.load([path])
    assert loaded.get("kiosk", "idle_return_s") == 42.0
    assert loaded.get("shot", "clean_plates") is False


def test_bad_values_write_nothing(tmp_path):
    path = tmp_path / "override.toml"
    original = 'schema_version = 1\n\n[kiosk]\nidle_return_s = 50.0\n'
    path.write_text(original, encoding="utf-8")
    with pytest.raises(ConfigError):
        write_overrides({"kiosk": {"idle_return_s": 1.0}}, path)
    with pytest.raises(InvalidParameterError):
        write_overrides({"kiosk": {"development": True}}, path)
    # d_IS below 4 f: no lens can focus on the screen.
    with pytest.raises(ConfigError, match="impossible rig"):
        write_overrides({"rig": {"sensor_to_screen_mm": 150.0}}, path)
    assert path.read_text(encoding="utf-8") == original
