"""daemon/px4sitl/relay.py without PX4: two plain UDP peers stand for PX4 and the daemon."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from daemon.px4sitl.relay import Relay, msg_id, split_frames


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


@pytest.fixture
def link():
    px4 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)      # PX4's 14580+N
    px4.bind(("127.0.0.1", 0))
    px4.settimeout(1.0)
    relay_port = _free_port()                                  # stands for 14540+N
    relay = Relay(relay_port, px4.getsockname()[1]).start()
    daemon = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)   # the daemon's udpin port
    daemon.bind(relay.daemon_addr)
    daemon.settimeout(1.0)
    yield px4, relay, daemon, ("127.0.0.1", relay_port)
    relay.close()
    px4.close()
    daemon.close()


def _frame(mav: mavlink.MAVLink, kind: str) -> bytes:
    if kind == "heartbeat":
        return mav.heartbeat_encode(2, 12, 0, 0, 0).pack(mav)
    if kind == "odometry":
        return mav.odometry_encode(1, 1, 0, 0.0, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [float("nan")] * 21,
                                   [float("nan")] * 21).pack(mav)
    return mav.timesync_encode(0, 1).pack(mav)


def _recv_all(sock: socket.socket, quiet_s: float = 0.3) -> list[bytes]:
    out = []
    sock.settimeout(quiet_s)
    while True:
        try:
            out.append(sock.recv(65536))
        except socket.timeout:
            return out


def test_split_frames_reads_v2_headers_of_a_packed_datagram() -> None:
    mav = mavlink.MAVLink(None, srcSystem=1)
    data = _frame(mav, "heartbeat") + _frame(mav, "odometry") + _frame(mav, "timesync")
    ids = [m for m, _ in split_frames(data)]
    assert ids == [0, msg_id("ODOMETRY"), msg_id("TIMESYNC")]
    assert b"".join(f for _, f in split_frames(data)) == data


def test_forwards_both_ways_unchanged(link) -> None:
    px4, relay, daemon, relay_addr = link
    px4.sendto(b"\xfd telemetry", relay_addr)
    data, addr = daemon.recvfrom(65536)
    assert data == b"\xfd telemetry"
    daemon.sendto(b"\xfd setpoint", addr)   # the daemon answers whoever sent to it: the relay
    data, paddr = px4.recvfrom(65536)
    assert data == b"\xfd setpoint" and paddr == relay_addr  # PX4 sees its usual peer port


def test_only_each_sides_peer_is_forwarded(link) -> None:
    """A stranger on either side (a stale sender still streaming to a reused port) is not
    passed on: not to the daemon as telemetry, not to PX4 as a command."""
    px4, relay, daemon, relay_addr = link
    px4.sendto(b"\xfd telemetry", relay_addr)
    _, inner = daemon.recvfrom(65536)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    try:
        stranger.sendto(b"\xfd not yours", relay_addr)
        stranger.sendto(b"\xfd not a command", inner)
        assert _recv_all(daemon) == [] and _recv_all(px4) == []
        assert relay.stats["down"].foreign == 1 and relay.stats["up"].foreign == 1
        daemon.sendto(b"\xfd setpoint", inner)
        assert _recv_all(px4) == [b"\xfd setpoint"]
    finally:
        stranger.close()
    # the daemon's port is below the kernel's ephemeral range: no client socket is given it
    lo = int(open("/proc/sys/net/ipv4/ip_local_port_range").read().split()[0])
    assert relay.daemon_addr[1] < lo


def test_blackhole_and_drop_only_given_msg_ids(link) -> None:
    px4, relay, daemon, relay_addr = link
    mav = mavlink.MAVLink(None, srcSystem=1)
    relay.set_fault("down", drop_pct=100, msg_ids=["ODOMETRY"])
    for _ in range(5):
        px4.sendto(_frame(mav, "heartbeat") + _frame(mav, "odometry"), relay_addr)
    got = _recv_all(daemon)
    assert len(got) == 5
    assert all([m for m, _ in split_frames(g)] == [0] for g in got)  # heartbeat through, odometry gone
    assert relay.stats["down"].dropped == 5
    relay.set_fault("both", blackhole=True)
    px4.sendto(b"\xfd x", relay_addr)
    assert _recv_all(daemon) == []
    relay.clear()
    px4.sendto(b"\xfd y", relay_addr)
    assert _recv_all(daemon) == [b"\xfd y"]


def test_delay_duplicate_reorder(link) -> None:
    px4, relay, daemon, relay_addr = link
    relay.set_fault("down", delay_s=0.2)
    t0 = time.monotonic()
    px4.sendto(b"late", relay_addr)
    daemon.settimeout(2.0)
    assert daemon.recv(100) == b"late"
    assert time.monotonic() - t0 >= 0.19
    relay.set_fault("down", dup_pct=100)
    px4.sendto(b"twice", relay_addr)
    assert _recv_all(daemon) == [b"twice", b"twice"]
    relay.set_fault("down", reorder_pct=100)
    for k in range(4):
        px4.sendto(bytes([k]), relay_addr)
        time.sleep(0.02)
    assert _recv_all(daemon) == [b"\x01", b"\x00", b"\x03", b"\x02"]


def test_drop_1_in_loses_every_nth_frame_of_each_message_id(link) -> None:
    """drop_1_in=5: 20 % of each message id, never two in a row (PX4's 1 Hz HEARTBEAT keeps a
    gap of at most 2 s), counted per id even when frames share a datagram."""
    px4, relay, daemon, relay_addr = link
    mav = mavlink.MAVLink(None, srcSystem=1)
    relay.set_fault("down", drop_1_in=5)
    od, hb = msg_id("ODOMETRY"), msg_id("HEARTBEAT")
    for _ in range(2):
        px4.sendto(_frame(mav, "odometry"), relay_addr)
    for _ in range(10):  # heartbeat + odometry packed in one datagram, as PX4 does
        px4.sendto(_frame(mav, "heartbeat") + _frame(mav, "odometry"), relay_addr)
    ids = [[m for m, _ in split_frames(g)] for g in _recv_all(daemon)]
    assert ids == [[od], [od],  # odometry 1-2
                   [hb, od], [hb, od], [hb],  # odometry 5 lost
                   [hb, od], [od],  # heartbeat 5 lost
                   [hb, od], [hb, od], [hb],  # odometry 10 lost
                   [hb, od], [od]]  # heartbeat 10 lost
    assert relay.stats["down"].frames_dropped == 4
    relay.clear()
    px4.sendto(_frame(mav, "heartbeat"), relay_addr)
    assert len(_recv_all(daemon)) == 1


def test_freeze_ids_repeats_the_first_frame_after_the_injection(link) -> None:
    """freeze_ids: an estimate that keeps arriving but never changes (EKF2 frozen), others untouched."""
    px4, relay, daemon, relay_addr = link
    mav = mavlink.MAVLink(None, srcSystem=1)

    def odom(t_us: int) -> bytes:
        return mav.odometry_encode(t_us, 1, 12, 0.0, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [float("nan")] * 21,
                                   [float("nan")] * 21).pack(mav)

    relay.set_fault("down", freeze_ids=["ODOMETRY"])
    sent = [odom(1000 * (i + 1)) + _frame(mav, "heartbeat") for i in range(4)]
    for dg in sent:
        px4.sendto(dg, relay_addr)
    got = _recv_all(daemon)
    assert len(got) == 4
    first_odom = split_frames(sent[0])[0][1]
    for g, dg in zip(got, sent):
        (m1, f1), (m2, f2) = split_frames(g)
        assert (m1, f1) == (msg_id("ODOMETRY"), first_odom)  # the same bytes: the same timestamp
        assert f2 == split_frames(dg)[1][1]  # the heartbeat as sent
    assert relay.stats["down"].frozen == 4
    relay.clear()
    px4.sendto(sent[3], relay_addr)
    assert _recv_all(daemon) == [sent[3]]
