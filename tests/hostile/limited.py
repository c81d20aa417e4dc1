"""Run one ``python -m app …`` command as the station would, and measure it: its wall time from
just before ``app.cli.main`` to its exit, and its peak resident memory (``getrusage``, the whole
process). Used by the issue-11 corpus as ``python -m tests.hostile.limited REPORT -- ARGS…``;
REPORT receives ``seconds max_rss_bytes`` whatever happens. A traceback is printed as Python
prints it (the tests look for one).
"""

from __future__ import annotations

import resource
import sys
import time


def main() -> int:
    report, sep, *argv = sys.argv[1:]
    assert sep == "--"
    start = time.monotonic()
    code = 70
    try:
        from app.cli import main as app_main

        code = app_main(argv)
    finally:
        elapsed = time.monotonic() - start
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024    # Linux: KiB
        with open(report, "w") as f:
            f.write(f"{elapsed} {rss}\n")
    return code


if __name__ == "__main__":
    sys.exit(main())
