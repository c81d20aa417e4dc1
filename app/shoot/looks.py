"""A look's scene-only work, made once and reused by the next shots of the same look (issue 13).

A kiosk offers a few scenes and a few looks, and visitor after visitor picks the same ones. Part of
what a shot computes depends only on the scene and the look, not on the devices or the moment:

- the scene as loaded from its file;
- the plan: its pin-hole render and depth map at the output's size, the scene-aware seams, the
  layers (:func:`app.shoot.fidelity.plan_for_shot`), and what the pin-hole image says for the scene
  gain and for which layers will take highlight frames;
- the digital in-focus layers (:func:`app.shoot.fidelity.digital_layer`: rendered at twice the
  output's size and blurred by their own COC);
- the photographed layers' seam-fill masks at the display's resolution
  (:class:`app.shoot.fidelity.SeamFill`: a depth render and its seam maps).

On the shot benchmark (room-spheres, 50 mm f/1.8, 1203 × 800, this 2-core machine) these are 3 to
4 s of a shot's 10 s of host time, none of it behind the camera. The station keeps the last look's
(:class:`LookCache`, about 35 MB: the plan, one output-sized digital layer, five display-sized bool
masks) and a shot of the same look takes them instead of making them again; a shot of another look
lets them go as it starts (so the two are never held at once: its peak memory is what it is with
nothing kept) and makes its own. The layers' frames for the display are not kept (75 MB a look,
and they are rendered while the motor turns anyway).

The key (:func:`look_key`) is everything those depend on: the scene (a file by its resolved path,
size and modification time, so an edited scene is loaded again; a loaded :class:`Scene` by
identity, kept alive by the entry), the lens, the output format, the near/far overrides, the
anti-moiré switch, the fidelity options, the digital layers' render bands, the rig and the
display's size. The camera, the calibration, the plates, the backgrounds and the focus positions
are not among them: they are used after these, every shot. Kept arrays are made read-only, so a
consumer that wrote into one would fail loudly rather than change the next shot's picture.

A visitor's own focus is a look of its own (the lens's focus distance is in the key), so the kiosk
prepares it while the visitor looks at the focus preview (:meth:`ShotSession.prepare_look`, run by
:class:`app.ui.workers.LookWorker`: no device is used; a new tap stops it between layers and
prepares the new focus); the shot waits for a preparation of its own look, in its own thread, and
reuses it.

The look also remembers what its last shot measured, for the next shot's remaining-time estimate
(:mod:`app.shoot.timing`): each photographed layer's host time and its highlight frames' exposures.

A look's entry is stored only once it is whole (every digital layer made): a shot that fails before
leaves nothing half-made behind. ``[performance] keep_look`` off makes every shot compute its own
(for comparison; the pictures are the same, bit for bit, on the ideal rig).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class PreparedLook:
    """One look's scene-only results (see the module docstring)."""

    key: tuple
    scene: object                                  # app.render.scene.Scene
    plan: object                                   # app.optics.plan.LayerPlan
    brightest: float | None = None                 # the pin-hole image's 99.99th percentile peak (scene gain)
    expected_brackets: frozenset | None = None     # layer numbers likely to take highlight frames
    digital: dict = field(default_factory=dict)    # layer index: (colour, alpha), read-only
    fill_masks: dict = field(default_factory=dict)  # (layer index, image size, margin): bool mask or None
    # From the look's last whole shot, for the next one's remaining-time estimate (app.shoot.timing):
    # each photographed layer's render wall time and its highlight frames' exposures, by layer number.
    render_s: dict = field(default_factory=dict)
    shot_brackets: dict | None = None

    def complete(self) -> bool:
        """Every digital layer of the plan is made."""
        return all(layer.index in self.digital for layer in self.plan.layers if layer.digital)

    def keep_digital(self, layer, colour: np.ndarray, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        kept = (_read_only(colour), _read_only(alpha))
        self.digital[layer.index] = kept
        return kept

    def remember_shot(self, render_s: dict, brackets: dict) -> None:
        """What a shot of this look measured (see ``render_s`` and ``shot_brackets``)."""
        self.render_s = dict(render_s)
        self.shot_brackets = {number: tuple(exposures) for number, exposures in brackets.items()}

    def keep_fill_mask(self, key: tuple, mask: np.ndarray | None) -> np.ndarray | None:
        self.fill_masks[key] = None if mask is None else _read_only(mask)
        return self.fill_masks[key]


def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


class LookCache:
    """The station's last whole look (:class:`PreparedLook`); one shot at a time uses it."""

    def __init__(self):
        self._lock = threading.Lock()
        self._look: PreparedLook | None = None
        self.hits = 0
        self.misses = 0

    def get(self, key: tuple | None) -> PreparedLook | None:
        with self._lock:
            look = self._look if key is not None and self._look is not None and self._look.key == key else None
            if key is not None:
                if look is None:
                    self.misses += 1
                else:
                    self.hits += 1
            return look

    def put(self, look: PreparedLook) -> None:
        if not look.complete():
            raise ValueError("a look is kept only once every digital layer is made")
        with self._lock:
            self._look = look

    def clear(self) -> None:
        with self._lock:
            self._look = None


def scene_key(scene) -> tuple:
    """A scene's part of the key: a file (bundled name or path) by resolved path, size and
    modification time; a loaded scene by identity."""
    from app.render.scene import Scene, resolve_scene

    if isinstance(scene, Scene):
        return ("loaded", id(scene))
    path = Path(resolve_scene(scene)).resolve()
    stat = path.stat()
    return ("file", str(path), stat.st_size, stat.st_mtime_ns)


def look_key(request, station) -> tuple:
    """Everything a :class:`PreparedLook` depends on (module docstring)."""
    return (scene_key(request.scene), request.lens, request.output, request.near_m, request.far_m,
            request.antimoire, request.fidelity, request.performance.digital_render_bands, station.rig,
            tuple(station.display.size))


__all__ = ["LookCache", "PreparedLook", "look_key", "scene_key"]
