"""Issue 11, classes 1 and 2: hostile scene files (tests/hostile/scene_corpus.py builds them).

Every case is refused with a SceneError naming the problem, in one line; files that would exhaust
the station go through ``python -m app plan`` in a process of their own, which must exit 1 with
that line, no traceback, within LOAD_SECONDS and LOAD_BYTES (10 s, 1.5 GB: the issue's bound for
"any scene accepted or refused"), measured inside the process (tests/hostile/limited.py: CPU
seconds, wall time at most 6x, peak RSS). The
largest scenes the budget accepts are loaded and planned within the same bounds.
"""

from __future__ import annotations

import os
import time

import pytest

from app.errors import SceneError
from app.render import gltf_checks
from app.render.gltf_checks import LOAD_BYTES, LOAD_SECONDS
from app.render.scene import load_scene
from tests.hostile import scene_corpus as corpus
from tests.hostile.harness import assert_refused, run_app

PLAN = ["plan", "--lens-mm", "50", "--f-number", "2.8"]


def _refused_in_process(path, words: str) -> None:
    start = time.monotonic()
    with pytest.raises(SceneError) as info:
        load_scene(path)
    assert time.monotonic() - start <= LOAD_SECONDS
    message = str(info.value)
    assert "\n" not in message and words.lower() in message.lower(), message


@pytest.mark.parametrize("index", range(len(corpus.MALFORMED)), ids=[case[0] for case in corpus.MALFORMED])
def test_malformed_values_are_refused_naming_the_value(tmp_path, index):
    _refused_in_process(corpus.malformed(tmp_path, index), corpus.MALFORMED[index][2])


@pytest.mark.parametrize("field", ["buffer", "image"])
@pytest.mark.parametrize("kind, words", [("fifo", "a FIFO"), ("directory", "a directory"),
                                         ("device", "a character device"), ("link out", "outside the scene's folder")])
def test_only_regular_files_inside_the_folder_are_opened(tmp_path, kind, words, field):
    try:
        path = corpus.not_a_file(tmp_path, kind, field=field)
    except PermissionError:
        pytest.skip("this machine does not let the test create a device node")
    _refused_in_process(path, words)


def test_a_link_inside_the_folder_to_a_file_inside_it_is_followed(tmp_path):
    doc, blob = corpus.base_scene()
    path = corpus.write(tmp_path, doc, blob)
    os.rename(tmp_path / "scene.bin", tmp_path / "real.bin")
    os.symlink("real.bin", tmp_path / "scene.bin")
    assert load_scene(path).triangle_count == 2


@pytest.mark.parametrize("case, make, words", [
    ("FIFO buffer", lambda f: corpus.not_a_file(f, "fifo"), "a FIFO"),
    ("JSON nested 100 000 deep", corpus.deep_json, "not valid JSON"),
    ("300 000 primitives in 3 meshes", lambda f: corpus.with_primitives(f, 300_000), "primitives declared"),
    ("30 000 primitives in 3 meshes", lambda f: corpus.with_primitives(f, 30_000), "mesh primitives placed"),
    ("99 990 node instances", lambda f: corpus.with_instances(f, 99_990), "mesh primitives placed"),
    ("24 textures of 4096²", lambda f: corpus.with_textures(f, 24, 4096), "textures of"),
    ("one 4096² texture", lambda f: corpus.with_textures(f, 1, 4096), "textures of"),
    ("2 000 quads each covering the picture", lambda f: corpus.with_instances(f, 2000, scale=1.0), "times over"),
])
def test_scenes_that_would_exhaust_the_station_are_refused_in_bounds(tmp_path, case, make, words):
    path = make(tmp_path / "scene")
    outcome = run_app([*PLAN, "--scene", str(path)], tmp_path=tmp_path, bound_s=LOAD_SECONDS)
    assert_refused(outcome, code=1, names=words, bound_s=LOAD_SECONDS, bound_bytes=LOAD_BYTES)
    assert "SceneError" in outcome.stderr


@pytest.mark.parametrize("case, make", [
    ("two 2048² textures (the texture budget)", lambda f: corpus.with_textures(f, 2, 2048)),
    ("instances at the budget", lambda f: corpus.with_instances(f, gltf_checks.MAX_PRIMITIVE_INSTANCES)),
])
def test_the_largest_accepted_scenes_load_and_plan_in_bounds(tmp_path, case, make):
    path = make(tmp_path / "scene")
    outcome = run_app([*PLAN, "--scene", str(path)], tmp_path=tmp_path, bound_s=LOAD_SECONDS)
    assert outcome.code == 0, outcome.stderr[-2000:]
    assert "layers, front-most first" in outcome.stdout
    assert outcome.within(LOAD_SECONDS) and outcome.max_rss_bytes <= LOAD_BYTES, (
        outcome.cpu_seconds, outcome.seconds, outcome.max_rss_bytes)


def test_one_more_instance_than_the_budget_is_refused(tmp_path):
    _refused_in_process(corpus.with_instances(tmp_path, gltf_checks.MAX_PRIMITIVE_INSTANCES + 1),
                        f"more than {gltf_checks.MAX_PRIMITIVE_INSTANCES} mesh primitives placed")


def test_instances_of_one_material_are_one_draw(gl_context, tmp_path):
    from app.optics import OutputFormat, VirtualLens
    from app.render.layers import LayerRenderer

    scene = load_scene(corpus.with_instances(tmp_path, 500))
    assert len(scene.parts) == 500
    with LayerRenderer(gl_context, scene, OutputFormat(64, 48), VirtualLens(50, 2.8, 3.0, 36.0), msaa=0) as r:
        assert len(r._draws) == 1
        colour, depth = r.render_pinhole()
    assert (depth < 1e9).any()       # the batched draw still puts the quads in the picture
