"""CPU cost of one flying tick of the daemon, per function, against the built-in simulator.

    .venv/bin/python bench/tick_cost.py [--rate 50] [--seconds 15] [--flight-log] [--profile]

The daemon (daemon.service.app.App) runs in this process on its own event loop against
``offboardd sim`` (a subprocess, real MAVSDK over MAVLink UDP on loopback): it takes off to 2 m
and hovers in AUTO (the takeoff task's hold), then for ``--seconds`` every function of the tick
is timed on the thread's CPU clock (CLOCK_THREAD_CPUTIME_ID; the wrappers add ~1 us each), and
the CPU of the main thread (event loop + tick) and of MAVSDK's threads is read from /proc.
``--flight-log`` records a flight log (off in ``bench/runtime.py``'s daemon, as in the default
config). ``--profile`` instead runs cProfile over the window (Python function calls per tick;
the times it prints are inflated by the profiler).

Last line: ``tick_cost rate=... tick_us=... law_us=... ... main_thread_pct=... calls_per_tick=...``.
The sim is killed on exit; loopback only.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import cProfile
import json
import os
import pstats
import shutil
import sys
import tempfile
import threading
import time
from collections import defaultdict
from typing import Any, Callable

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from daemon.config import loads  # noqa: E402
from daemon.service import app as A  # noqa: E402
from daemon.service import supervisor as S  # noqa: E402
from daemon.sim.testing import start_sim  # noqa: E402

CLK = time.thread_time_ns


def thread_cpu() -> dict[str, float]:
    """CPU seconds per thread name of this process (/proc/self/task/*)."""
    tck = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = defaultdict(float)
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                st = f.read()
            with open(f"/proc/self/task/{tid}/comm") as f:
                name = f.read().strip()
        except OSError:
            continue
        rest = st.rsplit(")", 1)[1].split()
        key = "main" if int(tid) == os.getpid() else name
        out[key] += (int(rest[11]) + int(rest[12])) / tck
    return out


class Timers:
    def __init__(self) -> None:
        self.ns: dict[str, int] = defaultdict(int)
        self.n: dict[str, int] = defaultdict(int)
        self.on = False
        self._undo: list[Callable[[], None]] = []

    def wrap(self, obj: Any, attr: str, name: str) -> None:
        orig = getattr(obj, attr)
        ns, n = self.ns, self.n

        def timed(*a: Any, **kw: Any) -> Any:
            if not self.on:
                return orig(*a, **kw)
            t0 = CLK()
            try:
                return orig(*a, **kw)
            finally:
                ns[name] += CLK() - t0
                n[name] += 1

        had = attr in vars(obj) if isinstance(obj, type) or hasattr(obj, "__dict__") else False
        setattr(obj, attr, timed)
        self._undo.append(lambda: setattr(obj, attr, orig) if had else delattr(obj, attr))


async def ctl(sock: str, cmd: str, **kw: Any) -> dict[str, Any]:
    r, w = await asyncio.wait_for(asyncio.open_unix_connection(sock), 10.0)
    try:
        w.write((json.dumps({"cmd": cmd, **kw}) + "\n").encode())
        await w.drain()
        return json.loads(await asyncio.wait_for(r.readline(), 10.0))
    finally:
        w.close()


async def wait(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end:
            raise RuntimeError(f"timed out waiting for {what}")
        await asyncio.sleep(0.05)


async def run(args: argparse.Namespace) -> dict[str, float]:
    sim = await asyncio.to_thread(start_sim)
    tmp = tempfile.mkdtemp(prefix="offboardd-tickcost-")
    sock = os.path.join(tmp, "d.sock")
    cfg_text = f"control:\n  rate_hz: {args.rate}\nlog:\n  level: warning\n"
    if args.flight_log:
        cfg_text += f"  flight_log_dir: {os.path.join(tmp, 'logs')}\n"
    cfg = loads(cfg_text, "bench.yaml").with_overrides(url=sim.mavlink_url)
    app = A.App(cfg, None, socket_path=sock, env={})
    task = asyncio.create_task(app.run())
    try:
        await wait(lambda: app.sv.state == S.State.STANDBY and app.last_snap is not None and app.last_snap.odom is not None
                   and app.last_snap.flight_mode != "UNKNOWN", 30.0, "standby")
        rep = await ctl(sock, "takeoff", alt_m=2.0)
        if not rep.get("ok"):
            raise RuntimeError(f"takeoff refused: {rep}")
        await wait(lambda: app.sv.state == S.State.ENGAGED, 30.0, "engaged")
        await wait(lambda: app.last_state is not None and app.last_state.pos_ned[2] < -1.7 and abs(app.last_state.vel_ned[2]) < 0.2,
                   40.0, "takeoff done")
        await asyncio.sleep(2.0)
        T = Timers()
        v = app.vehicle
        T.wrap(A.App, "_tick", "tick")
        T.wrap(v, "snapshot", "snapshot")
        T.wrap(A.App, "_vehicle_state", "vehicle_state")
        T.wrap(A.App, "_control_input", "control_input")
        T.wrap(app.controller, "update", "law")
        if app.recorder is not None:
            T.wrap(app.recorder, "record_tick", "flightlog_record")
        T.wrap(A.App, "_observation", "observation")
        T.wrap(S, "step", "supervisor_step")
        T.wrap(A.App, "_apply", "apply")
        T.wrap(A.App, "_judge_outcomes", "judge_outcomes")
        T.wrap(v, "send_attitude", "send_attitude")
        T.wrap(A.App, "_notify", "notify")
        computed0 = app.computed
        prof = cProfile.Profile() if args.profile else None
        c0, w0 = thread_cpu(), time.monotonic()
        T.on = True
        if prof:
            prof.enable()
        await asyncio.sleep(args.seconds)
        if prof:
            prof.disable()
        T.on = False
        c1, w1 = thread_cpu(), time.monotonic()
        wall = w1 - w0
        laws = app.computed - computed0
        out: dict[str, float] = {"rate": args.rate, "law_runs_per_s": laws / wall}
        ticks = max(1, T.n["tick"])
        out["ticks_per_s"] = ticks / wall
        for k in ("tick", "snapshot", "vehicle_state", "control_input", "law", "flightlog_record", "observation", "supervisor_step",
                  "apply", "judge_outcomes", "send_attitude", "notify"):
            if T.n.get(k):
                out[f"{k}_us"] = T.ns[k] / 1000.0 / ticks  # per tick (the law: per tick, it runs on every sample)
        out["main_thread_pct"] = 100.0 * (c1["main"] - c0["main"]) / wall
        other = sum(c1[k] - c0.get(k, 0.0) for k in c1 if k != "main")
        out["other_threads_pct"] = 100.0 * other / wall
        out["process_pct"] = out["main_thread_pct"] + out["other_threads_pct"]
        if prof:
            st = pstats.Stats(prof)
            out["calls_per_tick"] = st.total_calls / ticks  # type: ignore[attr-defined]
            st.sort_stats("tottime").print_stats(60)
        out["load1"] = os.getloadavg()[0]
        out["crashed_or_failsafe"] = float(app.sv.state != S.State.ENGAGED)
        return out
    finally:
        app.request_stop()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(task, 10.0)
        await asyncio.to_thread(sim.close)
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--flight-log", action="store_true")
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    out = asyncio.run(run(args))
    print("tick_cost " + " ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in out.items()), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
