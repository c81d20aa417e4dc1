"""The per-day counters: what is counted on which day, the file (atomic, bounded, survives a bad
file), and the CSV read back with the csv module."""

from __future__ import annotations

import csv
import datetime
import errno
import io
import json
import os

import pytest

from app.stats import counters as counters_module
from app.stats.counters import CSV_COLUMNS, KEEP_DAYS, MAX_KEYS, OTHER, DailyCounters, csv_text


def local(y, m, d, hh=12, mm=0, ss=0.0) -> float:
    return datetime.datetime(y, m, d, hh, mm).timestamp() + ss


class Clock:
    def __init__(self, now: float):
        self.now = now

    def __call__(self) -> float:
        return self.now


def test_events_count_on_their_local_day_and_persist(tmp_path):
    path = tmp_path / "stats" / "counters.json"
    clock = Clock(local(2026, 3, 1, 23, 59))
    counters = DailyCounters(path, clock=clock)
    counters.record_session()
    counters.record_picture("room-spheres", "portrait", wait_s=30.0)
    clock.now = local(2026, 3, 2, 0, 1)
    counters.record_session()
    counters.record_picture("room-spheres", "portrait", wait_s=40.0)
    counters.record_picture("fence", "wide-35", wait_s=50.0)
    counters.record_cancelled()
    counters.record_failed("CameraError")
    counters.record_failed("CameraError")
    counters.record_failed("FocusError")
    counters.record_export(3)

    again = DailyCounters(path, clock=clock)           # what a restarted kiosk reads
    first, second = again.day(datetime.date(2026, 3, 1)), again.day(datetime.date(2026, 3, 2))
    assert (first.sessions, first.pictures, first.waits, first.average_wait_s) == (1, {"room-spheres/portrait": 1}, 1, 30.0)
    assert second.sessions == 1
    assert second.pictures == {"room-spheres/portrait": 1, "fence/wide-35": 1}
    assert second.average_wait_s == pytest.approx(45.0)
    assert (second.cancelled, second.failed, second.failed_total) == (1, {"CameraError": 2, "FocusError": 1}, 3)
    assert (second.exports, second.exported_pictures) == (1, 3)
    data = json.loads(path.read_text(encoding="utf-8"))
    assert data["schema_version"] == 1 and sorted(data["days"]) == ["2026-03-01", "2026-03-02"]
    assert not [p for p in path.parent.iterdir() if p.name != path.name]      # no temporary left


def test_failsafe_time_is_split_at_midnight(tmp_path):
    counters = DailyCounters(tmp_path / "c.json", clock=Clock(local(2026, 3, 2)))
    counters.record_failsafe(local(2026, 3, 1, 23, 59, 30.0), local(2026, 3, 2, 0, 0, 45.0))
    assert counters.day(datetime.date(2026, 3, 1)).failsafe_s == pytest.approx(30.0)
    assert counters.day(datetime.date(2026, 3, 2)).failsafe_s == pytest.approx(45.0)
    counters.record_failsafe(local(2026, 3, 2, 10), local(2026, 3, 2, 9))     # backwards: ignored
    assert counters.day(datetime.date(2026, 3, 2)).failsafe_s == pytest.approx(45.0)


def test_the_file_is_bounded_in_days_and_keys(tmp_path):
    path = tmp_path / "c.json"
    clock = Clock(local(2025, 1, 1))
    counters = DailyCounters(path, clock=clock, keep_days=10)
    for day in range(25):
        clock.now = local(2025, 1, 1) + day * 86400
        counters.record_session()
    kept = json.loads(path.read_text())["days"]
    assert len(kept) == 10 and min(kept) == "2025-01-16" and max(kept) == "2025-01-25"
    for n in range(MAX_KEYS + 20):
        counters.record_failed(f"Kind{n}" + "x" * 200)
    failed = counters.day(datetime.date(2025, 1, 25)).failed
    assert len(failed) == MAX_KEYS and failed[OTHER] == 21
    assert max(len(k) for k in failed) <= counters_module.MAX_KEY_LENGTH
    assert KEEP_DAYS >= 366                        # a year of numbers for the annual report
    size_per_day = path.stat().st_size / 10
    assert size_per_day < 4000, size_per_day


def test_a_damaged_file_is_set_aside_and_counting_goes_on(tmp_path):
    path = tmp_path / "c.json"
    path.write_text('{"schema_version": 1, "days": {"2026-03-01": {"sessions": -4}}}', encoding="utf-8")
    counters = DailyCounters(path, clock=Clock(local(2026, 3, 1)))
    assert "sessions must be a count" in counters.problem
    assert [p.name.startswith("c.json.broken-") for p in tmp_path.iterdir()].count(True) == 1
    counters.record_session()
    assert DailyCounters(path).day(datetime.date(2026, 3, 1)).sessions == 1


def test_a_full_disk_does_not_stop_the_exhibit(tmp_path, caplog, monkeypatch):
    from app.io import atomic

    path = tmp_path / "c.json"
    counters = DailyCounters(path, clock=Clock(local(2026, 3, 1)))
    counters.record_session()
    before = path.read_bytes()

    def disk_full(fd, data):   # stands for a full data partition (the write path every atomic write takes)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(atomic, "_os_write", disk_full)
    counters.record_session()                       # no exception reaches the kiosk
    assert counters.day(datetime.date(2026, 3, 1)).sessions == 2
    assert "could not be written" in caplog.text and path.read_bytes() == before
    monkeypatch.undo()
    counters.record_session()                       # written at the next change
    assert DailyCounters(path).day(datetime.date(2026, 3, 1)).sessions == 3


def test_last_days_fills_gaps_and_csv_reads_back(tmp_path):
    clock = Clock(local(2026, 3, 10))
    counters = DailyCounters(None, clock=clock)
    counters.record_session(when=local(2026, 3, 8))
    counters.record_picture("holiday", "portrait", wait_s=12.0, when=local(2026, 3, 8))
    counters.record_failed("StorageError", when=local(2026, 3, 10))
    counters.record_failsafe(local(2026, 3, 10, 9), local(2026, 3, 10, 9, 1))
    days = counters.last_days(5)
    assert [d.day.isoformat() for d in days] == ["2026-03-06", "2026-03-07", "2026-03-08", "2026-03-09", "2026-03-10"]
    rows = list(csv.DictReader(io.StringIO(csv_text(days))))
    assert list(rows[0]) == [*CSV_COLUMNS, "pictures holiday/portrait", "failed StorageError"]
    assert [r["date"] for r in rows] == [d.day.isoformat() for d in days]
    assert rows[2]["sessions"] == "1" and rows[2]["pictures holiday/portrait"] == "1"
    assert rows[2]["average_wait_s"] == "12.0" and rows[3]["average_wait_s"] == ""
    assert rows[4]["failed"] == "1" and rows[4]["failsafe_s"] == "60.0"


def test_nothing_personal_is_kept(tmp_path):
    path = tmp_path / "c.json"
    counters = DailyCounters(path, clock=Clock(local(2026, 3, 1, 14, 37)))
    counters.record_picture("room-spheres", "Alice's look <script>", wait_s=3.0)
    text = path.read_text(encoding="utf-8")
    assert "14:37" not in text and "T14" not in text         # no time of day
    assert "<" not in text and "'" not in text                 # keys are cleaned
