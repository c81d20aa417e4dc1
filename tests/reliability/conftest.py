"""Shared pieces of the reliability tests: small fast shots on the virtual rig, a gallery with
earlier pictures, and the check that none of them was lost or damaged.

Shots use the small display of tests/shoot (the standard rig's physical size with a quarter of
the pixels across), a 600×400 simulated camera and a 240×160 output at σ = 2 px. The *fault* look
(50 mm f/4 at the scene's focus) has 2 layers with clean plates: 8 photos, so a fault can hit the
first, a middle or the last photo; the *quick* look (f/16, no plates) is 1 layer and 2 photos, the
cheapest complete shot, used to show that a station works again.
"""

from __future__ import annotations

import hashlib
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from app.gallery.store import GalleryStore
from app.optics import OutputFormat, Rig, VirtualLens
from app.shoot.events import ShotProgress
from app.shoot.fidelity import FidelityOptions
from app.shoot.session import ShotRequest

OUTPUT = OutputFormat(width_px=240, height_px=160, sigma_px=2.0)
SENSOR = (600, 400)
SMALL_RIG = Rig(screen_width_px=480, screen_height_px=270, screen_pitch_mm=4 * 0.258)
EARLIER_PICTURES = 3


@pytest.fixture(scope="session")
def scene():
    from app.render.scene import load_scene

    return load_scene("room-spheres")


# Faults are injected at given photos: every layer photographed, no highlight frames (issue 12's
# digital layers and brackets would change which photos a shot takes).
PHOTOGRAPHED = FidelityOptions(digital_in_focus=False, highlight_brackets=False)


def fault_request(scene) -> ShotRequest:
    """2 layers × (2 shots + 2 plates) = 8 photos."""
    return ShotRequest(scene=scene, lens=VirtualLens(50.0, 4.0, scene.focus_m, 23.7), output=OUTPUT,
                       clean_plates=True, fidelity=PHOTOGRAPHED)


def quick_request(scene) -> ShotRequest:
    """1 layer × 2 shots = 2 photos."""
    return ShotRequest(scene=scene, lens=VirtualLens(50.0, 16.0, scene.focus_m, 23.7), output=OUTPUT,
                       clean_plates=False, fidelity=PHOTOGRAPHED)


@pytest.fixture
def station():
    from app.shoot.station import open_virtual_station

    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as s:
        yield s


def earlier_picture(k: int) -> np.ndarray:
    return np.random.default_rng(k).integers(0, 256, (OUTPUT.height_px, OUTPUT.width_px, 3), dtype=np.uint8)


@pytest.fixture
def gallery(tmp_path) -> GalleryStore:
    """A gallery holding :data:`EARLIER_PICTURES` pictures saved before the test's fault."""
    store = GalleryStore(tmp_path / "gallery", budget_bytes=None, reserve_bytes=None)
    for k in range(EARLIER_PICTURES):
        store.add(earlier_picture(k), {"title": f"earlier picture {k}", "scene": "test"})
    return store


@dataclass(frozen=True)
class GalleryState:
    """What the gallery folder held: entry ids and the SHA-256 of every file in it."""

    ids: frozenset
    files: dict

    @classmethod
    def of(cls, store: GalleryStore) -> "GalleryState":
        files = {}
        for path in sorted(Path(store.root).rglob("*")):
            if path.is_file():
                files[str(path.relative_to(store.root))] = hashlib.sha256(path.read_bytes()).hexdigest()
        return cls(frozenset(e.id for e in store.entries()), files)


def assert_gallery_intact(store: GalleryStore, before: GalleryState, *, new_entries: int = 0,
                          exports_marked: bool = False) -> None:
    """No earlier picture lost or changed, every entry verifies, nothing half-written is left, and
    exactly ``new_entries`` entries were added. ``exports_marked``: the sidecars may have been
    rewritten to record an export (the pictures themselves must still be byte for byte the same)."""
    scan = store.scan()
    assert scan.problems == (), scan.problems
    now = {e.id for e in scan.entries}
    assert before.ids <= now, f"lost: {sorted(before.ids - now)}"
    assert len(now - before.ids) == new_entries, sorted(now - before.ids)
    for entry_id in now:
        store.verify(entry_id)                       # SHA-256 against the sidecar
    after = GalleryState.of(store)
    for name, digest in before.files.items():
        if exports_marked and name.endswith(".json"):
            assert name in after.files, f"{name} vanished"
            continue
        assert after.files.get(name) == digest, f"{name} changed or vanished"
    added_files = set(after.files) - set(before.files)
    new_ids = now - before.ids
    assert all(any(i in name for i in new_ids) for name in added_files), \
        f"files that belong to no new entry: {sorted(added_files)}"


class InjectAt:
    """An ``on_event`` callback that records every event and runs ``inject()`` once, when the
    session announces the step ``step`` (e.g. ``"capture plate_1"``, ``"focus"``) of layer
    ``layer`` (1-based; 0 for the steps before the first layer). The announcement comes just
    before the step's action, so the fault meets exactly that action."""

    def __init__(self, step: str, layer: int, inject):
        self.step, self.layer, self.inject = step, layer, inject
        self.events: list = []
        self.fired = False

    def __call__(self, event) -> None:
        self.events.append(event)
        if (not self.fired and isinstance(event, ShotProgress) and event.message == self.step
                and event.layer_number == self.layer):
            self.fired = True
            self.inject()


class AuditLog:
    """Records the interpreter's audit events (PEP 578) while :meth:`recording` is active: every
    file the process opens (``open``: builtins.open, os.open, Path.read_bytes ...), every folder it
    lists and every program it starts, whoever asks. An audit hook cannot be removed, so one hook
    is installed for the session and records only inside ``recording``."""

    EVENTS = {"open", "os.listdir", "os.scandir", "subprocess.Popen", "os.system", "os.exec", "os.posix_spawn",
              "os.spawn", "os.startfile"}

    def __init__(self):
        self.active = False
        self.events: list[tuple[str, tuple]] = []
        sys.addaudithook(self._hook)

    def _hook(self, event: str, args: tuple) -> None:
        if self.active and event in self.EVENTS:
            self.events.append((event, args))

    def recording(self):
        log = self

        class _Recording:
            def __enter__(self):
                log.events = []
                log.active = True
                return log

            def __exit__(self, *exc):
                log.active = False
                return False
        return _Recording()

    def opened_paths(self, *, imports: bool = False) -> list[str]:
        """Paths opened while recording; without ``imports``, the interpreter's loading of Python
        modules (first use of a module imported inside a function) is left out."""
        paths = [os.fsdecode(args[0]) for event, args in self.events
                 if event == "open" and isinstance(args[0], (str, bytes, os.PathLike))]
        if imports:
            return paths
        prefixes = tuple(str(Path(p).resolve()) + os.sep for p in {sys.prefix, sys.base_prefix, sys.exec_prefix})
        return [p for p in paths
                if not (str(Path(p).resolve()).startswith(prefixes) or p.endswith((".py", ".pyc", ".so")))]

    def started_programs(self) -> list[tuple[str, tuple]]:
        return [(event, args) for event, args in self.events if event not in ("open", "os.listdir", "os.scandir")]


@pytest.fixture(scope="session")
def audit_log() -> AuditLog:
    return AuditLog()
