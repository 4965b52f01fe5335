"""``offboardd run`` with a per-tick record: ``python -m bench.daemonprobe --record FILE [run args]``.

The daemon itself (daemon.service.app.App, built as daemon.service.cli builds it); the only
addition is a wrapper around ``App._tick`` that appends one tuple per tick to a bounded deque
(a few microseconds per tick) and writes them to FILE (JSON) when the daemon exits. The daemon has no
per-tick record of its own yet (its status ``loop`` figures are p99s over the last 1000 ticks);
the report asks for one.

Per tick: monotonic wake time, wall time, lateness against the deadline (s), the vehicle
timestamp of the state used (``VehicleState.t_s``, s; NaN when not computing), age of that
position sample at compute time (s), whether a setpoint was sent, and what was sent
(roll, pitch, yaw in degrees and thrust, as handed to MAVSDK), the tick's own run time, and the loop's overrun count so far.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import json
import math
import sys
import time
from typing import Any

MAX_TICKS = 250 * 60 * 30  # 30 minutes at 250 Hz, then the oldest are dropped


def main() -> int:
    from daemon.config import load_default, resolve_path
    from daemon.logging_setup import setup_from_config
    from daemon.service import app as A

    p = argparse.ArgumentParser(prog="python -m bench.daemonprobe")
    p.add_argument("--record", required=True)
    p.add_argument("--config")
    p.add_argument("--profile")
    p.add_argument("--connect")
    p.add_argument("--socket")
    args = p.parse_args()
    cfg = load_default(args.config).with_overrides(profile=args.profile, url=args.connect)
    setup_from_config(cfg.log)
    rec: collections.deque[tuple[Any, ...]] = collections.deque(maxlen=MAX_TICKS)
    orig_tick = A.App._tick

    def tick(self: Any, now: float) -> None:
        n0 = self.vehicle.setpoints_sent
        orig_tick(self, now)
        st, snap, out = self.last_state, self.last_snap, self.last_out
        sent = self.vehicle.setpoints_sent != n0
        computing = self.sv.commanding and st is not None
        rec.append((now, time.time(), self.clock.jitter_s[-1] if self.clock.jitter_s else math.nan,
                    st.t_s if computing else math.nan, snap.odom_age_s if (computing and snap is not None) else math.nan,
                    sent,
                    math.degrees(out.roll_rad) if sent and out else math.nan,
                    math.degrees(out.pitch_rad) if sent and out else math.nan,
                    math.degrees(out.yaw_rad) if sent and out else math.nan,
                    min(1.0, max(0.0, out.thrust)) if sent and out else math.nan,
                    time.monotonic() - now, self.clock.overruns))

    A.App._tick = tick  # type: ignore[method-assign]
    app = A.App(cfg, resolve_path(args.config), socket_path=args.socket, overrides={"profile": args.profile, "url": args.connect})
    try:
        rc = asyncio.run(app.run())
    finally:
        fields = ("mono", "wall", "late_s", "state_t_s", "state_age_s", "sent", "roll_deg", "pitch_deg", "yaw_deg", "thrust", "tick_s", "overruns")
        with open(args.record, "w") as f:
            json.dump({"fields": fields, "ticks": [[None if isinstance(v, float) and not math.isfinite(v) else v for v in r] for r in rec],
                       "overruns": app.clock.overruns, "period_s": app.clock.period_s}, f)
    return rc


if __name__ == "__main__":
    sys.exit(main())
