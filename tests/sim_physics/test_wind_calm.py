"""Switching gusts off leaves exactly the mean wind (BENCH found a frozen-in last gust of
up to ~2 m/s acting as a steady wind nobody set)."""

from __future__ import annotations

import json
import math
import random

import pytest

import simphys_flight as F
from daemon.sim.commander import ACCEPTED, Boot
from daemon.sim.control_channel import ControlHandler
from daemon.sim.estimator import EstimatorConfig
from daemon.sim.models import GRAVITY_M_S2
from daemon.sim.params import ParamStore
from daemon.sim.physics import Wind
from daemon.sim.quad import SimQuad
from daemon.sim.runner import Autopilot

pytestmark = pytest.mark.timeout(120)


def _drag_on_a_still_body(q: SimQuad) -> tuple[float, float, float]:
    """Aerodynamic force (N, NED) on the body held still and level in the air with the motors
    off: one physics step, then drag = m (a - g). Zero air speed gives exactly zero."""
    b = q.phys.body
    assert not b.on_ground and b.pd < -1.0
    b.vn = b.ve = b.vd = 0.0
    b.p = b.q = b.r = 0.0
    yaw = math.atan2(2.0 * (b.qw * b.qz + b.qx * b.qy), 1.0 - 2.0 * (b.qy * b.qy + b.qz * b.qz))
    b.qw, b.qx, b.qy, b.qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
    b.u = [0.0, 0.0, 0.0, 0.0]
    q.phys.step((0.0, 0.0, 0.0, 0.0))
    m = q.model.mass_kg
    return (m * b.an, m * b.ae, m * (b.ad - GRAVITY_M_S2))


def _expected_drag(q: SimQuad, air_vel_ned: tuple[float, float, float]) -> tuple[float, float, float]:
    """The model's drag for a body moving at ``air_vel_ned`` relative to the air."""
    m = q.model
    k = m.drag_linear_n_per_m_s + m.drag_quadratic_n_per_m2_s2 * math.sqrt(sum(v * v for v in air_vel_ned))
    return tuple(-k * v for v in air_vel_ned)  # type: ignore[return-value]


@pytest.mark.parametrize("mean_after", [(0.0, 0.0, 0.0), (1.5, -0.5, 0.0)])
@pytest.mark.parametrize("how", ["floats", "Wind"])
def test_gusts_off_leave_exactly_the_new_mean_wind(mean_after, how):
    q = F.airborne(seed=11, wind=Wind((0.0, 3.0, 0.0), gust_m_s=2.0, gust_tau_s=1.0))
    q.run(6.0)  # Hold in gusty wind
    gust = q.phys.body.gust
    assert math.hypot(gust[0], gust[1]) > 0.1, f"test premise: a gust is blowing now, {gust}"
    if how == "floats":
        q.set_wind(*mean_after, gust_m_s=0.0)
    else:
        q.set_wind(Wind(mean_after, gust_m_s=0.0))
    assert q.truth.wind_ned == mean_after  # at once, before any step
    q.run(5.0)  # Hold in the new steady wind
    assert not q.truth.crashed
    assert q.truth.wind_ned == mean_after
    assert q.phys.body.gust == [0.0, 0.0, 0.0]
    # Held still in the air: the drag is that of the mean wind alone (zero in calm air).
    drag = _drag_on_a_still_body(q)
    expected = _expected_drag(q, tuple(-w for w in mean_after))  # type: ignore[arg-type]
    assert drag == pytest.approx(expected, abs=1e-9)
    if mean_after == (0.0, 0.0, 0.0):
        assert drag == (0.0, 0.0, 0.0)


def test_gusts_on_again_start_from_calm_and_blow():
    """Turning gusts back on after calm starts the process from zero and it moves again."""
    q = F.airborne(seed=12, wind=Wind((0.0, 0.0, 0.0), gust_m_s=2.0, gust_tau_s=1.0))
    q.run(3.0)
    q.set_wind(0.0, 0.0, 0.0, 0.0)
    assert q.truth.wind_ned == (0.0, 0.0, 0.0)
    q.set_wind(0.0, 0.0, 0.0, gust_m_s=2.0, gust_tau_s=1.0)
    q.run(3.0)
    assert math.hypot(*q.truth.wind_ned[:2]) > 0.05


def test_a_calm_wind_assigned_to_the_physics_directly_clears_the_gust_on_the_next_step():
    """Code that sets ``phys.wind`` itself (not through set_wind) gets calm air after one step."""
    q = F.airborne(seed=14, wind=Wind((0.0, 0.0, 0.0), gust_m_s=2.0, gust_tau_s=1.0))
    q.run(3.0)
    assert math.hypot(*q.phys.body.gust[:2]) > 0.1, "test premise: a gust is blowing now"
    q.phys.wind = Wind((0.5, 0.0, 0.0))
    q.step()
    assert q.truth.wind_ned == (0.5, 0.0, 0.0)


def _ap_in_gusts() -> tuple[Autopilot, ControlHandler]:
    quad = SimQuad("sihsim_quadx", seed=13, estimator=EstimatorConfig(instant=True))
    ap = Autopilot(quad, ParamStore(), Boot.instant(), random.Random(1))
    h = ControlHandler(ap, lambda: None)
    ap.params.set("MIS_TAKEOFF_ALT", 4.0)
    assert ap.commander.arm(ap.t_s) == ACCEPTED
    assert ap.commander.takeoff(ap.t_s) == ACCEPTED
    for _ in range(int(round(10.0 / ap.dt_s))):
        ap.step()
    out = h.handle_line(json.dumps({"cmd": "inject", "fault": "wind", "n": 0.0, "e": 3.0, "d": 0.0, "gust": 2.0}))
    assert out["ok"], out
    for _ in range(int(round(5.0 / ap.dt_s))):
        ap.step()
    return ap, h


def test_control_channel_wind_with_gust_0_is_exactly_the_new_mean():
    ap, h = _ap_in_gusts()
    g = ap.quad.phys.body.gust
    assert math.hypot(g[0], g[1]) > 0.1, f"test premise: a gust is blowing now, {g}"
    out = h.handle_line(json.dumps({"cmd": "inject", "fault": "wind", "n": 0, "e": 0, "d": 0, "gust": 0}))
    assert out["ok"], out
    for _ in range(int(round(3.0 / ap.dt_s))):
        ap.step()
    tr = h.handle_line(json.dumps({"cmd": "truth"}))
    assert tr["ok"] and not tr["truth"]["crashed"]
    assert ap.quad.truth.wind_ned == (0.0, 0.0, 0.0)
    assert ap.quad.phys.body.gust == [0.0, 0.0, 0.0]
    assert _drag_on_a_still_body(ap.quad) == (0.0, 0.0, 0.0)
