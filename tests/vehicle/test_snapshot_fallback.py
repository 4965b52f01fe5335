"""The snapshot's LOCAL_POSITION_NED stand-in for a stalled ODOMETRY (no MAVSDK needed)."""

from __future__ import annotations

import numpy as np

from daemon.vehicle import telemetry as tm
from daemon.vehicle.link import LinkConfig, Vehicle


def _odom(t_s: float, x: float, counter: int) -> tm.Odometry:
    return tm.Odometry(t_s=t_s, pos_ned=np.array([x, 0.0, -3.0]), vel_ned=np.zeros(3),
                       q_ned_frd=np.array([1.0, 0.0, 0.0, 0.0]), reset_counter=counter, quality=100)


def test_lpn_standing_in_keeps_odometrys_reset_counter() -> None:
    v = Vehicle(LinkConfig())
    v.odom.put(_odom(10.0, 1.0, 15), t_mono=100.0)
    lpn = tm.decode_local_position_ned({"time_boot_ms": 10700, "x": 1.05, "y": 0.0, "z": -3.0, "vx": 0.0, "vy": 0.0, "vz": 0.0})
    v.lpn.put(lpn, t_mono=100.7)
    snap = v.snapshot(now_mono=100.8)  # ODOMETRY 0.8 s old: LOCAL_POSITION_NED stands in
    assert snap.odom is not None and abs(float(snap.odom.pos_ned[0]) - 1.05) < 1e-9
    # a change of message is not an estimator reset (PX4's counter was 15, LPN has none)
    assert snap.odom.reset_counter == 15
    # fresh ODOMETRY again: its own sample and counter
    v.odom.put(_odom(10.9, 1.1, 15), t_mono=100.9)
    snap = v.snapshot(now_mono=100.95)
    assert snap.odom.reset_counter == 15 and abs(float(snap.odom.pos_ned[0]) - 1.1) < 1e-9
