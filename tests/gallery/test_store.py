"""The gallery store on real folders with real PNG files.

Independent truths: pictures are decoded with OpenCV (the store encodes with Pillow), hashes are
recomputed with hashlib, sizes come from ``os.stat``, crashes are real SIGKILLed processes. A full
disk is a real small tmpfs where this process may mount one (root in the development container);
elsewhere, and for byte-exact failure points, it is the documented stand-in :class:`FullDisk` for
the one low-level write of ``app.io.atomic``.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.errors import InvalidParameterError, StorageError
from app.gallery.lock import LOCK_NAME
from app.io import atomic
from app.io.atomic import is_temporary_name
from app.gallery.store import GalleryEntryNotFound, GalleryStore, is_entry_id

REPO_ROOT = Path(__file__).resolve().parents[2]
FIXED_NOW = datetime(2026, 12, 14, 20, 30, 1, 123000, tzinfo=timezone.utc)


class FullDisk:
    """Stand-in for a filesystem with ``capacity`` bytes left: writes what fits, then ENOSPC."""

    def __init__(self, capacity: int):
        self.remaining = capacity

    def __call__(self, fd: int, data) -> int:
        if self.remaining <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        written = os.write(fd, memoryview(data)[: self.remaining])
        self.remaining -= written
        return written


def picture(seed: int, shape=(48, 64)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(*shape, 3), dtype=np.uint8)


def decode_rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert bgr is not None, f"OpenCV could not decode {path}"
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def open_store(root: Path, **kwargs) -> GalleryStore:
    kwargs.setdefault("budget_bytes", None)
    kwargs.setdefault("reserve_bytes", 0)
    return GalleryStore(root, **kwargs)


def files_in(folder: Path) -> list[str]:
    """The folder's files, less the gallery's (empty) writer-lock file."""
    return sorted(name for name in os.listdir(folder) if name != LOCK_NAME)


# ------------------------------------------------------------------------------ saving
def test_add_writes_a_lossless_png_and_a_sidecar_naming_its_hash(tmp_path):
    store = open_store(tmp_path)
    image = picture(1)
    record = {"lens": "classic 50 mm", "focus_mm": np.float64(812.5), "layers": [{"index": 0, "scale": 1.02}]}
    entry = store.add(image, record)

    assert is_entry_id(entry.id)
    assert np.array_equal(decode_rgb(entry.image_path), image)
    sidecar = json.loads(entry.sidecar_path.read_text())
    assert sidecar["image"]["file"] == entry.image_path.name
    assert sidecar["image"]["sha256"] == hashlib.sha256(entry.image_path.read_bytes()).hexdigest()
    assert sidecar["image"]["bytes"] == entry.image_path.stat().st_size
    assert sidecar["record"] == {"lens": "classic 50 mm", "focus_mm": 812.5, "layers": [{"index": 0, "scale": 1.02}]}
    assert store.get(entry.id) == entry
    assert np.array_equal(store.load_image(entry.id), image)
    assert not any(is_temporary_name(n) for n in files_in(tmp_path))


def test_linear_composite_is_kept_as_float32(tmp_path):
    store = open_store(tmp_path)
    linear = np.random.default_rng(2).random((48, 64, 3))
    entry = store.add(picture(2), {}, linear=linear)
    assert entry.linear_path is not None
    loaded = np.load(entry.linear_path)
    assert loaded.dtype == np.float32 and np.array_equal(loaded, linear.astype(np.float32))
    assert np.array_equal(store.load_linear(entry.id), loaded)


@pytest.mark.parametrize("bad, message", [
    (np.zeros((4, 4, 3), np.float32), "dtype float32"),
    (np.zeros((4, 4), np.uint8), r"shape \(4, 4\)"),
    (np.zeros((4, 4, 4), np.uint8), r"shape \(4, 4, 4\)"),
    (np.zeros((0, 4, 3), np.uint8), r"shape \(0, 4, 3\)"),
    ([[1, 2, 3]], "numpy array"),
])
def test_bad_images_are_refused_before_anything_is_written(tmp_path, bad, message):
    store = open_store(tmp_path)
    before = files_in(tmp_path)
    with pytest.raises(InvalidParameterError, match=message):
        store.add(bad, {})
    assert files_in(tmp_path) == before


def test_bad_records_and_linear_are_refused(tmp_path):
    store = open_store(tmp_path)
    with pytest.raises(InvalidParameterError, match="JSON"):
        store.add(picture(3), {"sigma": float("nan")})
    with pytest.raises(InvalidParameterError, match=r"shape \(2, 2, 3\)"):
        store.add(picture(3), {}, linear=np.zeros((2, 2, 3)))
    assert store.entries() == []


def test_ids_are_unique_and_sort_by_saving_time_even_with_a_stopped_clock(tmp_path):
    store = open_store(tmp_path, wall_clock=lambda: FIXED_NOW)
    ids = [store.add(picture(i, (8, 8)), {"n": i}).id for i in range(5)]
    assert ids == sorted(ids) and len(set(ids)) == 5
    assert ids[0].startswith("20261214-203001-123-")
    listed = store.entries()
    assert [e.id for e in listed] == ids[::-1]  # newest first
    assert [e.record["n"] for e in listed] == [4, 3, 2, 1, 0]


def test_hostile_ids_are_refused(tmp_path):
    store = open_store(tmp_path)
    for bad in ("../../etc/passwd", "20261214-203001-123-ab1/", "", None):
        with pytest.raises(InvalidParameterError, match="not a gallery entry id"):
            store.get(bad)
    with pytest.raises(GalleryEntryNotFound):
        store.get("20261214-203001-123-ab12")


# -------------------------------------------------------------------------- thumbnails
def test_thumbnails_are_cached_bounded_and_regenerated(tmp_path):
    store = open_store(tmp_path, thumbnail_size=32)
    image = np.zeros((60, 120, 3), np.uint8)
    image[:, :60] = (255, 0, 0)
    image[:, 60:] = (0, 0, 255)
    entry = store.add(image, {})
    path = store.thumbnail(entry.id)
    thumb = decode_rgb(path)
    assert thumb.shape == (16, 32, 3)  # longest side 32, aspect kept
    assert np.abs(thumb[8, 4].astype(int) - (255, 0, 0)).max() <= 2
    assert np.abs(thumb[8, 28].astype(int) - (0, 0, 255)).max() <= 2
    made = path.stat().st_mtime_ns
    assert store.thumbnail(entry.id) == path and path.stat().st_mtime_ns == made  # cached

    path.unlink()
    assert decode_rgb(store.thumbnail(entry.id)).shape == (16, 32, 3)
    path.write_bytes(b"\x89PNG truncated")
    assert decode_rgb(store.thumbnail(entry.id)).shape == (16, 32, 3)
    assert decode_rgb(store.thumbnail(entry.id, 10)).shape == (5, 10, 3)


# ------------------------------------------------------------------------- damage, crashes
def test_corruption_is_detected_by_hash_and_by_size(tmp_path):
    store = open_store(tmp_path)
    flipped, truncated, fine = (store.add(picture(i), {}) for i in range(3))
    data = bytearray(flipped.image_path.read_bytes())
    data[len(data) // 2] ^= 0x01
    flipped.image_path.write_bytes(bytes(data))
    with pytest.raises(StorageError, match="damaged"):
        store.verify(flipped.id)
    with pytest.raises(StorageError, match="damaged"):
        store.load_image(flipped.id)

    truncated.image_path.write_bytes(truncated.image_path.read_bytes()[:100])
    scan = store.scan()
    assert {e.id for e in scan.entries} == {flipped.id, fine.id}  # same size: only the hash tells
    assert [(p.kind, p.path) for p in scan.problems] == [("size-mismatch", truncated.image_path)]
    store.verify(fine.id)


def test_leftovers_of_a_crash_are_cleaned_or_kept_aside_at_open(tmp_path):
    store = open_store(tmp_path)
    kept = store.add(picture(1), {"keep": True})
    gone = store.add(picture(2), {})
    orphan = store.add(picture(3), {})
    orphan_png = orphan.image_path.read_bytes()
    orphan.sidecar_path.unlink()                     # saving cut short before the sidecar
    os.replace(gone.sidecar_path, tmp_path / f"{gone.id}.deleting")  # deletion cut short
    (tmp_path / f".{kept.id}.json.0123456789abcdef.tmp").write_bytes(b'{"half')  # killed writer
    (tmp_path / "notes.txt").write_text("someone's file")
    (tmp_path / "20261214-203001-123-ffff.json").write_text("{ not json")

    reopened = open_store(tmp_path)
    kinds = sorted(p.kind for p in reopened.recovery)
    assert kinds == ["orphan-image", "stale-temporary", "unfinished-delete"]
    assert (tmp_path / "orphans" / orphan.image_path.name).read_bytes() == orphan_png
    assert not orphan.image_path.exists() and not gone.image_path.exists()
    scan = reopened.scan()
    assert [e.id for e in scan.entries] == [kept.id]
    assert sorted(p.kind for p in scan.problems) == ["damaged-sidecar", "unknown-file"]
    reopened.verify(kept.id)
    assert reopened.add(picture(4), {}).id in {e.id for e in reopened.entries()}


def test_a_damaged_entry_can_still_be_deleted_by_the_operator(tmp_path):
    store = open_store(tmp_path)
    entry = store.add(picture(1), {})
    thumbnail_bytes = sum(p.stat().st_size for p in (tmp_path / "thumbs").iterdir())
    entry.image_path.unlink()
    with pytest.raises(StorageError, match="missing"):
        store.get(entry.id)
    assert store.delete(entry.id) == entry.sidecar_bytes + thumbnail_bytes
    assert files_in(tmp_path) == ["orphans", "thumbs"] and files_in(tmp_path / "thumbs") == []
    assert store.scan().problems == ()


def add_three_and_die(root: Path, die_at_write: int) -> subprocess.CompletedProcess:
    """A child process saves three pictures and SIGKILLs itself inside its ``die_at_write``-th write."""
    code = f"""
        import os, signal
        import numpy as np
        from app.io import atomic
        from app.gallery.store import GalleryStore
        calls = 0
        def write_then_maybe_die(fd, data):
            global calls
            calls += 1
            if calls == {die_at_write}:
                os.write(fd, memoryview(data)[: len(data) // 2])
                os.kill(os.getpid(), signal.SIGKILL)
            return os.write(fd, data)
        atomic._os_write = write_then_maybe_die
        store = GalleryStore({str(root)!r}, budget_bytes=None, reserve_bytes=0)
        for seed in range(3):
            store.add(np.random.default_rng(seed).integers(0, 256, (48, 64, 3), dtype=np.uint8), {{"seed": seed}})
    """
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=REPO_ROOT, capture_output=True,
                          timeout=60)


# Each add writes picture, thumbnail, sidecar (in that order): writes 7, 8, 9 are the third add's.
@pytest.mark.parametrize("die_at_write, expect_orphan", [(7, False), (9, True)])
def test_a_process_killed_while_saving_loses_nothing_saved_before(tmp_path, die_at_write, expect_orphan):
    child = add_three_and_die(tmp_path, die_at_write)
    assert child.returncode == -signal.SIGKILL, child.stderr.decode()
    store = open_store(tmp_path)
    kinds = sorted(p.kind for p in store.recovery)
    assert kinds == (["orphan-image", "stale-temporary"] if expect_orphan else ["stale-temporary"])
    entries = store.entries()
    assert [e.record["seed"] for e in entries] == [1, 0]
    for entry in entries:
        store.verify(entry.id)
        expected = np.random.default_rng(entry.record["seed"]).integers(0, 256, (48, 64, 3), dtype=np.uint8)
        assert np.array_equal(decode_rgb(entry.image_path), expected)
    assert not any(is_temporary_name(n) for n in files_in(tmp_path) + files_in(tmp_path / "thumbs"))
    assert store.scan().problems == ()


# ---------------------------------------------------------------------------- disk full
def entry_files(root: Path, entry_id: str) -> list[str]:
    return [n for n in files_in(root) + files_in(root / "thumbs") if entry_id in n]


@pytest.mark.parametrize("fail_in", ["picture", "thumbnail", "sidecar"])
def test_disk_full_while_saving_leaves_nothing_half_written(tmp_path, monkeypatch, fail_in):
    store = open_store(tmp_path, wall_clock=lambda: FIXED_NOW)
    first = store.add(picture(1), {"n": 1})
    png_bytes = first.image_bytes
    thumb_bytes = store.thumbnail(first.id).stat().st_size
    # The same picture encodes to the same number of bytes (the id in it has a fixed length).
    capacity = {"picture": png_bytes // 2, "thumbnail": png_bytes + thumb_bytes // 2,
                "sidecar": png_bytes + thumb_bytes + 10}[fail_in]
    monkeypatch.setattr(atomic, "_os_write", FullDisk(capacity))
    with pytest.raises(StorageError, match="disk is full") as caught:
        store.add(picture(1), {"n": 2})
    assert caught.value.remedy and "export" in caught.value.remedy

    monkeypatch.undo()
    assert [e.id for e in store.entries()] == [first.id]
    assert files_in(tmp_path) == sorted([first.image_path.name, first.sidecar_path.name, "orphans", "thumbs"])
    assert files_in(tmp_path / "thumbs") == [store.thumbnail(first.id).name]
    store.verify(first.id)
    assert store.add(picture(2), {"n": 3}).record == {"n": 3}  # the station goes on


def test_the_reserve_refuses_before_writing(tmp_path):
    store = open_store(tmp_path, reserve_bytes=2**62)
    with pytest.raises(StorageError, match="disk is full"):
        store.add(picture(1), {})
    assert files_in(tmp_path) == ["orphans", "thumbs"] and files_in(tmp_path / "thumbs") == []


@pytest.fixture
def small_filesystem(tmp_path, monkeypatch):
    """A real 1 MiB tmpfs if this process may mount one; else the FullDisk stand-in with 1 MiB.

    Yields ``(folder, kind)``. The stand-in counts only the bytes written through the atomic
    helper, which is every byte the gallery writes.
    """
    folder = tmp_path / "small"
    folder.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(folder)],
                             capture_output=True).returncode == 0 if shutil.which("mount") else False
    if mounted:
        try:
            yield folder, "tmpfs"
        finally:
            subprocess.run(["umount", str(folder)], check=True)
    else:
        monkeypatch.setattr(atomic, "_os_write", FullDisk(2**20))
        yield folder, "stand-in"


def test_filling_a_small_filesystem_keeps_every_saved_picture(small_filesystem):
    folder, _kind = small_filesystem
    # No free-space check before writing: the kernel's (or the stand-in's) ENOSPC must be met.
    store = open_store(folder / "gallery", thumbnail_size=16, reserve_bytes=None)
    saved = []
    with pytest.raises(StorageError, match="disk is full") as caught:
        for seed in range(100):  # 96x128 noise is ~37 KiB of PNG: 1 MiB fills long before 100
            saved.append(store.add(picture(seed, (96, 128)), {"seed": seed}))
    assert caught.value.__cause__.errno == errno.ENOSPC
    assert len(saved) >= 3
    assert [e.id for e in store.entries()] == [e.id for e in reversed(saved)]
    for entry in saved:
        assert np.array_equal(decode_rgb(entry.image_path), picture(entry.record["seed"], (96, 128)))
    assert store.scan().problems == ()
    assert not any(is_temporary_name(n) for n in files_in(store.root) + files_in(store.root / "thumbs"))
    store.close()       # its lock file is open until then: the tmpfs could not be unmounted


# ----------------------------------------------------------------------- budget, delete
def on_disk_bytes(entry) -> int:
    return sum(p.stat().st_size for p in (entry.image_path, entry.sidecar_path))


def test_budget_deletes_oldest_exported_first_and_never_an_unexported_one(tmp_path):
    store = open_store(tmp_path)
    made = [store.add(picture(i), {"n": i}) for i in range(6)]  # oldest first
    for i in (1, 3, 4):
        store.mark_exported(made[i].id, "STICK")
    entries = {e.id: e for e in store.entries()}
    assert store.used_bytes() == sum(on_disk_bytes(e) for e in entries.values())
    per_entry = max(e.stored_bytes for e in entries.values())

    store.budget_bytes = store.used_bytes() - 2 * per_entry  # two exported ones must go
    report = store.enforce_budget()
    assert report.deleted == (made[1].id, made[3].id) and report.within_budget
    assert report.blocked_unexported == ()

    store.budget_bytes = per_entry  # would need unexported ones
    report = store.enforce_budget()
    assert report.deleted == (made[4].id,)
    remaining = {e.id for e in store.entries()}
    assert remaining == {made[i].id for i in (0, 2, 5)}  # every unexported picture is still there
    assert not report.within_budget and report.shortfall_bytes == store.used_bytes() - per_entry
    assert report.blocked_unexported == (made[0].id, made[2].id)
    assert "not been exported" in report.message

    report = store.enforce_budget(operator=True)
    assert report.deleted == (made[0].id, made[2].id) and report.within_budget
    assert [e.id for e in store.entries()] == [made[5].id]


def test_delete_refuses_unexported_without_the_operator_and_removes_every_file(tmp_path):
    store = open_store(tmp_path)
    entry = store.add(picture(1), {})
    store.thumbnail(entry.id, 20)
    with pytest.raises(StorageError, match="not been exported"):
        store.delete(entry.id, operator=False)
    assert store.get(entry.id) == entry
    freed = store.delete(entry.id)
    assert freed > entry.stored_bytes  # thumbnails too
    assert files_in(tmp_path) == ["orphans", "thumbs"] and files_in(tmp_path / "thumbs") == []
    with pytest.raises(GalleryEntryNotFound):
        store.get(entry.id)


def test_export_marks_survive_reopening(tmp_path):
    store = open_store(tmp_path, wall_clock=lambda: FIXED_NOW)
    entry = store.add(picture(1), {})
    assert not entry.exported
    marked = store.mark_exported(entry.id, "KINGSTON")
    assert marked.exported and marked.exports[0].target == "KINGSTON"
    assert marked.exports[0].at_utc == "2026-12-14T20:30:01.123Z"
    again = open_store(tmp_path).get(entry.id)
    assert again.exports == marked.exports and again.image_sha256 == entry.image_sha256


def test_even_the_operator_clean_up_takes_exported_pictures_before_older_unexported_ones(tmp_path):
    store = open_store(tmp_path)
    made = [store.add(picture(i), {"n": i}) for i in range(4)]  # oldest first
    store.mark_exported(made[2].id, "STICK")
    per_entry = max(e.stored_bytes for e in store.entries())
    store.budget_bytes = store.used_bytes() - per_entry // 2  # one entry must go
    report = store.enforce_budget(operator=True)
    assert report.deleted == (made[2].id,) and report.within_budget
    store.budget_bytes = store.used_bytes() - per_entry // 2
    assert store.enforce_budget(operator=True).deleted == (made[0].id,)  # then the oldest
