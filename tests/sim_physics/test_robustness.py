"""Any sequence of flight-stack inputs and faults keeps the vehicle's state finite and its
ground rules intact (never below the floor, motors in [0, 1])."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from daemon.sim.estimator import EstimatorConfig
from daemon.sim.onboard import quat_from_euler
from daemon.sim.quad import SimQuad

NAN = float("nan")
angle = st.floats(-math.pi, math.pi)
small = st.floats(-20.0, 20.0)
maybe = st.one_of(st.just(NAN), small)

action = st.one_of(
    st.tuples(st.just("attitude"), angle, angle, angle, st.floats(0.0, 1.0)),
    st.tuples(st.just("rates"), small, small, small, st.floats(0.0, 1.0)),
    st.tuples(st.just("position"), maybe, maybe, maybe, maybe),
    st.tuples(st.just("hold")),
    st.tuples(st.just("takeoff"), st.floats(0.5, 20.0)),
    st.tuples(st.just("land")),
    st.tuples(st.just("rtl"), st.floats(0.0, 30.0)),
    st.tuples(st.just("descend")),
    st.tuples(st.just("sticks"), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(0, 1)),
    st.tuples(st.just("arm"), st.booleans()),
    st.tuples(st.just("wind"), small, small, st.floats(0.0, 3.0)),
    st.tuples(st.just("motor"), st.integers(0, 3), st.floats(0.0, 1.0)),
    st.tuples(st.just("jump"), small, small, small, st.booleans()),
    st.tuples(st.just("freeze"), st.booleans()),
    st.tuples(st.just("valid"), st.booleans()),
    st.tuples(st.just("battery"), st.floats(0.0, 1.0)),
)


def _apply(q: SimQuad, a: tuple) -> None:
    k = a[0]
    if k == "attitude":
        q.fly_attitude(quat_from_euler(a[1], a[2] / 2.0, a[3]), a[4])
    elif k == "rates":
        q.fly_attitude(None, a[4], (a[1], a[2], a[3]))
    elif k == "position":
        q.fly_position((a[1], a[2], -abs(a[3]) if a[3] == a[3] else NAN), (a[4], NAN, NAN), None, a[1] / 10.0 if a[1] == a[1] else NAN)
    elif k == "hold":
        q.fly_hold()
    elif k == "takeoff":
        q.fly_takeoff(a[1])
    elif k == "land":
        q.fly_land()
    elif k == "rtl":
        q.fly_rtl(q.home_ned, a[1])
    elif k == "descend":
        q.fly_descend()
    elif k == "sticks":
        q.fly_sticks(a[1:])
    elif k == "arm":
        q.set_armed(a[1])
    elif k == "wind":
        q.set_wind(a[1], a[2], 0.0, a[3])
    elif k == "motor":
        q.fail_motor(a[1], a[2])
    elif k == "jump":
        q.jump_estimate(a[1], a[2], a[3], a[4])
    elif k == "freeze":
        q.freeze_estimate(a[1])
    elif k == "valid":
        q.set_estimate_valid(a[1])
    elif k == "battery":
        q.kill_battery(a[1])


# Derandomized (same examples every run: no flakes) and no shrinking (bounded run time).
@settings(max_examples=25, deadline=None, derandomize=True, phases=[Phase.explicit, Phase.generate],
          suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 1000), st.lists(st.tuples(action, st.floats(0.05, 1.5)), min_size=1, max_size=6))
def test_any_input_sequence_keeps_the_state_finite(seed, plan):
    q = SimQuad("sihsim_quadx", seed=seed, estimator=EstimatorConfig(instant=True))
    q.set_armed(True)
    q.fly_takeoff(3.0)
    q.run(4.0)
    for a, dur in plan:
        _apply(q, a)
        for _ in range(int(dur / q.dt_s)):
            q.step()
            tr = q.truth
            assert tr.pos_ned[2] <= 0.0
            assert all(0.0 <= m <= 1.0 for m in tr.motors)
        vals = (*tr.pos_ned, *tr.vel_ned, *tr.q_ned_frd, *tr.omega_frd, q.thrust_sp, *q.q_sp)
        assert all(math.isfinite(v) for v in vals), (a, vals)
        e = q.estimate
        assert all(math.isfinite(v) for v in (*e.pos_ned, *e.vel_ned, *e.q_ned_frd))
