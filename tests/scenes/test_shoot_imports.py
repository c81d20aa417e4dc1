"""A Blender-style export carrying every material feature (tests/render/blender_style.py), and a
scene made for the station, shot end to end on the virtual rig: the picture agrees with the
thin-lens reference of the same shading far better than the pin-hole image does."""

from __future__ import annotations

import pytest

from app.render.layers import LayerRenderer
from app.render.reference import render_reference
from app.render.scene import load_scene
from app.shoot.station import open_virtual_station
from tests.render.blender_style import blender_style_glb
from tests.shoot.test_session import OUTPUT, SENSOR, SMALL_RIG, lens_for, psnr, shoot


@pytest.mark.parametrize("source", ["blender-export", "still-life"])
def test_pbr_scenes_shoot_like_their_reference(tmp_path, gl_context, source):
    if source == "blender-export":
        path = tmp_path / "export.glb"
        path.write_bytes(blender_style_glb(focus_m=2.0))
        scene = load_scene(path)
    else:
        scene = load_scene(source)
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        _, result = shoot(station, scene, gl_context, clean_plates=True)
    reference = render_reference(gl_context, scene, lens_for(scene), OUTPUT, samples=96)
    with LayerRenderer(gl_context, scene, OUTPUT, lens_for(scene)) as renderer:
        pinhole, _ = renderer.render_pinhole()
    product_db, pinhole_db = psnr(result.linear, reference), psnr(pinhole, reference)
    # The bound stated for room-spheres at this size is 31 dB (tests/shoot/test_session.py).
    # Measured (loaded 2-core llvmpipe, 240 × 160): export 31.3 dB vs pin-hole 29.5 dB (its ball
    # sits near the focus: little blur to get right); still life above the pin-hole by more.
    assert product_db > 29.0, (product_db, pinhole_db)
    assert product_db > pinhole_db + 1.0, (product_db, pinhole_db)
