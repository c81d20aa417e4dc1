"""Scenes from a stick: inspection, the atomic import into the data partition, and the list's
rename / hide / remove, through the library and through ``python -m app scenes``.

Real parts: real files in temporary folders (the "stick" is a folder, as the gallery's export tests
use one), the real loader and renderer (EGL) for validation and the thumbnail. Faults are
injected at the one low-level read or write the copy goes through: an EIO from ``os.read`` after
the stick folder is deleted stands for the kernel's error when a USB stick is pulled; the gallery's
``_os_write`` stand-in writes what fits and then fails with ENOSPC, as a full disk does.
"""

from __future__ import annotations

import errno
import io
import json
import os

import numpy as np
import pytest
from PIL import Image

import app.io.atomic as atomic
import app.scenes.library as library_module
from app.cli import main as cli_main
from app.errors import SceneError, StorageError
from app.scenes.inspect import inspect_scene, suggested_focus_m
from app.scenes.library import SceneLibrary, scene_files_on, slug
from tests.render.blender_style import blender_style_glb


@pytest.fixture
def stick(tmp_path):
    folder = tmp_path / "stick"
    (folder / "museum").mkdir(parents=True)
    (folder / "museum" / "Apples.glb").write_bytes(blender_style_glb(focus_m=2.0))
    (folder / "glass.glb").write_bytes(blender_style_glb(blend=True))
    (folder / "notes.txt").write_text("not a scene")
    return folder


@pytest.fixture
def library(tmp_path):
    return SceneLibrary(tmp_path / "data" / "scenes")


def listing(lib: SceneLibrary) -> list[str]:
    return sorted(os.listdir(lib.root))


def test_the_stick_lists_its_scene_files(stick):
    assert sorted(p.relative_to(stick).as_posix() for p in scene_files_on(stick)) == \
        ["glass.glb", "museum/Apples.glb"]            # notes.txt is not a scene


def test_inspection_reports_validation_depth_focus_and_a_thumbnail(stick):
    good = inspect_scene(stick / "museum" / "Apples.glb")
    assert good.ok and good.focus_from_file and good.focus_m == pytest.approx(2.0)
    assert 1.0 < good.near_m < 2.0 and good.far_m == float("inf")     # the floor runs to the horizon
    assert good.triangles == 2308 and good.draw_calls == 3 and good.textures == 6
    thumb = np.asarray(Image.open(io.BytesIO(good.thumbnail_png)))
    assert thumb.shape == (213, 320, 3) and thumb.std() > 10          # a picture, not a blank
    assert "focus 2.00 m (from the file)" in good.summary()
    bad = inspect_scene(stick / "glass.glb")
    assert not bad.ok and "\n" not in bad.message and "alphaMode BLEND" in bad.message
    assert bad.summary().startswith("refused: ")


def test_suggested_focus_is_the_middle_of_the_picture():
    depth = np.full((100, 150), np.inf, np.float32)
    depth[40:61, 60:91] = 2500.0           # the subject in the middle
    depth[80:, :] = 1200.0                 # a nearer floor at the bottom
    assert suggested_focus_m(depth) == pytest.approx(2.5)
    depth[40:61, 60:91] = np.inf           # nothing in the middle: everything seen
    assert suggested_focus_m(depth) == pytest.approx(1.2)


def test_a_good_file_is_imported_atomically_and_listed(stick, library):
    entry = library.add(stick / "museum" / "Apples.glb")
    assert entry.name == "apples" and not entry.bundled and not entry.hidden
    assert entry.path.read_bytes() == (stick / "museum" / "Apples.glb").read_bytes()
    assert entry.thumbnail is not None and entry.thumbnail.stat().st_size > 1000
    assert entry.info["focus_m"] == pytest.approx(2.0) and entry.info["sha256"]
    assert "apples" in [e.name for e in library.visitor_entries()]
    assert listing(library) == ["apples"]                       # no temporary folder left
    # The stick can go: the scene lives in the data partition now.
    (stick / "museum" / "Apples.glb").unlink()
    from app.render.scene import load_scene

    assert load_scene(library.find("apples").path).triangle_count == 2308


def test_a_refused_file_never_reaches_the_list(stick, library):
    before = [e.name for e in library.entries()]
    with pytest.raises(SceneError, match=r"glass.glb refused: .*alphaMode BLEND"):
        library.add(stick / "glass.glb")
    with pytest.raises(SceneError, match="not a glTF scene"):
        library.add(stick / "notes.txt")
    assert [e.name for e in library.entries()] == before and listing(library) == []


def test_a_stick_pulled_mid_copy_leaves_the_list_as_it_was(stick, library, monkeypatch):
    monkeypatch.setattr(library_module, "_CHUNK", 4096)             # several reads per file
    real_read = os.read
    reads = []

    def pulled_after_two_chunks(fd, n):
        reads.append(n)
        if len(reads) == 3:
            import shutil

            shutil.rmtree(stick)
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        return real_read(fd, n)

    monkeypatch.setattr(library_module.os, "read", pulled_after_two_chunks)
    with pytest.raises(StorageError, match="went away while Apples.glb was copied"):
        library.add(stick / "museum" / "Apples.glb")
    assert listing(library) == [] and "apples" not in [e.name for e in library.entries()]


def test_a_file_that_shrinks_while_copied_is_not_imported(stick, library, monkeypatch):
    source = stick / "museum" / "Apples.glb"
    real_read = os.read
    calls = []

    def truncated_mid_copy(fd, n):     # a stick's file system dropping the tail as it goes away
        calls.append(n)
        if len(calls) == 1:
            return real_read(fd, 1000)
        return b""

    monkeypatch.setattr(library_module.os, "read", truncated_mid_copy)
    with pytest.raises(StorageError, match="changed size while it was copied"):
        library.add(source)
    assert listing(library) == []


def test_a_full_disk_leaves_no_partial_scene(stick, library, monkeypatch):
    room = [30_000]

    def full_disk(fd, data):
        if room[0] <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = min(len(data), room[0])
        room[0] -= n
        return os.write(fd, bytes(data[:n]))

    monkeypatch.setattr(atomic, "_os_write", full_disk)
    with pytest.raises(StorageError, match="disk is full"):
        library.add(stick / "museum" / "Apples.glb")
    assert listing(library) == []


def test_duplicate_names_are_refused(stick, library):
    library.add(stick / "museum" / "Apples.glb")
    with pytest.raises(SceneError, match="'apples' is already in the list"):
        library.add(stick / "museum" / "Apples.glb")
    with pytest.raises(SceneError, match="'fence' is already in the list"):      # a bundled scene's name
        library.add(stick / "museum" / "Apples.glb", name="Fence")
    second = library.add(stick / "museum" / "Apples.glb", name="apples 2")
    assert second.name == "apples-2"


def test_rename_hide_show_and_remove(stick, library):
    library.add(stick / "museum" / "Apples.glb", display_name="Apples")
    assert library.find("apples").display_name == "Apples"
    assert library.rename("apples", "  Apples   and pears ").display_name == "Apples and pears"
    library.set_hidden("apples", True)
    library.set_hidden("room-spheres", True)                         # a bundled test pattern, hidden
    visible = [e.name for e in library.visitor_entries()]
    assert "apples" not in visible and "room-spheres" not in visible and "fence" in visible
    assert library.rename("fence", "The fence").display_name == "The fence"
    library.set_hidden("room-spheres", False)
    assert "room-spheres" in [e.name for e in library.visitor_entries()]
    with pytest.raises(SceneError, match="bundled scene: it can be hidden, not removed"):
        library.remove("fence")
    library.remove("apples")
    assert "apples" not in [e.name for e in library.entries()]
    assert listing(library) == ["bundled.json"]
    with pytest.raises(SceneError, match="no scene named 'apples'"):
        library.remove("apples")


def test_crash_leftovers_are_cleared_and_incomplete_folders_never_listed(library):
    (library.root / ".apples.0123456789abcdef.import").mkdir()
    (library.root / "half").mkdir()
    (library.root / "half" / "half.glb").write_bytes(b"glTF")           # no scene.json: not complete
    reopened = SceneLibrary(library.root)
    assert ".apples.0123456789abcdef.import" not in os.listdir(reopened.root)
    assert "half" not in [e.name for e in reopened.entries()]


def test_a_gltf_with_external_files_is_copied_whole(tmp_path, library):
    """A .gltf whose buffer and one image are files beside it (in sub-folders, one name with a
    space): every file is copied to the same relative place, and the copy loads."""
    import struct

    data = blender_style_glb()
    length = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + length])
    binary = data[20 + length + 8:]
    folder = tmp_path / "src"
    (folder / "data").mkdir(parents=True)
    (folder / "textures").mkdir()
    view = doc["bufferViews"][doc["images"][0]["bufferView"]]
    (folder / "textures" / "base colour.png").write_bytes(binary[view["byteOffset"]:view["byteOffset"] + view["byteLength"]])
    doc["images"][0] = {"uri": "textures/base%20colour.png", "mimeType": "image/png"}
    (folder / "data" / "model.bin").write_bytes(binary[:doc["buffers"][0]["byteLength"]])
    doc["buffers"][0]["uri"] = "data/model.bin"
    (folder / "model.gltf").write_text(json.dumps(doc))
    entry = library.add(folder / "model.gltf")
    assert entry.path.name == "model.gltf"
    for relative in ("data/model.bin", "textures/base colour.png"):
        assert (entry.path.parent / relative).read_bytes() == (folder / relative).read_bytes()
    from app.render.scene import load_scene

    assert load_scene(entry.path).triangle_count == 2308


def test_the_command_line(stick, tmp_path, capsys):
    root = str(tmp_path / "lib")
    assert cli_main(["scenes", "--library", root, "add", str(stick / "museum" / "Apples.glb"),
                     "--display-name", "Bowl of apples"]) == 0
    assert cli_main(["scenes", "--library", root, "add", str(stick / "glass.glb")]) == 1
    err = capsys.readouterr().err
    assert "glass.glb refused" in err and "BLEND" in err
    assert cli_main(["scenes", "--library", root, "hide", "holiday"]) == 0
    capsys.readouterr()
    assert cli_main(["scenes", "--library", root, "list", "--visitor"]) == 0
    out = capsys.readouterr().out
    assert "apples" in out and "Bowl of apples" in out and "holiday" not in out
    assert cli_main(["scenes", "--library", root, "inspect", str(stick / "glass.glb")]) == 1
    assert "refused" in capsys.readouterr().out
    assert cli_main(["scenes", "--library", root, "remove", "apples"]) == 0
    capsys.readouterr()
    assert cli_main(["scenes", "--library", root, "list"]) == 0
    assert "apples" not in capsys.readouterr().out


def test_slugs():
    assert slug("Still Life (v2).glb") == "still-life-v2-glb"
    assert slug("  ") == "" and len(slug("x" * 100)) == 40
