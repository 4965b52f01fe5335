"""A one-minute soak (bench/soak.py) in the suite: random commands, mode changes and faults
against the sim; zero crashes, zero unhandled exceptions in the daemon's log, no stuck state,
RSS and fds flat, a clean SIGTERM exit. The battery is emptied once 15 s in: PX4 lands, and the
soak swaps the vehicle (a sim restarted on the same port: a PX4 reboot the daemon re-attaches
to, and leaves alone until it takes off again). The 30-minute soak is the same script."""

from __future__ import annotations

import pytest

from .soakrun import assert_clean, run_soak

pytestmark = pytest.mark.timeout(240)


def test_one_minute_soak():
    p, kv, detail = run_soak(["--minutes", "1", "--seed", "7", "--battery-kill-after", "15"], timeout_s=220)
    assert_clean(p, kv, detail)
    assert kv["battery_swaps"] == "1", kv
