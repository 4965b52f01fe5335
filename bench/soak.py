"""Soak: `offboardd run` against a vehicle for N minutes of random commands, mode changes and
injected faults: the built-in simulator (``--vehicle sim``, default) or a real PX4 SITL
(``--vehicle px4``). One loop, one set of commands, one judgement; a vehicle adapter supplies
what differs (how the vehicle and the daemon start, the ground truth, the faults it can inject,
what a vehicle restart is).

Every step picks, at random (seeded), one of: goto, velocity with a time to live, hold,
waypoints, follow, a stick mode with virtual sticks, OFFBOARD again, land; or a fault: the
daemon frozen by SIGSTOP/SIGCONT (its event loop and its watchdog thread stall together), or one
of the vehicle's own (below). After a failsafe or a takeover it waits for the vehicle to settle
and engages again; on the ground it takes off again. Now and then it lands and restarts the
vehicle on the same MAVLink port (a PX4 reboot): the daemon must re-attach and send nothing to
the new vehicle until it is engaged again.

``--vehicle sim``: ``daemon.sim.testing.start_sim`` and ``tests.service.harness.daemon_process``;
faults from the sim's control channel (link drop, heartbeats stop, position stop/freeze,
estimator reset jump, packet loss, delay, gusts, the pilot's mode switch). The restart is a
battery swap: the sim's battery drains with the thrust (about 20 min of hover); below 30 % it
lands and a fresh sim starts on the same port.

``--vehicle px4``: a real PX4 SITL (SIH quadrotor) through ``daemon/px4sitl/launcher.start_px4``
(a free instance, COM_OBL_RC_ACT=5), ground truth from ``daemon/px4sitl/ground_truth.py`` (PX4's
clock; crashed = tilt > 80 deg, or the ground hit faster than 2 m/s), the daemon through
``daemon/px4sitl/daemon_run.run_daemon`` with its link through ``daemon/px4sitl/relay.py``. Faults:
link drop (blackholed both ways), packet loss, delay (both ways), heartbeats stop (HEARTBEAT
frames dropped), position stop (ODOMETRY frames dropped), and a ground station's mode switch to
POSCTL or Hold (DO_SET_MODE over pymavlink to PX4's GCS port 18570+N). The restart is PX4 itself
stopped and started again on the same instance (``--restart-after``, then every
``--restart-every`` s, each once on the ground). Sim-only (not injectable into real PX4 from
outside): position freeze (EKF2 does not repeat a sample), estimate jump (no EKF2 reset on
demand), wind/gusts (none into SIH from outside).

Judged:
- crashes: ground truth ``crashed`` ever true;
- exceptions: unhandled exceptions in the daemon's log (events carrying ``exception``, or
  tick_failed / controller_failed / command_failed, or any Traceback line);
- stuck: the daemon in ``engaging`` for more than 15 s of vehicle time, a re-engage refused or
  not confirmed 5 times in a row, ``status`` not answered, the process gone, or no re-attach to
  a restarted vehicle within 60 s of vehicle time;
- restart_touched: after a restart the daemon armed the vehicle, left standby or sent setpoints
  before it was engaged again (watched for 3 s of vehicle time);
- RSS and open fds of the daemon: sampled every 10 s; growth from the end of the warm-up (the
  first fifth of the run, at least 20 s) to the end;
- the count of each failsafe reason the daemon logged.

    .venv/bin/python bench/soak.py --minutes 30 --write-doc
    .venv/bin/python bench/soak.py --vehicle px4 --minutes 10 --seed 1 --write-doc

Exit status 0 when crashes=exceptions=stuck=restart_touched=0, the daemon exited 0 on SIGTERM,
RSS grew less than --rss-max-mb and fds by at most FD_SLACK (4). Last line: ``soak key=value ...``.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import math
import os
import random
import re
import shutil
import signal
import socket
import sys
import tempfile
import time
from typing import Any, Callable, Iterator

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from daemon.ctl import DaemonUnreachable  # noqa: E402
from daemon.sim.testing import SimError, start_sim  # noqa: E402

DOC = os.path.join(ROOT, "docs", "RELIABILITY.md")
SECTIONS = {"sim": ("<!-- soak:start -->", "<!-- soak:end -->", "Soak"),
            "px4": ("<!-- soak-px4:start -->", "<!-- soak-px4:end -->", "Soak against real PX4 SITL")}
# Open fds that come and go with what the daemon is doing at the sample: the flight log being
# written (one per engagement), a control-socket client being served, MAVSDK's sockets across a
# reconnect. A leak grows with every command or fault (hundreds in a soak), far past this.
FD_SLACK = 4
# Open fds that come and go with what the daemon is doing at the sample: the flight log being
# written (one per engagement), a control-socket client being served, MAVSDK's sockets across a
# reconnect. A leak grows with every command or fault (hundreds in a soak), far past this.
FD_SLACK = 4
EXC_EVENTS = {"tick_failed", "controller_failed", "command_failed"}
PX4_PARAMS = {"COM_OBL_RC_ACT": 5}  # PX4 holds when our setpoints stop (its default 0: Position/descend)


class HarnessError(RuntimeError):
    """The soak's own machinery failed (not the daemon): ends the run, counted as stuck."""


def rss_kb(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return -1


def nfds(pid: int) -> int:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return -1


# ---------------------------------------------------------------------------- vehicles
class SimVehicle:
    """The built-in simulator; truth and faults through its control channel."""

    name = "sim"
    restart_key = "battery_swaps"
    faults = {"link_drop": 3, "heartbeat_stop": 2, "position_stop": 3, "position_freeze": 1, "estimate_jump": 2,
              "packet_loss": 2, "link_delay": 1, "wind": 2, "pilot": 1, "sigstop": 2}
    errors: tuple[type[Exception], ...] = (SimError,)

    def __init__(self, rng: random.Random, args: argparse.Namespace) -> None:
        self.rng = rng
        self.battery_kill_at = args.battery_kill_after

    @contextlib.contextmanager
    def flying(self, tmp: str) -> Iterator[Any]:
        from tests.service.harness import daemon_process

        self.sim = start_sim(seed=self.rng.randrange(1 << 30))
        self.port = self.sim.mavlink_port
        try:
            # with a flight log, as in service (the PX4 path's run_daemon has one too)
            with daemon_process(self.sim, f"  flight_log_dir: {os.path.join(tmp, 'flightlogs')}\n", tmp=tmp) as d:
                d.wait_ready(lambda s: s["connected"] and s["state"] == "standby" and s["flight_mode"] != "UNKNOWN")
                yield d
        finally:
            self.sim.close()

    def truth(self) -> dict[str, Any]:
        return self.sim.control.truth()

    def ready(self, st: dict[str, Any]) -> bool:
        return bool(st.get("connected") and st.get("state") == "standby" and st.get("position_age_s") is not None
                    and st["position_age_s"] < 0.5)

    def follow_from(self, st: dict[str, Any], tr: dict[str, Any]) -> list[float] | None:
        return tr["pos_ned"]

    def restart_due(self, tr: dict[str, Any], t_run_s: float) -> bool:
        b = tr.get("battery_remaining")  # a sensible operator brings it home and swaps the battery
        return b is not None and b < 0.3

    def owes_restart(self) -> bool:
        return False

    def before_step(self, soak: "Soak", tr: dict[str, Any], t_run_s: float) -> None:
        if self.battery_kill_at is not None and t_run_s >= self.battery_kill_at and tr["armed"]:
            soak.say("fault battery_kill")
            soak.counts["fault_battery_kill"] += 1
            self.sim.control.inject("battery_kill")
            self.battery_kill_at = None

    def inject(self, kind: str, soak: "Soak") -> None:
        r, c = self.rng, self.sim.control
        if kind == "link_drop":
            c.inject("link_drop", on=True)
            soak.sleep_sim(r.choice([0.3, 0.5, 1.0, 2.0, 4.0]))
            c.inject("link_drop", on=False)
        elif kind == "heartbeat_stop":
            c.inject("heartbeat_stop", on=True)
            soak.sleep_sim(r.uniform(1, 4))
            c.inject("heartbeat_stop", on=False)
        elif kind in ("position_stop", "position_freeze"):
            c.inject(kind, on=True)
            soak.sleep_sim(r.uniform(0.5, 1.5))
            c.inject(kind, on=False)
        elif kind == "estimate_jump":
            c.inject("estimate_jump", dn=r.uniform(-4, 4), de=r.uniform(-4, 4), dd=r.uniform(-0.5, 0.5), count_reset=True)
            soak.sleep_sim(1.0)
        elif kind == "packet_loss":
            c.inject("packet_loss", pct=r.choice([10.0, 20.0, 50.0]))
            soak.sleep_sim(r.uniform(2, 5))
            c.inject("packet_loss", pct=0.0)
        elif kind == "link_delay":
            c.inject("link_delay", delay_s=r.uniform(0.05, 0.3))
            soak.sleep_sim(r.uniform(2, 4))
            c.inject("link_delay", delay_s=0.0)
        elif kind == "wind":
            c.inject("wind", n=r.uniform(-5, 5), e=r.uniform(-5, 5), d=0.0, gust=r.uniform(0, 3))
            soak.sleep_sim(r.uniform(3, 6))
            c.inject("wind", n=0.0, e=0.0, d=0.0, gust=0.0)
        elif kind == "pilot":
            c.mode_switch("POSCTL")
            soak.sleep_sim(r.uniform(1, 3))

    def restart(self, soak: "Soak", d: Any) -> None:
        """The battery is nearly empty: a fresh vehicle on the same MAVLink port."""
        self.sim.close()
        self.sim = start_sim(seed=self.rng.randrange(1 << 30), extra_args=("--mavlink-port", str(self.port)))


class Gcs:
    """A ground station's command link to PX4 (its GCS port 18570+N): DO_SET_MODE, as QGC sends it."""

    def __init__(self, port: int, target_sysid: int) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        self._mavlink = mavlink
        self.addr = ("127.0.0.1", port)
        self.target = target_sysid
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)

    def set_mode(self, main: int, sub: int = 0) -> None:
        m = self._mavlink
        msg = self._mav.command_long_encode(self.target, 1, m.MAV_CMD_DO_SET_MODE, 0,
                                            m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, 0, 0, 0, 0)
        self._sock.sendto(msg.pack(self._mav), self.addr)

    def close(self) -> None:
        self._sock.close()


# PX4's main/sub modes for DO_SET_MODE (px4_custom_mode.h) and the names its HEARTBEAT gives them
GCS_MODES = {"POSCTL": (3, 0), "AUTO_LOITER": (4, 3)}


class Px4Vehicle:
    """A real PX4 SITL (SIH); the daemon's link through the fault relay."""

    name = "px4"
    restart_key = "px4_restarts"
    faults = {"link_drop": 3, "heartbeat_stop": 2, "position_stop": 3, "packet_loss": 2, "link_delay": 1, "pilot": 2,
              "sigstop": 2}
    TILT_CRASH_DEG = 80.0
    GROUND_HIT_M_S = 2.0   # PX4 lands at 0.7 m/s (MPC_LAND_SPEED); faster than this at the ground is a crash
    ON_GROUND_M = 0.3

    def __init__(self, rng: random.Random, args: argparse.Namespace) -> None:
        from daemon.px4sitl.ground_truth import GroundTruthError
        from daemon.px4sitl.launcher import Px4Error

        self.errors = (Px4Error, GroundTruthError)
        self.rng = rng
        self.restart_at = args.restart_after
        self.restart_every = args.restart_every
        self.restart_gap_s = args.restart_gap
        self.restarts_forced = args.restart_after is not None and args.restart_after < 1e9
        self.max_tilt_deg = 0.0
        self.max_ground_hit_m_s = 0.0
        self.gcs_outcomes: collections.Counter[str] = collections.Counter()

    # -- PX4 and its ground truth -------------------------------------------------------------
    def _start_px4(self, instance: int | None = None, held_lock: tuple[int, int] | None = None) -> None:
        from daemon.px4sitl.launcher import start_px4

        px4 = start_px4(params=PX4_PARAMS, preferred_instance=instance, held_lock=held_lock)
        if instance is not None and px4.instance != instance:
            px4.close()
            raise HarnessError(f"PX4 restart got instance {px4.instance}, not {instance} (taken meanwhile)")
        self.px4 = px4
        self.ground_alt_m = px4.truth.truth().alt_m
        self._rec_cm = px4.truth.record()
        self._rec = self._rec_cm.__enter__()   # every sample, scanned for a crash in truth()
        self._crashed = False
        self.gcs = Gcs(px4.ports.gcs_px4, px4.ports.sysid)

    def _stop_px4(self) -> None:
        self.gcs.close()
        with contextlib.suppress(Exception):
            self._rec_cm.__exit__(None, None, None)
        self.px4.close()

    @contextlib.contextmanager
    def flying(self, tmp: str) -> Iterator[Any]:
        from daemon.px4sitl.daemon_run import run_daemon
        from daemon.px4sitl.relay import Relay

        self._start_px4()
        try:
            with Relay.for_px4(self.px4) as relay:
                self.relay = relay
                with run_daemon(self.px4, tmp, url=relay.daemon_url) as d:
                    d.wait_ready()
                    yield d
        finally:
            self._stop_px4()

    def truth(self) -> dict[str, Any]:
        t = self.px4.truth.truth()
        n = len(self._rec)
        for s in self._rec[:n]:
            h = s.alt_m - self.ground_alt_m
            tilt = s.tilt_deg
            self.max_tilt_deg = max(self.max_tilt_deg, tilt)
            if h < self.ON_GROUND_M:
                self.max_ground_hit_m_s = max(self.max_ground_hit_m_s, s.vel_ned[2])
            if tilt > self.TILT_CRASH_DEG or (h < self.ON_GROUND_M and s.vel_ned[2] > self.GROUND_HIT_M_S):
                self._crashed = True
        del self._rec[:n]
        return {"t_s": t.t_s, "crashed": self._crashed, "armed": t.armed, "mode": t.mode,
                "on_ground": t.alt_m - self.ground_alt_m < self.ON_GROUND_M, "pos_ned": list(t.pos_ned),
                "vel_ned": list(t.vel_ned), "home_ned": None, "battery_remaining": None,
                "tilt_deg": t.tilt_deg, "height_m": t.alt_m - self.ground_alt_m}

    def ready(self, st: dict[str, Any]) -> bool:
        vr = st.get("vehicle_ready") or {}
        return bool(st.get("connected") and st.get("state") == "standby" and st.get("position_age_s") is not None
                    and st["position_age_s"] < 0.5 and st.get("flight_mode") not in (None, "UNKNOWN")
                    and vr.get("armable") and vr.get("home_ok"))

    def follow_from(self, st: dict[str, Any], tr: dict[str, Any]) -> list[float] | None:
        return st.get("position_ned")  # the daemon's frame is PX4's EKF's, not the truth's

    # -- restarts -----------------------------------------------------------------------------
    def restart_due(self, tr: dict[str, Any], t_run_s: float) -> bool:
        return self.restart_at is not None and t_run_s >= self.restart_at

    def owes_restart(self) -> bool:
        return self.restarts_forced and self.restart_at is not None

    def before_step(self, soak: "Soak", tr: dict[str, Any], t_run_s: float) -> None:
        """Nothing on PX4: the sim's battery kill has no PX4 equivalent from outside (PX4's own
        battery simulator drains at its own pace; the restart is flown instead)."""

    def restart(self, soak: "Soak", d: Any) -> None:
        """PX4 stopped and started again on the same instance (same ports, same system id): a
        reboot. The relay stays, so the daemon's link is the one it had."""
        # The instance stays ours while PX4 is down: the relay still holds its daemon-side port, and
        # another run that took the instance meanwhile had its daemon hear this PX4 (CI 2026-12-18:
        # two ODOMETRY clocks interleaved in a parallel px4 test).
        inst, held = self.px4.hold_lock()
        self._stop_px4()
        # PX4 SITL is back in ~1 s, a real autopilot's reboot takes seconds: down long enough for
        # MAVSDK to declare the disconnect (3 s without a HEARTBEAT), so the daemon re-attaches.
        # (With a ~1.5 s gap it never saw a disconnect at all: 2026-12-17.)
        time.sleep(self.restart_gap_s)
        self._start_px4(inst, held_lock=(inst, held))
        d.px4 = self.px4
        self.restart_at = soak.t_run() + self.restart_every
        self.restarts_forced = False

    # -- faults -------------------------------------------------------------------------------
    def inject(self, kind: str, soak: "Soak") -> None:
        r, relay = self.rng, self.relay
        try:
            if kind == "link_drop":
                relay.set_fault("both", blackhole=True)
                soak.sleep_sim(r.choice([0.3, 0.5, 1.0, 2.0, 4.0]))
            elif kind == "heartbeat_stop":
                relay.set_fault("down", drop_pct=100, msg_ids=["HEARTBEAT"])
                soak.sleep_sim(r.uniform(1, 4))
            elif kind == "position_stop":
                relay.set_fault("down", drop_pct=100, msg_ids=["ODOMETRY"])
                soak.sleep_sim(r.uniform(0.5, 1.5))
            elif kind == "packet_loss":
                relay.set_fault("both", drop_pct=r.choice([10.0, 20.0, 50.0]))
                soak.sleep_sim(r.uniform(2, 5))
            elif kind == "link_delay":
                relay.set_fault("both", delay_s=r.uniform(0.05, 0.3))
                soak.sleep_sim(r.uniform(2, 4))
            elif kind == "pilot":
                want = r.choice(sorted(GCS_MODES))
                before = soak.truth()
                self.gcs.set_mode(*GCS_MODES[want])
                t0 = before["t_s"]
                tr = soak.wait_sim(lambda: soak.truth()["mode"] == want, 1.5)
                self.gcs_outcomes[f"{want}_{'taken' if tr else 'not_taken'}_from_{before['mode']}"] += 1
                soak.sleep_sim(max(0.0, r.uniform(1, 3) - (soak.truth()["t_s"] - t0)))
        finally:
            relay.clear()


SIM_ONLY_FAULTS = ("position_freeze (EKF2 does not repeat a sample; the relay would have to rewrite ODOMETRY's content)",
                   "estimate_jump (needs an EKF2 reset on demand)",
                   "wind and gusts (no wind into SIH from outside)",
                   "battery swap (PX4's battery simulator refills at a restart: the restart itself is flown)",
                   "the pilot's RC mode switch (no RC in this SITL: the ground station's DO_SET_MODE is flown instead)")

VEHICLES: dict[str, Callable[[random.Random, argparse.Namespace], Any]] = {"sim": SimVehicle, "px4": Px4Vehicle}


# ---------------------------------------------------------------------------- the soak
# the commands a step may give while engaged, with their weights
COMMANDS = {"goto": 5, "velocity": 4, "hold": 2, "waypoints": 2, "follow": 1, "sticks": 3, "offboard": 2, "land": 1}


class Soak:
    def __init__(self, args: argparse.Namespace) -> None:
        self.minutes = args.minutes
        self.rng = random.Random(args.seed)
        self.verbose = not args.quiet
        self.keep_log = args.keep_log
        self.vehicle = VEHICLES[args.vehicle](self.rng, args)
        self.counts: collections.Counter[str] = collections.Counter()
        self.crashes = 0
        self.stuck: list[str] = []
        self.touched: list[str] = []
        self.samples: list[tuple[float, int, int]] = []  # (t, rss_kb, fds)
        self.refused_in_a_row = 0
        self.engaging_since: float | None = None
        self._crashed_seen = False
        self.command_deck = list(COMMANDS)
        self.fault_deck = list(self.vehicle.faults)

    def draw(self, deck: list[str], weights: dict[str, int]) -> str:
        """The next of ``deck`` (every kind once, in order, so that even a short run flies each),
        then a weighted random draw."""
        if deck:
            return deck.pop(0)
        return self.rng.choices(list(weights), list(weights.values()))[0]

    def say(self, msg: str) -> None:
        if self.verbose:
            print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)

    def t_run(self) -> float:
        return time.monotonic() - self.t_start

    # ------------------------------------------------------------------ helpers
    def ctl(self, cmd: str, **kw: Any) -> dict[str, Any]:
        try:
            rep = self.d.ctl(cmd, **kw)
        except (OSError, ValueError, DaemonUnreachable) as e:
            self.stuck.append(f"{cmd}: socket not answering ({e!r})")
            return {"ok": False, "error": repr(e)}
        self.counts[f"cmd_{cmd}" + ("" if rep.get("ok") else "_refused")] += 1
        return rep

    def truth(self) -> dict[str, Any]:
        tr = self.vehicle.truth()
        if tr["crashed"] and not self._crashed_seen:
            self._crashed_seen = True
            self.crashes += 1
            self.say(f"CRASH at {tr['pos_ned']} mode {tr['mode']}")
        return tr

    def wait_sim(self, pred: Callable[[], bool], s: float, poll_s: float = 0.05) -> bool:
        """Poll ``pred`` until true (True) or ``s`` of vehicle time passed (False); a wall bound of
        3 s + 10 s should the vehicle's clock stop."""
        t0 = self.truth()["t_s"]
        end = time.monotonic() + 3 * s + 10
        while True:
            if pred():
                return True
            if self.truth()["t_s"] >= t0 + s or time.monotonic() > end:
                return False
            time.sleep(poll_s)

    def sleep_sim(self, s: float) -> dict[str, Any]:
        self.wait_sim(lambda: False, s)
        return self.truth()

    def sample(self) -> None:
        self.samples.append((time.monotonic(), rss_kb(self.d.proc.pid), nfds(self.d.proc.pid)))

    def state(self) -> dict[str, Any]:
        return self.ctl("status").get("state", {})

    # ------------------------------------------------------------------ actions
    def random_command(self, st: dict[str, Any], tr: dict[str, Any]) -> None:
        r = self.rng
        if self.vehicle.restart_due(tr, self.t_run()):  # land first; restarted on the ground
            self.ctl("land")
            self.sleep_sim(5.0)
            return
        home = tr.get("home_ned") or [0.0, 0.0, 0.0]
        hd = home[2] if home and home[2] is not None else 0.0
        kind = self.draw(self.command_deck, COMMANDS)
        self.counts[f"command_{kind}"] += 1
        if kind == "goto":
            self.ctl("goto", n=r.uniform(-6, 6), e=r.uniform(-6, 6), d=hd - r.uniform(1.5, 4.0), yaw_deg=r.uniform(-180, 180))
            self.sleep_sim(r.uniform(2, 6))
        elif kind == "velocity":
            self.ctl("velocity", vn=r.uniform(-2, 2), ve=r.uniform(-2, 2), vd=r.uniform(-0.5, 0.5), ttl_s=r.uniform(0.5, 2.0))
            self.sleep_sim(r.uniform(1, 3))  # often outlives its ttl: setpoint_expired -> Hold
        elif kind == "hold":
            self.ctl("hold")
            self.sleep_sim(r.uniform(1, 3))
        elif kind == "waypoints":
            pts = [[r.uniform(-5, 5), r.uniform(-5, 5), hd - r.uniform(1.5, 3.5)] for _ in range(r.randint(2, 3))]
            self.ctl("waypoints", points=pts)
            self.sleep_sim(r.uniform(3, 8))
        elif kind == "follow":
            p = self.vehicle.follow_from(st, tr)
            if p is not None:
                self.ctl("follow", n=p[0] + 1, e=p[1], d=p[2], vn=0.5, ve=0.0, vd=0.0)
            self.sleep_sim(r.uniform(0.5, 2))
        elif kind == "sticks":
            mode = r.choice(["POSCTL", "ALTCTL"])
            self.ctl("engage", mode=mode)
            self.ctl("sticks", roll=r.uniform(-0.3, 0.3), pitch=r.uniform(-0.3, 0.3), yaw=r.uniform(-0.3, 0.3), throttle=r.uniform(0.4, 0.6))
            self.sleep_sim(r.uniform(1, 3))
            self.ctl("sticks", roll=0.0, pitch=0.0, yaw=0.0, throttle=0.5)
            self.sleep_sim(1.0)
            self.ctl("engage", mode="OFFBOARD")
        elif kind == "offboard":
            self.ctl("engage", mode="OFFBOARD")
            self.sleep_sim(1.0)
        elif kind == "land":
            self.ctl("land")
            self.sleep_sim(r.uniform(3, 10))

    def random_fault(self) -> None:
        kind = self.draw(self.fault_deck, self.vehicle.faults)
        self.counts[f"fault_{kind}"] += 1
        self.say(f"fault {kind}")
        if kind == "sigstop":
            os.kill(self.d.proc.pid, signal.SIGSTOP)
            time.sleep(self.rng.uniform(0.3, 1.5))
            os.kill(self.d.proc.pid, signal.SIGCONT)
            self.sleep_sim(0.5)
        else:
            self.vehicle.inject(kind, self)

    def restart_vehicle(self) -> None:
        """The vehicle restarted on the same port: the daemon re-attaches, and until it is engaged
        again it leaves the new vehicle alone (no arming, no setpoints, standby)."""
        self.counts["restarts"] += 1
        self.say(f"vehicle restart ({self.vehicle.restart_key})")
        self.vehicle.restart(self, self.d)
        self._crashed_seen = False
        st: dict[str, Any] = {}

        def attached() -> bool:
            nonlocal st
            st = self.state()
            return self.vehicle.ready(st)

        if not self.wait_sim(attached, 60.0, poll_s=0.2):
            self.stuck.append(f"daemon did not re-attach to the restarted vehicle within 60 s (state {st.get('state')})")
            return
        n0 = (st.get("loop") or {}).get("setpoints_sent")
        mode0 = self.truth()["mode"]
        self.sleep_sim(3.0)
        st1, tr = self.state(), self.truth()
        n1 = (st1.get("loop") or {}).get("setpoints_sent")
        if tr["armed"] or st1.get("state") != "standby" or n1 != n0 or tr["mode"] != mode0:
            self.touched.append(f"after the restart: armed={tr['armed']} mode {mode0}->{tr['mode']} daemon {st1.get('state')} "
                                f"setpoints_sent {n0}->{n1}")

    def recover(self, st: dict[str, Any], tr: dict[str, Any]) -> None:
        """Not flying for us: take off from the ground, or engage again once settled."""
        if not tr["armed"]:
            if not tr["on_ground"]:
                return
            if self.vehicle.restart_due(tr, self.t_run()):
                self.restart_vehicle()
                self.refused_in_a_row = 0
                return
            self.sleep_sim(0.5)
            rep = self.ctl("takeoff", alt_m=self.rng.uniform(1.5, 3.0))
        else:
            if math.hypot(*tr["vel_ned"]) > 0.3 or tr["mode"] in ("AUTO_LAND",):
                self.sleep_sim(0.5)
                return
            rep = self.ctl("engage", mode="OFFBOARD")
        if not rep.get("ok"):
            self.refused_in_a_row += 1
            self.say(f"re-engage refused: {rep.get('error')}")
            if self.refused_in_a_row >= 5:
                self.stuck.append(f"re-engage refused 5 times in a row: {rep.get('error')} (state {st['state']}, mode {tr['mode']})")
                self.refused_in_a_row = 0
            self.sleep_sim(1.0)
            return
        s: dict[str, Any] = {}

        def settled() -> bool:
            nonlocal s
            s = self.state()
            return s.get("state") not in ("engaging",)

        self.wait_sim(settled, 20.0, poll_s=0.1)
        if s.get("state") == "engaged":
            self.refused_in_a_row = 0
            return
        self.refused_in_a_row += 1
        if self.refused_in_a_row >= 5:
            self.stuck.append(f"engage not confirmed 5 times in a row (state {s.get('state')}, mode {self.truth()['mode']})")
            self.refused_in_a_row = 0

    # ------------------------------------------------------------------ run
    def loop(self, d: Any) -> None:
        t_end = self.minutes * 60.0
        t_cap = 3 * t_end + 120.0  # a restart still owed keeps it going, up to this
        last_sample = -math.inf
        while self.t_run() < t_end or (self.vehicle.owes_restart() and self.t_run() < t_cap):
            if d.proc.poll() is not None:
                self.stuck.append(f"daemon exited with {d.proc.returncode}")
                return
            if self.t_run() - last_sample >= 10.0:
                self.sample()
                last_sample = self.t_run()
            if self._crashed_seen:
                return
            rep = self.ctl("status")
            if not rep.get("ok"):
                time.sleep(0.5)
                continue
            st = rep["state"]
            tr = self.truth()
            if st["state"] == "engaging":
                if self.engaging_since is None:
                    self.engaging_since = tr["t_s"]
                if tr["t_s"] - self.engaging_since > 15.0:
                    self.stuck.append("engaging for more than 15 s")
                    self.engaging_since = None
                time.sleep(0.1)
                continue
            self.engaging_since = None
            self.counts["steps"] += 1
            self.vehicle.before_step(self, tr, self.t_run())
            if st["state"] == "engaged":
                if self.rng.random() < 0.5:
                    self.random_fault()
                else:
                    self.random_command(st, tr)
            else:
                self.recover(st, tr)

    def run(self) -> dict[str, Any]:
        tmp = tempfile.mkdtemp(prefix="offboardd-soak-")
        self.t_start = time.monotonic()
        warm = max(20.0, self.minutes * 60.0 / 5)
        rc = None
        raw = ""
        try:
            with self.vehicle.flying(tmp) as d:
                self.d = d
                try:
                    self.loop(d)
                except (HarnessError, *self.vehicle.errors) as e:
                    self.stuck.append(f"{self.vehicle.name}: {e}"[:600])
                self.sample()
                # end: SIGTERM while whatever it does, must exit 0 (Hold first if engaged)
                if d.proc.poll() is None:
                    os.kill(d.proc.pid, signal.SIGCONT)
                    os.kill(d.proc.pid, signal.SIGTERM)
                    try:
                        rc = d.proc.wait(timeout=15.0)
                    except Exception:
                        rc = None
                else:
                    rc = d.proc.returncode
                with open(d.log_path, "rb") as f:
                    raw = f.read().decode(errors="replace")
                if self.keep_log:
                    shutil.copyfile(d.log_path, self.keep_log)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)  # the daemon's log was read above
        return self.judge(raw, rc, time.monotonic() - self.t_start, self.t_start + warm)

    def judge(self, raw: str, rc: int | None, wall: float, warm: float) -> dict[str, Any]:
        exc, reasons, bad_lines, events = 0, collections.Counter(), 0, 0
        exc_lines: list[str] = []
        for line in raw.splitlines():
            line = re.sub(r"^<\d>", "", line)
            try:
                ev = json.loads(line)
            except ValueError:
                if "Traceback" in line:
                    exc += 1
                    exc_lines.append(line[:400])
                elif line.strip():
                    bad_lines += 1
                continue
            if not isinstance(ev, dict):
                continue
            events += 1
            if "exception" in ev or ev.get("event") in EXC_EVENTS:
                exc += 1
                exc_lines.append(line[:400])
            if ev.get("event") == "failsafe":
                reasons[str(ev.get("reason"))] += 1
        after = [s for s in self.samples if s[0] >= warm] or self.samples[-1:]
        rss0, fd0 = (after[0][1], after[0][2]) if after else (-1, -1)
        rss1, fd1 = (self.samples[-1][1], self.samples[-1][2]) if self.samples else (-1, -1)
        res: dict[str, Any] = {
            "vehicle": self.vehicle.name,
            "minutes": round(wall / 60.0, 2),
            "crashes": self.crashes,
            "exceptions": exc,
            "exceptions_detail": exc_lines[:5],
            "stuck": len(self.stuck),
            "stuck_detail": self.stuck,
            "restart_touched": len(self.touched),
            "restart_touched_detail": self.touched,
            "exit_code": rc,
            "rss_start_mb": round(rss0 / 1024, 1),
            "rss_end_mb": round(rss1 / 1024, 1),
            "rss_growth_mb": round((rss1 - rss0) / 1024, 1),
            "rss_max_mb": round(max((s[1] for s in self.samples), default=-1) / 1024, 1),
            "fds_start": fd0,
            "fds_end": fd1,
            "steps": self.counts["steps"],
            "faults": sum(v for k, v in self.counts.items() if k.startswith("fault_")),
            "commands": sum(v for k, v in self.counts.items() if k.startswith("cmd_") and k != "cmd_status"),
            "refused": sum(v for k, v in self.counts.items() if k.endswith("_refused")),
            self.vehicle.restart_key: self.counts["restarts"],
            "log_events": events,
            "non_json_lines": bad_lines,
            "failsafe_reasons": dict(sorted(reasons.items())),
            "command_kinds": sum(1 for k in self.counts if k.startswith("command_")),
            "fault_kinds": sum(1 for k in self.counts if k.startswith("fault_")),
            "command_counts": {k[8:]: v for k, v in sorted(self.counts.items()) if k.startswith("command_")},
            "fault_counts": {k[6:]: v for k, v in sorted(self.counts.items()) if k.startswith("fault_")},
        }
        if isinstance(self.vehicle, Px4Vehicle):
            res["max_tilt_deg"] = round(self.vehicle.max_tilt_deg, 1)
            res["max_ground_hit_m_s"] = round(self.vehicle.max_ground_hit_m_s, 2)
            res["gcs_outcomes"] = dict(sorted(self.vehicle.gcs_outcomes.items()))
        return res


def soak_section(res: dict[str, Any], ok: bool, args: argparse.Namespace) -> str:
    start, end, title = SECTIONS[args.vehicle]
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    veh = "" if args.vehicle == "sim" else f" --vehicle {args.vehicle}"
    lines = [start, f"## {title}", "",
             f"`bench/soak.py{veh} --minutes {args.minutes:g} --seed {args.seed}` on {when} (load average at the end "
             f"{load}): **{'pass' if ok else 'FAIL'}**.", "",
             "| Figure | Value |", "|---|---|"]
    keys = ["minutes", "steps", "commands", "refused", "faults", args_restart_key(args), "crashes", "exceptions", "stuck",
            "exit_code", "rss_start_mb", "rss_end_mb", "rss_growth_mb", "rss_max_mb", "fds_start", "fds_end", "log_events"]
    if args.vehicle == "px4":
        keys[keys.index("stuck") + 1:keys.index("stuck") + 1] = ["restart_touched"]
        keys += ["max_tilt_deg", "max_ground_hit_m_s"]
    lines += [f"| {k} | {res[k]} |" for k in keys]
    lines += ["", "Commands drawn: " + (", ".join(f"{k} {v}" for k, v in res.get("command_counts", {}).items()) or "none") + "."]
    lines += ["", "Faults injected: " + (", ".join(f"{k} {v}" for k, v in res["fault_counts"].items()) or "none") + ".",
              "", "Failsafe reasons logged by the daemon: " + (", ".join(f"{k} {v}" for k, v in res["failsafe_reasons"].items()) or "none") + "."]
    if res.get("gcs_outcomes"):
        lines += ["", "Ground-station mode switches (wanted, outcome, PX4's mode before): "
                  + ", ".join(f"{k} {v}" for k, v in res["gcs_outcomes"].items()) + "."]
    if args.vehicle == "px4":
        lines += ["", "Sim-only (the sim soak injects them, real PX4 cannot be made to from outside): " + "; ".join(SIM_ONLY_FAULTS) + "."]
    for key in ("exceptions_detail", "stuck_detail", "restart_touched_detail"):
        if res.get(key):
            lines += ["", f"{key}: " + "; ".join(res[key])]
    lines.append(end)
    return "\n".join(lines)


def args_restart_key(args: argparse.Namespace) -> str:
    return {"sim": SimVehicle, "px4": Px4Vehicle}[args.vehicle].restart_key


def write_doc(section: str, vehicle: str) -> None:
    start, end, _ = SECTIONS[vehicle]
    try:
        text = open(DOC).read()
    except OSError:
        text = "# Reliability\n"
    if start in text and end in text:
        text = re.sub(re.escape(start) + r".*?" + re.escape(end), lambda m: section, text, flags=re.S)
    else:
        text = text.rstrip() + "\n\n" + section + "\n"
    with open(DOC, "w") as f:
        f.write(text)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicle", choices=sorted(VEHICLES), default="sim")
    ap.add_argument("--minutes", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rss-max-mb", type=float, default=20.0, help="allowed RSS growth after the warm-up")
    ap.add_argument("--battery-kill-after", type=float, default=None, metavar="S",
                    help="sim: empty the battery once, S s into the run (exercises land + battery swap/reboot early)")
    ap.add_argument("--restart-after", type=float, default=None, metavar="S",
                    help="px4: restart PX4 (once on the ground) S s into the run; the run does not end before it "
                         "(default: --restart-every)")
    ap.add_argument("--restart-every", type=float, default=150.0, metavar="S",
                    help="px4: after a restart, the next one S s later (default 150)")
    ap.add_argument("--restart-gap", type=float, default=4.0, metavar="S",
                    help="px4: PX4 stays down S s (wall) before it starts again (default 4: past MAVSDK's 3 s disconnect)")
    ap.add_argument("--write-doc", action="store_true", help="put the figures into docs/RELIABILITY.md")
    ap.add_argument("--keep-log", metavar="PATH", help="copy the daemon's log here at the end")
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args()
    if args.vehicle == "px4":
        from daemon.px4sitl.launcher import HOW_TO_GET, find_run_sh

        if find_run_sh() is None:
            print(f"soak: {HOW_TO_GET}", file=sys.stderr)
            return 2
        if args.restart_after is None:
            args.restart_after = args.restart_every
    res = Soak(args).run()
    ok = (res["crashes"] == 0 and res["exceptions"] == 0 and res["stuck"] == 0 and res["restart_touched"] == 0
          and res["exit_code"] == 0 and res["rss_growth_mb"] < args.rss_max_mb and res["fds_end"] - res["fds_start"] <= FD_SLACK)
    print(json.dumps(res, indent=1), file=sys.stderr)
    if args.write_doc:
        write_doc(soak_section(res, ok, args), args.vehicle)
    flat = {k: v for k, v in res.items() if not isinstance(v, (dict, list))}
    flat.update({f"fs_{k}": v for k, v in res["failsafe_reasons"].items()})
    print("soak ok=" + str(int(ok)) + " " + " ".join(f"{k}={v}" for k, v in flat.items()))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
