"""offboardd under a real systemd: a container with the README's install done, simulated
vehicles inside it, and the daemon reached through its socket.

``Box`` wraps a booted ``nspawn.Container`` whose /opt/offboardd is the README's venv. Its
``install()`` runs the README's remaining install lines (sysusers, /etc/offboardd, check-config,
unit, daemon-reload, enable --now) literally, as ``nspawn.as_run_here`` explains. Simulated
vehicles run inside the container as transient units (``systemd-run``), each on its own ports
(the container's loopback is its own, and every vehicle of a box gets fresh ports). Waits are
bounded in SIM time (``SimClient.wait_for``) or by generous wall bounds, never judged by them.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import re
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from daemon import ctl as ctl_client
from daemon.sim.testing import SimClient
from tests.systemd import nspawn

EXAMPLE_CONFIG = "/src/config/offboardd.yaml"
VENV_BIN = "/opt/offboardd/bin/offboardd"
HOLD = "AUTO_LOITER"  # the sim's name of PX4's Hold
USER_IN_GROUP = "pilot"  # the person of the README's `usermod -aG offboardd "$USER"`
USER_OTHER = "other"  # a user on the same computer who is not in the group
PORT_BASE = 21000
WALL_S = 120.0  # generous wall bound of a wait that normally takes a few seconds


@dataclass
class Step:
    line: str  # as in the README
    ran: str  # what ran in the container
    why: str  # why it differs ('' = literally)
    rc: int
    output: str

    def __str__(self) -> str:
        head = f"$ {self.line}" + (f"\n  (here: {self.ran!r}: {self.why})" if self.why else "")
        return f"{head}\n  -> exit {self.rc}\n" + "\n".join("  | " + ln for ln in self.output.splitlines()[-40:])


@dataclass
class Sim:
    box: "Box"
    unit: str
    mav_port: int
    control_port: int
    control: SimClient

    def stop(self) -> None:
        with contextlib.suppress(OSError):
            self.control.close()
        self.box.c.run(["systemctl", "stop", self.unit], check=False)


@dataclass
class Service:
    """One offboardd unit in the box and its socket."""

    box: "Box"
    unit: str = "offboardd.service"
    socket: str = "/run/offboardd/offboardd.sock"

    def ctl(self, cmd: str, timeout_s: float = 10.0, **kw: Any) -> dict[str, Any]:
        """The reply ({"ok": ..., "state"|"error": ...}) to one request, as root from the host."""
        return ctl_client.request(self.box.c.path(self.socket), {"cmd": cmd, **kw}, timeout_s)

    def status(self) -> dict[str, Any]:
        rep = self.ctl("status")
        assert rep["ok"], rep
        return rep["state"]

    def ok(self, cmd: str, **kw: Any) -> dict[str, Any]:
        rep = self.ctl(cmd, **kw)
        assert rep["ok"], f"{cmd} {kw}: {rep}"
        return rep["state"]

    def show(self, *props: str) -> dict[str, str]:
        return self.box.c.show(self.unit, *props)

    def main_pid(self) -> int:
        return int(self.show("MainPID")["MainPID"])

    def events(self, cursor: str | None = None, *args: str) -> list[dict[str, Any]]:
        """The daemon's JSON log events in the journal (after ``cursor``), each with its PRIORITY."""
        extra = [f"--since={cursor}"] if cursor else []
        out = []
        for e in self.box.c.journal_json("-u", self.unit, *extra, *args):
            msg = e.get("MESSAGE")
            if e.get("_COMM") in ("systemd",) or e.get("SYSLOG_IDENTIFIER") == "systemd":
                continue
            if isinstance(msg, str) and msg.startswith("{"):
                with contextlib.suppress(ValueError):
                    ev = json.loads(msg)
                    ev["_PRIORITY"] = int(e.get("PRIORITY", -1))
                    out.append(ev)
        return out

    def systemd_says(self, cursor: str | None = None) -> list[str]:
        """What systemd (PID 1) logged about the unit."""
        extra = [f"--since={cursor}"] if cursor else []
        return [e["MESSAGE"] for e in self.box.c.journal_json("-u", self.unit, *extra)
                if e.get("_PID") == "1" and isinstance(e.get("MESSAGE"), str)]


class Box:
    def __init__(self, c: nspawn.Container) -> None:
        self.c = c
        self._ports = itertools.count()
        self.steps: list[Step] = []
        self.install_sim: Sim | None = None

    # -- ports and vehicles ---------------------------------------------------------------------
    def ports(self) -> tuple[int, int]:
        k = next(self._ports)
        return PORT_BASE + 10 * k, PORT_BASE + 10 * k + 1

    def start_sim(self, seed: int = 0, params: dict[str, float] | None = None) -> Sim:
        """``offboardd sim`` as a transient unit in the box (PX4's COM_OBL_RC_ACT=5: Hold)."""
        mav, ctrl = self.ports()
        return self.start_sim_on(mav, ctrl, seed, params)

    def start_sim_on(self, mav: int, ctrl: int, seed: int = 0, params: dict[str, float] | None = None) -> Sim:
        """The same on given ports (from ``ports()``)."""
        unit = f"offboardd-sim-{mav}.service"
        argv = ["systemd-run", f"--unit={unit}", "--collect", "--property=Type=exec", VENV_BIN, "sim", "--instant",
                "--seed", str(seed), "--mavlink-port", str(mav), "--mavlink-bind-port", "0", "--no-gcs",
                "--control-port", str(ctrl), "--log-format", "json"]
        for k, v in {"COM_OBL_RC_ACT": 5, "COM_OF_LOSS_T": 1.0, **(params or {})}.items():
            argv += ["--param", f"{k}={v}"]
        self.c.run(argv)

        def tail() -> str:
            return "\n--- sim journal ---\n" + self.c.journal("-u", unit, "-n", "30")

        end = time.monotonic() + WALL_S
        while True:
            try:
                with self.c.netns():
                    client = SimClient(ctrl, on_error=tail)
                break
            except OSError:
                state = self.c.show(unit, "ActiveState")["ActiveState"]
                if state not in ("active", "activating") or time.monotonic() > end:
                    raise nspawn.ContainerError(f"the simulator did not serve 127.0.0.1:{ctrl} ({state}){tail()}")
                time.sleep(0.1)
        return Sim(self, unit, mav, ctrl, client)

    # -- config ---------------------------------------------------------------------------------
    def example_config(self) -> str:
        return self.c.read(EXAMPLE_CONFIG)

    @staticmethod
    def with_url(text: str, port: int) -> str:
        new, n = re.subn(r"^(\s+url:\s*)udpin://\S+", rf"\g<1>udpin://0.0.0.0:{port}", text, count=1, flags=re.M)
        assert n == 1, "connection.url not found in the example config"
        return new

    def write_config(self, path: str, sim: Sim, edit: Callable[[str], str] = lambda t: t) -> None:
        """The example config with connection.url set to ``sim`` (and ``edit`` applied), as root 0644
        like the README's `cp`."""
        self.c.write(path, edit(self.with_url(self.example_config(), sim.mav_port)), 0o644)

    # -- the README -----------------------------------------------------------------------------
    def install(self) -> None:
        """The README's install lines after `pip install .`, as written (see nspawn.as_run_here)."""
        self.install_sim = self.start_sim()
        # the person who installs it, and somebody else on the same computer
        self.c.run(f"useradd --create-home {USER_IN_GROUP} && useradd --create-home {USER_OTHER}")
        _, stage_b = nspawn.readme_stages(nspawn.readme_install_lines(self.c.read("/src/README.md")))
        for line in stage_b:
            ran, why = nspawn.as_run_here(line, USER_IN_GROUP)
            if line.startswith("sudoedit "):
                path = line.split()[1]
                self.c.write(path, self.with_url(self.c.read(path), self.install_sim.mav_port), 0o644)
                self.steps.append(Step(line, f"(connection.url -> udpin://0.0.0.0:{self.install_sim.mav_port})", why, 0, ""))
                continue
            r = self.c.run(f"cd /src && {ran}", check=False, timeout=600, env={"USER": USER_IN_GROUP})
            self.steps.append(Step(line, ran, why, r.returncode, r.stdout + r.stderr))
            if r.returncode != 0:
                raise nspawn.ContainerError("the README's install lines failed in the container:\n\n" + "\n\n".join(map(str, self.steps))
                                            + "\n\n--- journal ---\n" + self.c.journal("-b", "-n", "60"))

    def retire_install_sim(self) -> None:
        """Stop the install's vehicle (and so its daemon) once a test starts its own: CPU."""
        if self.install_sim is not None:
            self.c.run(["systemctl", "stop", "offboardd.service"], check=False)
            self.install_sim.stop()
            self.install_sim = None

    # -- journal --------------------------------------------------------------------------------
    def cursor(self) -> str:
        """A mark in the journal: now, as --since=@SECONDS (the container's clock is the host's).
        Not a --after-cursor: journalctl 252 returns nothing for --after-cursor with -u and -p."""
        return f"@{time.time():.6f}"

    def journal_tail(self, n: int = 200) -> str:
        return self.c.journal("-b", "-n", str(n), "-o", "short-monotonic")


_names = itertools.count()


def boot_box(installed: nspawn.Installed, workdir: Any) -> Box:
    """A booted container with /opt/offboardd and the source tree (not yet installed)."""
    c = nspawn.Container(installed.root, workdir, name=f"obd-{os.getpid()}-{next(_names)}",
                         binds_ro={installed.venv: "/opt/offboardd", installed.src: "/src"})
    c.start()
    return Box(c)


@dataclass
class Flight:
    """A fresh daemon (``service``) against a fresh vehicle (``sim``) in a box."""

    box: Box
    sim: Sim
    service: Service
    cursor: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


def restart_on(box: Box, sim: Sim, service: Service | None = None, config: str = "/etc/offboardd/offboardd.yaml",
               edit: Callable[[str], str] = lambda t: t) -> Flight:
    """Stop the unit, point its config at ``sim``, start it (systemctl returns once it is READY)."""
    svc = service or Service(box)
    box.retire_install_sim()
    box.c.run(["systemctl", "stop", svc.unit], check=False)
    box.c.run(["systemctl", "reset-failed", svc.unit], check=False)
    box.write_config(config, sim, edit)
    cursor = box.cursor()
    r = box.c.run(["systemctl", "start", svc.unit], check=False, timeout=WALL_S)
    assert r.returncode == 0, f"systemctl start {svc.unit}: {r.stderr}\n{box.c.journal('-u', svc.unit, '-n', '40')}"
    return Flight(box, sim, svc, cursor)


def wait_status(svc: Service, sim: Sim, pred: Callable[[dict[str, Any]], bool], sim_timeout_s: float, what: str) -> dict[str, Any]:
    """Poll the daemon's status until pred; bounded in the vehicle's sim time (and 3x + 20 s wall)."""
    t_end = sim.control.truth()["t_s"] + sim_timeout_s
    wall_end = time.monotonic() + 3 * sim_timeout_s + 20
    while True:
        st: dict[str, Any] | None = None
        with contextlib.suppress(ctl_client.DaemonUnreachable):
            st = svc.status()
        if st is not None and pred(st):
            return st
        tr = sim.control.truth()
        assert tr["t_s"] < t_end and time.monotonic() < wall_end, f"{what}: not within {sim_timeout_s} s sim; last status {st}"
        time.sleep(0.1)


def takeoff(svc: Service, sim: Sim, alt_m: float = 2.0) -> dict[str, Any]:
    """Take off and wait until the vehicle is settled at the height (the daemon's view and truth)."""
    from tests.ops.helpers import takeoff_settled

    # READY=1 means connected; the flight mode and the position arrive with the next messages
    wait_status(svc, sim, lambda s: s["connected"] and s["flight_mode"] != "UNKNOWN" and s["position_ned"] is not None,
                10.0, "the daemon knows the vehicle")
    ground = sim.control.truth()["pos_ned"][2]
    svc.ok("takeoff", alt_m=alt_m)
    return wait_settled(svc, sim, ground, alt_m)


def wait_settled(svc: Service, sim: Sim, ground: float, alt_m: float) -> dict[str, Any]:
    """After a takeoff command: the daemon's take-off is done and the truth is up and still."""
    from tests.ops.helpers import takeoff_settled

    t_end = sim.control.truth()["t_s"] + 30.0
    wall_end = time.monotonic() + 110.0
    while True:
        st = svc.status()
        tr = sim.control.truth()
        assert not tr["crashed"], tr
        if takeoff_settled(st) and ground - tr["pos_ned"][2] > 0.5 * alt_m and abs(tr["vel_ned"][2]) < 0.2:
            return tr
        assert tr["t_s"] < t_end and time.monotonic() < wall_end, f"take-off not settled: {st['state']} {st['setpoint']} truth {tr['pos_ned']}"
        time.sleep(0.1)
