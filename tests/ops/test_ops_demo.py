"""``offboardd demo``: the tracking-error geometry it reports, and that it stops every process it
started when interrupted (Ctrl-C) or when the flight fails."""

from __future__ import annotations

import json
import math
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from daemon.demo import dist_to_path, square

ROOT = Path(__file__).resolve().parents[2]


def test_square_and_distance_to_the_planned_path():
    c = square((1.0, 2.0, -3.0), 4.0)
    assert c == [(5.0, 2.0, -3.0), (5.0, 6.0, -3.0), (1.0, 6.0, -3.0), (1.0, 2.0, -3.0)]
    path = [(1.0, 2.0, -3.0)] + c
    assert dist_to_path((3.0, 2.0, -3.0), path) == 0.0  # on the first leg
    assert math.isclose(dist_to_path((3.0, 1.5, -3.0), path), 0.5)  # beside it
    assert math.isclose(dist_to_path((3.0, 4.0, -3.0), path), 2.0)  # the middle: 2 m from every side
    assert math.isclose(dist_to_path((5.0, 2.0, -2.0), path), 1.0)  # above a corner
    assert math.isclose(dist_to_path((6.0, 7.0, -3.0), path), math.sqrt(2.0))  # beyond a corner, not the line's extension


def _children(pid: int) -> set[int]:
    out = set()
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.add(int(d))
            except (OSError, ValueError, IndexError):
                pass  # the process exited between listdir and open: not a child any more
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _start_demo(tmp_path: Path, *args: str, sigint: int = signal.SIG_DFL) -> subprocess.Popen:
    """The demo as its own process, with the SIGINT disposition it inherits set explicitly (not
    whatever this test runner happens to have: a runner started as a background job of a
    non-interactive shell has SIGINT ignored, and its children inherit that)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "daemon", "demo", "--output-dir", str(tmp_path / "out"), "--no-plot", *args],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, sigint))


def _read_until(proc: subprocess.Popen, text: str, wall_s: float) -> str:
    """Output until a line containing ``text`` (generous wall bound: process start-up)."""
    buf = b""
    end = time.monotonic() + wall_s
    assert proc.stdout is not None
    while time.monotonic() < end and text.encode() not in buf:
        r, _, _ = select.select([proc.stdout], [], [], 0.5)
        if r:
            chunk = os.read(proc.stdout.fileno(), 65536)
            if not chunk:
                break
            buf += chunk
    out = buf.decode(errors="replace")
    assert text in out, out
    return out


@pytest.mark.timeout(180)
@pytest.mark.parametrize("inherited", ["sigint_default", "sigint_ignored"])
def test_ctrl_c_mid_flight_stops_the_sim_and_the_daemon(tmp_path, inherited):
    """Ctrl-C (SIGINT) mid-flight: exit 130, every process it started stopped. Also when the demo
    was started with SIGINT ignored: it installs its own handler at start."""
    demo = _start_demo(tmp_path, sigint=signal.SIG_IGN if inherited == "sigint_ignored" else signal.SIG_DFL)
    try:
        _read_until(demo, "take-off to", 90.0)
        kids = _children(demo.pid)
        time.sleep(2.0)  # in the air or climbing
        assert len(kids) >= 2, kids  # the simulator and the daemon
        demo.send_signal(signal.SIGINT)
        out, _ = demo.communicate(timeout=60)
        print(out.decode(errors="replace")[-1500:])
        assert demo.returncode == 130
        assert b"interrupted" in out
        left = [p for p in kids if _alive(p)]
        assert not left, f"processes left running: {left}"
    finally:
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGKILL)
            demo.wait()


@pytest.mark.timeout(180)
def test_failed_flight_exits_1_and_stops_everything(tmp_path):
    demo = _start_demo(tmp_path, "--alt", "0.5")  # below limits.min_takeoff_alt_m: the daemon refuses
    try:
        # the chunk that holds "take-off to" may already hold the refusal: keep what was read
        head = _read_until(demo, "take-off to", 90.0)
        kids = _children(demo.pid)
        out, _ = demo.communicate(timeout=60)
        text = head + out.decode(errors="replace")
        print(text[-1500:])
        assert demo.returncode == 1
        assert "FAILED: the daemon refused 'takeoff'" in text and "alt_m" in text
        assert not [p for p in kids if _alive(p)]
        summary = json.loads((tmp_path / "out" / "summary.json").read_text())
        assert summary["exit_code"] == 1
        assert (tmp_path / "out" / "daemon.log").stat().st_size > 0
    finally:
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGKILL)
            demo.wait()
