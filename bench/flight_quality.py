"""Flight quality: offboardd vs the vehicle's own position controller, same trajectories, same run.

    .venv/bin/python bench/flight_quality.py --quick [--write-docs]     (~10 min)
    .venv/bin/python bench/flight_quality.py [--models sihsim_quadx,x500] [--seeds 0,1,2] [--tolerant] [--write-docs]
    .venv/bin/python bench/flight_quality.py --vehicle px4 [--runs 3] [--parallel 2] [--raw DIR] [--write-docs]
    .venv/bin/python bench/flight_quality.py --vehicle px4 --from-raw DIR --write-docs     (figures again, no flying)

``--vehicle px4``: the same programme on real PX4 SITL (SIH quadrotor, ../shared/px4-sitl/, started
through daemon/px4sitl on locked free instances, at most two at once): offboardd (``offboardd run``,
profile sitl_sih_quadx, ``follow`` at 50 Hz) against PX4's own mc_pos_control (bench/fq_px4.py: the
same trajectory as SET_POSITION_TARGET_LOCAL_NED), interleaved runs, medians and [min..max], SIH
ground truth on PX4's clock and each controller's own estimate; no wind (SIH has no wind model);
payload via SIH_MASS; failsafe = the commanding program stops (daemon: follow TTL -> Hold; PX4:
COM_OF_LOSS_T -> Hold). Sections flight_quality_px4 in docs/BENCHMARKS.md, docs/bench/px4_*.png.

For each model (daemon profile: sihsim_quadx -> sim, x500 -> sim_x500) and seed, two fresh
simulated vehicles (bench/simtap.py: ``offboardd sim --estimator ekf2`` plus a payload hook, the
estimate erring as EKF2 on real PX4 SITL does) fly the same programme, one after the other:

- offboardd: ``offboardd run`` as its own process (attitude + thrust offboard); the trajectory is
  streamed at 50 Hz as ``follow`` commands (target position + velocity + acceleration, no offset) over its
  control socket, from one persistent connection.
- px4: the sim's own PX4-like position controller; the same trajectory streamed at 50 Hz as
  SET_POSITION_TARGET_LOCAL_NED (position + velocity + acceleration, yaw held) in OFFBOARD from pymavlink.

Programme (sim time; after take-off to 2.5 m and 5 s at the start point P0):
hover (30 s; quick 10), 5 m north step (10 s), 3 m climb step (10 s), back to P0, a 3 m circle
at 2 m/s (2 laps; quick 1), a figure eight (A = 3 m, peak 2.1 m/s; 2 cycles; quick 1), hover in
5 m/s wind from the south with 2 m/s gusts (after 10 s, quick 6: 20 s, quick 10; then 12 s calm), +20 % mass in hover (15 s), and the
failsafe hand-over (offboardd: the vehicle stops sending position, the daemon hands over to
Hold; px4: the setpoint stream stops, PX4's offboard-loss action is Hold), 8 s.

Every figure against the ground truth and against the vehicle's own estimate (truth["estimate"]).
Circle/eight errors are taken after the speed ramp (3 s) plus 1 s. Step figures on the step
axis: rise 10-90 %, overshoot, 2 % settling (nan: not settled in the window). Payload: altitude
dip and recovery (back within 0.1 m for good) against the altitude held just before, hover-thrust estimate error 5 s after the change
(offboardd: the law's estimate from status; px4: the sim PX4's MPC_USE_HTE estimate).
A PNG per scenario in docs/bench/ (first seed of each model). Last line ``flight_quality ...``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import socket
import sys
import threading
import time
from typing import Any, Callable

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import benchlib as B  # noqa: E402
from bench.simtap import start_simtap  # noqa: E402

PROFILE = {"sihsim_quadx": "sim", "x500": "sim_x500"}
SIM_PARAMS = {"COM_OBL_RC_ACT": 5}
TAKEOFF_ALT_M = 2.5
SEND_HZ = 50.0
DAEMON_EXTRA = "failsafe:\n  tracking_error_max_m: 50.0\n"  # a 5 m step is a step, not a fault
SIM_ESTIMATOR = ("--estimator", "ekf2")  # offboardd sim: EKF2's errors as fitted to real PX4 SITL
TOLERANT = False  # --tolerant: the widened watchdogs of --vehicle px4 for the sim too (comparable)
Vec = tuple[float, float, float]


# ------------------------------------------------------------------ drivers
class OffboarddDriver:
    name = "offboardd"

    def __init__(self, sim: Any, d: Any) -> None:
        self.sim, self.d = sim, d
        self.s: Any = None
        self.f: Any = None
        self.last: dict[str, Any] = {}
        self.streaming = True

    def req(self, cmd: str, **kw: Any) -> dict[str, Any]:
        line = b""
        for attempt in range(2):
            if self.s is None:  # one persistent connection, opened once the socket exists
                self.s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                self.s.settimeout(10.0)
                self.s.connect(self.d.sock)
                self.f = self.s.makefile("rb")
            try:
                self.s.sendall((json.dumps({"cmd": cmd, **kw}) + "\n").encode())
                line = self.f.readline()
            except OSError:
                line = b""
            if line:
                break
            # the daemon drops a client idle for 10 s (e.g. while the bench waits for the climb)
            self.close()
            self.s = None
        rep = json.loads(line)
        if rep.get("ok"):
            self.last = rep["state"]
        return rep

    def takeoff(self) -> None:
        self.d.wait_ready(lambda s: s["connected"] and s["state"] == "standby" and s["flight_mode"] != "UNKNOWN", 60.0)
        rep = self.req("takeoff", alt_m=TAKEOFF_ALT_M)
        if not rep.get("ok"):
            raise RuntimeError(f"takeoff refused: {rep}")
        self.d.wait_ready(lambda s: s["state"] == "engaged", 60.0)

    def send(self, pos: Vec, vel: Vec, acc: Vec) -> None:
        if self.streaming:
            rep = self.req("follow", n=pos[0], e=pos[1], d=pos[2], vn=vel[0], ve=vel[1], vd=vel[2], an=acc[0], ae=acc[1], ad=acc[2])
            if not rep.get("ok"):
                raise RuntimeError(f"follow refused: {rep}")

    def hover_thrust_estimate(self) -> float:
        rep = self.req("status")
        v = rep.get("state", {}).get("hover_thrust")
        return float(v) if v is not None else math.nan

    def trigger_failsafe(self) -> None:
        self.streaming = False
        self.sim.control.inject("position_stop", on=True)

    def close(self) -> None:
        with contextlib.suppress(OSError, AttributeError):
            self.f.close()
            self.s.close()


class Px4Driver:
    """A small companion script: pymavlink, SET_POSITION_TARGET_LOCAL_NED in OFFBOARD."""

    name = "px4"

    def __init__(self, sim: Any) -> None:
        from pymavlink import mavutil

        self.sim = sim
        self.mavutil = mavutil
        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{sim.mavlink_port}", source_system=245, source_component=191)
        self._stop = threading.Event()
        self.streaming = True
        self.yaw = 0.0
        self.m.recv_match(type="HEARTBEAT", blocking=True, timeout=20)  # learn the vehicle's address
        self._rx = threading.Thread(target=self._drain, daemon=True, name="px4driver-rx")
        self._rx.start()

    def _drain(self) -> None:
        last_hb = 0.0
        while not self._stop.is_set():
            with contextlib.suppress(Exception):
                self.m.recv_match(blocking=True, timeout=0.05)
            if time.monotonic() - last_hb > 1.0:
                last_hb = time.monotonic()
                with contextlib.suppress(Exception):
                    self.m.mav.heartbeat_send(18, 8, 0, 0, 4)  # MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID

    def _cmd(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(1, 1, command, 0, *p)

    def takeoff(self) -> None:
        c = self.sim.control
        c.wait_for(lambda t: t["home_ned"] is not None, 20.0)
        for _ in range(5):
            self._cmd(400, 1.0)  # arm
            try:
                c.wait_for(lambda t: t["armed"], 2.0)
                break
            except Exception:
                continue
        self._cmd(22)  # NAV_TAKEOFF (MIS_TAKEOFF_ALT 2.5 m)
        c.wait_for(lambda t: t["mode"] == "AUTO_LOITER" and abs(t["vel_ned"][2]) < 0.2 and t["time_in_air_s"] > 2.0, 40.0)
        tr = c.truth()
        e = tr["estimate"]
        q = e["q_ned_frd"]
        self.yaw = math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
        p = tuple(e["pos_ned"])
        t_end = time.monotonic() + 1.2  # PX4 wants the stream before OFFBOARD
        while time.monotonic() < t_end:
            self.send(p, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            time.sleep(1.0 / SEND_HZ)
        for _ in range(5):
            self._cmd(176, 1.0, 6.0, 0.0)  # DO_SET_MODE custom main OFFBOARD
            self.send(p, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            time.sleep(0.1)
            if c.truth()["mode"] == "OFFBOARD":
                break
        else:
            raise RuntimeError("px4 baseline: OFFBOARD not entered")

    def send(self, pos: Vec, vel: Vec, acc: Vec) -> None:
        if self.streaming:
            mask = 0x800  # yaw rate ignored; position, velocity and acceleration used
            self.m.mav.set_position_target_local_ned_send(0, 1, 1, 1, mask, pos[0], pos[1], pos[2], vel[0], vel[1], vel[2],
                                                          acc[0], acc[1], acc[2], self.yaw, 0.0)

    def hover_thrust_estimate(self) -> float:
        return float(self.sim.control.request("bench_hover")["px4_hte"])

    def trigger_failsafe(self) -> None:
        self.streaming = False  # the companion dies: PX4's offboard loss (COM_OF_LOSS_T) -> Hold

    def close(self) -> None:
        self._stop.set()
        self._rx.join(1.0)
        with contextlib.suppress(Exception):
            self.m.close()


# ------------------------------------------------------------------ trajectories
def ramped_phase(t: float, omega: float, ramp_s: float) -> tuple[float, float]:
    """Phase and phase rate with the rate ramped linearly from 0 over ramp_s."""
    if t < ramp_s:
        return 0.5 * omega * t * t / ramp_s, omega * t / ramp_s
    return 0.5 * omega * ramp_s + omega * (t - ramp_s), omega


def circle(p0: Vec, radius: float, speed: float, ramp_s: float) -> Callable[[float], tuple[Vec, Vec]]:
    w = speed / radius
    c = (p0[0] - radius, p0[1], p0[2])  # starts at p0, heading east

    def f(t: float) -> tuple[Vec, Vec]:
        ph, dph = ramped_phase(t, w, ramp_s)
        return ((c[0] + radius * math.cos(ph), c[1] + radius * math.sin(ph), c[2]),
                (-radius * math.sin(ph) * dph, radius * math.cos(ph) * dph, 0.0))
    return f


def eight(p0: Vec, a: float, omega: float, ramp_s: float) -> Callable[[float], tuple[Vec, Vec]]:
    def f(t: float) -> tuple[Vec, Vec]:
        ph, dph = ramped_phase(t, omega, ramp_s)
        return ((p0[0] + a * math.sin(ph), p0[1] + 0.5 * a * math.sin(2 * ph), p0[2]),
                (a * math.cos(ph) * dph, a * math.cos(2 * ph) * dph, 0.0))
    return f


def traj_acc(traj: Callable[[float], tuple[Vec, Vec]], t: float, h: float = 1e-3) -> Vec:
    """The trajectory's acceleration (central difference of its velocity), fed forward to both."""
    (_, v1), (_, v0) = traj(t + h), traj(max(0.0, t - h))
    dt = t + h - max(0.0, t - h)
    return ((v1[0] - v0[0]) / dt, (v1[1] - v0[1]) / dt, (v1[2] - v0[2]) / dt)


def still(p: Vec) -> Callable[[float], tuple[Vec, Vec]]:
    return lambda t: (p, (0.0, 0.0, 0.0))


# ------------------------------------------------------------------ flying
class Flight:
    def __init__(self, sim: Any, drv: Any) -> None:
        self.sim, self.drv = sim, drv
        self.rows: list[dict[str, Any]] = []
        self.marks: dict[str, float] = {}

    def fly(self, tag: str, seconds: float, traj: Callable[[float], tuple[Vec, Vec]],
            at: Callable[[float, "Flight"], None] | None = None) -> None:
        """Stream traj (a function of sim time since the start of this segment) for `seconds` of
        sim time; record truth, estimate and setpoint. `at(t)` is called each cycle (events)."""
        c = self.sim.control
        tr = c.truth()
        t0 = tr["t_s"]
        self.marks[tag] = t0
        period = 1.0 / SEND_HZ
        nxt = time.monotonic()
        wall_end = time.monotonic() + 3 * seconds + 20
        while True:
            t = tr["t_s"] - t0
            if t >= seconds or time.monotonic() > wall_end:
                break
            pos, vel = traj(t)
            acc = traj_acc(traj, t)
            if at is not None:
                at(t, self)
            self.drv.send(pos, vel, acc)
            self.rows.append({"tag": tag, "t": t, "t_s": tr["t_s"], "sp": pos, "sp_vel": vel, "pos": tr["pos_ned"],
                              "est": tr["estimate"]["pos_ned"], "mode": tr["mode"], "crashed": tr["crashed"]})
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))
            tr = c.truth()

    def seg(self, tag: str) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["tag"] == tag]


def programme(sim: Any, drv: Any, quick: bool, wind: bool = True) -> tuple[Flight, dict[str, float]]:
    c = sim.control
    ground_d = c.truth()["pos_ned"][2]
    drv.takeoff()
    c.wait_for(lambda t: t["pos_ned"][2] < ground_d - (TAKEOFF_ALT_M - 0.3) and abs(t["vel_ned"][2]) < 0.2, 40.0)
    tr = c.truth()
    e = tr["estimate"]["pos_ned"]
    home_d = tr["home_ned"][2] if tr["home_ned"] else 0.0
    p0: Vec = (round(e[0], 1), round(e[1], 1), round(home_d - TAKEOFF_ALT_M, 1))
    fl = Flight(sim, drv)
    extra: dict[str, float] = {}
    fl.fly("settle", 5.0, still(p0))
    fl.fly("hover", 10.0 if quick else 30.0, still(p0))
    p1: Vec = (p0[0] + 5.0, p0[1], p0[2])
    fl.fly("step_h", 10.0, still(p1))
    p2: Vec = (p1[0], p1[1], p1[2] - 3.0)
    fl.fly("step_v", 10.0, still(p2))
    fl.fly("back", 8.0, still(p0))
    laps = 1 if quick else 2
    fl.fly("circle", 3.0 + laps * 2 * math.pi * 3.0 / 2.0, circle(p0, 3.0, 2.0, 3.0))
    fl.fly("back2", 4.0, still(p0))
    w8 = 0.5
    fl.fly("eight", 3.0 + laps * 2 * math.pi / w8, eight(p0, 3.0, w8, 3.0))
    fl.fly("back3", 4.0, still(p0))

    def wind_on(t: float, f: Flight) -> None:
        if "wind_on" not in extra:
            extra["wind_on"] = 1.0
            c.inject("wind", n=5.0, e=0.0, d=0.0, gust=2.0)
    if wind:  # (SIH on real PX4 has no wind model)
        fl.fly("wind_settle", 6.0 if quick else 10.0, still(p0), wind_on)
        fl.fly("wind", 10.0 if quick else 20.0, still(p0))
        c.inject("wind", n=0.0, e=0.0, d=0.0, gust=0.0)
        extra["gust_left_m_s"] = norm(c.request("bench_calm")["gust_was"], (0.0, 0.0, 0.0))  # sim bug work-around
        fl.fly("calm", 12.0, still(p0))  # the wind integrators unwind before the payload

    def payload(t: float, f: Flight) -> None:
        if "payload_t" not in extra and t >= 1.0:
            extra["payload_t"] = t
            c.request("bench_payload", mass_factor=1.2)
        if "payload_t" in extra and "hte_est" not in extra and t >= extra["payload_t"] + 5.0:
            extra["hte_est"] = drv.hover_thrust_estimate()
            extra["hte_true"] = float(c.request("bench_hover")["true_hover_thrust"])
    fl.fly("payload", 16.0, still(p0), payload)
    c.request("bench_payload", mass_factor=1.0)
    fl.fly("unload", 8.0, still(p0))

    def failsafe(t: float, f: Flight) -> None:
        if "failsafe_t" not in extra and t >= 1.0:
            extra["failsafe_t"] = t
            drv.trigger_failsafe()
    fl.fly("failsafe", 9.0, still(p0), failsafe)
    hold = [r for r in fl.seg("failsafe") if r["mode"] == "AUTO_LOITER"]
    extra["hold_after_s"] = (hold[0]["t"] - extra.get("failsafe_t", 0.0)) if hold else math.nan
    extra["crashed"] = float(any(r["crashed"] for r in fl.rows))
    return fl, extra


# ------------------------------------------------------------------ metrics
def norm(a: Any, b: Any) -> float:
    return math.sqrt(sum((float(x) - float(y)) ** 2 for x, y in zip(a, b)))


def rms(v: list[float]) -> float:
    return math.sqrt(sum(x * x for x in v) / len(v)) if v else math.nan


def step_figures(rows: list[dict[str, Any]], axis: int, start: float, size: float, src: str) -> dict[str, float]:
    y = [((r[src][axis] - start) / size, r["t"]) for r in rows]
    out: dict[str, float] = {}
    t10 = next((t for v, t in y if v >= 0.1), math.nan)
    t90 = next((t for v, t in y if v >= 0.9), math.nan)
    out["rise_s"] = t90 - t10
    out["overshoot_pct"] = max(0.0, (max(v for v, _ in y) - 1.0) * 100.0)
    outside = [t for v, t in y if abs(v - 1.0) > 0.02]
    if not outside:
        out["settle_s"] = 0.0
    elif outside[-1] >= y[-1][1] - 0.5:
        out["settle_s"] = math.nan  # still outside the band at the end of the window
    else:
        out["settle_s"] = outside[-1]
    return out


def metrics(fl: Flight, extra: dict[str, float]) -> dict[str, float]:
    m: dict[str, float] = {}
    for src, sfx in (("pos", ""), ("est", "_est")):
        for tag in ("hover", "wind"):
            e = [norm(r[src], r["sp"]) for r in fl.seg(tag)]
            m[f"{tag}_rms_m{sfx}"] = rms(e)
            m[f"{tag}_max_m{sfx}"] = max(e) if e else math.nan
        for tag, skip in (("circle", 4.0), ("eight", 4.0)):
            e = [norm(r[src], r["sp"]) for r in fl.seg(tag) if r["t"] >= skip]
            m[f"{tag}_rms_m{sfx}"] = rms(e)
            m[f"{tag}_max_m{sfx}"] = max(e) if e else math.nan
        # horizontal and vertical apart: against the truth the vertical is mostly the estimator's
        # own height error (GNSS height), which no controller flying on the estimate can remove
        for tag, skip in (("hover", 0.0), ("circle", 4.0), ("eight", 4.0)):
            seg = [r for r in fl.seg(tag) if r["t"] >= skip]
            m[f"{tag}_h_rms_m{sfx}"] = rms([norm(r[src][:2], r["sp"][:2]) for r in seg])
            m[f"{tag}_v_rms_m{sfx}"] = rms([float(r[src][2]) - float(r["sp"][2]) for r in seg])
        sh = fl.seg("step_h")
        if sh:
            start_n = fl.seg("hover")[-1][src][0] if fl.seg("hover") else sh[0][src][0]
            for k, v in step_figures(sh, 0, start_n, sh[0]["sp"][0] - start_n, src).items():
                m[f"step_h_{k}{sfx}"] = v
        sv = fl.seg("step_v")
        if sv:
            start_d = sh[-1][src][2] if sh else sv[0][src][2]
            for k, v in step_figures(sv, 2, start_d, sv[0]["sp"][2] - start_d, src).items():
                m[f"step_v_{k}{sfx}"] = v
        pl = fl.seg("payload")
        tp = extra.get("payload_t", math.nan)
        before = [r[src][2] for r in pl if r["t"] < tp]
        after = [r for r in pl if r["t"] >= tp]
        if after and before:
            # against where it hovered just before (the estimate's offset from the truth cancels)
            ref = sum(before) / len(before)
            dz = [(r[src][2] - ref, r["t"]) for r in after]
            m[f"payload_dip_m{sfx}"] = max(0.0, max(v for v, _ in dz))
            out_band = [t for v, t in dz if abs(v) > 0.1]
            m[f"payload_recovery_s{sfx}"] = (0.0 if not out_band else (math.nan if out_band[-1] >= dz[-1][1] - 0.5 else out_band[-1] - tp))
        fs = fl.seg("failsafe")
        tf = extra.get("failsafe_t", math.nan)
        after = [r for r in fs if r["t"] >= tf]
        if after:
            p_at = after[0][src]
            e = [norm(r[src], p_at) for r in after]
            m[f"failsafe_max_dev_m{sfx}"] = max(e)
            m[f"failsafe_end_dev_m{sfx}"] = e[-1]
    # The estimator's own horizontal error (truth - estimate, both about the take-off point: its drift
    # since take-off plus its noise): what every controller flying on the estimate carries into the
    # ground-truth figures. A perfect controller's truth RMS is about this, so a truth ratio cannot go
    # much below (this) / (the other controller's truth RMS). "_wander": the same less its mean over
    # the segment (the noise and wander alone, without the slowly drifting offset).
    for tag, skip in (("hover", 0.0), ("circle", 4.0), ("eight", 4.0)):
        seg = [r for r in fl.seg(tag) if r["t"] >= skip and all(math.isfinite(float(x)) for x in r["est"][:2])]
        if seg:
            d = [(float(r["pos"][0]) - float(r["est"][0]), float(r["pos"][1]) - float(r["est"][1])) for r in seg]
            mx, my = sum(a for a, _ in d) / len(d), sum(b for _, b in d) / len(d)
            m[f"{tag}_ekf_h_rms_m"] = rms([math.hypot(a, b) for a, b in d])
            m[f"{tag}_ekf_h_wander_m"] = rms([math.hypot(a - mx, b - my) for a, b in d])
    m["payload_hover_thrust_err"] = abs(extra.get("hte_est", math.nan) - extra.get("hte_true", math.nan))
    m["failsafe_hold_after_s"] = extra.get("hold_after_s", math.nan)
    m["crashed"] = extra.get("crashed", 0.0)
    return m


# ------------------------------------------------------------------ one vehicle
def fly_one(controller: str, model: str, seed: int, quick: bool, rate_hz: float) -> tuple[Flight, dict[str, float]]:
    # The simulator's estimate errs as EKF2 on real PX4 SITL does (daemon/sim/estimator.py ekf2_sih),
    # so that its figures predict the real-PX4 ones (docs/SIM_FIDELITY.md, flight response).
    with start_simtap(model=model, seed=seed, params=dict(SIM_PARAMS, COM_OF_LOSS_T=2.0) if TOLERANT else SIM_PARAMS,
                      extra_args=SIM_ESTIMATOR) as sim:
        if controller == "offboardd":
            extra_cfg = TOLERANT_EXTRA if TOLERANT else DAEMON_EXTRA
            with B.daemon_proc(sim, B.daemon_config(rate_hz, PROFILE[model], extra_cfg)) as d:
                drv = OffboarddDriver(sim, d)
                try:
                    fl, extra = programme(sim, drv, quick)
                finally:
                    drv.close()
                    B.stop_daemon(d)
        else:
            drv2 = Px4Driver(sim)
            try:
                fl, extra = programme(sim, drv2, quick)
            finally:
                drv2.close()
    return fl, extra


# ------------------------------------------------------------------ plots
SCEN = {"hover": "hover 30 s", "step_h": "5 m horizontal step", "step_v": "3 m vertical step", "circle": "3 m circle at 2 m/s",
        "eight": "figure eight", "wind": "hover in 5 m/s wind + gusts", "payload": "+20 % mass in hover", "failsafe": "failsafe hand-over to Hold"}


def plot(model: str, seed: int, flights: dict[str, Flight]) -> list[str]:
    return plot_scenarios(flights, SCEN, f"fq_{model}", "t (s)", "setpoint",
                          f"{{title}}: {model}, seed {seed} (setpoint vs offboardd vs the vehicle's own controller)")


def plot_scenarios(flights: dict[str, Flight], scen: dict[str, str], prefix: str, t_label: str, ref: str, suptitle: str) -> list[str]:
    """One PNG per scenario (``{prefix}_{tag}.png``): the track (or the stepped axis, or the error
    in the plane) and the distance to the reference, truth and estimate, of each controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(B.FIG_DIR, exist_ok=True)
    paths = []
    colors = {"offboardd": "tab:blue", "px4": "tab:orange"}
    for tag, title in scen.items():
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
        ref_drawn = False  # the reference is the same for every controller: drawn once
        for name, fl in flights.items():
            rows = fl.seg(tag)
            if not rows:
                continue
            t = [r["t"] for r in rows]
            axis = 0 if tag == "step_h" else 2 if tag in ("step_v", "payload") else None
            if tag in ("circle", "eight"):
                ax1.plot([r["pos"][1] for r in rows], [r["pos"][0] for r in rows], color=colors[name], label=f"{name} (truth)")
                if not ref_drawn:
                    ax1.plot([r["sp"][1] for r in rows], [r["sp"][0] for r in rows], "k--", lw=0.8, label=ref)
                ax1.set_xlabel("east (m)")
                ax1.set_ylabel("north (m)")
                ax1.set_aspect("equal", "datalim")
            elif axis is not None:
                sgn = -1.0 if axis == 2 else 1.0
                ax1.plot(t, [sgn * r["pos"][axis] for r in rows], color=colors[name], label=f"{name} (truth)")
                ax1.plot(t, [sgn * r["est"][axis] for r in rows], color=colors[name], alpha=0.4, lw=0.8, label=f"{name} (estimate)")
                if not ref_drawn:
                    ax1.plot(t, [sgn * r["sp"][axis] for r in rows], "k--", lw=0.8, label=ref)
                ax1.set_xlabel(t_label)
                ax1.set_ylabel("north (m)" if axis == 0 else "altitude -D (m)")
            else:
                ax1.plot([r["pos"][1] - r["sp"][1] for r in rows], [r["pos"][0] - r["sp"][0] for r in rows], color=colors[name], label=f"{name} (truth)")
                ax1.set_xlabel("east error (m)")
                ax1.set_ylabel("north error (m)")
                ax1.set_aspect("equal", "datalim")
            ref_drawn = True
            ax2.plot(t, [norm(r["pos"], r["sp"]) for r in rows], color=colors[name], label=f"{name} vs truth")
            ax2.plot(t, [norm(r["est"], r["sp"]) for r in rows], color=colors[name], alpha=0.4, lw=0.8, label=f"{name} vs estimate")
        ax2.set_xlabel(t_label)
        ax2.set_ylabel(f"|position - {ref}| (m)")
        ax1.legend(fontsize=7)
        ax2.legend(fontsize=7)
        fig.suptitle(suptitle.format(title=title))
        fig.tight_layout()
        path = os.path.join(B.FIG_DIR, f"{prefix}_{tag}.png")
        fig.savefig(path, dpi=80)
        plt.close(fig)
        paths.append(path)
    return paths


# ------------------------------------------------------------------ report (sim)
ROWS = [("hover_rms_m", "hover RMS (m)"), ("hover_max_m", "hover max (m)"),
        ("step_h_rise_s", "5 m step rise (s)"), ("step_h_overshoot_pct", "5 m step overshoot (%)"), ("step_h_settle_s", "5 m step 2 % settling (s)"),
        ("step_v_rise_s", "3 m climb rise (s)"), ("step_v_overshoot_pct", "3 m climb overshoot (%)"), ("step_v_settle_s", "3 m climb 2 % settling (s)"),
        ("circle_rms_m", "circle RMS (m)"), ("circle_max_m", "circle max (m)"), ("eight_rms_m", "eight RMS (m)"), ("eight_max_m", "eight max (m)"),
        ("wind_rms_m", "wind RMS (m)"), ("wind_max_m", "wind max (m)"),
        ("payload_dip_m", "payload altitude dip (m)"), ("payload_recovery_s", "payload recovery (s)"),
        ("failsafe_max_dev_m", "failsafe max deviation (m)"), ("failsafe_end_dev_m", "failsafe final offset (m)")]
TRACKING = ("hover_rms_m", "circle_rms_m", "eight_rms_m", "wind_rms_m")
ERRORS = TRACKING + ("hover_max_m", "circle_max_m", "eight_max_m", "wind_max_m", "payload_dip_m", "failsafe_max_dev_m")
WHY = {
    "hover": "In a still hover both controllers sit on the estimate (compare the estimate columns); the truth figure "
             "is the estimator's own wander, which differs between the two vehicles (same seed, different timing), so "
             "it only averages out over seeds.",
    "circle": "Both get the same position, velocity and acceleration (the centripetal v^2/r = 1.33 m/s^2) fed "
              "forward; what the vehicle's own controller still lags by is the rotor drag (a velocity-proportional "
              "force it does not model), which the law's drag term (OFB_DRAG_XY) feeds forward.",
    "eight": "As for the circle, with larger and changing accelerations on the turns.",
    "wind": "Both hold against the wind with their velocity integrators; the window starts a fixed time after the "
            "wind comes on, so the figure is mostly how fast the integrator winds up.",
    "payload_dip": "The law's hover-thrust estimate and vertical integrator take up the extra weight more slowly than "
                   "the vehicle's own (see the hover-thrust estimate error 5 s after the change).",
    "failsafe_max_dev": "Not the same event for both: for offboardd the vehicle stops sending position, the daemon "
                        "detects it (position_stale, 0.3 s) and hands over to Hold, where PX4's position controller "
                        "starts cold (no integrator state); for px4 the setpoint stream stops and PX4, already "
                        "flying its own warm controller, switches to Hold after COM_OF_LOSS_T. The extra deviation "
                        "comes from that hand-over (0.3 s flown on the last position, then PX4's Hold starting cold), "
                        "not from tracking.",
}


def mean(v: list[float]) -> float:
    v = [x for x in v if math.isfinite(x)]
    return sum(v) / len(v) if v else math.nan


def ratio(a: float, b: float) -> float:
    return a / b if math.isfinite(a) and math.isfinite(b) and b > 0 else math.nan


def docs_section(results: dict[str, dict[str, dict[str, list[float]]]], cmd: str, loads: list[str], figs: list[str]) -> str:
    lines = ["## Flight quality (bench/flight_quality.py)", "", f"Command: `{cmd}`", "",
             B.machine_md({"load average during the runs (1/5/15 min, per vehicle)": "; ".join(loads)}), "",
             "offboardd = the daemon flying attitude + thrust (follow commands, position + velocity + acceleration at 50 Hz); "
             "px4 = the sim's own PX4-like position controller fed the same trajectory as SET_POSITION_TARGET_LOCAL_NED "
             "(position + velocity + acceleration) in OFFBOARD. Mean over seeds; ratio = offboardd / px4 (<= 1: offboardd no worse). "
             "\"est\" = against the vehicle's own estimate instead of the ground truth.", ""]
    notes = []
    for model, per in results.items():
        lines += [f"### {model} (profile {PROFILE[model]})", "",
                  "| figure | offboardd | px4 | ratio | offboardd (est) | px4 (est) | ratio (est) |", "|---|---|---|---|---|---|---|"]
        for key, label in ROWS:
            a, b = mean(per["offboardd"].get(key, [])), mean(per["px4"].get(key, []))
            ae, be = mean(per["offboardd"].get(key + "_est", [])), mean(per["px4"].get(key + "_est", []))
            lines.append(f"| {label} | {B.fmt(a)} | {B.fmt(b)} | {B.fmt(ratio(a, b), 2)} | {B.fmt(ae)} | {B.fmt(be)} | {B.fmt(ratio(ae, be), 2)} |")
            if key in ERRORS:
                goal = 0.5 if key.startswith(("circle", "eight")) else 1.0
                r = ratio(a, b)
                if not (r <= goal):
                    notes.append(f"- {model} {label}: ratio {B.fmt(r, 2)} against the goal <= {goal} (truth; against the estimate "
                                 f"{B.fmt(ratio(ae, be), 2)}): NOT met. {next((v for k, v in WHY.items() if key.startswith(k)), '')}")
        a, b = mean(per["offboardd"].get("payload_hover_thrust_err", [])), mean(per["px4"].get("payload_hover_thrust_err", []))
        lines.append(f"| payload hover-thrust estimate error after 5 s | {B.fmt(a)} | {B.fmt(b)} | {B.fmt(ratio(a, b), 2)} | | | |")
        a, b = mean(per["offboardd"].get("failsafe_hold_after_s", [])), mean(per["px4"].get("failsafe_hold_after_s", []))
        lines.append(f"| failsafe: Hold entered after (s) | {B.fmt(a)} | {B.fmt(b)} | | | | |")
        crashes = sum(sum(per[c].get("crashed", [])) for c in per)
        lines.append(f"| crashes | {int(sum(per['offboardd'].get('crashed', [])))} | {int(sum(per['px4'].get('crashed', [])))} | | | | |")
        lines.append("")
        if crashes:
            notes.append(f"- {model}: {int(crashes)} crash(es) in the run.")
    lines += ["Goals: tracking ratio <= 1.0 on every scenario, <= 0.5 on the circle and the figure eight.", ""]
    lines += notes or ["- all goals met in this run."]
    lines += ["", "Figures (first seed of each model): " + ", ".join(f"[{os.path.basename(p)}](bench/{os.path.basename(p)})" for p in figs), ""]
    for p in figs:
        if p.endswith(("_circle.png", "_eight.png", "_step_h.png", "_payload.png")):
            lines.append(f"![{os.path.basename(p)}](bench/{os.path.basename(p)})")
    return "\n".join(lines)


# ------------------------------------------------------------------ real PX4 SITL (--vehicle px4)
PX4_PROFILE = "sitl_sih_quadx"
# The shared 2-core host runs at load 5-20 while other work goes on: the daemon's stall watchdog
# (0.25 s) and stale-position check (0.3 s) then hand over to Hold mid-programme. This bench
# measures tracking, so they are widened (every trip is still logged); the follow TTL stays at
# 1.0 s, which is the failsafe event measured (the same as PX4's COM_OF_LOSS_T for the baseline).
TOLERANT_EXTRA = DAEMON_EXTRA + "  loop_stall_s: 1.0\n  position_stale_s: 1.0\n  setpoint_ttl_s: 2.0\n"
PX4_DAEMON_EXTRA = TOLERANT_EXTRA
_LIVE: list[Any] = []  # PX4 instances running, closed on SIGTERM too
_LIVE_CHILDREN: list[Any] = []  # --parallel 2: the per-flight processes
PX4_SCEN = {k: v for k, v in SCEN.items() if k != "wind"}


class OffboarddPx4Driver(OffboarddDriver):
    """offboardd flying real PX4: its estimate is the position in its reply to each request."""

    def __init__(self, veh: Any, d: Any) -> None:
        super().__init__(veh, d)
        veh.control.estimate_fn = self.estimate

    def estimate(self) -> Vec:
        p = self.last.get("position_ned")
        return (float(p[0]), float(p[1]), float(p[2])) if p else (math.nan, math.nan, math.nan)

    def takeoff(self) -> None:
        # ...and PX4 has told the daemon it is armable with a home (SYS_STATUS comes at 1 Hz in
        # standby: a take-off sent before the first health report is refused up front)
        self.d.wait_ready(lambda s: s["connected"] and s["state"] == "standby" and s["flight_mode"] != "UNKNOWN"
                          and s.get("position_ned") is not None
                          and bool((s.get("vehicle_ready") or {}).get("armable")) and bool((s.get("vehicle_ready") or {}).get("home_ok")), 90.0)
        self.req("status")
        self.sim.control.home_ned = self.estimate()  # the estimate on the ground: altitudes relative to it
        super().takeoff()

    def send(self, pos: Vec, vel: Vec, acc: Vec) -> None:
        if self.streaming:
            super().send(pos, vel, acc)
        else:
            self.req("status")  # keeps the estimate coming after the trajectory stops

    def trigger_failsafe(self) -> None:
        # the commanding program stops (the same event as for the baseline): the follow setpoint
        # expires after failsafe.setpoint_ttl_s and the daemon hands the vehicle to PX4's Hold
        self.streaming = False


def fly_one_px4(controller: str, quick: bool, rate_hz: float, profile_set: dict[str, str] | None = None) -> tuple[Flight, dict[str, float]]:
    from bench.fq_px4 import Px4BaselineDriver, Px4Vehicle

    with Px4Vehicle() as veh:
        _LIVE.append(veh)
        if controller == "offboardd":
            cfg = B.daemon_config(rate_hz, PX4_PROFILE, PX4_DAEMON_EXTRA)
            if profile_set:  # the bench's own profile: sitl_sih_quadx with these changes
                cfg = B.daemon_config(rate_hz, "bench", PX4_DAEMON_EXTRA) + "profiles:\n  bench:\n    extends: sitl_sih_quadx\n" + "".join(
                    f"    {k}: {v}\n" for k, v in profile_set.items())
            with B.daemon_proc(veh, cfg) as d:
                _LIVE.append(d)
                drv = OffboarddPx4Driver(veh, d)
                try:
                    fl, extra = programme(veh, drv, quick, wind=False)
                except Exception:
                    tail = [ln for ln in open(d.log_path, errors="replace").read().splitlines() if '"command":"follow"' not in ln and "setpoint_source" not in ln]
                    print("daemon log tail:\n" + "\n".join(tail[-25:]), flush=True)
                    raise
                finally:
                    drv.close()
                    B.stop_daemon(d)
                    _LIVE.remove(d)
        else:
            drv2 = Px4BaselineDriver(veh)
            try:
                t_end = time.monotonic() + 30.0
                while not all(math.isfinite(v) for v in drv2.est) and time.monotonic() < t_end:
                    time.sleep(0.05)
                veh.control.home_ned = drv2.est
                fl, extra = programme(veh, drv2, quick, wind=False)
            finally:
                drv2.close()
        extra["instance"] = float(veh.instance)
        _LIVE.remove(veh)
    return fl, extra


def med(v: list[float]) -> float:
    v = sorted(x for x in v if math.isfinite(x))
    if not v:
        return math.nan
    n = len(v)
    return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])


def spread(v: list[float]) -> str:
    f = [x for x in v if math.isfinite(x)]
    return f"{B.fmt(min(f), 2)}..{B.fmt(max(f), 2)}" if f else "nan"


PX4_ROWS = [("hover_h_rms_m", "hover horizontal RMS (m)"), ("hover_v_rms_m", "hover vertical RMS (m)"),
            ("hover_rms_m", "hover 3-D RMS (m)"),
            ("step_h_rise_s", "5 m step rise 10-90 % (s)"), ("step_h_overshoot_pct", "5 m step overshoot (%)"),
            ("step_h_settle_s", "5 m step 2 % settling (s)"),
            ("step_v_rise_s", "3 m climb rise 10-90 % (s)"), ("step_v_overshoot_pct", "3 m climb overshoot (%)"),
            ("circle_h_rms_m", "circle horizontal RMS (m)"), ("circle_rms_m", "circle 3-D RMS (m)"), ("circle_max_m", "circle 3-D max (m)"),
            ("eight_h_rms_m", "eight horizontal RMS (m)"), ("eight_rms_m", "eight 3-D RMS (m)"), ("eight_max_m", "eight 3-D max (m)"),
            ("payload_dip_m", "payload altitude dip (m)"), ("payload_recovery_s", "payload recovery (s)"),
            ("hover_ekf_h_rms_m", "hover: estimator's horizontal error RMS (m)"),
            ("circle_ekf_h_rms_m", "circle: estimator's horizontal error RMS (m)"),
            ("eight_ekf_h_rms_m", "eight: estimator's horizontal error RMS (m)"),
            ("failsafe_max_dev_m", "failsafe max deviation (m)"), ("failsafe_end_dev_m", "failsafe final offset (m)")]

# (figure, source suffix, kind, bound): ratio offboardd/px4 <= bound, or for "abs" the value itself
PX4_GOALS = [("circle_h_rms_m", "", "ratio", 0.4), ("circle_rms_m", "", "ratio", 0.4),
             ("eight_h_rms_m", "", "ratio", 0.4), ("eight_rms_m", "", "ratio", 0.4),
             ("step_h_overshoot_pct", "", "ratio", 1.0), ("step_h_rise_s", "", "ratio", 1.0),
             ("step_v_overshoot_pct", "_est", "le", 0.0), ("step_v_rise_s", "_est", "ratio", 1.0),
             ("hover_h_rms_m", "", "ratio", 0.5), ("hover_v_rms_m", "_est", "ratio", 1.0),
             ("payload_hte_err_rel", "", "abs", 0.03), ("payload_dip_m", "", "ratio", 1.0)]


def px4_goal_lines(per: dict[str, dict[str, list[float]]]) -> list[str]:
    lines = ["| goal | offboardd | px4 | ratio | bound | met |", "|---|---|---|---|---|---|"]
    for key, sfx, kind, bound in PX4_GOALS:
        a, b = med(per["offboardd"].get(key + sfx, [])), med(per["px4"].get(key + sfx, []))
        src = "estimate" if sfx else "truth"
        if kind == "abs":
            ok = a <= bound
            lines.append(f"| {key} ({src}) | {B.fmt(a)} | {B.fmt(b)} | | <= {bound} | {'yes' if ok else '**no**'} |")
        elif kind == "le":  # overshoot: offboardd's <= px4's (ratio undefined when px4's is 0)
            ok = a <= b + 1e-9
            lines.append(f"| {key} ({src}) | {B.fmt(a)} | {B.fmt(b)} | {B.fmt(ratio(a, b), 2)} | <= px4 | {'yes' if ok else '**no**'} |")
        else:
            r = ratio(a, b)
            ok = r <= bound
            lines.append(f"| {key} ({src}) | {B.fmt(a)} | {B.fmt(b)} | {B.fmt(r, 2)} | <= {bound} | {'yes' if ok else '**no**'} |")
    return lines


def px4_docs_section(per: dict[str, dict[str, list[float]]], cmd: str, loads: list[str], figs: list[str], runs: int) -> str:
    lines = ["## Flight quality on real PX4 SITL (bench/flight_quality.py --vehicle px4)", "", f"Command: `{cmd}`", "",
             B.machine_md({"PX4": "PX4 SITL SIH quadrotor X (../shared/px4-sitl, main 752ecd3), COM_OBL_RC_ACT=5, "
                                  "default parameters otherwise",
                           "load average at the start of each flight (1/5/15 min)": "; ".join(loads)}), "",
             f"{runs} runs per controller, the two controllers flown side by side on two PX4 instances in each round. "
             "offboardd = `offboardd run` (profile sitl_sih_quadx) flying attitude + thrust, the trajectory streamed as "
             "`follow` (position + velocity + acceleration, 50 Hz); px4 = PX4's own mc_pos_control fed the same trajectory "
             "as SET_POSITION_TARGET_LOCAL_NED (position + velocity + acceleration) in OFFBOARD. Truth = SIH ground truth "
             "(HIL_STATE_QUATERNION, PX4's map projection about the take-off point), time = PX4's simulation time; "
             "est = against the controller's own estimate (offboardd: the position the daemon reports; px4: "
             "LOCAL_POSITION_NED). Median [min..max] over the runs; ratio = median offboardd / median px4. "
             "SIH has no wind model, so no wind scenario here.", "",
             "| figure | offboardd | px4 | ratio | offboardd (est) | px4 (est) | ratio (est) |", "|---|---|---|---|---|---|---|"]
    for key, label in PX4_ROWS:
        oa, pa = per["offboardd"].get(key, []), per["px4"].get(key, [])
        oe, pe = per["offboardd"].get(key + "_est", []), per["px4"].get(key + "_est", [])
        lines.append(f"| {label} | {B.fmt(med(oa))} [{spread(oa)}] | {B.fmt(med(pa))} [{spread(pa)}] | {B.fmt(ratio(med(oa), med(pa)), 2)} "
                     f"| {B.fmt(med(oe))} [{spread(oe)}] | {B.fmt(med(pe))} [{spread(pe)}] | {B.fmt(ratio(med(oe), med(pe)), 2)} |")
    for key, label in (("payload_hte_err_rel", "payload hover-thrust estimate error 5 s after (fraction of true)"),
                       ("failsafe_hold_after_s", "failsafe: Hold seen after (s, 1 Hz heartbeat)"), ("crashed", "crashes")):
        oa, pa = per["offboardd"].get(key, []), per["px4"].get(key, [])
        lines.append(f"| {label} | {B.fmt(med(oa))} [{spread(oa)}] | {B.fmt(med(pa))} [{spread(pa)}] | | | | |")
    lines += ["", "Goals (issue 13), medians:", ""] + px4_goal_lines(per)
    floors = []
    for tag in ("circle", "eight", "hover"):
        ekf, px4_truth = med(per["offboardd"].get(f"{tag}_ekf_h_rms_m", [])), med(per["px4"].get(f"{tag}_h_rms_m", []))
        floors.append(f"{tag} {B.fmt(ekf)} m / {B.fmt(px4_truth)} m = {B.fmt(ratio(ekf, px4_truth), 2)}")
    lines += ["", "The estimator's floor under the ground-truth goals: a controller that tracked its estimate perfectly "
              "would still be off the truth by the estimator's own error, so the best truth ratio reachable is about "
              "(offboardd's estimator error) / (PX4's truth RMS): " + "; ".join(floors) + "."]
    lines += ["", "Figures (first run): " + ", ".join(f"[{os.path.basename(p)}](bench/{os.path.basename(p)})" for p in figs), ""]
    return "\n".join(lines)


def main_px4(args: argparse.Namespace) -> int:
    import glob

    import signal

    def _term(*_a: Any) -> None:  # SIGTERM: stop every PX4 we started, then exit
        for ch in list(_LIVE_CHILDREN):
            with contextlib.suppress(Exception):
                ch.terminate()
        for ch in list(_LIVE_CHILDREN):
            with contextlib.suppress(Exception):
                ch.wait(20)
        for v in list(_LIVE):
            with contextlib.suppress(Exception):
                v.px4.close() if hasattr(v, "px4") else v.kill()
        os._exit(143)
    signal.signal(signal.SIGTERM, _term)
    profile_set = dict(kv.split("=", 1) for kv in args.profile_set.split(",") if kv) if args.profile_set else None
    per: dict[str, dict[str, list[float]]] = {"offboardd": {}, "px4": {}}
    loads: list[str] = []
    first: dict[str, Flight] = {}
    results: dict[tuple[int, str], tuple[Flight, dict[str, float], str]] = {}
    if args.from_raw:
        for path in sorted(glob.glob(os.path.join(args.from_raw, "px4_r*_*.json"))):
            run, ctrl = os.path.basename(path)[len("px4_r"):-len(".json")].split("_", 1)
            raw = json.load(open(path))
            fl = Flight(None, None)
            fl.rows, fl.marks = raw["rows"], raw["marks"]
            results[(int(run), ctrl)] = (fl, raw["extra"], raw.get("load", "?"))
        runs = len({k[0] for k in results})
    else:
        runs = args.runs

        def one(run: int, ctrl: str) -> None:
            load = f"r{run}/{ctrl} {B.loadavg()}"
            err = None
            for attempt in range(2):  # a PX4 that fails to come up is retried once, never a bad flight
                try:
                    fl, extra = fly_one_px4(ctrl, args.quick, args.rate, profile_set)
                    results[(run, ctrl)] = (fl, extra, load)
                    if args.raw:
                        os.makedirs(args.raw, exist_ok=True)
                        with open(os.path.join(args.raw, f"px4_r{run}_{ctrl}.json"), "w") as f:
                            json.dump({"rows": fl.rows, "marks": fl.marks, "extra": extra, "load": load, "quick": args.quick}, f)
                    return
                except Exception as e:  # noqa: BLE001 -- reported, the other flights go on
                    err = e
                    print(f"flight r{run} {ctrl} attempt {attempt} failed: {e!r}"[:2000], flush=True)
            print(f"flight r{run} {ctrl} FAILED: {err!r}"[:300], flush=True)

        if args.one_flight:  # a child of the parallel mode: one flight into the raw dir
            run_s, ctrl = args.one_flight.split(":")
            one(int(run_s), ctrl)
            return 0 if (int(run_s), ctrl) in results else 1
        import subprocess
        import tempfile

        raw_dir = args.raw or tempfile.mkdtemp(prefix="fq_px4_raw_")
        for run in range(runs):
            order = ("offboardd", "px4") if run % 2 == 0 else ("px4", "offboardd")
            if args.parallel >= 2:
                # one process per flight: two flights in one Python process share one GIL with
                # four MAVLink parsers and stall each other's 50 Hz streams on a loaded host
                procs = []
                for c in order:
                    cmd = [sys.executable, os.path.abspath(__file__), "--vehicle", "px4", "--one-flight", f"{run}:{c}",
                           "--raw", raw_dir, "--rate", str(args.rate)]
                    cmd += ["--quick"] if args.quick else []
                    cmd += ["--profile-set", args.profile_set] if args.profile_set else []
                    procs.append(subprocess.Popen(cmd))
                    _LIVE_CHILDREN.append(procs[-1])
                    time.sleep(3.0)  # stagger the boots
                for pr in procs:
                    pr.wait()
                    _LIVE_CHILDREN.remove(pr)
            else:
                for c in order:
                    one(run, c)
        if args.parallel >= 2:
            for path in sorted(glob.glob(os.path.join(raw_dir, "px4_r*_*.json"))):
                run_s, ctrl = os.path.basename(path)[len("px4_r"):-len(".json")].split("_", 1)
                if int(run_s) >= runs:
                    continue
                raw = json.load(open(path))
                fl = Flight(None, None)
                fl.rows, fl.marks = raw["rows"], raw["marks"]
                results[(int(run_s), ctrl)] = (fl, raw["extra"], raw.get("load", "?"))
    for (run, ctrl), (fl, extra, load) in sorted(results.items()):
        m = metrics(fl, extra)
        ht = extra.get("hte_true", math.nan)
        m["payload_hte_err_rel"] = m["payload_hover_thrust_err"] / ht if ht and math.isfinite(ht) else math.nan
        loads.append(load)
        for k, v in m.items():
            per[ctrl].setdefault(k, []).append(v)
        if ctrl not in first:
            first[ctrl] = fl
        print(B.kv_line(f"flight_px4_r{run}_{ctrl}", m), flush=True)
    figs: list[str] = []
    if args.write_docs and first:
        figs = plot_px4(first)
        argv = ["DIR" if i > 0 and sys.argv[i - 1] in ("--raw", "--from-raw") else a for i, a in enumerate(sys.argv) if i > 0]
        cmd = (".venv/bin/python bench/flight_quality.py " + " ".join(argv)).strip()
        B.write_section(args.section, px4_docs_section(per, cmd, loads, figs, runs))
    final: dict[str, Any] = {}
    for key in ("circle_h_rms_m", "eight_h_rms_m", "hover_h_rms_m", "step_h_overshoot_pct", "step_h_rise_s", "payload_dip_m"):
        a, b = med(per["offboardd"].get(key, [])), med(per["px4"].get(key, []))
        final[f"{key}_offboardd"], final[f"{key}_px4"], final[f"{key}_ratio"] = a, b, ratio(a, b)
    final["runs"] = runs
    final["load"] = B.loadavg().split()[0]
    print(B.kv_line("flight_quality_px4", final))
    return 0


def plot_px4(flights: dict[str, Flight]) -> list[str]:
    return plot_scenarios(flights, PX4_SCEN, "px4", "t (s, PX4 sim time)", "reference",
                          "{title}: real PX4 SITL (SIH), ground truth: offboardd vs PX4's own position controller")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="one seed, shorter hover/wind, one lap (sihsim_quadx and x500)")
    ap.add_argument("--models", default="sihsim_quadx,x500")
    ap.add_argument("--seeds", default=None, help="comma separated (default 0,1,2; --quick: 0)")
    ap.add_argument("--rate", type=float, default=50.0, help="the daemon's control rate (its default: 50 Hz)")
    ap.add_argument("--raw", metavar="DIR", help="also write every flight's samples as JSON into DIR")
    ap.add_argument("--from-raw", metavar="DIR", help="fly nothing: recompute figures, plots and docs from a --raw DIR")
    ap.add_argument("--write-docs", action="store_true", help="replace the flight-quality section of docs/BENCHMARKS.md and the PNGs")
    ap.add_argument("--vehicle", choices=("sim", "px4"), default="sim",
                    help="sim: the built-in simulator (both models); px4: real PX4 SITL (SIH quadrotor, ../shared/px4-sitl)")
    ap.add_argument("--runs", type=int, default=3, help="--vehicle px4: runs per controller")
    ap.add_argument("--parallel", type=int, default=2, choices=(1, 2), help="--vehicle px4: PX4 instances at once (at most 2)")
    ap.add_argument("--profile-set", default="", metavar="NAME=V,...",
                    help="--vehicle px4: fly offboardd with sitl_sih_quadx changed by these parameters (e.g. OFB_SHAPE_AUTO=0)")
    ap.add_argument("--section", default="flight_quality_px4", help="--vehicle px4: docs/BENCHMARKS.md section to write")
    ap.add_argument("--one-flight", default="", metavar="RUN:CTRL", help=argparse.SUPPRESS)
    ap.add_argument("--tolerant", action="store_true",
                    help="sim: the daemon watchdogs of --vehicle px4 (stall 1 s, stale 1 s, follow TTL 2 s), for comparable figures")
    args = ap.parse_args()
    if args.vehicle == "px4":
        return main_px4(args)
    global TOLERANT
    TOLERANT = args.tolerant
    models = [m for m in args.models.split(",") if m]
    for m in models:
        if m not in PROFILE:
            ap.error(f"--models: unknown model {m!r} (known: {', '.join(PROFILE)})")
    seeds = [int(s) for s in (args.seeds or ("0" if args.quick else "0,1,2")).split(",")]
    results: dict[str, dict[str, dict[str, list[float]]]] = {}
    loads: list[str] = []
    figs: list[str] = []
    if args.from_raw:
        import glob

        found = sorted(glob.glob(os.path.join(args.from_raw, "*_s*_*.json")))
        models = [m for m in models if any(os.path.basename(f).startswith(m + "_s") for f in found)]
        seeds = sorted({int(os.path.basename(f).rsplit("_s", 1)[1].split("_")[0]) for f in found})
    for model in models:
        per: dict[str, dict[str, list[float]]] = {"offboardd": {}, "px4": {}}
        for seed in seeds:
            flights = {}
            for ctrl in ("offboardd", "px4"):
                if args.from_raw:
                    path = os.path.join(args.from_raw, f"{model}_s{seed}_{ctrl}.json")
                    if not os.path.exists(path):
                        continue
                    raw = json.load(open(path))
                    fl, extra = Flight(None, None), raw["extra"]
                    fl.rows, fl.marks = raw["rows"], raw["marks"]
                    loads.append(raw.get("load", f"{model}/{seed}/{ctrl} ?"))
                else:
                    loads.append(f"{model}/{seed}/{ctrl} {B.loadavg()}")
                    try:
                        fl, extra = fly_one(ctrl, model, seed, args.quick, args.rate)
                    except Exception as e:  # noqa: BLE001 -- a starved host: one retry, said so
                        print(f"flight {model}/{seed}/{ctrl} failed, retried: {e!r}"[:300], flush=True)
                        fl, extra = fly_one(ctrl, model, seed, args.quick, args.rate)
                m = metrics(fl, extra)
                flights[ctrl] = fl
                if args.raw and not args.from_raw:
                    os.makedirs(args.raw, exist_ok=True)
                    with open(os.path.join(args.raw, f"{model}_s{seed}_{ctrl}.json"), "w") as f:
                        json.dump({"rows": fl.rows, "marks": fl.marks, "extra": extra, "metrics": m, "load": loads[-1],
                                   "quick": args.quick}, f)
                for k, v in m.items():
                    per[ctrl].setdefault(k, []).append(v)
                print(B.kv_line(f"flight_{model}_s{seed}_{ctrl}", m), flush=True)
            if seed == seeds[0] and args.write_docs:
                figs += plot(model, seed, flights)
        results[model] = per
    if args.write_docs:
        cmd = (".venv/bin/python bench/flight_quality.py " + " ".join(sys.argv[1:])).strip()
        B.write_section("flight_quality", docs_section(results, cmd, loads, figs))
    final: dict[str, Any] = {}
    for model, per in results.items():
        short = "quadx" if model == "sihsim_quadx" else model
        for key in TRACKING + ("step_h_overshoot_pct", "payload_dip_m", "failsafe_max_dev_m"):
            a, b = mean(per["offboardd"].get(key, [])), mean(per["px4"].get(key, []))
            final[f"{short}_{key}_offboardd"] = a
            final[f"{short}_{key}_px4"] = b
            final[f"{short}_{key}_ratio"] = ratio(a, b)
    final["seeds"] = len(seeds)
    final["load"] = B.loadavg().split()[0]
    print(B.kv_line("flight_quality", final))
    return 0


if __name__ == "__main__":
    sys.exit(main())
