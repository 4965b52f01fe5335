"""Time one full PositionController.update in POSCTL and OFFBOARD (median and p99, us).

The vehicle states are pre-generated (a hovering vehicle with small noise, so every branch of
the flying path runs); only ``update`` is timed. Last line:
``controller_step_us median=... p99=...`` (the worse of the two modes), with per-mode figures.
Usage: python bench/controller_step.py [--steps 100000]
"""

from __future__ import annotations

import argparse
import gc
import math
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
    times = np.empty(steps)
    n = len(states)
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for i in range(steps):
            s = states[i % n]
            t0 = clock()
            c.update(s, inputs, 0.01)
            times[i] = clock() - t0
    finally:
        gc.enable()
    return times / 1000.0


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
        t = _run(inp, args.steps, states)
        res[name] = (float(np.median(t)), float(np.percentile(t, 99)))
        print(f"{name}: median={res[name][0]:.1f}us p99={res[name][1]:.1f}us over {args.steps} steps")
    med = max(r[0] for r in res.values())
    p99 = max(r[1] for r in res.values())
    extra = " ".join(f"{k}_median={v[0]:.1f} {k}_p99={v[1]:.1f}" for k, v in res.items())
    print(f"controller_step_us median={med:.1f} p99={p99:.1f} {extra}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
