"""Restart after a crash: SIGKILL the daemon while it flies, PX4's own offboard-loss action
(COM_OBL_RC_ACT=5: Hold) takes over, and a new daemon re-attaches to the flying vehicle
WITHOUT engaging or disturbing it (what systemd's Restart=on-failure does).

Judged by the simulator's ground truth and its commander: mode, position, the time of the last
offboard setpoint it received, and its event list. Waits are bounded in sim time.

Why "not one setpoint" matters: after an offboard-loss failsafe PX4's intention is still
OFFBOARD, so the first setpoint that arrives takes the vehicle straight back to OFFBOARD,
flying whatever that setpoint says."""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import Iterator

import pytest

from daemon.sim.testing import SimHandle, start_sim
from tests.ops.helpers import wait_takeoff
from tests.service.harness import HOLD, DaemonProc, daemon_process, dist

pytestmark = pytest.mark.timeout(240)

# The vehicle in Hold holds its ESTIMATED position; the sim's estimate wanders smoothly
# (~0.1 m horizontally, a few tenths vertically over tens of seconds), so the true position
# of an undisturbed vehicle drifts a little. An engage or a stray setpoint moves it far more.
HOLD_MARGIN_M = 0.5
WATCH_S = 6.0  # sim seconds the new daemon is watched for
# commander events that mean someone acted on the vehicle
DISTURBING = {"mode", "armed", "disarmed", "arm_rejected", "disarm_rejected", "mode_rejected", "failsafe_cleared", "takeoff_done"}


@dataclass
class Restarted:
    sim: SimHandle
    daemon: DaemonProc  # the new daemon, attached (standby)
    ground: list[float]
    p_hold: list[float]  # true position once PX4's Hold had settled
    last_sp_t_s: float  # sim time of the last setpoint the vehicle received (from the killed daemon)
    events_next: int  # commander event index at the restart


@contextlib.contextmanager
def crash_and_restart(tmp: str) -> Iterator[Restarted]:
    """Take off with one daemon, SIGKILL it mid-goto, let PX4's Hold settle, start another."""
    with start_sim(params={"COM_OBL_RC_ACT": 5, "COM_OF_LOSS_T": 1.0}, seed=3) as sim:
        ground = sim.control.truth()["pos_ned"]
        with daemon_process(sim, tmp=tmp) as d1:
            d1.wait_ready(lambda s: s["connected"] and s["state"] == "standby" and s["flight_mode"] != "UNKNOWN")
            assert d1.ctl("takeoff", alt_m=2.5)["ok"]
            wait_takeoff(d1, sim, ground[2], 2.5)
            rep = d1.ctl("goto", n=4.0, e=0.0, d=ground[2] - 2.5)
            assert rep["ok"], rep
            # kill it mid-leg, while the vehicle moves under our control
            tr = sim.control.wait_for(lambda t: math.hypot(*t["vel_ned"][:2]) > 1.0, 10.0)
            assert tr["mode"] == "OFFBOARD"
            d1.kill()  # SIGKILL to the whole process group
            assert d1.proc.returncode == -9
            t_kill = sim.control.truth()["t_s"]
        print(f"SIGKILL at sim t={t_kill:.2f} s, moving at {math.hypot(*tr['vel_ned'][:2]):.2f} m/s")

        # PX4's offboard loss: Hold, about COM_OF_LOSS_T after the last setpoint
        tr = sim.control.wait_for(lambda t: t["mode"] == HOLD, 5.0)
        events, nxt = sim.control.events()
        fs = [e for e in events if e["event"] == "failsafe"]
        assert fs and fs[-1]["reason"] == "offboard_lost" and fs[-1]["action"] == "hold", fs
        print(f"offboard loss -> {tr['mode']} {fs[-1]['since_last_setpoint_s']} s after the last setpoint")
        assert 0.9 <= fs[-1]["since_last_setpoint_s"] <= 1.5
        # it brakes and holds, in the air
        sim.control.wait_for(lambda t: math.hypot(*t["vel_ned"]) < 0.1, 10.0)
        tr = sim.control.sleep_sim(1.0)
        assert tr["mode"] == HOLD and tr["armed"] and not tr["crashed"] and not tr["on_ground"]
        assert ground[2] - tr["pos_ned"][2] > 1.5, tr["pos_ned"]  # 2.5 m by the estimate, which may read a few tenths off
        last_sp = tr["last_setpoint_t_s"]
        assert last_sp is not None and last_sp <= t_kill + 0.05

        # the restart: same config, same socket path (the killed daemon left its socket file)
        with daemon_process(sim, tmp=tmp) as d2:
            st = d2.wait_ready(lambda s: s["connected"] and s["flight_mode"] != "UNKNOWN" and s["position_ned"] is not None)
            assert st["state"] == "standby", st
            assert st["flight_mode"] == "HOLD" and st["armed"], st
            yield Restarted(sim, d2, ground, tr["pos_ned"], last_sp, nxt)


def test_sigkill_while_flying_then_restart_reattaches_without_disturbing(tmp_path):
    with crash_and_restart(str(tmp_path)) as r:
        sim, d2 = r.sim, r.daemon
        t_attach = sim.control.truth()["t_s"]
        worst, states = 0.0, set()
        while True:
            tr = sim.control.sleep_sim(0.25)
            worst = max(worst, dist(tr["pos_ned"], r.p_hold))
            states.add(d2.ctl("status")["state"]["state"])
            assert tr["mode"] == HOLD and tr["armed"] and not tr["crashed"], tr
            if tr["t_s"] >= t_attach + WATCH_S:
                break
        print(f"re-attached: watched {tr['t_s'] - t_attach:.1f} s sim, worst drift {worst:.3f} m, daemon states {states}")
        assert states == {"standby"}
        assert worst < HOLD_MARGIN_M
        # not one setpoint from the new daemon, and PX4's failsafe state untouched
        assert tr["last_setpoint_t_s"] == r.last_sp_t_s
        assert tr["user_mode"] == "OFFBOARD" and tr["failsafe"] == "offboard_lost"
        later, _ = sim.control.events(since=r.events_next)
        assert not [e for e in later if e["event"] in DISTURBING], later
        ev = [e.get("event") for e in d2.log_events()]
        assert "ready" in ev and "engaged" not in ev


def test_restarted_daemon_can_take_the_flying_vehicle_back_without_a_bump(tmp_path):
    """The new daemon engages the vehicle it found flying: no spool-up from idle (a fresh law
    would treat it as on the ground: it fell 2.5 m and crashed before restart_in_air), no bump."""
    with crash_and_restart(str(tmp_path)) as r:
        sim, d2 = r.sim, r.daemon
        sim.control.sleep_sim(2.0)  # landed_state/armed known from the 1 Hz messages
        rep = d2.ctl("engage", mode="OFFBOARD")
        assert rep["ok"], rep
        worst = 0.0
        t0 = sim.control.truth()["t_s"]
        while True:
            tr = sim.control.sleep_sim(0.25)
            worst = max(worst, dist(tr["pos_ned"], r.p_hold))
            assert not tr["crashed"], f"crashed {tr['t_s'] - t0:.2f} s after the engage; worst drift {worst:.2f} m"
            if tr["t_s"] >= t0 + 5.0:
                break
        st = d2.ctl("status")["state"]
        print(f"re-engaged after the restart: worst distance from the held position {worst:.3f} m over 5 s sim")
        assert st["state"] == "engaged" and tr["mode"] == "OFFBOARD", (st["state"], tr["mode"])
        assert worst < HOLD_MARGIN_M + 0.2
