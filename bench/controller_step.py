"""Time one full PositionController.update in POSCTL and OFFBOARD (median and p99, us).

The vehicle states are pre-generated (a hovering vehicle with small noise, so every branch of
the flying path runs); only ``update`` is timed, each call on two clocks:
- the thread's CPU time (CLOCK_THREAD_CPUTIME_ID): what one update costs, not counting the
  time the scheduler gives other processes -- on a shared machine the wall-clock p99 mostly
  measures the neighbours' load;
- wall clock (perf_counter), printed beside it.
Last line: ``controller_step_us median=... p99=...`` (CPU time, the worse of the two modes),
then ``wall_median``/``wall_p99`` and the per-mode figures.
Usage: python bench/controller_step.py [--steps 100000]
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import time

import numpy as np

from daemon.control.controller import PositionController
from daemon.control.params import ControlParams
from daemon.control.types import ControlInput, Mode, OffboardSetpoint, Sticks, VehicleState


def _states(n: int, seed: int = 1) -> list[VehicleState]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        pos = np.array([0.0, 0.0, -5.0]) + rng.normal(0, 0.05, 3)
        vel = rng.normal(0, 0.1, 3)
        yaw = 0.3 + rng.normal(0, 0.01)
        q = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
        out.append(VehicleState(t_s=i * 0.01, pos_ned=pos, vel_ned=vel, q_ned_frd=q, yaw_rad=yaw, armed=True))
    return out


def _run(inputs: ControlInput, steps: int, states: list[VehicleState]) -> np.ndarray:
    c = PositionController(ControlParams(drag_lin_xy=0.3))
    # get airborne first (spool-up and takeoff ramp), untimed
    for i in range(600):
        c.update(states[i % len(states)], ControlInput(Mode.OFFBOARD, offboard=OffboardSetpoint(pos_ned=np.array([0.0, 0.0, -5.0]))), 0.01)
    cpu = np.empty(steps)
    wall = np.empty(steps)
    n = len(states)
    wclock, cclock = time.perf_counter_ns, time.thread_time_ns
    gc.disable()
    try:
        for i in range(steps):
            s = states[i % n]
            w0, c0 = wclock(), cclock()
            c.update(s, inputs, 0.01)
            c1, w1 = cclock(), wclock()
            cpu[i] = c1 - c0
            wall[i] = w1 - w0
    finally:
        gc.enable()
    return cpu / 1000.0, wall / 1000.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=100_000)
    args = ap.parse_args()
    states = _states(1000)
    cases = {
        "posctl": ControlInput(Mode.POSCTL, sticks=Sticks(0.2, 0.3, 0.0, 0.5)),
        "offboard": ControlInput(
            Mode.OFFBOARD,
            offboard=OffboardSetpoint(
                pos_ned=np.array([1.0, 2.0, -5.0]), vel_ned=np.array([0.5, 0.0, 0.0]),
                acc_ned=np.array([0.1, 0.0, 0.0]), yaw_rad=0.5,
            ),
        ),
    }
    res = {}
    for name, inp in cases.items():
        cpu, wall = _run(inp, args.steps, states)
        res[name] = tuple(float(x) for x in (np.median(cpu), np.percentile(cpu, 99), np.median(wall), np.percentile(wall, 99)))
        r = res[name]
        print(f"{name}: cpu median={r[0]:.1f}us p99={r[1]:.1f}us; wall median={r[2]:.1f}us p99={r[3]:.1f}us over {args.steps} steps")
    worst = [max(r[i] for r in res.values()) for i in range(4)]
    extra = " ".join(f"{k}_median={v[0]:.1f} {k}_p99={v[1]:.1f}" for k, v in res.items())
    try:
        load = f" load1={os.getloadavg()[0]:.2f}"
    except OSError:
        load = ""
    print(f"controller_step_us median={worst[0]:.1f} p99={worst[1]:.1f} wall_median={worst[2]:.1f} wall_p99={worst[3]:.1f} {extra}{load}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
