"""A frozen position stream (the same message repeated, vehicle timestamp not advancing) is
stale although messages keep arriving: the position_stale failsafe fires on it."""

from __future__ import annotations

import json
import math
import types
from dataclasses import replace

from daemon.service import supervisor as S
from daemon.vehicle import telemetry as tm
from daemon.vehicle.link import LinkConfig, Vehicle


def _odometry(t_s: float, n: float = 1.0) -> types.SimpleNamespace:
    f = {"time_usec": int(t_s * 1e6), "frame_id": 1, "child_frame_id": 1, "x": n, "y": 2.0, "z": -3.0,
         "q": [1.0, 0.0, 0.0, 0.0], "vx": 0.0, "vy": 0.0, "vz": 0.0, "reset_counter": 0, "quality": 0}
    return types.SimpleNamespace(fields_json=json.dumps(f), system_id=1, component_id=1, message_name="ODOMETRY")


def _lpn(t_s: float) -> types.SimpleNamespace:
    f = {"time_boot_ms": int(t_s * 1e3), "x": 1.0, "y": 2.0, "z": -3.0, "vx": 0.0, "vy": 0.0, "vz": 0.0}
    return types.SimpleNamespace(fields_json=json.dumps(f), system_id=1, component_id=1, message_name="LOCAL_POSITION_NED")


def _obs(pos_age_s: float) -> S.Observation:
    return S.Observation(connected=True, armed=True, flight_mode="OFFBOARD", pos_ned=(1.0, 2.0, -3.0), pos_valid=True,
                         healthy=True, pos_age_s=pos_age_s, att_age_s=0.01, link_age_s=0.3, streaming=True)


def test_repeated_vehicle_timestamp_does_not_refresh_the_sample():
    v = Vehicle(LinkConfig(url="udpin://127.0.0.1:9"))
    for i in range(5):
        v._on_odometry(_odometry(10.0 + 0.02 * i), None)
    last, t_last = v.odom.get()
    assert last is not None and math.isclose(last.t_s, 10.08)
    for _ in range(50):  # the link replays its last message, timestamp included
        v._on_odometry(_odometry(10.08), None)
    assert v.odom.get() == (last, t_last)  # the arrival time is that of the last new estimate
    assert v.position_repeats == 50
    snap = v.snapshot(now_mono=t_last + 1.0)
    assert snap.odom_age_s >= 1.0 - 1e-9 and snap.odom is last

    # the supervisor sees that age: position_stale, measured since the vehicle time last advanced
    sv = S.Supervisor(limits=S.Limits(position_stale_s=0.3))
    sv = replace(sv, state=S.State.ENGAGED)
    fs, _ = S.check_failsafes(sv, _obs(snap.odom_age_s), 100.0)
    assert fs is not None and fs.reason == "position_stale" and fs.value >= 1.0 - 1e-9, fs

    # the stream recovers: a new timestamp is taken; so is one going backwards (a reboot)
    v._on_odometry(_odometry(10.10), None)
    assert v.odom.get()[0].t_s == 10.10 and v.odom.get()[1] > t_last
    v._on_odometry(_odometry(0.5), None)
    assert v.odom.get()[0].t_s == 0.5
    v._on_odometry(_odometry(0.5, n=9.0), None)  # same time, other content: still not new
    assert v.odom.get()[0].pos_ned[0] == 1.0


def test_local_position_ned_repeats_are_not_fresh_either():
    v = Vehicle(LinkConfig(url="udpin://127.0.0.1:9"))
    v._on_lpn(_lpn(5.0), None)
    first = v.lpn.get()
    v._on_lpn(_lpn(5.0), None)
    assert v.lpn.get() == first
    v._on_lpn(_lpn(5.02), None)
    assert math.isclose(v.lpn.get()[0].t_s, 5.02)


def test_put_estimate_takes_a_sample_without_vehicle_time():
    latest: tm.Latest[tm.Odometry] = tm.Latest()
    od = tm.Odometry(t_s=math.nan, pos_ned=[0, 0, 0], vel_ned=[0, 0, 0], q_ned_frd=None, reset_counter=0)
    assert tm.put_estimate(latest, od, 1.0) and tm.put_estimate(latest, od, 2.0)
    assert latest.get()[1] == 2.0
