"""Stick modes with virtual and RC sticks, the pilot taking over, RC loss, a stalled event loop
and an invalid estimate, through real mavsdk and the simulated vehicle."""

from __future__ import annotations

import asyncio
import contextlib
import math

import pytest

from daemon.service import supervisor as S
from tests.service.harness import HOLD, daemon_with_sim, dist

pytestmark = pytest.mark.timeout(300)


class StickClient:
    """Virtual sticks as a joystick client sends them: repeated (5 Hz), since they expire."""

    def __init__(self, h):
        self.h = h
        self.task = None
        self.running = False

    async def set(self, roll=0.0, pitch=0.0, yaw=0.0, throttle=0.5):
        await self.stop()
        await self.h.ok("sticks", roll=roll, pitch=pitch, yaw=yaw, throttle=throttle)
        self.running = True

        async def again():
            while self.running:
                await asyncio.sleep(0.2)
                if self.running:
                    await self.h.ok("sticks", roll=roll, pitch=pitch, yaw=yaw, throttle=throttle)

        self.task = asyncio.create_task(again())

    async def stop(self):
        # A flag as well as cancel(): Python 3.11's asyncio.wait_for (inside h.ctl) can swallow a
        # cancellation that lands as its inner read completes, and the loop then ran on; in CI a
        # roll stick kept being sent for minutes and this await never returned.
        self.running = False
        if self.task is not None:
            self.task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self.task
            self.task = None


async def _engage(h, mode):
    await h.ok("engage", mode=mode)
    await h.until_state(lambda a: a.sv.state == S.State.ENGAGED and a.sv.mode.name == mode, 8.0)


def test_stick_modes_and_pilot_takeover():
    async def main():
        # COM_RCL_EXCEPT=6: PX4 ignores RC loss in OFFBOARD and Hold, so the daemon's own trigger is seen
        async with daemon_with_sim("", params={"COM_RCL_EXCEPT": 6}) as h:
            await h.takeoff(2.0)
            await h.sleep_sim(1.0)
            # record every setpoint sent, to see the mode switch is bumpless
            sent: list[tuple[float, float, float, float]] = []
            orig = h.app.vehicle.send_attitude

            def rec(r, p, y, t):
                sent.append((r, p, y, t))
                return orig(r, p, y, t)

            h.app.vehicle.send_attitude = rec
            await h.sleep_sim(0.5)
            n_before = len(sent)
            # POSCTL with virtual sticks: centred holds, pitch forward flies north, centred stops
            await _engage(h, "POSCTL")
            await h.sleep_sim(0.5)
            # the estimate is noisy (tick-to-tick attitude jitter of several degrees in any
            # mode), so compare the 0.4 s before the switch with the 0.4 s after it
            before, after = sent[n_before - 20:n_before], sent[n_before:n_before + 20]

            def mean(xs, i):
                return sum(x[i] for x in xs) / len(xs)

            def peak(xs, i):
                return max(abs(x[i]) for x in xs)

            d = [abs(mean(after, i) - mean(before, i)) for i in (0, 1, 3)]
            print(f"bumpless AUTO->POSCTL: mean change roll {d[0]:.2f} deg, pitch {d[1]:.2f} deg, thrust {d[2]:.3f}; "
                  f"peak roll/pitch before {peak(before, 0):.1f}/{peak(before, 1):.1f}, after {peak(after, 0):.1f}/{peak(after, 1):.1f} deg")
            assert d[0] < 2.5 and d[1] < 2.5 and d[2] < 0.05  # hover thrust jitters by +-0.04 tick to tick
            assert peak(after, 0) < peak(before, 0) + 4.0 and peak(after, 1) < peak(before, 1) + 4.0
            p0 = (await h.truth())["pos_ned"]
            p1 = (await h.sleep_sim(2.0))["pos_ned"]
            assert dist(p0, p1) < 0.3
            sticks = StickClient(h)
            await sticks.set(pitch=0.5)
            await h.wait_truth(lambda t: t["pos_ned"][0] > p1[0] + 1.5, 6.0)
            # the client stops sending: the sticks expire to centre and the vehicle stops
            await sticks.stop()
            tr = await h.wait_truth(lambda t: math.hypot(t["vel_ned"][0], t["vel_ned"][1]) < 0.2, 8.0)
            assert abs(tr["pos_ned"][2] - p1[2]) < 0.4  # altitude held throughout

            # ALTCTL: throttle up climbs, centre holds the altitude
            await _engage(h, "ALTCTL")
            d0 = (await h.truth())["pos_ned"][2]
            await sticks.set(throttle=0.8)
            await h.wait_truth(lambda t: t["pos_ned"][2] < d0 - 0.8, 6.0)
            await sticks.set(throttle=0.5)
            await h.wait_truth(lambda t: abs(t["vel_ned"][2]) < 0.15, 6.0)
            d1 = (await h.sleep_sim(1.0))["pos_ned"][2]
            d2 = (await h.sleep_sim(1.5))["pos_ned"][2]
            assert abs(d2 - d1) < 0.3

            # MANUAL: roll stick tilts the vehicle; briefly, then back to POSCTL
            await _engage(h, "MANUAL")
            await sticks.set(roll=0.3)
            tr = await h.wait_truth(lambda t: t["euler_deg"][0] > 5.0, 3.0)
            await sticks.stop()
            await _engage(h, "POSCTL")
            tr = await h.wait_truth(lambda t: math.hypot(*t["vel_ned"]) < 0.3, 10.0)
            assert not tr["crashed"]

            # RC sticks: the pilot's transmitter comes on; an engage in POSCTL flies from it
            await h.ok("engage", mode="OFFBOARD")
            await asyncio.to_thread(h.sim.control.rc_connect, True)
            await h.until_state(lambda a: a.last_snap.rc_available, 5.0)
            await _engage(h, "POSCTL")
            e0 = (await h.truth())["pos_ned"][1]
            await asyncio.to_thread(h.sim.control.sticks, 0.5, 0.0, 0.0, 0.5)  # roll right -> east
            await h.wait_truth(lambda t: t["pos_ned"][1] > e0 + 1.0, 6.0)
            await asyncio.to_thread(h.sim.control.sticks, 0.0, 0.0, 0.0, 0.5)
            await h.wait_truth(lambda t: math.hypot(*t["vel_ned"]) < 0.3, 8.0)
            # RC lost while flying a stick mode from it -> failsafe -> Hold
            t0 = (await h.truth())["t_s"]
            await asyncio.to_thread(h.sim.control.rc_lost, True)
            tr = await h.wait_truth(lambda t: t["mode"] == HOLD, 3.0)
            print(f"fs_times rc_lost: -> {tr['mode']} after {tr['t_s'] - t0:.2f} s sim")
            assert h.app.sv.last_failsafe.reason == "rc_lost"
            await asyncio.to_thread(h.sim.control.rc_lost, False)

            # the pilot switches mode: the daemon lets go and does not fight
            await _engage(h, "OFFBOARD")
            await asyncio.to_thread(h.sim.control.mode_switch, "POSCTL")
            await h.until_state(lambda a: a.sv.state == S.State.RELEASED, 4.0)
            assert "pilot" in h.app.sv.released_by
            for _ in range(6):
                tr = await h.sleep_sim(0.5)
                assert tr["mode"] == "POSCTL" and not h.app.sv.commanding
            # and the daemon can be engaged again by command
            await _engage(h, "OFFBOARD")
            assert (await h.truth())["mode"] == "OFFBOARD"
            # the pilot takes it again, then the daemon is stopped: no Hold against the pilot
            await asyncio.to_thread(h.sim.control.mode_switch, "ALTCTL")
            await h.until_state(lambda a: a.sv.state == S.State.RELEASED, 4.0)
            h.app.request_stop()
            await h.until_state(lambda a: a.vehicle._sdk is None, 5.0)
            for _ in range(3):
                tr = await h.sleep_sim(0.5)
                assert tr["mode"] == "ALTCTL", tr["mode"]
    asyncio.run(main())


def test_loop_stall_detected_then_estimate_invalid_lands():
    async def main():
        async with daemon_with_sim() as h:
            await h.takeoff(2.0)
            assert (await h.truth())["mode"] == "OFFBOARD"
            stall_s = h.app.cfg.failsafe.loop_stall_s
            t0 = (await h.truth())["t_s"]
            # Block the event loop (what a bug or a blocking call does: no tick, and MAVSDK would
            # re-send the last setpoint by itself for ever) until the vehicle is in Hold. The
            # watchdog (a thread) must get it there while the loop is still blocked: the wait
            # below is on this very thread, so the loop cannot come back first (event order, not
            # a wall-clock race). Bounded on the SIM clock: loop_stall_s plus 1 s for the mode
            # command's round trip (without the watchdog nothing would ever switch).
            blocked = h.sim.control.wait_for(lambda t: t["mode"] == HOLD, stall_s + 1.0)
            await asyncio.sleep(0)
            events, _ = await asyncio.to_thread(h.sim.control.events)
            hold_t = min(e["t_s"] for e in events if e.get("event") == "mode" and e.get("nav") == HOLD and e["t_s"] >= t0)
            print(f"fs_times loop_stall: Hold {hold_t - t0:.2f} s sim after the last tick (bound loop_stall_s {stall_s} s + 1 s)")
            assert blocked["mode"] == HOLD and hold_t - t0 <= stall_s + 1.0
            await h.until_state(lambda a: a.sv.state == S.State.FAILSAFE, 2.0)
            assert h.app.sv.last_failsafe.reason == "loop_stalled"
            assert h.app.watchdog.trips == 1
            # no silent re-take: the vehicle stays in Hold while the daemon keeps running
            for _ in range(4):
                tr = await h.sleep_sim(0.5)
                assert tr["mode"] == HOLD and not tr["crashed"]
            assert (await h.ok("status"))["state"] == "failsafe"
            await h.ok("engage", mode="OFFBOARD")
            await h.until_state(lambda a: a.sv.state == S.State.ENGAGED, 8.0)
            # estimator declares its position invalid -> Land (Hold needs a position). The sim,
            # like PX4, may refuse both without a position; then the stream has stopped and
            # PX4's own offboard-loss failsafe descends. Either way: down, no crash.
            t0 = (await h.truth())["t_s"]
            await h.inject("estimate_invalid", on=True)
            await h.until_state(lambda a: a.sv.last_failsafe.reason == "estimate_invalid", 2.0)
            assert h.app.sv.last_failsafe.action == "land" and not h.app.sv.commanding
            tr = await h.wait_truth(lambda t: t["mode"] != "OFFBOARD", 3.0)
            print(f"fs_times estimate_invalid: -> {tr['mode']} after {tr['t_s'] - t0:.2f} s sim")
            tr = await h.wait_truth(lambda t: t["on_ground"], 40.0)
            assert not tr["crashed"]
            assert h.app.sv.state in (S.State.FAILSAFE, S.State.STANDBY)
    asyncio.run(main())
