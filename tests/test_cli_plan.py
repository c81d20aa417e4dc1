"""``python -m app plan``: the command-line contract, run as a real subprocess."""

import json
import subprocess
import sys

import pytest

PAPER = ["--lens-mm", "50", "--f-number", "1.8", "--focus-m", "1.45", "--sensor-width-mm", "23.7",
         "--near-m", "1.2", "--far-m", "inf"]


def run_app(*args, env=None):
    return subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True, timeout=60, env=env)


def test_plan_json_contract():
    result = run_app("plan", *PAPER, "--json")
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    layers = data["layers"]
    assert [layer["index"] for layer in layers] == [-1, 0, 1, 2, 3, 4, 5]
    keys = {"index", "front_m", "centre_m", "back_m", "transitive_end_m", "coc_px", "physical_focus_m",
            "physical_focus_from_sensor_m", "scale", "feasible", "reason"}
    assert all(keys <= set(layer) for layer in layers)
    assert layers[-1]["transitive_end_m"] is None and layers[-1]["back_m"] is None
    assert layers[0]["front_m"] < 1.2 < layers[0]["back_m"]
    assert all(layer["feasible"] for layer in layers)
    for layer in layers:
        assert layer["physical_focus_from_sensor_m"] > layer["physical_focus_m"]


def test_plan_table_and_preset():
    result = run_app("plan", "--preset", "classic-50", "--focus-m", "1.45", "--near-m", "1.2")
    assert result.returncode == 0, result.stderr
    assert "7 layers" in result.stdout


def test_rig_flags_change_the_physical_focus():
    near = json.loads(run_app("plan", *PAPER, "--json", "--rig-distance-mm", "800").stdout)
    far = json.loads(run_app("plan", *PAPER, "--json", "--rig-distance-mm", "1500").stdout)
    assert near["layers"][0]["physical_focus_m"] != far["layers"][0]["physical_focus_m"]
    assert near["rig"]["sensor_to_screen_mm"] == 800


@pytest.mark.parametrize("args, words", [
    (["--lens-mm", "-50"], "--lens-mm"),
    (["--focus-m", "0.01"], "inside the focal length"),
    (["--far-m", "abc"], "--far-m"),
    (["--ldot", "3"], "--ldot"),
    (["--preset", "nope"], "unknown look"),
    (["--rig-distance-mm", "100"], "4 x"),
])
def test_bad_flags_exit_2_with_a_clear_message(args, words):
    result = run_app("plan", *PAPER, *args)
    assert result.returncode == 2
    assert words in result.stderr
    assert "Traceback" not in result.stderr


def test_incomplete_look():
    result = run_app("plan", "--near-m", "1.2")
    assert result.returncode == 2 and "--preset" in result.stderr


def test_version():
    result = run_app("--version")
    assert result.returncode == 0 and "bokeh-booth" in result.stdout
