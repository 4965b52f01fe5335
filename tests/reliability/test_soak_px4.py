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

import pytest

from daemon.px4sitl.launcher import HOW_TO_GET, find_run_sh

from .soakrun import assert_clean, run_soak

REQUIRE_ENV = "OFFBOARDD_REQUIRE_PX4"  # as tests/px4/conftest.py: set (.ci/run), an absent PX4 fails


def _px4_required() -> bool:
    return os.environ.get(REQUIRE_ENV, "") not in ("", "0")


pytestmark = [pytest.mark.px4, pytest.mark.timeout(600),
              pytest.mark.skipif(find_run_sh() is None and not _px4_required(), reason=HOW_TO_GET)]


def test_one_minute_soak_against_px4():
    if find_run_sh() is None:
        pytest.fail(f"{REQUIRE_ENV} is set but {HOW_TO_GET}", pytrace=False)
    p, kv, detail = run_soak(["--vehicle", "px4", "--minutes", "1.25", "--seed", "11", "--restart-after", "30",
                              "--restart-every", "1000"], timeout_s=560)
    assert kv["vehicle"] == "px4", kv
    assert_clean(p, kv, detail)
    assert kv["px4_restarts"] == "1", kv  # PX4 restarted under the daemon once
    # each kind is drawn once before any repeats (goto first, then velocity, hold, waypoints, ...;
    # sigstop, link drop, heartbeat stop, position stop, ...): a short run still spans several
    assert int(kv["command_kinds"]) >= 3 and int(kv["fault_kinds"]) >= 3, kv
