"""The look's scene-only work kept between shots (app.shoot.looks, issue 13): the next shot of the
same scene and look reuses it and makes the same picture, bit for bit, on the ideal rig (no noise);
another look, an edited scene file or a failed shot do not reuse what does not belong to them."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from app.optics import VirtualLens
from app.render.scene import load_scene, resolve_scene
from app.shoot.looks import LookCache, PreparedLook, look_key
from app.shoot.performance import PerformanceOptions
from app.shoot.session import ShotRequest, ShotSession

# The end-to-end shots' small rig (tests/shoot/test_session.py).
from tests.shoot.test_session import OUTPUT


def lens_for(scene, focus_m=None):
    return VirtualLens(50.0, 1.8, scene.focus_m if focus_m is None else focus_m, 23.7)


def shoot(station, gl_context, scene, *, keep_look=True, **request):
    request.setdefault("lens", lens_for(load_scene(scene) if isinstance(scene, str) else scene))
    # Plates photographed every shot: two shots then do the same things, photo for photo.
    request.setdefault("reuse_plates", False)
    # The digital layer made in line: blended in its turn whatever the machine's load, so that
    # pictures compare bit for bit (made on its own thread, a late one is blended in another
    # grouping: tests/shoot/test_digital_thread.py).
    performance = PerformanceOptions(keep_look=keep_look, digital_on_own_thread=False)
    session = ShotSession(station, ShotRequest(scene=scene, output=OUTPUT, performance=performance, **request),
                          gl_context=gl_context)
    return session, session.run()


def test_the_next_shot_of_a_look_reuses_its_work_and_makes_the_same_picture(station, scene, gl_context):
    first_session, first = shoot(station, gl_context, scene)
    assert not first.record["look_reused"]
    assert any(layer.digital for layer in first_session.plan.layers)     # the look has a digital layer to keep
    second_session, second = shoot(station, gl_context, scene)
    assert second.record["look_reused"] and station.looks.hits == 1
    steps = [t.step for t in second_session.timings]
    assert "digital layer kept" in steps and not any(step.startswith("render digital") for step in steps)
    assert second_session.plan is first_session.plan
    # Bit for bit: the kept work is exactly what the shot would have made.
    assert np.array_equal(second.image, first.image)
    assert np.array_equal(second.linear, first.linear)
    # Switched off, a shot makes its own, the same again.
    third_session, third = shoot(station, gl_context, scene, keep_look=False)
    assert not third.record["look_reused"] and "render digital" in [t.step for t in third_session.timings]
    assert np.array_equal(third.linear, first.linear)


def test_the_next_shot_of_a_look_estimates_with_what_the_last_one_measured(station, scene, gl_context):
    """The look's last shot leaves each photographed layer's host time (its render and its frames)
    and its highlight frames: the next shot's estimate takes them instead of the mean of the layers
    rendered so far and of what the pin-hole image suggests (app.shoot.timing)."""
    first_session, _ = shoot(station, gl_context, scene)
    look = station.looks.get(look_key(first_session.request, station))
    photographed = [n for n, layer in enumerate(first_session.plan.layers, start=1) if not layer.digital]
    assert sorted(look.render_s) == photographed and all(v > 0 for v in look.render_s.values())
    assert sorted(look.shot_brackets) == photographed
    assert look.shot_brackets == {n: first_session._bracket_exposures.get(n, ()) for n in photographed}
    steps = [t.step for t in first_session.timings]
    # The first render's set-up apart; each layer's frames after its render timed with it.
    assert steps.count("render set-up") == 1 and steps.count("render frames") == len(photographed)
    for number in photographed:
        layer = first_session.plan.layers[number - 1]
        render = [t.wall_s for t in first_session.timings if t.layer == layer.index and t.step in ("render", "render frames")]
        assert look.render_s[number] == pytest.approx(sum(render), abs=1e-6)
    second_session, second = shoot(station, gl_context, scene)
    assert second.record["look_reused"]
    assert second_session._timer.layer_render_s == first_session._render_s
    assert second_session._expected_brackets == {n for n, e in look.shot_brackets.items() if e}


def test_kept_arrays_are_read_only(station, scene, gl_context):
    shoot(station, gl_context, scene)
    look = station.looks.get(look_key(ShotRequest(scene=scene, lens=lens_for(scene), output=OUTPUT), station))
    assert look is not None and look.digital and look.fill_masks
    for colour, alpha in look.digital.values():
        with pytest.raises(ValueError):
            colour[0, 0, 0] = 1.0
        with pytest.raises(ValueError):
            alpha[0, 0] = 0.0
    for mask in look.fill_masks.values():
        if mask is not None:
            with pytest.raises(ValueError):
                mask[0, 0] = True


def test_another_look_is_made_anew_and_replaces_the_kept_one(station, scene, gl_context):
    shoot(station, gl_context, scene)
    other = lens_for(scene, focus_m=scene.focus_m * 1.5)
    session, result = shoot(station, gl_context, scene, lens=other)
    assert not result.record["look_reused"]
    # The kept look is now the other one's; the first look's key no longer finds it.
    assert station.looks.get(look_key(ShotRequest(scene=scene, lens=other, output=OUTPUT), station)) is not None
    assert station.looks.get(look_key(ShotRequest(scene=scene, lens=lens_for(scene), output=OUTPUT), station)) is None


def test_an_edited_scene_file_is_loaded_again(station, gl_context, tmp_path):
    path = tmp_path / "room.glb"
    shutil.copyfile(resolve_scene("room-spheres"), path)
    _, first = shoot(station, gl_context, str(path))
    _, again = shoot(station, gl_context, str(path))
    assert not first.record["look_reused"] and again.record["look_reused"]
    # The curator saves the file again (a new modification time): the kept look is not its.
    stat = path.stat()
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))
    _, edited = shoot(station, gl_context, str(path))
    assert not edited.record["look_reused"]


def test_a_shot_failing_before_its_digital_layer_keeps_nothing(station, scene, gl_context):
    from app.errors import CameraError

    station.virtual.camera.fail_at_capture = 0        # the first photo, before the in-focus layer
    with pytest.raises(CameraError):
        shoot(station, gl_context, scene)
    station.virtual.camera.fail_at_capture = None
    assert station.looks.get(look_key(ShotRequest(scene=scene, lens=lens_for(scene), output=OUTPUT), station)) is None
    session, result = shoot(station, gl_context, scene)
    assert not result.record["look_reused"]
    assert not session.plan.layers[0].digital           # so the failed shot had not made it yet


def test_the_cache_keeps_only_whole_looks():
    # Stand-ins for a LayerPlan and its layers: all the cache reads of them is each layer's index
    # and whether it is digital.
    class Layer:
        def __init__(self, index, digital):
            self.index, self.digital = index, digital

    class Plan:
        layers = [Layer(0, False), Layer(1, True)]

    look = PreparedLook(("k",), scene=None, plan=Plan())
    cache = LookCache()
    with pytest.raises(ValueError):
        cache.put(look)
    look.keep_digital(Plan.layers[1], np.zeros((2, 2, 3), np.float32), np.zeros((2, 2), np.float32))
    cache.put(look)
    assert cache.get(("k",)) is look and cache.get(("other",)) is None
    assert (cache.hits, cache.misses) == (1, 1)


def test_a_look_prepared_ahead_costs_its_shot_nothing_of_it_and_makes_the_same_picture(station, scene, gl_context):
    """The kiosk prepares the visitor's look while they look at the focus preview
    (ShotSession.prepare_look: no device is used); the shot then reuses all of it."""
    lens = lens_for(scene, focus_m=scene.focus_m * 1.2)
    _, cold = shoot(station, gl_context, scene, lens=lens, keep_look=False)
    captures = station.virtual.camera.captures
    request = ShotRequest(scene=scene, lens=lens, output=OUTPUT, reuse_plates=False)
    assert ShotSession(station, request, gl_context=gl_context).prepare_look()
    assert station.virtual.camera.captures == captures           # no photo taken
    assert not ShotSession(station, request, gl_context=gl_context).prepare_look()   # held already
    session, prepared = shoot(station, gl_context, scene, lens=lens)
    assert prepared.record["look_reused"]
    steps = [t.step for t in session.timings]
    assert "digital layer kept" in steps and not any(step.startswith("render digital") for step in steps)
    assert np.array_equal(prepared.linear, cold.linear)


def test_preparing_a_look_can_be_cancelled_and_keeps_nothing(station, scene, gl_context):
    import threading

    from app.errors import CancelledError

    cancel = threading.Event()
    cancel.set()
    request = ShotRequest(scene=scene, lens=lens_for(scene), output=OUTPUT)
    with pytest.raises(CancelledError):
        ShotSession(station, request, gl_context=gl_context, cancel=cancel).prepare_look()
    assert station.looks.get(look_key(request, station)) is None
