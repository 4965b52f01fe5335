"""A takeoff (or engage) with the battery already below the daemon's own land threshold must be
refused up front, not armed and then failsafed into a Land on the ground (seen in the 30-minute
soak after the sim's battery ran down to 14 % with battery_land_pct 15).

Judged on the supervisor's pure decision (the sim offers no way to set a battery level other
than empty, where PX4 itself refuses to arm)."""

from __future__ import annotations

from daemon.service import supervisor as S


def _obs(battery_pct: float, armed: bool) -> S.Observation:
    return S.Observation(connected=True, armed=armed, flight_mode="HOLD", pos_ned=(0.0, 0.0, -2.0 if armed else 0.0),
                         pos_valid=True, healthy=True, pos_age_s=0.02, att_age_s=0.02, link_age_s=0.3, battery_pct=battery_pct)


def test_engage_refused_below_battery_land_threshold():
    limits = S.Limits(battery_land_pct=15.0)
    sv = S.Supervisor(limits=limits)
    for armed in (False, True):  # takeoff from the ground, engage in the air
        why = S.engage_refusal(sv, _obs(14.0, armed), arm=True, limits=limits)
        assert why is not None and "battery" in why, (armed, why)
        assert S.engage_refusal(sv, _obs(60.0, armed), arm=True, limits=limits) is None, armed
