"""Work in two halves at once (the rows of a frame, or two independent jobs): the calling thread
takes the first half, one helper thread the second. numpy's and OpenCV's loops let go of the
interpreter lock, so where a step keeps to one core (OpenCV's DFT, numpy's element-wise passes)
the second core works too, and the result is the same value for value."""

from __future__ import annotations

import concurrent.futures
from collections.abc import Callable

_HELPER: concurrent.futures.ThreadPoolExecutor | None = None


def in_two_halves(work: Callable[[int, int], None], rows: int) -> None:
    """``work(y0, y1)`` for rows ``[0, rows // 2)`` here and ``[rows // 2, rows)`` in the helper
    thread; returns when both are done (an error of the helper's half is raised here). ``work``
    writes disjoint rows and must not itself call this (the one helper would wait for itself)."""
    cut = rows // 2
    both_at_once(lambda: work(0, cut), lambda: work(cut, rows))


def helper() -> concurrent.futures.ThreadPoolExecutor:
    """The process's one helper thread (made at the first use and kept: a thread started per call
    costs more than the halves save on small frames). Its thread runs from this call on."""
    global _HELPER
    if _HELPER is None:
        _HELPER = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="second-half")
        _HELPER.submit(lambda: None).result()       # the executor starts its thread at a first job
    return _HELPER


def both_at_once(first: Callable[[], None], second: Callable[[], None]) -> None:
    """``first()`` here and ``second()`` in the helper thread at the same time; returns when both
    are done (an error of the helper's is raised here). Neither may itself call this."""
    later = helper().submit(second)
    try:
        first()
    finally:
        later.result()
