"""Run one ``python -m app …`` command as the station would, and measure it: its wall time and
its CPU time (user + system, all threads: ``getrusage``) from just after importing ``app.cli`` to
its exit, and its peak resident memory (the whole process). Used by the issue-11 corpus as
``python -m tests.hostile.limited REPORT -- ARGS…``; REPORT receives ``wall_s cpu_s max_rss_bytes``
whatever happens. A traceback is printed as Python prints it (the tests look for one).
"""

from __future__ import annotations

import resource
import sys
import time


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
        rss = usage.ru_maxrss * 1024    # Linux: KiB
        with open(report, "w") as f:
            f.write(f"{elapsed} {usage.ru_utime + usage.ru_stime - cpu_start} {rss}\n")
    return code


if __name__ == "__main__":
    sys.exit(main())
