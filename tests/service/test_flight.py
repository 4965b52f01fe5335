"""Flights through real mavsdk and the built-in simulated vehicle, judged by ground truth.

Margins: the sim's estimate is biased and wanders (like EKF2: ~0.1 m horizontally, up to a few
tenths vertically), and the daemon flies the estimate, so position checks against absolute
targets allow 0.3 m; hover is judged by the spread of the true position while holding.
"""

from __future__ import annotations

import asyncio
import math

import pytest

from daemon.service import supervisor as S
from tests.service.harness import HOLD, daemon_with_sim, dist

pytestmark = pytest.mark.timeout(300)


async def _arrive(h, target, sim_timeout_s: float):
    """Wait until the vehicle is within 0.3 m of target and nearly stopped; return truth."""
    return await h.wait_truth(lambda t: dist(t["pos_ned"], target) < 0.3 and math.hypot(*t["vel_ned"]) < 0.15, sim_timeout_s)


def test_takeoff_hover_goto_waypoints_velocity_expiry_land():
    async def main():
        async with daemon_with_sim() as h:
            g = (await h.truth())["pos_ned"]
            await h.takeoff(2.0)
            # hover: spread of the true position over 3 s while the daemon holds
            await h.sleep_sim(1.0)
            samples = []
            for _ in range(15):
                samples.append((await h.sleep_sim(0.2))["pos_ned"])
            mean = [sum(p[i] for p in samples) / len(samples) for i in range(3)]
            spread = max(dist(p, mean) for p in samples)
            print(f"hover spread {spread:.3f} m, height {g[2] - mean[2]:.2f} m")
            assert spread < 0.2
            assert abs((g[2] - mean[2]) - 2.0) < 0.35

            # goto
            target = (3.0, 1.0, g[2] - 2.5)
            await h.ok("goto", n=target[0], e=target[1], d=target[2])
            tr = await _arrive(h, target, 20.0)
            print("goto error", dist(tr["pos_ned"], target))
            assert (await h.ok("status"))["setpoint"]["kind"] == "goto"

            # waypoints
            pts = [[3.0, -1.0, g[2] - 2.0, None], [0.5, 0.0, g[2] - 2.0, None]]
            await h.ok("waypoints", points=pts)
            await h.wait_truth(lambda t: dist(t["pos_ned"], pts[0][:3]) < 0.6, 20.0)  # passes the first
            tr = await _arrive(h, pts[1][:3], 20.0)
            assert not tr["crashed"]

            # velocity with a time to live: moves, then expires -> failsafe -> PX4 Hold
            n0 = (await h.truth())["pos_ned"][0]
            await h.ok("velocity", vn=1.0, ve=0.0, vd=0.0, ttl_s=1.5)
            tr = await h.wait_truth(lambda t: t["pos_ned"][0] > n0 + 0.5, 5.0)
            assert tr["mode"] == "OFFBOARD"
            await h.until_state(lambda a: a.sv.state == S.State.FAILSAFE, 5.0)
            assert h.app.sv.last_failsafe.reason == "setpoint_expired"
            tr = await h.wait_truth(lambda t: t["mode"] == HOLD, 3.0)
            assert not tr["crashed"]

            # re-engage, then land with the daemon's own land task
            await h.sleep_sim(2.0)
            await h.ok("engage", mode="OFFBOARD")
            await h.until_state(lambda a: a.sv.state == S.State.ENGAGED, 6.0)
            await h.ok("land")
            tr = await h.wait_truth(lambda t: t["on_ground"] and not t["armed"], 30.0)
            assert not tr["crashed"]
            await h.until_state(lambda a: not a.sv.commanding, 5.0)
    asyncio.run(main())


def test_follow_target(tmp_path):
    async def main():
        # the vehicle's offboard-loss action is not Hold: the daemon says so at start-up
        async with daemon_with_sim(params={"COM_OBL_RC_ACT": 0}, flight_log_dir=str(tmp_path)) as h:
            await h.until_state(lambda a: bool(a.param_warnings), 10.0)
            warns = (await h.ok("status"))["vehicle_warnings"]
            assert [w for w in warns if w["event"] == "px4_offboard_loss_action_not_hold" and w["COM_OBL_RC_ACT"] == 0], warns
            g = (await h.truth())["pos_ned"]
            await h.takeoff(2.0)
            # a target walking east at 1 m/s, updates at 5 Hz (sim time), offset 1 m north of it
            tr = await h.truth()
            start = tr["pos_ned"]
            t0 = tr["t_s"]
            errs = []
            while True:
                tr = await h.truth()
                el = tr["t_s"] - t0
                if el > 8.0:
                    break
                target = (start[0] - 1.0, start[1] + 1.0 * el, g[2] - 2.0)
                await h.ok("follow", n=target[0], e=target[1], d=target[2], vn=0.0, ve=1.0, vd=0.0, offset=[1.0, 0.0, 0.0])
                if el > 5.0:  # settled behind the target: judged on truth against target + offset
                    want = (target[0] + 1.0, target[1], target[2])
                    errs.append(dist(tr["pos_ned"], want))
                await h.sleep_sim(0.2)
            print(f"follow: max error {max(errs):.2f} m over the last 3 s, mean {sum(errs) / len(errs):.2f} m")
            assert errs and max(errs) < 0.6
            assert h.app.sv.state == S.State.ENGAGED
            # updates stop: the follow setpoint expires (failsafe.setpoint_ttl_s) -> Hold
            await h.until_state(lambda a: a.sv.state == S.State.FAILSAFE, 5.0)
            assert h.app.sv.last_failsafe.reason == "setpoint_expired"
            tr = await h.wait_truth(lambda t: t["mode"] == HOLD, 3.0)
            assert not tr["crashed"]
    asyncio.run(main())
    # the engaged flight left a ULog that reads back, and replaying the law over it reproduces
    # what was flown (the daemon fed the law only what it logged)
    from daemon.flightlog.reader import load_flight
    from daemon.flightlog.replay import replay

    logs = sorted(tmp_path.glob("offboardd-*.ulg"))
    assert len(logs) == 1, logs
    fl = load_flight(logs[0])
    assert fl.n_ticks > 300
    assert any(e.kind == "failsafe" and e.fields.get("reason") == "setpoint_expired" for e in fl.events)
    res = replay(fl)
    print("replay identical:", res.identical)
    assert res.identical
