"""Digital in-focus layers made on a thread of their own beside the photos
(``PerformanceOptions.digital_on_own_thread``, app.shoot.digital_thread): the same picture as made
in line, a failure or a cancel that ends the shot cleanly, the station usable after it."""

import threading

import numpy as np
import pytest

from app.errors import CancelledError, SceneError
from app.optics import VirtualLens
from app.shoot.events import PartialResult, ShotFailed, ShotProgress
from app.shoot.performance import PerformanceOptions
from app.shoot.session import ShotRequest, ShotSession

# The end-to-end shots' small rig (tests/shoot/test_session.py).
from tests.shoot.test_session import OUTPUT


def session_for(station, scene, gl_context, *, own_thread=True, events=None, cancel=None, keep_look=False):
    request = ShotRequest(scene=scene, lens=VirtualLens(50.0, 1.8, scene.focus_m, 23.7), output=OUTPUT,
                          reuse_plates=False,
                          performance=PerformanceOptions(keep_look=keep_look, digital_on_own_thread=own_thread))
    return ShotSession(station, request, on_event=events.append if events is not None else None, cancel=cancel,
                       gl_context=gl_context)


def test_a_digital_layer_made_on_its_own_thread_gives_the_picture_made_in_line(station, scene, gl_context,
                                                                               monkeypatch):
    """The thread's layer is made a second late (the test's only change to it), so that the
    layers behind it are photographed and blended first, into the segment after its held place."""
    import time

    import app.shoot.fidelity as fidelity
    from app.compose.shot_compositor import ShotCompositor

    made_in_line, reserve = fidelity.digital_layer, ShotCompositor.reserve_layer
    reserved = []

    def late(*args, **kwargs):
        if threading.current_thread().name.startswith("digital layers"):
            time.sleep(1.0)
        return made_in_line(*args, **kwargs)

    def counted(self):
        reserved.append(self)
        reserve(self)

    monkeypatch.setattr(fidelity, "digital_layer", late)
    monkeypatch.setattr(ShotCompositor, "reserve_layer", counted)
    results, sessions, events = {}, {}, {}
    for own_thread in (False, True):
        events[own_thread] = []
        sessions[own_thread] = session_for(station, scene, gl_context, own_thread=own_thread, events=events[own_thread])
        results[own_thread] = sessions[own_thread].run()
    plan = sessions[True].plan
    digital = [layer.index for layer in plan.layers if layer.digital]
    assert digital and not plan.layers[-1].digital      # photographed layers come after it: its place is held
    steps = {k: [t.step for t in s.timings] for k, s in sessions.items()}
    assert steps[False].count("render digital") == len(digital) and "render digital (own thread)" not in steps[False]
    assert steps[True].count("render digital (own thread)") == len(digital) and "render digital" not in steps[True]
    # Eq 22 blended in another grouping: the same picture to float rounding.
    np.testing.assert_allclose(results[True].linear, results[False].linear, rtol=1e-5, atol=1e-6)
    assert int(np.abs(results[True].image.astype(int) - results[False].image).max()) <= 1
    # Every layer's partial picture is shown either way, the last one the picture itself.
    partials = {k: [e for e in v if isinstance(e, PartialResult)] for k, v in events.items()}
    assert [p.layers_done for p in partials[True]] == list(range(1, len(plan.layers) + 1))
    np.testing.assert_array_equal(partials[True][-1].image, results[True].image)
    assert results[True].record["photos"] == results[False].record["photos"]
    assert len(reserved) == 1       # its place was held while the layers behind it were blended
    # Made late or not, the same grouping: the same picture bit for bit.
    monkeypatch.setattr(fidelity, "digital_layer", made_in_line)
    again = session_for(station, scene, gl_context).run()
    np.testing.assert_array_equal(again.linear, results[True].linear)


def test_a_digital_layer_failing_on_its_thread_fails_the_shot_and_the_station_goes_on(station, scene, gl_context,
                                                                                      monkeypatch):
    import app.shoot.fidelity as fidelity

    made_in_line = fidelity.digital_layer

    def failing(*args, **kwargs):
        raise SceneError("the scene's textures could not be read (injected)")

    monkeypatch.setattr(fidelity, "digital_layer", failing)
    events = []
    session = session_for(station, scene, gl_context, events=events)
    with pytest.raises(SceneError, match="injected"):
        session.run()
    assert isinstance(events[-1], ShotFailed) and "injected" in events[-1].operator_message
    assert not station.display.frame.any()          # the screen was left dark
    monkeypatch.setattr(fidelity, "digital_layer", made_in_line)
    result = session_for(station, scene, gl_context).run()
    assert result.image.shape == (160, 240, 3)


def test_a_cancelled_shot_stops_its_digital_thread(station, scene, gl_context):
    cancel = threading.Event()
    events = []

    def seen(event):
        events.append(event)
        if isinstance(event, ShotProgress) and event.photo_number >= 2:
            cancel.set()

    session = session_for(station, scene, gl_context, cancel=cancel)
    session.on_event = seen
    with pytest.raises(CancelledError):
        session.run()
    thread = session._digital_thread
    assert thread is not None and thread.join(60.0)        # it ended (and released its GL context)
    assert isinstance(events[-1], ShotFailed) and events[-1].cancelled
    result = session_for(station, scene, gl_context).run()
    assert result.image.shape == (160, 240, 3)


def test_a_digital_layer_made_on_its_own_thread_is_kept_with_the_look(station, scene, gl_context):
    first_session = session_for(station, scene, gl_context, keep_look=True)
    first = first_session.run()
    assert "render digital (own thread)" in [t.step for t in first_session.timings]
    second_session = session_for(station, scene, gl_context, keep_look=True)
    second = second_session.run()
    steps = [t.step for t in second_session.timings]
    assert second.record["look_reused"] and "digital layer kept" in steps
    assert not any(step.startswith("render digital") for step in steps)
    # The same layer; blended in its turn now, in another grouping before (float rounding).
    np.testing.assert_allclose(second.linear, first.linear, rtol=1e-5, atol=1e-6)
