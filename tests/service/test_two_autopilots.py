"""A second autopilot with our system id starts streaming to the daemon's port while it flies
(two SITL instances on one port; two vehicles left at MAV_SYS_ID 1): their ODOMETRY clocks
interleave, neither estimate can be flown on, so the daemon fails safe to Hold and refuses to
engage. Real MAVLink through MAVSDK, two simulated vehicles."""

from __future__ import annotations

import asyncio

import pytest

from daemon.service import supervisor as S
from daemon.sim.testing import start_sim
from tests.service.harness import daemon_with_sim

HOLD = "AUTO_LOITER"


@pytest.mark.timeout(240)
def test_a_second_vehicle_with_our_id_on_the_link_is_a_failsafe_hold() -> None:
    async def main() -> None:
        async with daemon_with_sim() as h:
            await h.takeoff(2.0)
            assert h.app.sv.state == S.State.ENGAGED
            # the intruder: system 1 too, sending to the daemon's own port (its GCS link elsewhere)
            other = await asyncio.to_thread(start_sim, seed=5, extra_args=("--mavlink-port", str(h.sim.mavlink_port)))
            try:
                # the daemon's own view (its next tick's observation) knows of the second clock
                await h.until_state(lambda a: a.sv.obs is not None and a.sv.obs.vehicle_conflict, 20.0)
                # Not flown on any more. Which comes first is a race of the two streams: the other
                # vehicle's 'disarmed' HEARTBEAT (the daemon releases) or the interleaving clocks
                # (failsafe two_autopilots -> Hold); either way the daemon stops commanding.
                await h.until_state(lambda a: a.sv.state != S.State.ENGAGED, 5.0)
                fs = h.app.sv.last_failsafe
                assert fs is None or fs.reason == "two_autopilots", fs
                # our vehicle ends in Hold (our command, or PX4's own offboard loss), not crashed
                tr = await h.wait_truth(lambda t: t["mode"] == HOLD, 10.0)
                assert not tr["crashed"] and tr["armed"]
                # and it is not flown again while the two answer: the refusal names the cause
                rep = await h.ctl("engage", mode="OFFBOARD")
                assert not rep["ok"] and "two autopilots" in rep["error"], (rep, h.app.vehicle.clock_conflicts)
            finally:
                await asyncio.to_thread(other.close)

    asyncio.run(main())
