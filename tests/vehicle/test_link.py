"""The MAVSDK boundary against a scripted MAVLink peer (real mavsdk, UDP loopback)."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time

import numpy as np
import pytest

from daemon.vehicle.link import CommandError, LinkConfig, Vehicle, flight_mode_name
from tests.vehicle.fakepx4 import HOLD, MISSION, OFFBOARD, POSCTL, FakePx4, free_udp_port

pytestmark = pytest.mark.timeout(60)


def test_flight_mode_names():
    assert flight_mode_name(HOLD, 1) == "HOLD"
    assert flight_mode_name(OFFBOARD, 1 | 128) == "OFFBOARD"
    assert flight_mode_name(POSCTL, 1) == "POSCTL"
    assert flight_mode_name(MISSION, 1) == "MISSION"
    assert flight_mode_name(HOLD, 0) == "UNKNOWN"


async def _until(pred, timeout_s: float = 10.0, step_s: float = 0.02) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        await asyncio.sleep(step_s)
    return pred()


def _interval_requests(px4: FakePx4, msg_id: int) -> list[float]:
    return [p[1] for p in px4.commands_named(511) if int(p[0]) == msg_id]


def run(coro):
    return asyncio.run(coro)


@contextlib.asynccontextmanager
async def _started(port: int, **link_kw):
    """A started Vehicle on the fake's port (closed on the way out), once it is connected."""
    v = Vehicle(LinkConfig(url=f"udpin://127.0.0.1:{port}", rate_hz=50.0, system_timeout_s=2.0, command_timeout_s=1.0, **link_kw))
    await v.start()
    try:
        assert await _until(lambda: v.connected)
        yield v
    finally:
        await v.close()


def test_connect_telemetry_rates_and_reconnect():
    port = free_udp_port()

    async def main():
        with FakePx4(port, armed=True, custom_mode=OFFBOARD) as px4:
            v = Vehicle(LinkConfig(url=f"udpin://127.0.0.1:{port}", rate_hz=50.0, system_timeout_s=2.0, command_timeout_s=1.0))
            await v.start()
            try:
                assert await _until(lambda: v.connected)
                assert await _until(lambda: v.snapshot().odom is not None and v.snapshot().flight_mode == "OFFBOARD")
                s = v.snapshot()
                assert s.armed and np.allclose(s.odom.pos_ned, (1.0, 2.0, -3.0))
                assert s.odom_age_s < 0.5 and s.link_age_s < 1.5
                # rates at the control rate: ODOMETRY (331) and ATTITUDE_QUATERNION (31), 20000 us
                assert await _until(lambda: _interval_requests(px4, 331) and _interval_requests(px4, 31))
                assert _interval_requests(px4, 331)[-1] == pytest.approx(20000)
                n_before = len(_interval_requests(px4, 331))
                # link loss: MAVSDK declares it 3 s after the last heartbeat
                px4.silent = True
                assert await _until(lambda: not v.connected, timeout_s=8.0)
                assert v.snapshot().link_age_s > 2.5 and v.snapshot().odom_age_s > 2.5
                px4.silent = False
                assert await _until(lambda: v.connected, timeout_s=8.0)
                # the rates are requested again after the reconnect
                assert await _until(lambda: len(_interval_requests(px4, 331)) > n_before, timeout_s=5.0)
                assert v.connect_count == 2
            finally:
                await v.close()

    run(main())


def test_newest_sample_only_after_a_stall():
    port = free_udp_port()

    async def main():
        with FakePx4(port, odom_hz=100.0) as px4:
            v = Vehicle(LinkConfig(url=f"udpin://127.0.0.1:{port}", system_timeout_s=2.0))
            await v.start()
            try:
                assert await _until(lambda: v.snapshot().odom is not None)
                px4.pos = (5.0, 0.0, -1.0)
                t_block = time.monotonic() - px4.t0  # on the fake vehicle's clock
                # Block the event loop (no await below) until the boundary holds a sample the
                # vehicle sent 0.3 s into the block: samples must keep arriving without the loop
                # (MAVSDK's thread stores them), and the snapshot is the newest, not a backlog.
                # Judged by the samples' own timestamps; the wall bound only ends a broken run.
                end = time.monotonic() + 15.0
                s = v.snapshot()
                while (s.odom is None or s.odom.t_s < t_block + 0.3) and time.monotonic() < end:
                    time.sleep(0.01)
                    s = v.snapshot()
                assert s.odom is not None and s.odom.t_s >= t_block + 0.3, (
                    f"no sample newer than the block's start arrived while the loop was blocked: {s.odom}")
                assert np.allclose(s.odom.pos_ned, (5.0, 0.0, -1.0))
                # its age is from its arrival, which cannot be before the vehicle sent it
                age_by_vehicle = (s.now_mono - px4.t0) - s.odom.t_s
                assert 0.0 <= s.odom_age_s <= age_by_vehicle + 1e-3, (s.odom_age_s, age_by_vehicle)
            finally:
                await v.close()

    run(main())


def test_commands_go_to_the_autopilots_system_id():
    """PX4 SITL instance N is system N + 1 and ignores a command for another system id: every
    command (MAVSDK's action/offboard ones and our own DO_SET_MODE and SET_MESSAGE_INTERVAL
    through MavlinkDirect) must carry the id of the autopilot attached to, here 2."""
    port = free_udp_port()

    async def main():
        with FakePx4(port, custom_mode=POSCTL, sysid=2) as px4:
            async with _started(port) as v:
                assert await _until(lambda: v.snapshot().flight_mode == "POSCTL")
                assert await _until(lambda: len(px4.commands_named(511)) > 0)  # the stream rates
                await v.hold()
                assert await _until(lambda: v.snapshot().flight_mode == "HOLD", timeout_s=3.0)
                await v.set_mode("POSCTL")
                assert await _until(lambda: v.snapshot().flight_mode == "POSCTL", timeout_s=3.0)
                assert px4.foreign_commands == []

    run(main())


def test_commands_ack_refuse_timeout_and_no_arm_in_mission():
    port = free_udp_port()

    async def main():
        with FakePx4(port, custom_mode=POSCTL) as px4:
            v = Vehicle(LinkConfig(url=f"udpin://127.0.0.1:{port}", system_timeout_s=2.0, command_timeout_s=1.0))
            await v.start()
            try:
                assert await _until(lambda: v.connected and v.snapshot().flight_mode == "POSCTL")
                await v.hold()
                assert await _until(lambda: v.snapshot().flight_mode == "HOLD", timeout_s=3.0)
                await v.set_mode("POSCTL")
                assert await _until(lambda: v.snapshot().flight_mode == "POSCTL", timeout_s=3.0)
                px4.refuse.add(176)
                with pytest.raises(CommandError) as ei:
                    await v.hold()
                assert ei.value.result in ("COMMAND_DENIED", "TIMEOUT")
                px4.refuse.clear()
                px4.ignore.add(21)  # NAV_LAND unanswered -> our own timeout
                with pytest.raises(CommandError) as ei:
                    await v.land()
                assert ei.value.result == "TIMEOUT"
                px4.custom_mode = MISSION
                assert await _until(lambda: v.snapshot().flight_mode == "MISSION", timeout_s=3.0)
                n = len(px4.commands_named(400))
                with pytest.raises(CommandError) as ei:
                    await v.arm()
                assert "MISSION" in ei.value.result
                await asyncio.sleep(0.3)
                assert len(px4.commands_named(400)) == n, "no ARM command may go out in MISSION"
            finally:
                await v.close()

    run(main())


def test_setpoints_go_out_while_a_command_hangs():
    port = free_udp_port()

    async def main():
        with FakePx4(port, custom_mode=POSCTL, armed=True) as px4:
            v = Vehicle(LinkConfig(url=f"udpin://127.0.0.1:{port}", system_timeout_s=2.0, command_timeout_s=4.0))
            await v.start()
            try:
                assert await _until(lambda: v.connected)
                px4.ignore.update({176, 21})
                # a hanging command in the queue and an urgent one beside it
                hangs = [asyncio.create_task(v.land(urgent=False)), asyncio.create_task(v.hold(urgent=True))]
                for i in range(50):
                    assert v.send_attitude(0.0, 0.0, 0.0, 0.4 + i * 0.001)
                    await asyncio.sleep(0.02)
                assert not any(h.done() for h in hangs), "the commands should still be pending"
                for h in hangs:
                    with pytest.raises(CommandError):
                        await h
                # the vehicle received our setpoints while the commands were pending
                got = [thr for _, thr in px4.attitude_targets]
                assert any(abs(g - 0.449) < 1e-4 for g in got)
            finally:
                await v.close()

    run(main())


def test_waits_for_an_autopilot_with_backoff():
    port = free_udp_port()

    async def main():
        v = Vehicle(LinkConfig(url=f"udpin://127.0.0.1:{port}", system_timeout_s=0.5, retry_backoff_max_s=1.0))
        await v.start()
        try:
            await asyncio.sleep(1.5)  # nobody there: several waits, no crash, not connected
            assert not v.connected and v.snapshot().odom is None
            with FakePx4(port, armed=False) as _px4:
                assert await _until(lambda: v.connected and v.snapshot().odom is not None, timeout_s=10.0)
        finally:
            await v.close()

    run(main())


def test_connection_that_cannot_open_is_retried_not_fatal():
    async def main():
        v = Vehicle(LinkConfig(url="serial:///dev/does-not-exist-offboardd:57600", system_timeout_s=0.5, retry_backoff_max_s=0.5))
        await v.start()  # does not raise: the connection is retried in the background
        try:
            await asyncio.sleep(1.2)
            assert not v.connected and v._task is not None and not v._task.done()
        finally:
            await v.close()

    run(main())


def test_unused_streams_off_and_attitude_from_odometry():
    port = free_udp_port()

    async def main():
        with FakePx4(port, armed=True, custom_mode=OFFBOARD, odom_hz=50.0) as px4:
            async with _started(port, unused_streams_off=True) as v:
                assert await _until(lambda: v.snapshot().odom is not None)
                # every stream nothing reads is switched off (-1); ODOMETRY at the control rate
                for msg_id in (30, 31, 33, 105, 141, 74, 83, 24, 32):  # 32 LOCAL_POSITION_NED once ODOMETRY flows
                    assert await _until(lambda msg_id=msg_id: _interval_requests(px4, msg_id)), msg_id
                    assert _interval_requests(px4, msg_id) == [-1.0], msg_id
                assert _interval_requests(px4, 331) == [pytest.approx(20000)]
                # the attitude is ODOMETRY's (the fake also sends ATTITUDE_QUATERNION: the newer wins)
                px4.attitude_quaternion_on = False
                t_off = time.monotonic() - px4.t0  # the fake's clock
                # judged by the samples' timestamps: once ODOMETRY sent after the switch-off has
                # arrived, the attitude is that sample's (same time), not the stopped stream's
                assert await _until(lambda: v.snapshot().odom.t_s > t_off + 0.1, timeout_s=15.0)
                s = v.snapshot()
                assert s.att_t_s == pytest.approx(s.odom.t_s) and s.att_age_s == pytest.approx(s.odom_age_s)
                assert np.allclose(s.q_ned_frd, (1.0, 0.0, 0.0, 0.0))

    run(main())


@pytest.mark.parametrize("sysid", [1, 2])
def test_link_round_trip_from_ping(sysid: int):
    """The round trip is measured with PINGs the fake answers as PX4 does (and its TIMESYNC
    answers carry PX4's garbage target bytes, which MAVSDK drops: a TIMESYNC round trip would
    never measure anything here, as on real PX4). System id 2: PX4 SITL instance 1."""
    port = free_udp_port()

    async def main():
        with FakePx4(port, armed=True, custom_mode=OFFBOARD, sysid=sysid) as px4:
            async with _started(port) as v:
                assert await _until(lambda: len(v.rtts) >= 3)
                fast = v.snapshot().link_rtt_s
                assert 0.0 < fast < 0.1
                px4.ping_delay_s = 0.3  # a slow link: answers 0.3 s late
                assert await _until(lambda: v.snapshot().link_rtt_s > 0.3, timeout_s=5.0)
                assert v.snapshot().link_rtt_s < 1.0
                # answers stop (the link drops them all): no measurement is no evidence, NaN
                px4.ping_delay_s = 0.0
                px4.answer_ping = False
                assert await _until(lambda: math.isnan(v.snapshot().link_rtt_s), timeout_s=6.0)

    run(main())
