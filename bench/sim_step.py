"""Cost of one SimQuad.step() (4 ms of sim time) on this machine, in a Hold hover and in an
attitude-offboard hover with the default (noisy) estimator.

Prints per-scenario lines and, last, ``sim_step_us median=... p99=...`` over both.
Usage: python bench/sim_step.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import statistics
import time

from daemon.sim.onboard import quat_from_euler
from daemon.sim.quad import SimQuad


def _airborne(model: str) -> SimQuad:
    q = SimQuad(model, seed=1)
    q.run(2.0)
    q.set_armed(True)
    q.fly_hold()
    q.run(1.0)
    q.fly_takeoff(5.0)
    for _ in range(int(20 / q.dt_s)):
        if q.auto_done:
            break
        q.step()
    q.fly_hold()
    q.run(2.0)
    return q


def _measure(q: SimQuad, n: int, attitude: bool) -> list[float]:
    out = []
    perf = time.perf_counter_ns
    qsp = quat_from_euler(0.0, 0.0, q.estimate.yaw_rad)
    for i in range(n):
        if attitude and i % 5 == 0:  # a 50 Hz setpoint stream, as the daemon sends
            q.fly_attitude(qsp, q.hover_thrust)
        t0 = perf()
        q.step()
        out.append((perf() - t0) / 1000.0)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=20.0, help="sim seconds per scenario")
    ap.add_argument("--model", default="sihsim_quadx")
    args = ap.parse_args()
    n = int(args.seconds / 0.004)
    all_us: list[float] = []
    for name, attitude in (("hold", False), ("attitude_offboard", True)):
        q = _airborne(args.model)
        us = _measure(q, n, attitude)
        us.sort()
        all_us += us
        print(f"{name}: steps={n} median_us={statistics.median(us):.1f} p99_us={us[int(0.99 * len(us))]:.1f} max_us={us[-1]:.1f}")
    all_us.sort()
    med = statistics.median(all_us)
    p99 = all_us[int(0.99 * len(all_us))]
    print(f"cpu_fraction_at_250hz={med * 250 / 1e6:.3f}")
    print(f"sim_step_us median={med:.1f} p99={p99:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
