"""``offboardd sim`` options and errors, the control channel's error handling, and the
start_sim harness itself (clean errors, process group killed)."""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import subprocess
import sys
import time

import pytest

from daemon.sim.testing import SimClient, SimError, free_udp_port, start_sim

PY = [sys.executable, "-m", "daemon", "sim"]
FREE = ["--mavlink-bind-port", "0", "--gcs-bind-port", "0", "--control-port", "0"]


def run_cli(args: list[str], timeout: float = 30) -> subprocess.CompletedProcess[str]:
    return subprocess.run(PY + args, capture_output=True, text=True, timeout=timeout)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("args, needle", [
    (["--param", "NOT_A_PARAM=1"], "unknown parameter 'NOT_A_PARAM'"),
    (["--param", "COM_OBL_RC_ACT=1.5"], "COM_OBL_RC_ACT is INT32"),
    (["--param", "COM_OF_LOSS_T"], "expected NAME=VALUE"),
    (["--model", "nope"], "unknown vehicle model 'nope'"),
    (["--wind", "1,2"], "expected N,E,D[,GUST]"),
    (["--mavlink-port", "70000"], "port must be in 0..65535"),
])
def test_bad_options_exit_64_naming_the_problem(args: list[str], needle: str) -> None:
    r = run_cli(FREE + args)
    assert r.returncode == 64, (r.returncode, r.stderr)
    assert needle in r.stderr, r.stderr


def _start_and_read_ready(args: list[str]) -> tuple[subprocess.Popen[bytes], dict]:
    p = subprocess.Popen(PY + args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, start_new_session=True)
    assert p.stdout is not None
    r, _, _ = select.select([p.stdout], [], [], 30)
    assert r, "no ready line"
    return p, json.loads(p.stdout.readline())["sim_ready"]


@pytest.mark.timeout(60)
def test_instance_offsets_ports_like_px4_and_sigterm_exits_0() -> None:
    n = 151  # far from the ports a real SITL or another test would use
    p, info = _start_and_read_ready(["--instance", str(n), "--instant", "--wind", "3,-1,0", "--seed", "4"])
    try:
        assert info["mavlink_target"] == 14540 + n and info["mavlink_bind"] == 14580 + n
        assert info["gcs_target"] == 14550 and info["gcs_bind"] == 18570 + n
        assert info["control_port"] == 14700 + n
        client = SimClient(info["control_port"])
        assert client.truth()["wind_ned"] == pytest.approx([3.0, -1.0, 0.0])  # no gusts asked for
        client.close()
    finally:
        os.killpg(p.pid, signal.SIGTERM)
        assert p.wait(timeout=10) == 0


@pytest.mark.timeout(60)
def test_control_channel_rejects_bad_requests_and_changes_nothing() -> None:
    with start_sim() as sim:
        s = socket.create_connection(("127.0.0.1", sim.control_port), timeout=5)
        f = s.makefile("rwb")

        def ask(line: bytes) -> dict:
            f.write(line + b"\n")
            f.flush()
            return json.loads(f.readline())

        assert "not JSON" in ask(b"{nope")["error"]
        assert "unknown cmd 'fly'" in ask(b'{"cmd": "fly"}')["error"]
        r = ask(b'{"cmd": "sticks", "roll": 3}')
        assert not r["ok"] and "'roll'" in r["error"] and "[-1" in r["error"]
        r = ask(b'{"cmd": "set_param", "name": "MPC_XY_P", "value": "fast"}')
        assert not r["ok"] and "MPC_XY_P" in r["error"]
        r = ask(b'{"cmd": "inject", "fault": "gremlins"}')
        assert not r["ok"] and "'fault'" in r["error"]
        r = ask(b'{"cmd": "inject", "fault": "packet_loss", "pct": 150}')
        assert not r["ok"] and "'pct'" in r["error"]
        r = ask(b'{"cmd": "mode_switch", "mode": "MISSION"}')
        assert not r["ok"] and "'mode'" in r["error"]
        # nothing changed
        assert sim.control.get_param("MPC_XY_P") == pytest.approx(0.95)
        st = sim.control.status()["links"]["onboard"]["faults"]
        assert st == {"drop": False, "delay_s": 0.0, "loss_pct": 0.0, "loss_pattern": None, "heartbeats": True, "health": True, "position_stream": "normal"}
        assert sim.control.truth()["rc"]["connected"] is False
        s.close()


@pytest.mark.timeout(60)
def test_start_sim_reports_a_failed_start_with_its_stderr() -> None:
    with pytest.raises(SimError) as err:
        start_sim(params={"NOT_A_PARAM": 1})
    assert "exited with 64" in str(err.value) and "NOT_A_PARAM" in str(err.value)


@pytest.mark.timeout(60)
def test_start_sim_kills_the_process_group_on_exit() -> None:
    with start_sim() as sim:
        pid = sim.proc.pid
        assert sim.alive()
    time.sleep(0.2)
    with pytest.raises(ProcessLookupError):
        os.killpg(pid, 0)


@pytest.mark.timeout(60)
def test_watch_pid_ends_an_orphaned_vehicle() -> None:
    parent = subprocess.Popen(["sleep", "1.5"])
    # its own target port and no GCS link: the default target, 14540, is PX4 SITL instance 0's
    # daemon port, and a CI run's PX4 test daemon there heard this sim as a second vehicle
    p, _ = _start_and_read_ready(FREE + ["--mavlink-port", str(free_udp_port()), "--no-gcs", "--instant",
                                         "--watch-pid", str(parent.pid)])
    try:
        parent.wait(timeout=10)
        assert p.wait(timeout=20) == 0  # it noticed and shut down cleanly
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=5)
