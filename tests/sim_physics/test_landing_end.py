"""A flight ends the way PX4's does: LAND and RTL touch down, the land detector reports landed once
and keeps it, and the commander disarms COM_DISARM_LAND later; and it never reports landed in the
air. The vehicle flies with the default (noisy, wandering) estimate, as the daemon's vehicle does.

Pure SimQuad + Commander stepped in-process (no MAVLink, no processes), in the runner's order.
Judged by ground truth (touchdown = the body resting on the ground) and the detector's outputs.
Timing: touchdown -> landed within 0.8 s of PX4's (takeoff_land.csv: 3.36 s; the same tolerance as
test_px4_auto's exact-estimate comparison); disarm COM_DISARM_LAND after landed (the commander's
rule, checked to one commander tick).
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

import simphys_px4 as P
from daemon.sim.commander import ACCEPTED, Boot, Commander, Nav, OffboardSetpoint, VirtualRc
from daemon.sim.estimator import EstimatorConfig
from daemon.sim.onboard import LandDetector
from daemon.sim.params import ParamStore
from daemon.sim.quad import SimQuad

pytestmark = pytest.mark.timeout(120)

SEEDS = range(8)
NAN = math.nan


def _px4_touchdown_to_landed() -> float:
    gt = [(float(r["t_rel_s"]), -float(r["d_m"])) for r in P.rows("takeoff_land.csv", "gt", "land")]
    td = next(t for t, h in gt if t > 0.1 and h < 0.02)
    landed = next(float(r["t_rel_s"]) for r in P.rows("takeoff_land.csv", "land_detected", "land")
                  if r["text"].startswith("landed=1"))
    return landed - td


PX4_TD_TO_LANDED_S = _px4_touchdown_to_landed()


class Flight:
    """SimQuad + Commander, stepped like daemon/sim/runner.Autopilot.step (no links)."""

    def __init__(self, seed: int, params: dict | None = None) -> None:
        self.q = SimQuad("sihsim_quadx", seed=seed, estimator=EstimatorConfig(instant=True))
        self.c = Commander(self.q, ParamStore(), VirtualRc(connected=False), Boot.instant())
        for k, v in (params or {}).items():
            self.c.params.set(k, v)
        self.samples: list[tuple[float, bool, bool, bool, bool, bool]] = []

    @property
    def t(self) -> float:
        return self.q.truth.t_s

    def step(self, setpoint: OffboardSetpoint | None = None) -> None:
        q, c = self.q, self.c
        t = self.t
        if setpoint is not None:
            c.offboard_setpoint(t, setpoint)
        c.estimate_ok = bool(q.estimate.pos_valid)
        c.ensure_home(t)
        c.update(t)
        q.step()
        tr = q.truth
        # (t, on the ground, armed, ground contact, maybe landed, landed)
        self.samples.append((tr.t_s, tr.on_ground, c.armed, q.ground_contact, q.maybe_landed, q.landed))

    def run(self, seconds: float, setpoint_at=None) -> None:
        for _ in range(int(round(seconds / self.q.dt_s))):
            self.step(setpoint_at(self.t) if setpoint_at is not None else None)

    def run_until_disarmed(self, timeout_s: float) -> None:
        for _ in range(int(round(timeout_s / self.q.dt_s))):
            if not self.c.armed:
                return
            self.step()

    def take_off(self, alt_m: float = 3.0) -> None:
        self.c.params.set("MIS_TAKEOFF_ALT", alt_m)
        assert self.c.arm(self.t) == ACCEPTED
        assert self.c.takeoff(self.t) == ACCEPTED
        self.run(12.0)
        assert self.c.nav == Nav.AUTO_LOITER and -self.q.truth.pos_ned[2] > alt_m - 1.0


def _position_sp(pos_ned: tuple[float, float, float]):
    def at(t: float) -> OffboardSetpoint:
        return OffboardSetpoint("position", t, pos_ned=np.array(pos_ned), vel_ned=np.full(3, NAN),
                                acc_ned=np.full(3, NAN))
    return at


def _check_ending(f: Flight, t_cmd: float) -> dict[str, float]:
    """The end of a flight commanded at ``t_cmd``: one landing, kept, then the auto-disarm."""
    after = [s for s in f.samples if s[0] > t_cmd]
    assert not f.c.armed, "not disarmed"
    disarms = [e for e in f.c.events if e["event"] == "disarmed"]
    assert disarms and disarms[-1].get("reason") == "landing", list(f.c.events)[-5:]
    tr = f.q.truth
    assert tr.on_ground and not tr.crashed
    # Touchdown: from here on the body rests on the ground (it never bounces up again).
    i_td = max(i for i, s in enumerate(after) if not s[1]) + 1
    t_td = after[i_td][0]
    armed = [s for s in after if s[2]]
    # Landed is never reported in the air, and once reported it holds until the disarm.
    assert not any(s[5] for s in after[:i_td]), "landed in the air"
    i_landed = next(i for i, s in enumerate(armed) if s[5])
    assert all(s[5] for s in armed[i_landed:]), "landed dropped back to not-landed"
    t_landed = armed[i_landed][0]
    t_disarm = armed[-1][0]
    delay = f.c.params.f("COM_DISARM_LAND")
    assert delay - 0.01 <= t_disarm - t_landed <= delay + 0.01, (t_landed, t_disarm)
    return {"td_to_landed": t_landed - t_td, "cmd_to_disarm": t_disarm - t_cmd}


@pytest.mark.parametrize("seed", SEEDS)
def test_land_ends_landed_and_disarmed(seed: int) -> None:
    f = Flight(seed)
    f.take_off(3.0)
    f.run(2.0)
    t_cmd = f.t
    assert f.c.land(t_cmd) == ACCEPTED
    f.run_until_disarmed(40.0)
    r = _check_ending(f, t_cmd)
    assert abs(r["td_to_landed"] - PX4_TD_TO_LANDED_S) <= 0.8, (r, PX4_TD_TO_LANDED_S)
    assert f.c.nav == Nav.AUTO_LOITER  # PX4: "Disarmed by landing", back to Hold


@pytest.mark.parametrize("seed", SEEDS)
def test_rtl_ends_landed_and_disarmed(seed: int) -> None:
    # Far enough from home (> RTL_MIN_DIST) that RTL climbs, returns and lands: every phase.
    f = Flight(seed, {"RTL_RETURN_ALT": 5.0})
    f.take_off(3.0)
    away = _position_sp((9.0, 7.0, -3.0))
    f.run(1.0, away)
    assert f.c.set_mode(f.t, Nav.OFFBOARD) == ACCEPTED
    f.run(8.0, away)
    assert math.hypot(f.q.truth.pos_ned[0], f.q.truth.pos_ned[1]) > f.c.params.f("RTL_MIN_DIST")
    t_cmd = f.t
    assert f.c.rtl(t_cmd) == ACCEPTED
    f.run_until_disarmed(60.0)
    r = _check_ending(f, t_cmd)
    assert abs(r["td_to_landed"] - PX4_TD_TO_LANDED_S) <= 0.8, (r, PX4_TD_TO_LANDED_S)
    tr = f.q.truth
    home = f.c.home_ned
    assert math.hypot(tr.pos_ned[0] - home[0], tr.pos_ned[1] - home[1]) < 1.5  # it came home


@pytest.mark.parametrize("seed", range(4))
def test_never_landed_while_flying(seed: int) -> None:
    f = Flight(seed, {"COM_DISARM_LAND": -1.0})
    f.take_off(3.0)
    n0 = len(f.samples)
    f.run(20.0)  # Hold, on the noisy estimate
    hold = f.samples[n0:]
    assert all(not s[1] for s in hold), "touched the ground in Hold"
    assert not any(s[3] or s[4] or s[5] for s in hold), "ground contact / landed reported in Hold"
    assert f.c.land(f.t) == ACCEPTED
    n1 = len(f.samples)
    for _ in range(int(30.0 / f.q.dt_s)):
        if f.q.truth.on_ground:
            break
        f.step()
    descent = f.samples[n1:-1]
    assert descent and f.q.truth.on_ground and f.c.armed
    assert not any(s[4] or s[5] for s in descent), "maybe-landed / landed reported while descending"


# ------------------------------------------------------------------ the detector's own rules

def _detector(params: dict | None = None) -> LandDetector:
    p = dict(SimQuad("sihsim_quadx").params)
    p.update(params or {})
    return LandDetector(p)


def _feed(det: LandDetector, vz_of, seconds: float, thrust: float = 0.0, dt: float = 0.012,
          vz_sp: float = NAN) -> list[bool]:
    out = []
    for k in range(int(round(seconds / dt))):
        det.update(True, (0.0, 0.0, vz_of(k)), (0.0, 0.0, 0.0), thrust, vz_sp, 0.49, dt)
        out.append(det.landed)
    return out


def _make_flying(det: LandDetector) -> None:
    _feed(det, lambda k: 0.0, 0.1, thrust=0.5)
    assert not det.landed and not det.ground_contact.state


def test_detector_lands_through_white_velocity_noise() -> None:
    # The default estimate's white vertical-velocity noise is 0.08 m/s per sample; at 0.1 single
    # samples beyond LNDMC_Z_VEL_MAX (0.25) come every few tenths of a second.
    det = _detector()
    _make_flying(det)
    rng = random.Random(5)
    landed = _feed(det, lambda k: rng.gauss(0.0, 0.1), 30.0)
    first = landed.index(True)
    # the stages' own times (1.05 + 0.75 + 1.0 s), plus 0.1 s for the filter
    assert first * 0.012 <= 2.9
    assert all(landed[first:])


def test_detector_landed_holds_through_a_biased_estimate_and_releases_on_movement() -> None:
    det = _detector()
    _make_flying(det)
    assert not any(_feed(det, lambda k: 0.3, 10.0))  # 0.3 m/s reads as moving: never lands
    landed = _feed(det, lambda k: 0.0, 5.0)
    assert landed[-1]
    # Landed: PX4 widens the vertical threshold by 2.5 (EKF2 read up to 0.4 m/s on the ground).
    assert all(_feed(det, lambda k: 0.45, 10.0))
    assert all(_feed(det, lambda k: -0.45, 10.0))
    # Real vertical movement (beyond 2.5 x 0.25 m/s) ends it within the filter's time.
    after = _feed(det, lambda k: 1.0, 1.0)
    assert not after[-1] and after.index(False) * 0.012 <= 0.2
    # ... and so does take-off thrust.
    _feed(det, lambda k: 0.0, 5.0)
    assert det.landed
    assert not _feed(det, lambda k: 0.0, 0.05, thrust=0.3)[-1]
