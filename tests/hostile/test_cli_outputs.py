"""Issue 11, classes 3, 4 and 7 through ``python -m app``: sizes and values the station cannot do,
and output files. Every refusal comes before the shot starts, in one line, with the exit status of
its kind (2 a bad value or path, 1 storage), no traceback, within the bounds below, and leaves
nothing at the output paths; a command's outputs are written all or none."""

from __future__ import annotations

import json
import os
import shutil
import subprocess

import pytest

from app.errors import InvalidParameterError, StorageError
from app.io.outputs import OutputSet
from tests.hostile.harness import assert_refused, run_app

BOUND_S = 30.0                 # a refusal comes before the shot: imports, the scene, the check
BOUND_BYTES = 1536 * 2**20
QUICK = ["shoot", "--scene", "room-spheres", "--lens-mm", "50", "--f-number", "16", "--width", "120",
         "--height", "80", "--sensor-px", "300x200", "--no-plates", "--quiet"]
SHOT_BOUND_S = 300.0


def refused(tmp_path, args, *, code=2, names, outputs=()):
    outcome = run_app(args, tmp_path=tmp_path, bound_s=BOUND_S)
    assert_refused(outcome, code=code, names=names, bound_s=BOUND_S, bound_bytes=BOUND_BYTES, outputs=outputs)


@pytest.mark.parametrize("flags, names", [
    (["--width", "16384", "--height", "16384"], "width_px = 16384 is above the maximum 8192"),
    (["--width", "8192", "--height", "8192"], "MiB of render targets"),
    (["--sigma-px", "1e308"], "sigma_px = 1e+308 is above the maximum 50"),
    (["--sigma-px", "50.5"], "above the maximum 50"),
    (["--lens-mm", "1e-300"], "focal_mm = 1e-300 is outside what a lens can be"),
    (["--f-number", "1e308"], "f_number"),
    (["--seed", "-1"], "a seed is an integer from 0"),
    (["--focus-m", "1e300"], "is infinity for any lens: give inf"),
    (["--far-m", "1e300"], "is infinity for any lens: give inf"),
])
def test_sizes_and_values_the_station_cannot_do_are_refused_before_the_shot(tmp_path, flags, names):
    out = tmp_path / "pic.png"
    refused(tmp_path, [*QUICK, *flags, "--out", str(out)], names=names,
            outputs=[out, out.with_suffix(".json")])


def test_an_unrelated_record_file_is_not_replaced_without_force(tmp_path):
    folder = tmp_path / "dir"
    folder.mkdir()
    unrelated = folder / "package.json"
    unrelated.write_text('{"name": "someone else\'s package"}')
    out = folder / "package.png"
    refused(tmp_path, [*QUICK, "--out", str(out)], names="is not a shot record of this program", outputs=[out])
    assert unrelated.read_text() == '{"name": "someone else\'s package"}'
    outcome = run_app([*QUICK, "--out", str(out), "--force"], tmp_path=tmp_path, bound_s=SHOT_BOUND_S)
    assert outcome.code == 0, outcome.stderr[-2000:]
    assert json.loads(unrelated.read_text())["software"]["name"] == "bokeh-booth" and out.is_file()
    # An earlier shot record of this program is replaced by the next shot without --force.
    outcome = run_app([*QUICK, "--out", str(out)], tmp_path=tmp_path, bound_s=SHOT_BOUND_S)
    assert outcome.code == 0, outcome.stderr[-2000:]


@pytest.mark.parametrize("case", ["bad linear extension", "record is a folder", "out is a folder", "in /proc",
                                  "folder is a file", "out is a FIFO"])
def test_bad_output_paths_are_refused_before_the_shot(tmp_path, case):
    out, linear = tmp_path / "pic.png", tmp_path / "pic.npy"
    args = [*QUICK, "--out", str(out), "--out-linear", str(linear)]
    names = {"bad linear extension": "write .npy", "record is a folder": "is a folder, not a file",
             "out is a folder": "is a folder, not a file", "in /proc": "/proc is not a place for pictures",
             "folder is a file": "is a file, not a folder", "out is a FIFO": "exists and is not a regular file"}[case]
    checked = [out, out.with_suffix(".json"), linear]
    if case == "bad linear extension":
        args[-1] = str(tmp_path / "pic.txt")
    elif case == "record is a folder":
        out.with_suffix(".json").mkdir()
        checked = [out, linear]
    elif case == "out is a folder":
        out.mkdir()
        checked = [out.with_suffix(".json"), linear]
    elif case == "in /proc":
        args[args.index("--out") + 1] = "/proc/bokeh/pic.png"
        checked = [linear]
    elif case == "folder is a file":
        (tmp_path / "afile").write_text("x")
        out = tmp_path / "afile" / "pic.png"
        args[args.index("--out") + 1] = str(out)
        checked = [linear]
    elif case == "out is a FIFO":
        os.mkfifo(out)
        checked = [out.with_suffix(".json"), linear]
    refused(tmp_path, args, names=names, outputs=checked)


@pytest.mark.parametrize("case, names", [("a file", "is not a folder"), ("not empty", "already holds files")])
def test_a_layers_folder_that_is_a_file_or_holds_files_is_refused_before_the_shot(tmp_path, case, names):
    layers, out = tmp_path / "layers", tmp_path / "pic.png"
    if case == "a file":
        layers.write_text("x")
    else:
        layers.mkdir()
        (layers / "layer+0-bg1.png").write_bytes(b"an earlier shot's photo")
    refused(tmp_path, [*QUICK, "--layers-out", str(layers), "--out", str(out)], names=names,
            outputs=[out, out.with_suffix(".json")])
    assert case == "a file" or (layers / "layer+0-bg1.png").read_bytes() == b"an earlier shot's photo"


def test_two_outputs_on_one_file_are_refused(tmp_path):
    outputs = OutputSet()
    target = tmp_path / "one.npy"
    os.symlink("one.npy", tmp_path / "two.npy")
    outputs.add("--a", target, suffixes=(".npy",))
    outputs.add("--b", tmp_path / "two.npy", suffixes=(".npy",))
    with pytest.raises(InvalidParameterError, match="are the same file"):
        outputs.check()


@pytest.fixture
def tiny_filesystem(tmp_path):
    """A 64 KiB tmpfs (the shot's PNG fits, its linear .npy does not), if this process may mount."""
    folder = tmp_path / "tiny"
    folder.mkdir()
    if not shutil.which("mount") or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(folder)],
                                                   capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], check=True)


def test_a_full_disk_leaves_none_of_the_outputs(tmp_path, tiny_filesystem):
    out, linear = tiny_filesystem / "pic.png", tiny_filesystem / "pic.npy"
    outcome = run_app([*QUICK, "--out", str(out), "--out-linear", str(linear)], tmp_path=tmp_path,
                      bound_s=SHOT_BOUND_S)
    assert_refused(outcome, code=1, names="the disk is full", bound_s=SHOT_BOUND_S, bound_bytes=BOUND_BYTES,
                   outputs=[out, out.with_suffix(".json"), linear])
    assert os.listdir(tiny_filesystem) == []


def test_a_read_only_folder_is_refused_before_the_shot(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(folder)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        refused(tmp_path, [*QUICK, "--out", str(folder / "sub" / "pic.png")], names="read-only file system")
    finally:
        subprocess.run(["umount", str(folder)], check=True)


def test_a_failed_rename_puts_back_what_was_there(tmp_path, monkeypatch):
    first, second = tmp_path / "a.png", tmp_path / "a.json"
    first.write_bytes(b"the earlier picture")
    outputs = OutputSet()
    outputs.add("--out", first, suffixes=(".png",))
    outputs.add("--record", second, suffixes=(".json",), named=False, what="")
    second.write_text('{"software": {"name": "bokeh-booth"}}')
    outputs.check()
    real_replace, calls = os.replace, []

    def failing_replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(StorageError, match="disk is full"):
        outputs.write({first: b"the new picture", second: b'{"software": {"name": "bokeh-booth"}, "new": 1}'})
    monkeypatch.setattr(os, "replace", real_replace)
    assert first.read_bytes() == b"the earlier picture"
    assert second.read_text() == '{"software": {"name": "bokeh-booth"}}'
    assert sorted(os.listdir(tmp_path)) == ["a.json", "a.png"]
