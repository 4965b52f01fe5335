"""Time reading, replaying and plotting a long flight log (a hovering PositionController).

Writes a log of --ticks ticks (default 30000 = 10 min at 50 Hz) to a temporary directory,
then times ``load_flight`` (our ULog reader), ``replay`` with the flown gains (checks it is
identical) and, if matplotlib is there, ``plot_flight``. Last line:
``flightlog_replay ticks=... mb=... load_s=... replay_s=... replay_ticks_per_s=... plot_s=... identical=...``
Usage: python bench/flightlog_replay.py [--ticks 30000]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from daemon.control.controller import PositionController
from daemon.control.params import ControlParams
from daemon.control.types import ControlInput, Mode, OffboardSetpoint, VehicleState
from daemon.flightlog.reader import load_flight
from daemon.flightlog.recorder import FlightRecorder, TickTiming
from daemon.flightlog.replay import replay


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--ticks", type=int, default=30_000)
    args = ap.parse_args()
    rng = np.random.default_rng(2)
    params = ControlParams()
    ctrl = PositionController(params)
    inp = ControlInput(Mode.OFFBOARD, offboard=OffboardSetpoint(pos_ned=np.array([0.0, 0.0, -5.0])))
    with tempfile.TemporaryDirectory() as d:
        rec = FlightRecorder(d, queue_max=1_000_000)
        rec.start_flight(params, {"profile": "bench"})
        for i in range(args.ticks):
            s = VehicleState(t_s=i * 0.02, pos_ned=np.array([0.0, 0.0, -5.0]) + rng.normal(0, 0.05, 3),
                             vel_ned=rng.normal(0, 0.1, 3), q_ned_frd=np.array([1.0, 0.0, 0.0, 0.0]),
                             yaw_rad=0.0, armed=True)
            rec.record_tick(i * 0.02, s, inp, 0.02, ctrl.update(s, inp, 0.02), TickTiming())
            if i % 2000 == 1999:
                rec.wait_idle(60.0)
        rec.end_flight()
        rec.close(60.0)
        (path,) = Path(d).glob("*.ulg")
        mb = os.path.getsize(path) / 1e6
        t0 = time.perf_counter()
        flight = load_flight(path)
        t1 = time.perf_counter()
        result = replay(flight)
        t2 = time.perf_counter()
        plot_s = float("nan")
        try:
            from daemon.flightlog.plot import plot_flight

            plot_flight(flight, Path(d) / "p.png")
            plot_s = time.perf_counter() - t2
        except ImportError:
            pass
    print(f"log {args.ticks} ticks, {mb:.1f} MB: load {t1 - t0:.2f} s, replay {t2 - t1:.2f} s, plot {plot_s:.2f} s")
    print(f"flightlog_replay ticks={args.ticks} mb={mb:.1f} load_s={t1 - t0:.2f} replay_s={t2 - t1:.2f} "
          f"replay_ticks_per_s={args.ticks / (t2 - t1):.0f} plot_s={plot_s:.2f} identical={int(result.identical)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
