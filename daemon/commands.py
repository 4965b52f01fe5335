"""The control socket's protocol: one JSON object per line, parsed into a Command or rejected.

Request: ``{"cmd": "<name>", ...arguments}``. Reply: ``{"ok": true, "state": {...}}`` or
``{"ok": false, "error": "<what is wrong, naming the field>"}``.

``parse_request`` is the only door: it never raises anything but ``RequestError``, and a
request it rejects produces no Command, so a bad request cannot change anything. It checks
what can be checked without the vehicle: JSON syntax, the command name, argument names and
types, finiteness and the configured ``limits``. What needs the vehicle's state ("not
allowed while disarmed") is the daemon's job.

Units on the wire are SI (m, m/s, s, rad) with ``*_deg`` alternatives for angles, because a
person typing a request by hand thinks in degrees: ``yaw_rad`` or ``yaw_deg``,
``yaw_rate_rad_s`` or ``yaw_rate_deg_s``. Commands carry radians only.

Arguments, per command (``?`` = optional):
  status
  engage      mode: MANUAL | ALTCTL | POSCTL | OFFBOARD | AUTO (any case)
  takeoff     alt_m?                        (default: the profile's MIS_TAKEOFF_ALT)
  goto        n, e, d, yaw_rad? | yaw_deg?  (yaw absent / null = keep heading)
  velocity    vn, ve, vd, yaw_rate_rad_s? | yaw_rate_deg_s?, ttl_s?
  hold, land, release
  profile     name
  sticks      roll, pitch, yaw in [-1, 1], throttle in [0, 1]
  waypoints   points: [[n, e, d] or [n, e, d, yaw_rad|null], ...], cruise_speed_m_s?, acceptance_radius_m?
  follow      n, e, d, vn, ve, vd, offset?: [n, e, d], an?, ae?, ad? (all three or none)
  outcome     id                            (what became of an accepted command, see below)

Outcomes: an accepted takeoff, engage, land, goto, waypoints or release comes back with
``state["command"] = {"id": N, "cmd": ..., "outcome": "pending"}``. ``{"cmd": "outcome", "id": N}``
answers ``{"ok": true, "state": {"id", "cmd", "outcome": pending|succeeded|failed, "reason",
"progress", "elapsed_s"}}``: the daemon judges each command until it has taken effect or failed.
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import json
import math
import re
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from typing import Any, Union

from daemon.config import ENGAGE_MODES, GeofenceConfig, LimitsConfig

MAX_LINE_BYTES = 1 << 20  # used when no limits are given
_PROFILE_NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,63}")  # whole name: fullmatch
_DEG = math.pi / 180.0


class RequestError(ValueError):
    """A request that is rejected; ``str(err)`` names what is wrong (goes back as ``error``)."""


# --- Commands --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Status:
    pass


@dataclass(frozen=True)
class Engage:
    mode: str  # one of ENGAGE_MODES, upper case


@dataclass(frozen=True)
class Takeoff:
    alt_m: float | None = None  # above where the takeoff begins; None -> profile's MIS_TAKEOFF_ALT


@dataclass(frozen=True)
class Goto:
    n: float
    e: float
    d: float
    yaw_rad: float | None = None  # None = keep heading


@dataclass(frozen=True)
class Velocity:
    vn: float
    ve: float
    vd: float
    yaw_rate_rad_s: float | None = None  # None = hold heading
    ttl_s: float | None = None  # None -> failsafe.setpoint_ttl_s


@dataclass(frozen=True)
class Hold:
    pass


@dataclass(frozen=True)
class Land:
    pass


@dataclass(frozen=True)
class Release:
    pass


@dataclass(frozen=True)
class Profile:
    name: str


@dataclass(frozen=True)
class SticksCmd:
    roll: float
    pitch: float
    yaw: float
    throttle: float


@dataclass(frozen=True)
class WaypointsCmd:
    points: tuple[tuple[float, float, float, float], ...]  # (n, e, d, yaw_rad); yaw NaN = keep heading
    cruise_speed_m_s: float | None = None  # None -> profile's MPC_XY_CRUISE
    acceptance_radius_m: float | None = None  # None -> profile's NAV_ACC_RAD


@dataclass(frozen=True)
class FollowCmd:
    n: float
    e: float
    d: float
    vn: float
    ve: float
    vd: float
    offset_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    acc_ned: tuple[float, float, float] | None = None  # the target's acceleration, fed forward


@dataclass(frozen=True)
class OutcomeQuery:
    id: int  # as returned in state["command"]["id"] when the command was accepted


Command = Union[Status, OutcomeQuery, Engage, Takeoff, Goto, Velocity, Hold, Land, Release, Profile, SticksCmd, WaypointsCmd, FollowCmd]

# name on the wire -> (class, allowed argument names)
COMMANDS: dict[str, tuple[type, tuple[str, ...]]] = {
    "status": (Status, ()),
    "engage": (Engage, ("mode",)),
    "takeoff": (Takeoff, ("alt_m",)),
    "goto": (Goto, ("n", "e", "d", "yaw_rad", "yaw_deg")),
    "velocity": (Velocity, ("vn", "ve", "vd", "yaw_rate_rad_s", "yaw_rate_deg_s", "ttl_s")),
    "hold": (Hold, ()),
    "land": (Land, ()),
    "release": (Release, ()),
    "profile": (Profile, ("name",)),
    "sticks": (SticksCmd, ("roll", "pitch", "yaw", "throttle")),
    "waypoints": (WaypointsCmd, ("points", "cruise_speed_m_s", "acceptance_radius_m")),
    "follow": (FollowCmd, ("n", "e", "d", "vn", "ve", "vd", "offset", "an", "ae", "ad")),
    "outcome": (OutcomeQuery, ("id",)),
}
_NAME_OF = {cls: name for name, (cls, _) in COMMANDS.items()}


# --- Parsing ---------------------------------------------------------------------------------


class _NonFinite:
    """A NaN / Infinity / -Infinity literal, kept during decoding so the error can name where it
    is (json's parse_constant does not know); never survives parse_request."""

    __slots__ = ("text",)

    def __init__(self, text: str) -> None:
        self.text = text


def _where_non_finite(req: Any) -> tuple[str, str] | None:
    """(path, literal) of the first non-finite literal in the decoded request, breadth first
    (iterative: the nesting can be as deep as the decoder allowed)."""
    todo: list[tuple[str, Any]] = [("", req)]
    while todo:
        path, v = todo.pop(0)
        if isinstance(v, _NonFinite):
            return path, v.text
        if isinstance(v, dict):
            todo += [((f"{path}.{k[:64]}" if path else k[:64]), x) for k, x in v.items()]
        elif isinstance(v, list):
            todo += [(f"{path}[{i}]", x) for i, x in enumerate(v)]
    return None


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:  # {"cmd": "goto", "cmd": "land"}: which one was meant? refuse to guess
            raise RequestError(f"duplicate field {key[:64]!r}")
        out[key] = value
    return out


def _hint(word: str, known: Collection[str]) -> str:
    m = difflib.get_close_matches(word.lower(), list(known), n=1, cutoff=0.6)
    return f" (did you mean {m[0]!r}?)" if m else ""


def parse_request(
    line: bytes | str,
    limits: LimitsConfig | None = None,
    *,
    profiles: Collection[str] | None = None,
    geofence: GeofenceConfig | None = None,
) -> Command:
    """One request line -> Command. Raises RequestError (only) naming what is wrong.

    ``limits`` bounds the arguments (None -> the defaults); ``profiles``, when given, is the set
    of known profile names; ``geofence``, when given and enabled, must contain every position
    target.
    """
    limits = limits or LimitsConfig()
    max_bytes = limits.max_request_bytes
    if isinstance(line, (bytearray, memoryview)):
        line = bytes(line)
    if not isinstance(line, (bytes, str)):
        raise RequestError(f"request must be text, got {type(line).__name__}")
    if len(line) > max_bytes:
        raise RequestError(f"request longer than {max_bytes} bytes")
    if isinstance(line, bytes):
        try:
            line = line.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise RequestError(f"request is not UTF-8 (byte {exc.start})") from None
    if len(line.encode("utf-8", "surrogatepass")) > max_bytes:
        raise RequestError(f"request longer than {max_bytes} bytes")
    line = line.strip()
    if not line:
        raise RequestError("empty request; send a JSON object such as {\"cmd\": \"status\"}")
    non_finite: list[_NonFinite] = []

    def constant(text: str) -> _NonFinite:
        non_finite.append(_NonFinite(text))
        return non_finite[-1]

    try:
        req = json.loads(line, parse_constant=constant, object_pairs_hook=_no_duplicates)
    except RequestError:
        raise
    except json.JSONDecodeError as exc:
        raise RequestError(f"malformed JSON at column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise RequestError("malformed JSON: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer with more digits than Python converts
        raise RequestError(f"malformed JSON: {exc}") from None
    if non_finite:  # rejected wherever it is, naming the field (the request's one fault)
        path, text = _where_non_finite(req) or ("", non_finite[0].text)
        cmd = req.get("cmd") if isinstance(req, dict) else None
        prefix = f"{cmd}: " if isinstance(cmd, str) and cmd in COMMANDS else ""
        raise RequestError(f"{prefix}{path or 'request'}: non-finite number {text} is not allowed")
    if not isinstance(req, dict):
        raise RequestError(f"request must be a JSON object, got {_jtype(req)}")
    if "cmd" not in req:
        raise RequestError("missing field 'cmd'")
    name = req["cmd"]
    if not isinstance(name, str):
        raise RequestError(f"field 'cmd' must be a string, got {_jtype(name)}")
    if name not in COMMANDS:
        raise RequestError(f"unknown command {name[:64]!r}{_hint(name, COMMANDS)}; "
                           f"known: {', '.join(COMMANDS)}")
    cls, allowed = COMMANDS[name]
    args = {k: v for k, v in req.items() if k != "cmd"}
    for key in args:
        if key not in allowed:
            expected = ", ".join(allowed) if allowed else "no arguments"
            raise RequestError(f"{name}: unknown field {key[:64]!r}{_hint(key, allowed)} (expected: {expected})")
    return _PARSERS[name](_Args(name, args), limits, profiles, geofence)


def _jtype(v: Any) -> str:
    if v is None:
        return "null"
    return {bool: "a boolean", int: "a number", float: "a number", str: "a string",
            list: "an array", dict: "an object"}.get(type(v), type(v).__name__)


class _Args:
    """Typed access to one request's arguments; every error names the command and the field."""

    def __init__(self, cmd: str, args: dict[str, Any]):
        self.cmd = cmd
        self.args = args

    def err(self, field: str, reason: str) -> RequestError:
        return RequestError(f"{self.cmd}: {field}: {reason}")

    def number(self, field: str, *, required: bool = True) -> float | None:
        """Argument ``field`` as a finite float (None when absent / null and not required)."""
        if field not in self.args or self.args[field] is None:
            if required:
                raise RequestError(f"{self.cmd}: missing field {field!r}")
            return None
        return self.value(field, self.args[field])

    def value(self, where: str, value: Any) -> float:
        """``value`` (found at ``where``) as a finite float."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.err(where, f"must be a number, got {_jtype(value)}")
        try:
            x = float(value)
        except OverflowError:
            raise self.err(where, "number too large") from None
        if not math.isfinite(x):
            raise self.err(where, f"must be finite, got {x}")
        return x

    def one_of(self, a: str, b: str, scale_b: float) -> float | None:
        """An angle given as ``a`` (radians) or ``b`` (degrees), not both."""
        has_a = self.args.get(a) is not None
        has_b = self.args.get(b) is not None
        if has_a and has_b:
            raise RequestError(f"{self.cmd}: give {a} or {b}, not both")
        if has_b:
            return self.number(b) * scale_b  # type: ignore[operator]
        return self.number(a, required=False)


def _in_range(a: _Args, field: str, x: float, lo: float, hi: float, what: str) -> None:
    if not lo <= x <= hi:
        raise a.err(field, f"{x:g} is out of the configured limits [{lo:g}, {hi:g}] {what}")


def _check_position(a: _Args, n: float, e: float, d: float, limits: LimitsConfig,
                    geofence: GeofenceConfig | None, where: str = "") -> None:
    p = f"{where}." if where else ""
    dist = math.hypot(n, e)
    if dist > limits.max_distance_m:
        raise a.err(f"{p}n/e", f"target {dist:.1f} m from the origin exceeds limits.max_distance_m "
                    f"{limits.max_distance_m:g} m")
    alt = 0.0 - d  # (not -d: no "-0 m" in messages)
    if not limits.min_altitude_m <= alt <= limits.max_altitude_m:
        raise a.err(f"{p}d", f"altitude {alt:g} m (d = {d:g}) is outside limits "
                    f"[{limits.min_altitude_m:g}, {limits.max_altitude_m:g}] m")
    if geofence is not None and geofence.enabled:
        for axis, x, (lo, hi) in (("n", n, geofence.north_m), ("e", e, geofence.east_m), ("d", d, geofence.down_m)):
            if not lo <= x <= hi:
                raise a.err(f"{p}{axis}", f"{x:g} m is outside the geofence [{lo:g}, {hi:g}] m")


def _p_none(cls: type) -> Any:
    return lambda a, limits, profiles, geofence: cls()


def _p_engage(a: _Args, limits: LimitsConfig, profiles: Any, geofence: Any) -> Engage:
    mode = a.args.get("mode")
    if mode is None:
        raise RequestError("engage: missing field 'mode'")
    if not isinstance(mode, str):
        raise a.err("mode", f"must be a string, got {_jtype(mode)}")
    if mode.upper() not in ENGAGE_MODES:
        raise a.err("mode", f"unknown mode {mode[:32]!r}; one of {', '.join(ENGAGE_MODES)}")
    return Engage(mode.upper())


def _p_takeoff(a: _Args, limits: LimitsConfig, profiles: Any, geofence: Any) -> Takeoff:
    alt = a.number("alt_m", required=False)
    if alt is not None:
        _in_range(a, "alt_m", alt, limits.min_takeoff_alt_m, limits.max_takeoff_alt_m, "m")
    return Takeoff(alt)


def _p_goto(a: _Args, limits: LimitsConfig, profiles: Any, geofence: Any) -> Goto:
    n, e, d = (a.number(k) for k in ("n", "e", "d"))
    yaw = a.one_of("yaw_rad", "yaw_deg", _DEG)
    _check_position(a, n, e, d, limits, geofence)  # type: ignore[arg-type]
    if yaw is not None:
        yaw = math.remainder(yaw, 2 * math.pi)
    return Goto(n, e, d, yaw)  # type: ignore[arg-type]


def _p_velocity(a: _Args, limits: LimitsConfig, profiles: Any, geofence: Any) -> Velocity:
    vn, ve, vd = (a.number(k) for k in ("vn", "ve", "vd"))
    yaw_rate = a.one_of("yaw_rate_rad_s", "yaw_rate_deg_s", _DEG)
    ttl = a.number("ttl_s", required=False)
    speed = math.hypot(vn, ve)  # type: ignore[arg-type]
    if speed > limits.max_speed_m_s:
        raise a.err("vn/ve", f"horizontal speed {speed:.2f} m/s exceeds limits.max_speed_m_s {limits.max_speed_m_s:g}")
    vmax = limits.max_vertical_speed_m_s
    _in_range(a, "vd", vd, -vmax, vmax, "m/s")  # type: ignore[arg-type]
    if yaw_rate is not None:
        rmax = limits.max_yaw_rate_deg_s * _DEG
        if abs(yaw_rate) > rmax:
            raise a.err("yaw_rate", f"{yaw_rate / _DEG:g} deg/s exceeds limits.max_yaw_rate_deg_s "
                        f"{limits.max_yaw_rate_deg_s:g}")
    if ttl is not None and not 0.0 < ttl <= limits.max_ttl_s:
        raise a.err("ttl_s", f"{ttl:g} s must be in (0, {limits.max_ttl_s:g}] s (limits.max_ttl_s)")
    return Velocity(vn, ve, vd, yaw_rate, ttl)  # type: ignore[arg-type]


def _p_profile(a: _Args, limits: LimitsConfig, profiles: Collection[str] | None, geofence: Any) -> Profile:
    name = a.args.get("name")
    if name is None:
        raise RequestError("profile: missing field 'name'")
    if not isinstance(name, str):
        raise a.err("name", f"must be a string, got {_jtype(name)}")
    if not _PROFILE_NAME_RE.fullmatch(name):  # (match's $ would let a trailing newline through)
        raise a.err("name", "a profile name is letters, digits, _ and - (starting with a letter, at most 64)")
    if profiles is not None and name not in profiles:
        raise a.err("name", f"unknown profile {name!r}{_hint(name, profiles)}; known: {', '.join(sorted(profiles))}")
    return Profile(name)


def _p_sticks(a: _Args, limits: LimitsConfig, profiles: Any, geofence: Any) -> SticksCmd:
    vals = {}
    for k in ("roll", "pitch", "yaw", "throttle"):
        x = a.number(k)
        lo = 0.0 if k == "throttle" else -1.0
        if not lo <= x <= 1.0:  # type: ignore[operator]
            raise a.err(k, f"{x:g} is out of [{lo:g}, 1]")
        vals[k] = x
    return SticksCmd(**vals)


def _p_waypoints(a: _Args, limits: LimitsConfig, profiles: Any, geofence: Any) -> WaypointsCmd:
    pts = a.args.get("points")
    if pts is None:
        raise RequestError("waypoints: missing field 'points'")
    if not isinstance(pts, list):
        raise a.err("points", f"must be an array of [n, e, d] or [n, e, d, yaw_rad], got {_jtype(pts)}")
    if not pts:
        raise a.err("points", "must not be empty")
    if len(pts) > limits.max_waypoints:
        raise a.err("points", f"{len(pts)} points exceed limits.max_waypoints {limits.max_waypoints}")
    out = []
    for i, p in enumerate(pts):
        where = f"points[{i}]"
        if not isinstance(p, list) or len(p) not in (3, 4):
            raise a.err(where, f"must be [n, e, d] or [n, e, d, yaw_rad], got {_jtype(p)}"
                        + (f" of {len(p)}" if isinstance(p, list) else ""))
        n, e, d = (a.value(f"{where}[{j}]", p[j]) for j in range(3))
        yaw = math.nan
        if len(p) == 4 and p[3] is not None:
            yaw = math.remainder(a.value(f"{where}[3]", p[3]), 2 * math.pi)
        _check_position(a, n, e, d, limits, geofence, where)  # type: ignore[arg-type]
        out.append((n, e, d, yaw))
    cruise = a.number("cruise_speed_m_s", required=False)
    if cruise is not None and not 0.0 < cruise <= limits.max_speed_m_s:
        raise a.err("cruise_speed_m_s", f"{cruise:g} m/s must be in (0, {limits.max_speed_m_s:g}] (limits.max_speed_m_s)")
    radius = a.number("acceptance_radius_m", required=False)
    if radius is not None:
        _in_range(a, "acceptance_radius_m", radius, limits.min_acceptance_radius_m, limits.max_acceptance_radius_m, "m")
    return WaypointsCmd(tuple(out), cruise, radius)  # type: ignore[arg-type]


def _p_follow(a: _Args, limits: LimitsConfig, profiles: Any, geofence: Any) -> FollowCmd:
    n, e, d, vn, ve, vd = (a.number(k) for k in ("n", "e", "d", "vn", "ve", "vd"))
    off = a.args.get("offset")
    offset = (0.0, 0.0, 0.0)
    if off is not None:
        if not isinstance(off, list) or len(off) != 3:
            raise a.err("offset", "must be [n, e, d]")
        offset = tuple(a.value(f"offset[{j}]", v) for j, v in enumerate(off))  # type: ignore[assignment]
        if math.hypot(*offset) > limits.max_distance_m:
            raise a.err("offset", f"longer than limits.max_distance_m {limits.max_distance_m:g} m")
    # the vehicle flies to target + offset: that is what must be inside the limits
    _check_position(a, n + offset[0], e + offset[1], d + offset[2], limits, geofence)  # type: ignore[operator]
    speed = math.hypot(vn, ve)  # type: ignore[arg-type]
    if speed > limits.max_speed_m_s:
        raise a.err("vn/ve", f"target speed {speed:.2f} m/s exceeds limits.max_speed_m_s {limits.max_speed_m_s:g}")
    vmax = limits.max_vertical_speed_m_s
    _in_range(a, "vd", vd, -vmax, vmax, "m/s")  # type: ignore[arg-type]
    acc = None
    given = [k for k in ("an", "ae", "ad") if a.args.get(k) is not None]  # null = absent, as everywhere
    if given:
        if len(given) != 3:
            raise a.err("an/ae/ad", "give all three acceleration components or none")
        acc = tuple(a.number(k) for k in ("an", "ae", "ad"))
        amag = math.sqrt(sum(x * x for x in acc))  # type: ignore[operator, misc]
        if amag > limits.max_acceleration_m_s2:
            raise a.err("an/ae/ad", f"target acceleration {amag:.2f} m/s^2 exceeds limits.max_acceleration_m_s2 {limits.max_acceleration_m_s2:g}")
    return FollowCmd(n, e, d, vn, ve, vd, offset, acc)  # type: ignore[arg-type]


def _p_outcome(a: _Args, limits: LimitsConfig, profiles: Any, geofence: Any) -> OutcomeQuery:
    v = a.args.get("id")
    if v is None:
        raise RequestError("outcome: missing field 'id'")
    if isinstance(v, bool) or not isinstance(v, int):
        raise a.err("id", f"must be an integer, got {_jtype(v)}")
    if not 1 <= v <= 2**53:
        raise a.err("id", f"{v} is not a command id (ids start at 1)")
    return OutcomeQuery(v)


_PARSERS = {
    "status": _p_none(Status),
    "outcome": _p_outcome,
    "engage": _p_engage,
    "takeoff": _p_takeoff,
    "goto": _p_goto,
    "velocity": _p_velocity,
    "hold": _p_none(Hold),
    "land": _p_none(Land),
    "release": _p_none(Release),
    "profile": _p_profile,
    "sticks": _p_sticks,
    "waypoints": _p_waypoints,
    "follow": _p_follow,
}


def check_against_position(cmd: Command, pos_ned: Any, limits: LimitsConfig) -> None:
    """Position targets must lie within ``limits.max_goto_distance_m`` of where the vehicle is.

    For the daemon when a command arrives (parse_request cannot know the position). Raises
    RequestError naming the target; other commands pass.
    """
    if isinstance(cmd, Goto):
        targets = [("goto", (cmd.n, cmd.e, cmd.d))]
    elif isinstance(cmd, WaypointsCmd):
        targets = [(f"waypoints: points[{i}]", p[:3]) for i, p in enumerate(cmd.points)]
    elif isinstance(cmd, FollowCmd):
        o = cmd.offset_ned
        targets = [("follow", (cmd.n + o[0], cmd.e + o[1], cmd.d + o[2]))]
    else:
        return
    here = [float(x) for x in pos_ned]
    if len(here) != 3 or not all(math.isfinite(x) for x in here):
        raise RequestError(f"{command_name(cmd)}: the vehicle position is not valid; position targets need one")
    for where, target in targets:
        dist = math.dist(here, target)
        if dist > limits.max_goto_distance_m:
            raise RequestError(f"{where}: target is {dist:.1f} m from the vehicle, beyond limits.max_goto_distance_m "
                               f"{limits.max_goto_distance_m:g} m")


# --- Encoding --------------------------------------------------------------------------------


def command_name(cmd: Command) -> str:
    return _NAME_OF[type(cmd)]


def to_request(cmd: Command) -> dict[str, Any]:
    """The wire form of a Command (parse_request(encode(to_request(c))) == c)."""
    out: dict[str, Any] = {"cmd": command_name(cmd)}
    if isinstance(cmd, WaypointsCmd):
        out["points"] = [[n, e, d, None if math.isnan(y) else y] for n, e, d, y in cmd.points]
        if cmd.cruise_speed_m_s is not None:
            out["cruise_speed_m_s"] = cmd.cruise_speed_m_s
        if cmd.acceptance_radius_m is not None:
            out["acceptance_radius_m"] = cmd.acceptance_radius_m
        return out
    if isinstance(cmd, FollowCmd):
        out.update(n=cmd.n, e=cmd.e, d=cmd.d, vn=cmd.vn, ve=cmd.ve, vd=cmd.vd, offset=list(cmd.offset_ned))
        if cmd.acc_ned is not None:
            out.update(an=cmd.acc_ned[0], ae=cmd.acc_ned[1], ad=cmd.acc_ned[2])
        return out
    for f in dataclasses.fields(cmd):
        v = getattr(cmd, f.name)
        if v is not None:
            out[f.name] = v
    return out


def encode_request(cmd: Command | Mapping[str, Any]) -> bytes:
    """A request line (for clients): a Command or a ready ``{"cmd": ...}`` mapping."""
    req = to_request(cmd) if dataclasses.is_dataclass(cmd) else dict(cmd)  # type: ignore[arg-type]
    return (json.dumps(to_jsonable(req), allow_nan=False, separators=(",", ":")) + "\n").encode()


def to_jsonable(v: Any) -> Any:
    """Plain JSON data from state values: NaN/inf -> null, arrays -> lists, enums -> names."""
    if v is None or isinstance(v, (bool, str)):
        return v
    if isinstance(v, enum.Enum):
        return v.name
    if isinstance(v, int):
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, Mapping):
        return {str(k): to_jsonable(x) for k, x in v.items()}
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: to_jsonable(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, (list, tuple, set, frozenset)):
        return [to_jsonable(x) for x in v]
    tolist = getattr(v, "tolist", None)  # numpy arrays and scalars, without importing numpy
    if callable(tolist):
        return to_jsonable(tolist())
    return str(v)


def encode_ok(state: Any) -> bytes:
    """``{"ok": true, "state": ...}\\n``; the state may hold numpy values, NaN, enums, dataclasses."""
    return (json.dumps({"ok": True, "state": to_jsonable(state)}, allow_nan=False, separators=(",", ":")) + "\n").encode()


def encode_error(message: str | BaseException) -> bytes:
    """``{"ok": false, "error": ...}\\n``."""
    return (json.dumps({"ok": False, "error": str(message)}, separators=(",", ":")) + "\n").encode()


def decode_reply(line: bytes | str) -> dict[str, Any]:
    """A reply line -> dict with ``ok`` and ``state`` or ``error``; ValueError if not a reply."""
    try:
        rep = json.loads(line)
    except (ValueError, RecursionError) as exc:
        raise ValueError(f"malformed reply: {exc}") from None
    if not isinstance(rep, dict) or not isinstance(rep.get("ok"), bool):
        raise ValueError("malformed reply: not an object with a boolean 'ok'")
    if not rep["ok"] and not isinstance(rep.get("error"), str):
        raise ValueError("malformed reply: error reply without an 'error' string")
    return rep


__all__ = [
    "RequestError", "Command", "Status", "OutcomeQuery", "Engage", "Takeoff", "Goto", "Velocity", "Hold", "Land", "Release",
    "Profile", "SticksCmd", "WaypointsCmd", "FollowCmd", "COMMANDS", "parse_request", "command_name",
    "to_request", "encode_request", "check_against_position", "encode_ok", "encode_error", "decode_reply", "to_jsonable", "MAX_LINE_BYTES",
]
