"""Non-finite or absurd telemetry from the vehicle is invalid input, never flown.

The sim only sends valid values, so the values are corrupted at the vehicle boundary of a
daemon flying the sim over real MAVLink: the attitude slot (``Vehicle.att``, written by the
attitude_quaternion callback) and the odometry decoders (``daemon.vehicle.telemetry``) are
wrapped so that what MAVSDK delivered arrives altered. PX4 (the sim) keeps its own valid
estimate, so a failsafe hands the vehicle to a Hold/Land that works; the ground truth tells
whether the daemon flew the bad values.

One flight, three cases in turn; every case is judged and all failures are reported together.
"""

from __future__ import annotations

import asyncio
import math
from typing import Any, Callable

import numpy as np
import pytest

from daemon.service import supervisor as S
from daemon.vehicle import telemetry as tm
from tests.reliability.matrix import HOLD, LAND, Track, braked, hover, now_sim, reengage, until_truth
from tests.service.harness import daemon_with_sim

pytestmark = pytest.mark.timeout(240)


class CorruptLatest(tm.Latest):
    """A ``Latest`` slot that alters every value put into it while ``on``."""

    __slots__ = ("fn", "on")

    def __init__(self, fn: Callable[[Any], Any]) -> None:
        super().__init__()
        self.fn = fn
        self.on = False

    def put(self, value: Any, t_mono: float | None = None) -> None:
        super().put(self.fn(value) if self.on else value, t_mono)


def _scaled_q(v: Any) -> Any:
    q, t = v
    return (np.asarray(q) * 1.3, t)  # same rotation, norm 1.3: not a unit quaternion


def _nan_q(v: Any) -> Any:
    q, t = v
    return (np.full(4, np.nan), t)


async def _attitude_case(h: Any, name: str, fn: Callable[[Any], Any]) -> str | None:
    slot = CorruptLatest(fn)
    slot.put(*h.app.vehicle.att.get())
    h.app.vehicle.att = slot
    tr0 = await now_sim(h)
    track = Track(p0=list(tr0["pos_ned"]))
    slot.on = True
    tr = await until_truth(h, lambda t: t["mode"] != "OFFBOARD", 3.0, track)
    left = not h.app.sv.commanding
    reason = h.app.sv.last_failsafe.reason if h.app.sv.last_failsafe else None
    slot.on = False
    n_off = slot.count
    await braked(h, track)
    problem = None
    if tr is None or not left:
        problem = (f"{name}: flown for 3 s sim without a failsafe (daemon {h.app.sv.state.value}, "
                   f"ground truth moved {track.max_dev_m:.2f} m, modes {track.modes})")
    elif track.crashed:
        problem = f"{name}: crash"
    print(f"telemetry {name}: daemon {h.app.sv.state.value} reason={reason} modes={track.modes} dev={track.max_dev_m:.2f} m")
    # clean samples again (a few of them, and a tick since) before engaging again
    await h.until_state(lambda a: slot.count > n_off + 3 and a.last_snap is not None and a.last_snap.att_age_s < 0.2, 5.0)
    await h.sleep_sim(0.2)
    if h.app.sv.state != S.State.ENGAGED:
        await reengage(h)
    return problem


def test_nonfinite_and_absurd_telemetry_is_not_flown(monkeypatch):
    problems: list[str] = []

    async def main() -> None:
        async with daemon_with_sim() as h:
            await hover(h)
            for name, fn in (("attitude quaternion norm 1.3", _scaled_q), ("attitude quaternion NaN", _nan_q)):
                p = await _attitude_case(h, name, fn)
                if p:
                    problems.append(p)

            # NaN position in every odometry sample that arrives (fresh, so not stale)
            orig_odom, orig_lpn = tm.decode_odometry, tm.decode_local_position_ned

            def nan_pos(dec: Callable[..., tm.Odometry]) -> Callable[..., tm.Odometry]:
                def f(fields: dict[str, Any]) -> tm.Odometry:
                    od = dec(fields)
                    return tm.Odometry(od.t_s, np.array([math.nan, od.pos_ned[1], od.pos_ned[2]]), od.vel_ned, od.q_ned_frd, od.reset_counter, od.quality)
                return f

            tr0 = await now_sim(h)
            track = Track(p0=list(tr0["pos_ned"]))
            monkeypatch.setattr(tm, "decode_odometry", nan_pos(orig_odom))
            monkeypatch.setattr(tm, "decode_local_position_ned", nan_pos(orig_lpn))
            tr = await until_truth(h, lambda t: t["mode"] in (LAND, HOLD), 2.0, track)
            fs = h.app.sv.last_failsafe
            print(f"telemetry NaN north position: reason={fs.reason if fs else None} modes={track.modes}")
            if tr is None or h.app.sv.commanding:
                problems.append(f"NaN position: flown for 2 s sim (modes {track.modes})")
            elif fs is None or fs.reason != "estimate_invalid" or fs.action != "land":
                problems.append(f"NaN position: failsafe {fs}")
            tr = await until_truth(h, lambda t: t["on_ground"], 40.0, track)
            if tr is None or track.crashed:
                problems.append(f"NaN position: not landed safely (modes {track.modes}, crashed={track.crashed})")

    asyncio.run(main())
    assert not problems, "\n".join(problems)
