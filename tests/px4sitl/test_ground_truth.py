"""daemon.px4sitl.ground_truth: PX4's map projection, PX4's mode encoding, the SIH link reader.

Driven with datagrams we encode ourselves (pymavlink), so no PX4 is needed here."""

from __future__ import annotations

import math
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink

from daemon.px4sitl.ground_truth import EARTH_RADIUS_M, GeoRef, GroundTruth, px4_mode_name
from daemon.sim.testing import free_udp_port

REF = GeoRef(47.397742, 8.545594, 488.0)  # PX4's default SITL home


def test_projection_of_the_reference_is_the_origin() -> None:
    assert REF.project(REF.lat_deg, REF.lon_deg, REF.alt_m) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def test_projection_north_east_down_metres() -> None:
    d = 1e-4  # degrees: ~11.1 m on a sphere of PX4's radius
    n, e, dn = REF.project(REF.lat_deg + d, REF.lon_deg, REF.alt_m + 5.0)
    assert n == pytest.approx(math.radians(d) * EARTH_RADIUS_M, rel=1e-6)
    assert e == pytest.approx(0.0, abs=1e-6)
    assert dn == pytest.approx(-5.0)
    n, e, _ = REF.project(REF.lat_deg, REF.lon_deg + d, REF.alt_m)
    assert e == pytest.approx(math.radians(d) * EARTH_RADIUS_M * math.cos(math.radians(REF.lat_deg)), rel=1e-6)
    assert abs(n) < 1e-3  # the azimuthal projection bends a parallel only slightly over 11 m
    # azimuthal equidistant: the distance from the reference is the great-circle distance (to the
    # ~1e-5 that acos near 1 leaves over 13 m, in PX4's double arithmetic as in ours)
    n, e, _ = REF.project(REF.lat_deg + d, REF.lon_deg + d, REF.alt_m)
    lat1, lat2 = math.radians(REF.lat_deg), math.radians(REF.lat_deg + d)
    c = math.acos(math.sin(lat1) * math.sin(lat2) + math.cos(lat1) * math.cos(lat2) * math.cos(math.radians(d)))
    assert math.hypot(n, e) == pytest.approx(c * EARTH_RADIUS_M, rel=1e-4)


@pytest.mark.parametrize("custom_mode, name", [
    (0x03040000, "AUTO_LOITER"), (0x06040000, "AUTO_LAND"), (0x02040000, "AUTO_TAKEOFF"),
    (0x00060000, "OFFBOARD"), (0x00030000, "POSCTL"), (0x00020000, "ALTCTL"), (0x00010000, "MANUAL"),
])
def test_px4_mode_names(custom_mode: int, name: str) -> None:
    assert px4_mode_name(custom_mode) == name


def test_reader_stamps_truth_with_px4_sim_time_and_reports_px4_mode() -> None:
    port = free_udp_port()
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with GroundTruth(port) as gt:
        def send(msg: mavlink.MAVLink_message) -> None:
            tx.sendto(msg.pack(enc), ("127.0.0.1", port))

        send(mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 0x00060000, 4, 3))
        send(mavlink.MAVLink_hil_actuator_controls_message(12_345_000, [0.0] * 16, 0, 0))
        lat = int(REF.lat_deg * 1e7)
        lon = int(REF.lon_deg * 1e7)
        send(mavlink.MAVLink_hil_state_quaternion_message(
            0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.1, lat, lon, int(REF.alt_m * 1000), 100, -50, 20, 0, 0, 0, 0, 0))
        first = gt.truth(timeout_s=10.0)
        assert first.pos_ned == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)  # the first sample is the reference
        assert first.t_s == pytest.approx(12.345, abs=0.011)             # PX4's clock, not the host's
        assert first.vel_ned == pytest.approx((1.0, -0.5, 0.2))
        assert first.mode == "OFFBOARD" and first.armed
        # 2 m up and ~11 m north of the reference
        with gt.record() as samples:
            send(mavlink.MAVLink_hil_state_quaternion_message(
                0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, lat + 1000, lon, int(REF.alt_m * 1000) + 2000,
                0, 0, 0, 0, 0, 0, 0, 0))
            tr = gt.wait_for(lambda t: t.pos_ned[2] < -1.0, sim_timeout_s=5.0, what="second sample")
        assert tr.pos_ned[0] == pytest.approx(math.radians(1e-4) * EARTH_RADIUS_M, rel=1e-3)
        assert tr.pos_ned[2] == pytest.approx(-2.0, abs=1e-3)
        assert [s.pos_ned[2] for s in samples] == pytest.approx([-2.0], abs=1e-3)
    tx.close()
