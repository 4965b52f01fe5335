"""Standby stream rates and their raise at an engage, against the scripted MAVLink peer."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time

import pytest

from daemon.vehicle.link import FAST_UP_TIMEOUT_S, UNUSED_STREAMS, LinkConfig, Vehicle, stream_plan
from daemon.vehicle.telemetry import fast_interval
from tests.vehicle.fakepx4 import OFFBOARD, FakePx4, free_udp_port


async def _until(pred, timeout_s: float = 10.0, step_s: float = 0.02) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        await asyncio.sleep(step_s)
    return pred()


def _intervals(px4: FakePx4, msg_id: int) -> list[float]:
    return [p[1] for p in px4.commands_named(511) if int(p[0]) == msg_id]


@contextlib.asynccontextmanager
async def _started(port: int, **kw):
    v = Vehicle(LinkConfig(url=f"udpin://127.0.0.1:{port}", rate_hz=50.0, system_timeout_s=2.0, command_timeout_s=1.0, **kw))
    await v.start()
    try:
        assert await _until(lambda: v.connected)
        yield v
    finally:
        await v.close()


def test_fast_interval_tells_the_control_rate_from_standby():
    assert fast_interval(0.024, 50.0) and fast_interval(0.016, 50.0)  # EKF2's 8 ms grid at 50 Hz
    assert fast_interval(0.040, 50.0)  # one sample missed
    assert fast_interval(0.008, 250.0)  # 250 Hz asked, 125 Hz made
    assert not fast_interval(0.2, 50.0)  # the 5 Hz standby stream
    assert not fast_interval(0.2, 10.0)  # even at a 10 Hz control rate
    assert fast_interval(0.1, 10.0)
    assert not fast_interval(0.0, 50.0) and not fast_interval(-0.01, 50.0)  # a repeat or a reboot


def test_stream_plan_phases():
    standby = dict(stream_plan("standby", 100.0, 5.0))
    flying = dict(stream_plan("flying", 100.0, 5.0))
    for msg_id, _ in UNUSED_STREAMS:
        assert standby[msg_id] == -1.0 and flying[msg_id] == -1.0
    assert standby[331] == 5.0 and flying[331] == 100.0
    assert standby[1] == 1.0 and standby[245] == 1.0  # SYS_STATUS, EXTENDED_SYS_STATE
    assert flying[1] == 0.0 and flying[245] == 0.0  # back to PX4's defaults
    assert dict(stream_plan("standby", 100.0, 0.0))[331] == 100.0  # no standby rates


def test_standby_rates_then_raised_at_the_control_rate():
    port = free_udp_port()

    async def main():
        with FakePx4(port, armed=True, custom_mode=OFFBOARD, odom_hz=5.0) as px4:
            async with _started(port, unused_streams_off=True, standby_position_hz=5.0) as v:
                assert await _until(lambda: _intervals(px4, 331) and _intervals(px4, 1) and _intervals(px4, 245))
                assert _intervals(px4, 331) == [pytest.approx(200000)]  # 5 Hz
                # (MAVSDK asks for EXTENDED_SYS_STATE at 1 Hz itself on every connect: the last request counts)
                assert _intervals(px4, 1) == [pytest.approx(1e6)] and _intervals(px4, 245)[-1] == pytest.approx(1e6)
                assert not v.fast and not v.fast_ready(time.monotonic())
                assert await _until(lambda: v.odom.count >= 3)
                assert not v.fast_ready(time.monotonic())  # 5 Hz samples are not the control rate
                v.set_fast(True)
                assert await _until(lambda: len(_intervals(px4, 331)) == 2)
                assert _intervals(px4, 331)[-1] == pytest.approx(20000)
                assert _intervals(px4, 1)[-1] == 0.0 and _intervals(px4, 245)[-1] == 0.0
                await asyncio.sleep(0.5)
                assert not v.fast_ready(time.monotonic())  # still 5 Hz: the raise has not arrived
                px4.odom_hz = 50.0  # the vehicle obeys
                assert await _until(lambda: v.fast_ready_mono < math.inf, timeout_s=3.0)
                assert v.fast_ready(time.monotonic())
                assert 0.5 < v.fast_up_s < 3.0  # request -> the first control-rate interval
                v.set_fast(False)
                assert await _until(lambda: len(_intervals(px4, 331)) == 3)
                assert _intervals(px4, 331)[-1] == pytest.approx(200000)
                assert not v.fast_ready(time.monotonic())

    asyncio.run(main())


def test_raise_ignored_by_the_vehicle_gives_up_after_the_timeout():
    port = free_udp_port()

    async def main():
        with FakePx4(port, armed=True, custom_mode=OFFBOARD, odom_hz=5.0):
            async with _started(port, unused_streams_off=True, standby_position_hz=5.0) as v:
                assert await _until(lambda: v.odom.count >= 2)
                v.set_fast(True)
                t0 = time.monotonic()
                assert not v.fast_ready(t0)
                assert not v.fast_ready(t0 + FAST_UP_TIMEOUT_S * 0.9)
                assert v.fast_ready(t0 + FAST_UP_TIMEOUT_S + 0.05)  # flown at the rate it sends
                assert v.fast_ready_mono == math.inf

    asyncio.run(main())


def test_no_standby_rates_means_always_fast():
    port = free_udp_port()

    async def main():
        with FakePx4(port, armed=True, custom_mode=OFFBOARD, odom_hz=50.0) as px4:
            async with _started(port, unused_streams_off=True) as v:
                assert v.fast and v.fast_ready(time.monotonic())
                assert await _until(lambda: _intervals(px4, 331))
                assert _intervals(px4, 331) == [pytest.approx(20000)] and not _intervals(px4, 1)

    asyncio.run(main())
