"""The composition root: the configuration turned into the objects the product runs with.

Every reader of a setting that becomes an object goes through here (the kiosk, the commands, the
doctor), so two readers of one setting cannot disagree: the output format, a shot request's
defaults (backgrounds, clean plates), the station, the gallery and its budget.

Units: the configuration's ``gallery.budget_mb`` is in megabytes as its documentation says, SI
megabytes of 10⁶ bytes (disk sizes are sold and reported by ``df -H`` that way).
"""

from __future__ import annotations

from pathlib import Path

from app.config import Config, data_directory, gallery_directory
from app.optics.lens import OutputFormat

BYTES_PER_MB = 1_000_000


def output_format(config: Config) -> OutputFormat:
    """The picture the configuration asks for (``[shot]`` size, COC step and dissolve width)."""
    return OutputFormat(width_px=config.get("shot", "width_px"), height_px=config.get("shot", "height_px"),
                        sigma_px=config.get("shot", "sigma_px"), ldot=config.get("shot", "ldot"))


def shot_backgrounds(config: Config) -> tuple[str, str]:
    """The two matting backgrounds' names (``[shot]`` background_1, background_2)."""
    return config.get("shot", "background_1"), config.get("shot", "background_2")


def shot_request(config: Config, *, scene, lens=None, output: OutputFormat | None = None,
                 backgrounds: tuple[str, str] | None = None, clean_plates: bool | None = None, **options):
    """A :class:`app.shoot.session.ShotRequest` with the configuration's defaults for whatever the
    caller leaves out (``None``): output format, backgrounds, clean plates, the plates' reuse, the fidelity and performance options."""
    from app.shoot.session import ShotRequest

    options.setdefault("fidelity", fidelity_options(config))
    options.setdefault("performance", performance_options(config))
    options.setdefault("reuse_plates", config.get("shot", "reuse_plates"))
    options.setdefault("check_plates_in_layer", config.get("shot", "plate_check_in_layer"))
    return ShotRequest(scene=scene, lens=lens, output=output_format(config) if output is None else output,
                       backgrounds=shot_backgrounds(config) if backgrounds is None else tuple(backgrounds),
                       clean_plates=config.get("shot", "clean_plates") if clean_plates is None else clean_plates,
                       **options)


def fidelity_options(config: Config):
    """The ``[fidelity]`` section as :class:`app.shoot.fidelity.FidelityOptions` (issue 12's measures)."""
    from app.shoot.fidelity import FidelityOptions

    return FidelityOptions.from_config(config)


def performance_options(config: Config):
    """The ``[performance]`` section as :class:`app.shoot.performance.PerformanceOptions` (issue 13)."""
    from app.shoot.performance import PerformanceOptions

    return PerformanceOptions.from_config(config)


def gallery_budget_bytes(config: Config) -> int:
    """The disk space the gallery may use, in bytes (``gallery.budget_mb`` × 10⁶)."""
    return int(config.get("gallery", "budget_mb") * BYTES_PER_MB)


def open_gallery(config: Config, data_dir: Path | None = None):
    """The gallery store where the configuration puts it, with its budget."""
    from app.gallery.store import GalleryStore

    data = data_directory() if data_dir is None else Path(data_dir)
    return GalleryStore(gallery_directory(config, data), budget_bytes=gallery_budget_bytes(config))


def open_counters(data_dir: Path | None = None):
    """The exhibit's per-day counters (:mod:`app.stats.counters`) in ``<data>/stats/``."""
    from app.stats.counters import FILE_NAME, DailyCounters

    data = data_directory() if data_dir is None else Path(data_dir)
    return DailyCounters(data / "stats" / FILE_NAME)


def open_station(config: Config, **options):
    """The station the configuration names (:func:`app.shoot.station.open_station`)."""
    from app.shoot.station import open_station as open_configured_station

    return open_configured_station(config, **options)


def open_virtual_station(preset: str = "ideal", **options):
    """A station on a standard virtual rig (:func:`app.shoot.station.open_virtual_station`)."""
    from app.shoot.station import open_virtual_station as open_simulated_station

    return open_simulated_station(preset, **options)


__all__ = ["output_format", "shot_backgrounds", "shot_request", "gallery_budget_bytes", "open_gallery",
           "open_counters", "open_station", "open_virtual_station", "BYTES_PER_MB"]
