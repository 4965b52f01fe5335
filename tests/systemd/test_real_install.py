"""The README's Raspberry Pi install under a real systemd (a booted container, tests/systemd/nspawn.py):
the installed service, READY=1 and STATUS=, the socket's permissions, the journal.

Issue 14, points 1, 2, 3 and 7. Judged by what systemd reports (systemctl show/status, the
journal, /proc of the service's process) and by the daemon's own socket.
"""

from __future__ import annotations

import json
import re
import time

import pytest

from tests.systemd import nspawn
from tests.systemd.realsys import (HOLD, USER_IN_GROUP, USER_OTHER, VENV_BIN, WALL_S, Service, boot_box, restart_on,
                                   takeoff, wait_status)

pytestmark = pytest.mark.timeout(600)

UNIT_FILE = nspawn.REPO / "systemd" / "offboardd.service"
# directives of the shipped unit and the value `systemctl show` reports for each when systemd
# applied the file unchanged (None: the same text as in the file)
SHOWN = {"WatchdogSec": ("WatchdogUSec", None), "TimeoutStopSec": ("TimeoutStopUSec", None),
         "RestartSec": ("RestartUSec", None), "TimeoutStartSec": ("TimeoutStartUSec", None),
         "StartLimitIntervalSec": ("StartLimitIntervalUSec", None)}
NOT_SHOWN_AS_WRITTEN = {
    "Description", "After", "ExecStart", "ExecReload", "Environment", "DeviceAllow", "SystemCallFilter",
    "SystemCallErrorNumber", "CapabilityBoundingSet", "AmbientCapabilities", "RestrictAddressFamilies",
    "RuntimeDirectory", "StateDirectory", "ConfigurationDirectory", "WantedBy", "RuntimeDirectoryMode",
    "StateDirectoryMode", "RestrictNamespaces", "SystemCallArchitectures",
}


def unit_directives(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for ln in text.splitlines():
        ln = ln.strip()
        if ln and not ln.startswith(("#", ";", "[")):
            k, _, v = ln.partition("=")
            out.setdefault(k.strip(), []).append(v.strip())
    return out


def proc_status(box, pid: int) -> dict[str, str]:
    return dict((k, v.strip()) for k, _, v in (ln.partition(":") for ln in box.c.read(f"/proc/{pid}/status").splitlines()))


@pytest.fixture
def flight(box):
    sim = box.start_sim()
    f = restart_on(box, sim)
    yield f
    box.c.run(["systemctl", "stop", f.service.unit], check=False)
    sim.stop()


@pytest.fixture(scope="module")
def readme_box(installed, tmp_path_factory):
    """A container of its own: what the install left, untouched by the other tests."""
    b = boot_box(installed, tmp_path_factory.mktemp("nspawn-readme"))
    try:
        b.install()
        yield b
    finally:
        b.c.stop()


def test_readme_install_gives_an_active_service_as_its_user_with_the_shipped_hardening(readme_box):
    """Point 1: sysusers, /etc/offboardd, check-config, the unit, daemon-reload, enable --now."""
    box = readme_box
    print("\n\n".join(map(str, box.steps)))
    lines = [s.line for s in box.steps]
    for needed in ("systemd-sysusers", "check-config", "cp systemd/offboardd.service /etc/systemd/system/",
                   "daemon-reload", "enable --now offboardd"):
        assert any(needed in ln for ln in lines), f"the README's install block has no {needed!r} line: {lines}"
    assert all(s.rc == 0 for s in box.steps)
    check = next(s for s in box.steps if "check-config" in s.line)
    assert check.output.startswith("OK /etc/offboardd/offboardd.yaml"), check.output
    status = next(s for s in box.steps if s.line.endswith("ctl status"))
    assert re.search(r"^state\s+standby", status.output, re.M), status.output  # the README's last line, as its user

    svc = Service(box)
    p = svc.show("ActiveState", "SubState", "UnitFileState", "FragmentPath", "DropInPaths", "MainPID", "NRestarts", "Result")
    assert (p["ActiveState"], p["SubState"], p["UnitFileState"]) == ("active", "running", "enabled"), p
    assert p["FragmentPath"] == "/etc/systemd/system/offboardd.service" and p["DropInPaths"] == "", p
    assert p["NRestarts"] == "0", p  # it started first time, not after a crash loop
    # what systemd runs is the shipped file, byte for byte
    assert box.c.read("/etc/systemd/system/offboardd.service") == UNIT_FILE.read_text()

    # the process: the dedicated user, its groups, no privileges, a seccomp filter
    pid = int(p["MainPID"])
    st = proc_status(box, pid)
    user = box.c.run(["getent", "passwd", "offboardd"]).stdout.split(":")
    dialout = box.c.run(["getent", "group", "dialout"]).stdout.split(":")[2]
    assert user[5] == "/var/lib/offboardd" and user[6].strip() in ("/usr/sbin/nologin", "/sbin/nologin"), user
    assert st["Uid"].split() == [user[2]] * 4 and st["Gid"].split() == [user[3]] * 4, st
    assert dialout in st["Groups"].split(), st  # SupplementaryGroups=dialout and the sysusers `m` line
    assert st["NoNewPrivs"] == "1" and st["Seccomp"] == "2", st
    assert int(st["CapEff"], 16) == 0 and int(st["CapBnd"], 16) == 0 and int(st["CapPrm"], 16) == 0, st
    assert box.c.read(f"/proc/{pid}/cmdline").split("\0")[1:4] == [VENV_BIN, "run", "--config"]

    # every other directive of the file is in force as written
    want = unit_directives(UNIT_FILE.read_text())
    keys = [k for k in want if k not in NOT_SHOWN_AS_WRITTEN]
    shown = svc.show(*[SHOWN.get(k, (k, None))[0] for k in keys])
    differ = {k: (want[k][-1], shown.get(SHOWN.get(k, (k, None))[0])) for k in keys
              if shown.get(SHOWN.get(k, (k, None))[0]) != want[k][-1] and not _same(k, want[k][-1], shown.get(SHOWN.get(k, (k, None))[0]))}
    assert not differ, f"directive: (in the file, systemd shows) {differ}"
    lists = svc.show("DeviceAllow", "RestrictAddressFamilies", "CapabilityBoundingSet", "AmbientCapabilities",
                     "RestrictNamespaces", "SystemCallErrorNumber", "RuntimeDirectory", "StateDirectory", "RuntimeDirectoryMode")
    assert set(lists["RestrictAddressFamilies"].split()) == {"AF_UNIX", "AF_INET", "AF_INET6"}, lists
    assert lists["CapabilityBoundingSet"] == "" and lists["AmbientCapabilities"] == "", lists
    assert lists["RestrictNamespaces"] == "yes", lists
    assert lists["SystemCallErrorNumber"] in ("1", "EPERM"), lists
    assert lists["RuntimeDirectory"] == "offboardd" and lists["StateDirectory"] == "offboardd", lists
    # the four serial classes, and /dev/rtc read-only that ProtectClock=yes adds
    assert set(lists["DeviceAllow"].splitlines()) == {"char-ttyS rw", "char-ttyAMA rw", "char-ttyACM rw", "char-ttyUSB rw", "char-rtc r"}, lists

    # systemd's own rating of the running unit agrees with the rating the unit quotes
    r = box.c.run(["systemd-analyze", "security", "--no-pager", "offboardd.service"])
    score = float(re.search(r"Overall exposure level for offboardd.service: (\d+\.\d)", r.stdout).group(1))
    quoted = float(re.search(r"--offline=yes\): (\d+\.\d) ", UNIT_FILE.read_text()).group(1))
    print(f"systemd-analyze security offboardd.service (online, running unit): {score}")
    assert score <= quoted


def _same(key: str, written: str, shown: str | None) -> bool:
    if shown is None:
        return False
    if key in ("UMask", "RuntimeDirectoryMode", "StateDirectoryMode"):
        return int(written, 8) == int(shown, 8)
    if written in ("yes", "no") and shown in ("yes", "no"):
        return written == shown
    if key == "TimeoutStartSec" and written == "infinity":
        return shown == "infinity"
    if key in SHOWN:  # seconds: "2" -> "2s", "60" -> "1min"
        secs = {"s": 1, "min": 60}
        m = re.fullmatch(r"(\d+)(s|min)", shown)
        return bool(m) and int(m.group(1)) * secs[m.group(2)] == int(written)
    return False


def test_start_returns_only_once_connected_and_serving_and_status_shows_the_daemon_text(box):
    """Point 2: READY=1 waits for the vehicle; STATUS= is what `systemctl status` shows."""
    svc = Service(box)
    box.c.run(["systemctl", "stop", svc.unit], check=False)
    mav, ctrl = box.ports()
    # the config points at a vehicle that is not there yet
    box.c.write("/etc/offboardd/offboardd.yaml", box.with_url(box.example_config(), mav), 0o644)
    cursor = box.cursor()
    start = box.c.popen(["systemctl", "start", svc.unit])
    try:
        # the socket is served at once, while systemctl still waits: no vehicle, no READY
        end = time.monotonic() + WALL_S
        while True:
            try:
                st = svc.status()
                break
            except Exception:
                assert time.monotonic() < end and start.poll() is None, f"no socket: {start.poll()} {start.stderr.read() if start.poll() is not None else ''}"
                time.sleep(0.1)
        assert st["connected"] is False and st["state"] == "disconnected", st
        for _ in range(20):  # a few seconds of nothing to connect to: still starting
            assert start.poll() is None, "systemctl start returned without a vehicle (READY=1 too early)"
            p = svc.show("ActiveState", "SubState", "StatusText")
            assert (p["ActiveState"], p["SubState"]) == ("activating", "start"), p
            time.sleep(0.15)
        assert p["StatusText"] == "disconnected", p  # STATUS= before READY=1
        sim = box.start_sim_on(mav, ctrl)
        try:
            rc = start.wait(timeout=WALL_S)
            # the moment systemctl returns, the daemon is connected and answers
            st = svc.status()
            assert rc == 0, start.stderr.read()
            assert st["connected"] is True and st["state"] == "standby", st
            p = svc.show("ActiveState", "SubState", "StatusText")
            assert (p["ActiveState"], p["SubState"]) == ("active", "running"), p
            events = [e["event"] for e in svc.events(cursor)]
            assert events.index("vehicle_connected") < events.index("ready"), events
            said = svc.systemd_says(cursor)
            assert any(m.startswith("Started offboardd.service") for m in said), said
            # `systemctl status` shows the daemon's own state as its STATUS= text, and follows it
            status = box.c.run(["systemctl", "status", "--no-pager", svc.unit], check=False).stdout
            print(status)
            assert re.search(r'^\s+Status: "standby"$', status, re.M), status
            takeoff(svc, sim, 1.5)
            st = svc.status()
            p = svc.show("StatusText")
            assert st["state"] == "engaged" and p["StatusText"] == f"engaged {st['mode']}", (st["state"], st["mode"], p)
        finally:
            box.c.run(["systemctl", "stop", svc.unit], check=False)
            sim.stop()
    finally:
        if start.poll() is None:
            start.kill()
        start.wait(timeout=30)
        for f in (start.stdout, start.stderr):
            f.close()


def test_a_group_member_can_use_ctl_and_another_user_cannot(box, flight):
    """Point 3: the socket is group offboardd, 0660, in a 0750 directory."""
    ok = box.c.run([VENV_BIN, "ctl", "status", "--json"], user=USER_IN_GROUP, check=False)
    assert ok.returncode == 0, ok.stderr
    st = json.loads(ok.stdout)
    assert st["connected"] is True and st["state"] == "standby", st  # --json: the daemon's state object
    no = box.c.run([VENV_BIN, "ctl", "status"], user=USER_OTHER, check=False)
    assert no.returncode == 69 and "permission denied" in no.stderr, (no.returncode, no.stdout, no.stderr)
    # nor by another way in: the directory itself is closed to others
    ls = box.c.run(["ls", "/run/offboardd/"], user=USER_OTHER, check=False)
    assert ls.returncode != 0 and "Permission denied" in ls.stderr, ls
    modes = box.c.run(["stat", "-c", "%A %U %G %n", "/run/offboardd", "/run/offboardd/offboardd.sock"]).stdout.split("\n")
    assert modes[0] == "drwxr-x--- offboardd offboardd /run/offboardd", modes
    assert modes[1] == "srw-rw---- offboardd offboardd /run/offboardd/offboardd.sock", modes


# the warnings a flight with one rejected command and one failsafe may log, and nothing else
WARNING_EVENTS = {"failsafe", "command_rejected"}
# ... except the link's own report that the vehicle's estimate repeated a timestamp (seen once,
# at start-up on a host at load 24, when the simulator caught up after a stall): a real anomaly
# of the vehicle's data, worth a warning, but not this flight's doing
MAY_ALSO_WARN = {"position_timestamp_repeated"}
PRIORITY = {"debug": 7, "info": 6, "warning": 4, "error": 3, "critical": 2}


def test_journal_has_the_json_events_with_their_priorities(box, flight):
    """Point 7: every daemon line is a JSON event, its journal PRIORITY is its level, and
    `journalctl -p warning` lists only the failsafe and the rejection."""
    svc, sim = flight.service, flight.sim
    takeoff(svc, sim, 1.5)
    rej = svc.ctl("profile", name="no_such_profile")
    assert not rej["ok"], rej
    svc.ok("velocity", vn=0.5, ve=0.0, vd=0.0, ttl_s=1.0)  # then setpoint_expired: Hold
    sim.control.wait_for(lambda t: t["mode"] == HOLD, 10.0)
    wait_status(svc, sim, lambda s: (s.get("last_failsafe") or {}).get("reason") == "setpoint_expired", 10.0, "failsafe")

    pid = str(svc.main_pid())
    raw = [e for e in box.c.journal_json("-u", svc.unit, f"--since={flight.cursor}") if e.get("_PID") == pid]
    assert len(raw) > 10
    for e in raw:
        msg = e["MESSAGE"]
        assert isinstance(msg, str) and not msg.startswith("<"), e  # journald took the <N> prefix
        ev = json.loads(msg)  # every line the daemon wrote is one JSON object
        assert isinstance(ev, dict) and "event" in ev and "level" in ev, ev
        assert int(e["PRIORITY"]) == PRIORITY[ev["level"]], (e["PRIORITY"], ev)
    events = {json.loads(e["MESSAGE"])["event"] for e in raw}
    assert {"offboardd_started", "ready", "state_change", "failsafe", "command_rejected"} <= events, events

    warn = box.c.journal_json("-u", svc.unit, "-p", "warning", f"--since={flight.cursor}")
    listed = [json.loads(e["MESSAGE"]) if e.get("_PID") == pid else {"event": "(not the daemon)", "msg": e.get("MESSAGE")} for e in warn]
    print("journalctl -u offboardd -p warning:\n" + "\n".join(json.dumps(x) for x in listed))
    assert WARNING_EVENTS <= {x["event"] for x in listed} <= WARNING_EVENTS | MAY_ALSO_WARN, listed
    assert all(x.get("level") in ("warning", "error", "critical") for x in listed), listed  # no info leaks in
    fs = [x for x in listed if x["event"] == "failsafe"]
    assert [x["reason"] for x in fs] == ["setpoint_expired"], fs
    rj = [x for x in listed if x["event"] == "command_rejected"]
    assert len(rj) == 1 and "no_such_profile" in rj[0]["error"], rj
