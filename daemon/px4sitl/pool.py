"""One reusable PX4 SITL instance for a test process or a bench: handed out disarmed on the
ground, in a mode it can arm from, and armable by PX4's own ``commander check``; restarted
(fresh default parameters) when the last user left it dirty."""

from __future__ import annotations

import contextlib
import math
from pathlib import Path
from typing import Mapping

from .launcher import Px4Error, Px4Sitl, start_px4

# A landing leaves PX4 in AUTO_LAND (it refuses to arm in it), a failsafe in other modes: every
# test starts from Hold, PX4's boot mode, so a reused instance is switched back to it.
START_MODE = "AUTO_LOITER"


class Px4Pool:
    def __init__(self, params: Mapping[str, float | int], keep_in: Path | None = None) -> None:
        self.params = dict(params)
        self.keep_in = keep_in  # where a PX4 that failed to start keeps its working dir
        self.px4: Px4Sitl | None = None
        self.starts = 0
        self.ground_alt_m: float | None = None
        self.last_restart_reason = ""

    def _start(self) -> Px4Sitl:
        self.close()
        px4 = start_px4(params=self.params, keep_in=self.keep_in)
        self.starts += 1
        self.px4 = px4
        self.ground_alt_m = px4.truth.truth().alt_m
        return px4

    def why_not_reusable(self, px4: Px4Sitl) -> str | None:
        if px4.dirty:
            return px4.dirty
        if not px4.alive():
            return "PX4 exited"
        tr = px4.truth.truth()
        if tr.armed:
            return "armed"
        speed = math.sqrt(sum(v * v for v in tr.vel_ned))
        if speed > 0.3:
            return f"moving at {speed:.2f} m/s"
        if self.ground_alt_m is not None and abs(tr.alt_m - self.ground_alt_m) > 0.5:
            return f"not on the ground ({tr.alt_m - self.ground_alt_m:+.2f} m)"
        if tr.mode != START_MODE:
            with contextlib.suppress(Px4Error):
                px4.shell("commander", "mode", "auto:loiter")
            with contextlib.suppress(Exception):
                tr = px4.truth.wait_for(lambda t: t.mode == START_MODE, 5.0, "back to Hold")
            if tr.mode != START_MODE:
                return f"left in {tr.mode}"
        # A just-landed PX4 may take a few seconds to be armable again (land detector, checks).
        said = ""
        for _ in range(10):
            ok, said = px4.preflight_ok()
            if ok:
                return None
            px4.truth.sleep_sim(1.0)
        return f"not armable: {said}"

    def get(self) -> Px4Sitl:
        if self.px4 is not None:
            why = self.why_not_reusable(self.px4)
            if why is None:
                return self.px4
            self.last_restart_reason = why
        return self._start()

    def close(self) -> None:
        if self.px4 is not None:
            px4, self.px4 = self.px4, None
            px4.close()
