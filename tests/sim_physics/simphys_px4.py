"""Read PX4 SITL (SIH) reference traces and measure step responses the same way for PX4 and
for our simulator (shared/data/px4-sitl-sih/README.md names every column)."""

from __future__ import annotations

import csv
import functools
import math
from dataclasses import dataclass
from typing import Sequence

from tests.px4_data import DATA_DIR  # noqa: E402  (shared/ beside the repository)


@functools.lru_cache(maxsize=None)
def load(name: str) -> tuple[dict[str, str], ...]:
    with open(DATA_DIR / name, newline="") as f:
        return tuple(csv.DictReader(f))


def rows(name: str, src: str, phase: str | None = None) -> list[dict[str, str]]:
    return [r for r in load(name) if r["src"] == src and (phase is None or r["phase"] == phase)]


def phase_start(name: str, phase: str) -> float:
    """Reference time (t_sim_s) of a phase: t_sim_s - t_rel_s of its first row."""
    for r in load(name):
        if r["phase"] == phase:
            return float(r["t_sim_s"]) - float(r["t_rel_s"])
    raise KeyError(phase)


@dataclass(frozen=True)
class StepMetrics:
    t10_s: float
    rise_s: float  # 10-90 %
    overshoot_pct: float
    peak_t_s: float


def step_metrics(t: Sequence[float], y: Sequence[float], t_step: float, amplitude: float, window_s: float = 1.0) -> StepMetrics:
    """Rise and overshoot of y after a step at t_step, relative to the mean over the 0.5 s
    before it (as the README measures PX4's), within ``window_s`` after the step."""
    pre = [v for ti, v in zip(t, y) if t_step - 0.5 <= ti < t_step]
    y0 = sum(pre) / len(pre)
    sign = 1.0 if amplitude > 0 else -1.0
    pts = [(ti - t_step, sign * (v - y0) / abs(amplitude)) for ti, v in zip(t, y) if t_step <= ti <= t_step + window_s]

    def cross(level: float) -> float:
        for (ta, ya), (tb, yb) in zip(pts, pts[1:]):
            if ya < level <= yb:
                return ta + (level - ya) / (yb - ya) * (tb - ta)
        return math.nan

    t10, t90 = cross(0.1), cross(0.9)
    peak_t, peak = max(pts, key=lambda p: p[1])
    return StepMetrics(t10, t90 - t10, 100.0 * (peak - 1.0), peak_t)


def unwrap_deg(values: Sequence[float]) -> list[float]:
    out: list[float] = []
    for v in values:
        if out:
            d = v - out[-1]
            while d > 180.0:
                v -= 360.0
                d -= 360.0
            while d < -180.0:
                v += 360.0
                d += 360.0
        out.append(v)
    return out
