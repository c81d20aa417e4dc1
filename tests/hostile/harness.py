"""The checks every issue-11 case ends with: the command exits with the status of its kind (2 a
usage or bad value, 1 a scene, storage or device failure), says so in one line naming the
problem, prints no traceback, stays within a time and memory bound, and leaves nothing at the
output paths it was given.

Time: the bound is on the command's CPU time (user + system, every thread), which a machine
shared by many test runs does not inflate, and its wall time may be at most WALL_FACTOR times the
bound (a hang or a wait shows there). Memory: the peak resident set of the process."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
# Process start and imports (numpy, OpenCV, moderngl) on a loaded 2-core machine: outside the
# bound the tests state, which is measured from inside the process.
STARTUP_ALLOWANCE_S = 60.0
WALL_FACTOR = 6.0


@dataclass
class Outcome:
    code: int
    stdout: str
    stderr: str
    seconds: float           # wall
    max_rss_bytes: int
    cpu_seconds: float = 0.0

    def within(self, bound_s: float) -> bool:
        return self.cpu_seconds <= bound_s and self.seconds <= WALL_FACTOR * bound_s


def run_app(args: list[str], *, tmp_path: Path, env: dict | None = None, input: str | None = None,
            bound_s: float) -> Outcome:
    report = tmp_path / f"limited-{os.getpid()}-{len(list(tmp_path.glob('limited-*')))}.txt"
    environment = {**os.environ, "PYTHONPATH": str(REPO), **(env or {})}
    proc = subprocess.run([sys.executable, "-m", "tests.hostile.limited", str(report), "--", *args],
                          cwd=REPO, env=environment, capture_output=True, text=True, input=input,
                          stdin=None if input is not None else subprocess.DEVNULL,
                          timeout=WALL_FACTOR * bound_s + STARTUP_ALLOWANCE_S)
    seconds, cpu, rss = report.read_text().split()
    report.unlink()
    return Outcome(proc.returncode, proc.stdout, proc.stderr, float(seconds), int(rss), float(cpu))


def _message_lines(stderr: str) -> list[str]:
    """stderr's lines, less argparse's usage block (``usage: …`` and its indented continuation)
    that precedes its one-line error for a bad flag."""
    lines, in_usage = [], False
    for line in stderr.splitlines():
        if line.startswith("usage: "):
            in_usage = True
            continue
        if in_usage and line.startswith(" "):
            continue
        in_usage = False
        if line.strip():
            lines.append(line)
    return lines


def assert_refused(outcome: Outcome, *, code: int, names: str, bound_s: float, bound_bytes: int,
                   outputs=()) -> None:
    """``outcome`` is a clean refusal: see the module docstring. ``names`` must appear in the line."""
    lines = _message_lines(outcome.stderr)
    assert "Traceback" not in outcome.stderr, outcome.stderr[-3000:]
    assert outcome.code == code, (outcome.code, outcome.stderr[-2000:])
    assert len(lines) == 1, outcome.stderr[-2000:]
    assert names.lower() in lines[0].lower(), lines[0]
    assert outcome.within(bound_s), (outcome.cpu_seconds, outcome.seconds, lines[0])
    assert outcome.max_rss_bytes <= bound_bytes, (outcome.max_rss_bytes, lines[0])
    for path in outputs:
        assert not Path(path).exists() and not Path(path).is_symlink(), f"{path} was written"
        leftovers = list(Path(path).parent.glob(f".{Path(path).name}*")) if Path(path).parent.is_dir() else []
        assert not leftovers, leftovers
