"""A one-minute soak (bench/soak.py) in the suite: random commands, mode changes and faults
against the sim; zero crashes, zero unhandled exceptions in the daemon's log, no stuck state,
RSS and fds flat, a clean SIGTERM exit. The battery is emptied once 15 s in: PX4 lands, and the
soak swaps the vehicle (a sim restarted on the same port: a PX4 reboot the daemon re-attaches
to). The 30-minute soak is the same script."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.timeout(240)

SOAK = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "bench", "soak.py")


def test_one_minute_soak():
    p = subprocess.run([sys.executable, SOAK, "--minutes", "1", "--seed", "7", "--battery-kill-after", "15", "-q"], capture_output=True, text=True, timeout=220)
    last = p.stdout.strip().splitlines()[-1]
    print(last)
    kv = dict(x.split("=", 1) for x in last.split()[1:])
    assert last.startswith("soak "), p.stdout[-2000:]
    detail = p.stderr[-3000:]
    assert kv["crashes"] == "0", detail
    assert kv["exceptions"] == "0", detail
    assert kv["stuck"] == "0", detail
    assert kv["exit_code"] == "0", detail
    assert float(kv["rss_growth_mb"]) < 20.0, detail
    assert int(kv["fds_end"]) - int(kv["fds_start"]) <= 2, detail
    # it did exercise the daemon: commands flown and faults injected
    assert int(kv["commands"]) >= 5 and int(kv["faults"]) >= 1, last
    assert kv["battery_swaps"] == "1", last
    assert p.returncode == 0, detail
