"""sihsim_quadx next to PX4 SITL (SIH) on the recorded commands of shared/data/px4-sitl-sih/.

Uses the same measurements as tests/sim_physics (which assert the tolerances); this prints the
figures side by side. Last line: ``sim_vs_px4 roll_rise_s=sim/px4 ...``.
Usage: python bench/sim_vs_px4.py
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo: tests.px4_data
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "sim_physics"))

import simphys_flight as F  # noqa: E402
import simphys_px4 as P  # noqa: E402
import test_px4_attitude as TA  # noqa: E402
import test_px4_auto as TB  # noqa: E402


def main() -> int:
    out: dict[str, tuple[float, float]] = {}
    name = TA.NAME
    q = F.airborne(seed=3)
    t, truths = F.replay_attitude(q, TA._cmds(), P.phase_start(name, "roll_step") - 1.0, P.phase_start(name, "thrust_up_step"))
    for phase, axis, amp, win, key in (("roll_step", 0, 10.0, 1.0, "roll"), ("pitch_step", 1, 10.0, 1.0, "pitch"), ("yaw_step", 2, 45.0, 2.0, "yaw")):
        col = ("roll_deg", "pitch_deg", "yaw_deg")[axis]
        px4 = P.step_metrics(*TA._px4_gt(col), P.phase_start(name, phase), amp, win)
        y = [F.euler_deg(tr)[axis] for tr in truths]
        sim = P.step_metrics(t, P.unwrap_deg(y) if axis == 2 else y, P.phase_start(name, phase), amp, win)
        out[f"{key}_t10_s"] = (sim.t10_s, px4.t10_s)
        out[f"{key}_rise_s"] = (sim.rise_s, px4.rise_s)
        out[f"{key}_overshoot_pct"] = (sim.overshoot_pct, px4.overshoot_pct)
    gt = P.rows(name, "gt")
    for phase, sign, key in (("thrust_up_step", 1.0, "thr_up"), ("thrust_down_step", -1.0, "thr_dn")):
        ts = P.phase_start(name, phase)
        px4 = TA._vertical([float(r["t_sim_s"]) for r in gt], [float(r["d_m"]) for r in gt], [float(r["vd_m_s"]) for r in gt], ts, sign)
        q = F.airborne(seed=3)
        tt, tr = F.replay_attitude(q, TA._cmds(), ts - 1.0, ts + 2.3)
        sim = TA._vertical(tt, [x.pos_ned[2] for x in tr], [x.vel_ned[2] for x in tr], ts, sign)
        for k in ("acc", "dh1", "vpk"):
            out[f"{key}_{k}"] = (sim[k], px4[k])
    tk = TB.takeoff_run.__wrapped__()
    px4 = TB._climb_profile(TB._gt(TB.TKO, "takeoff"))
    sim = TB._climb_profile(tk["rows"])
    for k in ("t1m", "t4m", "climb"):
        out[f"takeoff_{k}"] = (sim[k], px4[k])
    out["takeoff_hold_s"] = (tk["ev"]["hold"], TB._event(TB.TKO, "vehicle_status", "takeoff", "AUTO_LOITER"))
    ld = TB.land_run.__wrapped__()
    px4 = TB._land_profile(TB._gt(TB.TKO, "land"))
    sim = TB._land_profile(ld["rows"])
    out["land_rate_4_1"] = (sim["rate_4_1"], px4["rate_4_1"])
    out["land_rate_last_0p5"] = (sim["rate_last_05"], px4["rate_last_05"])
    out["land_touchdown_s"] = (sim["td"], px4["td"])
    out["land_disarm_s"] = (ld["ev"]["disarm"], TB._event(TB.TKO, "vehicle_status", "land", "AUTO_LOITER"))
    br = TB.brake_run.__wrapped__()
    gtb = [(float(r["t_rel_s"]), 0.0, float(r["vn_m_s"]), float(r["n_m"])) for r in P.rows(TB.HB, "gt", "brake_hold") if float(r["t_rel_s"]) >= 0.0]
    px4 = TB._brake([r for r in gtb if r[0] <= 15.0])
    sim = TB._brake(br["rows"])
    out["brake_stop_s"] = (sim["t_stop"], px4["t_stop"])
    out["brake_stop_m"] = (sim["d_stop"], px4["d_stop"])
    out["brake_max_noseup_deg"] = (br["pitch_up"], 4.6)
    w = max(len(k) for k in out)
    print(f"{'metric':<{w}}  {'sim':>8}  {'px4':>8}")
    for k, (a, b) in out.items():
        print(f"{k:<{w}}  {a:8.3f}  {b:8.3f}")
    print("sim_vs_px4 " + " ".join(f"{k}={a:.3f}/{b:.3f}" for k, (a, b) in out.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
