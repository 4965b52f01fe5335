"""A daemon hovering engaged (OFFBOARD hold) against the sim, and a worker thread to attack it.

The hostile-input tests talk to it with plain blocking sockets from a worker thread (as any
other local process would) while its event loop keeps flying on the main thread; ground truth
comes through a second control-channel client of the sim, so nothing is shared between the
threads but read-only looks at the App for the checks.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
from dataclasses import dataclass
from typing import Any, Callable, TypeVar

from daemon.service.app import App
from daemon.sim.testing import SimClient
from tests.reliability.matrix import hover
from tests.service.harness import daemon_with_sim, dist

T = TypeVar("T")


@dataclass
class Flying:
    app: App
    sock: str
    truth: SimClient
    p0: list[float]  # ground-truth position when the hover settled
    sp0: list[float]  # the daemon's position setpoint then

    def request(self, line: bytes, timeout_s: float = 10.0) -> bytes:
        """Send raw bytes on a fresh connection; return everything received until close or the
        first newline (b"" if dropped without a reply)."""
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(timeout_s)
        try:
            s.connect(self.sock)
            try:
                s.sendall(line)
                s.shutdown(socket.SHUT_WR)
            except (BrokenPipeError, ConnectionResetError):
                pass  # refused and closed before we finished (too many clients): read the reason
            buf = b""
            while b"\n" not in buf:
                try:
                    chunk = s.recv(65536)
                except ConnectionResetError:
                    break
                if not chunk:
                    break
                buf += chunk
            return buf
        finally:
            s.close()

    def status(self) -> dict[str, Any]:
        rep = json.loads(self.request(b'{"cmd": "status"}\n'))
        assert rep["ok"], rep
        return rep["state"]

    def assert_still_flying_what_it_flew(self, tol_m: float = 0.3) -> None:
        st = self.status()
        tr = self.truth.truth()
        assert st["state"] == "engaged" and st["mode"] == "OFFBOARD", st["state"]
        assert st["setpoint"]["kind"] == "hold", st["setpoint"]
        assert dist(st["setpoint"]["pos_sp_ned"], self.sp0) < 1e-6, (st["setpoint"]["pos_sp_ned"], self.sp0)
        assert tr["mode"] == "OFFBOARD" and not tr["crashed"], tr["mode"]
        assert dist(tr["pos_ned"], self.p0) < tol_m, (tr["pos_ned"], self.p0)


def run_flying(body: Callable[[Flying], T], config: str = "") -> T:
    """Fly (take off, OFFBOARD hold) with the daemon on this thread's event loop (its signal
    handlers need the main thread), run ``body(flying)`` on a worker thread, return its result."""

    async def main() -> T:
        async with daemon_with_sim(config) as h:
            tr = await hover(h)
            st = await h.ok("status")
            client = await asyncio.to_thread(SimClient, h.sim.control_port)
            try:
                f = Flying(h.app, h.sock, client, list(tr["pos_ned"]), list(st["setpoint"]["pos_sp_ned"]))
                return await asyncio.to_thread(body, f)
            finally:
                client.close()

    return asyncio.run(main())


def rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return -1


def finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)
