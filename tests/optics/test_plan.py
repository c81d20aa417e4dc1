"""Layer plans: the paper's experiment (Sec. 7 / EQUATIONS.md §6) reproduced, and the structure
every plan must have."""

import math

import pytest

from app.errors import InvalidParameterError
from app.optics import OutputFormat, Rig, VirtualLens, plan_layers
from app.optics.plan import antimoire_screen_blur_mm

PAPER_OUTPUT = OutputFormat(width_px=1203, height_px=800, sigma_px=5.0, ldot=0.25)


@pytest.mark.parametrize("focal, f_number, focus_m, near_m, expected", [
    (50.0, 1.8, 1.45, 1.2, 7),
    (50.0, 2.8, 1.45, 1.2, 5),
    (35.0, 1.4, 1.45, 1.2, 5),
    (50.0, 1.8, 2.2, 1.4, 6),
])
def test_paper_layer_counts(focal, f_number, focus_m, near_m, expected):
    plan = plan_layers(VirtualLens(focal, f_number, focus_m, 23.7), PAPER_OUTPUT, Rig(), near_m=near_m, far_m=math.inf)
    assert len(plan.layers) == expected
    assert plan.feasible, plan.infeasible_reasons()


def test_plan_structure():
    plan = plan_layers(VirtualLens(50, 1.8, 1.45, 23.7), PAPER_OUTPUT, Rig(), near_m=1.2)
    indices = [layer.index for layer in plan.layers]
    assert indices == list(range(indices[0], indices[0] + len(indices)))
    assert 0 in indices
    for a, b in zip(plan.layers, plan.layers[1:]):
        assert a.back_mm == pytest.approx(b.front_mm)          # layers tile depth without gaps
        assert a.front_mm < a.centre_mm < a.back_mm < a.transitive_end_mm
    last = plan.layers[-1]
    assert math.isinf(last.back_mm) and math.isinf(last.transitive_end_mm)
    assert plan.layers[0].front_mm <= plan.near_mm
    # Layer boundaries are where eq 4 says (l = index ± 0.5, transitive end index + 0.5 + ldot).
    for layer in plan.layers[:-1]:
        assert float(plan.layer_of(layer.front_mm)) == pytest.approx(layer.index - 0.5)
        assert float(plan.layer_of(layer.back_mm)) == pytest.approx(layer.index + 0.5)
        assert float(plan.layer_of(layer.transitive_end_mm)) == pytest.approx(layer.index + 0.75)
        assert layer.coc_px == pytest.approx(layer.index * 5.0)
    # Infinity is inside the last layer, and its blur is capped at infinity's.
    assert last.index - 0.5 <= plan.layer_of_infinity < last.index + 0.5
    assert last.coc_px == pytest.approx(min(last.index, plan.layer_of_infinity) * 5.0)


def test_in_focus_layer_gets_the_antimoire_blur():
    rig = Rig()
    plan = plan_layers(VirtualLens(50, 1.8, 1.45, 23.7), PAPER_OUTPUT, rig, near_m=1.2)
    focused = next(layer for layer in plan.layers if layer.index == 0)
    assert focused.coc_px == 0
    assert focused.screen_blur_mm == pytest.approx(antimoire_screen_blur_mm(rig))
    assert 0.6 * rig.screen_pitch_mm < focused.screen_blur_mm < 0.62 * rig.screen_pitch_mm
    exact = plan_layers(VirtualLens(50, 1.8, 1.45, 23.7), PAPER_OUTPUT, rig, near_m=1.2, antimoire=False)
    assert next(layer for layer in exact.layers if layer.index == 0).screen_blur_mm == 0


def test_infeasible_layers_are_reported_not_nan():
    # A very fast long lens wants more blur than this rig's lens can make.
    plan = plan_layers(VirtualLens(200, 1.0, 1.45, 23.7), PAPER_OUTPUT, Rig(), near_m=1.0)
    assert not plan.feasible
    reasons = plan.infeasible_reasons()
    assert reasons and all("screen px" in r for r in reasons)
    bad = [layer for layer in plan.layers if not layer.feasible]
    assert all(layer.focus.focus_mm is None for layer in bad)
    data = plan.to_json()
    assert data["feasible"] is False and any(layer["reason"] for layer in data["layers"])


def test_closed_scene_plan():
    plan = plan_layers(VirtualLens(50, 1.8, 1.45, 23.7), PAPER_OUTPUT, Rig(), near_m=1.2, far_m=3.0)
    assert plan.layers[-1].index == math.floor(float(plan.layer_of(3000.0)) + 0.5)


@pytest.mark.parametrize("kwargs, words", [
    (dict(near_m=0.01), "inside the virtual lens"),
    (dict(near_m=2.0, far_m=1.0), "nearer than"),
    (dict(near_m=float("nan")), "NaN"),
    (dict(near_m="x"), "numbers"),
])
def test_bad_depth_ranges(kwargs, words):
    with pytest.raises(InvalidParameterError, match=words):
        plan_layers(VirtualLens(50, 1.8, 1.45, 23.7), PAPER_OUTPUT, Rig(), **kwargs)


@pytest.mark.parametrize("make, words", [
    (lambda: VirtualLens(0, 1.8, 1.45), "focal_mm"),
    (lambda: VirtualLens(50, -1, 1.45), "f_number"),
    (lambda: VirtualLens(50, 1.8, 0.04), "inside the focal length"),
    (lambda: OutputFormat(width_px=0), "width_px"),
    (lambda: OutputFormat(width_px=10.5), "width_px"),
    (lambda: OutputFormat(ldot=2), "ldot"),
    (lambda: Rig(sensor_to_screen_mm=150), "4 x"),
    (lambda: Rig(screen_pitch_mm=float("inf")), "screen_pitch_mm"),
])
def test_bad_descriptions_name_the_value(make, words):
    with pytest.raises(InvalidParameterError, match=words):
        make()


def test_too_many_layers_refused():
    with pytest.raises(InvalidParameterError, match="layers"):
        plan_layers(VirtualLens(50, 1.0, 1.45, 23.7), OutputFormat(sigma_px=0.01), Rig(), near_m=0.2)


def _coc_px(depth_mm, lens, output):
    """Eq 3 by the peers' own function (signed COC radius, output px): the independent truth."""
    import numpy as np

    from app.render.peers import coc_px_from_depth

    return float(coc_px_from_depth(np.array([[depth_mm]], np.float32), lens, output)[0, 0])


def test_a_layer_is_photographed_at_its_content_s_blur_weighted_by_its_light():
    """content_weights: a layer holding one plane is photographed at that plane's COC (eq 3), not at
    its centre's; of two planes in one layer the brighter decides, even on fewer pixels; the
    centre's COC stays in centre_coc_px, a digital layer and a layer with nothing in it keep it."""
    import numpy as np

    lens = VirtualLens(50, 1.8, 1.45, 23.7)
    rig = Rig()
    plain = plan_layers(lens, PAPER_OUTPUT, rig, near_m=1.2)
    layer = next(item for item in plain.layers if item.index == 2)
    # A bright plane a quarter of a layer behind layer 2's centre, a dimmer one a fifth in front.
    from app.optics.thin_lens import distance_of_layer_mm

    optics = dict(focal_mm=lens.focal_mm, aperture_mm=lens.aperture_mm, focus_mm=lens.focus_mm,
                  sigma_mm=plain.sigma_mm)
    behind, in_front = (float(distance_of_layer_mm(value, **optics)) for value in (2.25, 1.8))
    depth = np.full((40, 60), 1250.0)                  # the near end (layer 0's range) everywhere else
    depth[:, 40:] = np.inf                              # the background, in the last layer
    depth[0:10, 0:40] = behind                          # 400 px, bright
    depth[10:40, 0:40] = in_front                       # 1200 px, dim
    light = np.full((40, 60, 3), 0.05)
    light[0:10, 0:40] = 2.0
    weights = plan_layers(lens, PAPER_OUTPUT, rig, near_m=1.2, depth_mm=depth, content_weights=light.mean(axis=2))
    unweighted = plan_layers(lens, PAPER_OUTPUT, rig, near_m=1.2, depth_mm=depth,
                             content_weights=np.ones((40, 60)))
    by_index = {item.index: item for item in weights.layers}
    assert by_index[2].coc_px == pytest.approx(_coc_px(behind, lens, PAPER_OUTPUT), rel=1e-4)
    assert by_index[2].centre_coc_px == pytest.approx(layer.coc_px)
    # Unweighted, the larger, dimmer plane is the median.
    assert {item.index: item for item in unweighted.layers}[2].coc_px == pytest.approx(
        _coc_px(in_front, lens, PAPER_OUTPUT), rel=1e-4)
    # The screen blur and the focus follow the content's COC.
    assert abs(by_index[2].screen_blur_mm) > abs(layer.screen_blur_mm)
    # A layer with nothing in the pin-hole view keeps its centre's COC (layer 1 here).
    assert by_index[1].coc_px == pytest.approx(1 * 5.0) and by_index[1].centre_coc_px is None
    # The last layer holds the background at infinity: infinity's COC.
    assert weights.layers[-1].coc_px == pytest.approx(_coc_px(math.inf, lens, PAPER_OUTPUT), rel=1e-4)
    # Layer 0 (near end, 1.25 m) is digital under 6 px here and keeps its centre's COC.
    digital = plan_layers(lens, PAPER_OUTPUT, rig, near_m=1.2, depth_mm=depth, content_weights=light.mean(axis=2),
                          digital_coc_px=1.0)
    zero = next(item for item in digital.layers if item.index == 0)
    assert zero.digital and zero.coc_px == 0.0 and zero.centre_coc_px is None
    assert json_roundtrip_has_centre(weights)
    with pytest.raises(InvalidParameterError, match="content_weights"):
        plan_layers(lens, PAPER_OUTPUT, rig, near_m=1.2, depth_mm=depth, content_weights=np.ones((4, 4)))


def json_roundtrip_has_centre(plan) -> bool:
    """The plan's JSON (what ``python -m app plan --json`` prints) names both COCs where they differ."""
    import json

    layers = json.loads(json.dumps(plan.to_json()))["layers"]
    return any(item["centre_coc_px"] is not None and item["coc_px"] != item["centre_coc_px"] for item in layers)
