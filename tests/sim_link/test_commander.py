"""The commander's PX4 semantics on their own (no sockets, no processes): a fake vehicle records
what it is told to fly, the clock is the argument. Fast and exact, so the timing rules are
checked at their thresholds."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from daemon.control.types import Sticks
from daemon.sim import commander as cm
from daemon.sim.commander import Boot, Commander, Nav, OffboardSetpoint, VirtualRc
from daemon.sim.params import ParamStore

pytestmark = pytest.mark.timeout(30)


class FakeQuad:
    def __init__(self) -> None:
        self.calls: list[str] = []
        self.landed = True
        self.truth = SimpleNamespace(pos_ned=np.zeros(3), vel_ned=np.zeros(3), q_ned_frd=np.array([1.0, 0, 0, 0]),
                                     omega_frd=np.zeros(3), on_ground=True, crashed=False, t_s=0.0)
        self.estimate = SimpleNamespace(pos_ned=np.zeros(3), vel_ned=np.zeros(3), q_ned_frd=np.array([1.0, 0, 0, 0]),
                                        omega_frd=np.zeros(3), t_s=0.0, pos_valid=True)

    def __getattr__(self, name: str):  # fly_*, set_armed
        if name.startswith(("fly_", "set_armed")):
            return lambda *a, **k: self.calls.append(name)
        raise AttributeError(name)


def make(params: dict | None = None, boot: Boot | None = None, rc: bool = False) -> tuple[Commander, FakeQuad]:
    q = FakeQuad()
    r = VirtualRc(connected=rc)
    c = Commander(q, ParamStore(params), r, boot or Boot.instant())
    return c, q


def att_sp(t: float) -> OffboardSetpoint:
    return OffboardSetpoint("attitude", t, q_ned_frd=np.array([1.0, 0, 0, 0]), thrust=0.49)


def airborne(c: Commander, q: FakeQuad, t: float = 0.0) -> None:
    assert c.arm(t) == cm.ACCEPTED
    q.landed = False
    c.update(t + 0.004)


def stream(c: Commander, t0: float, t1: float, hz: float = 50.0) -> float:
    t = t0
    while t <= t1 + 1e-9:
        c.offboard_setpoint(t, att_sp(t))
        c.update(t)
        t += 1.0 / hz
    return t - 1.0 / hz


def test_custom_mode_encoding_is_px4s() -> None:
    assert Nav.AUTO_LOITER.custom_mode == 0x03040000
    assert Nav.OFFBOARD.custom_mode == 0x00060000
    assert Nav.POSCTL.custom_mode == 0x00030000
    assert cm.nav_from_custom(4, 3) == Nav.AUTO_LOITER
    assert cm.nav_from_custom(6, 0) == Nav.OFFBOARD


def test_offboard_needs_a_2hz_stream() -> None:
    c, q = make()
    airborne(c, q)
    assert c.set_mode(1.0, Nav.OFFBOARD) == cm.TEMPORARILY_REJECTED  # nothing yet
    c.offboard_setpoint(1.0, att_sp(1.0))
    assert c.set_mode(1.01, Nav.OFFBOARD) == cm.TEMPORARILY_REJECTED  # one setpoint is no stream
    c.offboard_setpoint(1.7, att_sp(1.7))  # 1.4 Hz
    assert c.set_mode(1.71, Nav.OFFBOARD) == cm.TEMPORARILY_REJECTED
    c.offboard_setpoint(2.1, att_sp(2.1))  # 2.5 Hz
    assert c.set_mode(2.11, Nav.OFFBOARD) == cm.ACCEPTED
    assert c.nav == Nav.OFFBOARD and q.calls[-1] == "fly_attitude"


@pytest.mark.parametrize("loss_t", [1.0, 0.5])
def test_offboard_loss_runs_obl_action_after_com_of_loss_t(loss_t: float) -> None:
    c, q = make({"COM_OBL_RC_ACT": 5, "COM_OF_LOSS_T": loss_t})
    airborne(c, q)
    last = stream(c, 1.0, 2.0)
    assert c.set_mode(2.0, Nav.OFFBOARD) == cm.ACCEPTED
    t = last
    while c.nav == Nav.OFFBOARD and t < last + 5:
        t += 0.004
        c.update(t)
    delay = t - last
    # PX4: failsafe 1.064-1.071 s after the last setpoint with COM_OF_LOSS_T = 1.0
    assert loss_t + 0.05 <= delay <= loss_t + 0.075, delay
    assert c.nav == Nav.AUTO_LOITER and c.user_nav == Nav.OFFBOARD and c.failsafe == "offboard_lost"
    assert q.calls[-1] == "fly_hold"
    assert c.system_status(t) == 5  # CRITICAL while the failsafe acts


def test_offboard_returns_by_itself_after_a_loss_failsafe_but_not_after_explicit_hold() -> None:
    c, q = make({"COM_OBL_RC_ACT": 5})
    airborne(c, q)
    stream(c, 1.0, 2.0)
    c.set_mode(2.0, Nav.OFFBOARD)
    for i in range(400):
        c.update(2.0 + i * 0.004)
    assert c.nav == Nav.AUTO_LOITER
    c.offboard_setpoint(4.0, att_sp(4.0))  # one setpoint: PX4 is back within tens of ms
    c.update(4.004)
    assert c.nav == Nav.OFFBOARD and c.failsafe is None and q.calls[-1] == "fly_attitude"
    # An explicit Hold changes the intention: resuming setpoints must not take the vehicle back.
    assert c.hold(4.1) == cm.ACCEPTED
    stream(c, 4.2, 5.5)
    assert c.nav == Nav.AUTO_LOITER


def test_loss_with_action_0_and_no_rc_descends_reported_as_posctl() -> None:
    c, q = make({"COM_OBL_RC_ACT": 0})
    airborne(c, q)
    last = stream(c, 1.0, 2.0)
    c.set_mode(2.0, Nav.OFFBOARD)
    for i in range(1, 400):
        c.update(last + i * 0.004)
    assert c.nav == Nav.POSCTL and q.calls[-1] == "fly_descend" and c.flying == "descend"
    # touchdown: land detector, then disarm after COM_DISARM_LAND; the mode is the intention again
    q.landed = True
    t = last + 2.0
    c.update(t)
    c.update(t + 1.9)
    assert c.armed
    c.update(t + 2.01)
    assert not c.armed and c.nav == Nav.OFFBOARD


def test_loss_with_action_0_and_rc_flies_position_with_sticks() -> None:
    c, q = make({"COM_OBL_RC_ACT": 0}, rc=True)
    airborne(c, q)
    last = stream(c, 1.0, 2.0)
    c.set_mode(2.0, Nav.OFFBOARD)
    for i in range(1, 400):
        c.update(last + i * 0.004)
    assert c.nav == Nav.POSCTL and q.calls[-1] == "fly_sticks"


def test_arming_refusals() -> None:
    c, q = make(boot=Boot())
    assert c.arm(1.0) == cm.TEMPORARILY_REJECTED  # before the pre-arm checks pass (4.5 s)
    assert c.arm(4.6) == cm.ACCEPTED
    c2, q2 = make()
    c2.land(0.5)
    assert c2.nav == Nav.AUTO_LAND
    assert c2.arm(1.0) == cm.TEMPORARILY_REJECTED  # PX4 refuses to arm in LAND
    c3, _ = make()
    # as real PX4: disarmed, POSCTL with no RC is taken and arming is then refused
    assert c3.set_mode(0.5, Nav.POSCTL) == cm.ACCEPTED and c3.nav == Nav.POSCTL
    assert c3.arm(5.0) == cm.TEMPORARILY_REJECTED
    c3.set_mode(5.1, Nav.AUTO_LOITER)
    assert c3.arm(5.2) == cm.ACCEPTED
    assert c3.set_mode(5.3, Nav.POSCTL) == cm.TEMPORARILY_REJECTED  # armed, no RC: refused
    c4, q4 = make()
    q4.estimate.pos_valid = False
    c4.estimate_ok = False
    assert c4.arm(1.0) == cm.TEMPORARILY_REJECTED


def test_disarm_refused_in_air_unless_forced() -> None:
    c, q = make()
    airborne(c, q)
    assert c.disarm(1.0) == cm.TEMPORARILY_REJECTED and c.armed
    assert c.disarm(1.0, force=True) == cm.ACCEPTED and not c.armed


def test_preflight_auto_disarm() -> None:
    c, q = make()
    c.arm(0.0)
    c.update(0.0)
    c.update(9.9)
    assert c.armed
    c.update(10.01)
    assert not c.armed  # COM_DISARM_PRFLT 10 s


def test_takeoff_ends_in_loiter() -> None:
    c, q = make({"MIS_TAKEOFF_ALT": 3.0})
    c.arm(0.0)
    assert c.takeoff(0.1) == cm.ACCEPTED and q.calls[-1] == "fly_takeoff"
    q.landed = False
    q.estimate.pos_ned = np.array([0.0, 0.0, -2.0])
    c.update(2.0)
    assert c.nav == Nav.AUTO_TAKEOFF
    q.estimate.pos_ned = np.array([0.0, 0.0, -2.3])  # within NAV_MC_ALT_RAD 0.8 of 3 m
    c.update(3.0)
    assert c.nav == Nav.AUTO_LOITER


def test_stick_override_and_mode_switch() -> None:
    c, q = make(rc=True)
    airborne(c, q)
    assert c.nav == Nav.AUTO_LOITER
    c.rc.sticks = Sticks(0.0, 0.2, 0.0, 0.5)  # under COM_RC_STICK_OV 30 %
    c.update(1.0)
    assert c.nav == Nav.AUTO_LOITER
    c.rc.sticks = Sticks(0.0, 0.5, 0.0, 0.5)
    c.update(1.1)
    assert c.nav == Nav.POSCTL and q.calls[-1] == "fly_sticks"  # COM_RC_OVERRIDE bit 0: auto modes
    # in OFFBOARD the default COM_RC_OVERRIDE=1 does not let sticks take over
    c.rc.sticks = Sticks(0.0, 0.0, 0.0, 0.5)
    stream(c, 1.2, 2.2)
    assert c.set_mode(2.2, Nav.OFFBOARD) == cm.ACCEPTED
    c.rc.sticks = Sticks(0.9, 0.0, 0.0, 0.5)
    c.offboard_setpoint(2.25, att_sp(2.25))
    c.update(2.25)
    assert c.nav == Nav.OFFBOARD
    # a pilot's mode switch always can (sticks centred, or the override would take Hold back)
    c.rc.sticks = Sticks(0.0, 0.0, 0.0, 0.5)
    c.rc.switch_slot = 4  # COM_FLTMODE4 = Hold in the sim's defaults
    c.rc.switch_serial += 1
    c.update(2.3)
    assert c.nav == Nav.AUTO_LOITER


def test_rc_loss_triggers_nav_rcl_act() -> None:
    c, q = make({"NAV_RCL_ACT": 3}, rc=True)
    airborne(c, q)
    c.set_mode(0.1, Nav.POSCTL)
    c.rc.lost = True
    c.update(0.2)
    c.update(0.69)
    assert c.nav == Nav.POSCTL
    c.update(0.71)  # COM_RC_LOSS_T 0.5 s
    assert c.nav == Nav.AUTO_LAND and c.failsafe == "rc_lost"
    c.rc.lost = False
    c.update(0.8)
    assert c.nav == Nav.POSCTL and c.failsafe is None


def test_rc_pwm_follows_sticks_and_channel_map() -> None:
    p = ParamStore()
    rc = VirtualRc(connected=True, sticks=Sticks(roll=1.0, pitch=-1.0, yaw=0.0, throttle=0.0), switch_slot=6)
    ch = rc.channels(p)
    assert ch[0] == 2000 and ch[1] == 1000 and ch[2] == 1000 and ch[3] == 1500
    assert 1833 < ch[4] <= 2000  # slot 6 of the mode switch
