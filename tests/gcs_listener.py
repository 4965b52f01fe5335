"""A minimal ground station for tests: listens on a UDP port for the vehicle's GCS link, says
HEARTBEAT (MAV_TYPE_GCS) so that the vehicle counts it as a peer (PX4 forwards a companion's
messages only to links that have heard one), and collects every STATUSTEXT it receives."""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink


@dataclass(frozen=True)
class Text:
    t_mono: float
    sysid: int
    compid: int
    severity: int
    text: str


class GcsListener:
    def __init__(self, port: int = 0, peer: tuple[str, int] | None = None) -> None:
        """Bind 127.0.0.1:``port`` (0 = any free one, see ``.port``); heartbeats go to ``peer``
        (the vehicle's end of the link) once it is known (``set_peer`` or the first datagram)."""
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.peer = peer
        self.texts: list[Text] = []
        self.received = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="gcs-listener")
        self._thread.start()

    def set_peer(self, host: str, port: int) -> None:
        self.peer = (host, port)

    def _run(self) -> None:
        rx = mavlink.MAVLink(None)
        rx.robust_parsing = True
        tx = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        last_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self.peer is not None and now - last_hb >= 0.5:
                hb = tx.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
                try:
                    self.sock.sendto(hb.pack(tx), self.peer)
                except OSError:
                    pass
                last_hb = now
            try:
                data, addr = self.sock.recvfrom(65536)
            except (socket.timeout, OSError):
                continue
            if self.peer is None:
                self.peer = addr
            elif addr != self.peer:
                continue  # not our vehicle: e.g. another PX4 still streaming to this port's last owner
            self.received += 1
            for m in rx.parse_buffer(data) or []:
                if m.get_type() == "STATUSTEXT":
                    text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
                    with self._lock:
                        self.texts.append(Text(time.monotonic(), m.get_srcSystem(), m.get_srcComponent(), m.severity, text.rstrip("\x00")))

    def ours(self) -> list[Text]:
        """The texts from the companion (component 195), in arrival order."""
        with self._lock:
            return [t for t in self.texts if t.compid == 195]

    def wait_text(self, pred, timeout_s: float = 15.0) -> Text:
        """The first companion text matching ``pred`` (bounded wall wait: delivery is loopback UDP)."""
        end = time.monotonic() + timeout_s
        while True:
            for t in self.ours():
                if pred(t):
                    return t
            if time.monotonic() > end:
                raise AssertionError(f"no such STATUSTEXT from the companion within {timeout_s} s; got {[(t.severity, t.text) for t in self.ours()]}, "
                                     f"all {[(t.sysid, t.compid, t.text) for t in self.texts][-10:]}")
            time.sleep(0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.sock.close()
