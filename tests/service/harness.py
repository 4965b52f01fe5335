"""Run the daemon against the built-in simulated vehicle, in-process or as a subprocess.

In-process (``daemon_with_sim``): the App runs on the test's event loop; every blocking call
to the sim (its control channel) goes through ``asyncio.to_thread`` so the daemon keeps ticking.
Requests go through the real Unix socket. Flights are judged by the sim's ground truth, and
waits are bounded in SIM time (``SimClient.wait_for``), never by wall-clock deadlines.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from typing import Any, AsyncIterator, Callable

from daemon.config import loads
from daemon.service import supervisor as S
from daemon.service.app import App
from daemon.sim.testing import SimHandle, start_sim

BASE_CONFIG = """
control:
  rate_hz: 50
log:
  level: warning
"""

# the sim's flight modes (truth["mode"])
HOLD = "AUTO_LOITER"


def dist(a: Any, b: Any) -> float:
    return math.sqrt(sum((float(x) - float(y)) ** 2 for x, y in zip(a, b)))


@dataclass
class Harness:
    app: App
    sim: SimHandle
    sock: str

    async def ctl(self, cmd: str, **kw: Any) -> dict[str, Any]:
        # every step bounded: a request that cannot be made must fail the test, never hang it
        r, w = await asyncio.wait_for(asyncio.open_unix_connection(self.sock), 10.0)
        try:
            w.write((json.dumps({"cmd": cmd, **kw}) + "\n").encode())
            await asyncio.wait_for(w.drain(), 10.0)
            line = await asyncio.wait_for(r.readline(), 10.0)
        finally:
            w.close()
        return json.loads(line)

    async def ok(self, cmd: str, **kw: Any) -> dict[str, Any]:
        rep = await self.ctl(cmd, **kw)
        assert rep["ok"], f"{cmd} {kw}: {rep}"
        return rep["state"]

    async def truth(self) -> dict[str, Any]:
        return await asyncio.to_thread(self.sim.control.truth)

    async def wait_truth(self, pred: Callable[[dict[str, Any]], bool], sim_timeout_s: float) -> dict[str, Any]:
        return await asyncio.to_thread(self.sim.control.wait_for, pred, sim_timeout_s)

    async def sleep_sim(self, seconds: float) -> dict[str, Any]:
        return await asyncio.to_thread(self.sim.control.sleep_sim, seconds)

    async def inject(self, fault: str, **kw: Any) -> dict[str, Any]:
        return await asyncio.to_thread(self.sim.control.inject, fault, **kw)

    async def until_state(self, pred: Callable[[App], bool], sim_timeout_s: float) -> None:
        """Wait until ``pred(app)``: bounded in sim time (a busy host does not fail it), with a
        wall-clock backstop of 3x + 20 s like ``SimClient.wait_for`` (a sim whose clock stopped
        must not hang the test)."""
        t0 = (await self.truth())["t_s"]
        wall_end = time.monotonic() + 3.0 * sim_timeout_s + 20.0
        while not pred(self.app):
            tr = await self.truth()
            assert tr["t_s"] - t0 < sim_timeout_s and time.monotonic() < wall_end, (
                f"daemon condition not met in {sim_timeout_s} s sim (sim clock {tr['t_s'] - t0:.2f} s on); "
                f"state={self.app.sv.as_dict()} truth mode={tr['mode']}")
            await asyncio.sleep(0.05)

    async def takeoff(self, alt_m: float = 2.0) -> dict[str, Any]:
        """Take off from the ground and wait until the takeoff is done and the vehicle is settled."""
        tr0 = await self.truth()
        await self.ok("takeoff", alt_m=alt_m)
        await self.until_state(lambda a: a.sv.state == S.State.ENGAGED, 15.0)
        ground_d = tr0["pos_ned"][2]
        tr = await self.wait_truth(lambda t: t["pos_ned"][2] < ground_d - (alt_m - 0.3) and abs(t["vel_ned"][2]) < 0.2, 20.0)
        assert not tr["crashed"]
        return tr


@contextlib.asynccontextmanager
async def daemon_with_sim(config: str = "", params: dict[str, float] | None = None, flight_log_dir: str | None = None) -> AsyncIterator[Harness]:
    sim = await asyncio.to_thread(start_sim, params=params)
    tmp = tempfile.mkdtemp(prefix="offboardd-test-")
    sock = os.path.join(tmp, "d.sock")
    app = None
    task = None
    try:
        base = BASE_CONFIG + (f"  flight_log_dir: {flight_log_dir}\n" if flight_log_dir else "")
        cfg = loads(base + config, "test.yaml").with_overrides(url=sim.mavlink_url)
        app = App(cfg, None, socket_path=sock, env={})
        task = asyncio.create_task(app.run())
        h = Harness(app, sim, sock)
        # connected, telemetry flowing, heartbeat seen
        await h.until_state(lambda a: a.sv.state == S.State.STANDBY and a.last_snap is not None and a.last_snap.odom is not None and a.last_snap.link_age_s < 2.0 and a.last_snap.flight_mode != "UNKNOWN", 20.0)
        yield h
    finally:
        if app is not None and task is not None:
            app.request_stop()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(task, 10.0)
        await asyncio.to_thread(sim.close)
        shutil.rmtree(tmp, ignore_errors=True)  # the socket, if the app did not get to remove it


# ---- subprocess daemon -------------------------------------------------------------------------
@dataclass
class DaemonProc:
    proc: subprocess.Popen
    sock: str
    config_path: str
    log_path: str

    def ctl(self, cmd: str, **kw: Any) -> dict[str, Any]:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(10.0)
        try:
            s.connect(self.sock)
            s.sendall((json.dumps({"cmd": cmd, **kw}) + "\n").encode())
            buf = b""
            while not buf.endswith(b"\n"):
                chunk = s.recv(65536)
                if not chunk:
                    break
                buf += chunk
        finally:
            s.close()
        return json.loads(buf)

    def log_events(self) -> list[dict[str, Any]]:
        out = []
        with open(self.log_path, "rb") as f:
            for line in f:
                with contextlib.suppress(ValueError):
                    ev = json.loads(line)
                    if isinstance(ev, dict):
                        out.append(ev)
        return out

    def wait_ready(self, pred: Callable[[dict[str, Any]], bool], wall_timeout_s: float = 30.0) -> dict[str, Any]:
        """Poll status until pred(state); the bound is generous (process start on a busy host)."""
        end = time.monotonic() + wall_timeout_s
        last: Any = None
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise AssertionError(f"daemon exited with {self.proc.returncode}: {self.tail()}")
            with contextlib.suppress(OSError, ValueError):
                rep = self.ctl("status")
                last = rep
                if rep.get("ok") and pred(rep["state"]):
                    return rep["state"]
            time.sleep(0.1)
        raise AssertionError(f"daemon not ready: {last} {self.tail()}")

    def tail(self) -> str:
        try:
            with open(self.log_path, "rb") as f:
                return f.read()[-4000:].decode(errors="replace")
        except OSError:
            return ""

    def kill(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(5.0)


@contextlib.contextmanager
def daemon_process(sim: SimHandle, config: str = "", tmp: str | None = None, env_extra: dict[str, str] | None = None) -> Any:
    """``offboardd run`` as a process; its config, socket and log go in ``tmp`` (the caller's,
    left as it is) or in a temp dir of its own, removed on the way out."""
    own = tmp is None
    tmp = tmp or tempfile.mkdtemp(prefix="offboardd-test-")
    cfg_path = os.path.join(tmp, "offboardd.yaml")
    with open(cfg_path, "w") as f:
        f.write(BASE_CONFIG.replace("level: warning", "level: info") + "  format: json\n" + config)
    sock = os.path.join(tmp, "d.sock")
    log_path = os.path.join(tmp, "daemon.log")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("NOTIFY_SOCKET", None)
    env.update(env_extra or {})
    with open(log_path, "wb") as err:
        proc = subprocess.Popen([sys.executable, "-m", "daemon", "run", "--config", cfg_path, "--connect", sim.mavlink_url, "--socket", sock],
                                stdout=err, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True, env=env)
    d = DaemonProc(proc, sock, cfg_path, log_path)
    try:
        yield d
    finally:
        d.kill()
        if own:
            shutil.rmtree(tmp, ignore_errors=True)
