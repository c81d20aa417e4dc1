"""Atomic writes: the target holds the old content or the new one, never a mix, whatever happens.

Crashes are real: a child Python process is killed with SIGKILL, either by itself at an exact
point inside the write (deterministic), or by this test at whatever point it happens to be in a
loop of large writes (a race the assertion must survive wherever it lands). A full disk is a
documented stand-in for the one low-level write (``app.io.atomic._os_write``): it writes the
bytes that fit, then fails with ENOSPC, as a full filesystem does.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from app.errors import StorageError
from app.io import atomic
from app.io.atomic import (
    is_temporary_name,
    remove_stale_temporaries,
    write_bytes_atomic,
    write_json_atomic,
    write_text_atomic,
)

REPO_ROOT = Path(__file__).resolve().parents[2]


class FullDisk:
    """Stand-in for a filesystem with ``capacity`` bytes left: writes what fits, then ENOSPC."""

    def __init__(self, capacity: int):
        self.remaining = capacity

    def __call__(self, fd: int, data) -> int:
        if self.remaining <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        view = memoryview(data)[: self.remaining]
        written = os.write(fd, view)
        self.remaining -= written
        return written


def leftovers(folder: Path) -> list[str]:
    return sorted(name for name in os.listdir(folder) if is_temporary_name(name))


def test_write_creates_and_replaces_with_exact_content(tmp_path):
    target = tmp_path / "data.bin"
    write_bytes_atomic(target, b"first")
    assert target.read_bytes() == b"first"
    payload = bytes(range(256)) * 1000
    write_bytes_atomic(target, memoryview(payload))
    assert target.read_bytes() == payload
    assert leftovers(tmp_path) == []


def test_text_and_json_round_trip(tmp_path):
    write_text_atomic(tmp_path / "note.txt", "Blende f/1.4 – ça va\n")
    assert (tmp_path / "note.txt").read_text(encoding="utf-8") == "Blende f/1.4 – ça va\n"
    record = {"focus_mm": np.float32(1.25), "layers": np.arange(3), "name": "x", "tags": {"b", "a"}}
    write_json_atomic(tmp_path / "r.json", record)
    assert json.loads((tmp_path / "r.json").read_text()) == {"focus_mm": 1.25, "layers": [0, 1, 2],
                                                             "name": "x", "tags": ["a", "b"]}


def test_unserialisable_json_leaves_target_untouched(tmp_path):
    target = tmp_path / "r.json"
    write_json_atomic(target, {"ok": 1})
    with pytest.raises(ValueError):
        write_json_atomic(target, {"sigma": float("nan")})
    with pytest.raises(TypeError, match="object"):
        write_json_atomic(target, {"what": object()})
    assert json.loads(target.read_text()) == {"ok": 1}
    assert leftovers(tmp_path) == []


def test_disk_full_mid_write_keeps_old_content_and_leaves_nothing(tmp_path, monkeypatch):
    target = tmp_path / "picture.png"
    old = b"old picture " * 1000
    write_bytes_atomic(target, old)
    monkeypatch.setattr(atomic, "_os_write", FullDisk(capacity=5000))
    with pytest.raises(StorageError, match="disk is full") as caught:
        write_bytes_atomic(target, b"N" * 20000)
    assert isinstance(caught.value.__cause__, OSError) and caught.value.__cause__.errno == errno.ENOSPC
    assert str(target) in str(caught.value)
    assert target.read_bytes() == old
    assert leftovers(tmp_path) == []


def test_missing_folder_is_a_clear_storage_error(tmp_path):
    with pytest.raises(StorageError, match="No such file or directory"):
        write_bytes_atomic(tmp_path / "absent" / "x.bin", b"x")


def test_a_symlink_at_the_target_is_replaced_not_written_through(tmp_path):
    outside = tmp_path / "outside.txt"
    outside.write_bytes(b"must stay")
    folder = tmp_path / "folder"
    folder.mkdir()
    (folder / "config.json").symlink_to(outside)
    write_bytes_atomic(folder / "config.json", b"new")
    assert outside.read_bytes() == b"must stay"
    assert not (folder / "config.json").is_symlink()
    assert (folder / "config.json").read_bytes() == b"new"


def run_child(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=REPO_ROOT,
                          capture_output=True, timeout=60)


def test_writer_killed_mid_write_leaves_old_content(tmp_path):
    target = tmp_path / "picture.png"
    old = b"O" * 100_000
    write_bytes_atomic(target, old)
    child = run_child(f"""
        import os, signal
        from app.io import atomic
        def half_then_die(fd, data):
            os.write(fd, memoryview(data)[: len(data) // 2])   # half the new bytes reach the file
            os.fsync(fd)
            os.kill(os.getpid(), signal.SIGKILL)               # then the process dies
        atomic._os_write = half_then_die
        atomic.write_bytes_atomic({str(target)!r}, b"N" * 1_000_000)
    """)
    assert child.returncode == -signal.SIGKILL, child.stderr.decode()
    assert target.read_bytes() == old
    stale = leftovers(tmp_path)
    assert len(stale) == 1 and (tmp_path / stale[0]).stat().st_size == 500_000  # the killed write's tmp
    assert remove_stale_temporaries(tmp_path) == [tmp_path / stale[0]]
    assert leftovers(tmp_path) == [] and target.read_bytes() == old


def test_writer_killed_at_random_points_never_leaves_a_mix(tmp_path):
    """Kill a loop of 4 MiB writes wherever it is; each version is one repeated byte, so a mix shows."""
    target = tmp_path / "big.bin"
    size = 4 * 2**20
    script = f"""
        import sys
        from app.io.atomic import write_bytes_atomic
        version = 0
        while True:
            write_bytes_atomic({str(target)!r}, bytes([version % 251]) * {size})
            print(version, flush=True)
            version += 1
    """
    for kill_after_versions in (1, 3, 6):
        child = subprocess.Popen([sys.executable, "-c", textwrap.dedent(script)], cwd=REPO_ROOT,
                                 stdout=subprocess.PIPE)
        try:
            for _ in range(kill_after_versions):
                assert child.stdout.readline()
        finally:
            child.send_signal(signal.SIGKILL)
            child.wait(timeout=30)
            child.stdout.close()
        content = target.read_bytes()
        assert len(content) == size
        assert content == content[:1] * size  # one version, whole
        remove_stale_temporaries(tmp_path)
        assert leftovers(tmp_path) == []


def test_remove_stale_temporaries_keeps_other_files(tmp_path):
    (tmp_path / "keep.png").write_bytes(b"k")
    (tmp_path / ".keep.png.notatmp").write_bytes(b"k")
    (tmp_path / ".x.png.0123456789abcdef.tmp").write_bytes(b"t")
    assert remove_stale_temporaries(tmp_path) == [tmp_path / ".x.png.0123456789abcdef.tmp"]
    assert sorted(os.listdir(tmp_path)) == [".keep.png.notatmp", "keep.png"]
