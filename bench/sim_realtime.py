"""Real-time factor and CPU cost of ``offboardd sim`` with every stream at its default rate.

Starts the sim (daemon.sim.testing.start_sim), listens on both of its links with raw UDP sockets
(counting datagrams, like the recording of mavlink_timing.csv), arms and takes off over MAVLink
so that the in-flight controllers run too, then measures for --seconds:
  rtf      = sim time advanced / wall time (1.0 = keeps up)
  cpu_pct  = the sim process's user+system CPU time / wall time, in % of one core
  msgs/s   = datagrams received per wall second on the onboard and ground-station links.

Last line: ``sim_realtime rtf=... cpu_pct=... onboard_msgs_per_s=... gcs_msgs_per_s=... slips=...``.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import time

from pymavlink.dialects.v20 import common as mavlink

from daemon.sim.testing import start_sim


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks  # utime + stime


def _drain(sock: socket.socket) -> int:
    n = 0
    while True:
        try:
            sock.recv(4096)
            n += 1
        except BlockingIOError:
            return n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--model", default="sihsim_quadx")
    args = ap.parse_args()

    with start_sim(model=args.model, params={"MIS_TAKEOFF_ALT": 3.0}) as sim:
        onboard = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        onboard.bind(("127.0.0.1", sim.mavlink_port))
        onboard.setblocking(False)
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs.bind(("127.0.0.1", sim.gcs_port))
        gcs.setblocking(False)
        mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        target = ("127.0.0.1", sim.mavlink_bind_port)

        def command(cmd: int, p1: float = 0.0) -> None:
            msg = mav.command_long_encode(1, 1, cmd, 0, p1, 0, 0, 0, 0, 0, float("nan"))
            onboard.sendto(msg.pack(mav), target)

        command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        time.sleep(0.5)
        command(mavlink.MAV_CMD_NAV_TAKEOFF)
        time.sleep(2.0)  # climbing: position controller, estimator, all streams running
        _drain(onboard)
        _drain(gcs)
        pid = sim.proc.pid
        tr0 = sim.control.truth()
        w0, c0 = time.monotonic(), _cpu_s(pid)
        n_on = n_gcs = 0
        while time.monotonic() - w0 < args.seconds:
            time.sleep(0.05)
            n_on += _drain(onboard)
            n_gcs += _drain(gcs)
        tr1 = sim.control.truth()
        w1, c1 = time.monotonic(), _cpu_s(pid)
        status = sim.control.status()
        slips = status["loop"]["slips"]
        wall = w1 - w0
        rtf = (tr1["t_s"] - tr0["t_s"]) / wall
        cpu = 100.0 * (c1 - c0) / wall
        print(f"model {args.model}, {wall:.1f} s wall, mode {tr1['mode']}, altitude {-tr1['pos_ned'][2]:.2f} m",
              file=sys.stderr)
        print(f"onboard sent by sim: {sum(status['links']['onboard']['sent'].values())} messages in total",
              file=sys.stderr)
        onboard.close()
        gcs.close()
    print(f"sim_realtime rtf={rtf:.3f} cpu_pct={cpu:.1f} onboard_msgs_per_s={n_on / wall:.0f} "
          f"gcs_msgs_per_s={n_gcs / wall:.0f} slips={slips}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
