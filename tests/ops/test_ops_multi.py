"""Two simulated vehicles and two daemons side by side on one host (the offboardd@N setup):
each daemon flies its own vehicle, judged by that vehicle's own ground truth.

Every process has its own free ports (start_sim) and its own socket and config (daemon_process);
the targets differ per vehicle so a cross-wired daemon (both flying one vehicle, or commands
reaching the wrong one) cannot pass."""

from __future__ import annotations

import contextlib
import math

import pytest

from daemon.sim.testing import start_sim
from tests.ops.helpers import wait_takeoff
from tests.service.harness import daemon_process, dist

pytestmark = pytest.mark.timeout(240)

# The daemon flies its estimate: ~0.1 m off the truth horizontally, up to a few tenths vertically.
ARRIVED_XY_M = 0.3
ARRIVED_Z_M = 0.5


def off(p, q) -> tuple[float, float]:
    """Horizontal and vertical distance."""
    return math.hypot(p[0] - q[0], p[1] - q[1]), abs(p[2] - q[2])


def at(p, q, slack: float = 0.0) -> bool:
    xy, z = off(p, q)
    return xy < ARRIVED_XY_M + slack and z < ARRIVED_Z_M + slack


def test_two_sims_two_daemons_fly_side_by_side(tmp_path):
    plan = {  # per vehicle: take-off altitude, goto offset from the ground position (n, e, up)
        "a": (2.0, (3.0, 1.0, 2.0)),
        "b": (3.0, (-1.0, -2.5, 3.0)),
    }
    with contextlib.ExitStack() as stack:
        sims = {k: stack.enter_context(start_sim(seed=i + 1)) for i, k in enumerate(plan)}
        assert sims["a"].mavlink_port != sims["b"].mavlink_port
        daemons = {}
        for k, sim in sims.items():
            (tmp_path / k).mkdir()
            daemons[k] = stack.enter_context(daemon_process(sim, tmp=str(tmp_path / k)))
        assert daemons["a"].sock != daemons["b"].sock
        for d in daemons.values():
            d.wait_ready(lambda s: s["connected"] and s["state"] == "standby" and s["flight_mode"] != "UNKNOWN")
        ground = {k: sims[k].control.truth()["pos_ned"] for k in plan}

        # both take off at the same time
        for k, (alt, _) in plan.items():
            rep = daemons[k].ctl("takeoff", alt_m=alt)
            assert rep["ok"], (k, rep)
        for k, (alt, _) in plan.items():
            tr = wait_takeoff(daemons[k], sims[k], ground[k][2], alt)
            assert not tr["crashed"] and tr["mode"] == "OFFBOARD"
            print(f"{k}: airborne at {ground[k][2] - tr['pos_ned'][2]:.2f} m")

        # both fly a goto at the same time, to different places
        target = {}
        for k, (_, (n, e, up)) in plan.items():
            g = ground[k]
            target[k] = (g[0] + n, g[1] + e, g[2] - up)
            rep = daemons[k].ctl("goto", n=target[k][0], e=target[k][1], d=target[k][2])
            assert rep["ok"], (k, rep)
        for k in plan:
            tr = sims[k].control.wait_for(lambda t: at(t["pos_ned"], target[k]) and math.hypot(*t["vel_ned"]) < 0.15, 20.0)
            print(f"{k}: arrived; true position off its target by (horizontal, vertical) {off(tr['pos_ned'], target[k])}")
            assert tr["mode"] == "OFFBOARD" and not tr["crashed"]
        for k in plan:
            # each still sits at its own target, and each daemon reports its own vehicle
            other = "b" if k == "a" else "a"
            tr = sims[k].control.truth()
            assert at(tr["pos_ned"], target[k], slack=0.1)
            assert dist(tr["pos_ned"], target[other]) > 2.0
            st = daemons[k].ctl("status")["state"]
            assert st["state"] == "engaged" and st["last_failsafe"] is None, st
            assert dist(st["position_ned"], tr["estimate"]["pos_ned"]) < 0.3, (st["position_ned"], tr["estimate"]["pos_ned"])
