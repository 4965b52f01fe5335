"""A fault-injecting MAVLink UDP relay on loopback, between PX4's onboard link and the daemon.

    PX4 (14580+N) --> relay binds 14540+N --> daemon's udpin port (``relay.daemon_url``)
    PX4 (14580+N) <-- relay (from 14540+N) <-- daemon replies to the relay's inner socket

PX4 sees its usual peer on 14540+N; the daemon connects with ``udpin://127.0.0.1:P`` (P is
picked free by the kernel). Directions: ``down`` = PX4 -> daemon (telemetry), ``up`` =
daemon -> PX4 (setpoints, commands). Per direction, on command:

    relay.set_fault("down", drop_pct=20)                  # lose 20 % of datagrams
    relay.set_fault("up", delay_s=0.2, jitter_s=0.02)     # late by 0.2 s (+ up to 20 ms)
    relay.set_fault("both", dup_pct=50)                   # a copy of half of them
    relay.set_fault("down", reorder_pct=30)               # held back and sent after the next one
    relay.set_fault("both", blackhole=True)               # nothing gets through
    relay.set_fault("down", drop_pct=100, msg_ids={331})  # only ODOMETRY (others untouched)
    relay.set_fault("both", drop_1_in=5)                  # every 5th frame of each message id lost
    relay.set_fault("down", freeze_ids={331})             # ODOMETRY repeats its last frame (frozen estimate)
    relay.clear()

With no fault a datagram is forwarded as it came (one ``recvfrom`` + one ``sendto``: tens of
microseconds, ``bench/relay_latency.py``). With ``msg_ids`` the datagram is split into its
MAVLink frames (PX4 packs several into one datagram) by reading the frame headers directly
(v2: 0xFD, length, incompat flags -> signature, 24-bit msgid; v1: 0xFE); only the frames of
those ids get the fault. One thread, ``select`` on both sockets, a heap of delayed datagrams.
"""

from __future__ import annotations

import heapq
import random
import select
import socket
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Iterable

from pymavlink.dialects.v20 import common as mavlink

DIRECTIONS = ("down", "up")


def msg_id(name: str) -> int:
    """MAVLink message id by name, from pymavlink's generated dialect (e.g. 'ODOMETRY' -> 331)."""
    return int(getattr(mavlink, f"MAVLINK_MSG_ID_{name.upper()}"))


@dataclass(frozen=True)
class Fault:
    drop_pct: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    dup_pct: float = 0.0
    reorder_pct: float = 0.0
    blackhole: bool = False
    msg_ids: frozenset[int] | None = None   # None: every message
    # > 0: the n-th, 2n-th, ... frame of each message id (per direction) is lost: a loss of 1/n
    # with no two in a row of any one message. Random loss of PX4's 1 Hz HEARTBEAT loses two in a
    # row (a 3 s gap: MAVSDK's disconnect) by chance, 4 % of the heartbeats at 20 %; this one never.
    drop_1_in: int = 0
    # frames of these ids are replaced by the first one of the id after the injection (same
    # bytes: same vehicle timestamp, a frozen estimate that keeps arriving); others untouched
    freeze_ids: frozenset[int] = frozenset()

    @property
    def active(self) -> bool:
        return bool(self.drop_1_in or self.freeze_ids or self._others)

    @property
    def _others(self) -> bool:
        return bool(self.drop_pct or self.delay_s or self.jitter_s or self.dup_pct or self.reorder_pct or self.blackhole)


@dataclass
class Stats:
    received: int = 0
    forwarded: int = 0
    dropped: int = 0
    delayed: int = 0
    duplicated: int = 0
    reordered: int = 0
    frames_by_id: dict[int, int] = field(default_factory=dict)  # only counted while msg_ids filter
    frames_dropped: int = 0  # by drop_1_in
    frozen: int = 0  # frames replaced by freeze_ids
    foreign: int = 0  # datagrams from another address than this side's peer: not forwarded

    def as_dict(self) -> dict[str, int]:
        return {k: v for k, v in self.__dict__.items() if isinstance(v, int)}


def split_frames(data: bytes) -> list[tuple[int, bytes]]:
    """(msgid, frame bytes) of each MAVLink frame in a datagram; a trailing fragment that is no
    frame is returned with msgid -1 (forwarded as is)."""
    out: list[tuple[int, bytes]] = []
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic == 0xFD and i + 10 <= n:
            plen = data[i + 1]
            signed = data[i + 2] & 0x01
            size = 12 + plen + (13 if signed else 0)
            mid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        elif magic == 0xFE and i + 6 <= n:
            plen = data[i + 1]
            size = 8 + plen
            mid = data[i + 5]
        else:
            out.append((-1, data[i:]))
            break
        out.append((mid, data[i:i + size]))
        i += size
    return out


class Relay:
    """See the module doc. ``start()`` / ``close()``, or use it as a context manager."""

    def __init__(self, px4_port: int, px4_peer_port: int, host: str = "127.0.0.1", daemon_port: int | None = None,
                 seed: int = 0) -> None:
        self.host = host
        self.px4_addr = (host, px4_peer_port)
        self._outer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)   # PX4's side
        self._outer.bind((host, px4_port))
        self._inner = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)   # the daemon's side
        self._inner.bind((host, 0))
        if daemon_port is None:
            # Below the kernel's ephemeral range, where no client socket gets a port: a sender
            # still streaming to a closed client's port (PX4's GCS link to a test's ground
            # station) cannot reach the daemon here.
            from daemon.sim.testing import free_udp_port
            daemon_port = free_udp_port()
        self.daemon_addr = (host, daemon_port)
        self.daemon_url = f"udpin://{host}:{daemon_port}"
        for s in (self._outer, self._inner):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.setblocking(False)
        self._faults = {d: Fault() for d in DIRECTIONS}
        self.stats = {d: Stats() for d in DIRECTIONS}
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._heap: list[tuple[float, int, str, bytes]] = []
        self._seq = 0
        self._held: dict[str, bytes | None] = {d: None for d in DIRECTIONS}  # a reordered datagram
        self._frame_count: dict[tuple[str, int], int] = {}  # (direction, msg id) -> frames seen (drop_1_in)
        self._frozen_frame: dict[tuple[str, int], bytes] = {}  # (direction, msg id) -> what freeze_ids repeats
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._thread = threading.Thread(target=self._run, name=f"relay-{px4_port}", daemon=True)

    @classmethod
    def for_px4(cls, px4: object, **kw: object) -> "Relay":
        """A relay on PX4 instance ``px4``'s onboard link (``Px4Sitl``: its ``ports``)."""
        ports = px4.ports  # type: ignore[attr-defined]
        return cls(ports.onboard, ports.onboard_px4, **kw)  # type: ignore[arg-type]

    # -- control -----------------------------------------------------------------------------
    def set_fault(self, direction: str, msg_ids: Iterable[int | str] | None = None, **kw: float | bool) -> None:
        """Replace the fault of ``direction`` ('down', 'up' or 'both') with these settings."""
        ids = None if msg_ids is None else frozenset(msg_id(m) if isinstance(m, str) else int(m) for m in msg_ids)
        if "freeze_ids" in kw:
            kw["freeze_ids"] = frozenset(msg_id(m) if isinstance(m, str) else int(m) for m in kw["freeze_ids"])  # type: ignore[union-attr]
        f = replace(Fault(), msg_ids=ids, **kw)  # type: ignore[arg-type]
        for d in self._dirs(direction):
            with self._lock:
                self._faults[d] = f
                for key in [k for k in self._frozen_frame if k[0] == d]:
                    del self._frozen_frame[key]
        self._wake()

    def clear(self, direction: str = "both") -> None:
        for d in self._dirs(direction):
            with self._lock:
                self._faults[d] = Fault()
                for key in [k for k in self._frozen_frame if k[0] == d]:
                    del self._frozen_frame[key]
                held, self._held[d] = self._held[d], None
            if held is not None:
                self._send(d, held)
        self._wake()

    def fault(self, direction: str) -> Fault:
        return self._faults[direction]

    @staticmethod
    def _dirs(direction: str) -> tuple[str, ...]:
        if direction == "both":
            return DIRECTIONS
        if direction not in DIRECTIONS:
            raise ValueError(f"direction must be 'down', 'up' or 'both', not {direction!r}")
        return (direction,)

    # -- running -----------------------------------------------------------------------------
    def start(self) -> "Relay":
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._wake()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for s in (self._outer, self._inner, self._wake_r, self._wake_w):
            s.close()

    def __enter__(self) -> "Relay":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _wake(self) -> None:
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def _send(self, direction: str, data: bytes) -> None:
        try:
            if direction == "down":
                self._inner.sendto(data, self.daemon_addr)
            else:
                self._outer.sendto(data, self.px4_addr)
        except OSError:
            pass  # the peer is not there (yet): UDP, as without the relay
        self.stats[direction].forwarded += 1

    def _run(self) -> None:
        socks = [self._outer, self._inner, self._wake_r]
        while not self._stop.is_set():
            timeout = None
            if self._heap:
                timeout = max(0.0, self._heap[0][0] - time.monotonic())
            try:
                ready, _, _ = select.select(socks, [], [], timeout)
            except OSError:
                return
            for s in ready:
                if s is self._wake_r:
                    try:
                        self._wake_r.recv(4096)
                    except OSError:
                        pass
                    continue
                direction = "down" if s is self._outer else "up"
                while True:
                    try:
                        data, addr = s.recvfrom(65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break
                    if addr != (self.px4_addr if direction == "down" else self.daemon_addr):
                        self.stats[direction].foreign += 1
                        continue  # only PX4 speaks on its side, only the daemon (from its udpin port) on ours
                    self._on_datagram(direction, data)
            now = time.monotonic()
            while self._heap and self._heap[0][0] <= now:
                _, _, d, data = heapq.heappop(self._heap)
                self._send(d, data)

    def _on_datagram(self, direction: str, data: bytes) -> None:
        st = self.stats[direction]
        st.received += 1
        f = self._faults[direction]
        if f.freeze_ids:
            data = self._frozen(direction, f.freeze_ids, data)
            if not f.drop_1_in and not f._others:
                self._send(direction, data)
                return
        if not f.active:
            self._send(direction, data)  # the idle fast path
            return
        if f.drop_1_in:
            data = self._drop_pattern(direction, f.drop_1_in, data)
            if not data:
                return
            if not f._others:
                self._send(direction, data)
                return
        if f.msg_ids is None:
            self._apply(direction, f, data)
            return
        keep: list[bytes] = []
        for mid, frame in split_frames(data):
            if mid in f.msg_ids:
                st.frames_by_id[mid] = st.frames_by_id.get(mid, 0) + 1
                self._apply(direction, f, frame)
            else:
                keep.append(frame)
        if keep:
            self._send(direction, b"".join(keep))

    def _frozen(self, direction: str, ids: frozenset[int], data: bytes) -> bytes:
        out: list[bytes] = []
        st = self.stats[direction]
        for mid, frame in split_frames(data):
            if mid in ids:
                key = (direction, mid)
                frame = self._frozen_frame.setdefault(key, frame)  # the first one after the injection
                st.frozen += 1
            out.append(frame)
        return b"".join(out)

    def _drop_pattern(self, direction: str, n: int, data: bytes) -> bytes:
        """The datagram without the frames that drop_1_in loses (each id counted on its own)."""
        keep: list[bytes] = []
        st = self.stats[direction]
        for mid, frame in split_frames(data):
            key = (direction, mid)
            k = self._frame_count.get(key, 0) + 1
            self._frame_count[key] = k
            if k % n == 0:
                st.frames_dropped += 1
            else:
                keep.append(frame)
        return b"".join(keep)

    def _apply(self, direction: str, f: Fault, data: bytes) -> None:
        st = self.stats[direction]
        rng = self._rng
        if f.blackhole or (f.drop_pct and rng.random() * 100.0 < f.drop_pct):
            st.dropped += 1
            return
        copies = 2 if f.dup_pct and rng.random() * 100.0 < f.dup_pct else 1
        if copies == 2:
            st.duplicated += 1
        for _ in range(copies):
            if f.reorder_pct:
                held = self._held[direction]
                if held is None and rng.random() * 100.0 < f.reorder_pct:
                    self._held[direction] = data   # goes out after the next one
                    st.reordered += 1
                    continue
                if held is not None:
                    self._held[direction] = None
                    self._out(direction, f, data)
                    self._out(direction, f, held)
                    continue
            self._out(direction, f, data)

    def _out(self, direction: str, f: Fault, data: bytes) -> None:
        delay = f.delay_s + (self._rng.random() * f.jitter_s if f.jitter_s else 0.0)
        if delay <= 0.0:
            self._send(direction, data)
            return
        self.stats[direction].delayed += 1
        self._seq += 1
        heapq.heappush(self._heap, (time.monotonic() + delay, self._seq, direction, data))
