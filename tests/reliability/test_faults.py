"""Faults at every step of a kiosk job (shoot, then save in the gallery), on the virtual rig.

Each fault is injected through the devices' own fault hooks (the virtual camera's unplug and hang,
the Tic emulator's stall, driver error, supply voltage and I²C failures, the virtual display's
lost window) at a named step of the shot: the hook runs when the session announces that step, so
the fault meets exactly that action. What must hold afterwards, for every fault:

- the job ends in the error class that names the device, with a message that names the problem,
  and the last event is a ``ShotFailed`` carrying the same message;
- the *same* station object (never reopened) then takes a complete shot once the fault is
  repaired; faults of the focus motor make the station home again first (checked on the Tic
  emulator's command log: a "go home" command in the next shot), others do not;
- the screen was left dark, the station's lock released, the compositor thread gone;
- no gallery picture was lost or changed (every entry checked against its SHA-256, every earlier
  file byte for byte) and nothing half-written is left.

Saving faults: a stand-in for a full disk at ``app.io.atomic._os_write`` (the one low-level
write: it writes what fits, then fails with ``ENOSPC``, as write(2) does), a USB stick pulled
mid-export (its folder removed, or ``EIO`` from the stick mid-write), and the process killed
mid-write (a real child process writing to the gallery kills itself with SIGKILL half-way through
a file; a new :class:`GalleryStore` on the same folder must recover). A killed process shows what
the order of writes leaves behind; it does not test that ``fsync`` reaches the medium (that needs a
real power cut).
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

import app.io.atomic as atomic
from app.errors import (CameraError, DeviceTimeoutError, DisplayError, FocusError, StorageError)
from app.gallery.export import FolderMedia, StickRemovedError, export
from app.gallery.store import GalleryStore
from app.hardware.focus.tic import CMD_GO_HOME
from app.shoot.events import ShotFailed
from app.shoot.kiosk_job import shoot_and_save
from tests.reliability.conftest import (OUTPUT, GalleryState, InjectAt, assert_gallery_intact, earlier_picture,
                                        fault_request, quick_request)

REPO = Path(__file__).resolve().parents[2]
ROLES = ("shot_1", "shot_2", "plate_1", "plate_2")


def capture_step(photo: int) -> tuple[str, int]:
    """The step and layer of photo ``photo`` (1-based) of the fault look (4 photos per layer)."""
    return f"capture {ROLES[(photo - 1) % 4]}", (photo - 1) // 4 + 1


def show_step(photo: int) -> tuple[str, int]:
    step, layer = capture_step(photo)
    return step.replace("capture", "show"), layer


@dataclass(frozen=True)
class Fault:
    """A fault, where it strikes, how it is repaired, and what the job must say about it."""

    name: str
    at: tuple[str, int]                       # (step, layer) as the session announces it
    inject: Callable
    repair: Callable
    error: type
    message: str                              # regex the error's message must match
    rehome: bool = False                      # the next shot homes the motor first


def _unplug(s):
    s.camera.fail_at_capture = s.camera.captures


def _replug(s):
    s.camera.fail_at_capture = None


def _hang(s):
    s.camera.hang_at_capture = s.camera.captures


def _unhang(s):
    s.camera.hang_at_capture = None


def _corrupt(s):
    s.camera.corrupt_at_capture = s.camera.captures


def _uncorrupt(s):
    s.camera.corrupt_at_capture = None


def _lose_window(s):
    s.display.fail_after = s.display.frames_shown


def _window_back(s):
    s.display.fail_after = None


PERSISTENT = 10**9

SHOT_FAULTS = [
    *(Fault(f"camera unplugged at photo {k}", capture_step(k), _unplug, _replug, CameraError,
            r"capture \d+ failed: the camera did not answer") for k in (1, 4, 7)),
    *(Fault(f"camera times out at photo {k}", capture_step(k), _hang, _unhang, DeviceTimeoutError,
            r"capture \d+ did not finish within 20 s") for k in (2, 8)),
    *(Fault(f"the camera's file arrives cut short at photo {k}", capture_step(k), _corrupt, _uncorrupt, CameraError,
            r"the camera's file is not a decodable JPEG") for k in (3, 8)),
    Fault("motor stalls on the way to layer 2", ("focus", 2), lambda s: s.virtual.tic.set_stalled(True),
          lambda s: s.virtual.tic.set_stalled(False), FocusError,
          r"focus motor stalled at \d+ steps on its way to \d+", rehome=True),
    Fault("motor stalls while homing", ("homing", 0), lambda s: s.virtual.tic.set_stalled(True),
          lambda s: s.virtual.tic.set_stalled(False), DeviceTimeoutError,
          r"homing did not finish within 60 s.*check the home switch", rehome=True),
    Fault("motor driver overcurrent before layer 2", ("focus", 2), lambda s: s.virtual.tic.set_driver_fault(True),
          lambda s: s.virtual.tic.set_driver_fault(False), FocusError,
          r"motor driver error \(overcurrent\)", rehome=True),
    Fault("motor driver overheats while layer 1 renders", ("render", 1),
          lambda s: s.virtual.tic.set_driver_fault(True, "overtemperature"),
          lambda s: s.virtual.tic.set_driver_fault(False), FocusError,
          r"motor driver error \(overtemperature\)", rehome=True),
    Fault("motor supply drops to 5 V", ("focus", 2), lambda s: s.virtual.tic.set_vin_mv(5000),
          lambda s: s.virtual.tic.set_vin_mv(12_000), FocusError,
          r"motor supply voltage too low \(VIN 5\.00 V\)", rehome=True),
    Fault("I²C bus fails for good (EREMOTEIO)", ("focus", 2),
          lambda s: s.virtual.tic.fail_next_transfers(PERSISTENT, errno.EREMOTEIO),
          lambda s: s.virtual.tic.fail_next_transfers(0), FocusError,
          r"I²C transfer to the Tic at 0x0E failed during .* after 3 retries", rehome=True),
    # On the virtual rig the Tic's heartbeat is a timer of the virtual clock, so it fails inside
    # whichever device action is sleeping (here the camera's); on the appliance the heartbeat
    # thread logs it and the next move reports it. Either way: a FocusError naming the bus.
    # The heartbeat fails first (logged, as on the appliance); the next focus command reports it.
    Fault("I²C bus fails for good while the camera exposes", capture_step(1),
          lambda s: s.virtual.tic.fail_next_transfers(PERSISTENT, errno.EREMOTEIO),
          lambda s: s.virtual.tic.fail_next_transfers(0), FocusError,
          r"I²C transfer to the Tic at 0x0E failed during [a-z ]+ after 3 retries", rehome=True),
    Fault("Tic unplugged from the I²C bus (ENXIO)", ("focus", 1),
          lambda s: s.virtual.tic.fail_next_transfers(PERSISTENT, errno.ENXIO),
          lambda s: s.virtual.tic.fail_next_transfers(0), FocusError,
          r"I²C transfer to the Tic .* failed.*no device acknowledged", rehome=True),
    Fault("I²C reads garbled for good (clock stretching)", ("focus", 2),
          lambda s: s.virtual.tic.garble_next_reads(PERSISTENT),
          lambda s: s.virtual.tic.garble_next_reads(0), FocusError,
          r"all-0xFF bytes 4 times in a row.*i2c-gpio", rehome=True),
    *(Fault(f"display window lost before photo {k}", show_step(k), _lose_window, _window_back, DisplayError,
            r"secondary display window was lost") for k in (2, 7)),
]


def _go_home_commands_since(station, t0: float) -> int:
    return sum(1 for t, data in station.virtual.tic.command_log if t >= t0 and data[:1] == bytes([CMD_GO_HOME]))


@pytest.mark.parametrize("fault", SHOT_FAULTS, ids=lambda f: f.name)
def test_a_fault_at_a_step_fails_cleanly_and_the_same_station_shoots_again(fault, station, scene, gl_context,
                                                                          gallery):
    if fault.at[0] != "homing":
        station.prepare()          # a kiosk that has been running: homed already
    before = GalleryState.of(gallery)
    hook = InjectAt(*fault.at, lambda: fault.inject(station))
    with pytest.raises(fault.error, match=fault.message) as caught:
        shoot_and_save(station, fault_request(scene), gallery, on_event=hook, gl_context=gl_context)
    assert hook.fired, f"the session never announced {fault.at}"
    failed = hook.events[-1]
    assert isinstance(failed, ShotFailed) and not failed.cancelled
    assert failed.operator_message == str(caught.value)
    assert failed.visitor_message == caught.value.visitor_message
    assert not station.lock.locked()
    assert not any(t.name == "compositor" and t.is_alive() for t in threading.enumerate())
    if fault.error is not DisplayError:
        assert not station.display.frame.any(), "the screen was not left dark"
    assert_gallery_intact(gallery, before)

    fault.repair(station)
    t0 = station.clock.now()
    entry = shoot_and_save(station, quick_request(scene), gallery, gl_context=gl_context)
    assert (entry.height, entry.width) == (OUTPUT.height_px, OUTPUT.width_px)
    assert (_go_home_commands_since(station, t0) == 1) == fault.rehome
    assert_gallery_intact(gallery, before, new_entries=1)


def test_a_second_fault_while_making_safe_does_not_hide_the_first(station, scene, gl_context, gallery):
    """The camera fails and the display is gone too, so making the station safe cannot darken the
    screen: the job still reports the camera, and both repaired, the station shoots."""
    station.prepare()

    def both():
        _unplug(station)
        station.display.fail_after = station.display.frames_shown + 1   # after this photo's frame

    with pytest.raises(CameraError, match="did not answer"):
        shoot_and_save(station, fault_request(scene), gallery, on_event=InjectAt(*show_step(3), both),
                       gl_context=gl_context)
    _replug(station)
    _window_back(station)
    shoot_and_save(station, quick_request(scene), gallery, gl_context=gl_context)


TRANSIENT_FAULTS = [
    ("two I/O errors on the I²C bus", ("focus", 2), lambda tic: tic.fail_next_transfers(2, errno.EIO),
     "transient_errors", 2),
    ("three NAKs in a row (the retry limit)", ("focus", 1), lambda tic: tic.fail_next_transfers(3, errno.EREMOTEIO),
     "transient_errors", 3),
    ("two garbled reads", ("focus", 2), lambda tic: tic.garble_next_reads(2), "garbled_reads", 2),
]


@pytest.mark.parametrize("name, at, inject, counter, count", TRANSIENT_FAULTS, ids=[f[0] for f in TRANSIENT_FAULTS])
def test_transient_i2c_errors_are_retried_and_the_shot_succeeds(name, at, inject, counter, count, station, scene,
                                                                gl_context, gallery):
    station.prepare()
    before = GalleryState.of(gallery)
    counted_before = getattr(station.focus.io_counters, counter)
    hook = InjectAt(*at, lambda: inject(station.virtual.tic))
    entry = shoot_and_save(station, fault_request(scene), gallery, on_event=hook, gl_context=gl_context)
    assert hook.fired
    assert getattr(station.focus.io_counters, counter) - counted_before == count
    assert entry.record["photos"] == 8
    assert_gallery_intact(gallery, before, new_entries=1)


# ------------------------------------------------------------------------------- saving


class FullDisk:
    """Stands for ``os.write`` on a filesystem that fills up: the first ``whole_writes`` calls
    write everything, the next writes half of what it is given (all that fits) and every later
    call fails with ``ENOSPC``, as write(2) does on a full disk."""

    def __init__(self, whole_writes: int):
        self.whole_writes = whole_writes
        self.calls = 0

    def __call__(self, fd, data):
        self.calls += 1
        if self.calls <= self.whole_writes:
            return os.write(fd, data)
        if self.calls == self.whole_writes + 1:
            return os.write(fd, bytes(memoryview(data)[: max(1, len(data) // 2)]))
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_disk_full_while_saving_leaves_nothing_half_written_and_the_next_save_works(station, scene, gl_context,
                                                                                   gallery, monkeypatch):
    """The disk fills up during each file of an entry in turn (picture, linear composite,
    thumbnail, sidecar): each time a StorageError says so, the gallery is as it was, and once space
    is free again the same station shoots and saves."""
    before = GalleryState.of(gallery)
    for whole_writes in range(4):
        monkeypatch.setattr(atomic, "_os_write", FullDisk(whole_writes))
        with pytest.raises(StorageError, match="the disk is full") as caught:
            shoot_and_save(station, quick_request(scene), gallery, gl_context=gl_context)
        assert caught.value.remedy.startswith("free space")
        assert_gallery_intact(gallery, before)
        assert not station.lock.locked()
    monkeypatch.setattr(atomic, "_os_write", os.write)
    entry = shoot_and_save(station, quick_request(scene), gallery, gl_context=gl_context)
    assert_gallery_intact(gallery, before, new_entries=1)
    np.testing.assert_array_equal(gallery.load_image(entry.id).shape, (OUTPUT.height_px, OUTPUT.width_px, 3))


@pytest.fixture
def stick(tmp_path) -> FolderMedia:
    folder = tmp_path / "stick"
    folder.mkdir()
    return FolderMedia(folder, label="TEST STICK")


def _pull_at(stick: FolderMedia, stage: str, files_done: int):
    import shutil

    def progress(p):
        if p.stage == stage and p.files_done == files_done and stick.present():
            shutil.rmtree(stick.path)
    return progress


@pytest.mark.parametrize("stage, files_done", [("copying", 1), ("verifying", 2), ("syncing", 3)])
def test_stick_pulled_mid_export_keeps_the_gallery_and_a_second_try_works(gallery, stick, stage, files_done):
    before = GalleryState.of(gallery)
    entries = gallery.entries()
    with pytest.raises(StickRemovedError, match="was removed during export") as caught:
        export(entries, stick, store=gallery, progress=_pull_at(stick, stage, files_done))
    assert "the gallery is intact" in str(caught.value)
    assert len(caught.value.copied) == min(files_done, len(entries))
    assert_gallery_intact(gallery, before)
    assert not any(e.exported for e in gallery.entries())      # a pulled stick marks nothing
    stick.path.mkdir()                                          # inserted again
    report = export(gallery.entries(), stick, store=gallery)
    assert report.safe_to_remove and len(report.exported_ids) == len(entries)
    for item in report.copied:
        assert atomic_sha256(stick.path / report.folder / item.name) == gallery.get(item.entry_id).image_sha256
    assert all(e.exported for e in gallery.entries())


def test_stick_failing_with_eio_mid_write_is_a_pulled_stick(gallery, stick, monkeypatch):
    """The stick's USB link drops while the second picture is written (the mount point stays)."""
    before = GalleryState.of(gallery)
    written = []

    def write_then_eio(fd, data):
        written.append(fd)
        if len(written) == 2:
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        return os.write(fd, data)

    monkeypatch.setattr(atomic, "_os_write", write_then_eio)
    with pytest.raises(StickRemovedError) as caught:
        export(gallery.entries(), stick, store=gallery)
    assert len(caught.value.copied) == 1 and len(caught.value.partial) == 1
    monkeypatch.setattr(atomic, "_os_write", os.write)
    assert_gallery_intact(gallery, before)
    assert not any(e.exported for e in gallery.entries())


def atomic_sha256(path: Path) -> str:
    from app.gallery.store import sha256_of_file

    return sha256_of_file(path)


# -------------------------------------------------------------------------- killed mid-write

_CHILD = r"""
import os, signal, sys
import numpy as np
import app.io.atomic as atomic
from app.gallery.store import GalleryStore

root, action, die_at, how = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
store = GalleryStore(root, budget_bytes=None, reserve_bytes=None)
calls = 0

def dying_write(fd, data):
    # The process dies (SIGKILL: no handler, no clean-up) during its die_at-th write: after half
    # of that file's bytes reached the file ("half") or before any did ("none").
    global calls
    calls += 1
    if calls == die_at:
        if how == "half":
            os.write(fd, bytes(memoryview(data)[: len(data) // 2]))
        os.kill(os.getpid(), signal.SIGKILL)
    return os.write(fd, data)

atomic._os_write = dying_write
if action == "add":
    image = np.random.default_rng(99).integers(0, 256, (160, 240, 3), dtype=np.uint8)
    store.add(image, {"title": "being saved when the power went"}, linear=image.astype(np.float32) / 255)
elif action == "mark-exported":
    store.mark_exported(sys.argv[5], "TEST STICK")
elif action == "loop":
    atomic._os_write = os.write
    k = 0
    while True:
        image = np.random.default_rng(k).integers(0, 256, (160, 240, 3), dtype=np.uint8)
        print(store.add(image, {"title": f"loop {k}"}).id, flush=True)
        k += 1
sys.exit(3)
"""


def _child(*args: str, **kwargs) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen([sys.executable, "-c", _CHILD, *args], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)


# Writes of an entry with its linear composite: 1 picture, 2 linear data, 3 thumbnail, 4 sidecar.
@pytest.mark.parametrize("die_at, how, left_behind", [
    (1, "half", {"stale-temporary"}),
    (2, "half", {"stale-temporary", "orphan-image"}),
    (3, "none", {"stale-temporary", "orphan-image"}),
    (4, "half", {"stale-temporary", "orphan-image"}),
    (4, "none", {"stale-temporary", "orphan-image"}),
], ids=["in the picture", "in the linear data", "before the thumbnail", "in the sidecar", "before the sidecar"])
def test_process_killed_mid_save_loses_only_the_unsaved_picture(gallery, die_at, how, left_behind):
    before = GalleryState.of(gallery)
    gallery.close()           # one process at a time owns a gallery: the child takes its lock
    child = _child(str(gallery.root), "add", str(die_at), how)
    _, err = child.communicate(timeout=60)
    assert child.returncode == -signal.SIGKILL, err
    reopened = GalleryStore(gallery.root, budget_bytes=None, reserve_bytes=None)
    assert {p.kind for p in reopened.recovery} == left_behind, reopened.recovery
    for problem in reopened.recovery:
        assert problem.kind != "orphan-image" or problem.path.parent.name == "orphans"  # kept for the operator
    assert not any(atomic.is_temporary_name(p.name) for p in Path(gallery.root).rglob("*"))
    assert {e.id for e in reopened.entries()} == before.ids
    for entry_id in before.ids:
        reopened.verify(entry_id)
    after = GalleryState.of(reopened)
    assert all(after.files.get(name) == digest for name, digest in before.files.items())
    # The next picture saves normally.
    reopened.add(earlier_picture(7), {"title": "after the power came back"})
    assert len(reopened.entries()) == len(before.ids) + 1


def test_process_killed_while_marking_an_export_keeps_the_old_sidecar(gallery):
    entry = gallery.entries()[0]
    before = GalleryState.of(gallery)
    gallery.close()
    child = _child(str(gallery.root), "mark-exported", "1", "half", entry.id)
    _, err = child.communicate(timeout=60)
    assert child.returncode == -signal.SIGKILL, err
    reopened = GalleryStore(gallery.root, budget_bytes=None, reserve_bytes=None)
    assert {p.kind for p in reopened.recovery} == {"stale-temporary"}
    assert reopened.verify(entry.id).exports == ()
    assert_gallery_intact(reopened, before)


def test_process_killed_at_a_random_moment_of_a_saving_loop(gallery):
    """Killed from outside while it saves picture after picture: every picture it reported saved
    is there and intact, whatever it was writing at the moment."""
    before = GalleryState.of(gallery)
    gallery.close()
    child = _child(str(gallery.root), "loop", "0", "none")
    saved = [child.stdout.readline().strip() for _ in range(4)]
    child.send_signal(signal.SIGKILL)
    child.communicate(timeout=60)
    reopened = GalleryStore(gallery.root, budget_bytes=None, reserve_bytes=None)
    assert {p.kind for p in reopened.recovery} <= {"stale-temporary", "orphan-image"}
    ids = {e.id for e in reopened.entries()}
    assert before.ids | set(saved) <= ids
    assert len(ids - before.ids - set(saved)) <= 1        # at most the one it was finishing
    for entry_id in ids:
        reopened.verify(entry_id)
