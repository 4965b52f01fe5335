"""Run bench/soak.py as the suite's short soaks do, and judge its last line (``soak key=value ...``)."""

from __future__ import annotations

import os
import subprocess
import sys

SOAK = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "bench", "soak.py")


def run_soak(args: list[str], timeout_s: float) -> tuple[subprocess.CompletedProcess[str], dict[str, str], str]:
    """(process, the last line's key=values, the tail of its report for an assertion message)."""
    p = subprocess.run([sys.executable, SOAK, *args, "-q"], capture_output=True, text=True, timeout=timeout_s)
    lines = p.stdout.strip().splitlines()
    assert lines and lines[-1].startswith("soak "), p.stdout[-2000:] + p.stderr[-3000:]
    print(lines[-1])
    kv = dict(x.split("=", 1) for x in lines[-1].split()[1:])
    return p, kv, p.stderr[-4000:]


def assert_clean(p: subprocess.CompletedProcess[str], kv: dict[str, str], detail: str) -> None:
    """No crash, no unhandled exception, nothing stuck, SIGTERM exit 0, RSS and fds flat; and the
    daemon was exercised (commands flown, faults injected); the soak's own verdict agrees."""
    assert kv["crashes"] == "0", detail
    assert kv["exceptions"] == "0", detail
    assert kv["stuck"] == "0", detail
    assert kv["restart_touched"] == "0", detail
    assert kv["exit_code"] == "0", detail
    assert float(kv["rss_growth_mb"]) < 20.0, detail
    # fds that come and go (bench/soak.py FD_SLACK: a flight log, a client, a reconnect); a leak is far more
    assert int(kv["fds_end"]) - int(kv["fds_start"]) <= 4, detail
    assert int(kv["commands"]) >= 5 and int(kv["faults"]) >= 1, kv
    assert p.returncode == 0, detail
