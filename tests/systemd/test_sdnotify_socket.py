"""daemon.sdnotify against a real AF_UNIX datagram socket, as systemd's manager receives it."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
import uuid
from pathlib import Path

import pytest

from daemon import sdnotify

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def receiver(tmp_path):
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(5)
    yield path, sock
    sock.close()


@pytest.fixture
def abstract_receiver():
    name = f"offboardd-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(5)
    yield "@" + name, sock
    sock.close()


def recv(sock: socket.socket) -> list[str]:
    return sock.recv(4096).decode().split("\n")


def test_ready_status_watchdog_stopping_reach_the_socket(receiver):
    path, sock = receiver
    env = {"NOTIFY_SOCKET": path}
    assert sdnotify.ready("connected, serving /run/offboardd/offboardd.sock", env=env)
    assert recv(sock) == ["READY=1", "STATUS=connected, serving /run/offboardd/offboardd.sock"]
    assert sdnotify.watchdog(env=env)
    assert recv(sock) == ["WATCHDOG=1"]
    assert sdnotify.status("engaged\nPOSCTL", env=env)
    assert recv(sock) == ["STATUS=engaged POSCTL"]  # one line: a newline would start a new field
    assert sdnotify.stopping("handing over to Hold", env=env)
    assert recv(sock) == ["STOPPING=1", "STATUS=handing over to Hold"]
    assert sdnotify.reloading(env=env)
    fields = recv(sock)
    assert fields[0] == "RELOADING=1" and fields[1].startswith("MONOTONIC_USEC=") and int(fields[1].split("=")[1]) > 0


def test_abstract_namespace_socket(abstract_receiver):
    name, sock = abstract_receiver
    assert sdnotify.ready(env={"NOTIFY_SOCKET": name})
    assert recv(sock) == ["READY=1"]


def test_environment_is_read_by_default(receiver, monkeypatch):
    path, sock = receiver
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    assert sdnotify.watchdog()
    assert recv(sock) == ["WATCHDOG=1"]


def test_no_op_without_notify_socket(monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    assert sdnotify.ready() is False
    assert sdnotify.watchdog(env={}) is False
    assert sdnotify.status("x", env={"NOTIFY_SOCKET": ""}) is False
    assert sdnotify.notify("READY=1", env={"NOTIFY_SOCKET": "relative/path"}) is False


def test_absent_receiver_does_not_raise_or_block(tmp_path):
    assert sdnotify.ready(env={"NOTIFY_SOCKET": str(tmp_path / "nobody.sock")}) is False


@pytest.mark.timeout(30)  # a blocking send would hang here: fail instead
def test_full_receiver_does_not_block(tmp_path):
    """A receiver that never reads: sends fail fast (EAGAIN) instead of blocking the loop."""
    path = str(tmp_path / "full.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
    sock.bind(path)
    try:
        env = {"NOTIFY_SOCKET": path}
        results = [sdnotify.status("x" * 200, env=env) for _ in range(2000)]
        assert results[0] is True
        assert False in results  # eventually the queue is full and the message is dropped
    finally:
        sock.close()


def test_watchdog_interval_from_environment():
    assert sdnotify.watchdog_usec({}) is None
    assert sdnotify.watchdog_interval_s({"WATCHDOG_USEC": "2000000"}) == 1.0  # half of WatchdogSec=2
    assert sdnotify.watchdog_usec({"WATCHDOG_USEC": "0"}) is None
    assert sdnotify.watchdog_usec({"WATCHDOG_USEC": "abc"}) is None
    mine = {"WATCHDOG_USEC": "500000", "WATCHDOG_PID": str(os.getpid())}
    assert sdnotify.watchdog_interval_s(mine) == 0.25
    other = {"WATCHDOG_USEC": "500000", "WATCHDOG_PID": str(os.getpid() + 1)}
    assert sdnotify.watchdog_usec(other) is None  # meant for another process


def test_from_a_child_process_like_systemd_starts_it(receiver):
    """The daemon runs as its own process with NOTIFY_SOCKET in its environment."""
    path, sock = receiver
    code = textwrap.dedent("""
        from daemon import sdnotify
        assert sdnotify.watchdog_interval_s() == 1.0
        sdnotify.ready("up")
        sdnotify.watchdog()
    """)
    env = dict(os.environ, NOTIFY_SOCKET=path, WATCHDOG_USEC="2000000")
    env.pop("WATCHDOG_PID", None)
    r = subprocess.run([sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert recv(sock) == ["READY=1", "STATUS=up"]
    assert recv(sock) == ["WATCHDOG=1"]
