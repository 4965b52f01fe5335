"""Cost of one SimQuad.step() (4 ms of sim time) on this machine, in a Hold hover and in an
attitude-offboard hover with the default (noisy) estimator.

Prints per-scenario lines and, last, ``sim_step_us median=... p99=... cpu_mean=...`` over both
(wall-clock median/p99 per step, and the mean CPU time per step, which ignores preemption).
Usage: python bench/sim_step.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import os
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


def _measure(q: SimQuad, n: int, attitude: bool) -> tuple[list[float], float]:
    """Wall time of each step (us) and the mean CPU time per step (us). On a shared machine the
    wall-time tail includes preemption (the scheduler's ~4 ms slices); CPU time does not."""
    out = []
    perf = time.perf_counter_ns
    qsp = quat_from_euler(0.0, 0.0, q.estimate.yaw_rad)
    c0 = time.process_time_ns()
    for i in range(n):
        if attitude and i % 5 == 0:  # a 50 Hz setpoint stream, as the daemon sends
            q.fly_attitude(qsp, q.hover_thrust)
        t0 = perf()
        q.step()
        out.append((perf() - t0) / 1000.0)
    return out, (time.process_time_ns() - c0) / 1000.0 / n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=20.0, help="sim seconds per scenario")
    ap.add_argument("--model", default="sihsim_quadx")
    args = ap.parse_args()
    n = int(args.seconds / 0.004)
    all_us: list[float] = []
    cpu = []
    for name, attitude in (("hold", False), ("attitude_offboard", True)):
        q = _airborne(args.model)
        us, cpu_us = _measure(q, n, attitude)
        cpu.append(cpu_us)
        us.sort()
        all_us += us
        print(f"{name}: steps={n} median_us={statistics.median(us):.1f} p90_us={us[int(0.90 * len(us))]:.1f} "
              f"p99_us={us[int(0.99 * len(us))]:.1f} max_us={us[-1]:.1f} cpu_mean_us={cpu_us:.1f}")
    all_us.sort()
    med = statistics.median(all_us)
    p99 = all_us[int(0.99 * len(all_us))]
    cpu_mean = sum(cpu) / len(cpu)
    print(f"load_avg_1min={os.getloadavg()[0]:.2f} cores={os.cpu_count()}")
    print(f"cpu_fraction_at_250hz={cpu_mean * 250 / 1e6:.3f}")
    print(f"sim_step_us median={med:.1f} p99={p99:.1f} cpu_mean={cpu_mean:.1f} model={args.model}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
