"""Helpers that fly the pure SimQuad for the sim_physics tests (no MAVLink, no processes)."""

from __future__ import annotations

import math
from typing import Callable, Sequence

from daemon.sim.estimator import EstimatorConfig
from daemon.sim.onboard import euler_from_quat, quat_from_euler
from daemon.sim.quad import SimQuad

NAN = float("nan")


def airborne(model: str = "sihsim_quadx", seed: int = 0, estimator: EstimatorConfig | None = None,
             alt_m: float = 5.0, settle_s: float = 3.0, **kw) -> SimQuad:
    """A vehicle that took off with PX4's own take-off and sits in Hold at ``alt_m``."""
    q = SimQuad(model, seed=seed, estimator=estimator if estimator is not None else EstimatorConfig.perfect(), **kw)
    q.run(2.0)
    q.set_armed(True)
    q.fly_hold()
    q.run(1.0)
    q.fly_takeoff(alt_m)
    for _ in range(int(20.0 / q.dt_s)):
        if q.auto_done:
            break
        q.step()
    assert q.auto_done, "take-off did not finish"
    q.fly_hold()
    q.run(settle_s)
    return q


def replay_attitude(q: SimQuad, cmds: Sequence[tuple[float, float, float, float, float]], t_from: float,
                    t_to: float, latency_s: float = 0.004) -> tuple[list[float], list[tuple]]:
    """Replay PX4 ``cmd`` rows (t_sim, roll_deg, pitch_deg, yaw_deg, thrust) from ``t_from`` to
    ``t_to`` (trace time) as attitude offboard, yaw relative to the vehicle's heading now.
    Returns the trace-time axis and the truth at every step."""
    off = q.truth.t_s - t_from
    yaw0 = q.estimate.yaw_rad
    i = next(k for k, c in enumerate(cmds) if c[0] >= t_from)
    t_axis: list[float] = []
    truths: list = []
    while q.truth.t_s - off < t_to:
        tt = q.truth.t_s - off
        while i < len(cmds) and cmds[i][0] + latency_s <= tt:
            _, r, p, y, th = cmds[i]
            q.fly_attitude(quat_from_euler(math.radians(r), math.radians(p), yaw0 + math.radians(y)), th)
            i += 1
        q.step()
        t_axis.append(q.truth.t_s - off)
        truths.append(q.truth)
    return t_axis, truths


def euler_deg(truth) -> tuple[float, float, float]:
    r, p, y = euler_from_quat(truth.q_ned_frd)
    return math.degrees(r), math.degrees(p), math.degrees(y)


def run_until(q: SimQuad, cond: Callable[[SimQuad], bool], timeout_s: float) -> float:
    """Step until ``cond(q)``; returns the sim time it took (raises on timeout)."""
    t0 = q.truth.t_s
    for _ in range(int(timeout_s / q.dt_s)):
        if cond(q):
            return q.truth.t_s - t0
        q.step()
    raise AssertionError(f"condition not reached within {timeout_s} s of sim time")


def level(q: SimQuad) -> tuple[float, float, float, float]:
    return quat_from_euler(0.0, 0.0, q.estimate.yaw_rad)
