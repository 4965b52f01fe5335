"""The sim through the real mavsdk package: connection, health, params, arming, takeoff/Hold/land,
set_rate, RC_CHANNELS via mavlink_direct, the pilot's switch and the ground-station link.
Flights are judged by ground truth (the control channel), waits are bounded in sim time."""

from __future__ import annotations

import asyncio

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.action import ActionError, ActionResult
from mavsdk.plugins.param import ParamError
from mavsdk.plugins.offboard import PositionNedYaw
from mavsdk.plugins.telemetry import FlightMode, LandedState

from daemon.sim.testing import start_sim
from tests.sim_link.helpers import Collector, connect, direct_fields, dist


@pytest.mark.timeout(60)
def test_connect_health_and_params() -> None:
    async def body() -> None:
        with start_sim() as sim:
            async with connect(sim) as d:
                await d.wait_health_ok()
                assert (await d.tel.flight_mode()) == FlightMode.HOLD
                assert not await d.tel.armed()
                # PX4 SITL's values (params.csv) and types
                assert await d.param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
                assert await d.param.get_param_int("COM_OBL_RC_ACT") == 5
                assert await d.param.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
                assert await d.param.get_param_float("MPC_XY_P") == pytest.approx(0.95)
                await d.param.set_param_int("COM_OBL_RC_ACT", 0)
                await d.param.set_param_float("MPC_XY_VEL_MAX", 7.5)
                assert await d.param.get_param_int("COM_OBL_RC_ACT") == 0
                assert await d.param.get_param_float("MPC_XY_VEL_MAX") == pytest.approx(7.5)
                assert sim.control.get_param("COM_OBL_RC_ACT") == 0  # the vehicle's store changed
                sim.control.set_param("MIS_TAKEOFF_ALT", 4.0)  # and the other way round
                assert await d.param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(4.0)
                with pytest.raises(ParamError):
                    await d.param.get_param_int("MPC_XY_P")  # a FLOAT: wrong type, as on PX4
                allp = await d.param.get_all_params()
                assert len(allp.int_params) + len(allp.float_params) == 903
    asyncio.run(body())


@pytest.mark.timeout(60)
def test_startup_timing_and_early_arm_is_refused() -> None:
    async def body() -> None:
        with start_sim(instant=False) as sim:
            async with connect(sim) as d:
                t_connect = d.truth()["t_s"]
                assert t_connect >= 1.2  # no heartbeat before PX4's 1.2 s
                try:
                    await d.action.arm()
                    armed_early = True
                except ActionError as exc:
                    assert exc.result == ActionResult.COMMAND_DENIED
                    armed_early = False
                events, _ = sim.control.events()
                if armed_early:  # only possible if the machine stalled past 4.5 s of sim time
                    assert [e for e in events if e["event"] == "armed"][0]["t_s"] >= 4.5
                else:
                    rej = [e for e in events if e["event"] == "arm_rejected"]
                    assert rej and rej[0]["t_s"] < 4.5
                await d.wait_health_ok(sim_timeout_s=10)
                assert d.truth()["t_s"] >= 4.5  # armable only from PX4's ~4.5 s
                events, _ = sim.control.events()
                home = [e for e in events if e["event"] == "home_set"]
                assert home and home[0]["t_s"] >= 1.7  # local/home position valid at PX4's ~1.7 s
                if not armed_early:
                    await d.action.arm()
                assert d.truth()["armed"]
    asyncio.run(body())


@pytest.mark.timeout(90)
def test_takeoff_hover_in_hold_and_land() -> None:
    async def body() -> None:
        with start_sim(params={"MIS_TAKEOFF_ALT": 2.0}) as sim:
            async with connect(sim) as d:
                ground_d = d.truth()["pos_ned"][2]
                await d.takeoff_to_hold()  # Hold within NAV_MC_ALT_RAD (0.8 m), climbing on
                tr = sim.control.sleep_sim(3.0)
                # PX4's "5 m" take-offs ended at 4.4-5.8 m true altitude (its estimate errs too)
                assert 1.4 < -(tr["pos_ned"][2] - ground_d) < 2.8
                assert await d.tel.in_air()
                # hold: sit there (PX4 wanders 0.1-0.3 m/s following its estimate)
                p0 = tr["pos_ned"]
                tr = sim.control.sleep_sim(3.0)
                assert tr["mode"] == "AUTO_LOITER" and not tr["crashed"]
                assert dist(tr["pos_ned"], p0) < 1.0
                # position offboard (SET_POSITION_TARGET_LOCAL_NED): 2 m north of the estimate
                est = tr["estimate"]["pos_ned"]
                yaw = await d.yaw_deg()
                target = PositionNedYaw(est[0] + 2.0, est[1], est[2], yaw)
                await d.offboard.set_position_ned(target)
                sim.control.sleep_sim(1.0)
                await d.offboard.start()
                tr = sim.control.sleep_sim(6.0)
                assert tr["mode"] == "OFFBOARD" and tr["flying"] == "offboard_position"
                moved = [a - b for a, b in zip(tr["estimate"]["pos_ned"], est)]
                assert abs(moved[0] - 2.0) < 0.4 and abs(moved[1]) < 0.4 and abs(moved[2]) < 0.4, moved
                await d.offboard.stop()  # MAVSDK commands Hold
                sim.control.wait_for(lambda t: t["mode"] == "AUTO_LOITER", sim_timeout_s=2)
                # arming is refused in LAND even if it were asked for; then land and auto-disarm
                await d.action.land()
                await d.wait_mode(FlightMode.LAND, 3)

                async def disarmed() -> bool:
                    return not await d.tel.armed()
                await d.wait("disarmed by landing", disarmed, sim_timeout_s=40)
                tr = d.truth()
                assert tr["on_ground"] and not tr["crashed"] and tr["time_in_air_s"] > 5
                assert (await d.tel.landed_state()) == LandedState.ON_GROUND
                events, _ = sim.control.events()
                assert any(e["event"] == "disarmed" and e["reason"] == "landing" for e in events)
    asyncio.run(body())


@pytest.mark.timeout(60)
def test_arm_refused_in_land_mode() -> None:
    async def body() -> None:
        with start_sim() as sim:
            async with connect(sim) as d:
                await d.wait_health_ok()
                await d.action.land()  # on the ground, disarmed: PX4 takes LAND, refuses arming
                await d.wait_mode(FlightMode.LAND, 3)
                with pytest.raises(ActionError) as err:
                    await d.action.arm()
                assert err.value.result == ActionResult.COMMAND_DENIED
                assert not d.truth()["armed"]
    asyncio.run(body())


@pytest.mark.timeout(60)
def test_set_rate_changes_the_stream() -> None:
    async def body() -> None:
        with start_sim() as sim:
            async with connect(sim) as d:
                async def rate(set_hz: float | None) -> float:
                    if set_hz is not None:
                        await d.tel.set_rate_odometry(set_hz)
                        await asyncio.sleep(0.3)
                    c = Collector(d.tel.subscribe_odometry(), lambda o: o.time_usec)
                    t0 = d.truth()["t_s"]
                    while d.truth()["t_s"] - t0 < 2.0:
                        await asyncio.sleep(0.1)
                    stamps = sorted(set(await c.stop()))
                    # in the message's own time: the estimator samples at 83 Hz, the stream picks
                    # the newest each time, so count messages per second of stream time
                    span = (stamps[-1] - stamps[0]) * 1e-6
                    return (len(stamps) - 1) / span
                r_default = await rate(None)
                r10 = await rate(10.0)
                r_back = await rate(0.0)  # 0 = the vehicle's default again
                assert 25 < r_default < 35, r_default  # PX4: 30 Hz
                assert 8.5 < r10 < 11.5, r10
                assert 25 < r_back < 35, r_back
                st = sim.control.status()["links"]["onboard"]["intervals_us"]
                assert st["ODOMETRY"] == 33333
                # REQUEST_MESSAGE: answered with an ACK and the message; unknown ids are denied
                # (HOME_POSITION's 0.5 Hz stream switched off first: interval -1)
                acks = Collector(d.direct.subscribe_message("COMMAND_ACK"), direct_fields)
                await d.send_command_long(511, 242, -1)  # MAV_CMD_SET_MESSAGE_INTERVAL off
                sim.control.sleep_sim(0.2)
                homes = Collector(d.direct.subscribe_message("HOME_POSITION"))
                sim.control.sleep_sim(2.5)
                assert homes.count() == 0
                await d.send_command_long(512, 242)  # MAV_CMD_REQUEST_MESSAGE HOME_POSITION
                await d.send_command_long(512, 12345)
                await d.wait("COMMAND_ACKs", lambda: _true(len(acks.items) >= 3), 2)
                results = sorted(a["result"] for _, a in acks.items if a["command"] == 512)
                assert results == [0, 2]  # ACCEPTED, DENIED
                await d.wait("requested HOME_POSITION", lambda: _true(homes.count() == 1), 1)
                await acks.stop()
                await homes.stop()
    asyncio.run(body())


@pytest.mark.timeout(60)
def test_rc_channels_sticks_switch_and_rc_loss() -> None:
    async def body() -> None:
        with start_sim() as sim:
            async with connect(sim) as d:
                await d.wait_health_ok()
                # no transmitter yet: PX4 does not stream RC_CHANNELS
                c = Collector(d.direct.subscribe_message("RC_CHANNELS"), direct_fields)
                sim.control.sleep_sim(0.5)
                assert c.count() == 0
                sim.control.sticks(roll=0.5, pitch=-1.0, yaw=0.0, throttle=0.5)
                sim.control.sleep_sim(0.5)
                await asyncio.sleep(0.1)
                msgs = await c.stop()
                assert msgs, "no RC_CHANNELS after the transmitter came on"
                last = msgs[-1]
                assert last["chan1_raw"] == 1750 and last["chan2_raw"] == 1000
                assert last["chan3_raw"] == 1500 and last["chan4_raw"] == 1500
                assert last["chancount"] == 8
                # the pilot's switch: POSCTL (needs the RC we now have)
                sim.control.mode_switch("POSCTL")
                await d.wait_mode(FlightMode.POSCTL, 3)
                sim.control.mode_switch("HOLD")
                await d.wait_mode(FlightMode.HOLD, 3)
                # RC loss: RC_CHANNELS stop, MAVSDK's rc_status goes unavailable
                sim.control.rc_lost(True)
                sim.control.sleep_sim(0.3)
                c2 = Collector(d.direct.subscribe_message("RC_CHANNELS"))
                sim.control.sleep_sim(1.0)
                assert c2.count() == 0
                await c2.stop()
    asyncio.run(body())


@pytest.mark.timeout(60)
def test_stick_override_from_hold_in_flight() -> None:
    async def body() -> None:
        with start_sim(params={"MIS_TAKEOFF_ALT": 2.5}, extra_args=["--rc"]) as sim:
            async with connect(sim) as d:
                await d.takeoff_to_hold()
                sim.control.sticks(pitch=0.6)  # COM_RC_OVERRIDE=1: sticks take over in auto modes
                await d.wait_mode(FlightMode.POSCTL, 3)
                t0 = d.truth()
                sim.control.sleep_sim(2.0)
                t1 = d.truth()
                assert t1["pos_ned"][0] - t0["pos_ned"][0] > 0.5  # pitch forward flies north
                sim.control.sticks()
                await d.action.hold()  # MAVSDK's hold(): DO_SET_MODE AUTO.LOITER
                sim.control.wait_for(lambda t: t["mode"] == "AUTO_LOITER", sim_timeout_s=1)
    asyncio.run(body())


@pytest.mark.timeout(60)
def test_gcs_link_carries_telemetry_and_commands() -> None:
    async def body() -> None:
        with start_sim() as sim:
            cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
            async with Mavsdk(cfg) as m:
                await m.add_any_connection(sim.gcs_url)
                system = await m.first_autopilot(20.0)
                assert system is not None
                tel = TelemetryAsync(system)
                act = ActionAsync(system)
                async for h in tel.subscribe_health():
                    if h.is_armable:
                        break
                await act.arm()  # a command on the ground-station link
                assert sim.control.truth()["armed"]
                await act.disarm()
                assert not sim.control.truth()["armed"]
                st = sim.control.status()["links"]
                assert st["gcs"]["received"].get("COMMAND_LONG", 0) >= 2
                assert st["onboard"]["received"].get("COMMAND_LONG", 0) == 0
    asyncio.run(body())


async def _true(v: bool) -> bool:
    return v


@pytest.mark.timeout(60)
def test_mavlink_joystick_is_an_rc_input() -> None:
    """MANUAL_CONTROL (MAVSDK's ManualControl; PX4 SITL's COM_RC_IN_MODE 1 takes a joystick)
    drives the RC: visible in RC_CHANNELS, lost COM_RC_LOSS_T after it stops."""
    from mavsdk.asyncio.plugins.manual_control import ManualControlAsync

    async def body() -> None:
        with start_sim() as sim:
            async with connect(sim) as d:
                await d.wait_health_ok()
                mc = ManualControlAsync(d.system)
                rc = Collector(d.direct.subscribe_message("RC_CHANNELS"), direct_fields)
                t0 = d.truth()["t_s"]
                while d.truth()["t_s"] - t0 < 1.0:
                    await mc.set_manual_control_input(0.5, 0.0, 0.5, 0.0)  # pitch forward half
                    await asyncio.sleep(0.05)
                tr = d.truth()
                assert tr["rc"]["connected"] and not tr["rc"]["lost"]
                assert tr["rc"]["sticks"] == pytest.approx([0.0, 0.5, 0.0, 0.5])
                await asyncio.sleep(0.1)
                msgs = await rc.stop()
                assert msgs and msgs[-1]["chan2_raw"] == 1750
                tr = sim.control.sleep_sim(1.0)  # nothing sent for > COM_RC_LOSS_T 0.5 s
                assert tr["rc"]["lost"]
                mc.destroy()
    asyncio.run(body())
