"""``offboardd run`` with a per-tick record: ``python -m bench.daemonprobe --record FILE [run args]``.

The daemon itself (daemon.service.app.App, built as daemon.service.cli builds it); the only
addition is a wrapper around ``App._tick_once`` that appends one tuple per commanding tick to a
bounded deque (a few microseconds per tick) and writes them to FILE (JSON) when the daemon exits.
Idle ticks (not commanding, 10 Hz) are not recorded.

Per tick: monotonic start time, wall time at its end, its kind ("sample": a new position sample
woke it; "deadline": the deadline passed without one), lateness (deadline ticks: wake-up minus
the deadline; sample ticks: wake-up minus the sample's arrival), the vehicle timestamp of the
state used (``VehicleState.t_s``, s; NaN when not computing), age of that position sample at the
tick's start (s), whether a setpoint was sent and what (roll, pitch, yaw in degrees and thrust,
as handed to MAVSDK), the tick's own run time (start -> setpoint queued -> end), and the loop's
overrun count so far.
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
FIELDS = ("mono", "wall", "kind", "late_s", "state_t_s", "state_age_s", "sent", "roll_deg", "pitch_deg", "yaw_deg", "thrust",
          "tick_s", "overruns")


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
    orig = A.App._tick_once

    def tick_once(self: Any, now: float, kind: str = "deadline") -> None:
        if kind == "idle":
            orig(self, now, kind)
            return
        n0 = self.vehicle.setpoints_sent
        orig(self, now, kind)
        st, snap, out = self.last_state, self.last_snap, self.last_out
        sent = self.vehicle.setpoints_sent != n0
        computing = self.sv.commanding and st is not None
        c = self.clock
        late = (c.wake_s[-1] if c.wake_s else math.nan) if kind == "sample" else (c.jitter_s[-1] if c.jitter_s else math.nan)
        rec.append((now, time.time(), kind, late,
                    st.t_s if computing else math.nan, snap.odom_age_s if (computing and snap is not None) else math.nan,
                    sent,
                    math.degrees(out.roll_rad) if sent and out else math.nan,
                    math.degrees(out.pitch_rad) if sent and out else math.nan,
                    math.degrees(out.yaw_rad) if sent and out else math.nan,
                    min(1.0, max(0.0, out.thrust)) if sent and out else math.nan,
                    time.monotonic() - now, c.overruns))

    A.App._tick_once = tick_once  # type: ignore[method-assign]
    app = A.App(cfg, resolve_path(args.config), socket_path=args.socket, overrides={"profile": args.profile, "url": args.connect})
    try:
        rc = asyncio.run(app.run())
    finally:
        with open(args.record, "w") as f:
            json.dump({"fields": FIELDS, "ticks": [[None if isinstance(v, float) and not math.isfinite(v) else v for v in r] for r in rec],
                       "overruns": app.clock.overruns, "period_s": app.clock.period_s}, f)
    return rc


if __name__ == "__main__":
    sys.exit(main())
