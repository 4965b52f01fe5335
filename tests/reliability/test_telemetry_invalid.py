"""Non-finite or absurd telemetry from the vehicle is invalid input, never flown.

The sim only sends valid values, so the values are corrupted at the vehicle boundary of a
daemon flying the sim over real MAVLink: the odometry decoders (``daemon.vehicle.telemetry``;
the attitude is ODOMETRY.q) are wrapped so that what MAVSDK delivered arrives altered. PX4 (the sim) keeps its own valid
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


def _scaled_q(q: list[float]) -> list[float]:
    return [c * 1.3 for c in q]  # same rotation, norm 1.3: not a unit quaternion


def _nan_q(q: list[float]) -> list[float]:
    return [math.nan] * 4


async def _attitude_case(h: Any, name: str, fn: Callable[[list[float]], list[float]], monkeypatch: Any) -> str | None:
    """The attitude comes from ODOMETRY.q (ATTITUDE_QUATERNION is switched off on the daemon's
    link): corrupt the q field of every ODOMETRY MAVSDK delivers."""
    orig = tm.decode_odometry
    on = {"on": False, "n": 0}

    def decode(fields: dict[str, Any]) -> tm.Odometry:
        on["n"] += 1
        if on["on"]:
            fields = dict(fields, q=fn([float(c) for c in fields.get("q", [math.nan] * 4)]))
        return orig(fields)

    monkeypatch.setattr(tm, "decode_odometry", decode)
    tr0 = await now_sim(h)
    track = Track(p0=list(tr0["pos_ned"]))
    on["on"] = True
    tr = await until_truth(h, lambda t: t["mode"] != "OFFBOARD", 3.0, track)
    left = not h.app.sv.commanding
    reason = h.app.sv.last_failsafe.reason if h.app.sv.last_failsafe else None
    on["on"] = False
    n_off = on["n"]
    await braked(h, track)
    problem = None
    if tr is None or not left:
        problem = (f"{name}: flown for 3 s sim without a failsafe (daemon {h.app.sv.state.value}, "
                   f"ground truth moved {track.max_dev_m:.2f} m, modes {track.modes})")
    elif track.crashed:
        problem = f"{name}: crash"
    elif reason != "attitude_invalid":
        problem = f"{name}: failsafe {reason}, not attitude_invalid"
    print(f"telemetry {name}: daemon {h.app.sv.state.value} reason={reason} modes={track.modes} dev={track.max_dev_m:.2f} m")
    # clean samples again (a few of them, and a tick since) before engaging again
    await h.until_state(lambda a: on["n"] > n_off + 3 and a.last_snap is not None and a.last_snap.q_ned_frd is not None
                        and a.last_snap.att_age_s < 0.2, 5.0)
    await h.sleep_sim(0.2)
    monkeypatch.setattr(tm, "decode_odometry", orig)
    if h.app.sv.state != S.State.ENGAGED:
        await reengage(h)
    return problem


def test_nonfinite_and_absurd_telemetry_is_not_flown(monkeypatch):
    problems: list[str] = []

    async def main() -> None:
        async with daemon_with_sim() as h:
            await hover(h)
            for name, fn in (("attitude quaternion norm 1.3", _scaled_q), ("attitude quaternion NaN", _nan_q)):
                p = await _attitude_case(h, name, fn, monkeypatch)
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
