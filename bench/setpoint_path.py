"""Setpoint path latency while vehicle commands hang (mavsdk 4.1, scripted MAVLink peer on loopback).

Our path: ``daemon.vehicle.link.Vehicle.send_attitude`` calls the binding's synchronous
``Offboard.set_attitude`` (the C call only queues a message) from the event-loop thread, while
16 commands (hold/land) wait for acks the peer never sends. For comparison, the binding's own
asyncio wrapper ``OffboardAsync.set_attitude`` (default thread pool) while 8 of its blocking
``ActionAsync.hold()`` calls occupy that pool. Paced at 50 Hz: 250 setpoints ours, 100 through the pool.
Last line: ``setpoint_path ours_p50_us=... ours_p99_us=... ours_max_us=... pool_p50_ms=... pool_p99_ms=... pool_max_ms=...``
Usage: python bench/setpoint_path.py
"""

from __future__ import annotations

import asyncio
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from tests.vehicle.fakepx4 import POSCTL, FakePx4, free_udp_port  # noqa: E402

from daemon.vehicle.link import CommandError, LinkConfig, Vehicle  # noqa: E402


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


async def ours(port: int) -> list[float]:
    v = Vehicle(LinkConfig(url=f"udpin://127.0.0.1:{port}", system_timeout_s=3.0, command_timeout_s=10.0))
    await v.start()
    while not v.connected:
        await asyncio.sleep(0.05)
    hangs = [asyncio.create_task(v.hold(urgent=True)) for _ in range(8)] + [asyncio.create_task(v.land(urgent=True)) for _ in range(8)]
    v.send_attitude(0.0, 0.0, 0.0, 0.5)  # the first call starts MAVSDK's stream; not timed
    lat = []
    for i in range(250):
        t0 = time.perf_counter()
        v.send_attitude(0.0, 0.0, 0.0, 0.5)
        lat.append(time.perf_counter() - t0)
        await asyncio.sleep(0.02)
    for h in hangs:
        h.cancel()
    await asyncio.gather(*hangs, return_exceptions=True)
    await v.close()
    return lat


async def pool(port: int) -> list[float]:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync

    async with Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await m.first_autopilot(5.0)
        act, off = ActionAsync(system), OffboardAsync(system)
        hangs = [asyncio.create_task(act.hold()) for _ in range(8)]
        await asyncio.sleep(0.05)
        lat = []
        for i in range(100):
            t0 = time.perf_counter()
            await off.set_attitude(Attitude(0.0, 0.0, 0.0, 0.5))
            lat.append(time.perf_counter() - t0)
            await asyncio.sleep(max(0.0, 0.02 - (time.perf_counter() - t0)))
        await asyncio.gather(*hangs, return_exceptions=True)
    return lat


def main() -> None:
    port = free_udp_port()
    with FakePx4(port, custom_mode=POSCTL, ignore={176, 21}) as _px4:
        a = asyncio.run(ours(port))
    port = free_udp_port()
    with FakePx4(port, custom_mode=POSCTL, ignore={176, 21}) as _px4:
        b = asyncio.run(pool(port))
    print(f"ours (send_attitude on the loop thread, 16 commands pending): p50 {pct(a, .5) * 1e6:.1f} us, p99 {pct(a, .99) * 1e6:.1f} us, max {max(a) * 1e6:.1f} us")
    print(f"asyncio wrapper (default pool, 8 blocking holds pending): p50 {pct(b, .5) * 1e3:.2f} ms, p99 {pct(b, .99) * 1e3:.2f} ms, max {max(b) * 1e3:.2f} ms")
    print(f"setpoint_path ours_p50_us={pct(a, .5) * 1e6:.1f} ours_p99_us={pct(a, .99) * 1e6:.1f} ours_max_us={max(a) * 1e6:.1f} "
          f"pool_p50_ms={pct(b, .5) * 1e3:.2f} pool_p99_ms={pct(b, .99) * 1e3:.2f} pool_max_ms={max(b) * 1e3:.2f}")


if __name__ == "__main__":
    main()
