"""The sim's control channel: JSON lines over TCP on 127.0.0.1, for tests and for people.

Request: one JSON object per line, ``{"cmd": NAME, ...args}``. Reply: one line,
``{"ok": true, ...}`` or ``{"ok": false, "error": "what is wrong, naming the field"}``. A bad
request changes nothing. Try it by hand: ``nc 127.0.0.1 PORT`` then ``{"cmd": "truth"}``.

Commands:
  ping | truth | status | events [since] | params_get name | set_param name value
  sticks roll pitch yaw throttle     (moves the virtual transmitter; switches it on)
  mode_switch mode                    (flips the pilot's mode switch to the slot holding mode)
  rc connected|lost                   (transmitter on/off; signal loss)
  inject fault [args]                 (see FAULTS)
  shutdown
"""

from __future__ import annotations

import json
import math
import selectors
import socket
from typing import Any, Callable

from daemon.control.types import Sticks
from daemon.sim.commander import MODE_NAMES, FLTMODE_VALUES
from daemon.sim.params import ParamError
from daemon.sim.runner import Autopilot

FAULTS = {
    "link_drop": "on: bool=true, link: onboard|gcs|all=onboard -- nothing in or out",
    "link_delay": "delay_s: float>=0, link -- added one-way latency",
    "packet_loss": "pct: 0..100, link -- random datagram loss each way; or drop: k, of: n -- of every n "
                   "datagrams of each message id, each way, the first k are lost (deterministic)",
    "heartbeat_stop": "on: bool=true, link -- HEARTBEAT not sent",
    "health_stop": "on: bool=true, link -- SYS_STATUS (PX4's health report) not sent",
    "position_stop": "on: bool=true, link -- LOCAL_POSITION_NED/ODOMETRY/GLOBAL_POSITION_INT not sent",
    "position_freeze": "on: bool=true, link -- position messages repeat their last content",
    "estimate_jump": "dn, de, dd: m, count_reset: bool=true -- estimator reset (jump)",
    "estimate_invalid": "on: bool=true -- the estimator declares its position invalid",
    "estimate_freeze": "on: bool=true -- the estimator output stops changing",
    "wind": "n, e, d: m/s, gust: m/s=0 -- steady wind plus gusts",
    "battery_kill": "-- battery empty (thrust sags, PX4 lands)",
    "motor_fail": "motor: 0..3 -- that motor stops",
    "clear": "link -- all link faults off",
}
_LINK_FAULTS = frozenset(("link_drop", "link_delay", "packet_loss", "heartbeat_stop", "health_stop", "position_stop",
                          "position_freeze", "clear"))


class RequestError(ValueError):
    pass


def _num(req: dict[str, Any], key: str, default: float | None = None, lo: float = -math.inf,
         hi: float = math.inf) -> float:
    if key not in req:
        if default is None:
            raise RequestError(f"missing field {key!r}")
        return default
    v = req[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise RequestError(f"field {key!r} must be a finite number, got {v!r}")
    if not lo <= v <= hi:
        raise RequestError(f"field {key!r} must be in [{lo}, {hi}], got {v!r}")
    return float(v)


def _bool(req: dict[str, Any], key: str, default: bool) -> bool:
    v = req.get(key, default)
    if not isinstance(v, bool):
        raise RequestError(f"field {key!r} must be true or false, got {v!r}")
    return v


class ControlHandler:
    def __init__(self, ap: Autopilot, request_stop: Callable[[], None], stats: Any = None) -> None:
        self.ap = ap
        self.request_stop = request_stop
        self.stats = stats  # runner.LoopStats: steps, slips (real-time health)

    def handle_line(self, line: bytes | str) -> dict[str, Any]:
        try:
            req = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            return {"ok": False, "error": f"request is not JSON: {exc}"}
        if not isinstance(req, dict) or not isinstance(req.get("cmd"), str):
            return {"ok": False, "error": "request must be an object with a string field 'cmd'"}
        fn = getattr(self, "cmd_" + req["cmd"], None)
        if fn is None:
            known = sorted(n[4:] for n in dir(self) if n.startswith("cmd_"))
            return {"ok": False, "error": f"unknown cmd {req['cmd']!r}; known: {', '.join(known)}"}
        try:
            out = fn(req) or {}
        except (RequestError, ParamError, ValueError) as exc:
            return {"ok": False, "error": str(exc)}
        return {"ok": True, **out}

    # -- reading -------------------------------------------------------------------------
    def cmd_ping(self, req: dict[str, Any]) -> dict[str, Any]:
        return {"t_s": self.ap.t_s}

    def cmd_truth(self, req: dict[str, Any]) -> dict[str, Any]:
        return {"truth": self.ap.truth()}

    def cmd_status(self, req: dict[str, Any]) -> dict[str, Any]:
        ap = self.ap
        st = self.stats
        loop = None if st is None else {"steps": st.steps, "slips": st.slips, "slipped_s": round(st.slipped_s, 3),
                                        "busy_s": round(st.busy_s, 3)}
        return {
            "t_s": ap.t_s,
            "loop": loop,
            "links": {name: {"bound": list(lk.bound), "target": list(lk.target), "faults": lk.faults.as_dict(),
                             "sent": dict(lk.stats.sent), "received": dict(lk.stats.received),
                             "dropped_out": lk.stats.dropped_out, "dropped_in": lk.stats.dropped_in, "foreign_in": lk.stats.foreign_in,
                             "intervals_us": {n: (-1 if s.interval_s is None else int(s.interval_s * 1e6))
                                              for n, s in lk.streams.items()}}
                      for name, lk in ap.links.items()},
        }

    def cmd_events(self, req: dict[str, Any]) -> dict[str, Any]:
        since = int(_num(req, "since", 0, 0))
        events = list(self.ap.commander.events)
        return {"events": events[since:], "next": len(events)}

    def cmd_get_param(self, req: dict[str, Any]) -> dict[str, Any]:
        name = req.get("name")
        if not isinstance(name, str):
            raise RequestError("field 'name' must be a parameter name")
        return {"name": name, "value": self.ap.params.get(name)}

    # -- writing -------------------------------------------------------------------------
    def cmd_set_param(self, req: dict[str, Any]) -> dict[str, Any]:
        name = req.get("name")
        if not isinstance(name, str):
            raise RequestError("field 'name' must be a parameter name")
        if "value" not in req or isinstance(req["value"], bool):
            raise RequestError("field 'value' must be a number")
        p = self.ap.params.set(name, req["value"])
        from daemon.sim import link as ml

        for lk in self.ap.links.values():  # PX4 announces changes on every link
            ml.send_param(self.ap, lk, self.ap.params.index_of(p.name))
        return {"name": p.name, "value": p.value}

    def cmd_sticks(self, req: dict[str, Any]) -> dict[str, Any]:
        s = Sticks(roll=_num(req, "roll", 0.0, -1, 1), pitch=_num(req, "pitch", 0.0, -1, 1),
                   yaw=_num(req, "yaw", 0.0, -1, 1), throttle=_num(req, "throttle", 0.5, 0, 1))
        rc = self.ap.rc
        rc.sticks = s
        rc.connected = True  # a pilot moving the sticks has the transmitter on
        return {}

    def cmd_mode_switch(self, req: dict[str, Any]) -> dict[str, Any]:
        mode = req.get("mode")
        if not isinstance(mode, str) or mode.upper() not in MODE_NAMES:
            raise RequestError(f"field 'mode' must be one of {', '.join(sorted(MODE_NAMES))}, got {mode!r}")
        nav = MODE_NAMES[mode.upper()]
        params = self.ap.params
        for slot in range(1, 7):
            if FLTMODE_VALUES.get(params.i(f"COM_FLTMODE{slot}")) == nav:
                rc = self.ap.rc
                rc.connected = True
                rc.switch_slot = slot
                rc.switch_serial += 1
                return {"slot": slot}
        raise RequestError(f"mode {mode!r} is on no slot of the mode switch (COM_FLTMODE1..6)")

    def cmd_rc(self, req: dict[str, Any]) -> dict[str, Any]:
        rc = self.ap.rc
        if "connected" in req:
            rc.connected = _bool(req, "connected", True)
            if not rc.connected:
                rc.lost = False
        if "lost" in req:
            lost = _bool(req, "lost", False)
            if lost and not rc.connected:
                raise RequestError("field 'lost': the transmitter is off, so there is no signal to lose "
                                   "(send rc connected=true, sticks or mode_switch first)")
            rc.lost = lost
        if "connected" not in req and "lost" not in req:
            raise RequestError("rc needs field 'connected' or 'lost' (true/false)")
        return {"connected": rc.connected, "lost": rc.lost}

    def cmd_shutdown(self, req: dict[str, Any]) -> dict[str, Any]:
        self.request_stop()
        return {}

    def cmd_inject(self, req: dict[str, Any]) -> dict[str, Any]:
        fault = req.get("fault")
        if fault not in FAULTS:
            raise RequestError(f"field 'fault' must be one of {', '.join(FAULTS)}, got {fault!r}")
        ap = self.ap
        q = ap.quad
        # Only the link faults need a link: vehicle faults (wind, motor, ...) work on an
        # Autopilot without links too (in-process use).
        links = self._links(req) if fault in _LINK_FAULTS else []
        on = _bool(req, "on", True)
        if fault == "link_drop":
            for lk in links:
                lk.faults.drop = on
        elif fault == "link_delay":
            d = _num(req, "delay_s", None, 0.0, 30.0)
            for lk in links:
                lk.faults.delay_s = d
        elif fault == "packet_loss":
            if "of" in req:  # the deterministic pattern
                of = int(_num(req, "of", None, 0.0, 1000.0))
                drop = int(_num(req, "drop", None, 0.0, float(of)))
                for lk in links:
                    lk.faults.loss_drop, lk.faults.loss_of = drop, of
                    lk._pattern_count.clear()
            else:
                pct = _num(req, "pct", None, 0.0, 100.0)
                for lk in links:
                    lk.faults.loss_pct = pct
        elif fault == "heartbeat_stop":
            for lk in links:
                lk.faults.heartbeats = not on
        elif fault == "health_stop":
            for lk in links:
                lk.faults.health = not on
        elif fault in ("position_stop", "position_freeze"):
            state = ("stopped" if fault == "position_stop" else "frozen") if on else "normal"
            for lk in links:
                lk.faults.position_stream = state
        elif fault == "estimate_jump":
            dn, de, dd = (_num(req, k, 0.0, -1000, 1000) for k in ("dn", "de", "dd"))
            q.jump_estimate(dn, de, dd, count_reset=_bool(req, "count_reset", True))
        elif fault == "estimate_invalid":
            q.set_estimate_valid(not on)
        elif fault == "estimate_freeze":
            q.freeze_estimate(on)
        elif fault == "wind":
            n, e, d = (_num(req, k, 0.0, -50, 50) for k in ("n", "e", "d"))
            gust = _num(req, "gust", 0.0, 0.0, 30.0)
            set_wind(q, (n, e, d), gust)
        elif fault == "battery_kill":
            q.kill_battery()
        elif fault == "motor_fail":
            m = _num(req, "motor", None, 0, 3)
            if not float(m).is_integer():
                raise RequestError(f"field 'motor' must be an integer 0..3, got {m!r}")
            q.fail_motor(int(m))
        elif fault == "clear":
            from daemon.sim.link import LinkFaults

            for lk in links:
                lk.faults = LinkFaults()
        ap.commander._event(ap.t_s, "fault_injected", fault=fault,
                            args={k: v for k, v in req.items() if k not in ("cmd", "fault")})
        return {"fault": fault}

    def _links(self, req: dict[str, Any]) -> list[Any]:
        which = req.get("link", "onboard")
        if which == "all":
            return list(self.ap.links.values())
        if which not in self.ap.links:
            raise RequestError(f"field 'link' must be one of {', '.join(self.ap.links)} or all, got {which!r}")
        return [self.ap.links[which]]


def set_wind(quad: Any, mean_ned: tuple[float, float, float], gust: float) -> None:
    """SimQuad.set_wind takes a physics.Wind; fall back to keyword arguments."""
    try:
        from daemon.sim.physics import Wind

        quad.set_wind(Wind(mean_ned=tuple(mean_ned), gust_m_s=gust))
    except (ImportError, TypeError):
        quad.set_wind(*mean_ned, gust_m_s=gust)


class ControlServer:
    """Non-blocking TCP server living in the runner's selector (same thread as the sim)."""

    def __init__(self, handler: ControlHandler, sel: selectors.BaseSelector, port: int,
                 host: str = "127.0.0.1") -> None:
        self.handler = handler
        self.sel = sel
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.sock.listen(8)
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self._bufs: dict[socket.socket, bytearray] = {}
        sel.register(self.sock, selectors.EVENT_READ, self._accept)

    def _accept(self, key: Any, events: int) -> None:
        try:
            conn, _ = self.sock.accept()
        except BlockingIOError:
            return
        conn.setblocking(False)
        self._bufs[conn] = bytearray()
        self.sel.register(conn, selectors.EVENT_READ, self._read)

    def _read(self, key: Any, events: int) -> None:
        conn: socket.socket = key.fileobj
        try:
            data = conn.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop(conn)
            return
        buf = self._bufs[conn]
        buf.extend(data)
        if len(buf) > 1 << 20:
            self._reply(conn, {"ok": False, "error": "request line longer than 1 MiB"})
            self._drop(conn)
            return
        while b"\n" in buf:
            line, _, rest = bytes(buf).partition(b"\n")
            buf[:] = rest
            if line.strip():
                self._reply(conn, self.handler.handle_line(line))

    def _reply(self, conn: socket.socket, obj: dict[str, Any]) -> None:
        data = (json.dumps(_plain(obj), allow_nan=False) + "\n").encode()
        conn.setblocking(True)  # replies are small; the client reads them right away
        conn.settimeout(2.0)
        try:
            conn.sendall(data)
        except OSError:
            self._drop(conn)
            return
        conn.setblocking(False)

    def _drop(self, conn: socket.socket) -> None:
        try:
            self.sel.unregister(conn)
        except (KeyError, ValueError):
            pass
        self._bufs.pop(conn, None)
        conn.close()

    def close(self) -> None:
        for conn in list(self._bufs):
            self._drop(conn)
        try:
            self.sel.unregister(self.sock)
        except (KeyError, ValueError):
            pass
        self.sock.close()


def _plain(v: Any) -> Any:
    """Strict JSON: NaN/inf -> null, numpy values -> numbers and lists."""
    if v is None or isinstance(v, (bool, str, int)):
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    tolist = getattr(v, "tolist", None)
    if callable(tolist):
        return _plain(tolist())
    try:
        return _plain(float(v))
    except (TypeError, ValueError):
        return str(v)
