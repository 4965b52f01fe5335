"""The floor: a bare mavsdk 4.1 program doing the daemon's vehicle I/O the cheapest way MAVSDK allows.

    python -m bench.mavsdk_floor --connect URL --rate 100 --phase flying [--odometry direct|telemetry]

Same streams on and off as the daemon in that phase (``daemon.vehicle.link.stream_plan``: the
same SET_MESSAGE_INTERVAL requests), the same position rate, and in the flying phase one
attitude setpoint per new ODOMETRY sample through ``Offboard.set_attitude`` called straight from
MAVSDK's callback thread: no event loop, no thread hand-over, no control law, no bookkeeping.
The setpoint is a level attitude at zero thrust and OFFBOARD is never started, so PX4 ignores it
(a vehicle in Hold stays in Hold); the bytes on the link and the work in MAVSDK are the same as
for a flying setpoint. HEARTBEAT is read too (the daemon must), nothing else.

Prints ``floor_ready`` once the streams are set and samples flow, then ``floor_samples N`` every
second; runs until SIGTERM. bench/runtime.py measures its CPU from /proc beside the daemon's.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

from mavsdk.component_type import ComponentType
from mavsdk.mavsdk import Configuration, Mavsdk
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
from mavsdk.plugins.offboard import Attitude, Offboard
from mavsdk.plugins.telemetry import Telemetry

from daemon.vehicle.link import MAV_CMD_SET_MESSAGE_INTERVAL, stream_plan


def set_interval(md: MavlinkDirect, sysid: int, msg_id: int, hz: float) -> None:
    fields = {"target_system": sysid, "target_component": 1, "command": MAV_CMD_SET_MESSAGE_INTERVAL, "confirmation": 0,
              "param1": float(msg_id), "param2": -1.0 if hz < 0 else (1e6 / hz if hz > 0 else 0.0),
              "param3": 0.0, "param4": 0.0, "param5": 0.0, "param6": 0.0, "param7": 0.0}
    md.send_message(MavlinkMessage("COMMAND_LONG", 0, 0, sysid, 1, json.dumps(fields)))


def main() -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.mavsdk_floor")
    ap.add_argument("--connect", required=True)
    ap.add_argument("--rate", type=float, required=True, help="control rate, Hz (the flying ODOMETRY rate)")
    ap.add_argument("--phase", choices=("standby", "flying"), required=True)
    ap.add_argument("--odometry", choices=("direct", "telemetry"), default="direct",
                    help="direct: MavlinkDirect JSON (what the daemon uses); telemetry: Telemetry.subscribe_odometry")
    args = ap.parse_args()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    sdk.add_any_connection(args.connect)
    system = None
    while system is None and not stop.is_set():
        system = sdk.first_autopilot(3.0)
    if system is None:
        return 1
    md, off, tel = MavlinkDirect(system), Offboard(system), Telemetry(system)
    flying = args.phase == "flying"
    n = [0]
    setpoint = Attitude(0.0, 0.0, 0.0, 0.0)

    def on_direct(msg: MavlinkMessage, _ud: object) -> None:
        json.loads(msg.fields_json)  # the data must reach Python: that is what the daemon needs
        n[0] += 1
        if flying:
            off.set_attitude(setpoint)

    def on_tel(od: object, _ud: object) -> None:
        n[0] += 1
        if flying:
            off.set_attitude(setpoint)

    md.subscribe_message("HEARTBEAT", lambda m, _ud: json.loads(m.fields_json))
    if args.odometry == "direct":
        md.subscribe_message("ODOMETRY", on_direct)
    else:
        tel.subscribe_odometry(on_tel)
    while not system.is_connected() and not stop.is_set():
        time.sleep(0.05)
    for msg_id, hz in stream_plan(args.phase, args.rate):
        set_interval(md, system.get_system_id(), msg_id, hz)
    t0 = time.monotonic()
    while n[0] < 3 and not stop.is_set() and time.monotonic() - t0 < 10.0:
        time.sleep(0.05)
    print("floor_ready", flush=True)
    while not stop.wait(1.0):
        print(f"floor_samples {n[0]}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
