"""Runtime of the daemon against the built-in simulated vehicle, over real MAVLink on loopback.

    .venv/bin/python bench/runtime.py [--rates 50,100,250] [--seconds 60] [--idle-seconds 20]
                                           [--soak-minutes 10] [--write-docs]

For each control rate: a fresh simulated vehicle (bench/simtap.py: ``offboardd sim`` with timing
taps on its onboard link) and the daemon as its own process (bench/daemonprobe.py: ``offboardd
run`` with a per-tick record). First idle-connected (STANDBY, telemetry flowing) for
``--idle-seconds``, then take off to 2 m, hover in OFFBOARD and measure for ``--seconds``:

- rate achieved, wake-up lateness against the absolute deadline (jitter) p50/p99/max, overruns
  (deadlines skipped), drift (median lateness over the last tenth of the window minus the first),
- age of the position sample at compute time (daemon's clock: tick start - MAVSDK callback),
- end-to-end at the vehicle: ODOMETRY datagram handed to the kernel by the vehicle -> kernel
  receive timestamp (SO_TIMESTAMPNS) of the SET_ATTITUDE_TARGET that was computed from that
  sample (matched by the daemon's record: sample timestamp used, and the values sent). Also
  "read": when the sim's 4 ms physics step picked the datagram up.
- CPU % of one core (utime+stime of all the daemon's threads / wall) and peak RSS (VmHWM),
  engaged and idle.
Then, with ``--soak-minutes`` > 0: plain ``offboardd run`` at 100 Hz hovering for that long,
VmRSS every 10 s: growth and slope after the first minute.

Last line: ``runtime key=value ...``. Every process started is killed on exit; loopback only.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from typing import Any, Iterator

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import benchlib as B  # noqa: E402
from bench.simtap import decode_attitude_targets, start_simtap  # noqa: E402

SIM_PARAMS = {"COM_OBL_RC_ACT": 5}
TAKEOFF_ALT_M = 2.0


def euler_to_q(roll_deg: float, pitch_deg: float, yaw_deg: float) -> tuple[float, float, float, float]:
    r, p, y = (math.radians(a) * 0.5 for a in (roll_deg, pitch_deg, yaw_deg))
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def match_setpoints(ticks: list[dict[str, Any]], att: list[tuple[float, float, tuple[float, ...]]]) -> list[tuple[dict[str, Any], float, float]]:
    """Pair each SET_ATTITUDE_TARGET (first arrival; MAVSDK re-sends the last one at 20 Hz) with
    the tick that computed it, by its values (thrust as float32, quaternion from the angles)."""
    import bisect

    sent = sorted((t for t in ticks if t["sent"]), key=lambda t: t["wall"])
    walls = [t["wall"] for t in sent]
    out = []
    used: set[int] = set()
    for kt, rt, (qw, qx, qy, qz, thr) in att:
        if not math.isfinite(thr):
            continue
        arrived = kt if math.isfinite(kt) else rt
        # same host, same clock: the tick ran at most 0.3 s before its setpoint arrived
        lo, hi = bisect.bisect_left(walls, arrived - 0.3), bisect.bisect_right(walls, arrived + 0.002)
        for k in range(hi - 1, lo - 1, -1):
            t = sent[k]
            if abs(t["thrust"] - thr) > 2e-7 * max(1.0, abs(thr)):
                continue
            q = euler_to_q(t["roll_deg"], t["pitch_deg"], t["yaw_deg"])
            s = 1.0 if q[0] * qw + q[1] * qx + q[2] * qy + q[3] * qz >= 0 else -1.0
            if max(abs(q[0] - s * qw), abs(q[1] - s * qx), abs(q[2] - s * qy), abs(q[3] - s * qz)) > 1e-5:
                continue
            if k not in used:  # later copies are MAVSDK's 20 Hz re-sends of the same setpoint
                used.add(k)
                out.append((t, kt, rt))
            break
    return out


def analyse(rec: dict[str, Any], taps: dict[str, Any] | None, w0: float, w1: float) -> dict[str, float]:
    fields = rec["fields"]
    ticks = [dict(zip(fields, (math.nan if v is None else v for v in row))) for row in rec["ticks"]]
    win = [t for t in ticks if w0 <= t["wall"] <= w1]
    f: dict[str, float] = {}
    if len(win) < 2:
        return {"ticks": len(win)}
    period = rec["period_s"]
    span = win[-1]["mono"] - win[0]["mono"]
    # ticks on a new sample (the law ran): the rate the law runs at
    fresh, prev_t = [], None
    for t in win:
        if math.isfinite(t["state_t_s"]) and t["state_t_s"] != prev_t:
            fresh.append(t)
        prev_t = t["state_t_s"]
    f["rate_hz"] = (len(fresh) - 1) / span if len(fresh) > 1 else math.nan
    f["ticks_per_s"] = (len(win) - 1) / span
    dl = [t for t in win if t["kind"] == "deadline"]
    f["deadline_ticks_per_s"] = len(dl) / span
    late = [t["late_s"] * 1e3 for t in dl]
    f["jitter_p50_ms"] = B.pct(late, 50)
    f["jitter_p99_ms"] = B.pct(late, 99)
    f["jitter_max_ms"] = max(late) if late else math.nan
    wake = [t["late_s"] * 1e3 for t in win if t["kind"] == "sample"]
    f["wake_p50_ms"] = B.pct(wake, 50)
    f["wake_p99_ms"] = B.pct(wake, 99)
    f["overruns"] = int(win[-1]["overruns"] - win[0]["overruns"])
    f["tick_p99_ms"] = B.pct([t["tick_s"] * 1e3 for t in win], 99)
    ages = [t["state_age_s"] * 1e3 for t in fresh if math.isfinite(t["state_age_s"])]
    f["state_age_p50_ms"] = B.pct(ages, 50)
    f["state_age_p99_ms"] = B.pct(ages, 99)
    # daemon side: MAVSDK's callback stored the sample -> the setpoint computed from it queued
    dside = [(t["state_age_s"] + t["tick_s"]) * 1e3 for t in fresh if math.isfinite(t["state_age_s"]) and t["sent"]]
    f["e2e_daemon_p50_ms"] = B.pct(dside, 50)
    f["e2e_daemon_p99_ms"] = B.pct(dside, 99)
    # the law's dt (vehicle timestamps of consecutive samples it ran on)
    dts = [(b["state_t_s"] - a["state_t_s"]) * 1e3 for a, b in zip(fresh, fresh[1:])]
    f["law_dt_p50_ms"] = B.pct(dts, 50)
    f["law_dt_p99_ms"] = B.pct(dts, 99)
    if taps is None:
        f["e2e_p50_ms"], f["e2e_p99_ms"] = f["e2e_daemon_p50_ms"], f["e2e_daemon_p99_ms"]
        return f
    # end to end at the vehicle
    odom_sent: dict[int, float] = {}
    for wall, usec in taps["odom"]:
        odom_sent.setdefault(int(usec), wall)
    dec = decode_attitude_targets(bytes.fromhex(h) for _, _, h in taps["att"])
    att = [(kt, rt, q) for (kt, rt, _), q in zip(taps["att"], dec)]
    # ticks a little before the window too: the first setpoints of the window come from them
    matched = match_setpoints([t for t in ticks if w0 - 1.0 <= t["wall"] <= w1 + 1.0], att)
    e2e, e2e_read, up, down = [], [], [], []
    for t, kt, rt in matched:
        if not math.isfinite(t["state_t_s"]):
            continue
        sent_wall = odom_sent.get(int(round(t["state_t_s"] * 1e6)))
        if sent_wall is None:
            continue
        e2e.append((kt - sent_wall) * 1e3)
        e2e_read.append((rt - sent_wall) * 1e3)
        tick_start_wall = t["wall"] - t["tick_s"]  # the probe stamps the wall clock at the end of the tick
        up.append((tick_start_wall - t["state_age_s"] - sent_wall) * 1e3)  # vehicle -> MAVSDK callback
        down.append((kt - t["wall"]) * 1e3)  # end of the tick (set_attitude queued) -> vehicle
    f["setpoints_sent"] = sum(1 for t in win if t["sent"])
    f["setpoints_arrived_matched"] = len(matched)
    f["e2e_samples"] = len(e2e)
    f["e2e_p50_ms"] = B.pct(e2e, 50)
    f["e2e_p99_ms"] = B.pct(e2e, 99)
    f["e2e_max_ms"] = max(e2e) if e2e else math.nan
    f["uplink_p50_ms"] = B.pct(up, 50)
    f["uplink_p99_ms"] = B.pct(up, 99)
    f["downlink_p50_ms"] = B.pct(down, 50)
    f["downlink_p99_ms"] = B.pct(down, 99)
    f["e2e_read_p50_ms"] = B.pct(e2e_read, 50)
    f["e2e_read_p99_ms"] = B.pct(e2e_read, 99)
    return f


BARE_LOOP = """
import asyncio, resource, sys, time
from daemon.service.timer import DeadlineTimer
async def main(rate, seconds):
    t = DeadlineTimer(); d = time.monotonic(); r0 = resource.getrusage(resource.RUSAGE_SELF); w0 = time.monotonic()
    for _ in range(int(rate * seconds)):
        d += 1.0 / rate
        await t.sleep_until(d)
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    print(100.0 * (r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime) / (time.monotonic() - w0))
asyncio.run(main(float(sys.argv[1]), float(sys.argv[2])))
"""


def bare_loop_cpu(rate: float, seconds: float = 5.0) -> float:
    """CPU % of one core of a Python process that does nothing but wake at ``rate`` (the floor
    every Python loop at that rate pays on this host, measured in the same run)."""
    import subprocess

    out = subprocess.run([sys.executable, "-c", BARE_LOOP, str(rate), str(seconds)], capture_output=True, text=True,
                         timeout=seconds + 30, cwd=B.REPO, check=True).stdout
    return float(out.strip().splitlines()[-1])


def run_rate(rate: float, seconds: float, idle_s: float, log: Any, baseline: bool = False) -> dict[str, float]:
    out: dict[str, float] = {"load_before": float(B.loadavg().split()[0]), "bare_loop_cpu_pct": bare_loop_cpu(rate)}
    with start_simtap(params=SIM_PARAMS) as sim:
        recpath = os.path.join(os.environ.get("TMPDIR", "/tmp"), f"offboardd-bench-rec-{os.getpid()}-{int(rate)}.json")
        tappath = recpath.replace("-rec-", "-taps-")
        # the baseline: the daemon before the standby rates and the sample-triggered loop (fixed-rate
        # deadlines phase-locked to the arrivals, control-rate streams while idle)
        cfg = B.daemon_config(rate, extra="connection:\n  standby_position_hz: 0\n" if baseline else "")
        if baseline:
            cfg = cfg.replace("  profile:", "  sample_triggered: false\n  profile:")
        with B.daemon_proc(sim, cfg, record=recpath) as d:
            d.wait_ready(lambda s: s["connected"] and s["state"] == "standby" and s["flight_mode"] != "UNKNOWN", 60.0)
            time.sleep(2.0)  # rates requested, parameter read done
            pid = d.proc.pid
            c0, t0 = B.cpu_seconds(pid), time.monotonic()
            s0 = B.cpu_seconds(sim.proc.pid)
            time.sleep(idle_s)
            c1, t1 = B.cpu_seconds(pid), time.monotonic()
            out["idle_cpu_pct"] = 100.0 * (c1 - c0) / (t1 - t0)
            out["idle_rss_mb"] = B.mem_kb(pid)["VmRSS"] / 1024.0
            out["sim_cpu_pct_idle"] = 100.0 * (B.cpu_seconds(sim.proc.pid) - s0) / (t1 - t0)
            rep = d.ctl("takeoff", alt_m=TAKEOFF_ALT_M)
            if not rep.get("ok"):
                raise RuntimeError(f"takeoff refused: {rep}")
            d.wait_ready(lambda s: s["state"] == "engaged", 60.0)
            ground = sim.control.truth()["home_ned"][2] if sim.control.truth()["home_ned"] else 0.0
            sim.control.wait_for(lambda t: t["pos_ned"][2] < ground - (TAKEOFF_ALT_M - 0.3) and abs(t["vel_ned"][2]) < 0.2, 40.0)
            time.sleep(2.0)
            sim.control.request("bench_record", on=True, clear=True)
            w0 = time.time()
            c0, t0, s0 = B.cpu_seconds(pid), time.monotonic(), B.cpu_seconds(sim.proc.pid)
            time.sleep(seconds)
            c1, t1 = B.cpu_seconds(pid), time.monotonic()
            w1 = time.time()
            out["sim_cpu_pct"] = 100.0 * (B.cpu_seconds(sim.proc.pid) - s0) / (t1 - t0)
            sim.control.request("bench_record", on=False)
            sim.control.request("bench_dump", path=tappath)
            out["cpu_pct"] = 100.0 * (c1 - c0) / (t1 - t0)
            mem = B.mem_kb(pid)
            out["rss_mb"] = mem["VmRSS"] / 1024.0
            out["peak_rss_mb"] = mem["VmHWM"] / 1024.0
            st = d.ctl("status")["state"]
            out["engaged_at_end"] = float(st["state"] == "engaged")
            out["rates_up_ms"] = float((st.get("loop") or {}).get("rates_up_ms") or math.nan)
            tr = sim.control.truth()
            out["crashed"] = float(tr["crashed"])
            out["sim_slips"] = float((sim.control.status().get("loop") or {}).get("slips", math.nan))
            out["load"] = float(B.loadavg().split()[0])
            B.stop_daemon(d)
        if not baseline:
            # the floor against the same simulated vehicle (now in Hold, hovering), side by side
            fl = floor_cpu(sim.mavlink_url, rate, "flying", seconds)
            out["floor_pct"], out["floor_load"] = fl["cpu_pct"], fl["load"]
            fl = floor_cpu(sim.mavlink_url, rate, "standby", idle_s)
            out["floor_idle_pct"] = fl["cpu_pct"]
        try:
            with open(recpath) as f:
                rec = json.load(f)
            with open(tappath) as f:
                taps = json.load(f)
        finally:
            for p in (recpath, tappath):
                with contextlib.suppress(OSError):
                    os.unlink(p)
    out.update(analyse(rec, taps, w0, w1))
    out["load_after"] = float(B.loadavg().split()[0])
    return out


# ---------------------------------------------------------------- the floor and real PX4
FLOOR_SETTLE_S = 3.0
PX4_TAKEOFF_ALT_M = 2.5


@contextlib.contextmanager
def floor_proc(url: str, rate: float, phase: str) -> Iterator[subprocess.Popen]:
    """bench/mavsdk_floor.py against ``url``, once it reports its streams set and samples flowing."""
    env = dict(os.environ, PYTHONPATH=B.REPO, PYTHONUNBUFFERED="1")
    p = subprocess.Popen([sys.executable, "-m", "bench.mavsdk_floor", "--connect", url, "--rate", str(rate), "--phase", phase],
                         cwd=B.REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
                         text=True, start_new_session=True)
    try:
        end = time.monotonic() + 60.0
        while time.monotonic() < end:
            line = p.stdout.readline()  # type: ignore[union-attr]
            if not line:
                raise RuntimeError("floor program exited before it was ready")
            if line.startswith("floor_ready"):
                break
        threading.Thread(target=lambda: [None for _ in p.stdout], daemon=True).start()  # type: ignore[union-attr]  # keep its pipe drained
        yield p
    finally:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
            try:
                p.wait(10.0)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5.0)


def cpu_window(pid: int, seconds: float) -> tuple[float, float]:
    """(CPU % of one core of the whole process over ``seconds``, 1-min load average at the end)."""
    c0, t0 = B.cpu_seconds(pid), time.monotonic()
    time.sleep(seconds)
    c1, t1 = B.cpu_seconds(pid), time.monotonic()
    return 100.0 * (c1 - c0) / (t1 - t0), float(B.loadavg().split()[0])


def floor_cpu(url: str, rate: float, phase: str, seconds: float) -> dict[str, float]:
    with floor_proc(url, rate, phase) as p:
        time.sleep(FLOOR_SETTLE_S)
        cpu, load = cpu_window(p.pid, seconds)
    return {"cpu_pct": cpu, "load": load}


# --baseline-repo DIR: the baseline is the daemon of that checkout (e.g. main) with the same
# configuration as the daemon, instead of this daemon with the old loop's configuration
BASELINE_REPO: str | None = None


def px4_daemon_config(rate: float, baseline: bool) -> str:
    # baseline: the daemon as it was before the standby rates and the sample-triggered loop
    if BASELINE_REPO:
        baseline = False
    extra = "connection:\n  standby_position_hz: 0\n" if baseline else ""
    cfg = B.daemon_config(rate, profile="sitl_sih_quadx", extra=extra)
    if baseline:
        cfg = cfg.replace("  profile:", "  sample_triggered: false\n  profile:")
    return cfg


def px4_standby(v: Any, rate: float, seconds: float, baseline: bool) -> dict[str, float]:
    with B.daemon_proc(v, px4_daemon_config(rate, baseline), repo=BASELINE_REPO if baseline else None) as d:
        d.wait_ready(lambda s: s["connected"] and s["state"] == "standby" and s["flight_mode"] != "UNKNOWN", 90.0)
        time.sleep(4.0)  # rates requested, LOCAL_POSITION_NED off, parameters read
        cpu, load = cpu_window(d.proc.pid, seconds)
        st = d.ctl("status")["state"]
        out = {"cpu_pct": cpu, "load": load, "position_age_s": float(st.get("position_age_s") or math.nan),
               "rss_mb": B.mem_kb(d.proc.pid)["VmRSS"] / 1024.0}
        B.stop_daemon(d)
    return out


def px4_flying(px4: Any, v: Any, rate: float, seconds: float, baseline: bool, airborne: bool) -> dict[str, float]:
    recpath = os.path.join(os.environ.get("TMPDIR", "/tmp"), f"offboardd-bench-rec-{os.getpid()}-{int(rate)}-px4.json")
    out: dict[str, float] = {}
    with B.daemon_proc(v, px4_daemon_config(rate, baseline), record=recpath, repo=BASELINE_REPO if baseline else None) as d:
        d.wait_ready(lambda s: s["connected"] and s["state"] == "standby" and s["flight_mode"] != "UNKNOWN", 90.0)
        time.sleep(2.0)
        if not airborne:
            px4.truth.set_reference()
        for attempt in range(4):
            # on this loaded host an arm can take 2 s and the engage's 3 s bound then runs out
            # (engage_timeout): ask again, and count the attempts
            t_req = time.monotonic()
            rep = d.ctl("takeoff", alt_m=PX4_TAKEOFF_ALT_M) if not airborne else d.ctl("engage", mode="OFFBOARD")
            if not rep.get("ok"):
                raise RuntimeError(f"engage refused: {rep}")
            st = d.wait_ready(lambda s: s["state"] in ("engaged", "standby", "failsafe", "released") and s["state"] != "engaging", 90.0)
            if st["state"] == "engaged":
                break
            time.sleep(3.0)
        else:
            raise RuntimeError(f"no engage in 4 attempts: {st}")
        out["engage_attempts"] = attempt + 1
        out["engage_poll_s"] = time.monotonic() - t_req  # status polled at 10 Hz: coarse
        if not airborne:
            px4.truth.wait_for(lambda t: t.pos_ned[2] < -(PX4_TAKEOFF_ALT_M - 0.4) and abs(t.vel_ned[2]) < 0.2, 60.0, "takeoff")
        time.sleep(3.0)
        w0 = time.time()
        cpu, load = cpu_window(d.proc.pid, seconds)
        w1 = time.time()
        out.update(cpu_pct=cpu, load=load, rss_mb=B.mem_kb(d.proc.pid)["VmRSS"] / 1024.0)
        st = d.ctl("status")["state"]
        out["engaged_at_end"] = float(st["state"] == "engaged")
        out["rates_up_ms"] = float((st.get("loop") or {}).get("rates_up_ms") or math.nan)
        ev = d.log_events()
        eng = [e for e in ev if e.get("event") == "engaged"]
        up = [e for e in ev if e.get("event") == "stream_rates_raised"]
        out["engage_s"] = float(eng[-1].get("after_s", math.nan)) if eng else math.nan
        out["law_held_s"] = float(up[-1].get("after_s", math.nan)) if up else 0.0
        B.stop_daemon(d)  # SIGTERM: the daemon hands the vehicle to Hold
    with open(recpath) as f:
        rec = json.load(f)
    os.unlink(recpath)
    out.update(analyse(rec, None, w0, w1))
    return out


def px4_repeat(rates: list[float], standby_s: float, flying_s: float, i: int, baseline: bool) -> dict[tuple[float, str, str], dict[str, float]]:
    """One repeat on a fresh PX4: every rate in standby (on the ground), then flying (one takeoff,
    then engaged from Hold), the daemon and the floor (and the baseline) side by side; the order
    of rates and programs alternates between repeats."""
    from types import SimpleNamespace

    from daemon.px4sitl.launcher import start_px4

    out: dict[tuple[float, str, str], dict[str, float]] = {}
    order = rates if i % 2 == 0 else rates[::-1]
    who = ["daemon", "floor"] + (["baseline"] if baseline else [])
    if i % 2:
        who = who[::-1]
    with start_px4(params={"COM_OBL_RC_ACT": 5}) as px4:
        v = SimpleNamespace(mavlink_url=px4.mavsdk_url)
        for r in order:
            for w in who:
                res = floor_cpu(px4.mavsdk_url, r, "standby", standby_s) if w == "floor" else px4_standby(v, r, standby_s, w == "baseline")
                out[(r, "standby", w)] = res
                print(B.kv_line(f"run vehicle=px4 repeat={i} rate={int(r)} phase=standby who={w}", res), flush=True)
        airborne = False
        for r in order:
            for w in who:
                if w == "floor":
                    res = floor_cpu(px4.mavsdk_url, r, "flying", flying_s) if airborne else None
                    if res is None:  # the floor cannot take off: it runs after a daemon has
                        continue
                else:
                    res = px4_flying(px4, v, r, flying_s, w == "baseline", airborne)
                    airborne = True
                out[(r, "flying", w)] = res
                print(B.kv_line(f"run vehicle=px4 repeat={i} rate={int(r)} phase=flying who={w}", res), flush=True)
            if ("floor" in who) and (r, "flying", "floor") not in out:
                res = floor_cpu(px4.mavsdk_url, r, "flying", flying_s)
                out[(r, "flying", "floor")] = res
                print(B.kv_line(f"run vehicle=px4 repeat={i} rate={int(r)} phase=flying who=floor", res), flush=True)
    return out


def summarise(runs: list[dict[tuple[float, str, str], dict[str, float]]], vehicle: str) -> list[str]:
    """One line per (rate, phase): medians over the repeats; ratio = median of the per-repeat
    daemon/floor ratios (each pair measured minutes apart on the same vehicle)."""
    import statistics

    def med(vals: list[float]) -> float:
        vals = [x for x in vals if isinstance(x, (int, float)) and math.isfinite(x)]
        return statistics.median(vals) if vals else math.nan

    keys = sorted({(r, ph) for run in runs for (r, ph, _) in run}, key=lambda k: (k[1] != "standby", k[0]))
    lines = []
    for r, ph in keys:
        d = [run[(r, ph, "daemon")] for run in runs if (r, ph, "daemon") in run]
        fl = [run[(r, ph, "floor")] for run in runs if (r, ph, "floor") in run]
        bl = [run[(r, ph, "baseline")] for run in runs if (r, ph, "baseline") in run]
        ratios = [run[(r, ph, "daemon")]["cpu_pct"] / run[(r, ph, "floor")]["cpu_pct"] for run in runs
                  if (r, ph, "daemon") in run and (r, ph, "floor") in run and run[(r, ph, "floor")]["cpu_pct"] > 0]
        fig = {"cpu_pct": med([x["cpu_pct"] for x in d]), "floor_pct": med([x["cpu_pct"] for x in fl]), "ratio": med(ratios)}
        if ph == "flying":
            fig["cpu_ms_per_law_run"] = med([10.0 * x["cpu_pct"] / x["rate_hz"] for x in d if x.get("rate_hz", 0) > 0])
            for k in ("e2e_p50_ms", "e2e_p99_ms", "state_age_p50_ms", "state_age_p99_ms", "wake_p99_ms", "jitter_p99_ms", "rate_hz", "ticks_per_s",
                      "deadline_ticks_per_s", "overruns", "law_dt_p50_ms", "law_dt_p99_ms", "rates_up_ms", "law_held_s", "engage_s"):
                fig[k] = med([x.get(k, math.nan) for x in d])
        if bl:
            fig["baseline_pct"] = med([x["cpu_pct"] for x in bl])
            if ph == "flying":
                fig["baseline_cpu_ms_per_law_run"] = med([10.0 * x["cpu_pct"] / x["rate_hz"] for x in bl if x.get("rate_hz", 0) > 0])
                fig["baseline_rate_hz"] = med([x.get("rate_hz", math.nan) for x in bl])
                fig["baseline_e2e_p50_ms"] = med([x.get("e2e_p50_ms", math.nan) for x in bl])
                fig["baseline_state_age_p50_ms"] = med([x.get("state_age_p50_ms", math.nan) for x in bl])
                fig["baseline_e2e_p99_ms"] = med([x.get("e2e_p99_ms", math.nan) for x in bl])
                fig["baseline_state_age_p99_ms"] = med([x.get("state_age_p99_ms", math.nan) for x in bl])
        fig["cpu_runs"] = "/".join(B.fmt(x["cpu_pct"], 2) for x in d)
        fig["floor_runs"] = "/".join(B.fmt(x["cpu_pct"], 2) for x in fl)
        fig["load"] = med([x["load"] for x in d + fl])
        lines.append(B.kv_line(f"runtime vehicle={vehicle} rate={int(r)} phase={ph}", fig))
    return lines


def soak(minutes: float, rate: float = 100.0) -> dict[str, float]:
    samples: list[tuple[float, float]] = []
    with start_simtap(params=SIM_PARAMS) as sim:
        with B.daemon_proc(sim, B.daemon_config(rate)) as d:
            d.wait_ready(lambda s: s["connected"] and s["state"] == "standby" and s["flight_mode"] != "UNKNOWN", 60.0)
            rep = d.ctl("takeoff", alt_m=TAKEOFF_ALT_M)
            if not rep.get("ok"):
                raise RuntimeError(f"takeoff refused: {rep}")
            d.wait_ready(lambda s: s["state"] == "engaged", 60.0)
            t0 = time.monotonic()
            c0 = B.cpu_seconds(d.proc.pid)
            while time.monotonic() - t0 < minutes * 60.0:
                samples.append((time.monotonic() - t0, B.mem_kb(d.proc.pid)["VmRSS"] / 1024.0))
                d.ctl("status")  # a client now and then, as a monitor would
                time.sleep(10.0)
            samples.append((time.monotonic() - t0, B.mem_kb(d.proc.pid)["VmRSS"] / 1024.0))
            cpu = 100.0 * (B.cpu_seconds(d.proc.pid) - c0) / (time.monotonic() - t0)
            hwm = B.mem_kb(d.proc.pid)["VmHWM"] / 1024.0
            st = d.ctl("status")["state"]
            engaged = st["state"] == "engaged"
            last_fs = (st.get("last_failsafe") or {}).get("reason")
            failsafes = [e for e in d.log_events() if e.get("event") == "failsafe"]
            slips = (sim.control.status().get("loop") or {}).get("slips", math.nan)
            B.stop_daemon(d)
    after = [(t, r) for t, r in samples if t >= 60.0] or samples
    n = len(after)
    mt = sum(t for t, _ in after) / n
    mr = sum(r for _, r in after) / n
    den = sum((t - mt) ** 2 for t, _ in after)
    slope = sum((t - mt) * (r - mr) for t, r in after) / den if den > 0 else 0.0  # MB/s
    return {"soak_minutes": minutes, "soak_rate_hz": rate, "soak_rss_start_mb": samples[0][1],
            "soak_rss_1min_mb": after[0][1], "soak_rss_end_mb": samples[-1][1], "soak_peak_rss_mb": hwm,
            "soak_growth_after_1min_mb": after[-1][1] - after[0][1], "soak_slope_kb_per_min": slope * 1024 * 60,
            "soak_cpu_pct": cpu, "soak_engaged_at_end": float(engaged), "soak_state_at_end": st["state"],
            "soak_last_failsafe": str(last_fs), "soak_failsafes": len(failsafes),
            "soak_failsafe_reasons": ",".join(sorted({str(e.get("reason")) for e in failsafes})) or "none", "soak_sim_slips": slips}


def median_figures(runs: list[dict[str, float]]) -> dict[str, float]:
    import statistics

    out: dict[str, float] = {}
    for k in runs[0]:
        vals = [r[k] for r in runs if k in r and isinstance(r[k], (int, float)) and math.isfinite(r[k])]
        out[k] = statistics.median(vals) if vals else math.nan
    if len(runs) > 1:
        for k in ("jitter_p99_ms", "e2e_p99_ms", "cpu_pct", "idle_cpu_pct"):
            vals = [r.get(k, math.nan) for r in runs]
            out[k + "_min"], out[k + "_max"] = min(vals), max(vals)
    out["repeats"] = float(len(runs))
    return out


def docs_section(args: argparse.Namespace, per_rate: dict[float, dict[str, float]], soaked: dict[str, float] | None, cmd: str) -> str:
    cols = [("rate_hz", "rate achieved (Hz)"), ("jitter_p50_ms", "jitter p50 (ms)"), ("jitter_p99_ms", "jitter p99 (ms)"),
            ("jitter_max_ms", "jitter max (ms)"), ("overruns", "overruns"), ("drift_ms", "drift (ms)"),
            ("state_age_p50_ms", "state age p50 (ms)"), ("state_age_p99_ms", "state age p99 (ms)"),
            ("e2e_p50_ms", "end-to-end p50 (ms)"), ("e2e_p99_ms", "end-to-end p99 (ms)"), ("e2e_max_ms", "end-to-end max (ms)"),
            ("uplink_p50_ms", "sample: vehicle -> daemon callback p50 (ms)"), ("uplink_p99_ms", "... p99 (ms)"),
            ("downlink_p50_ms", "setpoint: end of tick -> vehicle p50 (ms)"), ("downlink_p99_ms", "... p99 (ms)"),
            ("tick_p99_ms", "tick run time p99 (ms)"),
            ("e2e_read_p50_ms", "e2e to sim step p50 (ms)"), ("e2e_read_p99_ms", "e2e to sim step p99 (ms)"), ("e2e_samples", "e2e samples"),
            ("jitter_p99_ms_min", "jitter p99, least of the repeats (ms)"), ("jitter_p99_ms_max", "jitter p99, most of the repeats (ms)"),
            ("e2e_p99_ms_min", "end-to-end p99, least of the repeats (ms)"), ("e2e_p99_ms_max", "end-to-end p99, most of the repeats (ms)"),
            ("cpu_pct_min", "CPU %, least of the repeats"), ("cpu_pct_max", "CPU %, most of the repeats"), ("repeats", "repeats (medians above)"),
            ("cpu_pct", "CPU % of one core"), ("peak_rss_mb", "peak RSS (MB)"), ("idle_cpu_pct", "idle-connected CPU %"),
            ("idle_rss_mb", "idle RSS (MB)"), ("bare_loop_cpu_pct", "a bare Python loop waking at this rate: CPU %"), ("sim_cpu_pct", "sim's CPU % (same host)"), ("sim_slips", "sim real-time slips (4 ms steps)"), ("load_before", "load avg (1 min) before"),
            ("load_after", "load avg after")]
    rates = sorted(per_rate, key=lambda r: (abs(r), r < 0))  # a negative key: that rate's baseline run
    started = getattr(args, "started", None) or B.now_utc()
    lines = ["## Runtime (bench/runtime.py)", "", f"Command: `{cmd}`", "",
             B.machine_md().replace(f"- date: {B.now_utc()}", f"- date: {started} (measurement start)"), "",
             "| figure | " + " | ".join(f"{int(abs(r))} Hz" + (" baseline" if r < 0 else "") for r in rates) + " |", "|---|" + "---|" * len(rates)]
    for key, label in cols:
        lines.append(f"| {label} | " + " | ".join(B.fmt(per_rate[r].get(key, math.nan), 2) for r in rates) + " |")
    if soaked:
        lines += ["", f"Soak: plain `offboardd run` at {int(soaked['soak_rate_hz'])} Hz hovering for {B.fmt(soaked['soak_minutes'], 1)} min: "
                  f"RSS {B.fmt(soaked['soak_rss_start_mb'], 1)} MB at start, {B.fmt(soaked['soak_rss_1min_mb'], 1)} MB after 1 min, "
                  f"{B.fmt(soaked['soak_rss_end_mb'], 1)} MB at the end (peak {B.fmt(soaked['soak_peak_rss_mb'], 1)} MB); "
                  f"slope after the first minute {B.fmt(soaked['soak_slope_kb_per_min'], 1)} kB/min; CPU {B.fmt(soaked['soak_cpu_pct'], 1)} %; "
                  f"engaged at the end: {'yes' if soaked.get('soak_engaged_at_end') else 'no'}"
                  + (f" (state {soaked['soak_state_at_end']}, last failsafe {soaked.get('soak_last_failsafe')})" if not soaked.get('soak_engaged_at_end') and 'soak_state_at_end' in soaked else "")
                  + (f"; failsafes during the soak: {B.fmt(soaked.get('soak_failsafes', math.nan), 0)} ({soaked.get('soak_failsafe_reasons', '?')}), "
                     f"sim slips {B.fmt(soaked.get('soak_sim_slips', math.nan), 0)}" if "soak_failsafes" in soaked else "")
                  + ". No fault is injected in the soak: a failsafe there is the host starving the daemon or the sim "
                  "(position_stale = no position sample for 0.3 s)."]
    lines += ["", "Targets (100 Hz): p99 jitter < 1 ms, end-to-end p99 < 5 ms, < 10 % of one core, flat memory.", ""]
    r100 = per_rate.get(100.0)
    b100 = per_rate.get(-100.0)
    notes = []
    if r100:
        vs = (lambda k, d=2: f" (baseline {B.fmt(b100.get(k), d)})") if b100 else (lambda k, d=2: "")
        met = lambda ok: "met" if ok else "NOT met"  # noqa: E731
        j99, e99, cpu = r100.get("jitter_p99_ms", math.inf), r100.get("e2e_p99_ms", math.inf), r100.get("cpu_pct", math.inf)
        notes.append(f"- jitter p99 at 100 Hz {B.fmt(j99, 2)} ms{vs('jitter_p99_ms')}: {met(j99 < 1.0)}. The deadline is a Linux "
                     "timerfd armed at the absolute CLOCK_MONOTONIC time and read through the event loop (asyncio's own "
                     "sleep rounds its epoll timeout up to a whole millisecond: p50 ~1 ms late by construction); what is "
                     "left is scheduling on the shared 2-core host and the GIL held by MAVSDK's callback thread.")
        notes.append(f"- end-to-end p99 at 100 Hz {B.fmt(e99, 2)} ms (p50 {B.fmt(r100.get('e2e_p50_ms'), 2)}){vs('e2e_p99_ms')}: {met(e99 < 5.0)}. "
                     "The deadlines are phase-locked to the ODOMETRY arrivals (control.phase_lock): 1 ms after the latest "
                     "arrival of the cycle, where PX4's 4 ms stream scheduler puts the 100 Hz samples on two phases 2 ms "
                     f"apart, so a sample waits ~1-3 ms (state age p50 {B.fmt(r100.get('state_age_p50_ms'), 2)} / p99 "
                     f"{B.fmt(r100.get('state_age_p99_ms'), 2)} ms){vs('state_age_p99_ms')}; the baseline waits for a fixed, "
                     "arbitrary phase. The tail is samples that arrive after the locked deadline (uplink tail) and wait a period.")
        notes.append(f"- CPU at 100 Hz {B.fmt(cpu, 1)} % of one core{vs('cpu_pct', 1)}, idle-connected "
                     f"{B.fmt(r100.get('idle_cpu_pct'), 1)} %{vs('idle_cpu_pct', 1)}: {met(cpu < 10.0)}. A Python process that does "
                     f"nothing but wake at 100 Hz costs {B.fmt(r100.get('bare_loop_cpu_pct'), 1)} % here (measured in the same run); "
                     "MAVSDK's receive and timer threads are about half of the rest. The daemon switches off the streams it "
                     "does not read (connection.unused_streams_off: ~400 messages a second fewer for MAVSDK to parse), takes the "
                     "attitude from ODOMETRY, and its watchdog thread sleeps to the deadline instead of polling. The run-to-run "
                     "spread on this host is large (least/most of the repeats in the table).")
    if soaked and abs(soaked["soak_slope_kb_per_min"]) > 100.0:
        notes.append(f"- memory is not flat: {B.fmt(soaked['soak_slope_kb_per_min'], 1)} kB/min after the first minute.")
    lines += notes
    lines += ["", "Method: bench/simtap.py timestamps at the vehicle (ODOMETRY handed to the kernel; kernel receive time of "
              "SET_ATTITUDE_TARGET); bench/daemonprobe.py records which sample each tick used and what it sent, so each "
              "arriving setpoint is paired with the sample it was computed from. \"e2e to sim step\" adds the wait for the "
              "sim's 4 ms physics step that reads its socket. Jitter = wake-up time minus the absolute deadline. "
              "CPU/RSS of the engaged runs are of the probe process (the daemon + a per-tick append of a few us); the soak is "
              "plain `offboardd run`. Baseline = the same daemon with control.phase_lock and connection.unused_streams_off "
              "false (the timerfd and the watchdog change are in both). With --repeats the two configurations alternate "
              "and every figure is the median of its runs."]
    return "\n".join(lines)


def parse_output(text: str) -> tuple[dict[float, dict[str, float]], dict[str, float] | None, str]:
    per: dict[float, dict[str, float]] = {}
    soaked = None
    cmd = ""
    started = ""
    for line in text.splitlines():
        name, _, rest = line.partition(" ")
        if name == "command":
            cmd = rest.strip()
            continue
        if name == "started":
            started = rest.strip()
            continue
        figs = {}
        for kv in rest.split():
            k, _, v = kv.partition("=")
            try:
                figs[k] = float(v)
            except ValueError:
                pass  # a text value (e.g. soak_state_at_end=engaged): not a figure
        if name.startswith("runtime_baseline_") and name.endswith("hz"):
            per[-float(name[len("runtime_baseline_"):-2])] = figs
        elif name.startswith("runtime_") and name.endswith("hz"):
            per[float(name[len("runtime_"):-2])] = figs
        elif name == "runtime_soak":
            soaked = figs
    return per, soaked, cmd, started


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicle", choices=("sim", "px4"), default="sim",
                    help="sim: the built-in simulated vehicle (vehicle-side timing taps); px4: real PX4 SITL "
                         "(daemon.px4sitl.launcher), standby and flying phases beside the floor program")
    ap.add_argument("--rates", default=None, help="control rates, Hz (comma separated; sim: 50,100,250, px4: 50,100)")
    ap.add_argument("--seconds", type=float, default=60.0, help="measured window per rate, s")
    ap.add_argument("--idle-seconds", type=float, default=20.0, help="idle-connected window per rate, s")
    ap.add_argument("--soak-minutes", type=float, default=0.0, help="RSS soak at 100 Hz, minutes (0 = none)")
    ap.add_argument("--repeats", type=int, default=1, help="runs per rate (and per configuration); figures are medians")
    ap.add_argument("--baseline", action="store_true",
                    help="also run each rate with control.phase_lock and connection.unused_streams_off false, side by side")
    ap.add_argument("--baseline-repo", metavar="DIR",
                    help="--vehicle px4 with --baseline: the baseline is the daemon of the checkout DIR (e.g. a clone of main) "
                         "with the daemon's own configuration: a before/after of the code, interleaved in one run")
    ap.add_argument("--write-docs", action="store_true", help="replace the runtime section of docs/BENCHMARKS.md")
    ap.add_argument("--summarise", metavar="FILE", help="measure nothing: print the summary lines from the 'run vehicle=...' lines of this script's saved output")
    ap.add_argument("--from-output", metavar="FILE", help="measure nothing: rewrite the docs section from this script's saved output")
    args = ap.parse_args()
    global BASELINE_REPO
    if args.baseline_repo:
        if args.vehicle != "px4" or not args.baseline:
            ap.error("--baseline-repo goes with --vehicle px4 --baseline")
        if not os.path.isfile(os.path.join(args.baseline_repo, "daemon", "__main__.py")):
            ap.error(f"--baseline-repo {args.baseline_repo}: no daemon/ package there")
        BASELINE_REPO = os.path.abspath(args.baseline_repo)
    if args.summarise:
        runs: dict[tuple[str, int], dict[tuple[float, str, str], dict[str, float]]] = {}
        for line in open(args.summarise):
            if not line.startswith("run vehicle="):
                continue
            kv = dict(x.split("=", 1) for x in line.split()[1:] if "=" in x)
            figs = {}
            for k, v in kv.items():
                try:
                    figs[k] = float(v)
                except ValueError:
                    pass
            runs.setdefault((kv["vehicle"], int(kv["repeat"])), {})[(float(kv["rate"]), kv["phase"], kv["who"])] = figs
        for veh in sorted({v for v, _ in runs}):
            for line in summarise([r for (v, _), r in sorted(runs.items()) if v == veh], veh):
                print(line)
        return 0
    if args.from_output:
        per, soaked, cmd, args.started = parse_output(open(args.from_output).read())
        B.write_section("runtime", docs_section(args, per, soaked, cmd or "(from saved output)"))
        return 0
    rates = [float(r) for r in (args.rates or ("50,100" if args.vehicle == "px4" else "50,100,250")).split(",") if r.strip()]
    for r in rates:
        if not 10.0 <= r <= 250.0:
            ap.error(f"--rates: {r} outside the daemon's 10..250 Hz")
    per_rate: dict[float, dict[str, float]] = {}
    print("command .venv/bin/python bench/runtime.py " + " ".join(sys.argv[1:]), flush=True)
    args.started = f"{B.now_utc()}, load average {B.loadavg()}"
    print("started " + args.started, flush=True)
    if args.vehicle == "px4":
        px4_runs = [px4_repeat(rates, args.idle_seconds, args.seconds, i, args.baseline) for i in range(args.repeats)]
        for line in summarise(px4_runs, "px4"):
            print(line, flush=True)
        print(f"finished {B.now_utc()}, load average {B.loadavg()}", flush=True)
        return 0
    sim_runs: list[dict[tuple[float, str, str], dict[str, float]]] = []
    for r in rates:
        # repeats interleave the two configurations, so a noisy minute on the shared host hits
        # both; each figure is then the median over the repeats
        runs: dict[bool, list[dict[str, float]]] = {False: [], True: []}
        for i in range(args.repeats):
            for base in ((False, True) if args.baseline else (False,)):
                res = run_rate(r, args.seconds, args.idle_seconds, None, baseline=base)
                runs[base].append(res)
                if not base:
                    sim_runs.append({(r, "standby", "daemon"): {"cpu_pct": res["idle_cpu_pct"], "load": res["load_before"]},
                                     (r, "standby", "floor"): {"cpu_pct": res["floor_idle_pct"], "load": res["floor_load"]},
                                     (r, "flying", "daemon"): {**res, "load": res["load"]},
                                     (r, "flying", "floor"): {"cpu_pct": res["floor_pct"], "load": res["floor_load"]}})
                print(B.kv_line(f"run_{'baseline_' if base else ''}{int(r)}hz_{i}", res), flush=True)
        for base, lst in runs.items():
            if lst:
                med = median_figures(lst)
                per_rate[-r if base else r] = med
                print(B.kv_line(f"runtime_{'baseline_' if base else ''}{int(r)}hz", med), flush=True)
    for line in summarise(sim_runs, "sim"):
        print(line, flush=True)
    soaked = soak(args.soak_minutes) if args.soak_minutes > 0 else None
    if soaked:
        print(B.kv_line("runtime_soak", soaked), flush=True)
    if args.write_docs:
        cmd = ".venv/bin/python bench/runtime.py " + " ".join(sys.argv[1:])
        B.write_section("runtime", docs_section(args, per_rate, soaked, cmd.strip()))
    final: dict[str, Any] = {}
    for r, res in per_rate.items():
        for k in ("rate_hz", "jitter_p50_ms", "jitter_p99_ms", "jitter_max_ms", "overruns", "drift_ms", "state_age_p50_ms",
                  "state_age_p99_ms", "e2e_p50_ms", "e2e_p99_ms", "cpu_pct", "peak_rss_mb", "idle_cpu_pct", "idle_rss_mb"):
            final[f"r{int(r)}_{k}" if r > 0 else f"baseline{int(-r)}_{k}"] = res.get(k, math.nan)
    if soaked:
        final["soak_slope_kb_per_min"] = soaked["soak_slope_kb_per_min"]
        final["soak_growth_after_1min_mb"] = soaked["soak_growth_after_1min_mb"]
    final["load"] = B.loadavg().split()[0]
    print(B.kv_line("runtime", final))
    return 0


if __name__ == "__main__":
    sys.exit(main())
