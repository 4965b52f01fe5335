"""offboardd@1 and offboardd@2 side by side under a real systemd (a booted container): two
daemons, two simulated vehicles, their own sockets, ports and state directories, both flying.

Issue 14, point 8. The README's offboardd@ lines, for N = 1 and 2, each config pointing at its
own vehicle; judged by each vehicle's ground truth and each daemon's own socket.
"""

from __future__ import annotations

import json
import re

import pytest

from tests.systemd import nspawn
from tests.systemd.realsys import USER_IN_GROUP, VENV_BIN, Service, wait_settled, wait_status

pytestmark = pytest.mark.timeout(600)


def readme_instance_lines() -> list[str]:
    """The ```sh block of the README's offboardd@N paragraph (after the install block)."""
    text = (nspawn.REPO / "README.md").read_text()
    section = text[text.index(nspawn.README_SECTION):]
    blocks = re.findall(r"```sh\n(.*?)```", section, re.S)
    block = next(b for b in blocks if "offboardd@" in b)
    return [re.sub(r"(^|\s+)#\s.*$", "", ln).strip() for ln in block.splitlines() if ln.strip()]


def test_two_instances_fly_two_vehicles_side_by_side(box):
    box.retire_install_sim()
    sims = {n: box.start_sim(seed=n) for n in (1, 2)}
    svcs = {n: Service(box, unit=f"offboardd@{n}.service", socket=f"/run/offboardd-{n}/offboardd.sock") for n in (1, 2)}
    try:
        for n in (1, 2):
            for line in readme_instance_lines():
                cmd, _ = nspawn.as_run_here(line)
                cmd = cmd.replace("offboardd@2", f"offboardd@{n}").replace("/etc/offboardd/2.yaml", f"/etc/offboardd/{n}.yaml")
                if "systemctl" in cmd and "enable --now" in cmd:
                    # the README's edit: connection.url of instance n -> its own vehicle
                    path = f"/etc/offboardd/{n}.yaml"
                    box.c.write(path, box.with_url(box.c.read(path), sims[n].mav_port), 0o644)
                r = box.c.run(f"cd /src && {cmd}", check=False, timeout=300)
                assert r.returncode == 0, f"{line!r} (as {cmd!r}) for instance {n}: {r.stdout}{r.stderr}\n" + box.c.journal("-u", f"offboardd@{n}", "-n", "40")
        pids = {n: svcs[n].main_pid() for n in (1, 2)}
        assert pids[1] != pids[2] and 0 not in pids.values(), pids
        for n in (1, 2):
            p = svcs[n].show("ActiveState", "SubState", "StatusText", "UnitFileState")
            assert (p["ActiveState"], p["SubState"], p["UnitFileState"]) == ("active", "running", "enabled"), (n, p)
            cmdline = box.c.read(f"/proc/{pids[n]}/cmdline").rstrip("\0").split("\0")
            assert cmdline[-2:] == ["--config", f"/etc/offboardd/{n}.yaml"], cmdline
            # `offboardd ctl --instance N` finds instance N's socket, for the person in the group
            r = box.c.run([VENV_BIN, "ctl", "--instance", str(n), "status", "--json"], user=USER_IN_GROUP, check=False)
            assert r.returncode == 0, r.stderr
            st = json.loads(r.stdout)
            assert st["connected"] is True, st  # --json: the daemon's state object
            assert box.c.run(["stat", "-c", "%U %a", f"/var/lib/offboardd-{n}"]).stdout.split() == ["offboardd", "750"]
        # each flies its own vehicle to its own height
        alts = {1: 1.5, 2: 3.0}
        grounds = {}
        for n in (1, 2):  # both at once
            wait_status(svcs[n], sims[n], lambda s: s["flight_mode"] != "UNKNOWN" and s["position_ned"] is not None, 10.0, "known")
            grounds[n] = sims[n].control.truth()["pos_ned"][2]
            svcs[n].ok("takeoff", alt_m=alts[n])
        for n in (1, 2):
            wait_settled(svcs[n], sims[n], grounds[n], alts[n])
        for n in (1, 2):
            tr = sims[n].control.truth()
            st = svcs[n].status()
            ground = grounds[n]
            print(f"offboardd@{n}: {st['state']} {st['mode']}, vehicle {tr['mode']} at {[round(x, 2) for x in tr['pos_ned']]}")
            assert st["state"] == "engaged" and tr["mode"] == "OFFBOARD" and tr["armed"] and not tr["crashed"], (n, st, tr)
            assert abs((ground - tr["pos_ned"][2]) - alts[n]) < 0.6, (n, tr["pos_ned"])
            # the daemon's view is its own vehicle's, not the other's
            assert abs(st["position_ned"][2] - tr["estimate"]["pos_ned"][2]) < 0.3, (n, st["position_ned"], tr["estimate"])
    finally:
        box.c.run(["systemctl", "disable", "--now", "offboardd@1.service", "offboardd@2.service"], check=False)
        for sim in sims.values():
            sim.stop()
