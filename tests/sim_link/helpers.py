"""Shared pieces of the sim_link tests: a MAVSDK connection to a sim, waits bounded by SIM time."""

from __future__ import annotations

import asyncio
import json
import math
import time
from contextlib import asynccontextmanager
from typing import Any, AsyncIterator, Awaitable, Callable

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.mavlink_direct import MavlinkMessage
from mavsdk.plugins.offboard import Attitude
from mavsdk.plugins.telemetry import FlightMode

from daemon.sim.testing import SimHandle


class Drone:
    """The plugins of one connected MAVSDK system, plus the sim they talk to."""

    def __init__(self, sim: SimHandle, system: Any) -> None:
        self.sim = sim
        self.system = system
        self.tel = TelemetryAsync(system)
        self.action = ActionAsync(system)
        self.param = ParamAsync(system)
        self.direct = MavlinkDirectAsync(system)
        self.offboard = OffboardAsync(system)

    def truth(self) -> dict[str, Any]:
        return self.sim.control.truth()

    async def wait(self, what: str, cond: Callable[[], Awaitable[bool]], sim_timeout_s: float,
                   poll_s: float = 0.1) -> None:
        """Poll an async condition until true; fail after sim_timeout_s of sim time (or a
        generous wall bound, should the sim stall)."""
        t0 = self.truth()["t_s"]
        wall_end = time.monotonic() + 3 * sim_timeout_s + 20
        while True:
            if await cond():
                return
            tr = self.truth()
            if tr["t_s"] - t0 > sim_timeout_s or time.monotonic() > wall_end:
                raise AssertionError(f"{what}: not within {sim_timeout_s} s sim time; truth mode={tr['mode']} "
                                     f"armed={tr['armed']} pos={[round(x, 2) for x in tr['pos_ned']]}"
                                     f"\n{self.sim.stderr_tail(15)}")
            await asyncio.sleep(poll_s)

    async def wait_mode(self, mode: FlightMode, sim_timeout_s: float) -> None:
        async def ok() -> bool:
            return (await self.tel.flight_mode()) == mode
        await self.wait(f"flight mode {mode.name}", ok, sim_timeout_s)

    async def wait_health_ok(self, sim_timeout_s: float = 10.0) -> None:
        async def ok() -> bool:
            h = await self.tel.health()
            return bool(h.is_armable and h.is_local_position_ok and h.is_global_position_ok
                        and h.is_home_position_ok and h.is_gyrometer_calibration_ok
                        and h.is_accelerometer_calibration_ok and h.is_magnetometer_calibration_ok)
        await self.wait("health all ok", ok, sim_timeout_s)

    async def takeoff_to_hold(self, sim_timeout_s: float = 30.0) -> None:
        await self.wait_health_ok()
        await self.action.arm()
        await self.action.takeoff()
        await self.wait_mode(FlightMode.TAKEOFF, 3)  # the 1 Hz heartbeat still says HOLD at first
        await self.wait_mode(FlightMode.HOLD, sim_timeout_s)

    async def yaw_deg(self) -> float:
        return (await self.tel.attitude_euler()).yaw_deg

    async def stream_attitude(self, thrust: float, yaw_deg: float, sim_seconds: float,
                              hz: float = 50.0) -> None:
        """Send Attitude(0, 0, yaw, thrust) at ``hz`` for ``sim_seconds`` of sim time."""
        t0 = self.truth()["t_s"]
        while self.truth()["t_s"] - t0 < sim_seconds:
            await self.offboard.set_attitude(Attitude(0.0, 0.0, yaw_deg, thrust))
            await asyncio.sleep(1.0 / hz)

    async def send_command_long(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        fields = {"target_system": 1, "target_component": 1, "command": command, "confirmation": 0,
                  **{f"param{i + 1}": float(v) for i, v in enumerate(p)}}
        await self.direct.send_message(MavlinkMessage(
            message_name="COMMAND_LONG", system_id=1, component_id=195, target_system_id=1,
            target_component_id=1, fields_json=json.dumps(fields)))


@asynccontextmanager
async def connect(sim: SimHandle, timeout_s: float = 20.0) -> AsyncIterator[Drone]:
    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(sim.mavlink_url)
        system = await m.first_autopilot(timeout_s)
        assert system is not None, f"MAVSDK found no autopilot on {sim.mavlink_url}\n{sim.stderr_tail()}"
        drone = Drone(sim, system)
        try:
            yield drone
        finally:
            drone.offboard.destroy()


class Collector:
    """Collect items of an async generator in a background task (cancelled on stop)."""

    def __init__(self, gen: AsyncIterator[Any], convert: Callable[[Any], Any] = lambda x: x) -> None:
        self.items: list[tuple[float, Any]] = []
        self._gen = gen
        self._convert = convert
        self._task = asyncio.ensure_future(self._run())

    async def _run(self) -> None:
        async for item in self._gen:
            self.items.append((time.monotonic(), self._convert(item)))

    async def stop(self) -> list[Any]:
        self._task.cancel()
        try:
            await self._task
        except (asyncio.CancelledError, Exception):
            pass
        return [x for _, x in self.items]

    def count(self) -> int:
        return len(self.items)


def direct_fields(msg: Any) -> dict[str, Any]:
    return json.loads(msg.fields_json)


def dist(a: list[float], b: list[float]) -> float:
    return math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b)))
