"""A minimal sd_notify(3) client: tell systemd the kiosk is ready and still alive.

Protocol (systemd's ``sd_notify``): one datagram per message, sent on an ``AF_UNIX``
``SOCK_DGRAM`` socket to the address in ``$NOTIFY_SOCKET``; the payload is newline-separated
``KEY=VALUE`` assignments (``READY=1``, ``WATCHDOG=1``, ``STATUS=...``). An address starting
with ``@`` names Linux's abstract socket namespace (the ``@`` stands for a leading NUL byte).

Outside systemd (a developer's shell, tests, the virtual rig) ``$NOTIFY_SOCKET`` is unset and
every call here does nothing and returns ``False``: callers never need to ask first.

The watchdog (``WatchdogSec=`` in ``system/systemd/bokeh-booth-kiosk.service``): systemd puts
the interval in ``$WATCHDOG_USEC`` (microseconds) and the process it expects pings from in
``$WATCHDOG_PID``. In the kiosk the unit's main process is ``bokeh-booth session`` and this application is its
child, so ``$WATCHDOG_PID`` holds our *parent's* pid; the unit has ``NotifyAccess=all`` so that
systemd accepts our messages. :func:`watchdog_interval_s` therefore accepts ``$WATCHDOG_PID``
equal to our pid or our parent's. Ping at half the interval or more often (systemd's advice).

Units: intervals are seconds (float), as everywhere else in the product.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

from app.errors import InvalidParameterError

__all__ = ["notify", "ready", "watchdog_ping", "watchdog_interval_s", "status"]

_log = logging.getLogger(__name__)


def _socket_address(raw: str) -> str | bytes | None:
    """The ``sendto`` address for a ``$NOTIFY_SOCKET`` value, or None if unusable."""
    if raw.startswith("@"):
        # Abstract namespace: a leading NUL, no file system entry, no terminating NUL.
        return b"\0" + raw[1:].encode()
    if raw.startswith("/"):
        return raw
    # Other schemes (newer systemd's "vsock:...") are not used on the appliance.
    return None


def notify(state: str, *, environ: Mapping[str, str] | None = None) -> bool:
    """Send ``state`` (e.g. ``"READY=1"``) to systemd.

    Returns True when the datagram was sent, False when not under systemd (no
    ``$NOTIFY_SOCKET``, or an address this client does not speak) or when sending failed
    (logged: a lost ping must not take the kiosk down; systemd's watchdog is the judge).
    ``environ`` defaults to ``os.environ``; tests pass their own.
    """
    if not isinstance(state, str) or not state.strip():
        raise InvalidParameterError(f"sd_notify state must be a non-empty string, got {state!r}")
    env = os.environ if environ is None else environ
    raw = env.get("NOTIFY_SOCKET", "")
    if not raw:
        return False
    address = _socket_address(raw)
    if address is None:
        _log.warning("NOTIFY_SOCKET=%r is not an AF_UNIX address; not notifying", raw)
        return False
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
            sock.sendto(state.encode(), address)
    except OSError as e:
        _log.warning("sd_notify %r to %r failed: %s", state, raw, e)
        return False
    return True


def ready(*, environ: Mapping[str, str] | None = None) -> bool:
    """Tell systemd start-up is complete (``Type=notify`` units count as started from here)."""
    return notify("READY=1", environ=environ)


def watchdog_ping(*, environ: Mapping[str, str] | None = None) -> bool:
    """Tell systemd the application is alive (resets the ``WatchdogSec=`` timer)."""
    return notify("WATCHDOG=1", environ=environ)


def status(text: str, *, environ: Mapping[str, str] | None = None) -> bool:
    """Show a one-line status in ``systemctl status`` (newlines would end the assignment)."""
    return notify("STATUS=" + text.replace("\n", " "), environ=environ)


def watchdog_interval_s(*, environ: Mapping[str, str] | None = None) -> float | None:
    """The watchdog interval systemd expects pings within, in seconds; None if no watchdog.

    None when ``$WATCHDOG_USEC`` is unset, not a positive integer, or when ``$WATCHDOG_PID``
    names a process other than this one or its parent (the watchdog is someone else's: a
    grandchild inheriting the environment must not keep a hung kiosk alive).
    """
    env = os.environ if environ is None else environ
    raw_usec = env.get("WATCHDOG_USEC", "")
    if not raw_usec:
        return None
    try:
        usec = int(raw_usec)
    except ValueError:
        _log.warning("WATCHDOG_USEC=%r is not an integer; watchdog ignored", raw_usec)
        return None
    if usec <= 0:
        _log.warning("WATCHDOG_USEC=%r is not positive; watchdog ignored", raw_usec)
        return None
    raw_pid = env.get("WATCHDOG_PID", "")
    if raw_pid:
        try:
            pid = int(raw_pid)
        except ValueError:
            _log.warning("WATCHDOG_PID=%r is not an integer; watchdog ignored", raw_pid)
            return None
        if pid not in (os.getpid(), os.getppid()):
            return None
    return usec / 1_000_000
