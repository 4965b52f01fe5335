"""offboardd ctl against a tiny in-test Unix socket server that speaks the protocol."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from daemon import cli, ctl
from daemon.commands import RequestError, encode_error, encode_ok, parse_request

REPO = Path(__file__).resolve().parents[2]


class FakeDaemon:
    """Accepts connections, answers each request line: parse_request -> ok(state) / error."""

    def __init__(self, path: str, state: dict | None = None, silent: bool = False):
        self.path = path
        self.state = state or {"state": "standby", "mode": None, "armed": False, "profile": "sim",
                               "position": {"pos_ned": [1.0, 2.0, -3.0]}}
        self.silent = silent
        self.received: list[dict] = []
        self.commands: list[object] = []
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.bind(path)
        self.sock.listen(8)
        self.sock.settimeout(0.2)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except (socket.timeout, OSError):
                continue
            with conn:
                conn.settimeout(5)
                buf = b""
                try:
                    while not buf.endswith(b"\n"):
                        chunk = conn.recv(65536)
                        if not chunk:
                            break
                        buf += chunk
                except socket.timeout:
                    continue
                if not buf:
                    continue
                self.received.append(json.loads(buf))
                if self.silent:
                    self._stop.wait(10)
                    continue
                try:
                    cmd = parse_request(buf, profiles={"sim", "sitl_x500"})
                except RequestError as exc:
                    conn.sendall(encode_error(exc))
                    continue
                self.commands.append(cmd)
                conn.sendall(encode_ok(self.state))

    def close(self) -> None:
        self._stop.set()
        self.thread.join(5)
        self.sock.close()


@pytest.fixture
def sock_path(tmp_path):
    # AF_UNIX paths are limited to 108 bytes: keep it short
    path = f"/tmp/ofbtest-{os.getpid()}-{abs(hash(str(tmp_path))) % 10**8}.sock"
    yield path
    if os.path.exists(path):
        os.unlink(path)


@pytest.fixture
def daemon(sock_path):
    d = FakeDaemon(sock_path)
    yield d
    d.close()


def run_ctl(path: str, *args: str) -> int:
    return cli.main(["ctl", "--socket", path, *args])


def test_status_human_and_json(daemon, capsys):
    assert run_ctl(daemon.path, "status") == 0
    out = capsys.readouterr().out
    assert "state" in out and "standby" in out
    assert "position.pos_ned  [1.000, 2.000, -3.000]" in out  # nested keys dotted
    assert run_ctl(daemon.path, "status", "--json") == 0
    assert json.loads(capsys.readouterr().out) == daemon.state
    assert daemon.received == [{"cmd": "status"}, {"cmd": "status"}]


COMMAND_LINES = [
    (["engage", "posctl"], {"cmd": "engage", "mode": "POSCTL"}),
    (["takeoff"], {"cmd": "takeoff"}),
    (["takeoff", "3"], {"cmd": "takeoff", "alt_m": 3.0}),
    (["goto", "5", "0", "-3"], {"cmd": "goto", "n": 5.0, "e": 0.0, "d": -3.0}),
    (["goto", "5", "0", "-3", "--yaw", "90"], {"cmd": "goto", "n": 5.0, "e": 0.0, "d": -3.0, "yaw_rad": math.pi / 2}),
    (["velocity", "1", "0", "-0.5"], {"cmd": "velocity", "vn": 1.0, "ve": 0.0, "vd": -0.5}),
    (["velocity", "1", "0", "0", "--yaw-rate", "30", "--for", "2"],
     {"cmd": "velocity", "vn": 1.0, "ve": 0.0, "vd": 0.0, "yaw_rate_rad_s": math.radians(30), "ttl_s": 2.0}),
    (["hold"], {"cmd": "hold"}),
    (["land"], {"cmd": "land"}),
    (["release"], {"cmd": "release"}),
    (["profile", "sitl_x500"], {"cmd": "profile", "name": "sitl_x500"}),
    (["sticks", "0", "0.5", "-0.25", "0.5"], {"cmd": "sticks", "roll": 0.0, "pitch": 0.5, "yaw": -0.25, "throttle": 0.5}),
    (["follow", "1", "2", "-3", "0.5", "0", "0"],
     {"cmd": "follow", "n": 1.0, "e": 2.0, "d": -3.0, "vn": 0.5, "ve": 0.0, "vd": 0.0}),
    (["follow", "1", "2", "-3", "0.5", "0", "0", "--offset", "0", "-2", "0"],
     {"cmd": "follow", "n": 1.0, "e": 2.0, "d": -3.0, "vn": 0.5, "ve": 0.0, "vd": 0.0, "offset": [0.0, -2.0, 0.0]}),
    (["follow", "1", "2", "-3", "0.5", "0", "0", "--acc", "-0.3", "1", "0"],
     {"cmd": "follow", "n": 1.0, "e": 2.0, "d": -3.0, "vn": 0.5, "ve": 0.0, "vd": 0.0, "an": -0.3, "ae": 1.0, "ad": 0.0}),
]


@pytest.mark.parametrize("argv,sent", COMMAND_LINES, ids=[" ".join(a) for a, _ in COMMAND_LINES])
def test_command_line_sends_the_request_and_the_daemon_accepts_it(daemon, capsys, argv, sent):
    # about the request and its acceptance: commands that wait for their outcome are told not to
    # (this fake daemon tracks no outcomes; tests/service/test_ctl_outcomes.py has the real one)
    no_wait = ["--no-wait"] if argv[0] in ctl.WAIT_S else []
    assert run_ctl(daemon.path, *argv, *no_wait) == 0
    assert daemon.received == [sent]
    assert len(daemon.commands) == 1  # the real parser accepted what the client sent
    assert capsys.readouterr().out.startswith("ok state=standby")


def test_waiting_command_without_an_outcome_id_fails_rather_than_claiming_success(daemon, capsys):
    # a daemon that only acknowledges (no command id) cannot tell ctl what happened: exit 1, not 0
    assert run_ctl(daemon.path, "takeoff", "3") == 1
    assert "does not report outcomes (use --no-wait)" in capsys.readouterr().err


def test_rejected_command_exits_1_with_the_reason(daemon, capsys):
    assert run_ctl(daemon.path, "profile", "x500") == 1
    err = capsys.readouterr().err
    assert "rejected: profile: name: unknown profile 'x500'" in err
    assert run_ctl(daemon.path, "goto", "0", "0", "5") == 1  # below ground: the daemon's limits
    assert "goto: d: altitude" in capsys.readouterr().err
    assert daemon.commands == []


def test_usage_errors_exit_64_without_contacting_the_daemon(daemon, capsys):
    for argv in (["goto", "1", "2"], ["goto", "1", "2", "nan"], ["engage", "FLY"], ["velocity", "1", "0", "0", "--for", "-1"],
                 ["bogus"]):
        with pytest.raises(SystemExit) as info:
            run_ctl(daemon.path, *argv)
        assert info.value.code == 64, argv
    assert daemon.received == []


def test_waypoints_yaml_and_csv_files(daemon, tmp_path, capsys):
    y = tmp_path / "square.yaml"
    y.write_text("cruise_speed_m_s: 2\npoints:\n  - [0, 0, -3]\n  - [5, 0, -3, 90]\n  - {n: 5, e: 5, d: -3, yaw_deg: 180}\n")
    assert run_ctl(daemon.path, "waypoints", str(y), "--no-wait") == 0
    sent = daemon.received[-1]
    assert sent["cmd"] == "waypoints" and sent["cruise_speed_m_s"] == 2.0
    assert sent["points"] == [[0.0, 0.0, -3.0, None], [5.0, 0.0, -3.0, pytest.approx(math.pi / 2)],
                              [5.0, 5.0, -3.0, pytest.approx(math.pi)]]
    c = tmp_path / "line.csv"
    c.write_text("n,e,d,yaw_deg\n# comment\n0,0,-2\n3,4,-2,45\n")
    assert run_ctl(daemon.path, "waypoints", str(c), "--speed", "1.5", "--radius", "0.4", "--no-wait") == 0
    sent = daemon.received[-1]
    assert sent["points"] == [[0.0, 0.0, -2.0, None], [3.0, 4.0, -2.0, pytest.approx(math.pi / 4)]]
    assert sent["cruise_speed_m_s"] == 1.5 and sent["acceptance_radius_m"] == 0.4
    assert len(daemon.commands) == 2


@pytest.mark.parametrize("name,text,reason", [
    ("a.csv", "0,0\n", "line 1: expected n,e,d[,yaw_deg], got 2 columns"),
    ("b.csv", "0,0,x\n", "line 1: not a number"),
    ("c.yaml", "points: [[0, 0, -2], [1, .nan, -2]]\n", "point 2[1]: must be finite"),
    ("d.yaml", "[[0, 0, -2], [1, 2]]\n", "point 2: a point is"),
    ("e.yaml", "points: [\n", "invalid YAML"),
    ("f.yaml", "speed: 3\npoints: [[0, 0, -2]]\n", "unknown key(s) speed"),
    ("g.yaml", "[]\n", "no points"),
    ("h.yaml", "- {n: 1, e: 2}\n", "missing d"),
])
def test_bad_waypoint_file_exits_65_and_sends_nothing(daemon, tmp_path, capsys, name, text, reason):
    p = tmp_path / name
    p.write_text(text)
    assert run_ctl(daemon.path, "waypoints", str(p)) == 65
    assert reason in capsys.readouterr().err
    assert daemon.received == []


def test_missing_waypoint_file_exits_65(daemon, tmp_path, capsys):
    assert run_ctl(daemon.path, "waypoints", str(tmp_path / "none.yaml")) == 65
    assert "cannot read" in capsys.readouterr().err


def test_unreachable_daemon_exits_69(tmp_path, sock_path, capsys):
    assert run_ctl(sock_path, "status") == 69  # no socket at all
    assert "no socket at" in capsys.readouterr().err
    # a socket file with nobody listening
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(sock_path)
    s.close()
    assert run_ctl(sock_path, "hold") == 69
    assert "connection refused" in capsys.readouterr().err


def test_daemon_that_never_answers_exits_69(sock_path, capsys):
    d = FakeDaemon(sock_path, silent=True)
    try:
        assert cli.main(["ctl", "--socket", sock_path, "--timeout", "0.3", "status"]) == 69
        assert "no reply" in capsys.readouterr().err
    finally:
        d.close()


def test_unreachable_exit_code_as_a_process(sock_path):
    r = subprocess.run([sys.executable, "-m", "daemon", "ctl", "--socket", sock_path, "status"],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 69
    assert "Traceback" not in r.stderr


def test_watch_repeats_and_survives_a_restart(sock_path, capsys, monkeypatch):
    """--watch polls; when the daemon goes away it says so and keeps going (Ctrl-C ends it, exit 0)."""
    d = FakeDaemon(sock_path)
    polls = {"n": 0}

    def fake_sleep(_s: float) -> None:
        polls["n"] += 1
        if polls["n"] == 2:
            d.close()
            os.unlink(sock_path)
        if polls["n"] == 4:
            raise KeyboardInterrupt

    monkeypatch.setattr(ctl.time, "sleep", fake_sleep)
    assert cli.main(["ctl", "--socket", sock_path, "status", "--watch", "--json", "--interval", "0.01"]) == 0
    captured = capsys.readouterr()
    lines = captured.out.strip().splitlines()
    assert len(lines) == 2 and all(json.loads(x)["state"] == "standby" for x in lines)
    assert "no socket at" in captured.err
    assert d.received == [{"cmd": "status"}, {"cmd": "status"}]


def test_watch_exits_69_when_never_reachable(sock_path, capsys):
    assert cli.main(["ctl", "--socket", sock_path, "status", "--watch"]) == 69


def test_socket_resolution(monkeypatch):
    import argparse

    ns = argparse.Namespace(socket=None, instance=None)
    assert ctl.resolve_socket(ns, env={}) == "/run/offboardd/offboardd.sock"
    assert ctl.resolve_socket(argparse.Namespace(socket=None, instance="2"), env={}) == "/run/offboardd-2/offboardd.sock"
    assert ctl.resolve_socket(ns, env={"OFFBOARDD_SOCKET": "/x.sock"}) == "/x.sock"
    assert ctl.resolve_socket(argparse.Namespace(socket="/y.sock", instance="2"), env={"OFFBOARDD_SOCKET": "/x"}) == "/y.sock"


def test_help_lists_every_command():
    r = subprocess.run([sys.executable, "-m", "daemon", "ctl", "--help"], capture_output=True, text=True,
                       timeout=60, cwd=REPO)
    assert r.returncode == 0
    for word in ("status", "engage", "takeoff", "goto", "velocity", "hold", "land", "release", "profile",
                 "sticks", "waypoints", "follow", "69"):
        assert word in r.stdout
