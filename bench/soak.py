"""Soak: `offboardd run` against the simulated vehicle for N minutes of random commands,
mode changes and injected faults.

The daemon runs as a process (its JSON log is scanned afterwards); the sim through
``daemon.sim.testing.start_sim``; both through ``tests.service.harness.daemon_process``. Every
step picks, at random (seeded), one of: goto, velocity with a time to live, hold, waypoints,
follow, a stick mode with virtual sticks, the pilot's mode switch, land; or a fault from the
sim's control channel (link drop, heartbeats stop, position stop/freeze, estimator reset jump,
packet loss, delay, gusts) or the daemon frozen by SIGSTOP/SIGCONT (its event loop and its
watchdog thread stall together). After a failsafe or a pilot takeover it waits for the vehicle
to settle and engages again; on the ground it takes off again. When the sim's battery runs low
(it drains with the thrust, about 20 min of hover) it lands and swaps the vehicle: a new sim on
the same MAVLink port (a PX4 reboot the daemon must re-attach to).

Judged:
- crashes: ground truth ``crashed`` ever true;
- exceptions: unhandled exceptions in the daemon's log (events carrying ``exception``, or
  tick_failed / controller_failed / command_failed, or any Traceback line);
- stuck: the daemon in ``engaging`` for more than 15 s, a re-engage refused or not confirmed
  5 times in a row, ``status`` not answered, or the process gone;
- RSS and open fds of the daemon: sampled every 10 s; growth from the end of the warm-up (the
  first fifth of the run, at least 20 s) to the end;
- the count of each failsafe reason the daemon logged.

    /work/venv/bin/python bench/soak.py --minutes 30 --write-doc

Exit status 0 when crashes=exceptions=stuck=0, the daemon exited 0 on SIGTERM, RSS grew less
than --rss-max-mb and fds by at most 2. Last line: ``soak key=value ...``.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import random
import re
import shutil
import signal
import sys
import tempfile
import time
from typing import Any

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from daemon.sim.testing import SimError, start_sim  # noqa: E402
from tests.service.harness import daemon_process  # noqa: E402

DOC = os.path.join(ROOT, "docs", "RELIABILITY.md")
SOAK_START, SOAK_END = "<!-- soak:start -->", "<!-- soak:end -->"
EXC_EVENTS = {"tick_failed", "controller_failed", "command_failed"}


def rss_kb(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return -1


def nfds(pid: int) -> int:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return -1


class Soak:
    def __init__(self, minutes: float, seed: int, verbose: bool, battery_kill_after_s: float | None = None) -> None:
        self.minutes = minutes
        self.battery_kill_at = battery_kill_after_s
        self.rng = random.Random(seed)
        self.verbose = verbose
        self.counts: collections.Counter[str] = collections.Counter()
        self.crashes = 0
        self.stuck: list[str] = []
        self.samples: list[tuple[float, int, int]] = []  # (t, rss_kb, fds)
        self.refused_in_a_row = 0
        self.engaging_since: float | None = None

    def say(self, msg: str) -> None:
        if self.verbose:
            print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)

    # ------------------------------------------------------------------ helpers
    def ctl(self, cmd: str, **kw: Any) -> dict[str, Any]:
        try:
            rep = self.d.ctl(cmd, **kw)
        except (OSError, ValueError) as e:
            self.stuck.append(f"{cmd}: socket not answering ({e!r})")
            return {"ok": False, "error": repr(e)}
        self.counts[f"cmd_{cmd}" + ("" if rep.get("ok") else "_refused")] += 1
        return rep

    def truth(self) -> dict[str, Any]:
        tr = self.sim.control.truth()
        if tr["crashed"] and not self._crashed_seen:
            self._crashed_seen = True
            self.crashes += 1
            self.say(f"CRASH at {tr['pos_ned']} mode {tr['mode']}")
        return tr

    def sleep_sim(self, s: float) -> dict[str, Any]:
        t0 = self.truth()["t_s"]
        end = time.monotonic() + 3 * s + 10
        while True:
            tr = self.truth()
            if tr["t_s"] >= t0 + s or time.monotonic() > end:
                return tr
            time.sleep(0.05)

    def sample(self) -> None:
        self.samples.append((time.monotonic(), rss_kb(self.d.proc.pid), nfds(self.d.proc.pid)))

    @staticmethod
    def battery_low(tr: dict[str, Any]) -> bool:
        b = tr.get("battery_remaining")
        return b is not None and b < 0.3

    # ------------------------------------------------------------------ actions
    def random_command(self, st: dict[str, Any], tr: dict[str, Any]) -> None:
        r = self.rng
        if self.battery_low(tr):  # a sensible operator brings it home
            self.ctl("land")
            self.sleep_sim(5.0)
            return
        home = tr.get("home_ned") or [0.0, 0.0, 0.0]
        hd = home[2] if home and home[2] is not None else 0.0
        kind = r.choices(["goto", "velocity", "hold", "waypoints", "follow", "sticks", "offboard", "land"],
                         [5, 4, 2, 2, 1, 3, 2, 1])[0]
        if kind == "goto":
            self.ctl("goto", n=r.uniform(-6, 6), e=r.uniform(-6, 6), d=hd - r.uniform(1.5, 4.0), yaw_deg=r.uniform(-180, 180))
            self.sleep_sim(r.uniform(2, 6))
        elif kind == "velocity":
            self.ctl("velocity", vn=r.uniform(-2, 2), ve=r.uniform(-2, 2), vd=r.uniform(-0.5, 0.5), ttl_s=r.uniform(0.5, 2.0))
            self.sleep_sim(r.uniform(1, 3))  # often outlives its ttl: setpoint_expired -> Hold
        elif kind == "hold":
            self.ctl("hold")
            self.sleep_sim(r.uniform(1, 3))
        elif kind == "waypoints":
            pts = [[r.uniform(-5, 5), r.uniform(-5, 5), hd - r.uniform(1.5, 3.5)] for _ in range(r.randint(2, 3))]
            self.ctl("waypoints", points=pts)
            self.sleep_sim(r.uniform(3, 8))
        elif kind == "follow":
            p = tr["pos_ned"]
            self.ctl("follow", n=p[0] + 1, e=p[1], d=p[2], vn=0.5, ve=0.0, vd=0.0)
            self.sleep_sim(r.uniform(0.5, 2))
        elif kind == "sticks":
            mode = r.choice(["POSCTL", "ALTCTL"])
            self.ctl("engage", mode=mode)
            self.ctl("sticks", roll=r.uniform(-0.3, 0.3), pitch=r.uniform(-0.3, 0.3), yaw=r.uniform(-0.3, 0.3), throttle=r.uniform(0.4, 0.6))
            self.sleep_sim(r.uniform(1, 3))
            self.ctl("sticks", roll=0.0, pitch=0.0, yaw=0.0, throttle=0.5)
            self.sleep_sim(1.0)
            self.ctl("engage", mode="OFFBOARD")
        elif kind == "offboard":
            self.ctl("engage", mode="OFFBOARD")
            self.sleep_sim(1.0)
        elif kind == "land":
            self.ctl("land")
            self.sleep_sim(r.uniform(3, 10))

    def random_fault(self) -> None:
        r = self.rng
        c = self.sim.control
        kind = r.choices(["link_drop", "heartbeat_stop", "position_stop", "position_freeze", "estimate_jump", "packet_loss",
                          "link_delay", "wind", "pilot", "sigstop"], [3, 2, 3, 1, 2, 2, 1, 2, 1, 2])[0]
        self.counts[f"fault_{kind}"] += 1
        self.say(f"fault {kind}")
        if kind == "link_drop":
            c.inject("link_drop", on=True)
            self.sleep_sim(r.choice([0.3, 0.5, 1.0, 2.0, 4.0]))
            c.inject("link_drop", on=False)
        elif kind == "heartbeat_stop":
            c.inject("heartbeat_stop", on=True)
            self.sleep_sim(r.uniform(1, 4))
            c.inject("heartbeat_stop", on=False)
        elif kind in ("position_stop", "position_freeze"):
            c.inject(kind, on=True)
            self.sleep_sim(r.uniform(0.5, 1.5))
            c.inject(kind, on=False)
        elif kind == "estimate_jump":
            c.inject("estimate_jump", dn=r.uniform(-4, 4), de=r.uniform(-4, 4), dd=r.uniform(-0.5, 0.5), count_reset=True)
            self.sleep_sim(1.0)
        elif kind == "packet_loss":
            c.inject("packet_loss", pct=r.choice([10.0, 20.0, 50.0]))
            self.sleep_sim(r.uniform(2, 5))
            c.inject("packet_loss", pct=0.0)
        elif kind == "link_delay":
            c.inject("link_delay", delay_s=r.uniform(0.05, 0.3))
            self.sleep_sim(r.uniform(2, 4))
            c.inject("link_delay", delay_s=0.0)
        elif kind == "wind":
            c.inject("wind", n=r.uniform(-5, 5), e=r.uniform(-5, 5), d=0.0, gust=r.uniform(0, 3))
            self.sleep_sim(r.uniform(3, 6))
            c.inject("wind", n=0.0, e=0.0, d=0.0, gust=0.0)
        elif kind == "pilot":
            c.mode_switch("POSCTL")
            self.sleep_sim(r.uniform(1, 3))
        elif kind == "sigstop":
            os.kill(self.d.proc.pid, signal.SIGSTOP)
            time.sleep(r.uniform(0.3, 1.5))
            os.kill(self.d.proc.pid, signal.SIGCONT)
            self.sleep_sim(0.5)

    def swap_battery(self) -> None:
        """The battery is nearly empty (the sim drains it with the thrust drawn, ~20 min of hover):
        a fresh vehicle on the same MAVLink port, i.e. a PX4 reboot the daemon must re-attach to."""
        self.counts["battery_swaps"] += 1
        self.say("battery swap: vehicle rebooted")
        self.sim.close()
        self.sim = start_sim(seed=self.rng.randrange(1 << 30), extra_args=("--mavlink-port", str(self.port)))
        self._crashed_seen = False
        end = time.monotonic() + 60.0
        while time.monotonic() < end:
            s = self.ctl("status").get("state", {})
            if s.get("connected") and s.get("state") == "standby" and s.get("position_age_s") is not None and s["position_age_s"] < 0.5:
                return
            time.sleep(0.2)
        self.stuck.append("daemon did not re-attach to the rebooted vehicle within 60 s")

    def recover(self, st: dict[str, Any], tr: dict[str, Any]) -> None:
        """Not flying for us: take off from the ground, or engage again once settled."""
        if not tr["armed"]:
            if not tr["on_ground"]:
                return
            if self.battery_low(tr):
                self.swap_battery()
                self.refused_in_a_row = 0
                return
            self.sleep_sim(0.5)
            rep = self.ctl("takeoff", alt_m=self.rng.uniform(1.5, 3.0))
        else:
            if math.hypot(*tr["vel_ned"]) > 0.3 or tr["mode"] in ("AUTO_LAND",):
                self.sleep_sim(0.5)
                return
            rep = self.ctl("engage", mode="OFFBOARD")
        if not rep.get("ok"):
            self.refused_in_a_row += 1
            self.say(f"re-engage refused: {rep.get('error')}")
            if self.refused_in_a_row >= 5:
                self.stuck.append(f"re-engage refused 5 times in a row: {rep.get('error')} (state {st['state']}, mode {tr['mode']})")
                self.refused_in_a_row = 0
            self.sleep_sim(1.0)
            return
        end = time.monotonic() + 20.0
        while time.monotonic() < end:
            s = self.ctl("status").get("state", {})
            if s.get("state") == "engaged":
                self.refused_in_a_row = 0
                return
            if s.get("state") not in ("engaging", "engaged"):
                break
            time.sleep(0.1)
        self.refused_in_a_row += 1
        if self.refused_in_a_row >= 5:
            self.stuck.append(f"engage not confirmed 5 times in a row (state {s.get('state')}, mode {self.truth()['mode']})")
            self.refused_in_a_row = 0

    # ------------------------------------------------------------------ run
    def run(self) -> dict[str, Any]:
        tmp = tempfile.mkdtemp(prefix="offboardd-soak-")
        t_start = time.monotonic()
        t_end = t_start + self.minutes * 60.0
        warm = t_start + max(20.0, self.minutes * 60.0 / 5)
        self._crashed_seen = False
        rc = None
        self.sim = start_sim(seed=self.rng.randrange(1 << 30))
        self.port = self.sim.mavlink_port
        try:
            with daemon_process(self.sim, tmp=tmp) as d:
                self.d = d
                d.wait_ready(lambda s: s["connected"] and s["state"] == "standby" and s["flight_mode"] != "UNKNOWN")
                last_sample = 0.0
                while time.monotonic() < t_end:
                    if d.proc.poll() is not None:
                        self.stuck.append(f"daemon exited with {d.proc.returncode}")
                        break
                    if time.monotonic() - last_sample >= 10.0:
                        self.sample()
                        last_sample = time.monotonic()
                    if self._crashed_seen:
                        break
                    rep = self.ctl("status")
                    if not rep.get("ok"):
                        time.sleep(0.5)
                        continue
                    st = rep["state"]
                    tr = self.truth()
                    if st["state"] == "engaging":
                        self.engaging_since = self.engaging_since or time.monotonic()
                        if time.monotonic() - self.engaging_since > 15.0:
                            self.stuck.append("engaging for more than 15 s")
                            self.engaging_since = None
                        time.sleep(0.1)
                        continue
                    self.engaging_since = None
                    self.counts["steps"] += 1
                    if self.battery_kill_at is not None and time.monotonic() - t_start >= self.battery_kill_at and tr["armed"]:
                        self.say("fault battery_kill")
                        self.counts["fault_battery_kill"] += 1
                        self.sim.control.inject("battery_kill")
                        self.battery_kill_at = None
                    try:
                        if st["state"] == "engaged":
                            if self.rng.random() < 0.5:
                                self.random_fault()
                            else:
                                self.random_command(st, tr)
                        else:
                            self.recover(st, tr)
                    except SimError as e:
                        self.stuck.append(f"sim: {e}")
                        break
                self.sample()
                # end: SIGTERM while whatever it does, must exit 0 (Hold first if engaged)
                alive = d.proc.poll() is None
                if alive:
                    os.kill(d.proc.pid, signal.SIGCONT)
                    os.kill(d.proc.pid, signal.SIGTERM)
                    try:
                        rc = d.proc.wait(timeout=15.0)
                    except Exception:
                        rc = None
                events = []
                with open(d.log_path, "rb") as f:
                    raw = f.read().decode(errors="replace")
        finally:
            self.sim.close()
            shutil.rmtree(tmp, ignore_errors=True)  # the daemon's log was read above
        wall = time.monotonic() - t_start
        exc, reasons, bad_lines = 0, collections.Counter(), 0
        for line in raw.splitlines():
            line = re.sub(r"^<\d>", "", line)
            try:
                ev = json.loads(line)
            except ValueError:
                if "Traceback" in line:
                    exc += 1
                elif line.strip():
                    bad_lines += 1
                continue
            if not isinstance(ev, dict):
                continue
            events.append(ev)
            if "exception" in ev or ev.get("event") in EXC_EVENTS:
                exc += 1
            if ev.get("event") == "failsafe":
                reasons[str(ev.get("reason"))] += 1
        after = [s for s in self.samples if s[0] >= warm] or self.samples[-1:]
        rss0, fd0 = (after[0][1], after[0][2]) if after else (-1, -1)
        rss1, fd1 = (self.samples[-1][1], self.samples[-1][2]) if self.samples else (-1, -1)
        return {
            "minutes": round(wall / 60.0, 2),
            "crashes": self.crashes,
            "exceptions": exc,
            "stuck": len(self.stuck),
            "stuck_detail": self.stuck,
            "exit_code": rc,
            "rss_start_mb": round(rss0 / 1024, 1),
            "rss_end_mb": round(rss1 / 1024, 1),
            "rss_growth_mb": round((rss1 - rss0) / 1024, 1),
            "rss_max_mb": round(max((s[1] for s in self.samples), default=-1) / 1024, 1),
            "fds_start": fd0,
            "fds_end": fd1,
            "steps": self.counts["steps"],
            "faults": sum(v for k, v in self.counts.items() if k.startswith("fault_")),
            "commands": sum(v for k, v in self.counts.items() if k.startswith("cmd_") and k != "cmd_status"),
            "refused": sum(v for k, v in self.counts.items() if k.endswith("_refused")),
            "battery_swaps": self.counts["battery_swaps"],
            "log_events": len(events),
            "non_json_lines": bad_lines,
            "failsafe_reasons": dict(sorted(reasons.items())),
            "fault_counts": {k[6:]: v for k, v in sorted(self.counts.items()) if k.startswith("fault_")},
        }


def soak_section(res: dict[str, Any], ok: bool, args: argparse.Namespace) -> str:
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    lines = [SOAK_START, "## Soak", "",
             f"`bench/soak.py --minutes {args.minutes:g} --seed {args.seed}` on {when}: **{'pass' if ok else 'FAIL'}**.", "",
             "| Figure | Value |", "|---|---|"]
    for k in ("minutes", "steps", "commands", "refused", "faults", "battery_swaps", "crashes", "exceptions", "stuck", "exit_code",
              "rss_start_mb", "rss_end_mb", "rss_growth_mb", "rss_max_mb", "fds_start", "fds_end", "log_events"):
        lines.append(f"| {k} | {res[k]} |")
    lines += ["", "Faults injected: " + (", ".join(f"{k} {v}" for k, v in res["fault_counts"].items()) or "none") + ".",
              "", "Failsafe reasons logged by the daemon: " + (", ".join(f"{k} {v}" for k, v in res["failsafe_reasons"].items()) or "none") + "."]
    if res["stuck_detail"]:
        lines += ["", "Stuck: " + "; ".join(res["stuck_detail"])]
    lines.append(SOAK_END)
    return "\n".join(lines)


def write_doc(section: str) -> None:
    try:
        text = open(DOC).read()
    except OSError:
        text = "# Reliability\n"
    if SOAK_START in text and SOAK_END in text:
        text = re.sub(re.escape(SOAK_START) + r".*?" + re.escape(SOAK_END), lambda m: section, text, flags=re.S)
    else:
        text = text.rstrip() + "\n\n" + section + "\n"
    with open(DOC, "w") as f:
        f.write(text)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rss-max-mb", type=float, default=20.0, help="allowed RSS growth after the warm-up")
    ap.add_argument("--battery-kill-after", type=float, default=None, metavar="S",
                    help="empty the battery once, S s into the run (exercises land + battery swap/reboot early)")
    ap.add_argument("--write-doc", action="store_true", help="put the figures into docs/RELIABILITY.md")
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args()
    res = Soak(args.minutes, args.seed, not args.quiet, args.battery_kill_after).run()
    ok = (res["crashes"] == 0 and res["exceptions"] == 0 and res["stuck"] == 0 and res["exit_code"] == 0
          and res["rss_growth_mb"] < args.rss_max_mb and res["fds_end"] - res["fds_start"] <= 2)
    print(json.dumps(res, indent=1), file=sys.stderr)
    if args.write_doc:
        write_doc(soak_section(res, ok, args))
    flat = {k: v for k, v in res.items() if not isinstance(v, (dict, list))}
    flat.update({f"fs_{k}": v for k, v in res["failsafe_reasons"].items()})
    print("soak ok=" + str(int(ok)) + " " + " ".join(f"{k}={v}" for k, v in flat.items()))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
