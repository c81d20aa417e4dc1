"""Issue 11, class 6: the gallery against damaged sidecars and a second process.

- Any damage to one sidecar (built here: deep nesting, Infinity, wrong types, a FIFO, a huge
  file, …) is reported by ``scan()`` for that picture alone, within a time bound; the others stay.
- One writer per gallery: a second process waits for the lock and then gets a one-line
  StorageError; a dead holder's lock is free at once.
- Stress: two writer processes and a reopener on one gallery, the lock changing hands every few
  pictures: 0 lost pictures, 0 failed saves, nothing left half-written.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from app.errors import StorageError
from app.io.atomic import is_temporary_name
from app.gallery.store import GalleryStore
from tests.hostile.harness import REPO

SCAN_BOUND_S = 10.0


def picture(k: int) -> np.ndarray:
    return np.random.default_rng(k).integers(0, 256, (32, 48, 3), dtype=np.uint8)


def _set(path, value):
    def change(doc):
        target = doc
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
        return json.dumps(doc)
    return change


# (kind, how the sidecar's text is made from its parsed content): raw text replaces the file.
DAMAGE = [
    ("nested 100 000 deep", lambda d: json.dumps(d)[:-1] + ', "deep": ' + "[" * 100_000 + "]" * 100_000 + "}"),
    ("bytes is Infinity", lambda d: json.dumps(d).replace(f'"bytes": {d["image"]["bytes"]}', '"bytes": Infinity')),
    ("bytes is NaN", lambda d: json.dumps(d).replace(f'"bytes": {d["image"]["bytes"]}', '"bytes": NaN')),
    ("bytes is 1e400", lambda d: json.dumps(d).replace(f'"bytes": {d["image"]["bytes"]}', '"bytes": 1e400')),
    ("bytes is a string", _set(["image", "bytes"], "123")),
    ("bytes is negative", _set(["image", "bytes"], -5)),
    ("width is true", _set(["image", "width"], True)),
    ("image is a list", _set(["image"], [])),
    ("sha256 is a number", _set(["image", "sha256"], 7)),
    ("exports is a string", _set(["exports"], "STICK")),
    ("an export is a number", _set(["exports"], [1])),
    ("record is a list", _set(["record"], [1, 2])),
    ("linear is a string", _set(["linear"], "x")),
    ("id is a number", _set(["id"], 20260101)),
    ("created_utc is garbage", _set(["created_utc"], "yesterday")),
    ("the JSON is a list", lambda d: json.dumps([d])),
    ("not UTF-8", lambda d: b"\xff\xfe" + json.dumps(d).encode()),
    ("empty", lambda d: ""),
    ("17 MB of spaces", lambda d: json.dumps(d) + " " * (17 * 2**20)),
    ("a FIFO", "fifo"),
    ("a directory", "directory"),
    ("a link to /dev/zero", "link"),
]


@pytest.mark.parametrize("kind, damage", DAMAGE, ids=[d[0] for d in DAMAGE])
def test_a_damaged_sidecar_is_reported_for_that_picture_only(tmp_path, kind, damage):
    store = GalleryStore(tmp_path, budget_bytes=None, reserve_bytes=None)
    good = store.add(picture(1), {"n": 1})
    bad = store.add(picture(2), {"n": 2})
    sidecar = bad.sidecar_path
    if isinstance(damage, str):
        sidecar.unlink()
        {"fifo": lambda: os.mkfifo(sidecar), "directory": sidecar.mkdir,
         "link": lambda: os.symlink("/dev/zero", sidecar)}[damage]()
    else:
        text = damage(json.loads(sidecar.read_text()))
        sidecar.write_bytes(text if isinstance(text, bytes) else text.encode())
    start = time.monotonic()
    scan = store.scan()
    assert time.monotonic() - start <= SCAN_BOUND_S
    assert [e.id for e in scan.entries] == [good.id]
    damaged = [p for p in scan.problems if p.path == sidecar]
    assert [p.kind for p in damaged] == ["damaged-sidecar"], scan.problems
    assert "\n" not in damaged[0].detail
    with pytest.raises(StorageError, match=f"sidecar of gallery entry {bad.id} is damaged") as caught:
        store.get(bad.id)
    assert "\n" not in str(caught.value)
    assert store.verify(good.id).id == good.id
    store.close()


_HOLD = """
import sys, time
from app.gallery.store import GalleryStore
store = GalleryStore(sys.argv[1], budget_bytes=None, reserve_bytes=None)
print("holding", flush=True)
time.sleep(float(sys.argv[2]))
"""


def _holder(root: Path, seconds: float) -> subprocess.Popen:
    child = subprocess.Popen([sys.executable, "-c", _HOLD, str(root), str(seconds)], cwd=REPO,
                             env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "holding"
    return child


def test_a_second_process_waits_then_gets_a_clear_error(tmp_path):
    child = _holder(tmp_path, 60)
    try:
        start = time.monotonic()
        with pytest.raises(StorageError, match="is in use by another process; waited 0.5 s") as caught:
            GalleryStore(tmp_path, budget_bytes=None, reserve_bytes=None, lock_timeout_s=0.5)
        assert 0.5 <= time.monotonic() - start <= 10.0
        assert "\n" not in str(caught.value)
    finally:
        child.kill()
        child.wait()
    # The kernel dropped the dead holder's lock: the gallery opens at once.
    with GalleryStore(tmp_path, budget_bytes=None, reserve_bytes=None, lock_timeout_s=5) as store:
        assert store.scan().entries == ()


def test_a_waiting_opener_gets_the_gallery_when_the_holder_closes_it(tmp_path):
    child = _holder(tmp_path, 1.0)
    with GalleryStore(tmp_path, budget_bytes=None, reserve_bytes=None, lock_timeout_s=60) as store:
        assert child.poll() is not None or child.wait(timeout=60) == 0
        store.add(picture(3), {"n": 3})


def test_stores_of_one_process_share_the_lock_and_keep_each_others_temporaries(tmp_path):
    first = GalleryStore(tmp_path, budget_bytes=None, reserve_bytes=None)
    # A write of the first store in progress: its temporary file, locked as the writer holds it.
    from app.io import atomic

    started, release = [], []

    def slow_write(fd, data):
        if not started:
            started.append(True)
            while not release:
                time.sleep(0.01)
        return os.write(fd, data)

    import threading

    atomic._os_write = slow_write
    try:
        saving = threading.Thread(target=lambda: release.append(first.add(picture(4), {"n": 4})))
        saving.start()
        while not started:
            time.sleep(0.01)
        temporaries = [n for n in os.listdir(tmp_path) if is_temporary_name(n)]
        assert len(temporaries) == 1
        assert atomic.remove_stale_temporaries(tmp_path) == []          # its owner is alive
        release.append(True)
        saving.join(timeout=30)
    finally:
        atomic._os_write = os.write
    second = GalleryStore(tmp_path, budget_bytes=None, reserve_bytes=None, lock_timeout_s=0)
    assert [e.record["n"] for e in second.entries()] == [4] and second.recovery == ()
    first.close()
    second.close()


def _worker(*args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tests.hostile.gallery_worker", *map(str, args)], cwd=REPO,
                            env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_two_writers_and_a_reopener_lose_no_picture(tmp_path):
    root, stop = tmp_path / "gallery", tmp_path / "stop"
    rounds, per_round = 6, 5
    reopener = _worker("reopener", root, stop)
    writers = [_worker("writer", root, name, rounds, per_round) for name in ("A", "B")]
    outputs = []
    try:
        for w in writers:
            out, err = w.communicate(timeout=600)
            assert w.returncode == 0, err[-3000:]
            outputs.append(out.split("\n"))
    finally:
        stop.touch()
        r_out, r_err = reopener.communicate(timeout=300)
    assert reopener.returncode == 0, r_err[-3000:]
    assert "Traceback" not in r_err
    lines = [line for out in outputs for line in out if line]
    failed = [line for line in lines if not line.startswith("saved ")]
    assert failed == [], failed[:5]
    saved = {line.split()[1] for line in lines}
    assert len(saved) == 2 * rounds * per_round
    with GalleryStore(root, budget_bytes=None, reserve_bytes=None, lock_timeout_s=30) as store:
        scan = store.scan()
        assert scan.problems == () and store.recovery == (), (scan.problems, store.recovery)
        assert {e.id for e in scan.entries} == saved                       # 0 lost
        for entry_id in saved:
            store.verify(entry_id)
        writers_seen = {(e.record["writer"], e.record["round"], e.record["k"]) for e in scan.entries}
        assert len(writers_seen) == len(saved)
    assert not any(is_temporary_name(p.name) for p in root.rglob("*"))
    assert int(r_out.split()[-1]) >= 1       # the reopener did get the gallery in between
