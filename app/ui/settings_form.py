"""The operator's settings, generated from :data:`app.config.SCHEMA` (the schema is data).

No Qt here: the settings screen builds one editor per :class:`EditableSetting` and hands the
edited values to :func:`write_overrides`, which validates them exactly as a configuration file
is validated and writes the operator's override file atomically (merged with what it already
holds, so settings the screen does not show survive).

Which file: ``$BOKEH_BOOTH_CONFIG`` when set (development and tests run on that one file),
otherwise :func:`app.config.default_override_path` (``/var/lib/bokeh-booth/config.toml`` on the
appliance).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app import config as configuration
from app.config import SCHEMA, Setting
from app.errors import ConfigError, InvalidParameterError
from app.io.atomic import write_text_atomic

#: Settings that take effect without restarting the kiosk (the rest: at the next start).
LIVE_SETTINGS = frozenset({("kiosk", "idle_return_s")})


@dataclass(frozen=True)
class EditableSetting:
    section: str
    setting: Setting

    @property
    def key(self) -> str:
        return self.setting.key

    @property
    def editor(self) -> str:
        """Which editor fits: ``"toggle"``, ``"choice"``, ``"number"`` or ``"text"``."""
        if self.setting.type is bool:
            return "toggle"
        if self.setting.choices is not None:
            return "choice"
        if self.setting.type in (int, float):
            return "number"
        return "text"

    @property
    def live(self) -> bool:
        return (self.section, self.key) in LIVE_SETTINGS

    def format(self, value: Any) -> str:
        if isinstance(value, float):
            return "inf" if math.isinf(value) else f"{value:g}"
        return str(value)

    def range_text(self) -> str:
        s = self.setting
        if s.minimum is not None and s.maximum is not None:
            return f"{s.minimum:g} to {s.maximum:g}"
        if s.minimum is not None:
            return f"at least {s.minimum:g}"
        if s.maximum is not None:
            return f"at most {s.maximum:g}"
        return ""

    def parse(self, text: str) -> Any:
        """The value typed as ``text`` (number editors), checked against the schema."""
        where = "settings screen"
        kind = self.setting.type
        raw: Any = text.strip()
        if kind is int:
            try:
                raw = int(raw)
            except ValueError:
                raise ConfigError(f"{where}: {self.section}.{self.key} must be a whole number, got {text!r}") from None
        elif kind is float:
            if raw.lower() not in ("inf", "infinity"):
                try:
                    raw = float(raw)
                except ValueError:
                    raise ConfigError(f"{where}: {self.section}.{self.key} must be a number, got {text!r}") from None
        return self.setting.check(raw, where)


def editable_settings() -> list[EditableSetting]:
    """Every operator-editable setting, in schema order."""
    return [EditableSetting(section, setting)
            for section, items in SCHEMA.items() for setting in items.values() if setting.operator_editable]


def override_path() -> Path:
    env = os.environ.get(configuration.ENV_CONFIG)
    return Path(env) if env else configuration.default_override_path()


def write_overrides(changes: dict[str, dict[str, Any]], path: Path | None = None, *,
                    allow_locked: bool = False) -> Path:
    """Merge ``changes`` ({section: {key: value}}) into the override file and write it atomically.

    Every value is checked against the schema; a setting that is not operator-editable is refused
    unless ``allow_locked`` (the PIN flow stores its hash that way). The merged ``[rig]`` must
    still describe a possible rig. Returns the path written. Nothing is written on any error.
    """
    path = Path(path) if path is not None else override_path()
    existing: dict[str, dict[str, Any]] = {}
    if path.is_file():
        try:
            existing = configuration.parse(path.read_text(encoding="utf-8"), str(path))
        except (OSError, UnicodeDecodeError) as e:
            raise ConfigError(f"{path}: cannot be read: {e}") from e
    merged = {name: dict(items) for name, items in existing.items()}
    for section, items in changes.items():
        if section not in SCHEMA:
            raise ConfigError(f"unknown section [{section}]")
        for key, value in items.items():
            setting = SCHEMA[section].get(key)
            if setting is None:
                raise ConfigError(f"unknown setting {section}.{key}")
            if not setting.operator_editable and not allow_locked:
                raise InvalidParameterError(f"{section}.{key} cannot be changed from the settings screen")
            merged.setdefault(section, {})[key] = setting.check(value, "settings screen")
    rig_values = {**configuration.defaults()["rig"]}
    if not os.environ.get(configuration.ENV_CONFIG) and configuration.SYSTEM_CONFIG.is_file():
        system = configuration.parse(configuration.SYSTEM_CONFIG.read_text(encoding="utf-8"),
                                     str(configuration.SYSTEM_CONFIG))
        rig_values.update(system.get("rig", {}))
    rig_values.update(merged.get("rig", {}))
    try:
        configuration.Rig(**rig_values)
    except InvalidParameterError as e:
        raise ConfigError(f"these rig settings describe an impossible rig: {e}") from e
    text = configuration.to_toml(merged)
    configuration.parse(text, str(path))  # what is written must read back
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"cannot create the folder of {path}: {e}") from e
    write_text_atomic(path, text, mode=0o600)
    return path
