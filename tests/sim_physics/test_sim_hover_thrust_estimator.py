"""The simulated vehicle's hover-thrust estimator is PX4's filter (mc_hover_thrust_estimator's
zero-order Kalman filter with PX4's default noise), not a fast low-pass: on real PX4 SITL a +20 %
mass left PX4's estimate 6-9 % off after 5 s (docs/SIM_FIDELITY.md)."""

import random

from daemon.control.hover_thrust_estimator import hte_init, hte_step
from daemon.sim.onboard import HoverThrustEstimator


def test_sim_hte_runs_px4s_filter_with_px4s_defaults():
    rng = random.Random(7)
    sim = HoverThrustEstimator(0.49)
    ref = hte_init(0.49, 0.1)
    dt = 0.004
    for k in range(5000):
        thrust = 0.49 if k < 1000 else 0.588  # +20 % mass after 4 s, the thrust holding it
        acc_d = rng.gauss(0.0, 0.8)
        sim.update(thrust, acc_d, 0.0, dt)
        ref = hte_step(ref, -acc_d, thrust, dt, 0.0036, 3.0)
        if ref.valid:
            assert sim.value == min(0.9, max(0.1, ref.hover))
    assert 0.55 < sim.value < 0.588  # on its way, not there: PX4's filter is slow by design


def test_sim_hte_ignores_climbs_and_restarts_on_mpc_thr_hover():
    sim = HoverThrustEstimator(0.5)
    sim.update(0.8, -3.0, -2.5, 0.004)  # climbing faster than 2 m/s: no update
    assert sim.value == 0.5
    sim.value = 0.42
    assert sim.value == 0.42
    sim.update(0.42, 0.0, 0.0, 0.004)
    assert abs(sim.value - 0.42) < 1e-6
