"""Every failsafe real PX4 can be made to produce, flown by `offboardd run` (the rows of
tests/reliability/matrix_px4.py; bench/fault_matrix.py --vehicle px4 runs them all, these are the
tier's share). Judged by PX4's ground truth and its own reported mode, on PX4's clock."""

from __future__ import annotations

from pathlib import Path

import pytest

from daemon.px4sitl.launcher import Px4Sitl
from tests.reliability import matrix_px4 as M

# In the suite: one row per failsafe kind (the link faults below the bounds in one flight,
# degraded_link; delay_200ms for link_latency, which never tripped on real PX4 while the round trip
# was measured with TIMESYNC: docs/SIM_FIDELITY.md); the bench flies every row.
TIER_ROWS = ("sigterm", "sigkill", "gcs_hold", "gcs_posctl", "loop_stall", "degraded_link", "delay_200ms",
             "battery_drain", "geofence", "arming_refused")


@pytest.mark.timeout(600)  # the waits inside are bounded on PX4's clock; this backs them up on a slow host
@pytest.mark.parametrize("name", TIER_ROWS)
def test_px4_failsafe_row(name: str, px4: Px4Sitl, tmp_path: Path) -> None:
    row = M.row_by_name(name)
    with M.context(px4, tmp_path) as ctx:
        try:
            res = row.run(ctx)
        except M.RowFailed as e:  # with what each daemon logged (tmp dirs do not outlive the run)
            pytest.fail(f"{e}\n" + "\n".join(d.tail(3000) for d in ctx.daemons), pytrace=False)
    assert res.passed, res.detail
    if row.bound_s is not None:
        assert res.t_safe_s is not None and res.t_safe_s <= row.bound_s


def test_daemon_warns_when_px4_offboard_loss_action_is_not_hold(px4: Px4Sitl, daemon) -> None:
    """PX4's own default COM_OBL_RC_ACT is 0 (Position: with no RC an emergency descend): the
    daemon's parameter cross-check reads it from PX4 and tells the operator."""
    px4.param_set("COM_OBL_RC_ACT", 0)
    d = daemon()
    d.wait_ready()
    ev = d.wait_event("px4_offboard_loss_action_not_hold", 20.0)
    assert ev["COM_OBL_RC_ACT"] == 0 and ev["action"] == "Position"
    assert ev.get("level") in ("warning", "warn"), ev
    st = d.status()
    assert any("px4_offboard_loss_action_not_hold" in str(w) for w in st["vehicle_warnings"]), st["vehicle_warnings"]
