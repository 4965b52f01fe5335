"""Offboard as PX4 does it, driven through the real mavsdk package and judged by ground truth:
accepted only with setpoints, a hover at the model's hover thrust, offboard loss -> Hold after
COM_OF_LOSS_T (timing compared with PX4's offboard_loss.csv), the return to OFFBOARD by itself
when setpoints resume, no return after an explicit Hold, and the emergency descend with
COM_OBL_RC_ACT=0 (reported as POSCTL) down to the auto-disarm."""

from __future__ import annotations

import asyncio
import csv
import math
import os
from pathlib import Path
import statistics

import pytest
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.plugins.offboard import Attitude, AttitudeRate, OffboardError, OffboardResult
from mavsdk.plugins.telemetry import FlightMode

from daemon.sim.models import get_model
from daemon.sim.testing import start_sim
from tests.sim_link.helpers import Collector, connect, direct_fields, dist

from tests.px4_data import DATA_DIR  # noqa: E402  (shared/ beside the repository)

DATA = str(DATA_DIR)


def px4_loss_delay_s(phase: str, nav: str) -> float:
    """PX4's nav-state change after the last recorded setpoint, from offboard_loss.csv."""
    with open(os.path.join(DATA, "offboard_loss.csv"), newline="") as f:
        for row in csv.DictReader(f):
            if row["phase"] == phase and row["src"] == "vehicle_status" and row["mode"] == nav:
                return float(row["t_rel_s"])
    raise AssertionError(f"no vehicle_status {nav} in {phase}")


def failsafe_events(sim, since: int = 0) -> list[dict]:
    events, _ = sim.control.events(since)
    return [e for e in events if e["event"] == "failsafe"]


@pytest.mark.timeout(150)
def test_offboard_attitude_hover_loss_resume_and_descend() -> None:
    hover = get_model("sihsim_quadx").hover_command  # 0.4904: m g / (4 T_max)
    ref5 = px4_loss_delay_s("obl5_loss", "AUTO_LOITER")  # 1.071 s
    ref0 = px4_loss_delay_s("obl0_loss", "POSCTL")  # 1.057 s

    async def body() -> None:
        with start_sim(params={"MIS_TAKEOFF_ALT": 3.0}) as sim:
            async with connect(sim) as d:
                await d.takeoff_to_hold()
                sim.control.sleep_sim(2.0)  # let Hold settle
                acks = Collector(d.direct.subscribe_message("COMMAND_ACK"), direct_fields)

                # 1. OFFBOARD without setpoints: PX4 refuses (TEMPORARILY_REJECTED); MAVSDK
                #    itself will not start without a setpoint.
                await d.send_command_long(176, 1, 6, 0)  # DO_SET_MODE custom, main mode OFFBOARD
                await d.wait("COMMAND_ACK for DO_SET_MODE",
                             lambda: _true(any(a["command"] == 176 for _, a in acks.items)), 3)
                ack = [a for _, a in acks.items if a["command"] == 176][0]
                assert ack["result"] == 1  # MAV_RESULT_TEMPORARILY_REJECTED
                assert d.truth()["mode"] == "AUTO_LOITER"
                with pytest.raises(OffboardError) as err:
                    await d.offboard.start()
                assert err.value.result == OffboardResult.NO_SETPOINT_SET
                await acks.stop()

                # 2. Stream ~1 s, then start: accepted; hover at the model's hover thrust.
                yaw = await d.yaw_deg()
                await d.offboard.set_attitude(Attitude(0.0, 0.0, yaw, hover))  # MAVSDK resends at 20 Hz
                sim.control.sleep_sim(1.0)
                assert d.truth()["mode"] == "AUTO_LOITER"  # streaming alone changes nothing
                await d.offboard.start()
                tr = d.truth()
                assert tr["mode"] == "OFFBOARD" and tr["flying"] == "offboard_attitude"
                worst_z, worst_xy = await hover_excursion(d, 5.0)
                print(f"hover at thrust {hover:.4f}, PX4-like estimate: max |dz| {worst_z:.3f} m, "
                      f"max horizontal {worst_xy:.3f} m in 5 s")
                # The thrust holds the altitude; horizontally the vehicle levels its *estimated*
                # attitude and drifts with the estimate's tilt error, as PX4 did (1.3 m in 10 s).
                assert worst_z < 0.3 and worst_xy < 1.0, (worst_z, worst_xy)
                await d.wait_mode(FlightMode.OFFBOARD, 3)

                # body rates (SET_ATTITUDE_TARGET with the attitude ignored): yaw at 30 deg/s
                await d.offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 30.0, hover))
                sim.control.sleep_sim(1.0)
                r = [math.degrees(sim.control.truth()["omega_frd"][2]) for _ in range(5)]
                assert 20.0 < statistics.mean(r) < 40.0, r
                yaw = await d.yaw_deg()
                await d.offboard.set_attitude(Attitude(0.0, 0.0, yaw, hover))
                sim.control.sleep_sim(1.0)

                # 3. Setpoints stop (destroy the plugin, as the recording did): Hold after
                #    COM_OF_LOSS_T, timed like PX4 (ref5 after the last setpoint).
                n_ev = len(sim.control.events()[0])
                d.offboard.destroy()
                await d.wait_mode(FlightMode.HOLD, 4)
                fs = failsafe_events(sim, n_ev)
                assert fs and fs[0]["reason"] == "offboard_lost" and fs[0]["action"] == "hold"
                print(f"offboard loss -> Hold after {fs[0]['since_last_setpoint_s']:.3f} s (PX4 {ref5:.3f} s)")
                assert ref5 - 0.04 <= fs[0]["since_last_setpoint_s"] <= ref5 + 0.03, (fs[0], ref5)
                tr = d.truth()
                assert tr["mode"] == "AUTO_LOITER" and tr["user_mode"] == "OFFBOARD" and tr["failsafe"]
                p_loss = tr["pos_ned"]
                tr = sim.control.sleep_sim(3.0)
                assert dist(tr["pos_ned"][:2], p_loss[:2]) < 1.5  # PX4 held within 0.8-1.6 m in 10 s

                # 4. Setpoints resume on a new plugin, no start(): back to OFFBOARD by itself.
                n_ev = len(sim.control.events()[0])
                ob2 = OffboardAsync(d.system)
                await ob2.set_attitude(Attitude(0.0, 0.0, yaw, hover))
                tr = sim.control.wait_for(lambda t: t["mode"] == "OFFBOARD", sim_timeout_s=1.0)
                events, _ = sim.control.events(n_ev)
                cleared = [e for e in events if e["event"] == "failsafe_cleared"]
                assert cleared and cleared[0]["reason"] == "offboard_lost"
                back_s = cleared[0]["since_first_setpoint_s"]
                print(f"back in OFFBOARD {back_s:.3f} s after the first resumed setpoint (PX4 0.023 s)")
                assert back_s < 0.1
                sim.control.sleep_sim(1.0)

                # 5. An explicit Hold (offboard.stop) changes the intention: setpoints streaming
                #    again must NOT take the vehicle back.
                await ob2.stop()
                tr = sim.control.wait_for(lambda t: t["mode"] == "AUTO_LOITER", sim_timeout_s=1.0)
                ob2.destroy()
                ob3 = OffboardAsync(d.system)
                await ob3.set_attitude(Attitude(0.0, 0.0, yaw, hover))
                tr = sim.control.sleep_sim(1.5)
                assert tr["mode"] == "AUTO_LOITER" and tr["user_mode"] == "AUTO_LOITER"

                # 6. COM_OBL_RC_ACT=0 at runtime, no RC: the loss gives the emergency descend,
                #    reported as POSCTL, down to land detection and disarm.
                await d.param.set_param_int("COM_OBL_RC_ACT", 0)
                await ob3.start()
                assert d.truth()["mode"] == "OFFBOARD"
                sim.control.sleep_sim(1.0)
                n_ev = len(sim.control.events()[0])
                ob3.destroy()
                tr = sim.control.wait_for(lambda t: t["failsafe"] is not None, sim_timeout_s=2.0)
                fs = failsafe_events(sim, n_ev)
                assert fs[0]["action"] == "position"
                print(f"offboard loss -> descend after {fs[0]['since_last_setpoint_s']:.3f} s (PX4 {ref0:.3f} s)")
                assert ref0 - 0.04 <= fs[0]["since_last_setpoint_s"] <= ref0 + 0.03, (fs[0], ref0)
                assert tr["mode"] == "POSCTL" and tr["flying"] == "descend"
                await d.wait_mode(FlightMode.POSCTL, 3)
                a = sim.control.sleep_sim(0.5)
                b = sim.control.sleep_sim(1.5)
                vd = (b["pos_ned"][2] - a["pos_ned"][2]) / (b["t_s"] - a["t_s"])
                print(f"emergency descend {vd:.2f} m/s (PX4 mean 0.62)")
                assert 0.4 < vd < 0.9, vd  # PX4: mean 0.62 m/s (MPC_LAND_SPEED 0.7)
                tr = sim.control.wait_for(lambda t: not t["armed"], sim_timeout_s=25.0)
                assert tr["on_ground"] and not tr["crashed"]
                # PX4: at the disarm the nav state returns to the intention, OFFBOARD, on the ground
                assert tr["mode"] == "OFFBOARD"
    asyncio.run(body())


async def _true(v: bool) -> bool:
    return v


async def hover_excursion(d, seconds: float) -> tuple[float, float]:
    """Largest vertical and horizontal distance (truth) from the start over ``seconds`` sim time."""
    tr = d.truth()
    p0, t0 = tr["pos_ned"], tr["t_s"]
    worst_z = worst_xy = 0.0
    while tr["t_s"] - t0 < seconds:
        await asyncio.sleep(0.05)
        tr = d.truth()
        worst_z = max(worst_z, abs(tr["pos_ned"][2] - p0[2]))
        worst_xy = max(worst_xy, dist(tr["pos_ned"][:2], p0[:2]))
    return worst_z, worst_xy


@pytest.mark.timeout(90)
def test_attitude_hover_at_model_hover_thrust_within_0_3_m() -> None:
    """With an exact estimate the vehicle levels its true attitude: the model's hover thrust
    then holds it in place (within 0.3 m for 5 s, all axes)."""
    hover = get_model("sihsim_quadx").hover_command

    async def body() -> None:
        with start_sim(params={"MIS_TAKEOFF_ALT": 2.5}, extra_args=["--estimator", "perfect"]) as sim:
            async with connect(sim) as d:
                await d.takeoff_to_hold()
                sim.control.sleep_sim(2.0)
                yaw = await d.yaw_deg()
                await d.offboard.set_attitude(Attitude(0.0, 0.0, yaw, hover))
                sim.control.sleep_sim(1.0)
                await d.offboard.start()
                assert d.truth()["mode"] == "OFFBOARD"
                worst_z, worst_xy = await hover_excursion(d, 5.0)
                worst = math.hypot(worst_z, worst_xy)
                print(f"hover at thrust {hover:.4f}, exact estimate: max |dz| {worst_z:.3f} m, "
                      f"max horizontal {worst_xy:.3f} m in 5 s")
                assert worst < 0.3, (worst_z, worst_xy)
                assert d.truth()["mode"] == "OFFBOARD"
    asyncio.run(body())
