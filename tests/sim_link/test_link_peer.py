"""Who a simulated link talks to. Like PX4, a link with its default ports takes the first local
peer that speaks as its partner, for good; with a port given (the test harness's way) it hears
only that port. A CI run showed why: a stale sender (PX4 streaming its ground-station link to a
closed test socket's port) reached a new simulator bound on the reused ephemeral port, the
simulator switched its stream to PX4, and PX4 forwarded it to a test's daemon as a second vehicle."""

from __future__ import annotations

import random
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from daemon.sim import link as ml
from daemon.sim.testing import SimClient, start_sim


def _heartbeat(sysid: int) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
    return mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav)


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    return s


def _pump(lk: ml.MavlinkLink, seconds: float) -> list:
    got: list = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        got += lk.receive()
        time.sleep(0.01)
    return got


def _heard(s: socket.socket, seconds: float = 0.5) -> int:
    n = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            s.recvfrom(65536)
            n += 1
        except socket.timeout:
            pass
    return n


def test_default_link_takes_the_first_peer_that_speaks_for_good() -> None:
    """PX4's rule (mavlink_receiver.cpp, "partner IP"): the first local sender is the partner;
    a later sender is heard (its messages are handled) but not answered."""
    first, second = _udp(), _udp()
    target = _udp()  # the configured remote, like PX4's -o 14540
    lk = ml.MavlinkLink("onboard", ("127.0.0.1", 0), target.getsockname(), {}, random.Random(0))
    try:
        peer = ("127.0.0.1", lk.bound[1])
        first.sendto(_heartbeat(200), peer)
        assert [m.get_type() for m in _pump(lk, 0.2)] == ["HEARTBEAT"]
        assert lk.target == first.getsockname()
        second.sendto(_heartbeat(201), peer)
        assert [m.get_srcSystem() for m in _pump(lk, 0.2)] == [201]  # handled...
        assert lk.target == first.getsockname()  # ...but the partner stays the first
        lk._emit(_heartbeat(1))
        assert _heard(first) == 1 and _heard(second, 0.3) == 0 and _heard(target, 0.3) == 0
    finally:
        lk.close()
        for s in (first, second, target):
            s.close()


def test_link_with_a_given_port_hears_only_that_port() -> None:
    target, stranger = _udp(), _udp()
    lk = ml.MavlinkLink("onboard", ("127.0.0.1", 0), target.getsockname(), {}, random.Random(0), fixed_peer=True)
    try:
        peer = ("127.0.0.1", lk.bound[1])
        stranger.sendto(_heartbeat(200), peer)
        assert _pump(lk, 0.2) == [] and lk.stats.foreign_in == 1
        assert lk.target == target.getsockname()
        target.sendto(_heartbeat(201), peer)
        assert [m.get_srcSystem() for m in _pump(lk, 0.2)] == [201]
        lk._emit(_heartbeat(1))
        assert _heard(target) == 1 and _heard(stranger, 0.3) == 0
    finally:
        lk.close()
        target.close()
        stranger.close()


@pytest.mark.timeout(60)
def test_started_sim_ignores_a_stranger_on_its_port_and_keeps_streaming_to_its_daemon() -> None:
    """The whole simulator as the harness starts it: a stranger's datagrams (a stale sender on a
    reused port) neither redirect its stream nor reach its vehicle."""
    with start_sim() as sim:
        daemon_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        daemon_side.bind(("127.0.0.1", sim.mavlink_port))
        daemon_side.settimeout(0.2)
        stranger = _udp()
        try:
            assert _heard(daemon_side) > 0
            for _ in range(5):
                stranger.sendto(_heartbeat(1), ("127.0.0.1", sim.mavlink_bind_port))
            time.sleep(0.3)
            onboard = SimClient(sim.control_port).status()["links"]["onboard"]
            assert onboard["foreign_in"] >= 5 and onboard["target"] == ["127.0.0.1", sim.mavlink_port]
            assert _heard(daemon_side) > 0 and _heard(stranger, 0.5) == 0
        finally:
            daemon_side.close()
            stranger.close()
