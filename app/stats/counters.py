"""Per-day counters of the exhibit, kept on the data partition for the people who run it.

What is counted, per local calendar day (the museum's day):

- ``sessions``: visits started (a touch on the attract screen that leads to the scene screen);
- ``pictures``: finished pictures, by ``"<scene>/<look>"`` (the ids of the scene and the look);
- ``cancelled``: shots a visitor cancelled;
- ``failed``: shots that failed, by error kind (the exception's class name, e.g. ``CameraError``);
- ``exports``, ``exported_pictures``: USB exports that finished, and the pictures they copied;
- ``wait_s_total`` and ``waits``: the visitors' wait for their pictures, from "take the picture"
  to the finished picture, summed in seconds, and how many waits the sum holds (the average is
  their ratio, so days and months add up exactly);
- ``failsafe_s``: seconds the kiosk spent on its failure screen.

Nothing personal and no picture is in these numbers: no time of day, no picture id, no text a
visitor typed; scene and look ids and error class names only.

The file is JSON, ``{"schema_version": 1, "days": {"YYYY-MM-DD": {...counters...}}}``, written
atomically (:func:`app.io.atomic.write_json_atomic`) after every change. Its size is bounded:
at most :data:`KEEP_DAYS` days are kept (the oldest go first), each breakdown holds at most
:data:`MAX_KEYS` keys (further ones are counted under ``"other"``), and keys are at most
:data:`MAX_KEY_LENGTH` characters. A file that cannot be read (damaged, wrong version) does not
stop the exhibit: it is renamed ``<name>.broken-<UTC time>``, logged, and counting starts afresh.
"""

from __future__ import annotations

import csv
import datetime
import io
import json
import logging
import math
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from app.errors import StorageError

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
KEEP_DAYS = 400
MAX_KEYS = 50
MAX_KEY_LENGTH = 64
OTHER = "other"
FILE_NAME = "counters.json"

_KEY_CHARACTERS = re.compile(r"[^A-Za-z0-9._/+-]+")
_DAY_PATTERN = re.compile(r"^\d{4}-\d{2}-\d{2}$")


def _clean_key(key: str) -> str:
    """A breakdown key: ASCII letters, digits and ``._/+-`` only, bounded in length."""
    text = _KEY_CHARACTERS.sub("-", str(key)).strip("-") or "unknown"
    return text[:MAX_KEY_LENGTH]


def _bump(counts: dict[str, int], key: str, by: int = 1) -> None:
    key = _clean_key(key)
    if key not in counts and len(counts) >= MAX_KEYS - (0 if OTHER in counts else 1):
        key = OTHER         # one key is kept for "other", so a breakdown never exceeds MAX_KEYS
    counts[key] = counts.get(key, 0) + by


@dataclass
class DayCounts:
    """The counters of one day (see the module docstring for each field)."""

    day: datetime.date
    sessions: int = 0
    pictures: dict[str, int] = field(default_factory=dict)
    cancelled: int = 0
    failed: dict[str, int] = field(default_factory=dict)
    exports: int = 0
    exported_pictures: int = 0
    wait_s_total: float = 0.0
    waits: int = 0
    failsafe_s: float = 0.0

    @property
    def pictures_total(self) -> int:
        return sum(self.pictures.values())

    @property
    def failed_total(self) -> int:
        return sum(self.failed.values())

    @property
    def average_wait_s(self) -> float | None:
        return self.wait_s_total / self.waits if self.waits else None

    def to_json(self) -> dict:
        return {"sessions": self.sessions, "pictures": dict(sorted(self.pictures.items())),
                "cancelled": self.cancelled, "failed": dict(sorted(self.failed.items())),
                "exports": self.exports, "exported_pictures": self.exported_pictures,
                "wait_s_total": round(self.wait_s_total, 3), "waits": self.waits,
                "failsafe_s": round(self.failsafe_s, 3)}

    @classmethod
    def from_json(cls, day: datetime.date, data: dict, where: str) -> "DayCounts":
        if not isinstance(data, dict):
            raise ValueError(f"{where}: a day must be an object, got {data!r}")
        counts = cls(day)
        for name in ("sessions", "cancelled", "exports", "exported_pictures", "waits"):
            value = data.get(name, 0)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"{where}: {name} must be a count, got {value!r}")
            setattr(counts, name, value)
        for name in ("wait_s_total", "failsafe_s"):
            value = data.get(name, 0.0)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value < 0:
                raise ValueError(f"{where}: {name} must be a number of seconds, got {value!r}")
            setattr(counts, name, float(value))
        for name in ("pictures", "failed"):
            value = data.get(name, {})
            if not isinstance(value, dict):
                raise ValueError(f"{where}: {name} must be an object, got {value!r}")
            breakdown: dict[str, int] = {}
            for key, n in value.items():
                if not isinstance(n, int) or isinstance(n, bool) or n < 0:
                    raise ValueError(f"{where}: {name}[{key!r}] must be a count, got {n!r}")
                _bump(breakdown, key, n)
            setattr(counts, name, breakdown)
        return counts


class DailyCounters:
    """The counters, kept in ``path`` (None: in memory only, e.g. where no data folder is writable).

    ``clock`` gives the wall-clock time (``time.time``); the day of an event is its local date.
    Every ``record_*`` call writes the file at once; a write that fails is logged and retried at
    the next change (a full data partition must not stop a visitor's picture).
    """

    def __init__(self, path: Path | str | None, *, keep_days: int = KEEP_DAYS,
                 clock: Callable[[], float] = time.time):
        if keep_days < 1:
            raise ValueError(f"keep_days must be at least 1, got {keep_days}")
        self.path = None if path is None else Path(path)
        self.keep_days = keep_days
        self.clock = clock
        self._days: dict[datetime.date, DayCounts] = {}
        self.problem = ""            # what was wrong with the file at start, for the operator
        if self.path is not None:
            self._load()

    # ---------------------------------------------------------------------------- file
    def _load(self) -> None:
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return
        except (OSError, UnicodeDecodeError) as e:
            self._set_aside(f"cannot be read: {e}")
            return
        try:
            data = json.loads(text)
            if not isinstance(data, dict) or data.get("schema_version") != SCHEMA_VERSION:
                raise ValueError(f"expected schema_version {SCHEMA_VERSION} and days")
            days = data.get("days")
            if not isinstance(days, dict):
                raise ValueError("days must be an object")
            loaded = {}
            for key, value in days.items():
                if not isinstance(key, str) or not _DAY_PATTERN.match(key):
                    raise ValueError(f"{key!r} is not a date YYYY-MM-DD")
                day = datetime.date.fromisoformat(key)
                loaded[day] = DayCounts.from_json(day, value, key)
        except ValueError as e:  # json.JSONDecodeError is a ValueError
            self._set_aside(str(e))
            return
        self._days = loaded
        self._trim()

    def _set_aside(self, reason: str) -> None:
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        aside = self.path.with_name(f"{self.path.name}.broken-{stamp}")
        try:
            os.replace(self.path, aside)
            where = f"moved to {aside}"
        except OSError as e:
            where = f"could not be moved aside ({e})"
        self.problem = f"the counters file {self.path} was not usable ({reason}); {where}; counting starts afresh"
        log.error("%s", self.problem)

    def _trim(self) -> None:
        for day in sorted(self._days)[:-self.keep_days]:
            del self._days[day]

    def _save(self) -> None:
        self._trim()
        if self.path is None:
            return
        from app.io.atomic import write_json_atomic

        data = {"schema_version": SCHEMA_VERSION,
                "days": {day.isoformat(): counts.to_json() for day, counts in sorted(self._days.items())}}
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            write_json_atomic(self.path, data, indent=None)
        except (StorageError, OSError) as e:
            log.error("the counters could not be written (kept in memory, written at the next change): %s", e)

    # ------------------------------------------------------------------------- events
    def _today(self, when: float | None) -> DayCounts:
        day = datetime.date.fromtimestamp(self.clock() if when is None else when)
        counts = self._days.get(day)
        if counts is None:
            counts = self._days[day] = DayCounts(day)
        return counts

    def record_session(self, *, when: float | None = None) -> None:
        self._today(when).sessions += 1
        self._save()

    def record_picture(self, scene: str, look: str, *, wait_s: float | None = None,
                       when: float | None = None) -> None:
        counts = self._today(when)
        _bump(counts.pictures, f"{_clean_key(scene)}/{_clean_key(look)}")
        if wait_s is not None and math.isfinite(wait_s) and wait_s >= 0:
            counts.wait_s_total += wait_s
            counts.waits += 1
        self._save()

    def record_cancelled(self, *, when: float | None = None) -> None:
        self._today(when).cancelled += 1
        self._save()

    def record_failed(self, kind: str, *, when: float | None = None) -> None:
        _bump(self._today(when).failed, kind)
        self._save()

    def record_export(self, pictures: int, *, when: float | None = None) -> None:
        counts = self._today(when)
        counts.exports += 1
        counts.exported_pictures += max(0, int(pictures))
        self._save()

    def record_failsafe(self, started: float, ended: float) -> None:
        """Time on the failure screen from ``started`` to ``ended`` (wall-clock seconds), split at
        local midnight so that each day gets its own part."""
        if not (math.isfinite(started) and math.isfinite(ended)) or ended <= started:
            return
        start = started
        while start < ended:
            day = datetime.date.fromtimestamp(start)
            next_midnight = datetime.datetime.combine(day + datetime.timedelta(days=1), datetime.time()).timestamp()
            end = min(ended, next_midnight)
            self._today(start).failsafe_s += end - start
            start = end
        self._save()

    # ------------------------------------------------------------------------ reading
    def day(self, day: datetime.date) -> DayCounts:
        """The counters of ``day`` (zeros for a day without any)."""
        return self._days.get(day) or DayCounts(day)

    def last_days(self, count: int = 30, *, today: datetime.date | None = None) -> list[DayCounts]:
        """The ``count`` days up to ``today`` (default: the clock's day), oldest first, with
        zero days filled in."""
        if today is None:
            today = datetime.date.fromtimestamp(self.clock())
        return [self.day(today - datetime.timedelta(days=back)) for back in range(count - 1, -1, -1)]


CSV_COLUMNS = ("date", "sessions", "pictures", "cancelled", "failed", "exports", "exported_pictures",
               "average_wait_s", "failsafe_s")


def csv_text(days: list[DayCounts]) -> str:
    """The days as CSV (comma-separated, header row, one row per day, oldest first).

    Fixed columns (:data:`CSV_COLUMNS`; ``average_wait_s`` is empty on a day without a picture),
    then one column per scene/look (``pictures <scene>/<look>``) and per error kind
    (``failed <kind>``) that occurs in these days, sorted by name.
    """
    picture_keys = sorted({k for d in days for k in d.pictures})
    failure_keys = sorted({k for d in days for k in d.failed})
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\r\n")
    writer.writerow([*CSV_COLUMNS, *(f"pictures {k}" for k in picture_keys), *(f"failed {k}" for k in failure_keys)])
    for d in days:
        average = d.average_wait_s
        writer.writerow([d.day.isoformat(), d.sessions, d.pictures_total, d.cancelled, d.failed_total, d.exports,
                         d.exported_pictures, "" if average is None else f"{average:.1f}", f"{d.failsafe_s:.1f}",
                         *(d.pictures.get(k, 0) for k in picture_keys), *(d.failed.get(k, 0) for k in failure_keys)])
    return out.getvalue()
