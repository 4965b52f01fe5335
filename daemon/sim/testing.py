"""Start a simulated vehicle from a test: ``with start_sim() as sim: ...``.

``start_sim`` runs ``python -m daemon sim`` in its own process group on free loopback ports,
waits until it prints its ready line, and on exit terminates the whole group (SIGTERM, then
SIGKILL). Its stderr goes to a temporary file whose tail is put into every failure message.
Every wait is bounded.

    with start_sim(params={"COM_OBL_RC_ACT": 5}) as sim:
        await mavsdk.add_any_connection(sim.mavlink_url)
        ...
        t = sim.control.truth()          # ground truth: pos_ned, mode, armed, crashed, ...
        sim.control.inject("link_drop")  # faults; see daemon/sim/control_channel.py FAULTS
        sim.control.wait_for(lambda t: t["mode"] == "AUTO_LOITER", sim_timeout_s=5)
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import select
import socket
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable, Iterable, Mapping

from daemon.procgroup import stop_group

READY_TIMEOUT_S = 30.0  # wall time for the process to import and bind (slow shared machine)
REQUEST_TIMEOUT_S = 10.0


class SimError(RuntimeError):
    """The simulated vehicle failed to start, died, or refused a control request."""


def _ephemeral_range() -> tuple[int, int]:
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as f:
            lo, hi = (int(x) for x in f.read().split())
        return lo, hi
    except (OSError, ValueError):
        return 32768, 60999


def free_udp_port() -> int:
    """A UDP port nobody has bound now, chosen BELOW the kernel's ephemeral range.

    The sims bind their own sockets to port 0 (ephemeral), and MAVSDK binds its udpin port
    with address reuse; a port from outside the ephemeral range can therefore never be handed
    to another sim between our choice and MAVSDK's bind."""
    lo_eph, _ = _ephemeral_range()
    lo, hi = 20000, max(20001, min(lo_eph, 65536) - 1)
    rng = random.Random()  # not the tests' seeded generator
    for _ in range(200):
        port = rng.randrange(lo, hi)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            continue
        finally:
            s.close()
        return port
    raise SimError("no free UDP port found in 20000..%d" % hi)


class SimClient:
    """Blocking client of the sim's control channel (JSON lines over TCP)."""

    def __init__(self, port: int, on_error: Callable[[], str] = lambda: "") -> None:
        self.port = port
        self._on_error = on_error
        self._sock = socket.create_connection(("127.0.0.1", port), timeout=REQUEST_TIMEOUT_S)
        self._buf = b""

    def close(self) -> None:
        self._sock.close()

    def request(self, cmd: str, **kw: Any) -> dict[str, Any]:
        """Send one request; return the reply (without 'ok'); raise SimError on ok=false."""
        line = json.dumps({"cmd": cmd, **kw}) + "\n"
        try:
            self._sock.sendall(line.encode())
            while b"\n" not in self._buf:
                chunk = self._sock.recv(1 << 16)
                if not chunk:
                    raise SimError(f"control channel closed during {cmd!r}{self._on_error()}")
                self._buf += chunk
        except OSError as exc:
            raise SimError(f"control channel {cmd!r}: {exc}{self._on_error()}") from None
        reply_line, _, self._buf = self._buf.partition(b"\n")
        reply = json.loads(reply_line)
        if not reply.pop("ok", False):
            raise SimError(f"sim refused {cmd!r}: {reply.get('error')}")
        return reply

    # -- reading ---------------------------------------------------------------------------
    def truth(self) -> dict[str, Any]:
        """Ground truth: t_s, pos_ned, vel_ned, q_ned_frd, euler_deg, omega_frd, thrust, motors,
        on_ground, crashed, time_in_air_s, landed, armed, mode, user_mode, failsafe, flying,
        home_ned, estimate{...}, battery_remaining, rc{...}, last_setpoint_t_s."""
        return self.request("truth")["truth"]

    def status(self) -> dict[str, Any]:
        """Per link: bound/target ports, faults, counts sent/received, stream intervals."""
        return self.request("status")

    def events(self, since: int = 0) -> tuple[list[dict[str, Any]], int]:
        """Commander events (mode changes, failsafes, arming...) with sim time; and the next index."""
        r = self.request("events", since=since)
        return r["events"], r["next"]

    def get_param(self, name: str) -> float | int:
        return self.request("get_param", name=name)["value"]

    # -- acting ----------------------------------------------------------------------------
    def inject(self, fault: str, **kw: Any) -> dict[str, Any]:
        return self.request("inject", fault=fault, **kw)

    def sticks(self, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0, throttle: float = 0.5) -> None:
        self.request("sticks", roll=roll, pitch=pitch, yaw=yaw, throttle=throttle)

    def mode_switch(self, mode: str) -> int:
        return self.request("mode_switch", mode=mode)["slot"]

    def set_param(self, name: str, value: float | int) -> float | int:
        return self.request("set_param", name=name, value=value)["value"]

    def rc_lost(self, lost: bool = True) -> None:
        self.request("rc", lost=lost)

    def rc_connect(self, connected: bool = True) -> None:
        self.request("rc", connected=connected)

    def wait_for(self, pred: Callable[[dict[str, Any]], bool], sim_timeout_s: float,
                 poll_s: float = 0.05) -> dict[str, Any]:
        """Poll truth until pred(truth); give up after sim_timeout_s of SIM time (judged on the
        sim's clock, so a slow host does not fail the test) or 3x that in wall time + 20 s."""
        t0 = self.truth()
        deadline_sim = t0["t_s"] + sim_timeout_s
        deadline_wall = time.monotonic() + 3.0 * sim_timeout_s + 20.0
        tr = t0
        while True:
            if pred(tr):
                return tr
            if tr["t_s"] > deadline_sim or time.monotonic() > deadline_wall:
                raise SimError(f"condition not met within {sim_timeout_s} s sim time; last truth: "
                               f"mode={tr['mode']} armed={tr['armed']} pos_ned={[round(x, 2) for x in tr['pos_ned']]} "
                               f"t_s={tr['t_s']}{self._on_error()}")
            time.sleep(poll_s)
            tr = self.truth()

    def sleep_sim(self, seconds: float) -> dict[str, Any]:
        """Wait for ``seconds`` of sim time to pass; returns the truth then."""
        t0 = self.truth()["t_s"]
        return self.wait_for(lambda t: t["t_s"] >= t0 + seconds, sim_timeout_s=seconds + 1.0)


class SimHandle:
    """A running simulated vehicle. Use as a context manager; ``close()`` kills it."""

    def __init__(self, proc: subprocess.Popen[bytes], info: dict[str, Any], stderr_path: str) -> None:
        self.proc = proc
        self.info = info
        self.stderr_path = stderr_path
        self.mavlink_port: int = info["mavlink_target"]
        self.mavlink_url = f"udpin://127.0.0.1:{self.mavlink_port}"
        self.mavlink_bind_port: int = info["mavlink_bind"]
        self.gcs_port: int | None = info.get("gcs_target")
        self.gcs_url = f"udpin://127.0.0.1:{self.gcs_port}" if self.gcs_port else None
        self.control_port: int = info["control_port"]
        self.control = SimClient(self.control_port, on_error=self._tail_note)

    def stderr_tail(self, lines: int = 40) -> str:
        try:
            with open(self.stderr_path, "rb") as f:
                data = f.read()[-20000:]
        except OSError:
            return ""
        return "\n".join(data.decode(errors="replace").splitlines()[-lines:])

    def _tail_note(self) -> str:
        rc = self.proc.poll()
        state = "running" if rc is None else f"exited with {rc}"
        return f"\n--- sim ({state}) stderr tail ---\n{self.stderr_tail()}"

    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self) -> None:
        try:
            self.control.close()
        except OSError:
            pass
        _kill_group(self.proc)
        try:
            os.unlink(self.stderr_path)
        except OSError:
            pass

    def __enter__(self) -> "SimHandle":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _kill_group(proc: subprocess.Popen[bytes]) -> None:
    stop_group(proc, term_timeout_s=5.0)


def start_sim(model: str = "sihsim_quadx", seed: int = 0, instant: bool = True,
              params: Mapping[str, float | int] | None = None,
              extra_args: Iterable[str] = ()) -> SimHandle:
    """Start ``offboardd sim`` on free loopback ports and wait until it serves.

    The vehicle sends its onboard link to ``handle.mavlink_url`` (give that to MAVSDK's
    ``add_any_connection``) and its ground-station link to ``handle.gcs_port``."""
    mav_port = free_udp_port()
    gcs_port = free_udp_port()
    while gcs_port == mav_port:
        gcs_port = free_udp_port()
    cmd = [sys.executable, "-m", "daemon", "sim", "--model", model, "--seed", str(seed),
           "--mavlink-port", str(mav_port), "--mavlink-bind-port", "0",
           "--gcs-port", str(gcs_port), "--gcs-bind-port", "0", "--control-port", "0",
           "--log-format", "json", "--watch-pid", str(os.getpid())]
    if instant:
        cmd.append("--instant")
    for name, value in (params or {}).items():
        cmd += ["--param", f"{name}={value}"]
    cmd += list(extra_args)
    fd, stderr_path = tempfile.mkstemp(prefix="offboardd-sim-", suffix=".log")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with os.fdopen(fd, "wb") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, stdin=subprocess.DEVNULL,
                                start_new_session=True, env=env)
    try:
        info = _wait_ready(proc, stderr_path)
        return SimHandle(proc, info, stderr_path)
    except BaseException:
        _kill_group(proc)
        with contextlib.suppress(OSError):  # its tail is in the SimError already
            os.unlink(stderr_path)
        raise


def _wait_ready(proc: subprocess.Popen[bytes], stderr_path: str) -> dict[str, Any]:
    assert proc.stdout is not None
    deadline = time.monotonic() + READY_TIMEOUT_S
    buf = b""
    fd = proc.stdout.fileno()
    while time.monotonic() < deadline:
        r, _, _ = select.select([fd], [], [], 0.2)
        if r:
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            buf += chunk
            while b"\n" in buf:
                line, _, buf = buf.partition(b"\n")
                try:
                    obj = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if isinstance(obj, dict) and "sim_ready" in obj:
                    return obj["sim_ready"]
        elif proc.poll() is not None:
            break
    try:
        rc = proc.wait(timeout=5.0)  # stdout closed: it is exiting; get its status
    except subprocess.TimeoutExpired:
        rc = None
    try:
        tail = open(stderr_path, "rb").read()[-4000:].decode(errors="replace")
    except OSError:
        tail = ""
    what = f"exited with {rc}" if rc is not None else f"not ready after {READY_TIMEOUT_S} s"
    raise SimError(f"offboardd sim {what}; stderr:\n{tail}")
