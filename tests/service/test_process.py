"""``offboardd run`` as a process: SIGHUP reloads (bad file keeps the old config flying, a good
one applies without a bump), SIGTERM while engaged hands the vehicle to Hold and exits cleanly."""

from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest

import contextlib
import socket
import threading

from daemon.sim.testing import start_sim
from tests.service.harness import HOLD, daemon_process

pytestmark = pytest.mark.timeout(200)


def test_sighup_reload_and_sigterm_while_engaged(tmp_path):
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify.sock"))
    notify.settimeout(0.05)
    # read it continuously, like systemd: the kernel queues only ~10 datagrams (the daemon's
    # sends are non-blocking and would be dropped beyond that)
    received: list[str] = []
    stop = threading.Event()

    def collect():
        while not stop.is_set():
            with contextlib.suppress(socket.timeout, OSError):
                received.append(notify.recv(4096).decode())

    collector = threading.Thread(target=collect, daemon=True)
    collector.start()
    seen = [0]

    def _drain(_sock):
        new = received[seen[0]:]
        seen[0] += len(new)
        return new

    env = {"NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "2000000"}
    with start_sim() as sim, daemon_process(sim, tmp=str(tmp_path), env_extra=env) as d:
        st = d.wait_ready(lambda s: s["connected"] and s["state"] == "standby" and s["flight_mode"] != "UNKNOWN")
        assert st["profile"] == "sim"
        msgs = _drain(notify)
        assert any("READY=1" in m for m in msgs), msgs
        assert any("STATUS=standby" in m for m in msgs), msgs
        # the client talks to it too: status as JSON, and takeoff from the command line
        p = subprocess.run([os.sys.executable, "-m", "daemon", "ctl", "--socket", d.sock, "status", "--json"], capture_output=True, timeout=30)
        assert p.returncode == 0, p.stderr
        import json as _json
        assert _json.loads(p.stdout)["state"] == "standby"
        g = sim.control.truth()["pos_ned"]
        p = subprocess.run([os.sys.executable, "-m", "daemon", "ctl", "--socket", d.sock, "takeoff", "2"], capture_output=True, timeout=30)
        assert p.returncode == 0, p.stderr + p.stdout
        d.wait_ready(lambda s: s["state"] == "engaged")
        sim.control.wait_for(lambda t: t["pos_ned"][2] < g[2] - 1.7 and abs(t["vel_ned"][2]) < 0.2, 20.0)
        msgs = _drain(notify)
        assert any("STATUS=engaged AUTO" in m for m in msgs), [m for m in msgs if "WATCHDOG" not in m]
        assert sum("WATCHDOG=1" in m for m in msgs) >= 2, msgs  # while the loop is healthy
        good_text = open(d.config_path).read()

        # a bad file: rejected with the reason, the old config keeps flying
        with open(d.config_path, "w") as f:
            f.write(good_text.replace("rate_hz: 50", "rate_hz: 5000"))
        os.kill(d.proc.pid, signal.SIGHUP)
        sim.control.sleep_sim(1.0)
        ev = [e for e in d.log_events() if e.get("event") == "reload_rejected"]
        assert ev and "rate_hz" in ev[-1]["error"]
        st = d.ctl("status")["state"]
        assert st["state"] == "engaged" and st["loop"]["rate_hz"] == 50.0 and st["profile"] == "sim"
        assert sim.control.truth()["mode"] == "OFFBOARD"

        # a good file changing the profile (px4_default: other hover thrust, no drag feed-forward):
        # applied between ticks, no bump. Hover wanders by up to ~0.4 m peak to peak on the
        # sim's estimate, so the bound is against the altitude band held before the reload.
        before = [sim.control.sleep_sim(0.2) for _ in range(10)]
        z_mean = sum(t["pos_ned"][2] for t in before) / len(before)
        with open(d.config_path, "w") as f:
            f.write(good_text.replace("rate_hz: 50", "rate_hz: 50\n  profile: px4_default"))
        os.kill(d.proc.pid, signal.SIGHUP)
        after = [sim.control.sleep_sim(0.2) for _ in range(10)]
        st = d.ctl("status")["state"]
        assert [e for e in d.log_events() if e.get("event") == "reloaded"], d.tail()
        assert st["profile"] == "px4_default" and st["state"] == "engaged"
        dz = max(abs(t["pos_ned"][2] - z_mean) for t in after)
        vz = max(abs(t["vel_ned"][2]) for t in after)
        print(f"reload: altitude within {dz:.2f} m of the band before, |vz| max {vz:.2f} m/s")
        assert dz < 0.5 and vz < 0.4 and all(t["mode"] == "OFFBOARD" for t in after)

        # SIGTERM while engaged: Hold first, then a clean exit
        t_sim = sim.control.truth()["t_s"]
        t0 = time.monotonic()
        os.kill(d.proc.pid, signal.SIGTERM)
        rc = d.proc.wait(timeout=15.0)
        took = time.monotonic() - t0
        print(f"sigterm: exit {rc} after {took:.2f} s wall")
        assert rc == 0, d.tail()
        tr = sim.control.wait_for(lambda t: t["mode"] == HOLD, 3.0)
        assert not tr["crashed"]
        tr = sim.control.sleep_sim(2.0)
        assert tr["mode"] == HOLD and tr["armed"] and not tr["crashed"]
        events, _ = sim.control.events()
        after = [e for e in events if e["t_s"] >= t_sim and e.get("event") in ("mode", "failsafe")]
        assert after and after[0].get("event") == "mode" and after[0].get("source") == "command", after  # our Hold, not PX4's offboard loss
        events = [e.get("event") for e in d.log_events()]
        assert "shutdown_hold" in events and "offboardd_stopped" in events
        assert not os.path.exists(d.sock)
    time.sleep(0.2)
    stop.set()
    collector.join(1.0)
    notify.close()
    assert any("STOPPING=1" in m for m in received)
    assert any("RELOADING=1" in m for m in received)


def test_bad_config_exits_78(tmp_path):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("control:\n  rate_hz: nope\n")
    p = subprocess.run([os.sys.executable, "-m", "daemon", "run", "--config", str(cfg), "--socket", str(tmp_path / "s.sock")],
                       capture_output=True, timeout=60)
    assert p.returncode == 78
    assert b"rate_hz" in p.stderr
