"""The sim as PX4 SITL instance 1 (MAV_SYS_ID 2): it speaks as system 2, ignores what is addressed
to another system, answers PING as PX4 does (addressed to the sender) and TIMESYNC as PX4 does
(garbage target bytes, which MAVSDK drops); the daemon's vehicle boundary measures its round trip
and commands it there. Real PX4 SITL instance N > 0 is the same case (tests/px4)."""

from __future__ import annotations

import asyncio
import math
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from daemon.px4sitl.relay import split_frames
from daemon.sim.testing import start_sim
from daemon.vehicle.link import LinkConfig, Vehicle

SYSID = 2


def _recv(sock: socket.socket, mav: mavlink.MAVLink, want, timeout_s: float = 5.0):
    """(message, raw frame) of the first frame that ``want(msg)`` accepts, else (None, None)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            data, _ = sock.recvfrom(65536)
        except socket.timeout:
            continue
        for _, frame in split_frames(data):
            try:
                msg = mav.decode(bytearray(frame))
            except Exception:  # noqa: BLE001 - a frame pymavlink cannot read is not the one we want
                continue
            if want(msg):
                return msg, frame
    return None, None


@pytest.mark.timeout(90)
def test_sim_as_system_2() -> None:
    with start_sim(params={"MAV_SYS_ID": SYSID}) as sim:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", sim.mavlink_port))
        sock.settimeout(0.2)
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=195)
        mav.robust_parsing = True
        peer = ("127.0.0.1", sim.mavlink_bind_port)
        try:
            hb, _ = _recv(sock, mav, lambda m: m.get_type() == "HEARTBEAT")
            assert hb is not None and hb.get_srcSystem() == SYSID and hb.get_srcComponent() == 1

            def ack_for(target: int):
                sock.sendto(mav.command_long_encode(target, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0).pack(mav), peer)
                ack, _ = _recv(sock, mav, lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_REQUEST_MESSAGE, 1.5)
                return ack

            assert ack_for(1) is None  # for system 1: not this vehicle's, ignored as PX4 does
            ack = ack_for(SYSID)
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED

            sock.sendto(mav.ping_encode(123456, 77, 0, 0).pack(mav), peer)
            pong, _ = _recv(sock, mav, lambda m: m.get_type() == "PING" and m.seq == 77)
            assert pong is not None and pong.get_srcSystem() == SYSID
            assert (pong.time_usec, pong.target_system, pong.target_component) == (123456, 1, 195)

            sock.sendto(mav.timesync_encode(0, 4242).pack(mav), peer)
            ts, frame = _recv(sock, mav, lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 4242)
            assert ts is not None and ts.tc1 > 0
            assert frame[1] == 17 and frame[10 + 16] == 48  # PX4's target_system byte: never set, 48 here
        finally:
            sock.close()

        async def daemon_boundary() -> None:
            v = Vehicle(LinkConfig(url=sim.mavlink_url, system_timeout_s=5.0, command_timeout_s=3.0))
            await v.start()
            try:
                end = time.monotonic() + 20.0
                while time.monotonic() < end and not (v.connected and len(v.rtts) >= 3):
                    await asyncio.sleep(0.05)
                assert v.connected and v._sysid == SYSID
                rtt = v.link_rtt(time.monotonic())
                assert math.isfinite(rtt) and 0.0 < rtt < 0.1  # PINGs answered by system 2
                await v.set_mode("HOLD")  # acked by system 2 (a timeout or refusal raises)
            finally:
                await v.close()

        asyncio.run(daemon_boundary())
