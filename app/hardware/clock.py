"""Clocks that device actions take their time from.

Every device action has a duration. On real hardware the duration is whatever the device takes;
on the virtual rig it is *modelled* (display settle, motor motion, capture, download) and spent on
a clock:

- :class:`RealClock` is the wall clock (real devices, and demos of the virtual rig in real time);
- :class:`VirtualClock` advances instantly by the modelled duration (tests, benchmarks), so that
  a shot's duration on real hardware is predicted without waiting for it.

Both keep going forward only, and both are safe to share between threads.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import threading
import time


class Clock(ABC):
    """Interface: ``now()`` in seconds (monotonic) and ``sleep(seconds)``."""

    #: ``now()`` is the host's time (a real station); False where it is modelled (the virtual clock,
    #: in real time or not: it reports the modelled time while the host may take longer).
    host_time = True

    @abstractmethod
    def now(self) -> float:
        ...

    @abstractmethod
    def sleep(self, seconds: float) -> None:
        ...

    def wait_until(self, when: float, *, host_deadline: float | None = None) -> None:
        """Wait until ``now()`` reaches ``when``: the end of a device action that began earlier
        (a download, a display's settle) and ran on while the caller did other things.
        ``host_deadline`` (``time.monotonic()``): when the action ends on the host, where that is
        known; a clock whose ``now()`` is the host's (:attr:`host_time`) has it in ``when``."""
        self.sleep(when - self.now())


class RealClock(Clock):
    """The host's monotonic clock; ``sleep`` really waits."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class VirtualClock(Clock):
    """A clock that advances by the modelled duration without waiting.

    ``realtime=True`` makes it also wait for that duration on the host (demos), while still
    reporting the modelled time, so the two kinds of run record the same timings.
    """

    host_time = False

    def __init__(self, start: float = 0.0, *, realtime: bool = False):
        self._now = float(start)
        self._lock = threading.RLock()
        self.realtime = realtime
        self._timers: list[list] = []   # [due, interval, callback]
        # Real time: the host's time when the modelled clock last moved, and its reading then.
        self._anchor = (time.monotonic(), self._now)

    def now(self) -> float:
        with self._lock:
            return self._now

    def sleep(self, seconds: float) -> None:
        if seconds <= 0:
            return
        if self.realtime:
            time.sleep(seconds)
        self.advance(seconds)

    def wait_until(self, when: float, *, host_deadline: float | None = None) -> None:
        """In real time, an action that began when the modelled clock last moved ends ``when - then``
        after that on the host too: the host's computing meanwhile (rendering while a photo
        downloads) overlaps the wait instead of adding to it, as on the real station.
        ``host_deadline`` (``time.monotonic()``): where the action's own start on the host is known
        (a download starts at its exposure's end), it ends then on the host, however long the host
        computed after the modelled clock last moved (the modelled clock stands still while the host
        renders; a real download does not)."""
        with self._lock:
            seconds = when - self._now
            wall_then, model_then = self._anchor
        if seconds <= 0:
            return
        if self.realtime:
            delay = (host_deadline if host_deadline is not None else wall_then + (when - model_then)) - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        self.advance(seconds)

    def advance(self, seconds: float) -> None:
        """Move time forward (same as ``sleep`` but never waits), firing the periodic timers that
        fall due on the way, each at its own time."""
        if seconds < 0:
            raise ValueError(f"a clock only goes forward, got advance({seconds})")
        with self._lock:
            target = self._now + seconds
        while True:
            with self._lock:
                due = min(self._timers, key=lambda t: t[0], default=None)
                if due is None or due[0] > target:
                    self._now = max(self._now, target)
                    self._anchor = (time.monotonic(), self._now)
                    return
                self._now = max(self._now, due[0])
                due[0] += due[1]
                callback = due[2]
            callback()

    def call_every(self, interval_s: float, callback) -> object:
        """Call ``callback()`` every ``interval_s`` of virtual time (what a background thread does on a
        real clock: a device's heartbeat). Returns a handle for :meth:`cancel_timer`."""
        if not interval_s > 0:
            raise ValueError(f"a timer interval must be positive, got {interval_s}")
        timer = [self.now() + interval_s, interval_s, callback]
        with self._lock:
            self._timers.append(timer)
        return timer

    def cancel_timer(self, handle) -> None:
        with self._lock:
            if handle in self._timers:
                self._timers.remove(handle)
