"""The supervisor state machine, driven with a fake clock (no asyncio, no vehicle)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from daemon.control.types import Mode
from daemon.service import supervisor as S


def good(**kw) -> S.Observation:
    base = S.Observation(
        connected=True, armed=True, flight_mode="POSCTL", pos_ned=(0.0, 0.0, -2.0), pos_valid=True,
        healthy=True, pos_age_s=0.02, att_age_s=0.01, link_age_s=0.3, streaming=False,
    )
    return replace(base, **kw)


class Run:
    """A supervisor plus a fake clock; collects actions."""

    def __init__(self, limits: S.Limits | None = None) -> None:
        self.t = 100.0
        self.sv = S.Supervisor(limits=limits or S.Limits())
        self.actions: list[S.Action] = []

    def ev(self, event, dt: float = 0.0) -> S.Step:
        self.t += dt
        st = S.step(self.sv, event, self.t)
        self.sv = st.sv
        self.actions = list(st.actions)
        return st

    def tick(self, dt: float = 0.02, **kw) -> S.Step:
        kw.setdefault("heartbeat_t_s", self.t + dt)  # a fresh heartbeat unless told otherwise
        return self.ev(S.Tick(good(**kw)), dt)

    def kinds(self, cls) -> list:
        return [a for a in self.actions if isinstance(a, cls)]

    def engaged(self, mode: Mode = Mode.OFFBOARD) -> "Run":
        self.tick(flight_mode="POSCTL")
        st = self.ev(S.EngageRequest(mode))
        assert st.error is None, st.error
        self.tick(flight_mode="POSCTL", streaming=True)
        self.ev(S.OffboardStarted(True))
        self.tick(dt=0.5, flight_mode="OFFBOARD", streaming=True)
        assert self.sv.state == S.State.ENGAGED
        return self


def test_connect_goes_standby_and_disconnect_goes_disconnected():
    r = Run()
    assert r.sv.state == S.State.DISCONNECTED
    r.tick()
    assert r.sv.state == S.State.STANDBY
    r.ev(S.Tick(good(connected=False)))
    assert r.sv.state == S.State.DISCONNECTED


def test_engage_sequence_armed():
    r = Run()
    r.tick()
    st = r.ev(S.EngageRequest(Mode.OFFBOARD))
    assert st.error is None
    assert r.sv.state == S.State.ENGAGING and r.sv.commanding
    assert r.kinds(S.StartOffboard) and r.kinds(S.ResetController) and not r.kinds(S.Arm)
    r.ev(S.OffboardStarted(True))
    r.tick(flight_mode="POSCTL")  # heartbeat not yet showing OFFBOARD
    assert r.sv.state == S.State.ENGAGING
    r.tick(dt=0.8, flight_mode="OFFBOARD")
    assert r.sv.state == S.State.ENGAGED and r.sv.mode == Mode.OFFBOARD


def test_offboard_confirmed_only_by_a_heartbeat_after_the_ack():
    r = Run()
    r.tick(flight_mode="OFFBOARD")  # e.g. right after a failsafe: the heartbeat still says OFFBOARD
    hb = r.t
    r.ev(S.EngageRequest(Mode.OFFBOARD))
    r.tick(flight_mode="OFFBOARD", heartbeat_t_s=hb)
    assert r.sv.state == S.State.ENGAGING
    r.ev(S.OffboardStarted(True), dt=0.01)
    r.tick(flight_mode="OFFBOARD", heartbeat_t_s=hb)
    assert r.sv.state == S.State.ENGAGING, "a heartbeat from before the ack confirms nothing"
    r.tick(dt=0.5, flight_mode="OFFBOARD")
    assert r.sv.state == S.State.ENGAGED


def test_engage_disarmed_arms_first_only_when_requested():
    r = Run()
    r.tick(armed=False, flight_mode="HOLD")
    st = r.ev(S.EngageRequest(Mode.AUTO))
    assert st.error and "disarmed" in st.error and r.sv.state == S.State.STANDBY
    st = r.ev(S.EngageRequest(Mode.AUTO, arm=True))
    assert st.error is None and r.kinds(S.Arm) and not r.kinds(S.StartOffboard)
    r.tick(armed=False, flight_mode="HOLD")
    assert not r.kinds(S.StartOffboard)
    r.tick(armed=True, flight_mode="HOLD")
    assert r.kinds(S.StartOffboard)
    assert any(a.reason == "arming_edge" for a in r.kinds(S.ResetController))
    r.ev(S.OffboardStarted(True))
    r.tick(dt=1.0, flight_mode="OFFBOARD")
    assert r.sv.state == S.State.ENGAGED


@pytest.mark.parametrize("mode", ["MISSION", "RETURN_TO_LAUNCH", "LAND"])
def test_never_arms_in_mission_rtl_land(mode):
    r = Run()
    r.tick(armed=False, flight_mode=mode)
    st = r.ev(S.EngageRequest(Mode.AUTO, arm=True))
    assert st.error and mode in st.error
    assert not r.kinds(S.Arm) and r.sv.state == S.State.STANDBY


@pytest.mark.parametrize(
    "kw, word",
    [({"pos_valid": False}, "invalid"), ({"pos_age_s": 0.5}, "stale"), ({"healthy": False}, "healthy"), ({"connected": False}, "connected"),
     ({"battery_pct": 14.0}, "below failsafe.battery_land_pct 15"), ({"link_rtt_s": 0.3}, "round trip 300 ms")],
)
def test_engage_refused_changes_nothing(kw, word):
    r = Run()
    r.tick()
    r.tick(**kw)
    before = r.sv
    st = r.ev(S.EngageRequest(Mode.OFFBOARD))
    assert st.error and word in st.error
    assert r.sv.state == before.state and not r.kinds(S.StartOffboard) and not r.kinds(S.Arm)


def test_takeoff_refused_below_battery_land_threshold_before_arming():
    r = Run()
    r.tick(armed=False, flight_mode="HOLD", battery_pct=14.0)
    st = r.ev(S.EngageRequest(Mode.AUTO, arm=True))
    assert st.error and "battery 14 %" in st.error
    assert not r.kinds(S.Arm) and r.sv.state == S.State.STANDBY
    r.tick(armed=False, flight_mode="HOLD", battery_pct=15.0)  # at the threshold: allowed (the failsafe is "below")
    assert not r.ev(S.EngageRequest(Mode.AUTO, arm=True)).error and r.kinds(S.Arm)


def test_engage_not_confirmed_times_out_to_hold():
    r = Run()
    r.tick()
    r.ev(S.EngageRequest(Mode.OFFBOARD))
    r.ev(S.OffboardStarted(True))
    r.tick(dt=2.0, flight_mode="POSCTL")
    assert r.sv.state == S.State.ENGAGING
    r.tick(dt=1.5, flight_mode="POSCTL")
    assert r.sv.state == S.State.STANDBY and not r.sv.commanding
    assert not r.kinds(S.CommandFallback), "no mode command against whoever flies POSCTL"


def test_engage_abandoned_in_offboard_holds():
    r = Run()
    r.tick()
    r.ev(S.EngageRequest(Mode.OFFBOARD))
    r.ev(S.OffboardStarted(True))
    r.tick(dt=3.5, flight_mode="OFFBOARD", armed=False)  # switched, but disarmed meanwhile
    assert r.sv.state == S.State.STANDBY
    assert r.kinds(S.CommandFallback)[0].kind == "hold"


def test_offboard_start_refused():
    r = Run()
    r.tick()
    r.ev(S.EngageRequest(Mode.OFFBOARD))
    r.ev(S.OffboardStarted(False, "COMMAND_DENIED"))
    assert r.sv.state == S.State.STANDBY and not r.sv.commanding


def test_pilot_takeover_never_fought():
    r = Run().engaged()
    r.tick(flight_mode="POSCTL", streaming=True)
    assert r.sv.state == S.State.RELEASED and not r.sv.commanding
    assert "pilot" in (r.sv.released_by or "")
    assert not r.kinds(S.CommandFallback), "a mode command would fight the pilot"
    assert r.kinds(S.ResetController)
    # and on later ticks in the pilot's mode: still nothing sent
    for _ in range(100):
        r.tick(flight_mode="POSCTL", streaming=True)
        assert not r.kinds(S.CommandFallback) and not r.kinds(S.StartOffboard)


def test_px4_taking_over_reported_as_px4():
    r = Run().engaged()
    r.tick(flight_mode="RETURN_TO_LAUNCH", streaming=True)
    assert r.sv.state == S.State.RELEASED and "PX4" in r.sv.released_by
    assert not r.kinds(S.CommandFallback)


def test_disarm_releases():
    r = Run().engaged()
    r.tick(armed=False, flight_mode="OFFBOARD", streaming=True)
    assert r.sv.state == S.State.RELEASED and r.sv.released_by == "disarm"


def test_release_command_holds_and_confirms():
    r = Run().engaged()
    st = r.ev(S.ReleaseRequest())
    assert st.error is None and r.sv.state == S.State.RELEASED
    assert r.kinds(S.CommandFallback)[0].kind == "hold"
    r.tick(dt=0.5, flight_mode="HOLD")
    assert r.sv.fallback_kind is None


def test_release_when_not_engaged_is_an_error():
    r = Run()
    r.tick()
    st = r.ev(S.ReleaseRequest())
    assert st.error and r.sv.state == S.State.STANDBY and not st.actions


def _trigger(kw, limits=None, mode=Mode.OFFBOARD):
    r = Run(limits).engaged(mode)
    r.tick(flight_mode="OFFBOARD", streaming=True, **kw)
    return r


@pytest.mark.parametrize(
    "kw, reason, action",
    [
        ({"link_age_s": 2.0}, "link_lost", "hold"),
        ({"pos_valid": False}, "estimate_invalid", "land"),
        ({"pos_age_s": 0.31}, "position_stale", "hold"),
        ({"att_age_s": 0.5}, "attitude_stale", "hold"),
        ({"att_valid": False}, "attitude_invalid", "hold"),
        ({"reset_jump_m": 5.0}, "reset_jump", "hold"),
        ({"output_finite": False}, "controller_output_nonfinite", "hold"),
        ({"setpoint_overdue_s": 0.01}, "setpoint_expired", "hold"),
        ({"tilt_deg": 75.0}, "tilt", "hold"),
        ({"battery_pct": 9.0}, "battery_low", "land"),
        ({"link_rtt_s": 0.4}, "link_latency", "hold"),
    ],
)
def test_failsafe_triggers(kw, reason, action):
    r = _trigger(kw)
    assert r.sv.state == S.State.FAILSAFE and not r.sv.commanding
    f = r.sv.last_failsafe
    assert f.reason == reason and f.action == action
    assert r.kinds(S.CommandFallback)[0].kind == action
    assert [a for a in r.kinds(S.Log) if a.event == "failsafe"][0].fields["reason"] == reason


def test_failsafe_values_and_bounds_recorded():
    r = _trigger({"pos_age_s": 0.42})
    f = r.sv.last_failsafe
    assert f.value == pytest.approx(0.42) and f.bound == pytest.approx(0.3) and f.t_s == r.t


def test_just_inside_bounds_do_not_trigger():
    r = Run().engaged()
    r.tick(flight_mode="OFFBOARD", streaming=True, pos_age_s=0.29, att_age_s=0.29, link_age_s=1.4, reset_jump_m=1.9, tilt_deg=59.0, battery_pct=16.0, setpoint_overdue_s=-0.01, link_rtt_s=0.149)
    assert r.sv.state == S.State.ENGAGED
    r.tick(flight_mode="OFFBOARD", streaming=True, link_rtt_s=math.nan)  # not measured: no evidence either way
    assert r.sv.state == S.State.ENGAGED


def test_configurable_bound():
    lim = S.Limits(position_stale_s=1.0)
    r = _trigger({"pos_age_s": 0.5}, lim)
    assert r.sv.state == S.State.ENGAGED
    r.tick(flight_mode="OFFBOARD", pos_age_s=1.1, streaming=True)
    assert r.sv.last_failsafe.reason == "position_stale" and r.sv.last_failsafe.bound == 1.0


def test_disabled_bound():
    r = _trigger({"tilt_deg": 80.0}, S.Limits(tilt_max_deg=None))
    assert r.sv.state == S.State.ENGAGED


def test_geofence_box_and_height():
    lim = S.Limits(geofence_north_m=(-10, 10), geofence_east_m=(-10, 10), geofence_down_m=(-20, 1))
    r = _trigger({"pos_ned": (10.5, 0.0, -2.0)}, lim)
    assert r.sv.last_failsafe.reason == "geofence_north" and r.sv.last_failsafe.bound == 10
    r = _trigger({"pos_ned": (0.0, 0.0, -20.5)}, lim)
    assert r.sv.last_failsafe.reason == "geofence_down" and r.sv.last_failsafe.bound == -20
    r = _trigger({"pos_ned": (9.0, -9.0, -19.0)}, lim)
    assert r.sv.state == S.State.ENGAGED


def test_engage_refused_outside_geofence():
    r = Run(S.Limits(geofence_down_m=(-4.0, 5.0)))
    r.tick(pos_ned=(0.0, 0.0, -4.5))
    st = r.ev(S.EngageRequest(Mode.OFFBOARD))
    assert st.error and "geofence" in st.error and r.sv.state == S.State.STANDBY


def test_tracking_error_must_persist():
    r = Run(S.Limits(tracking_error_max_m=2.0, tracking_error_time_s=1.0)).engaged()
    for _ in range(40):  # 0.8 s over the bound
        r.tick(flight_mode="OFFBOARD", streaming=True, tracking_error_m=3.0)
    assert r.sv.state == S.State.ENGAGED
    r.tick(flight_mode="OFFBOARD", streaming=True, tracking_error_m=1.0)  # back inside: timer resets
    for _ in range(40):
        r.tick(flight_mode="OFFBOARD", streaming=True, tracking_error_m=3.0)
    assert r.sv.state == S.State.ENGAGED
    for _ in range(15):
        r.tick(flight_mode="OFFBOARD", streaming=True, tracking_error_m=3.0)
    assert r.sv.state == S.State.FAILSAFE and r.sv.last_failsafe.reason == "tracking_error"


def test_rc_lost_only_in_stick_modes_flown_from_rc():
    r = _trigger({"rc_available": False, "rc_lost_for_s": 1.0, "sticks_from_rc": True}, mode=Mode.POSCTL)
    assert r.sv.last_failsafe.reason == "rc_lost"
    r = _trigger({"rc_available": False, "rc_lost_for_s": 1.0, "sticks_from_rc": True}, mode=Mode.OFFBOARD)
    assert r.sv.state == S.State.ENGAGED
    r = _trigger({"rc_available": False, "rc_lost_for_s": 1.0, "sticks_from_rc": False}, mode=Mode.POSCTL)
    assert r.sv.state == S.State.ENGAGED


def test_invalid_position_always_lands():
    # even a trigger whose own action is hold turns into land when PX4 has no position to hold
    r = Run().engaged()
    st = r.ev(S.LoopStalled(0.5))
    assert r.sv.state == S.State.FAILSAFE and r.sv.last_failsafe.reason == "loop_stalled"
    r2 = Run().engaged()
    r2.tick(flight_mode="OFFBOARD", streaming=True, pos_valid=False, link_age_s=5.0)
    assert r2.sv.last_failsafe.reason == "link_lost" and r2.sv.last_failsafe.action == "land"


def test_hold_refused_then_land():
    r = _trigger({"pos_age_s": 1.0})
    r.ev(S.FallbackResult("hold", False, "COMMAND_DENIED"))
    assert r.kinds(S.CommandFallback)[0].kind == "land"
    assert r.sv.last_failsafe.action == "land"


def test_hold_unconfirmed_then_land_and_confirmation_recorded():
    r = _trigger({"pos_age_s": 1.0})
    t0 = r.t
    r.tick(dt=1.0, flight_mode="OFFBOARD", streaming=False)
    assert not r.kinds(S.CommandFallback)
    r.tick(dt=3.0, flight_mode="OFFBOARD", streaming=False)
    assert r.kinds(S.CommandFallback)[0].kind == "land"
    r.tick(dt=1.0, flight_mode="LAND", streaming=False)
    f = r.sv.last_failsafe
    assert f.px4_mode == "LAND" and f.confirmed_after_s == pytest.approx(r.t - t0)


def test_failsafe_confirmed_in_hold():
    r = _trigger({"pos_age_s": 1.0})
    r.tick(dt=0.8, flight_mode="HOLD")
    assert r.sv.last_failsafe.px4_mode == "HOLD" and r.sv.last_failsafe.confirmed_after_s == pytest.approx(0.8)
    assert r.sv.fallback_kind is None


def test_loop_stall_never_silently_retakes():
    r = Run().engaged()
    r.ev(S.LoopStalled(0.5))
    assert r.sv.state == S.State.FAILSAFE and not r.sv.commanding
    r.tick(dt=0.5, flight_mode="HOLD", streaming=False)
    # PX4 re-enters OFFBOARD when setpoints resume after an offboard loss: we hand it back to Hold
    r.tick(dt=0.5, flight_mode="OFFBOARD", streaming=True)
    assert r.sv.state == S.State.FAILSAFE and not r.sv.commanding
    assert r.kinds(S.CommandFallback) and r.kinds(S.CommandFallback)[0].reason == "offboard_without_daemon"
    # rate-limited, not a command every tick
    r.tick(dt=0.02, flight_mode="OFFBOARD", streaming=True)
    assert not r.kinds(S.CommandFallback)


def test_offboard_by_someone_else_without_our_stream_is_left_alone():
    r = Run()
    r.tick(flight_mode="OFFBOARD", streaming=False)
    assert not r.kinds(S.CommandFallback)


def test_reengage_after_failsafe():
    r = _trigger({"pos_age_s": 1.0})
    r.tick(dt=0.8, flight_mode="HOLD")
    st = r.ev(S.EngageRequest(Mode.OFFBOARD))
    assert st.error is None and r.sv.state == S.State.ENGAGING
    r.ev(S.OffboardStarted(True))
    r.tick(dt=1.0, flight_mode="OFFBOARD", streaming=True)
    assert r.sv.state == S.State.ENGAGED and r.sv.last_failsafe.reason == "position_stale"


def test_mode_switch_by_command_is_bumpless_and_keeps_engaged():
    r = Run().engaged(Mode.OFFBOARD)
    st = r.ev(S.EngageRequest(Mode.POSCTL))
    assert st.error is None and r.sv.state == S.State.ENGAGED and r.sv.mode == Mode.POSCTL
    sm = r.kinds(S.SetMode)
    assert sm == [S.SetMode(Mode.OFFBOARD, Mode.POSCTL)]
    assert not r.kinds(S.StartOffboard) and not r.kinds(S.ResetController)


def test_rc_switch_first_reading_is_a_baseline():
    r = Run().engaged(Mode.OFFBOARD)
    r.tick(flight_mode="OFFBOARD", streaming=True, rc_mode=Mode.ALTCTL)  # RC comes on
    assert r.sv.mode == Mode.OFFBOARD and not r.kinds(S.SetMode)
    r.tick(flight_mode="OFFBOARD", streaming=True, rc_mode=Mode.POSCTL)  # moved
    assert r.sv.mode == Mode.POSCTL


def test_mode_switch_by_rc_channel_on_change_only():
    r = Run().engaged(Mode.OFFBOARD)
    r.tick(flight_mode="OFFBOARD", streaming=True, rc_mode=Mode.OFFBOARD)
    assert r.sv.mode == Mode.OFFBOARD
    r.tick(flight_mode="OFFBOARD", streaming=True, rc_mode=Mode.ALTCTL)
    assert r.sv.mode == Mode.ALTCTL and r.kinds(S.SetMode)
    r.ev(S.EngageRequest(Mode.POSCTL))  # a command overrides; a switch that did not move does not undo it
    r.tick(flight_mode="OFFBOARD", streaming=True, rc_mode=Mode.ALTCTL)
    assert r.sv.mode == Mode.POSCTL


def test_arming_edge_resets_controller_in_any_state():
    r = Run()
    r.tick(armed=False)
    r.tick(armed=True)
    assert any(a.reason == "arming_edge" for a in r.kinds(S.ResetController))
    r.tick(armed=True)
    assert not r.kinds(S.ResetController)


def test_disconnect_while_engaged_is_a_failsafe():
    r = Run().engaged()
    r.ev(S.Tick(good(connected=False, link_age_s=3.0)))
    assert r.sv.state == S.State.DISCONNECTED and r.sv.last_failsafe.reason == "link_lost"
    r.tick(flight_mode="HOLD")
    assert r.sv.state == S.State.STANDBY


def test_failsafe_disarmed_goes_standby_keeping_last_failsafe():
    r = _trigger({"battery_pct": 5.0})
    r.tick(dt=1.0, flight_mode="LAND")
    r.tick(dt=10.0, flight_mode="LAND", armed=False)
    assert r.sv.state == S.State.STANDBY and r.sv.last_failsafe.reason == "battery_low"


def test_controller_fault_is_a_failsafe():
    r = Run().engaged()
    r.ev(S.ControllerFault("controller_exception", "ZeroDivisionError"))
    assert r.sv.state == S.State.FAILSAFE and r.sv.last_failsafe.reason == "controller_exception"


def test_as_dict_is_plain():
    r = _trigger({"pos_age_s": 1.0})
    d = r.sv.as_dict()
    assert d["state"] == "failsafe" and d["last_failsafe"]["reason"] == "position_stale"
    assert math.isclose(d["last_failsafe"]["value"], 1.0)
