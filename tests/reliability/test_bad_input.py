"""Bad input from outside the program: hostile or broken glTF scenes (written here, byte by byte),
broken look presets and configuration files, and a camera that delivers damaged or wrong-size
pictures. Each must end in the product's error class with a message that names the problem;
nothing may crash, hang, allocate what a file merely declares, or read outside a scene's folder;
and what was loaded before (the defaults, the bundled looks) must be unaffected.
"""

from __future__ import annotations

import io
import json
import math
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from app import config as configuration
from app.errors import (CameraError, ConfigError, InvalidParameterError,
                        SceneError)
from app.optics.presets import LOOKS_FILE, load_looks
from app.render.scene import load_scene
from app.shoot.events import ShotFailed
from app.shoot.kiosk_job import shoot_and_save
from app.shoot.session import ShotRequest
from tests.reliability.conftest import (OUTPUT, SENSOR, SMALL_RIG, GalleryState, InjectAt, assert_gallery_intact,
                                        quick_request)

# ----------------------------------------------------------------------------- glTF scenes
# A minimal valid scene: one quad 3 m in front of a camera at the origin. Buffer: 4 float32 VEC3
# positions (48 bytes) then 6 uint32 indices (24 bytes).
QUAD = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]], np.float32)
QUAD_INDICES = np.array([0, 3, 2, 0, 2, 1], np.uint32)


def base_scene() -> tuple[dict, bytearray]:
    blob = bytearray(QUAD.tobytes() + QUAD_INDICES.tobytes())
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0, 1], "extras": {"focus_m": 3.0}}],
        "nodes": [{"mesh": 0, "translation": [0.0, 0.0, -3.0]}, {"camera": 0}],
        "cameras": [{"type": "perspective", "perspective": {"yfov": 0.5, "znear": 0.05, "zfar": 100.0}}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "buffers": [{"uri": "scene.bin", "byteLength": len(blob)}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48},
                        {"buffer": 0, "byteOffset": 48, "byteLength": 24}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3"},
                      {"bufferView": 1, "componentType": 5125, "count": 6, "type": "SCALAR"}],
    }
    return doc, blob


def write_scene(folder: Path, doc: dict, blob: bytes | None, *, name: str = "scene.gltf") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    if blob is not None and not (folder / "scene.bin").is_symlink():
        (folder / "scene.bin").write_bytes(bytes(blob))
    path = folder / name
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


def png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def png_declaring(width: int, height: int) -> bytes:
    """A well-formed PNG header declaring ``width``×``height`` RGB pixels, with one tiny IDAT: what
    a decompression bomb looks like before it is decoded."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", zlib.compress(b"\0" * 64))
            + png_chunk(b"IEND", b""))


def with_texture(doc: dict, blob: bytearray, image: dict) -> None:
    doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    doc["meshes"][0]["primitives"][0]["material"] = 0
    doc["textures"] = [{"source": 0}]
    doc["images"] = [image]


def embed(doc: dict, blob: bytearray, data: bytes) -> int:
    """Append ``data`` to the buffer as a new bufferView; return its index."""
    while len(blob) % 4:
        blob.append(0)
    doc["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
    blob += data
    doc["buffers"][0]["byteLength"] = len(blob)
    return len(doc["bufferViews"]) - 1


def _set(path: str, value):
    def mutate(doc, blob, folder):
        *parents, last = path.split(".")
        target = doc
        for key in parents:
            target = target[int(key)] if key.isdigit() else target[key]
        target[int(last) if last.isdigit() else last] = value
    return mutate


def _position(vertex: int, value: float):
    def mutate(doc, blob, folder):
        struct.pack_into("<f", blob, 12 * vertex + 4, value)
    return mutate


def _index(slot: int, value: int):
    def mutate(doc, blob, folder):
        struct.pack_into("<I", blob, 48 + 4 * slot, value)
    return mutate


def _symlinked_buffer(doc, blob, folder):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scene.bin").symlink_to("/etc/passwd")


def _deep_nodes(depth: int):
    def mutate(doc, blob, folder):
        doc["nodes"] = [{"children": [i + 1]} for i in range(depth)] + [{"mesh": 0, "translation": [0, 0, -3]}]
        doc["nodes"].append({"camera": 0})
        doc["scenes"][0]["nodes"] = [0, depth + 1]
    return mutate


def _texture_png(data_for: callable):
    def mutate(doc, blob, folder):
        with_texture(doc, blob, {"bufferView": embed(doc, blob, data_for()), "mimeType": "image/png"})
    return mutate


def _gif() -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", (4, 4)).save(buffer, format="GIF")
    return buffer.getvalue()


def _texture_uri(uri: str):
    def mutate(doc, blob, folder):
        with_texture(doc, blob, {"uri": uri})
    return mutate


HOSTILE_SCENES = [
    ("huge declared vertex count", _set("accessors.0.count", 2**40), r"more than 3000000 vertices"),  # counted before reading
    ("huge declared index count", _set("accessors.1.count", 10**12), r"more than 2000000 triangles"),
    ("count beyond its buffer view", _set("accessors.0.count", 5000), r"needs 60000 bytes.*\(broken buffer\)"),
    ("buffer shorter than declared", _set("buffers.0.byteLength", 2**33), r"less than its byteLength.*broken buffer"),
    ("buffer view past the buffer", _set("bufferViews.1.byteOffset", 10**9), r"past the end of its buffer"),
    ("negative byte offset", _set("bufferViews.0.byteOffset", -8),
     r"bufferViews\[0\].byteOffset must be a non-negative integer"),
    ("stride smaller than an element", _set("bufferViews.0.byteStride", 4), r"byteStride 4 is smaller than an element"),
    ("unknown component type", _set("accessors.0.componentType", 5130), r"unknown componentType"),
    ("sparse accessor", _set("accessors.0.sparse", {"count": 1, "indices": {}, "values": {}}), r"sparse accessors"),
    ("index out of range", _index(4, 70_000), r"index 70000 out of range for 4 vertices"),
    ("reference to a missing accessor", _set("meshes.0.primitives.0.attributes.POSITION", 99),
     r"accessors\[99\], which does not exist"),
    ("negative reference", _set("meshes.0.primitives.0.attributes.POSITION", -1),
     r"attributes.POSITION must be a non-negative integer, got -1"),
    ("NaN position", _position(1, math.nan), r"POSITION contains NaN"),
    ("infinite position", _position(2, math.inf), r"POSITION contains NaN or infinity"),
    ("absurd translation", _set("nodes.0.translation", [0.0, 0.0, -1e300]), r"beyond ±1e\+06 m"),
    ("NaN in a node's scale", _set("nodes.0.scale", [math.nan, 1.0, 1.0]), r"nodes\[0\].scale\[0\] must be a finite number, got nan"),
    ("node cycle", _set("nodes.0.children", [0]), r"appears twice"),
    ("300 nested nodes", _deep_nodes(300), r"deeper than 256"),
    ("buffer at /etc/passwd", _set("buffers.0.uri", "/etc/passwd"), r"outside the scene's folder"),
    ("buffer climbing out of the folder", _set("buffers.0.uri", "../../../../../../etc/passwd"),
     r"outside the scene's folder"),
    ("percent-encoded climb", _set("buffers.0.uri", "%2e%2e/%2e%2e/%2e%2e/%2e%2e/%2e%2e/etc/passwd"),
     r"outside the scene's folder"),
    ("file: URI", _set("buffers.0.uri", "file:///etc/passwd"), r"not a relative file path \(a file: URI\)"),
    ("buffer symlinked to /etc/passwd", _symlinked_buffer, r"outside the scene's folder"),
    ("texture at /etc/passwd", _texture_uri("/etc/passwd"), r"images\[0\] uri '/etc/passwd' is an absolute path, outside"),
    ("PNG declaring 100000×100000 px", _texture_png(lambda: png_declaring(100_000, 100_000)),
     r"images\[0\] cannot be decoded \(DecompressionBombError: Image size \(10000000000 pixels\)"),
    ("PNG declaring 8192×8192 px (64 Mpx)", _texture_png(lambda: png_declaring(8192, 8192)), r"larger than the limit"),
    ("truncated PNG", _texture_png(lambda: png_declaring(16, 16)[:40]), r"images\[0\] cannot be decoded"),
    ("GIF texture", _texture_png(_gif), r"images\[0\] is GIF, not PNG or JPEG"),
    ("broken data URI", _texture_uri("data:image/png;base64"), r"broken data URI"),
]


@pytest.mark.parametrize("name, mutate, message", HOSTILE_SCENES, ids=[c[0] for c in HOSTILE_SCENES])
def test_hostile_scene_is_refused_with_a_message_naming_the_problem(tmp_path, audit_log, name, mutate, message):
    doc, blob = base_scene()
    folder = tmp_path / "scene"
    mutate(doc, blob, folder)
    path = write_scene(folder, doc, blob)
    with audit_log.recording():
        with pytest.raises(SceneError, match=message):
            load_scene(path)
    outside = [p for p in audit_log.opened_paths() if not Path(p).resolve().is_relative_to(folder.resolve())]
    assert outside == [], f"opened outside the scene's folder: {outside}"


def test_the_unmodified_base_scene_loads(tmp_path):
    """The hostile files above differ from this valid one only in what each case changes."""
    doc, blob = base_scene()
    scene = load_scene(write_scene(tmp_path, doc, blob))
    assert scene.triangle_count == 2 and scene.focus_m == 3.0
    np.testing.assert_allclose(scene.bounds_m()[0], [-1, -1, -3])


def _glb(doc: dict, blob: bytes) -> bytes:
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(blob), 0x004E4942) + blob
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def _glb_doc():
    doc, blob = base_scene()
    del doc["buffers"][0]["uri"]
    return doc, bytes(blob)


HOSTILE_FILES = [
    ("JSON nested 100 000 deep", lambda: b"[" * 100_000 + b"]" * 100_000, "scene.gltf", r"not a valid glTF"),
    ("not UTF-8", lambda: b"\xff\xfe{\x00}", "scene.gltf", r"not a valid glTF"),
    ("GLB header longer than the file", lambda: _glb(*_glb_doc())[:-16], "scene.glb", r"truncated"),
    ("GLB chunk past the end", lambda: (lambda d: d[:12] + struct.pack("<I", 10**9) + d[16:])(_glb(*_glb_doc())),
     "scene.glb", r"runs past the end of the file"),
    ("GLB version 1", lambda: (lambda d: d[:4] + struct.pack("<I", 1) + d[8:])(_glb(*_glb_doc())), "scene.glb",
     r"GLB version 1 is not supported"),
    ("glTF 1.0 document", lambda: json.dumps({"asset": {"version": "1.0"}}).encode(), "scene.gltf",
     r"glTF version '1.0' is not supported"),
]


@pytest.mark.parametrize("name, data, file_name, message", HOSTILE_FILES, ids=[c[0] for c in HOSTILE_FILES])
def test_broken_scene_containers_are_refused(tmp_path, name, data, file_name, message):
    path = tmp_path / file_name
    path.write_bytes(data())
    with pytest.raises(SceneError, match=message):
        load_scene(path)


def test_a_valid_glb_of_the_same_scene_loads(tmp_path):
    path = tmp_path / "scene.glb"
    path.write_bytes(_glb(*_glb_doc()))
    assert load_scene(path).triangle_count == 2


def test_a_hostile_scene_in_a_shot_request_fails_the_shot_and_the_station_shoots_again(tmp_path, station, scene,
                                                                                      gl_context, gallery):
    doc, blob = base_scene()
    doc["buffers"][0]["uri"] = "/etc/passwd"
    events = []
    before = GalleryState.of(gallery)
    with pytest.raises(SceneError, match="outside the scene's folder"):
        shoot_and_save(station, ShotRequest(scene=write_scene(tmp_path, doc, blob), lens=quick_request(scene).lens,
                                            output=OUTPUT), gallery, on_event=events.append, gl_context=gl_context)
    assert isinstance(events[-1], ShotFailed) and "outside the scene's folder" in events[-1].operator_message
    assert station.camera.captures == 0
    shoot_and_save(station, quick_request(scene), gallery, gl_context=gl_context)
    assert_gallery_intact(gallery, before, new_entries=1)


# ------------------------------------------------------------------------------------ looks

def _looks_file(tmp_path, looks, **top) -> Path:
    path = tmp_path / "looks.json"
    path.write_text(json.dumps({"schema_version": 1, "looks": looks, **top}), encoding="utf-8")
    return path


GOOD_LOOK = {"id": "test", "name": "Test", "description": "A test look", "focal_mm": 50.0, "f_number": 2.8,
             "sensor_width_mm": 23.7}

BROKEN_LOOKS = [
    ("unknown key", [{**GOOD_LOOK, "iso": 100}], r"looks\[0\]: unknown keys \['iso'\]"),
    ("missing key", [{k: v for k, v in GOOD_LOOK.items() if k != "f_number"}], r"looks\[0\]: f_number is missing"),
    ("number as a string", [{**GOOD_LOOK, "f_number": "2.8"}], r"f_number must be float, got '2.8'"),
    ("boolean for a number", [{**GOOD_LOOK, "focal_mm": True}], r"focal_mm must be float, got True"),
    ("negative focal length", [{**GOOD_LOOK, "focal_mm": -50.0}], r"focal_mm must be a positive number, got -50.0"),
    ("NaN f-number", [{**GOOD_LOOK, "f_number": math.nan}], r"f_number must be a positive number, got nan"),
    ("infinite sensor", [{**GOOD_LOOK, "sensor_width_mm": math.inf}], r"sensor_width_mm must be a positive number"),
    ("duplicate id", [GOOD_LOOK, GOOD_LOOK], r"looks\[1\]: duplicate id 'test'"),
    ("entry not an object", [GOOD_LOOK, "portrait"], r"looks\[1\] must be an object"),
    ("no looks", [], r"no looks defined"),
]


@pytest.mark.parametrize("name, looks, message", BROKEN_LOOKS, ids=[c[0] for c in BROKEN_LOOKS])
def test_broken_look_presets_are_refused_naming_the_entry_and_key(tmp_path, name, looks, message):
    bundled = load_looks()
    with pytest.raises(InvalidParameterError, match=message):
        load_looks(_looks_file(tmp_path, looks))
    assert load_looks() == bundled and LOOKS_FILE.is_file()       # the bundled looks are untouched


@pytest.mark.parametrize("text, message", [
    ("{not json", r"cannot read the looks"),
    (json.dumps({"schema_version": 2, "looks": [GOOD_LOOK]}), r"expected \{\"schema_version\": 1"),
    (json.dumps([GOOD_LOOK]), r"expected \{\"schema_version\": 1"),
])
def test_unreadable_look_files_are_refused(tmp_path, text, message):
    path = tmp_path / "looks.json"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(InvalidParameterError, match=message):
        load_looks(path)


@pytest.mark.parametrize("f_number, focal_mm, message", [
    (1e-4, 50.0, r"f_number = 0\.0001 is outside 0\.7\.\.64"),
    (1.8, 1e7, r"focal_mm = 10000000\.0 is outside 4\.\.1200"),
])
def test_absurd_look_values_are_refused_when_the_file_is_read(tmp_path, f_number, focal_mm, message):
    """An absurd but positive value is a typo: the looks file is refused when read, naming the
    entry, the key and the allowed range (before any visitor can choose it)."""
    with pytest.raises(InvalidParameterError, match=message):
        load_looks(_looks_file(tmp_path, [{**GOOD_LOOK, "f_number": f_number, "focal_mm": focal_mm}]))


# ---------------------------------------------------------------------------- configuration

def _config(tmp_path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


BROKEN_OVERRIDES = [
    ("unknown key", "[shot]\nsigma_pixels = 5.0\n", r"unknown key shot\.sigma_pixels"),
    ("unknown section", "[camera]\niso = 100\n", r"unknown section \[camera\]"),
    ("string for a number", "[shot]\nwidth_px = \"1203\"\n", r"width_px must be int, got '1203'"),
    ("float for an int", "[shot]\nwidth_px = 1203.5\n", r"width_px must be int, got 1203\.5"),
    ("boolean for a number", "[kiosk]\nidle_return_s = true\n", r"idle_return_s must be float, got True"),
    ("number for a boolean", "[shot]\nclean_plates = 1\n", r"clean_plates must be bool, got 1"),
    ("absurd output size", "[shot]\nwidth_px = 1000000000\n", r"width_px = 1000000000 is above the maximum 8192"),
    ("negative time", "[kiosk]\nidle_return_s = -1.0\n", r"idle_return_s = -1\.0 is below the minimum 10"),
    ("NaN", "[shot]\nsigma_px = nan\n", r"sigma_px must not be NaN"),
    ("infinity", "[shot]\nsigma_px = inf\n", r"sigma_px = inf is above the maximum 50"),
    ("unknown choice", "[devices]\ncamera = \"webcam\"\n", r"camera = 'webcam' is not one of"),
    ("a key as a section", "shot = 5\n", r"shot must be a section"),
    ("impossible rig", "[rig]\nsensor_to_screen_mm = 100.0\n", r"the \[rig\] section is inconsistent"),
    ("not TOML", "[shot\nwidth_px = 5\n", r"not valid TOML"),
    ("no schema_version", None, r"schema_version is missing"),
    ("a future schema_version", "@2", r"schema_version 2 is not 1"),
]


@pytest.mark.parametrize("name, body, message", BROKEN_OVERRIDES, ids=[c[0] for c in BROKEN_OVERRIDES])
def test_a_broken_operator_override_file_is_a_config_error_naming_file_and_key(tmp_path, name, body, message):
    system = _config(tmp_path, "system.toml", "schema_version = 1\n[shot]\nwidth_px = 1000\n")
    if body is None:
        text = "[shot]\nwidth_px = 900\n"
    elif body.startswith("@"):
        text = f"schema_version = {body[1:]}\n"
    else:
        text = "schema_version = 1\n" + body
    override = _config(tmp_path, "override.toml", text)
    defaults_before = configuration.defaults()
    with pytest.raises(ConfigError, match=message) as caught:
        configuration.load([system, override])
    assert str(override) in str(caught.value)
    # Nothing global changed: the defaults, and what the system file alone gives.
    assert configuration.defaults() == defaults_before
    assert configuration.load([system]).get("shot", "width_px") == 1000


def test_a_binary_override_file_is_a_config_error(tmp_path):
    override = tmp_path / "override.toml"
    override.write_bytes(b"\x00\xff\xfe garbage \x89PNG")
    with pytest.raises(ConfigError, match=r"override\.toml: cannot be read"):
        configuration.load([override])


# ------------------------------------------------------------------------- camera pictures

@pytest.fixture(scope="module")
def gphoto2_station():
    """The virtual rig photographed through libgphoto2's virtual PTP camera and the real gphoto2
    backend: damaged files go through the real download and decoding."""
    from app.shoot.station import open_virtual_station

    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR, camera="gphoto2-virtual") as s:
        yield s


def _jpeg(height: int, width: int) -> bytes:
    import cv2

    ok, data = cv2.imencode(".jpg", np.full((height, width, 3), 90, np.uint8))
    assert ok
    return data.tobytes()


DAMAGED_PICTURES = [
    ("random bytes after a JPEG marker",
     lambda jpeg: b"\xff\xd8" + np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8).tobytes(),
     CameraError, r"could not decode the JPEG|is truncated: no end-of-image marker"),
    ("a download cut short and zero-filled",
     lambda jpeg: jpeg[:len(jpeg) * 6 // 10] + bytes(len(jpeg) - len(jpeg) * 6 // 10), CameraError,
     r"is truncated: no end-of-image marker"),
    ("not an image at all", lambda jpeg: b"<html>error</html>" * 50, CameraError, r"neither JPEG nor a known raw"),
    ("a picture of the wrong size", lambda jpeg: _jpeg(SENSOR[1] // 2, SENSOR[0] // 2), CameraError,
     r"a photo of shape \(200, 300, 3\) does not come from this camera \(600x400 RGB\)"),
]


@pytest.mark.parametrize("name, damage, error, message", DAMAGED_PICTURES, ids=[c[0] for c in DAMAGED_PICTURES])
def test_a_damaged_camera_picture_fails_the_shot_and_the_camera_works_again(gphoto2_station, scene, gl_context,
                                                                           gallery, monkeypatch, name, damage, error,
                                                                           message):
    """What the camera's card serves for one photo is replaced (the libgphoto2 virtual camera's
    file, written through the feed's own ``put_jpeg``): the download and decoding are the real
    backend's."""
    from app.hardware.camera.gphoto2_virtual import GphotoVirtualCameraFeed

    station = gphoto2_station
    original_put = GphotoVirtualCameraFeed.put
    armed = {"damage": False}

    def put(feed, frame_rgb, *, quality=None):
        size = original_put(feed, frame_rgb, quality=quality)
        if armed["damage"]:
            armed["damage"] = False
            feed.put_jpeg(damage(feed.file_path.read_bytes()[:size]))
        return size

    monkeypatch.setattr(GphotoVirtualCameraFeed, "put", put)
    before = GalleryState.of(gallery)
    events = InjectAt("capture shot_2", 1, lambda: armed.update(damage=True))
    with pytest.raises(error, match=message):
        shoot_and_save(station, quick_request(scene), gallery, on_event=events, gl_context=gl_context)
    assert isinstance(events.events[-1], ShotFailed)
    assert_gallery_intact(gallery, before)
    shoot_and_save(station, quick_request(scene), gallery, gl_context=gl_context)
    assert_gallery_intact(gallery, before, new_entries=1)


# ------------------------------------------------------------------------ stale calibration

@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """A station calibrated by the real procedure (about 60 photos), and its calibration folder."""
    from app.shoot.calibrate import calibrate
    from app.shoot.calibration_store import save_calibration
    from app.shoot.station import open_virtual_station

    folder = tmp_path_factory.mktemp("calibration")
    with open_virtual_station("ideal", rig=SMALL_RIG, sensor_px=SENSOR) as station:
        result = calibrate(station)
        save_calibration(folder, result.calibration, fingerprint=result.fingerprint, report=result.report)
        yield station, folder


def test_the_stored_calibration_passes_its_quick_check(calibrated):
    from app.shoot.calibrate import quick_check
    from app.shoot.calibration_store import load_calibration

    station, folder = calibrated
    stored = load_calibration(folder)
    assert quick_check(station, stored.calibration, fingerprint=stored.fingerprint).ok


def test_a_slipped_focus_coupling_makes_the_calibration_stale_until_rehomed(calibrated):
    from app.errors import CalibrationError
    from app.shoot.calibrate import quick_check
    from app.shoot.calibration_store import load_calibration

    station, folder = calibrated
    stored = load_calibration(folder)
    station.virtual.tic.lose_steps(150)          # the belt skipped: the Tic's count is off
    try:
        with pytest.raises(CalibrationError, match=r"the lens or its focus coupling has changed") as caught:
            quick_check(station, stored.calibration, fingerprint=stored.fingerprint)
        assert "calibrate" in caught.value.remedy
    finally:
        station.focus.home()                     # homing finds the switch again
    assert quick_check(station, stored.calibration, fingerprint=stored.fingerprint).ok


def test_a_moved_camera_fails_the_quick_check(calibrated):
    """The same rig after the camera was knocked (the realistic preset's misalignment)."""
    from app.errors import CalibrationError
    from app.shoot.calibrate import quick_check
    from app.shoot.calibration_store import load_calibration
    from app.shoot.station import open_virtual_station

    _, folder = calibrated
    stored = load_calibration(folder)
    with open_virtual_station("realistic", rig=SMALL_RIG, sensor_px=SENSOR) as knocked:
        with pytest.raises(CalibrationError, match=r"the camera or the display has moved|board is not where"):
            quick_check(knocked, stored.calibration, fingerprint=stored.fingerprint)


def _tamper(folder: Path, change) -> Path:
    import shutil

    copy = folder.parent / f"{folder.name}-tampered-{change.__name__}"
    shutil.copytree(folder, copy)
    change(copy)
    return copy


def _not_json(folder):
    (folder / "calibration.json").write_text("{ half a file")


def _gain_bytes_flipped(folder):
    gain = next(folder.glob("gain-*.npz"))
    data = bytearray(gain.read_bytes())
    data[len(data) // 2] ^= 0xFF
    gain.write_bytes(bytes(data))


def _gain_outside(folder):
    doc = json.loads((folder / "calibration.json").read_text())
    doc["gain"]["file"] = "../../etc/passwd"
    (folder / "calibration.json").write_text(json.dumps(doc))


def _newer_version(folder):
    doc = json.loads((folder / "calibration.json").read_text())
    doc["version"] = 99
    (folder / "calibration.json").write_text(json.dumps(doc))


def _homography_nan(folder):
    doc = json.loads((folder / "calibration.json").read_text())
    doc["camera_from_display"] = [[None, 0, 0], [0, 1, 0], [0, 0, 1]]
    (folder / "calibration.json").write_text(json.dumps(doc))


@pytest.mark.parametrize("change, message", [
    (_not_json, r"is damaged \(not JSON"), (_gain_bytes_flipped, r"gain map .* is damaged \(checksum differs\)"),
    (_gain_outside, r"gain file outside its folder"), (_newer_version, r"written by a newer version"),
    (_homography_nan, r"is damaged"),
])
def test_a_damaged_calibration_file_asks_for_recalibration(calibrated, change, message):
    from app.errors import CalibrationError
    from app.shoot.calibration_store import load_calibration

    _, folder = calibrated
    with pytest.raises(CalibrationError, match=message) as caught:
        load_calibration(_tamper(folder, change))
    assert "calibrate" in caught.value.remedy
    load_calibration(folder)                     # the original is untouched


def test_a_calibration_of_another_rig_is_refused(calibrated):
    from app.errors import CalibrationError
    from app.shoot.calibration_store import load_calibration

    _, folder = calibrated
    with pytest.raises(CalibrationError, match=r"made for another rig"):
        load_calibration(folder, fingerprint="0123456789abcdef")
