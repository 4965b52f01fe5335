"""Flight responses: our simulator against real PX4 SITL, from the raw runs of bench/flight_quality.py.

    .venv/bin/python bench/fq_sim_vs_px4.py --sim-raw DIR --px4-raw DIR [--write-docs]

``--sim-raw``: a ``bench/flight_quality.py --models sihsim_quadx --tolerant --raw DIR`` run (both
controllers on the built-in simulator); ``--px4-raw``: a ``--vehicle px4 --raw DIR`` run (both on real
PX4). For each figure the median over the runs on each vehicle, for both controllers, the
offboardd/px4 ratio on each, and the residual sim/PX4 - 1 of the figures and of the ratios; the goal
is a residual within 15 %. ``--write-docs`` replaces the "Flight responses" section of
docs/SIM_FIDELITY.md. Last line ``fq_sim_vs_px4 ...``.
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import os
import re
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import benchlib as B  # noqa: E402
from bench.flight_quality import Flight, med, metrics, ratio  # noqa: E402

DOC = os.path.join(B.REPO, "docs", "SIM_FIDELITY.md")
FIGS = [("hover_h_rms_m", "hover horizontal RMS (m)"), ("hover_v_rms_m_est", "hover vertical RMS vs estimate (m)"),
        ("step_h_rise_s", "5 m step rise (s)"), ("step_h_overshoot_pct", "5 m step overshoot (%)"),
        ("step_v_rise_s_est", "3 m climb rise vs estimate (s)"), ("step_v_overshoot_pct_est", "3 m climb overshoot vs estimate (%)"),
        ("circle_h_rms_m", "circle horizontal RMS (m)"), ("circle_h_rms_m_est", "circle horizontal RMS vs estimate (m)"),
        ("eight_h_rms_m", "eight horizontal RMS (m)"), ("eight_h_rms_m_est", "eight horizontal RMS vs estimate (m)"),
        ("payload_dip_m", "payload altitude dip (m)"), ("payload_hte_err_rel", "payload hover-thrust error after 5 s (rel.)"),
        ("failsafe_max_dev_m", "failsafe max deviation (m)")]
# The estimate's own error (truth - estimate about the take-off point; "_wander": less its mean over the
# segment) and the hover error against the estimate: what the simulator's estimator is fitted to.
EST_FIGS = [("hover_ekf_h_rms_m", "hover: estimator's horizontal error RMS (m)"),
            ("hover_ekf_h_wander_m", "hover: estimator's horizontal wander RMS (m)"),
            ("circle_ekf_h_rms_m", "circle: estimator's horizontal error RMS (m)"),
            ("eight_ekf_h_rms_m", "eight: estimator's horizontal error RMS (m)"),
            ("hover_h_rms_m_est", "hover horizontal RMS vs estimate (m)")]


def load(pattern: str) -> dict[str, dict[str, list[float]]]:
    per: dict[str, dict[str, list[float]]] = {"offboardd": {}, "px4": {}}
    for path in sorted(glob.glob(pattern)):
        ctrl = "offboardd" if path.endswith("_offboardd.json") else "px4"
        raw = json.load(open(path))
        fl = Flight(None, None)
        fl.rows, fl.marks = raw["rows"], raw["marks"]
        extra = raw["extra"]
        m = metrics(fl, extra)
        ht = extra.get("hte_true", math.nan)
        m["payload_hte_err_rel"] = m["payload_hover_thrust_err"] / ht if ht and math.isfinite(ht) else math.nan
        for k, v in m.items():
            per[ctrl].setdefault(k, []).append(v)
    return per


def resid(a: float, b: float) -> float:
    return a / b - 1.0 if math.isfinite(a) and math.isfinite(b) and b != 0 else math.nan


def pct(x: float) -> str:
    return "nan" if not math.isfinite(x) else f"{x * 100:+.0f} %"


def section(sim: dict, px4: dict, cmd: str) -> tuple[str, dict[str, float]]:
    lines = ["## Flight response (bench/fq_sim_vs_px4.py; issue 13)", "", f"Command: `{cmd}`", "", B.machine_md(), "",
             "The flight-quality programme (bench/flight_quality.py) flown by both controllers on our simulator "
             "(sihsim_quadx, seeds 0-2, the estimate erring as EKF2 on SIH: `offboardd sim --estimator ekf2`; `--tolerant` so the daemon's watchdogs are the PX4 run's) and on real PX4 SITL "
             "(3 runs): medians; residual = sim / PX4 - 1 (goal: within +/-15 %). offboardd = our law; px4 = the vehicle's own "
             "position controller (the sim's model of mc_pos_control; PX4's real one).", "",
             "| figure | sim offboardd | PX4 offboardd | residual | sim px4 | PX4 px4 | residual | sim ratio | PX4 ratio | ratio residual |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    out: dict[str, float] = {}
    for key, label in FIGS:
        so, po = med(sim["offboardd"].get(key, [])), med(px4["offboardd"].get(key, []))
        sp, pp = med(sim["px4"].get(key, [])), med(px4["px4"].get(key, []))
        rs, rp = ratio(so, sp), ratio(po, pp)
        out[key + "_ratio_resid"] = resid(rs, rp)
        lines.append(f"| {label} | {B.fmt(so)} | {B.fmt(po)} | {pct(resid(so, po))} | {B.fmt(sp)} | {B.fmt(pp)} | {pct(resid(sp, pp))} "
                     f"| {B.fmt(rs, 2)} | {B.fmt(rp, 2)} | {pct(resid(rs, rp))} |")
    ratios = {k: v for k, v in out.items() if k.endswith("_ratio_resid") and math.isfinite(v)}
    within = [k for k, v in ratios.items() if abs(v) <= 0.15]
    lines += ["", f"Ratios predicted within 15 %: {len(within)} of {len(ratios)}.", "",
              "The estimate (daemon/sim/estimator.py against EKF2 on SIH), per controller, medians:", "",
              "| figure | sim offboardd | PX4 offboardd | residual | sim px4 | PX4 px4 | residual |", "|---|---|---|---|---|---|---|"]
    for key, label in EST_FIGS:
        so, po = med(sim["offboardd"].get(key, [])), med(px4["offboardd"].get(key, []))
        sp, pp = med(sim["px4"].get(key, [])), med(px4["px4"].get(key, []))
        out[key + "_resid_offboardd"], out[key + "_resid_px4"] = resid(so, po), resid(sp, pp)
        lines.append(f"| {label} | {B.fmt(so)} | {B.fmt(po)} | {pct(resid(so, po))} | {B.fmt(sp)} | {B.fmt(pp)} | {pct(resid(sp, pp))} |")
    lines.append("")
    return "\n".join(lines), out


def write_doc(body: str) -> None:
    begin, end = "<!-- fq:flight_responses begin -->", "<!-- fq:flight_responses end -->"
    text = open(DOC).read() if os.path.exists(DOC) else "# Simulator fidelity (our simulator against real PX4 SITL)\n"
    block = f"{begin}\n{body.rstrip()}\n{end}"
    pat = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    text = pat.sub(lambda _m: block, text) if pat.search(text) else text.rstrip() + "\n\n" + block + "\n"
    with open(DOC, "w") as f:
        f.write(text)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim-raw", required=True)
    ap.add_argument("--px4-raw", required=True)
    ap.add_argument("--write-docs", action="store_true")
    args = ap.parse_args()
    sim = load(os.path.join(args.sim_raw, "sihsim_quadx_s*_*.json"))
    px4 = load(os.path.join(args.px4_raw, "px4_r*_*.json"))
    if not sim["offboardd"] or not px4["offboardd"]:
        ap.error("no runs found in --sim-raw or --px4-raw")
    cmd = ".venv/bin/python bench/fq_sim_vs_px4.py --sim-raw SIM_DIR --px4-raw PX4_DIR"
    body, out = section(sim, px4, cmd)
    print(body)
    if args.write_docs:
        write_doc(body)
    print(B.kv_line("fq_sim_vs_px4", out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
