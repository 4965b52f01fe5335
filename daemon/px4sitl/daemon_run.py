"""Run ``offboardd run`` as its own process against a real PX4 SITL, and drive it with ``offboardd ctl``.

    with start_px4(...) as px4, run_daemon(px4, tmp_dir) as d:
        d.wait_status(lambda st: st["state"] == "standby", sim_timeout_s=30)
        d.cli("takeoff", "3")                  # the real `offboardd ctl` command line
        px4.truth.wait_for(lambda t: t.mode == "OFFBOARD", 20)
        rc = d.stop()                          # SIGTERM: Hold, then exit 0

The daemon is a real subprocess (``python -m daemon run --config ... --connect ... --socket ...``)
with a JSON log; the socket and the log live in the caller's directory. Waits are bounded on
PX4's simulation clock (ground truth), with a generous wall bound should PX4 stop.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from daemon.ctl import DaemonUnreachable, request

from .launcher import Px4Sitl

REPO = Path(__file__).resolve().parents[2]

# The daemon's config for the SIH quadrotor: its profile, a JSON log at info (the tests read
# its events), a flight log. ``connection.url`` is set per run (PX4's port, or the relay's).
# loop_stall_s 0.6 (shipped 0.25) and position/attitude_stale_s 0.5 (shipped 0.3): on the shared
# 2-core test host (load averages of 10-29 seen while several PX4 tiers ran) a Python process is
# now and then descheduled for 0.3-0.5 s, and the daemon is right to fail safe on that, but it is
# the host, not the fault under test. Both stay below PX4's own 1 s offboard loss, so each still
# hands over first. Rows about these bounds set their own (the loop-stall row: 0.4 s).
BASE_CONFIG = """\
connection:
  url: {url}
control:
  rate_hz: 50
  profile: sitl_sih_quadx
failsafe:
  loop_stall_s: 0.6
  position_stale_s: 0.5
  attitude_stale_s: 0.5
log:
  level: info
  format: json
  flight_log_dir: {flight_log_dir}
  status_interval_s: 0
"""


@dataclass
class DaemonRun:
    proc: subprocess.Popen[bytes]
    px4: Px4Sitl
    sock: str
    config_path: str
    log_path: str
    flight_log_dir: str

    # -- the control socket ------------------------------------------------------------------
    def ctl(self, cmd: str, timeout_s: float = 10.0, **kw: Any) -> dict[str, Any]:
        """One request over the control socket (the library ``offboardd ctl`` uses)."""
        return request(self.sock, {"cmd": cmd, **kw}, timeout_s=timeout_s)

    def status(self) -> dict[str, Any]:
        rep = self.ctl("status")
        assert rep.get("ok"), rep
        return rep["state"]

    def cli(self, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
        """The real ``offboardd ctl --socket SOCK ARGS...`` command line (stdout+stderr, rc)."""
        return subprocess.run([sys.executable, "-m", "daemon", "ctl", "--socket", self.sock, *args],
                              capture_output=True, text=True, timeout=timeout_s, cwd=REPO,
                              stdin=subprocess.DEVNULL, env=_env())

    # -- waiting -----------------------------------------------------------------------------
    def wait_status(self, pred: Callable[[dict[str, Any]], bool], sim_timeout_s: float,
                    what: str = "daemon state") -> dict[str, Any]:
        """Poll ``status`` until ``pred(state)``; bounded by PX4's clock (and 3x + 30 s of wall)."""
        t_end = self.px4.truth.truth().t_s + sim_timeout_s
        wall_end = time.monotonic() + 3.0 * sim_timeout_s + 30.0
        last: Any = None
        while True:
            if self.proc.poll() is not None:
                raise AssertionError(f"{what}: daemon exited with {self.proc.returncode}\n{self.tail()}")
            with contextlib.suppress(DaemonUnreachable):
                rep = self.ctl("status", timeout_s=5.0)
                last = rep.get("state")
                if rep.get("ok") and pred(rep["state"]):
                    return rep["state"]
            tr = self.px4.truth.truth()
            if tr.t_s > t_end or time.monotonic() > wall_end:
                raise AssertionError(f"{what}: not within {sim_timeout_s} s of PX4 time; daemon state "
                                     f"{_short(last)}; PX4 mode={tr.mode} armed={tr.armed}\n{self.tail()}")
            time.sleep(0.1)

    def wait_ready(self, sim_timeout_s: float = 40.0, armable: bool = True) -> dict[str, Any]:
        """Connected: standby, telemetry flowing, PX4's mode known; and (``armable``) the daemon has
        seen PX4 report itself ready to arm with a home position. The daemon refuses a take-off
        before that (in standby SYS_STATUS comes at 1 Hz, so a take-off sent the moment the daemon
        connects can be refused for a health report it has not had yet)."""
        def ready(st: dict[str, Any]) -> bool:
            if not (st.get("state") == "standby" and st.get("position_ned") is not None
                    and st.get("connected") and st.get("flight_mode") not in (None, "UNKNOWN")):
                return False
            vr = st.get("vehicle_ready") or {}
            return not armable or bool(vr.get("armable") and vr.get("home_ok"))
        return self.wait_status(ready, sim_timeout_s, "daemon ready")

    def wait_event(self, name: str, sim_timeout_s: float = 20.0) -> dict[str, Any]:
        t_end = self.px4.truth.truth().t_s + sim_timeout_s
        wall_end = time.monotonic() + 3.0 * sim_timeout_s + 30.0
        while True:
            for ev in self.events():
                if ev.get("event") == name:
                    return ev
            if self.px4.truth.truth().t_s > t_end or time.monotonic() > wall_end:
                raise AssertionError(f"no {name!r} event in the daemon's log within {sim_timeout_s} s\n{self.tail()}")
            time.sleep(0.1)

    # -- the log -----------------------------------------------------------------------------
    def events(self) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        with contextlib.suppress(OSError), open(self.log_path, "rb") as f:
            for line in f:
                with contextlib.suppress(ValueError):
                    ev = json.loads(line)
                    if isinstance(ev, dict):
                        out.append(ev)
        return out

    def tail(self, nbytes: int = 4000) -> str:
        try:
            with open(self.log_path, "rb") as f:
                data = f.read()
        except OSError:
            return ""
        # MAVSDK's "Sending message failed" (sends before PX4's address is known) floods the tail
        lines = [ln for ln in data.decode(errors="replace").splitlines() if "Sending message failed" not in ln]
        return f"--- daemon log {self.log_path} (tail) ---\n" + "\n".join(lines)[-nbytes:]

    def flight_logs(self) -> list[Path]:
        return sorted(Path(self.flight_log_dir).glob("*"))

    # -- ending ------------------------------------------------------------------------------
    def signal(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.proc.pid, sig)

    def stop(self, timeout_s: float = 20.0) -> int | None:
        """SIGTERM and wait: the daemon's exit status (None if it had to be killed)."""
        if self.proc.poll() is None:
            self.signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.kill()
                return None
        return self.proc.returncode

    def kill(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(5.0)


def _short(st: Any) -> str:
    if not isinstance(st, dict):
        return repr(st)
    keys = ("state", "mode", "flight_mode", "armed", "last_failsafe", "released_by", "position_ned")
    return json.dumps({k: st.get(k) for k in keys}, default=str)


def _env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    env.pop("NOTIFY_SOCKET", None)
    env.pop("OFFBOARDD_SOCKET", None)
    env.update(extra or {})
    return env


@contextlib.contextmanager
def run_daemon(px4: Px4Sitl, tmp_dir: str | os.PathLike[str], config: str = "", *, url: str | None = None,
               name: str = "daemon", env_extra: dict[str, str] | None = None,
               argv: list[str] | None = None) -> Iterator[DaemonRun]:
    """Start ``offboardd run`` against ``px4`` (or ``url``, e.g. the relay's port) with the base
    config plus ``config`` (YAML appended; later keys in a section must be written as a whole
    section override, see ``merge_config``). Killed (SIGKILL to its group) on exit if still running.
    ``argv`` replaces ``-m daemon run`` (e.g. a probe that stalls the loop)."""
    d = Path(tmp_dir)
    d.mkdir(parents=True, exist_ok=True)
    flight_log_dir = d / f"{name}-flightlogs"
    cfg_path = d / f"{name}.yaml"
    cfg_path.write_text(merge_config(BASE_CONFIG.format(url=url or px4.mavsdk_url, flight_log_dir=flight_log_dir), config))
    sock = str(d / f"{name}.sock")
    log_path = str(d / f"{name}.log")
    cmd = [sys.executable, *(argv or ["-m", "daemon", "run"]), "--config", str(cfg_path), "--socket", sock]
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, env=_env(env_extra), cwd=REPO)
    run = DaemonRun(proc, px4, sock, str(cfg_path), log_path, str(flight_log_dir))
    try:
        yield run
    finally:
        run.kill()


def merge_config(base: str, extra: str) -> str:
    """``base`` YAML with ``extra`` YAML merged into it section by section (one level deep for
    mappings), so a test writes only the keys it changes."""
    import yaml

    a = yaml.safe_load(base) or {}
    b = yaml.safe_load(extra) or {}
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(a.get(k), dict):
            a[k] = _deep(a[k], v)
        else:
            a[k] = v
    return yaml.safe_dump(a, sort_keys=False)


def _deep(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        out[k] = _deep(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
