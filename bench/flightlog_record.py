"""Cost of FlightRecorder.record_tick on the control loop (median and p99, us), bytes per tick.

Real PositionController outputs in OFFBOARD are recorded to a temporary directory at the
rate the writer keeps up with (the tick records are packed on the caller; the file is written
by the background thread). Only ``record_tick`` is timed. Last line:
``flightlog_record_us median=... p99=... bytes_per_tick=... mb_per_hour_50hz=... dropped=...``
Usage: python bench/flightlog_record.py [--ticks 20000]
"""

from __future__ import annotations

import argparse
import gc
import tempfile
import time
from pathlib import Path

import numpy as np

from daemon.control.controller import PositionController
from daemon.control.params import ControlParams
from daemon.control.types import ControlInput, Mode, OffboardSetpoint, VehicleState
from daemon.flightlog.recorder import FlightRecorder, TickTiming


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--ticks", type=int, default=20_000)
    args = ap.parse_args()
    rng = np.random.default_rng(1)
    ctrl = PositionController(ControlParams())
    inp = ControlInput(Mode.OFFBOARD, offboard=OffboardSetpoint(pos_ned=np.array([0.0, 0.0, -5.0])))
    ticks = []
    for i in range(1000):
        pos = np.array([0.0, 0.0, -5.0]) + rng.normal(0, 0.05, 3)
        s = VehicleState(t_s=i * 0.02, pos_ned=pos, vel_ned=rng.normal(0, 0.1, 3),
                         q_ned_frd=np.array([1.0, 0.0, 0.0, 0.0]), yaw_rad=0.0, armed=True)
        ticks.append((s, ctrl.update(s, inp, 0.02)))
    timing = TickTiming(jitter_s=0.0004, state_age_s=0.006, compute_s=0.0002, pos_arrival_s=1.0, att_arrival_s=1.0)
    with tempfile.TemporaryDirectory() as d:
        rec = FlightRecorder(d, queue_max=100_000)
        rec.start_flight(ControlParams(), {"profile": "bench"})
        times = np.empty(args.ticks)
        clock = time.perf_counter_ns
        gc.disable()
        try:
            for i in range(args.ticks):
                s, out = ticks[i % len(ticks)]
                t0 = clock()
                rec.record_tick(i * 0.02, s, inp, 0.02, out, timing, vehicle_mode="OFFBOARD")
                times[i] = clock() - t0
                if i % 500 == 499:
                    rec.wait_idle(30.0)  # keep the writer's backlog (and memory) small
        finally:
            gc.enable()
        rec.end_flight()
        rec.wait_idle(30.0)
        dropped = rec.status().dropped
        rec.close()
        (path,) = Path(d).glob("*.ulg")
        size = path.stat().st_size
    us = times / 1000.0
    per_tick = size / args.ticks
    print(f"record_tick: {args.ticks} ticks, file {size} bytes")
    print(f"flightlog_record_us median={np.median(us):.1f} p99={np.percentile(us, 99):.1f} "
          f"bytes_per_tick={per_tick:.0f} mb_per_hour_50hz={per_tick * 50 * 3600 / 1e6:.0f} dropped={dropped}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
