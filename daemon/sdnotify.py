"""systemd's notify protocol (sd_notify(3)) without libsystemd: one datagram to $NOTIFY_SOCKET.

``Type=notify`` units learn "ready" from ``READY=1``; ``WatchdogSec=`` expects ``WATCHDOG=1``
at least every $WATCHDOG_USEC; ``STATUS=`` is shown by ``systemctl status``. Outside systemd
(no $NOTIFY_SOCKET) every function is a no-op returning False, so the daemon calls them
unconditionally.

Sending never blocks: the socket is non-blocking and a full or absent receiver drops the
message (a notification is advisory; blocking the control loop on it would not be).
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Mapping


def _address(env: Mapping[str, str]) -> str | bytes | None:
    path = env.get("NOTIFY_SOCKET", "")
    if not path:
        return None
    if path.startswith("@"):
        return b"\0" + path[1:].encode()  # Linux abstract socket namespace
    if path.startswith("/"):
        return path
    return None  # (vsock addresses "vsock:CID:PORT" are not used on a companion computer)


def notify(*fields: str, env: Mapping[str, str] | None = None) -> bool:
    """Send ``fields`` (e.g. "READY=1", "STATUS=engaged") as one message. True if it was sent."""
    addr = _address(os.environ if env is None else env)
    if addr is None or not fields:
        return False
    message = "\n".join(fields).encode()
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
            sock.setblocking(False)
            sock.sendto(message, addr)
        return True
    except OSError:
        return False


def _status_field(text: str) -> str:
    return "STATUS=" + " ".join(str(text).split())  # one line: a newline would start a new field


def ready(status: str | None = None, *, env: Mapping[str, str] | None = None) -> bool:
    """READY=1 (and a STATUS): the daemon is connected and serving its socket."""
    fields = ["READY=1"] + ([_status_field(status)] if status else [])
    return notify(*fields, env=env)


def watchdog(*, env: Mapping[str, str] | None = None) -> bool:
    """WATCHDOG=1: send only while the control loop is healthy, so a stalled loop gets restarted."""
    return notify("WATCHDOG=1", env=env)


def status(text: str, *, env: Mapping[str, str] | None = None) -> bool:
    """STATUS=text (one line)."""
    return notify(_status_field(text), env=env)


def stopping(status: str | None = None, *, env: Mapping[str, str] | None = None) -> bool:
    """STOPPING=1: shutdown has begun."""
    fields = ["STOPPING=1"] + ([_status_field(status)] if status else [])
    return notify(*fields, env=env)


def reloading(*, env: Mapping[str, str] | None = None) -> bool:
    """RELOADING=1 with MONOTONIC_USEC (systemd >= 253 needs it): a SIGHUP reload has begun.

    Follow with ``ready()`` once the new config is in force (or the old one kept)."""
    usec = time_monotonic_usec()
    return notify("RELOADING=1", f"MONOTONIC_USEC={usec}", env=env)


def time_monotonic_usec() -> int:
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000  # the clock systemd compares with


def watchdog_usec(env: Mapping[str, str] | None = None) -> int | None:
    """The watchdog timeout systemd set for THIS process, in µs, or None when there is none."""
    env = os.environ if env is None else env
    raw = env.get("WATCHDOG_USEC", "")
    try:
        usec = int(raw)
    except ValueError:
        return None
    if usec <= 0:
        return None
    pid = env.get("WATCHDOG_PID", "")
    if pid:  # set when the watchdog is meant for one process only (e.g. not for our children)
        try:
            if int(pid) != os.getpid():
                return None
        except ValueError:
            return None
    return usec


def watchdog_interval_s(env: Mapping[str, str] | None = None) -> float | None:
    """How often to send WATCHDOG=1: half the timeout (as sd_watchdog_enabled(3) advises)."""
    usec = watchdog_usec(env)
    return None if usec is None else usec / 2e6


__all__ = ["notify", "ready", "watchdog", "status", "stopping", "reloading", "watchdog_usec", "watchdog_interval_s"]
