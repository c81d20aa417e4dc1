"""Persisting calibrations: exact round trips, refusal of damaged, foreign or newer files, and a
failed write that leaves the previous calibration intact."""

import errno
import json

import numpy as np
import pytest

from app.compose.photometry import CameraResponse
from app.errors import CalibrationError, StorageError
from app.io import atomic
from app.hardware.virtual.lens import LensModel
from app.optics import Rig
from app.optics.physical import focus_for_distance_from_sensor_mm
from app.shoot.calibrate import focus_map_from_distance_pairs
from app.shoot.calibration import MeasuredFocusMap, RigCalibration, ThinLensFocusMap
from app.shoot.calibration_store import CALIBRATION_FILE, load_calibration, save_calibration

RIG = Rig(screen_width_px=480, screen_height_px=270, screen_pitch_mm=1.032)


def measured_calibration(seed: int = 0) -> RigCalibration:
    """A calibration with every kind of content: a measured table, a gain map, a curved response."""
    lens = LensModel()
    pairs = []
    for distance in (500.0, 900.0, 2000.0):
        u_f = focus_for_distance_from_sensor_mm(distance, focal_mm=lens.focal_mm)
        pairs.append((distance, lens.extension_for_focus_mm(u_f) * lens.steps_per_mm + 6))
    focus_map = focus_map_from_distance_pairs(pairs, RIG, backlash_steps=11.5, max_steps=4401)
    rng = np.random.default_rng(seed)
    gain = (0.8 + 0.05 * rng.random((40, 60))).astype(np.float32)
    h = np.array([[1.45, 0.01, 3.2], [-0.012, 1.45, 7.1], [1e-6, -2e-6, 1.0]]) + rng.normal(0, 1e-3, (3, 3))
    h[2, 2] = 1.0
    return RigCalibration(camera_from_display=h, response=CameraResponse.gamma(2.2 + 0.1 * seed), gain=gain,
                          black_level=0.0029, focus_map=focus_map, source="measured",
                          extra={"camera_size": [60, 40], "standard_steps": 1678.2, "not_a_number": float("nan")})


def test_round_trip_is_exact(tmp_path):
    calibration = measured_calibration()
    path = save_calibration(tmp_path, calibration, fingerprint="abc123", report={"rms": 0.1})
    assert path == tmp_path / CALIBRATION_FILE
    stored = load_calibration(tmp_path, fingerprint="abc123")
    loaded = stored.calibration
    np.testing.assert_array_equal(loaded.camera_from_display, calibration.camera_from_display)
    np.testing.assert_array_equal(loaded.response.lut, calibration.response.lut)
    np.testing.assert_array_equal(loaded.gain, calibration.gain)
    assert loaded.black_level == calibration.black_level
    assert isinstance(loaded.focus_map, MeasuredFocusMap)
    np.testing.assert_array_equal(loaded.focus_map.coc_px, calibration.focus_map.coc_px)
    assert loaded.focus_map.backlash_steps == 11.5
    assert loaded.calibration_id == calibration.calibration_id
    for focus_m in (0.6, 1.0, 3.0):
        assert loaded.focus_map.steps_for_focus_mm(focus_m * 1000) == calibration.focus_map.steps_for_focus_mm(focus_m * 1000)
    assert stored.version == 1 and stored.fingerprint == "abc123" and stored.report == {"rms": 0.1}
    assert stored.created.endswith("+00:00")
    assert loaded.extra["not_a_number"] is None      # NaN is not JSON: stored as null


def test_scalar_gain_and_thin_lens_map_round_trip(tmp_path):
    calibration = RigCalibration(camera_from_display=np.eye(3), response=CameraResponse.srgb(), gain=0.85,
                                 black_level=1 / 350, focus_map=ThinLensFocusMap(50.0, 600.0, 12, 4401))
    save_calibration(tmp_path, calibration, fingerprint="f")
    loaded = load_calibration(tmp_path).calibration
    assert loaded.gain == 0.85 and loaded.focus_map == calibration.focus_map
    assert not list(tmp_path.glob("gain-*.npz"))


def test_a_calibration_for_another_rig_is_refused(tmp_path):
    save_calibration(tmp_path, measured_calibration(), fingerprint="one")
    with pytest.raises(CalibrationError, match="another rig.*one.*two") as caught:
        load_calibration(tmp_path, fingerprint="two")
    assert "calibrate" in str(caught.value)


def test_missing_damaged_and_newer_files_ask_for_recalibration(tmp_path):
    with pytest.raises(CalibrationError, match="no calibration"):
        load_calibration(tmp_path / "nothing-here")
    save_calibration(tmp_path, measured_calibration(), fingerprint="f")
    path = tmp_path / CALIBRATION_FILE
    document = json.loads(path.read_text())

    path.write_text(path.read_text()[:200])
    with pytest.raises(CalibrationError, match="damaged"):
        load_calibration(tmp_path)

    path.write_text(json.dumps({**document, "version": 99}))
    with pytest.raises(CalibrationError, match="newer"):
        load_calibration(tmp_path)

    path.write_text(json.dumps({**document, "response_lut": [[0.0] * 10]}))
    with pytest.raises(CalibrationError, match="damaged.*3×256"):
        load_calibration(tmp_path)

    path.write_text(json.dumps(document))
    gain_file = tmp_path / document["gain"]["file"]
    data = bytearray(gain_file.read_bytes())
    data[-30] ^= 0xFF
    gain_file.write_bytes(bytes(data))
    with pytest.raises(CalibrationError, match="checksum"):
        load_calibration(tmp_path)
    gain_file.unlink()
    with pytest.raises(CalibrationError, match="missing"):
        load_calibration(tmp_path)


def test_saving_again_replaces_the_gain_file(tmp_path):
    save_calibration(tmp_path, measured_calibration(0), fingerprint="f")
    first = {p.name for p in tmp_path.glob("gain-*.npz")}
    save_calibration(tmp_path, measured_calibration(1), fingerprint="f")
    second = {p.name for p in tmp_path.glob("gain-*.npz")}
    assert len(first) == len(second) == 1 and first != second
    np.testing.assert_array_equal(load_calibration(tmp_path).calibration.gain, measured_calibration(1).gain)


def test_a_failed_write_leaves_the_previous_calibration(tmp_path, monkeypatch):
    old = measured_calibration(0)
    save_calibration(tmp_path, old, fingerprint="f")
    real_write = atomic._os_write

    def disk_full_for_json(fd, data):
        # Stands in for a disk that fills up while the JSON is written (after the new gain file).
        if bytes(data[:1]) == b"{":
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_write(fd, data)

    monkeypatch.setattr(atomic, "_os_write", disk_full_for_json)
    with pytest.raises(StorageError, match="disk is full"):
        save_calibration(tmp_path, measured_calibration(1), fingerprint="f")
    monkeypatch.setattr(atomic, "_os_write", real_write)
    loaded = load_calibration(tmp_path).calibration
    np.testing.assert_array_equal(loaded.gain, old.gain)
    np.testing.assert_array_equal(loaded.response.lut, old.response.lut)
    assert not [p for p in tmp_path.iterdir() if atomic.is_temporary_name(p.name)]
