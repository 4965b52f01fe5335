"""``offboardd ctl``: the command-line client of the daemon's control socket.

One request per connection: connect, send one JSON line, read one JSON line back. The
daemon validates everything (against its configured limits); the client only makes sure the
numbers it sends are finite and reads waypoint files itself, so a file never has to be
readable by the daemon's user.

Library use (tests, the demo): ``request(path, {"cmd": "status"})`` returns the reply dict
or raises ``DaemonUnreachable``.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import socket
import sys
import time
from collections.abc import Mapping
from typing import Any

import yaml

from daemon import exitcodes
from daemon.commands import decode_reply, encode_request
from daemon.config import ENGAGE_MODES, socket_path

help = "send a command to the running daemon (status, engage, takeoff, goto, ...)"
description = """Send one command to a running `offboardd run` over its control socket and print the reply.

Positions are local NED in metres (north, east, DOWN: 5 m up is d = -5), velocities m/s,
angles degrees on this command line. The daemon checks every command against its configured
limits and its state; a rejected command changes nothing.

socket: --socket PATH, else $OFFBOARDD_SOCKET, else --instance N (/run/offboardd-N/offboardd.sock,
the offboardd@N.service instance), else /run/offboardd/offboardd.sock.

examples:
  offboardd ctl status --watch
  offboardd ctl engage POSCTL
  offboardd ctl takeoff 3
  offboardd ctl goto 5 0 -3 --yaw 90
  offboardd ctl velocity 1 0 0 --for 2
  offboardd ctl waypoints square.yaml --speed 2
  offboardd ctl land

waypoint files (yaw in degrees, optional; positions NED metres):
  YAML: a list of [n, e, d] / [n, e, d, yaw] / {n:, e:, d:, yaw_deg:}, or a mapping with
        `points:` and optional `cruise_speed_m_s:` and `acceptance_radius_m:`
  CSV:  (*.csv) rows n,e,d[,yaw_deg]; a header row and lines starting with # are skipped

outcomes: takeoff, engage, land, goto, waypoints and release wait until the action has taken
effect (engaged; engaged and climbing; landed and disarmed; arrived; released to PX4's Hold) or
failed, showing one line of progress on a terminal, and print what happened:
  $ offboardd ctl takeoff 3
  ok takeoff: engaged and climbing (0.5 m up, target 3.0 m) [4.1 s]
  $ offboardd ctl takeoff 3          # too early: PX4's own words
  offboardd ctl: takeoff refused: engage AUTO: PX4 is not ready to arm: Navigation error: No valid position estimate
--timeout S bounds the wait (defaults: engage 20, takeoff 60, release 20, land 120, goto 120,
waypoints 600 s; the command goes on in the daemon after a timeout). --no-wait prints the
acceptance (`ok state=... id=N`) and returns at once. --json prints the result as one object.

ctl exit status: 0 done (or accepted, with --no-wait and for the other commands), 1 refused by
the daemon, failed, or no outcome within the timeout, 64 usage, 65 bad waypoint file,
69 daemon not reachable (not running, no permission, or no reply)."""

WAIT_S = {"engage": 20.0, "takeoff": 60.0, "release": 20.0, "land": 120.0, "goto": 120.0, "waypoints": 600.0}
POLL_S = 0.2
REPLY_TIMEOUT_S = 5.0

MAX_REPLY_BYTES = 64 << 20
_ARG_HELP = {
    "n": "north, m", "e": "east, m", "d": "down, m (negative = above the origin)",
    "vn": "north velocity, m/s", "ve": "east velocity, m/s", "vd": "down velocity, m/s (negative = climb)",
    "roll": "-1..1 (right positive)", "pitch": "-1..1 (nose down / forward positive)", "yaw": "-1..1 (clockwise positive)",
}
MAX_WAYPOINT_FILE_BYTES = 16 << 20


class DaemonUnreachable(Exception):
    """No daemon at the socket, no permission, or no (valid) reply in time."""


def request(path: str, req: Mapping[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
    """Send one request, return the decoded reply. Raises DaemonUnreachable."""
    line = encode_request(req)
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
            sock.settimeout(timeout_s)
            sock.connect(path)
            sock.sendall(line)
            data = b""
            while not data.endswith(b"\n"):
                chunk = sock.recv(65536)
                if not chunk:
                    break
                data += chunk
                if len(data) > MAX_REPLY_BYTES:
                    raise DaemonUnreachable(f"reply from {path} longer than {MAX_REPLY_BYTES} bytes")
    except socket.timeout:
        raise DaemonUnreachable(f"no reply from {path} within {timeout_s:g} s") from None
    except FileNotFoundError:
        raise DaemonUnreachable(f"no socket at {path} (is offboardd running?)") from None
    except ConnectionRefusedError:
        raise DaemonUnreachable(f"connection refused at {path} (offboardd not running?)") from None
    except PermissionError:
        raise DaemonUnreachable(f"permission denied on {path} (are you in the daemon's group?)") from None
    except OSError as exc:
        raise DaemonUnreachable(f"cannot talk to {path}: {exc.strerror or exc}") from None
    if not data:
        raise DaemonUnreachable(f"the daemon at {path} closed the connection without a reply")
    try:
        return decode_reply(data)
    except ValueError as exc:
        raise DaemonUnreachable(f"{path}: {exc}") from None


# --- arguments -------------------------------------------------------------------------------


def _finite(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return x


def _positive(text: str) -> float:
    x = _finite(text)
    if x <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0: {text!r}")
    return x


def _mode(text: str) -> str:
    if text.upper() not in ENGAGE_MODES:
        raise argparse.ArgumentTypeError(f"unknown mode {text!r}; one of {', '.join(ENGAGE_MODES)}")
    return text.upper()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--socket", metavar="PATH", help="control socket of the daemon")
    parser.add_argument("--instance", metavar="N", help="talk to offboardd@N (socket /run/offboardd-N/offboardd.sock)")
    parser.add_argument("--timeout", type=_positive, default=None, metavar="S",
                        help="reply timeout (default 5 s); for a command that waits, how long to wait for its outcome")
    sub = parser.add_subparsers(dest="ctl_command", metavar="COMMAND", required=True,
                                parser_class=type(parser))

    p = sub.add_parser("status", help="print the daemon's state (supervisor, mode, position, setpoint, loop figures)", description="print the daemon's state (supervisor, mode, position, setpoint, loop figures)")
    p.add_argument("--json", action="store_true", help="print the raw JSON state")
    p.add_argument("--watch", action="store_true", help="repeat until interrupted (Ctrl-C)")
    p.add_argument("--interval", type=_positive, default=1.0, metavar="S", help="--watch period (default 1 s)")

    p = sub.add_parser("engage", help="take control in MODE (the vehicle must be armed, position valid)", description="take control in MODE (the vehicle must be armed, position valid)")
    p.add_argument("mode", type=_mode, metavar="MODE", help=" | ".join(ENGAGE_MODES))

    p = sub.add_parser("takeoff", help="climb ALT metres above where the takeoff begins", description="climb ALT metres above where the takeoff begins")
    p.add_argument("alt", type=_finite, nargs="?", metavar="ALT", help="metres (default: the profile's MIS_TAKEOFF_ALT)")

    p = sub.add_parser("goto", help="fly to N E D (metres, local NED; d < 0 is up)", description="fly to N E D (metres, local NED; d < 0 is up)")
    for name in ("n", "e", "d"):
        p.add_argument(name, type=_finite, metavar=name.upper(), help=_ARG_HELP[name])
    p.add_argument("--yaw", type=_finite, metavar="DEG", help="heading at the target (default: keep heading)")

    p = sub.add_parser("velocity", help="fly velocity VN VE VD (m/s, NED) for a limited time", description="fly velocity VN VE VD (m/s, NED) for a limited time")
    for name in ("vn", "ve", "vd"):
        p.add_argument(name, type=_finite, metavar=name.upper(), help=_ARG_HELP[name])
    p.add_argument("--yaw-rate", type=_finite, metavar="DEG/S", help="yaw rate (default: hold heading)")
    p.add_argument("--for", dest="for_s", type=_positive, metavar="S",
                   help="time to live (default: the daemon's failsafe.setpoint_ttl_s); then it holds")

    sub.add_parser("hold", help="hold position (stay engaged)", description="hold position (stay engaged)")
    sub.add_parser("land", help="land where it is", description="land where it is")
    sub.add_parser("release", help="stop commanding and leave the vehicle in PX4's Hold", description="stop commanding and leave the vehicle in PX4's Hold")

    p = sub.add_parser("profile", help="switch to gain profile NAME (applied without a bump)", description="switch to gain profile NAME (applied without a bump)")
    p.add_argument("name", metavar="NAME", help="a built-in (px4_default, sim, sim_x500, sitl_sih_quadx, sitl_x500) or one from the config")

    p = sub.add_parser("sticks", help="virtual sticks for MANUAL/ALTCTL/POSCTL", description="virtual sticks for MANUAL/ALTCTL/POSCTL")
    for name in ("roll", "pitch", "yaw"):
        p.add_argument(name, type=_finite, metavar=name.upper(), help=_ARG_HELP[name])
    p.add_argument("throttle", type=_finite, metavar="THROTTLE", help="0..1 (0.5 = hold altitude)")

    p = sub.add_parser("waypoints", help="fly the points in FILE (YAML or CSV, see above)", description="fly the points in FILE (YAML or CSV, see above)")
    p.add_argument("file", metavar="FILE", help="waypoint file, read by this client (*.csv or YAML)")
    p.add_argument("--speed", type=_positive, metavar="M/S", help="cruise speed (overrides the file)")
    p.add_argument("--radius", type=_positive, metavar="M", help="acceptance radius (overrides the file)")

    p = sub.add_parser("follow", help="follow-target update: target position N E D and velocity VN VE VD", description="follow-target update: target position N E D and velocity VN VE VD")
    for name in ("n", "e", "d", "vn", "ve", "vd"):
        p.add_argument(name, type=_finite, metavar=name.upper(), help="target " + _ARG_HELP[name])
    p.add_argument("--offset", type=_finite, nargs=3, metavar=("N", "E", "D"), help="offset from the target, m")
    p.add_argument("--acc", type=_finite, nargs=3, metavar=("AN", "AE", "AD"), help="the target's acceleration, m/s^2 (fed forward)")
    _add_wait_options(sub)


# --- waypoint files --------------------------------------------------------------------------


class WaypointFileError(ValueError):
    pass


def _wp_number(path: str, where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise WaypointFileError(f"{path}: {where}: must be a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise WaypointFileError(f"{path}: {where}: must be finite, got {v!r}")
    return x


def _wp_point(path: str, where: str, p: Any) -> list[Any]:
    """One point -> [n, e, d, yaw_rad | None]."""
    if isinstance(p, Mapping):
        unknown = set(p) - {"n", "e", "d", "yaw_deg"}
        if unknown:
            raise WaypointFileError(f"{path}: {where}: unknown key(s) {', '.join(sorted(map(str, unknown)))} "
                                    "(expected n, e, d, yaw_deg)")
        missing = [k for k in ("n", "e", "d") if k not in p]
        if missing:
            raise WaypointFileError(f"{path}: {where}: missing {', '.join(missing)}")
        vals = [p["n"], p["e"], p["d"]] + ([p["yaw_deg"]] if p.get("yaw_deg") is not None else [])
    elif isinstance(p, (list, tuple)) and len(p) in (3, 4):
        vals = [v for i, v in enumerate(p) if not (i == 3 and v is None)]
    else:
        raise WaypointFileError(f"{path}: {where}: a point is [n, e, d], [n, e, d, yaw_deg] or {{n:, e:, d:, yaw_deg:}}")
    nums = [_wp_number(path, f"{where}[{i}]", v) for i, v in enumerate(vals)]
    yaw = math.radians(nums[3]) if len(nums) == 4 else None
    return nums[:3] + [yaw]


def read_waypoints(path: str) -> dict[str, Any]:
    """A waypoint file -> the ``waypoints`` request arguments (points with yaw in radians)."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_WAYPOINT_FILE_BYTES + 1)
    except OSError as exc:
        raise WaypointFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if len(raw) > MAX_WAYPOINT_FILE_BYTES:
        raise WaypointFileError(f"{path}: larger than {MAX_WAYPOINT_FILE_BYTES} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise WaypointFileError(f"{path}: not UTF-8 text") from None
    out: dict[str, Any] = {}
    if path.lower().endswith(".csv"):
        points = []
        for lineno, row in enumerate(csv.reader(io.StringIO(text)), start=1):
            cells = [c.strip() for c in row]
            if not cells or not any(cells) or cells[0].startswith("#"):
                continue
            if lineno == 1 and cells[0].lower() in ("n", "north"):
                continue  # header
            if len(cells) == 4 and cells[3] == "":
                cells = cells[:3]
            if len(cells) not in (3, 4):
                raise WaypointFileError(f"{path}: line {lineno}: expected n,e,d[,yaw_deg], got {len(cells)} columns")
            try:
                vals = [float(c) for c in cells]
            except ValueError:
                raise WaypointFileError(f"{path}: line {lineno}: not a number in {row!r}") from None
            points.append(_wp_point(path, f"line {lineno}", vals))
    else:
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f"line {mark.line + 1}: " if mark else ""
            raise WaypointFileError(f"{path}: {where}invalid YAML: {getattr(exc, 'problem', None) or exc}") from None
        except RecursionError:
            raise WaypointFileError(f"{path}: nested too deeply") from None
        if isinstance(data, Mapping):
            unknown = set(data) - {"points", "cruise_speed_m_s", "acceptance_radius_m"}
            if unknown:
                raise WaypointFileError(f"{path}: unknown key(s) {', '.join(sorted(map(str, unknown)))} "
                                        "(expected points, cruise_speed_m_s, acceptance_radius_m)")
            for key in ("cruise_speed_m_s", "acceptance_radius_m"):
                if data.get(key) is not None:
                    out[key] = _wp_number(path, key, data[key])
            data = data.get("points")
        if not isinstance(data, list):
            raise WaypointFileError(f"{path}: expected a list of points (or a mapping with points:)")
        points = [_wp_point(path, f"point {i + 1}", p) for i, p in enumerate(data)]
    if not points:
        raise WaypointFileError(f"{path}: no points")
    out["points"] = points
    return out


# --- main ------------------------------------------------------------------------------------


def resolve_socket(args: argparse.Namespace, env: Mapping[str, str] | None = None) -> str:
    env = os.environ if env is None else env
    if args.socket:
        return args.socket
    if env.get("OFFBOARDD_SOCKET"):
        return env["OFFBOARDD_SOCKET"]
    if args.instance:
        return f"/run/offboardd-{args.instance}/offboardd.sock"
    return socket_path(None, env={})  # the client's own $RUNTIME_DIRECTORY is not the daemon's


def build_request(args: argparse.Namespace) -> dict[str, Any]:
    c = args.ctl_command
    if c == "status":
        return {"cmd": "status"}
    if c == "engage":
        return {"cmd": "engage", "mode": args.mode}
    if c == "takeoff":
        return {"cmd": "takeoff"} | ({"alt_m": args.alt} if args.alt is not None else {})
    if c == "goto":
        req = {"cmd": "goto", "n": args.n, "e": args.e, "d": args.d}
        if args.yaw is not None:
            req["yaw_rad"] = math.radians(args.yaw)
        return req
    if c == "velocity":
        req = {"cmd": "velocity", "vn": args.vn, "ve": args.ve, "vd": args.vd}
        if args.yaw_rate is not None:
            req["yaw_rate_rad_s"] = math.radians(args.yaw_rate)
        if args.for_s is not None:
            req["ttl_s"] = args.for_s
        return req
    if c in ("hold", "land", "release"):
        return {"cmd": c}
    if c == "profile":
        return {"cmd": "profile", "name": args.name}
    if c == "sticks":
        return {"cmd": "sticks", "roll": args.roll, "pitch": args.pitch, "yaw": args.yaw, "throttle": args.throttle}
    if c == "waypoints":
        req = {"cmd": "waypoints"} | read_waypoints(args.file)
        if args.speed is not None:
            req["cruise_speed_m_s"] = args.speed
        if args.radius is not None:
            req["acceptance_radius_m"] = args.radius
        return req
    if c == "follow":
        req = {"cmd": "follow", "n": args.n, "e": args.e, "d": args.d, "vn": args.vn, "ve": args.ve, "vd": args.vd}
        if args.offset is not None:
            req["offset"] = list(args.offset)
        if args.acc is not None:
            req.update(an=args.acc[0], ae=args.acc[1], ad=args.acc[2])
        return req
    raise AssertionError(c)


def _add_wait_options(sub: Any) -> None:
    """--json on every command, and --no-wait / --timeout on those that wait for their outcome."""
    for name, p in sub.choices.items():
        if name == "status":
            continue
        p.add_argument("--json", action="store_true", help="print the result as one JSON object")
        if name in WAIT_S:
            p.add_argument("--no-wait", action="store_true", help="return once accepted (do not wait for the outcome)")
            p.add_argument("--timeout", dest="wait_timeout", type=_positive, default=None, metavar="S",
                           help=f"wait at most S seconds for the outcome (default {WAIT_S[name]:g})")


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3f}"
    if isinstance(v, list) and all(isinstance(x, (int, float)) or x is None for x in v):
        return "[" + ", ".join("-" if x is None else _fmt(x) for x in v) + "]"
    if v is None:
        return "-"
    return str(v)


def _flatten(d: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in d.items():
        if isinstance(v, Mapping) and v:
            out.extend(_flatten(v, f"{prefix}{k}."))
        else:
            out.append((f"{prefix}{k}", v))
    return out


def format_state(state: Any) -> str:
    """A state dict as aligned ``key  value`` lines (nested keys dotted)."""
    if not isinstance(state, Mapping):
        return _fmt(state)
    rows = _flatten(state)
    width = max((len(k) for k, _ in rows), default=0)
    return "\n".join(f"{k:<{width}}  {_fmt(v)}" for k, v in rows)


def _short(state: Any) -> str:
    if not isinstance(state, Mapping):
        return ""
    keys = ("state", "supervisor", "mode", "flight_mode", "armed", "profile")
    parts = [f"{k}={_fmt(state[k])}" for k in keys if k in state and not isinstance(state[k], Mapping)]
    return " ".join(parts)


def _watch(path: str, args: argparse.Namespace) -> int:
    clear = sys.stdout.isatty() and not args.json
    first = True
    try:
        while True:
            try:
                rep = request(path, {"cmd": "status"}, args.timeout or REPLY_TIMEOUT_S)
            except DaemonUnreachable as exc:
                if first:
                    print(f"offboardd ctl: {exc}", file=sys.stderr)
                    return exitcodes.UNAVAILABLE
                # keep watching through a restart: say so and try again
                print(f"offboardd ctl: {exc}", file=sys.stderr, flush=True)
                time.sleep(args.interval)
                continue
            first = False
            if args.json:
                print(json.dumps(rep.get("state") if rep["ok"] else rep), flush=True)
            else:
                if clear:
                    sys.stdout.write("\x1b[H\x1b[2J")
                print(time.strftime("%H:%M:%S"), path)
                print(format_state(rep["state"]) if rep["ok"] else f"error: {rep['error']}", flush=True)
                if not clear:
                    print(flush=True)
            time.sleep(args.interval)
    except KeyboardInterrupt:
        return exitcodes.OK


class _Conn:
    """One connection kept open for polling (one JSON line out, one back, as often as needed)."""

    def __init__(self, path: str, timeout_s: float) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout_s)
        self.buf = b""
        try:
            self.sock.connect(path)
        except OSError as exc:
            self.sock.close()
            raise DaemonUnreachable(f"cannot talk to {path}: {exc.strerror or exc}") from None

    def ask(self, req: Mapping[str, Any]) -> dict[str, Any]:
        try:
            self.sock.sendall(encode_request(req))
            while b"\n" not in self.buf:
                chunk = self.sock.recv(65536)
                if not chunk:
                    raise DaemonUnreachable(f"the daemon at {self.path} closed the connection")
                self.buf += chunk
                if len(self.buf) > MAX_REPLY_BYTES:
                    raise DaemonUnreachable(f"reply from {self.path} longer than {MAX_REPLY_BYTES} bytes")
        except socket.timeout:
            raise DaemonUnreachable(f"no reply from {self.path}") from None
        except OSError as exc:
            raise DaemonUnreachable(f"cannot talk to {self.path}: {exc.strerror or exc}") from None
        line, _, self.buf = self.buf.partition(b"\n")
        try:
            return decode_reply(line)
        except ValueError as exc:
            raise DaemonUnreachable(f"{self.path}: {exc}") from None

    def close(self) -> None:
        self.sock.close()


def _print_result(args: argparse.Namespace, res: dict[str, Any]) -> int:
    """The final word on a command: one line (or one JSON object); the exit status."""
    ok = res["outcome"] in ("succeeded", "accepted")
    if getattr(args, "json", False):
        print(json.dumps(res))
    elif ok:
        print(f"ok {res['cmd']}: {res['reason']} [{res['elapsed_s']:.1f} s]")
    elif res["outcome"] == "timeout":
        print(f"offboardd ctl: {res['cmd']}: {res['reason']}", file=sys.stderr)
    else:
        print(f"offboardd ctl: {res['cmd']} {res['outcome']}: {res['reason']}"
              + (f" [{res['elapsed_s']:.1f} s]" if res.get("elapsed_s") else ""), file=sys.stderr)
    return exitcodes.OK if ok else exitcodes.FAILURE


def wait_outcome(path: str, cmd: str, cid: int, timeout_s: float, progress: bool) -> dict[str, Any]:
    """Poll the daemon for command ``cid`` until it succeeded or failed or ``timeout_s`` passed.
    Returns {cmd, id, outcome, reason, progress, elapsed_s}; raises DaemonUnreachable."""
    t0 = time.monotonic()
    conn = _Conn(path, REPLY_TIMEOUT_S)
    last: dict[str, Any] = {"progress": "accepted", "elapsed_s": 0.0}
    shown = False
    try:
        while True:
            rep = conn.ask({"cmd": "outcome", "id": cid})
            if not rep["ok"]:
                raise DaemonUnreachable(f"the daemon lost track of command {cid}: {rep['error']}")
            last = rep["state"]
            if last["outcome"] != "pending":
                return {"cmd": cmd, "id": cid, **{k: last.get(k) for k in ("outcome", "reason", "progress", "elapsed_s")}}
            waited = time.monotonic() - t0
            if progress:
                sys.stdout.write(f"\r\x1b[K{cmd} #{cid}: {last['progress']} ({last['elapsed_s']:.1f} s)")
                sys.stdout.flush()
                shown = True
            if waited >= timeout_s:
                return {"cmd": cmd, "id": cid, "outcome": "timeout", "progress": last.get("progress"), "elapsed_s": last.get("elapsed_s"),
                        "reason": f"no outcome within {timeout_s:g} s (last: {last.get('progress')}); the daemon goes on with it: "
                                  f"see `offboardd ctl status`"}
            time.sleep(min(POLL_S, max(0.0, timeout_s - waited)))
    finally:
        conn.close()
        if shown:
            sys.stdout.write("\r\x1b[K")
            sys.stdout.flush()


def main(args: argparse.Namespace) -> int:
    path = resolve_socket(args)
    if args.ctl_command == "status" and args.watch:
        return _watch(path, args)
    try:
        req = build_request(args)
    except WaypointFileError as exc:
        print(f"offboardd ctl: {exc}", file=sys.stderr)
        return exitcodes.DATAERR
    reply_timeout = args.timeout or REPLY_TIMEOUT_S
    try:
        rep = request(path, req, min(reply_timeout, REPLY_TIMEOUT_S) if args.ctl_command in WAIT_S else reply_timeout)
    except DaemonUnreachable as exc:
        print(f"offboardd ctl: {exc}", file=sys.stderr)
        return exitcodes.UNAVAILABLE
    as_json = getattr(args, "json", False)
    c = args.ctl_command
    if not rep["ok"]:
        if as_json and c != "status":
            print(json.dumps({"ok": False, "cmd": c, "outcome": "refused", "reason": rep["error"]}))
        else:
            print(f"offboardd ctl: {c} refused: {rep['error']}" if c in WAIT_S else f"offboardd ctl: rejected: {rep['error']}", file=sys.stderr)
        return exitcodes.FAILURE
    state = rep.get("state")
    if c == "status":
        if args.json:
            print(json.dumps(state, indent=2))
        else:
            print(format_state(state))
        return exitcodes.OK
    command = state.get("command") if isinstance(state, Mapping) else None
    if c not in WAIT_S or args.no_wait:
        if as_json:
            print(json.dumps({"ok": True, "cmd": c, "outcome": "accepted", "id": command.get("id") if command else None, "state": state}))
        else:
            print(("ok " + _short(state) + (f" id={command['id']}" if command else "")).rstrip())
        return exitcodes.OK
    if not isinstance(command, Mapping) or not isinstance(command.get("id"), int):
        print(f"offboardd ctl: {c}: accepted, but this daemon does not report outcomes (use --no-wait)", file=sys.stderr)
        return exitcodes.FAILURE
    timeout = args.wait_timeout or args.timeout or WAIT_S[c]
    try:
        res = wait_outcome(path, c, command["id"], timeout, progress=sys.stdout.isatty() and not as_json)
    except DaemonUnreachable as exc:
        print(f"offboardd ctl: {c}: accepted (id {command['id']}), then: {exc}", file=sys.stderr)
        return exitcodes.UNAVAILABLE
    except KeyboardInterrupt:
        print(f"offboardd ctl: {c}: stopped waiting; the daemon goes on with it (id {command['id']})", file=sys.stderr)
        return 130
    return _print_result(args, {"ok": res["outcome"] == "succeeded", **res})
