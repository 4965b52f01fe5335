"""Two autopilots with our system id on the link: the supervisor holds and refuses to engage."""

from __future__ import annotations

from dataclasses import replace

from daemon.service import supervisor as S


def _obs(**kw) -> S.Observation:
    base = dict(connected=True, armed=True, flight_mode="OFFBOARD", pos_ned=(1.0, 2.0, -3.0), pos_valid=True,
                healthy=True, pos_age_s=0.01, att_age_s=0.01, link_age_s=0.3, streaming=True)
    return S.Observation(**{**base, **kw})


def test_a_second_autopilot_with_our_id_is_a_failsafe_hold() -> None:
    sv = replace(S.Supervisor(limits=S.Limits()), state=S.State.ENGAGED)
    assert S.check_failsafes(sv, _obs(), 100.0)[0] is None
    fs, _ = S.check_failsafes(sv, _obs(vehicle_conflict=True), 100.0)
    assert fs is not None and (fs.reason, fs.action) == ("two_autopilots", "hold")


def test_engage_is_refused_while_two_autopilots_answer() -> None:
    sv = S.Supervisor(limits=S.Limits())
    assert S.engage_refusal(sv, _obs(), arm=True, limits=sv.limits) is None
    why = S.engage_refusal(sv, _obs(vehicle_conflict=True), arm=True, limits=sv.limits)
    assert why is not None and "two autopilots" in why and "MAV_SYS_ID" in why
