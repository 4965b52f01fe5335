"""The unit's device policy under a real systemd (a booted container): the service user may open
a serial device of the classes the unit allows, and no device outside them.

Issue 14, point 9. DevicePolicy=closed + DeviceAllow=char-ttyS/ttyAMA/ttyACM/ttyUSB is a BPF
program systemd attaches to the unit's cgroup (cgroup v2). The probe runs as the service
itself: a copy of offboardd.service whose ExecStart is the probe, every other line unchanged
(same user, groups, sandbox and device policy). The same probe as the same user outside the
unit shows which refusals are the policy's and which the file modes'.

What this x86 kernel can and cannot show: a device class is resolved by name in /proc/devices
when the unit starts. Here major 4 is "ttyS" (the 8250 driver), but there is no "ttyAMA" (the
Pi's PL011 UART, major 204) and no "ttyUSB"/"ttyACM" (their modules are not loaded). So the
stand-in for the Pi's /dev/ttyAMA0 is a node of the ttyS class (major 4, minor 8: a virtual
console, which opens without hardware behind it; the real ttyS0 is this machine's console and is
left alone), and a /dev/ttyUSB0 node (major 188) is refused here because its class does not
exist yet when the unit starts - the same happens on a Pi when a USB serial adapter's module
loads only after offboardd started (restart the service then).
"""

from __future__ import annotations

import json

import pytest

from tests.systemd.realsys import VENV_BIN

pytestmark = pytest.mark.timeout(300)

PROBE_PATH = "/usr/local/lib/offboardd-device-probe.py"  # not under /root or /home: ProtectHome=yes
PROBE = r'''
import errno, json, os, sys
out = {}
for path in sys.argv[1:]:
    flags = os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK if "tty" in path else os.O_RDONLY | os.O_NONBLOCK
    try:
        os.close(os.open(path, flags))
        out[path] = "ok"
    except OSError as e:
        out[path] = errno.errorcode.get(e.errno, str(e.errno))
print("DEVICE_PROBE " + json.dumps(out), flush=True)
from daemon import sdnotify
sdnotify.ready("probed")
'''
# path -> (type, major, minor, group, mode): the stand-in serial port like the Pi's (root:dialout
# 0660), and devices anyone could open by their modes (0666), refused only by the device policy
NODES = {
    "/dev/ttyAMA0": ("c", 4, 8, "dialout", "0660"),
    "/dev/ttyUSB0": ("c", 188, 0, "dialout", "0660"),
    "/dev/probe-hwrng": ("c", 10, 183, "root", "0666"),
    "/dev/probe-loop0": ("b", 7, 0, "root", "0666"),
}
PATHS = list(NODES) + ["/dev/null"]


def probe_unit(unit_text: str) -> str:
    lines = unit_text.splitlines()
    execs = [i for i, ln in enumerate(lines) if ln.startswith("ExecStart=")]
    assert len(execs) == 1
    lines[execs[0]] = f"ExecStart=/opt/offboardd/bin/python {PROBE_PATH} {' '.join(PATHS)}"
    return "\n".join(lines) + "\n"


def test_the_service_opens_an_allowed_serial_class_and_nothing_else(box):
    box.retire_install_sim()  # its RuntimeDirectory is the probe's too: not both at once
    for path, (kind, major, minor, group, mode) in NODES.items():
        box.c.run(f"rm -f {path} && mknod -m {mode} {path} {kind} {major} {minor} && chgrp {group} {path}")
    box.c.write(PROBE_PATH, PROBE, 0o644)
    shipped = box.c.read("/etc/systemd/system/offboardd.service")
    box.c.write("/etc/systemd/system/offboardd-device-probe.service", probe_unit(shipped), 0o644)
    box.c.run(["systemctl", "daemon-reload"])
    try:
        mark = box.cursor()
        r = box.c.run(["systemctl", "start", "offboardd-device-probe.service"], check=False, timeout=120)
        assert r.returncode == 0, r.stderr + box.c.journal("-u", "offboardd-device-probe", "-n", "30")
        lines = [e["MESSAGE"] for e in box.c.journal_json("-u", "offboardd-device-probe", f"--since={mark}")
                 if str(e.get("MESSAGE", "")).startswith("DEVICE_PROBE ")]
        assert len(lines) == 1, box.c.journal("-u", "offboardd-device-probe", "-n", "30")
        in_unit = json.loads(lines[0].split(" ", 1)[1])
        # the same probe as the same user (with dialout) and as one without, outside the unit
        outside = {}
        for user in ("offboardd", "other"):
            r = box.c.run([f"{VENV_BIN.rsplit('/', 1)[0]}/python", PROBE_PATH, *PATHS], user=user, check=False,
                          env={"PYTHONPATH": ""})
            outside[user] = json.loads(r.stdout.split("DEVICE_PROBE ", 1)[1].splitlines()[0])
        print(f"in the unit:            {in_unit}\nas offboardd, outside:  {outside['offboardd']}\nas other, outside:      {outside['other']}")
        # the serial stand-in: allowed by the policy and by the dialout group
        assert in_unit["/dev/ttyAMA0"] == "ok" and outside["offboardd"]["/dev/ttyAMA0"] == "ok"
        assert outside["other"]["/dev/ttyAMA0"] == "EACCES"  # it is the group that lets the user in
        # everything of another class: refused by the policy (EPERM), though the modes allow it
        for path in ("/dev/probe-hwrng", "/dev/probe-loop0"):
            assert in_unit[path] == "EPERM", (path, in_unit)
            assert outside["offboardd"][path] not in ("EPERM", "EACCES"), (path, outside)
        # a ttyUSB node while its class is absent from /proc/devices: refused by the policy too
        assert in_unit["/dev/ttyUSB0"] == "EPERM" and outside["offboardd"]["/dev/ttyUSB0"] != "EPERM", (in_unit, outside)
        assert in_unit["/dev/null"] == "ok"  # systemd's always-allowed pseudo devices
    finally:
        box.c.run(["systemctl", "stop", "offboardd-device-probe.service"], check=False)
        box.c.run(["rm", "-f", "/etc/systemd/system/offboardd-device-probe.service", *NODES])
        box.c.run(["systemctl", "daemon-reload"], check=False)
