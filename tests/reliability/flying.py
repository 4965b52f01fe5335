"""A daemon hovering engaged (OFFBOARD hold) against the sim, and a worker thread to attack it.

The hostile-input tests talk to it with plain blocking sockets from a worker thread (as any
other local process would) while its event loop keeps flying on the main thread; ground truth
comes through a second control-channel client of the sim, so nothing is shared between the
threads but read-only looks at the App for the checks.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import socket
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, TypeVar

from daemon import commands as C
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

    @contextlib.contextmanager
    def requests_watched(self) -> Iterator["Served"]:
        """Record, for every request the daemon answers meanwhile, the control tick it was
        answered in and the CPU time (of the event loop's thread: not inflated by a busy host)
        spent answering it; and whether any command other than status was accepted."""
        server, app = self.app._server, self.app
        rec = Served(app.cfg.failsafe.loop_stall_s)
        orig_answer, orig_handle, orig_tick = server.answer, app.handle, app._tick_once
        ticks = [0]  # every tick of the loop, idle ones too (app.clock.ticks: only while commanding)

        def tick(*a: Any, **k: Any) -> Any:
            ticks[0] += 1
            return orig_tick(*a, **k)

        def answer(line: bytes, conn: Any = None) -> bytes:
            c0 = time.thread_time()
            out = orig_answer(line, conn)
            rec.cpu_by_tick.setdefault(ticks[0], []).append(time.thread_time() - c0)
            return out

        def handle(cmd: Any) -> Any:  # every request that parsed reaches the daemon here
            ok, result = orig_handle(cmd)
            if ok and not isinstance(cmd, C.Status):
                rec.accepted.append(cmd)
            return ok, result

        server.answer, app.handle, app._tick_once = answer, handle, tick  # instance attributes: what is called
        try:
            yield rec
        finally:
            del server.answer, app.handle, app._tick_once

    def failsafe_not_caused_by_requests(self, served: "Served") -> str | None:
        """None while engaged. After a failsafe: the reason, once shown not to be the requests'
        doing: between any two control ticks the requests took less than half of
        ``loop_stall_s`` of the loop's CPU time, and no command other than status was accepted
        (so the loop was free to tick and nothing was asked of the flight). The failsafe is then
        the daemon reacting to the host (samples late, a stall of the whole process), and the
        vehicle must be in the safe state the daemon chose."""
        if self.app.sv.state.value == "engaged":
            return None
        fs = self.app.sv.last_failsafe
        assert fs is not None, f"left engaged without a failsafe: {self.app.sv.state}"
        served.assert_loop_never_held()
        assert not served.accepted, f"commands accepted during the attack: {served.accepted[:5]}"
        tr = self.truth.truth()
        assert tr["mode"] in ("AUTO_LOITER", "AUTO_LAND") and not tr["crashed"], (fs.reason, tr["mode"])
        return f"{fs.reason} ({fs.value:.2f} vs bound {fs.bound})"

    def assert_still_flying_what_it_flew(self, tol_m: float = 0.3) -> None:
        st = self.status()
        tr = self.truth.truth()
        assert st["state"] == "engaged" and st["mode"] == "OFFBOARD", st["state"]
        assert st["setpoint"]["kind"] == "hold", st["setpoint"]
        assert dist(st["setpoint"]["pos_sp_ned"], self.sp0) < 1e-6, (st["setpoint"]["pos_sp_ned"], self.sp0)
        assert tr["mode"] == "OFFBOARD" and not tr["crashed"], tr["mode"]
        assert dist(tr["pos_ned"], self.p0) < tol_m, (tr["pos_ned"], self.p0)


@dataclass
class Served:
    loop_stall_s: float
    cpu_by_tick: dict[int, list[float]] = field(default_factory=dict)  # control tick -> CPU s per request
    accepted: list[Any] = field(default_factory=list)  # commands other than status the daemon accepted

    def worst_cpu_between_ticks_s(self) -> float:
        return max((sum(v) for v in self.cpu_by_tick.values()), default=0.0)

    def assert_loop_never_held(self) -> None:
        worst = self.worst_cpu_between_ticks_s()
        assert worst < self.loop_stall_s / 2, (
            f"answering requests took {worst * 1e3:.0f} ms of the loop's CPU between two control ticks "
            f"(half of failsafe.loop_stall_s {self.loop_stall_s} s is the most allowed)")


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
