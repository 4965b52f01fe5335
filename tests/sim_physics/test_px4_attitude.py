"""sihsim_quadx against PX4 SITL (SIH) on the same attitude-offboard commands.

The commands of shared/data/px4-sitl-sih/attitude_steps.csv (every ``cmd`` row, at its sim
time plus one 4 ms step of latency) are replayed into the simulator from a 5 m Hold, and the
responses are measured exactly as for PX4's ground truth (``simphys_px4.step_metrics``: relative
to the mean over the 0.5 s before the step). PX4's figures are computed from the CSV here, not
copied.

Tolerances, and why:
- roll/pitch 10-90 % rise: +-0.025 s. PX4 varied 0.164-0.173 s over three recordings, its ground
  truth is sampled every 10 ms and stamped 0-4 ms late (README section 2).
- roll/pitch overshoot: +-3.5 percentage points. PX4's three recordings spread 9.8-12.0 %; EKF2's
  attitude error of 1-3 deg moves it by ~1 pp more; our estimate here is exact.
- yaw rise +-0.06 s and overshoot +-5 pp: a 45 deg step takes ~1.2 s to peak, during which PX4's
  heading estimate (which it controls) wanders; recordings differed by 0.6 pp and 10 ms.
- thrust steps: acceleration +-10 %, altitude change +-0.12 m at 1 s and +-0.2 m at 2 s,
  peak vertical speed +-0.1 m/s: open loop for 2 s, so the only differences are hover-thrust
  (0.4903 vs 0.4904), PX4's tilt error (cos 3 deg = 0.9986) and 1 cm GT resolution.
"""

from __future__ import annotations

import json
import math

import pytest

import simphys_flight as F
import simphys_px4 as P
from daemon.sim.estimator import EstimatorConfig
from daemon.sim.models import MODELS

NAME = "attitude_steps.csv"


def _cmds() -> list[tuple[float, float, float, float, float]]:
    return [
        (float(r["t_sim_s"]), float(r["cmd_roll_deg"]), float(r["cmd_pitch_deg"]), float(r["cmd_yaw_deg"]), float(r["cmd_thrust"]))
        for r in P.rows(NAME, "cmd")
    ]


def _px4_gt(col: str) -> tuple[list[float], list[float]]:
    gt = P.rows(NAME, "gt")
    t = [float(r["t_sim_s"]) for r in gt]
    y = [float(r[col]) for r in gt]
    return t, (P.unwrap_deg(y) if col == "yaw_deg" else y)


@pytest.fixture(scope="module")
def attitude_replay() -> tuple[list[float], list]:
    """Our response to PX4's commands from 1 s before the roll step to the end of the yaw step."""
    q = F.airborne(seed=3)
    t_from = P.phase_start(NAME, "roll_step") - 1.0
    t_to = P.phase_start(NAME, "thrust_up_step")
    return F.replay_attitude(q, _cmds(), t_from, t_to)


@pytest.mark.parametrize(
    "phase, axis, amp, window, tol_rise, tol_os",
    [
        ("roll_step", 0, 10.0, 1.0, 0.025, 3.5),
        ("pitch_step", 1, 10.0, 1.0, 0.025, 3.5),
        ("yaw_step", 2, 45.0, 2.0, 0.06, 5.0),
    ],
)
def test_attitude_step_matches_px4(attitude_replay, phase, axis, amp, window, tol_rise, tol_os):
    t_step = P.phase_start(NAME, phase)
    col = ("roll_deg", "pitch_deg", "yaw_deg")[axis]
    px4 = P.step_metrics(*_px4_gt(col), t_step, amp, window)
    t, truths = attitude_replay
    y = [F.euler_deg(tr)[axis] for tr in truths]
    if axis == 2:
        y = P.unwrap_deg(y)
    sim = P.step_metrics(t, y, t_step, amp, window)
    assert abs(sim.rise_s - px4.rise_s) <= tol_rise, (phase, sim, px4)
    assert abs(sim.overshoot_pct - px4.overshoot_pct) <= tol_os, (phase, sim, px4)
    assert abs(sim.t10_s - px4.t10_s) <= tol_rise, (phase, sim, px4)
    assert abs(sim.peak_t_s - px4.peak_t_s) <= 2.0 * tol_rise + 0.02, (phase, sim, px4)


def _vertical(t, d, vd, t_step: float, sign: float) -> dict[str, float]:
    pre = [x for ti, x in zip(t, d) if t_step - 0.5 <= ti < t_step]
    d0 = sum(pre) / len(pre)
    h = [(ti - t_step, -(x - d0) * sign, -v * sign) for ti, x, v in zip(t, d, vd) if t_step <= ti <= t_step + 2.2]
    fit = [(ti, v) for ti, _, v in h if 0.3 <= ti <= 0.9]
    mt = sum(ti for ti, _ in fit) / len(fit)
    mv = sum(v for _, v in fit) / len(fit)
    acc = sum((ti - mt) * (v - mv) for ti, v in fit) / sum((ti - mt) ** 2 for ti, _ in fit)

    def at(x: float) -> float:
        return min(h, key=lambda p: abs(p[0] - x))[1]

    return {"acc": acc, "dh1": at(1.0), "dh2": at(2.0), "vpk": max(p[2] for p in h)}


@pytest.mark.parametrize("phase, sign", [("thrust_up_step", 1.0), ("thrust_down_step", -1.0)])
def test_thrust_step_matches_px4(phase, sign):
    gt = P.rows(NAME, "gt")
    t_step = P.phase_start(NAME, phase)
    px4 = _vertical([float(r["t_sim_s"]) for r in gt], [float(r["d_m"]) for r in gt], [float(r["vd_m_s"]) for r in gt], t_step, sign)
    q = F.airborne(seed=3)
    t, truths = F.replay_attitude(q, _cmds(), t_step - 1.0, t_step + 2.3)
    sim = _vertical(t, [tr.pos_ned[2] for tr in truths], [tr.vel_ned[2] for tr in truths], t_step, sign)
    assert sim["acc"] == pytest.approx(px4["acc"], rel=0.10), (sim, px4)
    assert abs(sim["dh1"] - px4["dh1"]) <= 0.12, (sim, px4)
    assert abs(sim["dh2"] - px4["dh2"]) <= 0.20, (sim, px4)
    assert abs(sim["vpk"] - px4["vpk"]) <= 0.10, (sim, px4)


def test_hover_thrust_equals_px4s():
    """SIH's m g / (4 T_MAX) = 0.4904; PX4's recorder found 0.4903-0.4904 by its altitude loop
    (meta.json), and the offboard-loss hovers 0.4895 and 0.4908."""
    meta = json.loads((P.DATA_DIR / "meta.json").read_text())
    for found in (meta["attitude_steps"]["hover_thrust_found"], meta["offboard_loss"]["obl5"]["hover_thrust"],
                  meta["offboard_loss"]["obl0"]["hover_thrust"]):
        assert MODELS["sihsim_quadx"].hover_command == pytest.approx(found, abs=0.001)


def test_px4_hover_commands_hold_our_altitude():
    """PX4's recorded hover thrusts (0.488-0.491, closed loop on PX4) replayed open loop keep
    our vehicle within 0.5 m vertically for the last 6 s of the hover phase: the same thrust
    does the same thing. (An open-loop error of 0.001 in thrust drifts ~0.3 m in 6 s.)"""
    q = F.airborne(seed=5)
    t0 = P.phase_start(NAME, "hover") + 4.0
    t, truths = F.replay_attitude(q, _cmds(), t0, t0 + 6.0)
    d = [tr.pos_ned[2] for tr in truths]
    assert max(d) - min(d) < 0.5, (min(d), max(d))
    assert all(not tr.crashed for tr in truths)


@pytest.mark.parametrize("thrust, direction", [(0.475, +1.0), (0.505, -1.0)])
def test_hover_thrust_is_where_the_vertical_motion_turns(thrust, direction):
    """Below the hover thrust it sinks, above it climbs (down = +1 in NED)."""
    q = F.airborne(seed=6)
    d0 = q.truth.pos_ned[2]
    q.fly_attitude(F.level(q), thrust)
    q.run(3.0)
    # 0.015 of thrust is 0.3 N: ~0.3 m/s against SIH's 1 N/(m/s) drag, ~0.6 m in 3 s.
    assert direction * (q.truth.pos_ned[2] - d0) > 0.3


def test_attitude_offboard_hover_at_model_hover_thrust_stays_within_0p3m():
    """The issue's hover check, here on the pure vehicle with the DEFAULT noisy estimate."""
    q = F.airborne(seed=7, estimator=EstimatorConfig())
    p0 = q.truth.pos_ned
    q.fly_attitude(F.level(q), q.model.hover_command)
    worst = 0.0
    for _ in range(int(5.0 / q.dt_s)):
        q.step()
        worst = max(worst, math.dist(q.truth.pos_ned, p0))
    assert worst < 0.3, worst
