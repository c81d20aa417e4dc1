"""``python -m app reference``: the thin-lens ground truth from the command line, as a real subprocess."""

import numpy as np

from tests.test_cli_plan import run_app


def test_reference_command_renders_a_jittered_reference(tmp_path):
    """``reference --jitter`` writes the picture and its linear light; the jittered and the plain
    renders differ (sub-pixel detail and edges), with the same mean light to a few per cent."""
    common = ["reference", "--scene", "room-spheres", "--preset", "classic-50", "--width", "48", "--height", "32", "--samples", "16"]
    for name, extra in (("plain", []), ("jittered", ["--jitter"])):
        result = run_app(*common, *extra, "--out", str(tmp_path / f"{name}.png"),
                         "--out-linear", str(tmp_path / f"{name}.npy"))
        assert result.returncode == 0, result.stderr
        assert (tmp_path / f"{name}.png").stat().st_size > 0
    plain, jittered = np.load(tmp_path / "plain.npy"), np.load(tmp_path / "jittered.npy")
    assert plain.shape == jittered.shape == (32, 48, 3)
    assert not np.array_equal(plain, jittered)
    assert abs(float(jittered.mean()) / float(plain.mean()) - 1.0) < 0.05
