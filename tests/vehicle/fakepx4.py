"""A tiny scripted MAVLink peer for testing the vehicle boundary (not a simulator).

It sends HEARTBEAT / ODOMETRY / RC_CHANNELS to a MAVSDK ``udpin`` port, answers COMMAND_LONG
with COMMAND_ACK (accepting or refusing per ``refuse``), records what it receives, and can go
silent (link loss) and come back.
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as m

from daemon.sim.link import timesync_answer_frame

HOLD = 0x03040000
OFFBOARD = 0x00060000
POSCTL = 0x00030000
MISSION = 0x04040000


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@dataclass
class FakePx4:
    port: int
    custom_mode: int = POSCTL
    armed: bool = False
    odom_hz: float = 30.0
    silent: bool = False
    pos: tuple[float, float, float] = (1.0, 2.0, -3.0)
    reset_counter: int = 0
    refuse: set[int] = field(default_factory=set)  # MAV_CMD ids to refuse
    ignore: set[int] = field(default_factory=set)  # MAV_CMD ids to leave unanswered
    commands: list[tuple[int, tuple[float, ...]]] = field(default_factory=list)
    attitude_targets: list[tuple[float, float]] = field(default_factory=list)  # (host time, thrust)
    rc_chan: list[int] | None = None
    ping_delay_s: float = 0.0  # answers to PING requests go out this much later
    pings_answered: int = 0
    answer_ping: bool = True
    sysid: int = 1  # PX4's MAV_SYS_ID: commands for another system are ignored, as PX4 does
    attitude_quaternion_on: bool = True
    foreign_commands: list[int] = field(default_factory=list)  # COMMAND_LONG ids addressed elsewhere

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.01)
        self.mav = m.MAVLink(None, srcSystem=self.sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._send_loop, daemon=True), threading.Thread(target=self._recv_loop, daemon=True)]
        self.t0 = time.monotonic()
        self.peer = ("127.0.0.1", self.port)

    def __enter__(self) -> "FakePx4":
        for t in self._threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(1.0)
        self.sock.close()

    def send_raw(self, frame: bytes) -> None:
        try:
            self.sock.sendto(frame, self.peer)
        except OSError:
            pass

    def send(self, msg: m.MAVLink_message) -> None:
        try:
            self.sock.sendto(msg.pack(self.mav), self.peer)
        except OSError:
            pass

    def _send_loop(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            period = 1.0 / self.odom_hz  # read each time: a test may change the rate
            now = time.monotonic()
            if not self.silent:
                if now >= next_hb:
                    base = 1 | (128 if self.armed else 0)
                    self.send(m.MAVLink_heartbeat_message(2, 12, base, self.custom_mode, 4, 3))
                    bits = 0x1 | 0x2 | 0x20 | 0x200000
                    self.send(m.MAVLink_sys_status_message(bits, bits, bits | 0x10000000, 0, 12000, 0, 80, 0, 0, 0, 0, 0, 0))
                    next_hb = now + 1.0
                t_us = int((now - self.t0) * 1e6)
                n, e, d = self.pos
                self.send(m.MAVLink_odometry_message(t_us, 1, 12, n, e, d, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0, 0, 0, [float("nan")] * 21, [float("nan")] * 21, self.reset_counter, 0, 100))
                if self.attitude_quaternion_on:
                    self.send(m.MAVLink_attitude_quaternion_message(t_us // 1000, 1, 0, 0, 0, 0, 0, 0, [0, 0, 0, 0]))
                if self.rc_chan is not None:
                    ch = (self.rc_chan + [0] * 18)[:18]
                    self.send(m.MAVLink_rc_channels_message(t_us // 1000, len(self.rc_chan), *ch, 200))
            time.sleep(period)

    def _recv_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(4096)
            except (socket.timeout, OSError):
                continue
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:
                continue
            for msg in msgs:
                self._handle(msg)

    def _handle(self, msg: m.MAVLink_message) -> None:
        t = msg.get_type()
        if t == "TIMESYNC" and msg.tc1 == 0 and not self.silent:
            # as PX4 answers: target bytes never set (garbage, 48 on PX4 SITL), so MAVSDK drops it
            self.send_raw(timesync_answer_frame(self, int((time.monotonic() - self.t0) * 1e9), msg.ts1))
        elif t == "PING" and msg.target_system == 0 and msg.target_component == 0 and not self.silent and self.answer_ping:
            reply = m.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent())
            self.pings_answered += 1
            if self.ping_delay_s > 0:
                threading.Timer(self.ping_delay_s, self.send, (reply,)).start()
            else:
                self.send(reply)
        elif t == "SET_ATTITUDE_TARGET":
            self.attitude_targets.append((time.monotonic(), msg.thrust))
        elif t == "COMMAND_LONG":
            if msg.target_system != self.sysid or msg.target_component not in (0, 1):
                self.foreign_commands.append(msg.command)
                return  # PX4's evaluate_target_ok: for another system (or component), not for us
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            self.commands.append((msg.command, params))
            if self.silent or msg.command in self.ignore:
                return
            result = 1 if msg.command in self.refuse else 0  # TEMPORARILY_REJECTED / ACCEPTED
            if result == 0:
                if msg.command == 176:  # DO_SET_MODE
                    self.custom_mode = (int(params[1]) << 16) | (int(params[2]) << 24)
                elif msg.command == 400:  # ARM/DISARM
                    self.armed = params[0] == 1.0
            self.send(m.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def commands_named(self, cmd_id: int) -> list[tuple[float, ...]]:
        return [p for c, p in self.commands if c == cmd_id]
