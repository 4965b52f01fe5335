"""Every fault the control channel injects, observed from the real mavsdk package.
Counts and rates are taken in the messages' own time or the sim's, never against wall-clock
deadlines, so a slow machine does not fail them."""

from __future__ import annotations

import asyncio
import statistics

import pytest
from mavsdk.plugins.action import ActionError, ActionResult
from mavsdk.plugins.telemetry import FlightMode

from daemon.sim.testing import start_sim
from tests.sim_link.helpers import Collector, Drone, connect, direct_fields


async def collect_for(d: Drone, gen, sim_seconds: float, convert=lambda x: x) -> list:
    c = Collector(gen, convert)
    t0 = d.truth()["t_s"]
    while d.truth()["t_s"] - t0 < sim_seconds:
        await asyncio.sleep(0.05)
    await asyncio.sleep(0.05)
    return await c.stop()


async def wait_connected(d: Drone, want: bool, sim_timeout_s: float) -> None:
    async def ok() -> bool:
        return (await d.system.is_connected()) == want
    await d.wait(f"is_connected == {want}", ok, sim_timeout_s)


async def attitude_lag_s(d: Drone, samples: int = 15) -> float:
    """Median of (sim time now - timestamp of the newest ATTITUDE MAVSDK has)."""
    lags = []
    for _ in range(samples):
        await asyncio.sleep(0.05)
        att = await d.tel.attitude_euler()
        lags.append(d.truth()["t_s"] - att.timestamp_us * 1e-6)
    return statistics.median(lags)


@pytest.mark.timeout(120)
def test_link_and_estimator_faults_on_the_ground() -> None:
    async def body() -> None:
        with start_sim() as sim:
            c = sim.control
            async with connect(sim) as d:
                await d.wait_health_ok()
                # heartbeat stopped: MAVSDK declares the link lost (3 s), back when they return
                c.inject("heartbeat_stop")
                await wait_connected(d, False, 6)
                c.inject("heartbeat_stop", on=False)
                await wait_connected(d, True, 3)

                # link dropped: nothing in or out
                c.inject("link_drop")
                await wait_connected(d, False, 6)
                n_before = c.status()["links"]["onboard"]["dropped_out"]
                c.sleep_sim(0.5)
                assert c.status()["links"]["onboard"]["dropped_out"] > n_before + 100
                c.inject("link_drop", on=False)
                await wait_connected(d, True, 3)

                # delay: MAVSDK's newest attitude is ~0.3 s old
                base = await attitude_lag_s(d)
                c.inject("link_delay", delay_s=0.3)
                c.sleep_sim(0.5)
                delayed = await attitude_lag_s(d)
                c.inject("link_delay", delay_s=0.0)
                assert base < 0.15 and delayed > 0.25, (base, delayed)

                # packet loss 50 %: about half the ATTITUDE messages (100 Hz in message time)
                c.inject("packet_loss", pct=50)
                stamps = await collect_for(d, d.tel.subscribe_attitude_euler(), 2.0, lambda a: a.timestamp_us)
                c.inject("packet_loss", pct=0)
                rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-6)
                assert 30 < rate < 70, rate

                # position stream stopped: no LOCAL_POSITION_NED while attitude keeps coming
                c.inject("position_stop")
                c.sleep_sim(0.2)
                pos = Collector(d.tel.subscribe_position_velocity_ned())
                att = await collect_for(d, d.tel.subscribe_attitude_euler(), 1.0)
                assert pos.count() == 0 and len(att) > 50
                await pos.stop()
                c.inject("position_stop", on=False)
                pos = await collect_for(d, d.tel.subscribe_position_velocity_ned(), 0.5)
                assert len(pos) > 5

                # position stream frozen: ODOMETRY keeps arriving with the same sample time
                c.inject("position_freeze")
                c.sleep_sim(0.1)
                odo = await collect_for(d, d.tel.subscribe_odometry(), 1.0, lambda o: o.time_usec)
                c.inject("position_freeze", on=False)
                assert len(odo) > 15 and len(set(odo)) == 1
                # estimator frozen (published estimate stops changing)
                c.inject("estimate_freeze")
                c.sleep_sim(0.1)
                odo = await collect_for(d, d.tel.subscribe_odometry(), 1.0, lambda o: o.time_usec)
                c.inject("estimate_freeze", on=False)
                assert len(odo) > 15 and len(set(odo)) == 1

                # estimate jump with and without a reset-counter bump (ODOMETRY.reset_counter
                # reaches MAVSDK only through mavlink_direct)
                o = await collect_for(d, d.direct.subscribe_message("ODOMETRY"), 0.3, direct_fields)
                x0, r0 = o[-1]["x"], o[-1]["reset_counter"]
                c.inject("estimate_jump", dn=2.0, de=0.0, dd=0.0, count_reset=True)
                o = await collect_for(d, d.direct.subscribe_message("ODOMETRY"), 0.3, direct_fields)
                assert abs(o[-1]["x"] - x0 - 2.0) < 0.3 and o[-1]["reset_counter"] != r0
                x1, r1 = o[-1]["x"], o[-1]["reset_counter"]
                c.inject("estimate_jump", dn=-1.0, de=0.0, dd=0.0, count_reset=False)
                o = await collect_for(d, d.direct.subscribe_message("ODOMETRY"), 0.3, direct_fields)
                assert abs(o[-1]["x"] - x1 + 1.0) < 0.3 and o[-1]["reset_counter"] == r1

                # estimate invalid: health says so, LOCAL_POSITION_NED stops (as PX4 does
                # without xy_valid), arming is refused
                c.inject("estimate_invalid")
                async def pos_bad() -> bool:
                    return not (await d.tel.health()).is_local_position_ok
                await d.wait("local position not ok", pos_bad, 3)
                pos = await collect_for(d, d.tel.subscribe_position_velocity_ned(), 0.5)
                assert pos == []
                with pytest.raises(ActionError) as err:
                    await d.action.arm()
                assert err.value.result == ActionResult.COMMAND_DENIED
                c.inject("estimate_invalid", on=False)
                await d.wait_health_ok(5)
    asyncio.run(body())


@pytest.mark.timeout(120)
def test_wind_battery_and_motor_faults_in_flight() -> None:
    async def body() -> None:
        with start_sim(params={"MIS_TAKEOFF_ALT": 3.0}) as sim:
            c = sim.control
            async with connect(sim) as d:
                await d.takeoff_to_hold()
                # wind from the south (air moving north, 2 m/s): Hold leans into it, nose up
                pitch0 = (await d.tel.attitude_euler()).pitch_deg
                c.inject("wind", n=2.0, e=0.0, d=0.0)
                c.sleep_sim(4.0)
                pitch = statistics.mean(x.pitch_deg for x in await collect_for(
                    d, d.tel.subscribe_attitude_euler(), 1.0))
                assert pitch - pitch0 > 5.0, (pitch0, pitch)  # drag 2 N on 1 kg: ~11 deg
                c.inject("wind", n=0.0, e=0.0, d=0.0)

                # battery dead: MAVSDK shows it, PX4 lands (COM_LOW_BAT_ACT 3)
                c.inject("battery_kill")
                async def low() -> bool:
                    return (await d.tel.battery()).remaining_percent < 5
                await d.wait("battery below 5 %", low, 4)
                await d.wait_mode(FlightMode.LAND, 3)

                # a motor fails: the vehicle falls; MAVSDK sees it tumble or drop, truth: crash
                c.inject("motor_fail", motor=0)
                seen = []
                async def fell() -> bool:
                    a = await d.tel.attitude_euler()
                    v = await d.tel.position_velocity_ned()
                    seen.append((a.roll_deg, a.pitch_deg, v.velocity.down_m_s))
                    return abs(a.roll_deg) > 30 or abs(a.pitch_deg) > 30 or v.velocity.down_m_s > 2.0
                await d.wait("MAVSDK sees the vehicle tumble or drop", fell, 5, poll_s=0.02)
                tr = c.wait_for(lambda t: t["crashed"], sim_timeout_s=8)
                assert tr["crashed"] and tr["crash_reason"]
                c.sleep_sim(0.1)  # the commander reports it on its next step
                events, _ = c.events()
                assert any(e["event"] == "crash" for e in events)
    asyncio.run(body())
