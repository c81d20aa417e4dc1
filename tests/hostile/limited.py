"""Run one ``python -m app …`` command as the station would, and measure it: its wall time and
its CPU time (user + system, all threads: ``getrusage``) from just after importing ``app.cli`` to
its exit, and its peak resident memory (the whole process, since its exec). Used by the issue-11 corpus as
``python -m tests.hostile.limited REPORT -- ARGS…``; REPORT receives ``wall_s cpu_s max_rss_bytes``
whatever happens. A traceback is printed as Python prints it (the tests look for one).
"""

from __future__ import annotations

import resource
import sys
import time


def _peak_rss_bytes() -> int:
    """This program's peak resident memory since its exec: /proc's VmHWM belongs to the address
    space, which exec replaces. (getrusage's ru_maxrss survives exec on Linux, so it would report
    the forking pytest process's size when that was larger: 3 GB after the UI tests.)"""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024      # kB
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def main() -> int:
    report, sep, *argv = sys.argv[1:]
    assert sep == "--"
    # The bound is the command's, not Python's: imports (numpy, OpenCV, Qt-free app modules) first.
    from app.cli import main as app_main

    start = time.monotonic()
    usage = resource.getrusage(resource.RUSAGE_SELF)
    cpu_start = usage.ru_utime + usage.ru_stime
    code = 70
    try:
        code = app_main(argv)
    finally:
        elapsed = time.monotonic() - start
        usage = resource.getrusage(resource.RUSAGE_SELF)
        rss = _peak_rss_bytes()
        with open(report, "w") as f:
            f.write(f"{elapsed} {usage.ru_utime + usage.ru_stime - cpu_start} {rss}\n")
    return code


if __name__ == "__main__":
    sys.exit(main())
