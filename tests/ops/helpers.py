"""Shared waits for the ops tests (bounded in sim time or by a generous wall bound)."""

from __future__ import annotations

import time
from typing import Any

from daemon.sim.testing import SimHandle
from tests.service.harness import DaemonProc


def takeoff_settled(st: dict[str, Any]) -> bool:
    """The daemon's own view: its take-off task is done and its estimate is within 0.15 m of the
    target height. (The estimate may read a few tenths off the truth in height, so a truth
    altitude threshold can sit on the wrong side of where the vehicle really settles.)"""
    sp = st.get("setpoint") or {}
    pos, target = st.get("position_ned"), sp.get("pos_sp_ned")
    if st.get("state") != "engaged" or sp.get("kind") != "takeoff" or not sp.get("auto_done") or not pos or not target:
        return False
    return target[2] is not None and abs(float(pos[2]) - float(target[2])) < 0.15


def wait_takeoff(d: DaemonProc, sim: SimHandle, ground_d: float, alt_m: float, sim_timeout_s: float = 25.0) -> dict[str, Any]:
    """After a takeoff command: wait until the daemon has settled at its target and the truth is
    clearly up and still vertically; returns the truth."""
    t_end = sim.control.truth()["t_s"] + sim_timeout_s
    wall_end = time.monotonic() + 3.0 * sim_timeout_s + 20.0
    while True:
        st = d.ctl("status")["state"]
        tr = sim.control.truth()
        assert not tr["crashed"], tr
        if takeoff_settled(st) and ground_d - tr["pos_ned"][2] > 0.5 * alt_m and abs(tr["vel_ned"][2]) < 0.2:
            return tr
        assert tr["t_s"] < t_end and time.monotonic() < wall_end, f"take-off not settled in {sim_timeout_s} s sim: {st['state']} {st['setpoint']} truth {tr['pos_ned']}"
        time.sleep(0.1)
