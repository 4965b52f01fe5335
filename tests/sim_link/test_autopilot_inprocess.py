"""The autopilot (real SimQuad + commander + parameter store) stepped in-process, faster than real
time and without sockets: parameter hand-over to the onboard controllers and the failsafe
actions that take long to fly (RTL, battery, the other COM_OBL_RC_ACT values)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from daemon.sim.commander import ACCEPTED, Boot, OffboardSetpoint
from daemon.sim.estimator import EstimatorConfig
from daemon.sim.params import ParamStore
from daemon.sim.quad import SimQuad
from daemon.sim.runner import Autopilot

SEED = 0
pytestmark = pytest.mark.timeout(120)


def make(params: dict | None = None) -> Autopilot:
    quad = SimQuad("sihsim_quadx", seed=SEED, estimator=EstimatorConfig(instant=True))
    ap = Autopilot(quad, ParamStore(), Boot.instant(), random.Random(1))
    for k, v in (params or {}).items():
        ap.params.set(k, v)
    return ap


def run(ap: Autopilot, seconds: float, each=None) -> None:
    for _ in range(int(round(seconds / ap.dt_s))):
        if each is not None:
            each(ap)
        ap.step()


def fly_to_hold(ap: Autopilot, alt: float = 3.0) -> None:
    ap.params.set("MIS_TAKEOFF_ALT", alt)
    assert ap.commander.arm(ap.t_s) == ACCEPTED
    assert ap.commander.takeoff(ap.t_s) == ACCEPTED
    run(ap, 12.0)
    assert ap.commander.nav.name == "AUTO_LOITER" and -ap.tr().pos_ned[2] > alt - 1.0


def hover_setpoint(ap: Autopilot) -> None:
    t = ap.t_s
    ap.commander.offboard_setpoint(t, OffboardSetpoint("attitude", t, q_ned_frd=np.array([1.0, 0, 0, 0]),
                                                       thrust=ap.quad.model.hover_command))


def test_param_changes_reach_the_onboard_controllers() -> None:
    ap = make()
    ap.params.set("MPC_XY_VEL_MAX", 4.0)
    ap.params.set("MC_ROLL_P", 5.0)
    assert ap.quad.params["MPC_XY_VEL_MAX"] == 4.0 and ap.quad.params["MC_ROLL_P"] == 5.0
    ap.params.set("COM_OF_LOSS_T", 0.5)  # a commander parameter: the quad does not have it
    assert "COM_OF_LOSS_T" not in ap.quad.params and ap.params.f("COM_OF_LOSS_T") == 0.5


@pytest.mark.parametrize("action, mode", [(4, "AUTO_LAND"), (3, "AUTO_RTL"), (1, "ALTCTL")])
def test_other_offboard_loss_actions(action: int, mode: str) -> None:
    ap = make({"COM_OBL_RC_ACT": action})
    fly_to_hold(ap)
    run(ap, 1.0, hover_setpoint)
    assert ap.commander.set_mode(ap.t_s, ap.commander.nav.__class__.OFFBOARD) == ACCEPTED
    run(ap, 0.5, hover_setpoint)
    run(ap, 1.2)
    assert ap.commander.nav.name == mode and ap.commander.failsafe == "offboard_lost"
    run(ap, 30.0)
    tr = ap.tr()
    assert tr.on_ground and not tr.crashed  # each ends on the ground
    assert not ap.commander.armed  # ... landed and auto-disarmed (RTL too)


def test_rtl_close_to_home_lands_without_climbing() -> None:
    ap = make()
    fly_to_hold(ap)
    top = -ap.tr().pos_ned[2]
    assert ap.commander.rtl(ap.t_s) == ACCEPTED
    highest = top

    def watch(a: Autopilot) -> None:
        nonlocal highest
        highest = max(highest, -a.tr().pos_ned[2])
    run(ap, 30.0, watch)
    assert highest < top + 0.5  # RTL_RETURN_ALT 30 m is not flown within RTL_MIN_DIST 10 m
    assert ap.tr().on_ground and not ap.tr().crashed
    # landed and auto-disarmed, then the commander shows Hold on the ground, as PX4 after LAND
    assert not ap.commander.armed and ap.commander.nav.name == "AUTO_LOITER"


def test_battery_emergency_lands() -> None:
    ap = make()
    fly_to_hold(ap)
    ap.quad.kill_battery()
    run(ap, 0.1)
    assert ap.commander.nav.name == "AUTO_LAND" and ap.commander.failsafe == "battery"
    assert ap.battery_remaining < 0.05 and math.isfinite(ap.battery_voltage_v)
