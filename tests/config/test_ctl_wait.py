"""``offboardd ctl`` waiting for an outcome, against a scripted daemon on a real Unix socket:
one line of live progress only on a terminal (a pty), none into a pipe; the final line and the
exit status from the daemon's outcome; a failure exits 1 with the daemon's reason."""

from __future__ import annotations

import json
import os
import pty
import select
import socket
import subprocess
import sys
import threading

import pytest

from daemon.commands import encode_ok, parse_request, encode_error, OutcomeQuery


class ScriptedDaemon:
    """takeoff -> accepted as command 5; outcome 5 -> pending ``polls`` times, then ``final``."""

    def __init__(self, path: str, final: dict, polls: int = 4) -> None:
        self.path, self.final, self.polls = path, final, polls
        self.asked = 0
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.bind(path)
        self.sock.listen(4)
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
            threading.Thread(target=self._conn, args=(conn,), daemon=True).start()

    def _conn(self, conn: socket.socket) -> None:
        with conn, conn.makefile("rb") as rf:
            for line in rf:
                cmd = parse_request(line)
                if isinstance(cmd, OutcomeQuery):
                    self.asked += 1
                    if cmd.id != 5:
                        conn.sendall(encode_error(f"outcome: no command with id {cmd.id}"))
                    elif self.asked <= self.polls:
                        conn.sendall(encode_ok({"id": 5, "cmd": "takeoff", "outcome": "pending", "reason": "",
                                                "progress": f"climbing 0.{self.asked} m of 3.0 m", "elapsed_s": 0.2 * self.asked}))
                    else:
                        conn.sendall(encode_ok({"id": 5, "cmd": "takeoff", **self.final}))
                else:
                    conn.sendall(encode_ok({"state": "engaging", "command": {"id": 5, "cmd": "takeoff", "outcome": "pending"}}))

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2)
        self.sock.close()


OK = {"outcome": "succeeded", "reason": "engaged and climbing (0.5 m up, target 3.0 m)", "progress": "", "elapsed_s": 2.5}
FAIL = {"outcome": "failed", "reason": "arm refused by PX4: Arming denied: Resolve system health failures first (COMMAND_DENIED)",
        "progress": "", "elapsed_s": 1.0}


@pytest.fixture
def path(tmp_path):
    p = f"/tmp/ofbwait-{os.getpid()}-{abs(hash(str(tmp_path))) % 10**8}.sock"
    yield p
    if os.path.exists(p):
        os.unlink(p)


def _ctl(path: str, *argv: str) -> list[str]:
    return [sys.executable, "-m", "daemon", "ctl", "--socket", path, *argv]


def test_progress_on_a_terminal_and_the_outcome(path):
    d = ScriptedDaemon(path, OK)
    try:
        master, slave = pty.openpty()
        p = subprocess.Popen(_ctl(path, "takeoff", "3"), stdout=slave, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
        os.close(slave)
        out = b""
        while True:
            r, _, _ = select.select([master], [], [], 60)
            if not r:
                break
            try:
                chunk = os.read(master, 4096)
            except OSError:
                break
            if not chunk:
                break
            out += chunk
        assert p.wait(30) == 0, p.stderr.read()
        os.close(master)
    finally:
        d.close()
    text = out.decode()
    assert "\r\x1b[Ktakeoff #5: climbing 0.1 m of 3.0 m (0.2 s)" in text, repr(text)
    assert text.rstrip().endswith("ok takeoff: engaged and climbing (0.5 m up, target 3.0 m) [2.5 s]"), repr(text)


def test_no_progress_into_a_pipe_and_failure_exits_1_with_the_reason(path):
    d = ScriptedDaemon(path, FAIL)
    try:
        r = subprocess.run(_ctl(path, "takeoff", "3"), capture_output=True, text=True, timeout=60)
        r2 = subprocess.run(_ctl(path, "takeoff", "3", "--json"), capture_output=True, text=True, timeout=60)
    finally:
        d.close()
    assert r.returncode == 1 and r.stdout == ""
    assert r.stderr.strip() == ("offboardd ctl: takeoff failed: arm refused by PX4: Arming denied: Resolve system health "
                                "failures first (COMMAND_DENIED) [1.0 s]")
    assert r2.returncode == 1
    res = json.loads(r2.stdout)
    assert res == {"ok": False, "cmd": "takeoff", "id": 5, "outcome": "failed", "reason": FAIL["reason"], "progress": "", "elapsed_s": 1.0}
