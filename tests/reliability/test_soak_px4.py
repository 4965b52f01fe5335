"""A short soak against REAL PX4 SITL (bench/soak.py --vehicle px4): random commands, ground
station mode switches and link faults through the relay, the daemon SIGSTOPped, and PX4 itself
restarted once on the same instance (the daemon re-attaches and leaves the new PX4 alone until
it takes off again). Zero crashes (ground truth: tilt > 80 deg or the ground hit fast), zero
unhandled exceptions in the daemon's log, nothing stuck, RSS and fds flat, a clean SIGTERM exit.
The 10-minute soak is the same script (docs/RELIABILITY.md).

Judged by PX4's ground truth and the daemon's own reports; every wait inside is bounded on PX4's
clock. The run length is wall time (a minute), and the forced restart is waited for however long
the host takes (bounded: 3x the run + 2 min)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from daemon.px4sitl.launcher import HOW_TO_GET, find_run_sh

REQUIRE_ENV = "OFFBOARDD_REQUIRE_PX4"  # as tests/px4/conftest.py: set (.ci/run), an absent PX4 fails


def _px4_required() -> bool:
    return os.environ.get(REQUIRE_ENV, "") not in ("", "0")


pytestmark = [pytest.mark.px4, pytest.mark.timeout(600),
              pytest.mark.skipif(find_run_sh() is None and not _px4_required(), reason=HOW_TO_GET)]

SOAK = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "bench", "soak.py")


def test_one_minute_soak_against_px4():
    if find_run_sh() is None:
        pytest.fail(f"{REQUIRE_ENV} is set but {HOW_TO_GET}", pytrace=False)
    p = subprocess.run([sys.executable, SOAK, "--vehicle", "px4", "--minutes", "1", "--seed", "11",
                        "--restart-after", "15", "--restart-every", "1000", "-q"],
                       capture_output=True, text=True, timeout=560)
    lines = p.stdout.strip().splitlines()
    assert lines and lines[-1].startswith("soak "), p.stdout[-2000:] + p.stderr[-3000:]
    last = lines[-1]
    print(last)
    kv = dict(x.split("=", 1) for x in last.split()[1:])
    detail = p.stderr[-4000:]
    assert kv["vehicle"] == "px4", last
    assert kv["crashes"] == "0", detail
    assert kv["exceptions"] == "0", detail
    assert kv["stuck"] == "0", detail
    assert kv["restart_touched"] == "0", detail
    assert kv["exit_code"] == "0", detail
    assert float(kv["rss_growth_mb"]) < 20.0, detail
    assert int(kv["fds_end"]) - int(kv["fds_start"]) <= 2, detail
    # it did exercise the daemon: commands flown, faults injected, PX4 restarted under it once
    assert int(kv["commands"]) >= 5 and int(kv["faults"]) >= 1, last
    assert kv["px4_restarts"] == "1", last
    assert p.returncode == 0, detail
