"""The outcome judge (daemon/service/outcome.py) and the ground-station budget (notice.py), with a
fake clock; and the supervisor's parts of issue 15: PX4's readiness refuses an arming engage up
front in PX4's words, engage failures are kept, and every engage, release and failsafe gives a
ground-station notice."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from daemon.control.types import Mode
from daemon.service import notice as N
from daemon.service import outcome as O
from daemon.service import supervisor as S

BASE = O.View(state="engaging", mode="AUTO", connected=True, armed=False, flight_mode="HOLD", pos_d=0.0,
              source_owner=1, auto_done=False, commanding=True, fallback_pending=False, src_kind="takeoff")


def tracked(cmd: str, **kw) -> O.Tracked:
    return O.Tracked(1, cmd, 10.0, start_d=kw.pop("start_d", 0.0), target=kw.pop("target", "3.0 m"), **kw)


def test_takeoff_pending_while_engaging_then_succeeds_once_engaged_and_climbing():
    tr = tracked("takeoff")
    tr = O.judge(tr, BASE, 10.5)
    assert tr.outcome == O.PENDING and tr.progress == "engaging: arming"
    eng = replace(BASE, state="engaged", armed=True, flight_mode="OFFBOARD")
    tr = O.judge(tr, replace(eng, pos_d=-0.3), 12.0)  # engaged, 0.3 m up: not yet "climbing"
    assert tr.outcome == O.PENDING and tr.progress.startswith("climbing 0.3 m of 3.0 m")
    tr = O.judge(tr, replace(eng, pos_d=-0.6), 12.5)
    assert tr.outcome == O.SUCCEEDED and tr.reason.startswith("engaged and climbing (0.6 m up")
    assert tr.as_dict(99.0)["elapsed_s"] == 2.5  # decided at 12.5, kept
    assert O.judge(tr, replace(eng, state="failsafe"), 13.0) is tr  # decided once and for all


def test_takeoff_fails_with_the_engage_failure_reason():
    tr = O.judge(tracked("takeoff"), BASE, 10.2)
    v = replace(BASE, state="standby", engage_failure_t_s=11.0, engage_failure="arm refused by PX4: Arming denied (COMMAND_DENIED)")
    tr = O.judge(tr, v, 11.0)
    assert (tr.outcome, tr.reason) == (O.FAILED, "arm refused by PX4: Arming denied (COMMAND_DENIED)")
    # an older engage failure is not this command's
    tr2 = O.judge(tracked("engage"), replace(v, state="engaging", engage_failure_t_s=5.0), 11.0)
    assert tr2.outcome == O.PENDING


def test_goto_arrives_fails_on_failsafe_or_when_superseded():
    eng = replace(BASE, state="engaged", armed=True, flight_mode="OFFBOARD", src_kind="goto")
    tr = tracked("goto", target="(5, 0, -3)")
    assert O.judge(tr, eng, 11.0).progress == "flying to (5, 0, -3)"
    assert O.judge(tr, replace(eng, auto_done=True), 11.0).reason == "arrived at (5, 0, -3)"
    fs = O.judge(tr, replace(eng, state="failsafe", commanding=False, failsafe_t_s=10.5, failsafe="position stale -> Hold"), 11.0)
    assert (fs.outcome, fs.reason) == (O.FAILED, "failsafe: position stale -> Hold")
    sup = O.judge(tr, replace(eng, source_owner=2, src_kind="land"), 11.0)
    assert (sup.outcome, sup.reason) == (O.FAILED, "superseded by command 2 (land)")
    # done flags of another command's task do not count
    assert O.judge(tr, replace(eng, source_owner=2, auto_done=True), 11.0).outcome == O.FAILED
    off = O.judge(tr, replace(eng, state="released", commanding=False, released_by="pilot (POSCTL: mode switch or stick override)"), 11.0)
    assert off.reason.startswith("released by pilot")
    assert O.judge(tr, replace(eng, connected=False), 11.0).reason == "vehicle disconnected"


def test_land_succeeds_only_when_disarmed_and_a_px4_land_must_show_land():
    eng = replace(BASE, state="engaged", armed=True, flight_mode="OFFBOARD", src_kind="land")
    tr = tracked("land")
    assert O.judge(tr, replace(eng, pos_d=-1.2), 12.0).progress == "descending, 1.2 m above the origin"
    # disarming releases the supervisor: still a success
    done = O.judge(tr, replace(eng, state="released", armed=False, commanding=False, released_by="disarm"), 20.0)
    assert (done.outcome, done.reason) == (O.SUCCEEDED, "landed and disarmed")
    px4 = tracked("land", via_px4=True)
    idle = replace(BASE, state="standby", commanding=False, armed=True, flight_mode="HOLD", source_owner=None)
    assert O.judge(px4, idle, 10.0 + O.PX4_LAND_GRACE_S - 0.1).outcome == O.PENDING
    assert O.judge(px4, replace(idle, flight_mode="LAND"), 30.0).progress == "PX4 landing (LAND)"
    late = O.judge(px4, idle, 10.0 + O.PX4_LAND_GRACE_S + 0.1)
    assert (late.outcome, late.reason) == (O.FAILED, "PX4 is not landing (flight mode HOLD)")


def test_release_succeeds_when_px4_shows_hold():
    v = replace(BASE, state="released", armed=True, commanding=False, fallback_pending=True, flight_mode="OFFBOARD")
    tr = tracked("release")
    assert O.judge(tr, v, 10.5).outcome == O.PENDING
    assert O.judge(tr, replace(v, fallback_pending=False, flight_mode="HOLD"), 11.0).reason == "released: PX4 in Hold"


def test_book_keeps_the_last_ones_and_reports_decisions():
    b = O.Book()
    for i in range(1, O.KEEP + 5):
        b = b.add(O.Tracked(i, "engage", float(i)))
    assert len(b.items) == O.KEEP and b.get(1) is None and b.get(O.KEEP + 4) is not None
    assert b.next_id == O.KEEP + 5
    b2, decided = b.judge_all(replace(BASE, state="engaged"), 100.0)
    assert len(decided) == O.KEEP and all(t.outcome == O.SUCCEEDED for t in b2.items)
    assert b2.judge_all(BASE, 101.0)[1] == ()


def test_notice_budget_bursts_then_rate_limits_and_drops_repeats():
    b = N.Budget()
    sent = []
    for i in range(8):
        b, ok = N.admit(b, f"text {i}", 0.0)
        sent.append(ok)
    assert sent == [True] * N.BURST + [False] * (8 - N.BURST) and b.dropped == 8 - N.BURST
    b, ok = N.admit(b, "later", 1.0 / N.RATE_PER_S)  # one token back
    assert ok
    b, ok = N.admit(b, "later", 1.0 + N.REPEAT_S / 2)
    assert not ok  # the same text again within REPEAT_S
    b, ok = N.admit(b, "later", 1.0 + N.REPEAT_S)
    assert ok
    assert N.line("position stale -> Hold") == "offboardd: position stale -> Hold"


# ---- supervisor ------------------------------------------------------------------------------

OBS = S.Observation(connected=True, armed=False, flight_mode="HOLD", pos_ned=(0.0, 0.0, 0.0), pos_valid=True, healthy=True,
                    pos_age_s=0.01, att_age_s=0.01, link_age_s=0.2, heartbeat_t_s=0.0)


def standby(obs: S.Observation = OBS) -> S.Supervisor:
    return S.step(S.Supervisor(), S.Tick(obs), 0.0).sv


def test_takeoff_refused_in_px4s_words_when_px4_is_not_ready_to_arm():
    obs = replace(OBS, armable=False, arm_problems=("Navigation error: No valid position estimate", "No connection to the ground control station"))
    st = S.step(standby(obs), S.EngageRequest(Mode.AUTO, arm=True), 1.0)
    assert st.error == "PX4 is not ready to arm: Navigation error: No valid position estimate; No connection to the ground control station"
    assert st.sv.state == S.State.STANDBY and not any(isinstance(a, S.Arm) for a in st.actions)
    st = S.step(standby(replace(OBS, armable=False)), S.EngageRequest(Mode.AUTO, arm=True), 1.0)
    assert st.error == "PX4 is not ready to arm: its pre-arm checks fail (SYS_STATUS)"
    st = S.step(standby(replace(OBS, home_ok=False)), S.EngageRequest(Mode.AUTO, arm=True), 1.0)
    assert st.error == "PX4 is not ready to arm: no home position yet"
    # right after connecting PX4 may not have reported its health yet (SYS_STATUS at 1 Hz in
    # standby): that is no refusal of PX4's, and the words say so
    st = S.step(standby(replace(OBS, armable=False, health_reported=False)), S.EngageRequest(Mode.AUTO, arm=True), 1.0)
    assert st.error.startswith("PX4's health has not been reported yet (no SYS_STATUS since the daemon connected")
    assert "pre-arm" not in st.error and S.PX4_NOT_READY not in st.error and st.sv.state == S.State.STANDBY
    assert not any(isinstance(a, S.Arm) for a in st.actions)
    # PX4's own words, when it has said something (events), come first
    st = S.step(standby(replace(OBS, armable=False, health_reported=False, arm_problems=("Preflight Fail: ekf",))), S.EngageRequest(Mode.AUTO, arm=True), 1.0)
    assert st.error == "PX4 is not ready to arm: Preflight Fail: ekf"
    # armed already (taking over a flying vehicle): PX4's arming readiness is not asked
    armed = replace(OBS, armed=True, flight_mode="POSCTL", armable=False)
    assert S.step(standby(armed), S.EngageRequest(Mode.POSCTL), 1.0).error is None


def _notices(st: S.Step) -> list[tuple[str, str]]:
    return [(a.severity, a.text) for a in st.actions if isinstance(a, S.Notify)]


def test_engage_failure_is_kept_with_reason_and_time_and_told_to_the_ground_station():
    st = S.step(standby(), S.EngageRequest(Mode.AUTO, arm=True), 1.0)
    assert st.sv.state == S.State.ENGAGING
    st = S.step(st.sv, S.ArmResult(False, "Arming denied: Resolve system health failures first (COMMAND_DENIED)"), 1.4)
    assert st.sv.state == S.State.STANDBY
    f = st.sv.last_engage_failure
    assert f == S.Failure("arm refused by PX4: Arming denied: Resolve system health failures first (COMMAND_DENIED)", 1.4)
    assert st.sv.as_dict()["last_engage_failure"] == {"reason": f.reason, "t_s": 1.4}
    assert _notices(st) == [("warning", "engage failed: arm refused")]
    # OFFBOARD refused, and the timeout: the same record
    armed = standby(replace(OBS, armed=True))
    st = S.step(armed, S.EngageRequest(Mode.OFFBOARD), 2.0)
    st = S.step(st.sv, S.OffboardStarted(False, "COMMAND_DENIED"), 2.5)
    assert st.sv.last_engage_failure.reason == "OFFBOARD refused by PX4: COMMAND_DENIED"
    st = S.step(armed, S.EngageRequest(Mode.OFFBOARD), 2.0)
    st = S.step(st.sv, S.OffboardStarted(True), 2.1)
    st = S.step(st.sv, S.Tick(replace(OBS, armed=True, heartbeat_t_s=5.0)), 2.0 + S.Limits().engage_timeout_s + 0.1)
    assert st.sv.last_engage_failure.reason == "OFFBOARD not confirmed within 3 s (flight mode HOLD)"


def test_engage_release_and_failsafe_notices():
    armed = replace(OBS, armed=True)
    st = S.step(standby(armed), S.EngageRequest(Mode.OFFBOARD), 1.0)
    st = S.step(st.sv, S.OffboardStarted(True), 1.1)
    st = S.step(st.sv, S.Tick(replace(armed, flight_mode="OFFBOARD", heartbeat_t_s=1.5)), 1.5)
    assert st.sv.state == S.State.ENGAGED and _notices(st) == [("info", "engaged OFFBOARD")]
    rel = S.step(st.sv, S.ReleaseRequest(), 2.0)
    assert _notices(rel) == [("info", "released -> Hold")]
    fs = S.step(st.sv, S.Tick(replace(armed, flight_mode="OFFBOARD", pos_age_s=0.5, heartbeat_t_s=1.5)), 2.0)
    assert fs.sv.state == S.State.FAILSAFE and _notices(fs) == [("critical", "position stale -> Hold")]
    inv = S.step(st.sv, S.Tick(replace(armed, flight_mode="OFFBOARD", pos_valid=False, heartbeat_t_s=1.5)), 2.0)
    assert _notices(inv) == [("critical", "estimate invalid -> Land")]
    took = S.step(st.sv, S.Tick(replace(armed, flight_mode="POSCTL", heartbeat_t_s=1.5)), 2.0)
    assert _notices(took) == [("notice", "released: POSCTL took over")]
    assert not math.isnan(fs.sv.last_failsafe.t_s)


def test_ground_contact_needs_a_commanded_descent_that_does_not_happen_for_px4s_trigger_time():
    from daemon.control.land_detector import GROUND_CONTACT_TRIGGER_S, GroundContactState, ground_contact_step

    def run(vel_sp_down: float, vel: tuple[float, float, float], seconds: float, s=GroundContactState()):
        for _ in range(int(round(seconds / 0.02))):
            s = ground_contact_step(s, vel_sp_down, vel, 0.02, 0.7, 0.25, 1.5)
        return s

    assert GROUND_CONTACT_TRIGGER_S == pytest.approx(1.05)  # PX4: 350 ms x hysteresis factor 3
    assert not run(0.7, (0.0, 0.0, 0.1), 1.0).contact  # still, commanded down: not yet
    on = run(0.7, (0.0, 0.0, 0.1), 1.1)
    assert on.contact
    assert run(0.0, (0.0, 0.0, 0.5), 1.0, on).contact  # latched
    assert not run(0.7, (0.0, 0.0, 0.6), 2.0).contact  # descending: in the air
    assert not run(0.5, (0.0, 0.0, 0.0), 2.0).contact  # not commanded down at 90 % of land speed (hover)
    assert not run(0.7, (2.0, 0.0, 0.0), 2.0).contact  # sliding sideways
    assert not run(0.7, (math.nan, 0.0, 0.0), 2.0).contact
    # a pause in the conditions starts the count again
    s = run(0.7, (0.0, 0.0, 0.0), 1.0)
    s = run(0.7, (0.0, 0.0, 0.6), 0.02, s)
    assert not run(0.7, (0.0, 0.0, 0.0), 1.0, s).contact


def test_health_reported_only_once_a_sys_status_set_its_flags():
    from types import SimpleNamespace

    from daemon.vehicle.telemetry import health_reported

    flags = ("is_gyrometer_calibration_ok", "is_accelerometer_calibration_ok", "is_magnetometer_calibration_ok",
             "is_local_position_ok", "is_global_position_ok", "is_home_position_ok", "is_armable")

    def health(**on: bool) -> SimpleNamespace:
        return SimpleNamespace(**{f: on.get(f, False) for f in flags})

    assert not health_reported(None)  # no HEARTBEAT yet
    assert not health_reported(health())  # MAVSDK's Health on a HEARTBEAT before any SYS_STATUS
    assert not health_reported(health(is_home_position_ok=True))  # HOME_POSITION is not SYS_STATUS
    assert health_reported(health(is_gyrometer_calibration_ok=True, is_accelerometer_calibration_ok=True))  # sensors, pre-arm failing
    assert health_reported(health(is_armable=True))
