"""The built-in simulator's PX4 parameters against real PX4's: every parameter both have must
hold PX4's boot value, except the differences written down here and in docs/SIM_FIDELITY.md."""

from __future__ import annotations

import math
import re

from daemon.px4sitl.launcher import Px4Sitl
from daemon.sim.params import SIM_OVERRIDES, ParamStore

# name -> why the sim differs from a clean PX4 SITL boot (docs/SIM_FIDELITY.md, "Parameters")
KNOWN_DIFFERENCES = {
    **{n: "the sim's virtual transmitter (daemon/sim/params.py SIM_OVERRIDES)" for n in SIM_OVERRIDES},
    "COM_OBL_RC_ACT": "the sim's seed was read from a PX4 booted with COM_OBL_RC_ACT=5; PX4's own default is 0",
    # The sim's seed and its onboard controllers (daemon/sim/models.py PX4_DEFAULTS) are those of the
    # sibling v1.16-era build whose traces are in ../shared/data/px4-sitl-sih/ (the sim's response is
    # fitted to them); ../shared/px4-sitl (main 752ecd3) boots with other values:
    "MC_ROLL_P": "attitude P: sim 6.5 (traced build) vs 4.0",
    "MC_PITCH_P": "attitude P: sim 6.5 (traced build) vs 4.0",
    "IMU_DGYRO_CUTOFF": "D-term gyro low-pass: sim 30 Hz (traced build) vs 20 Hz",
    "MPC_YAWRAUTO_MAX": "auto yaw rate: sim 45 deg/s (traced build) vs 60",
    "MPC_YAWRAUTO_ACC": "auto yaw acceleration: sim 60 deg/s^2 (traced build) vs 20",
}
# Per-boot sensor calibration (SIH's simulated offsets and device ids), not a default.
NOT_COMPARED_PREFIXES = ("CAL_",)


def px4_values(px4: Px4Sitl) -> dict[str, float]:
    out = {}
    for m in re.finditer(r"^\S*\s+(\w+) \[\d+,\d+\] : (\S+)$", px4.shell("param", "show"), re.M):
        out[m.group(1)] = float(m.group(2))
    # the fixture boots PX4 with COM_OBL_RC_ACT=5: PX4's own default is in its boot log
    boot = re.search(r"COM_OBL_RC_ACT: curr: (\S+) -> new:", px4.log_text())
    if boot:
        out["COM_OBL_RC_ACT"] = float(boot.group(1))
    return out


def test_sim_parameters_match_real_px4_defaults(px4: Px4Sitl) -> None:
    real = px4_values(px4)
    assert len(real) > 800, f"only {len(real)} parameters read from PX4"
    sim = {p.name: float(p.value) for p in ParamStore()}
    both = sorted(n for n in set(real) & set(sim) if not n.startswith(NOT_COMPARED_PREFIXES))
    assert len(both) > 700
    diff = {n: (sim[n], real[n]) for n in both
            if not math.isclose(sim[n], real[n], rel_tol=1e-4, abs_tol=1e-4)}
    unexplained = {n: v for n, v in diff.items() if n not in KNOWN_DIFFERENCES}
    assert not unexplained, f"sim (first) vs PX4 (second) differ, not written down: {unexplained}"
    # and each written-down difference is still one (else the note is stale)
    stale = [n for n in KNOWN_DIFFERENCES if n in both and n not in diff]
    assert not stale, f"no longer different, remove from KNOWN_DIFFERENCES and the doc: {stale}"
