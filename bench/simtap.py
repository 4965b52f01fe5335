"""The built-in simulated vehicle with bench instrumentation: ``python -m bench.simtap [sim args]``.

It is ``offboardd sim`` itself (daemon.sim.cli.main, same build, same real-time runner), with three
additions that live only in this process, for the benchmarks:

- timing taps on the onboard link, measured AT THE VEHICLE: the wall time (CLOCK_REALTIME) at
  which each ODOMETRY datagram is handed to the kernel, with its ``time_usec`` (the estimate's
  timestamp, which the daemon carries into ``VehicleState.t_s``); and, for each
  SET_ATTITUDE_TARGET datagram, the kernel's receive timestamp (SO_TIMESTAMPNS) and the time the
  sim's step read it (the sim reads its sockets once per 4 ms physics step).
- ``bench_payload`` on the control channel: multiply the airframe mass (a payload picked up in
  flight; inertia unchanged). The sim has no such fault yet (asked for in the report).
- ``bench_hover`` (true hover command now: mass, battery sag; and the sim PX4's own hover-thrust
  estimate), ``bench_calm`` (zero the gust state left behind when gusts are switched off: a
  sim bug, reported), ``bench_record`` (on/off, clear), ``bench_dump`` (write the taps to a JSON file).

Start it with ``start_simtap()`` (same handle as daemon.sim.testing.start_sim).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import socket
import struct
import subprocess
import sys
import tempfile
import time
from typing import Any, Iterable, Mapping

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux value; Python does not export it
MSG_ODOMETRY = 331
MSG_SET_ATTITUDE_TARGET = 82
GRAVITY = 9.80665


class Taps:
    def __init__(self) -> None:
        self.on = False
        self.odom: list[tuple[float, int]] = []  # (wall sent, time_usec)
        self.att: list[tuple[float, float, bytes]] = []  # (kernel rx wall, read wall, datagram)

    def clear(self) -> None:
        self.odom.clear()
        self.att.clear()


TAPS = Taps()


def _msgid(buf: bytes) -> int:
    if len(buf) >= 10 and buf[0] == 0xFD:
        return buf[7] | (buf[8] << 8) | (buf[9] << 16)
    if len(buf) >= 6 and buf[0] == 0xFE:
        return buf[5]
    return -1


class TappedSocket:
    """Wraps the onboard link's UDP socket: same behaviour, plus timestamps."""

    def __init__(self, sock: socket.socket) -> None:
        self._s = sock
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)

    def sendto(self, buf: bytes, addr: Any) -> int:
        n = self._s.sendto(buf, addr)
        if TAPS.on and _msgid(buf) == MSG_ODOMETRY and len(buf) >= 18:
            TAPS.odom.append((time.time(), struct.unpack_from("<Q", buf, 10)[0]))
        return n

    def recvfrom(self, size: int) -> tuple[bytes, Any]:
        data, anc, _flags, addr = self._s.recvmsg(size, 64)
        if TAPS.on and _msgid(data) == MSG_SET_ATTITUDE_TARGET:
            kt = math.nan
            for level, typ, cdata in anc:
                if level == socket.SOL_SOCKET and typ == SO_TIMESTAMPNS and len(cdata) >= 16:
                    sec, nsec = struct.unpack_from("<qq", cdata)
                    kt = sec + nsec * 1e-9
            TAPS.att.append((kt, time.time(), bytes(data)))
        return data, addr

    def __getattr__(self, name: str) -> Any:
        return getattr(self._s, name)


def decode_attitude_targets(datagrams: Iterable[bytes]) -> list[tuple[float, float, float, float, float]]:
    """(q w, x, y, z, thrust) of each SET_ATTITUDE_TARGET datagram (pymavlink's decoder)."""
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    out = []
    for d in datagrams:
        msgs = mav.parse_buffer(d) or []
        m = next((m for m in msgs if m.get_type() == "SET_ATTITUDE_TARGET"), None)
        out.append((m.q[0], m.q[1], m.q[2], m.q[3], m.thrust) if m is not None else (math.nan,) * 5)
    return out


def _install() -> None:
    from daemon.sim import cli, control_channel

    orig_build = cli.build

    def build(args: Any, log: Any) -> Any:
        ap, info = orig_build(args, log)
        lk = ap.links["onboard"]
        lk.sock = TappedSocket(lk.sock)
        return ap, info

    class BenchHandler(control_channel.ControlHandler):
        def cmd_bench_record(self, req: dict[str, Any]) -> dict[str, Any]:
            if req.get("clear"):
                TAPS.clear()
            TAPS.on = bool(req.get("on", True))
            return {"odom": len(TAPS.odom), "att": len(TAPS.att)}

        def cmd_bench_dump(self, req: dict[str, Any]) -> dict[str, Any]:
            path = req.get("path")
            if not isinstance(path, str):
                raise control_channel.RequestError("field 'path' must be a file path")
            with open(path, "w") as f:
                json.dump({"odom": TAPS.odom, "att": [(a, b, d.hex()) for a, b, d in TAPS.att]}, f)
            return {"odom": len(TAPS.odom), "att": len(TAPS.att)}

        def cmd_bench_payload(self, req: dict[str, Any]) -> dict[str, Any]:
            factor = control_channel._num(req, "mass_factor", None, 0.5, 2.0)
            phys = self.ap.quad.phys
            base = getattr(phys, "_bench_base_model", phys.model)
            phys._bench_base_model = base
            phys.model = dataclasses.replace(base, mass_kg=base.mass_kg * factor)
            return {"mass_kg": phys.model.mass_kg}

        def cmd_bench_calm(self, req: dict[str, Any]) -> dict[str, Any]:
            # Work-around: the physics keeps its last gust vector when gusts are switched off
            # (set_wind(gust=0) stops updating it, the air keeps moving at that gust for good).
            g = self.ap.quad.phys.body.gust
            before = list(g)
            g[0] = g[1] = g[2] = 0.0
            return {"gust_was": before}

        def cmd_bench_hover(self, req: dict[str, Any]) -> dict[str, Any]:
            q = self.ap.quad
            m = q.phys.model
            b = q.phys.body
            sag = 1.0 - m.battery_sag_at_empty * (1.0 - b.battery)
            frac = m.mass_kg * GRAVITY / (len(m.rotors) * m.thrust_max_n * sag)
            true_cmd = math.sqrt(frac) if m.thrust_curve == "quadratic" else frac
            return {"true_hover_thrust": true_cmd, "px4_hte": float(q.hover_thrust), "mass_kg": m.mass_kg,
                    "battery": b.battery}

    cli.build = build
    control_channel.ControlHandler = BenchHandler  # cli.main imports it at call time


def start_simtap(model: str = "sihsim_quadx", seed: int = 0, params: Mapping[str, float | int] | None = None,
                 extra_args: Iterable[str] = ()) -> Any:
    """Like daemon.sim.testing.start_sim (instant boot), running this module instead."""
    from daemon.sim import testing as T

    mav_port = T.free_udp_port()
    gcs_port = T.free_udp_port()
    while gcs_port == mav_port:
        gcs_port = T.free_udp_port()
    cmd = [sys.executable, "-m", "bench.simtap", "--model", model, "--seed", str(seed),
           "--mavlink-port", str(mav_port), "--mavlink-bind-port", "0",
           "--gcs-port", str(gcs_port), "--gcs-bind-port", "0", "--control-port", "0",
           "--log-format", "json", "--log-level", "warning", "--watch-pid", str(os.getpid()), "--instant"]
    for name, value in (params or {}).items():
        cmd += ["--param", f"{name}={value}"]
    cmd += list(extra_args)
    fd, stderr_path = tempfile.mkstemp(prefix="offboardd-simtap-", suffix=".log")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = repo + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    with os.fdopen(fd, "wb") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, stdin=subprocess.DEVNULL,
                                start_new_session=True, env=env, cwd=repo)
    try:
        info = T._wait_ready(proc, stderr_path)
        return T.SimHandle(proc, info, stderr_path)
    except BaseException:
        T._kill_group(proc)
        with contextlib.suppress(OSError):
            os.unlink(stderr_path)
        raise


def main() -> int:
    import argparse

    from daemon.sim import cli

    _install()
    p = argparse.ArgumentParser(prog="python -m bench.simtap")
    cli.add_arguments(p)
    return cli.main(p.parse_args())


if __name__ == "__main__":
    sys.exit(main())
