"""Default stream rates on the onboard link compared with PX4 SITL's (mavlink_timing.csv), taken
the way the recording took them: a raw UDP socket on the port the vehicle sends to, which never
speaks, so the vehicle's defaults apply.

Rates are compared in the messages' own time where they carry one (exact for both PX4 and the
sim: PX4's host clock ran 2.5 % slow, its message time did not), otherwise in sim time against
PX4's host rate corrected by that same measured factor. Tolerance: 3 % in message time (the
sim's 4 ms step quantises each interval, not the mean); counted in a sim-time window, one
message (a window holds floor(W r) or one more) plus 2 %."""

from __future__ import annotations

import csv
import os
from pathlib import Path
import socket
import time
from collections import defaultdict

import pytest
from pymavlink.dialects.v20 import common as mavlink

from daemon.sim.testing import start_sim

from tests.px4_data import DATA_DIR  # noqa: E402  (shared/ beside the repository)

DATA = str(DATA_DIR)
COMPARED = ["ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "HIGHRES_IMU", "ODOMETRY",
            "LOCAL_POSITION_NED", "ALTITUDE", "VFR_HUD", "ATTITUDE_TARGET", "GPS_RAW_INT", "SYS_STATUS", "EXTENDED_SYS_STATE",
            "HEARTBEAT", "SYSTEM_TIME", "BATTERY_STATUS", "HOME_POSITION"]
TIME_FIELD = {"time_boot_ms": 1e-3, "time_usec": 1e-6}


def px4_rates() -> dict[str, float]:
    """Nominal rates per message from the ground phase of mavlink_timing.csv."""
    host: dict[str, list[float]] = defaultdict(list)
    msg_t: dict[str, list[float]] = defaultdict(list)
    with open(os.path.join(DATA, "mavlink_timing.csv"), newline="") as f:
        for row in csv.DictReader(f):
            if row["phase"] != "ground":
                continue
            host[row["msg"]].append(float(row["t_host_s"]))
            if row["time_field"] in ("time_boot_ms",) or (row["time_field"] == "time_usec" and row["msg"] != "HOME_POSITION"):
                msg_t[row["msg"]].append(float(row["time_value"]) * TIME_FIELD[row["time_field"]])

    def rate(ts: list[float]) -> float:
        return (len(ts) - 1) / (max(ts) - min(ts))
    clock = rate(msg_t["ATTITUDE"]) / rate(host["ATTITUDE"])  # message time per host time
    return {m: rate(msg_t[m]) if m in msg_t else rate(host[m]) * clock for m in COMPARED}


@pytest.mark.timeout(60)
def test_default_rates_match_px4_sitl() -> None:
    ref = px4_rates()
    with start_sim() as sim:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", sim.mavlink_port))
        sock.settimeout(0.2)
        mav = mavlink.MAVLink(None)
        mav.robust_parsing = True
        stamps: dict[str, list[float]] = defaultdict(list)
        counts: dict[str, int] = defaultdict(int)
        senders = set()
        last: dict[str, object] = {}
        zacc: list[float] = []
        t_start = sim.control.truth()["t_s"]
        window_s = 6.0
        wall_end = time.monotonic() + 40
        t_now = t_start
        while t_now - t_start < window_s and time.monotonic() < wall_end:
            try:
                data, _ = sock.recvfrom(4096)
            except socket.timeout:
                t_now = sim.control.truth()["t_s"]
                continue
            msgs = mav.parse_buffer(data) or []
            assert len(msgs) == 1  # one message per datagram, as PX4
            m = msgs[0]
            name = m.get_type()
            senders.add((m.get_srcSystem(), m.get_srcComponent()))
            counts[name] += 1
            if name in ("HEARTBEAT", "SYS_STATUS", "HIGHRES_IMU"):
                last[name] = m
                if name == "HIGHRES_IMU":
                    zacc.append(m.zacc)
            for field, scale in TIME_FIELD.items():
                if name != "HOME_POSITION" and hasattr(m, field):
                    stamps[name].append(getattr(m, field) * scale)
                    break
            if counts[name] == 1 or sum(counts.values()) % 200 == 0:
                t_now = sim.control.truth()["t_s"]
        t_end = sim.control.truth()["t_s"]
        sock.close()
    sim_window = t_end - t_start
    assert senders == {(1, 1)}
    # contents as PX4 sends them, on the ground in Hold, disarmed
    hb = last["HEARTBEAT"]
    assert (hb.autopilot, hb.type, hb.custom_mode) == (12, 2, 0x03040000)
    assert hb.base_mode & 1 and not hb.base_mode & 128 and hb.system_status == 3  # STANDBY
    ss = last["SYS_STATUS"]
    for bit in (0x1, 0x2, 0x4, 0x20, 0x10000000):  # gyro, accel, mag, GPS, pre-arm checks
        assert ss.onboard_control_sensors_present & bit and ss.onboard_control_sensors_health & bit, hex(bit)
    assert abs(sum(zacc) / len(zacc) + 9.81) < 0.05  # the accelerometer reads -g sitting still
    report = []
    for name in COMPARED:
        want = ref[name]
        if name in stamps and len(stamps[name]) > 2:
            ts = stamps[name]
            got = (len(ts) - 1) / (max(ts) - min(ts))
            report.append((name, want, got, "msg time"))
        else:
            got = counts[name] / sim_window
            report.append((name, want, got, "sim time"))
    for name, want, got, basis in report:
        print(f"{name:22s} PX4 {want:7.2f} Hz  sim {got:7.2f} Hz  ({basis})")
    for name, want, got, basis in report:
        if basis == "msg time":
            assert abs(got - want) / want < 0.03, (name, want, got)
        else:
            # counted in a sim-time window: a periodic stream gives floor(W r) or one more
            assert abs(got - want) * sim_window <= 1.01 + 0.02 * want * sim_window, (name, want, got)
