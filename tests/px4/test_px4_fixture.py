"""The px4 fixture itself: PX4 up, disarmed, armable, ground truth flowing on PX4's clock."""

from __future__ import annotations

from daemon.px4sitl.launcher import Px4Sitl


def test_px4_is_up_disarmed_armable_with_truth(px4: Px4Sitl) -> None:
    t0 = px4.truth.truth()
    assert not t0.armed
    assert t0.mode == "AUTO_LOITER"   # PX4 boots into Hold (the built-in sim too)
    ok, said = px4.preflight_ok()
    assert ok, said
    # PX4's sim clock advances (a stopped PX4 would not), and the boot parameter is in force
    t1 = px4.truth.sleep_sim(0.5)
    assert t1.t_s >= t0.t_s + 0.5
    assert px4.param_get("COM_OBL_RC_ACT") == "5"
    assert px4.ports.onboard == 14540 + px4.instance
