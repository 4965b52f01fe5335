"""An independent description of the control socket's protocol, for the tests' oracles.

Written from the protocol's documentation (``daemon/commands.py``'s module docstring and the
``limits`` section of the config), not from the parser: nothing here calls ``parse_request``.
Two uses:

- ``judge(line, limits, ...)``: what the protocol says about one request line, ``Valid(cmd)``
  (the Command it must produce) or ``Invalid(field)`` (the field the error must name, or None
  where the fault is not in a field: bad JSON, not an object, unknown command). The hostile-
  socket test judges its fuzzed lines with it.
- hypothesis strategies: ``valid_requests(limits)`` draws a valid request of every command with
  the Command it must produce; ``one_fault_requests(limits)`` draws a request that is valid except
  for exactly one fault (a non-finite number, a number out of its limit, a wrong type, a missing
  or an unknown field) and names the field the error must name.

Rules (the documentation's): numbers are JSON numbers (not booleans), finite as a float; an
optional argument that is null is absent; angles in ``*_deg`` are converted to radians; yaw is
wrapped to [-pi, pi]; limits are inclusive unless written ``(0, x]``.
"""

from __future__ import annotations

import functools
import json
import math
import re
from dataclasses import dataclass, field
from typing import Any, Collection

from hypothesis import strategies as st

from daemon import commands as K
from daemon.config import ENGAGE_MODES, GeofenceConfig, LimitsConfig

DEG = math.pi / 180.0
PROFILE_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,63}")  # the whole name
ARGS: dict[str, tuple[str, ...]] = {  # the documented argument names per command
    "status": (), "hold": (), "land": (), "release": (),
    "engage": ("mode",),
    "takeoff": ("alt_m",),
    "goto": ("n", "e", "d", "yaw_rad", "yaw_deg"),
    "velocity": ("vn", "ve", "vd", "yaw_rate_rad_s", "yaw_rate_deg_s", "ttl_s"),
    "profile": ("name",),
    "sticks": ("roll", "pitch", "yaw", "throttle"),
    "waypoints": ("points", "cruise_speed_m_s", "acceptance_radius_m"),
    "follow": ("n", "e", "d", "vn", "ve", "vd", "offset", "an", "ae", "ad"),
}


@dataclass(frozen=True)
class Valid:
    cmd: Any  # the Command the request must produce


@dataclass(frozen=True)
class Invalid:
    field: str | None  # the field the error must name (None: the fault is not in a field)


class _Bad(Exception):
    def __init__(self, field: str | None) -> None:
        self.field = field


# ---------------------------------------------------------------------------------- the judge
def _path(base: str, *idx: int) -> str:
    return base + "".join(f"[{i}]" for i in idx)


def _num(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _Bad(where)
    try:
        x = float(v)
    except OverflowError:
        raise _Bad(where) from None
    if not math.isfinite(x):
        raise _Bad(where)
    return x


def _opt(args: dict[str, Any], k: str) -> float | None:
    return None if args.get(k) is None else _num(args[k], k)


def _req(args: dict[str, Any], k: str) -> float:
    if args.get(k) is None:
        raise _Bad(k)  # missing (null is absent)
    return _num(args[k], k)


def _position(n: float, e: float, d: float, lim: LimitsConfig, fence: GeofenceConfig | None, where: str = "") -> None:
    p = f"{where}." if where else ""
    if math.hypot(n, e) > lim.max_distance_m:
        raise _Bad(f"{p}n/e")
    if not lim.min_altitude_m <= -d <= lim.max_altitude_m:
        raise _Bad(f"{p}d")
    if fence is not None and fence.enabled:
        for axis, x, (lo, hi) in (("n", n, fence.north_m), ("e", e, fence.east_m), ("d", d, fence.down_m)):
            if not lo <= x <= hi:
                raise _Bad(f"{p}{axis}")


def _either(args: dict[str, Any], rad: str, deg: str) -> float | None:
    if args.get(rad) is not None and args.get(deg) is not None:
        raise _Bad(rad)  # both given (the error names both)
    if args.get(deg) is not None:
        return _num(args[deg], deg) * DEG
    return _opt(args, rad)


def _command(name: str, a: dict[str, Any], lim: LimitsConfig, profiles: Collection[str] | None,
             fence: GeofenceConfig | None) -> Any:
    if name in ("status", "hold", "land", "release"):
        return {"status": K.Status, "hold": K.Hold, "land": K.Land, "release": K.Release}[name]()
    if name == "engage":
        m = a.get("mode")
        if not isinstance(m, str) or m.upper() not in ENGAGE_MODES:
            raise _Bad("mode")
        return K.Engage(m.upper())
    if name == "takeoff":
        alt = _opt(a, "alt_m")
        if alt is not None and not lim.min_takeoff_alt_m <= alt <= lim.max_takeoff_alt_m:
            raise _Bad("alt_m")
        return K.Takeoff(alt)
    if name == "goto":
        n, e, d = (_req(a, k) for k in "ned")
        yaw = _either(a, "yaw_rad", "yaw_deg")
        _position(n, e, d, lim, fence)
        return K.Goto(n, e, d, None if yaw is None else math.remainder(yaw, 2 * math.pi))
    if name == "velocity":
        vn, ve, vd = (_req(a, k) for k in ("vn", "ve", "vd"))
        rate = _either(a, "yaw_rate_rad_s", "yaw_rate_deg_s")
        ttl = _opt(a, "ttl_s")
        if math.hypot(vn, ve) > lim.max_speed_m_s:
            raise _Bad("vn/ve")
        if abs(vd) > lim.max_vertical_speed_m_s:
            raise _Bad("vd")
        if rate is not None and abs(rate) > lim.max_yaw_rate_deg_s * DEG:
            raise _Bad("yaw_rate")
        if ttl is not None and not 0.0 < ttl <= lim.max_ttl_s:
            raise _Bad("ttl_s")
        return K.Velocity(vn, ve, vd, rate, ttl)
    if name == "profile":
        nm = a.get("name")
        if not isinstance(nm, str) or not PROFILE_NAME.fullmatch(nm) or (profiles is not None and nm not in profiles):
            raise _Bad("name")
        return K.Profile(nm)
    if name == "sticks":
        vals = {}
        for k in ("roll", "pitch", "yaw", "throttle"):
            x = _req(a, k)
            if not (0.0 if k == "throttle" else -1.0) <= x <= 1.0:
                raise _Bad(k)
            vals[k] = x
        return K.SticksCmd(**vals)
    if name == "waypoints":
        pts = a.get("points")
        if not isinstance(pts, list) or not pts or len(pts) > lim.max_waypoints:
            raise _Bad("points")
        out = []
        for i, p in enumerate(pts):
            if not isinstance(p, list) or len(p) not in (3, 4):
                raise _Bad(_path("points", i))
            n, e, d = (_num(p[j], _path("points", i, j)) for j in range(3))
            yaw = math.nan if len(p) == 3 or p[3] is None else math.remainder(_num(p[3], _path("points", i, 3)), 2 * math.pi)
            _position(n, e, d, lim, fence, _path("points", i))
            out.append((n, e, d, yaw))
        cruise = _opt(a, "cruise_speed_m_s")
        if cruise is not None and not 0.0 < cruise <= lim.max_speed_m_s:
            raise _Bad("cruise_speed_m_s")
        rad = _opt(a, "acceptance_radius_m")
        if rad is not None and not lim.min_acceptance_radius_m <= rad <= lim.max_acceptance_radius_m:
            raise _Bad("acceptance_radius_m")
        return K.WaypointsCmd(tuple(out), cruise, rad)
    if name == "follow":
        n, e, d, vn, ve, vd = (_req(a, k) for k in ("n", "e", "d", "vn", "ve", "vd"))
        off = (0.0, 0.0, 0.0)
        if a.get("offset") is not None:
            o = a["offset"]
            if not isinstance(o, list) or len(o) != 3:
                raise _Bad("offset")
            off = tuple(_num(x, _path("offset", j)) for j, x in enumerate(o))
            if math.hypot(*off) > lim.max_distance_m:
                raise _Bad("offset")
        _position(n + off[0], e + off[1], d + off[2], lim, fence)
        if math.hypot(vn, ve) > lim.max_speed_m_s:
            raise _Bad("vn/ve")
        if abs(vd) > lim.max_vertical_speed_m_s:
            raise _Bad("vd")
        given = [k for k in ("an", "ae", "ad") if a.get(k) is not None]
        acc = None
        if given:
            if len(given) != 3:
                raise _Bad("an/ae/ad")
            acc = tuple(_num(a[k], k) for k in ("an", "ae", "ad"))
            if math.sqrt(sum(x * x for x in acc)) > lim.max_acceleration_m_s2:
                raise _Bad("an/ae/ad")
        return K.FollowCmd(n, e, d, vn, ve, vd, off, acc)  # type: ignore[arg-type]
    raise AssertionError(name)


def _no_dupes(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        raise _Bad(None)
    return dict(pairs)


def _no_constant(c: str) -> Any:
    raise _Bad(None)


def judge(line: bytes | str, limits: LimitsConfig | None = None, profiles: Collection[str] | None = None,
          geofence: GeofenceConfig | None = None) -> Valid | Invalid:
    """What the protocol says about one request line."""
    lim = limits or LimitsConfig()
    raw = line.encode("utf-8", "surrogatepass") if isinstance(line, str) else bytes(line)
    if len(raw) > lim.max_request_bytes:
        return Invalid(None)
    try:
        text = raw.decode("utf-8").strip()  # surrounding whitespace is not part of the request
        if not text:
            return Invalid(None)
        try:
            obj = json.loads(text, parse_constant=_no_constant, object_pairs_hook=_no_dupes)
        except _Bad:
            raise
        except (ValueError, RecursionError):
            return Invalid(None)
        if not isinstance(obj, dict) or not isinstance(obj.get("cmd"), str) or obj["cmd"] not in ARGS:
            return Invalid(None)
        name = obj["cmd"]
        args = {k: v for k, v in obj.items() if k != "cmd"}
        for k in args:
            if k not in ARGS[name]:
                return Invalid(k)
        return Valid(_command(name, args, lim, profiles, geofence))
    except UnicodeDecodeError:
        return Invalid(None)
    except _Bad as b:
        return Invalid(b.field)


def same_command(a: Any, b: Any, rel: float = 1e-12) -> bool:
    """Equal Commands, floats to ``rel`` (degree conversions), NaN equal to NaN (keep heading)."""
    if type(a) is not type(b):
        return False

    def eq(x: Any, y: Any) -> bool:
        if isinstance(x, tuple) and isinstance(y, tuple):
            return len(x) == len(y) and all(eq(u, v) for u, v in zip(x, y))
        if isinstance(x, float) and isinstance(y, float):
            return (math.isnan(x) and math.isnan(y)) or math.isclose(x, y, rel_tol=rel, abs_tol=1e-12)
        return type(x) is type(y) and x == y

    return all(eq(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__)


# ---------------------------------------------------------------------------------- generators
@dataclass(frozen=True)
class Case:
    """A valid request, the Command it must produce and what can be broken in it."""

    obj: dict[str, Any]
    cmd: Any
    numbers: tuple[tuple[tuple[Any, ...], bool], ...] = field(repr=False)  # (path, required) of every number in it
    strings: tuple[tuple[str, ...], ...] = ()  # paths of string arguments (all required)
    out_of_limit: tuple[tuple[tuple[Any, ...], Any, str], ...] = field(default=(), repr=False)  # (path, value beyond a limit, field named)


@functools.lru_cache(maxsize=None)  # strategies are built once: building one per draw is most of the cost
def _fl(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@functools.lru_cache(maxsize=None)
def _in(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Numbers in [lo, hi], both ends included, as JSON ints or floats."""
    ints = st.integers(math.ceil(lo), math.floor(hi)) if math.ceil(lo) <= math.floor(hi) else st.nothing()
    return st.one_of(st.floats(lo, hi, allow_nan=False, allow_infinity=False), ints, st.sampled_from([lo, hi]))


def _beyond(hi: float) -> float:
    return hi + max(1.0, abs(hi) * 0.5)


def _f(x: float) -> float:
    return float(x)


def _position_values(draw: Any, lim: LimitsConfig, margin: float = 0.0) -> tuple[float, float, float]:
    r = draw(_fl(0.0, lim.max_distance_m * 0.99 - margin))  # hypot: keep clear of the float edge
    th = draw(_fl(-math.pi, math.pi))
    alt = draw(_in(lim.min_altitude_m + margin, lim.max_altitude_m - margin))
    return r * math.cos(th), r * math.sin(th), -float(alt)


def _pos_faults(n_path: tuple[Any, ...], d_path: tuple[Any, ...], named: str, lim: LimitsConfig) -> tuple[tuple[tuple[Any, ...], Any, str], ...]:
    p = f"{named}." if named else ""
    return ((n_path, _beyond(lim.max_distance_m), f"{p}n/e"), (n_path, -_beyond(lim.max_distance_m), f"{p}n/e"),
            (d_path, -_beyond(lim.max_altitude_m), f"{p}d"), (d_path, -(lim.min_altitude_m - 0.4), f"{p}d"))


@st.composite
def _case(draw: Any, name: str, lim: LimitsConfig) -> Case:  # noqa: C901 -- one branch per command
    if name in ("status", "hold", "land", "release"):
        return Case({"cmd": name}, {"status": K.Status, "hold": K.Hold, "land": K.Land, "release": K.Release}[name](), ())
    if name == "engage":
        mode = draw(st.sampled_from(ENGAGE_MODES))
        shown = draw(st.sampled_from([mode, mode.lower(), mode.capitalize()]))
        return Case({"cmd": name, "mode": shown}, K.Engage(mode), (), (("mode",),))
    if name == "takeoff":
        alt = draw(st.none() | _in(lim.min_takeoff_alt_m, lim.max_takeoff_alt_m))
        obj = {"cmd": name} if alt is None and draw(st.booleans()) else {"cmd": name, "alt_m": alt}
        faults = ((("alt_m",), _beyond(lim.max_takeoff_alt_m), "alt_m"), (("alt_m",), lim.min_takeoff_alt_m / 2 - 0.01, "alt_m"))
        return Case(obj, K.Takeoff(None if alt is None else _f(alt)), ((("alt_m",), False),), (), faults)
    if name == "goto":
        n, e, d = _position_values(draw, lim)
        obj: dict[str, Any] = {"cmd": name, "n": n, "e": e, "d": d}
        yaw_kind = draw(st.sampled_from(["none", "null", "rad", "deg"]))
        yaw = None
        nums = [(("n",), True), (("e",), True), (("d",), True)]
        if yaw_kind == "null":
            obj["yaw_rad"] = None
        elif yaw_kind == "rad":
            obj["yaw_rad"] = draw(_fl(-20.0, 20.0))
            yaw = math.remainder(obj["yaw_rad"], 2 * math.pi)
            nums.append((("yaw_rad",), False))
        elif yaw_kind == "deg":
            obj["yaw_deg"] = draw(_fl(-720.0, 720.0) | st.integers(-720, 720))
            yaw = math.remainder(obj["yaw_deg"] * DEG, 2 * math.pi)
            nums.append((("yaw_deg",), False))
        return Case(obj, K.Goto(n, e, d, yaw), tuple(nums), (), _pos_faults(("n",), ("d",), "", lim))
    if name == "velocity":
        s = draw(_fl(0.0, lim.max_speed_m_s * 0.99))
        th = draw(_fl(-math.pi, math.pi))
        vn, ve = s * math.cos(th), s * math.sin(th)
        vd = draw(_in(-lim.max_vertical_speed_m_s, lim.max_vertical_speed_m_s))
        obj = {"cmd": name, "vn": vn, "ve": ve, "vd": vd}
        nums = [(("vn",), True), (("ve",), True), (("vd",), True)]
        rmax = lim.max_yaw_rate_deg_s
        faults = [(("vn",), _beyond(lim.max_speed_m_s), "vn/ve"), (("vd",), _beyond(lim.max_vertical_speed_m_s), "vd"),
                  (("vd",), -_beyond(lim.max_vertical_speed_m_s), "vd")]
        rate = None
        kind = draw(st.sampled_from(["none", "rad", "deg"]))
        if kind == "rad":
            obj["yaw_rate_rad_s"] = draw(_fl(-rmax * DEG * 0.99, rmax * DEG * 0.99))
            rate = obj["yaw_rate_rad_s"]
            nums.append((("yaw_rate_rad_s",), False))
            faults.append((("yaw_rate_rad_s",), _beyond(rmax * DEG), "yaw_rate"))
        elif kind == "deg":
            obj["yaw_rate_deg_s"] = draw(_in(-rmax, rmax))
            rate = obj["yaw_rate_deg_s"] * DEG
            nums.append((("yaw_rate_deg_s",), False))
            faults.append((("yaw_rate_deg_s",), -_beyond(rmax), "yaw_rate"))
        ttl = draw(st.none() | _fl(0.001, lim.max_ttl_s) | st.just(lim.max_ttl_s))
        if ttl is not None:
            obj["ttl_s"] = ttl
            nums.append((("ttl_s",), False))
            faults += [(("ttl_s",), 0, "ttl_s"), (("ttl_s",), -1.0, "ttl_s"), (("ttl_s",), _beyond(lim.max_ttl_s), "ttl_s")]
        return Case(obj, K.Velocity(vn, ve, _f(vd), None if rate is None else _f(rate), None if ttl is None else _f(ttl)),
                    tuple(nums), (), tuple(faults))
    if name == "profile":
        nm = draw(st.from_regex(PROFILE_NAME, fullmatch=True))
        return Case({"cmd": name, "name": nm}, K.Profile(nm), (), (("name",),))
    if name == "sticks":
        vals = {k: draw(_in(0.0 if k == "throttle" else -1.0, 1.0)) for k in ("roll", "pitch", "yaw", "throttle")}
        faults = tuple(((k,), v, k) for k in ("roll", "pitch", "yaw") for v in (1.5, -1.5)) + ((("throttle",), -0.1, "throttle"), (("throttle",), 1.2, "throttle"))
        return Case({"cmd": name, **vals}, K.SticksCmd(**{k: _f(v) for k, v in vals.items()}),
                    tuple(((k,), True) for k in vals), (), faults)
    if name == "waypoints":
        npts = draw(st.integers(1, 4))
        pts, want, nums, faults = [], [], [], []
        for i in range(npts):
            n, e, d = _position_values(draw, lim)
            yk = draw(st.sampled_from(["3", "null", "yaw"]))
            p: list[Any] = [n, e, d]
            yaw = math.nan
            if yk == "null":
                p.append(None)
            elif yk == "yaw":
                p.append(draw(_fl(-10.0, 10.0)))
                yaw = math.remainder(p[3], 2 * math.pi)
                nums.append((("points", i, 3), True))
            pts.append(p)
            want.append((n, e, d, yaw))
            nums += [(("points", i, j), True) for j in range(3)]
            faults += list(_pos_faults(("points", i, 0), ("points", i, 2), f"points[{i}]", lim))
        obj = {"cmd": name, "points": pts}
        cruise = draw(st.none() | _fl(0.01, lim.max_speed_m_s))
        radius = draw(st.none() | _in(lim.min_acceptance_radius_m, lim.max_acceptance_radius_m))
        if cruise is not None:
            obj["cruise_speed_m_s"] = cruise
            nums.append((("cruise_speed_m_s",), False))
            faults += [(("cruise_speed_m_s",), 0, "cruise_speed_m_s"), (("cruise_speed_m_s",), _beyond(lim.max_speed_m_s), "cruise_speed_m_s")]
        if radius is not None:
            obj["acceptance_radius_m"] = radius
            nums.append((("acceptance_radius_m",), False))
            faults += [(("acceptance_radius_m",), _beyond(lim.max_acceptance_radius_m), "acceptance_radius_m"),
                       (("acceptance_radius_m",), lim.min_acceptance_radius_m / 2, "acceptance_radius_m")]
        faults.append((("points",), TOO_MANY_POINTS, "points"))
        faults.append((("points",), [], "points"))
        return Case(obj, K.WaypointsCmd(tuple(want), None if cruise is None else _f(cruise), None if radius is None else _f(radius)),
                    tuple(nums), (), tuple(faults))
    if name == "follow":
        tn, te, td = _position_values(draw, lim, margin=0.5)  # target + offset: rounding must not cross a limit
        s = draw(_fl(0.0, lim.max_speed_m_s * 0.99))
        th = draw(_fl(-math.pi, math.pi))
        vd = draw(_in(-lim.max_vertical_speed_m_s, lim.max_vertical_speed_m_s))
        obj = {"cmd": name, "n": tn, "e": te, "d": td, "vn": s * math.cos(th), "ve": s * math.sin(th), "vd": vd}
        nums = [((k,), True) for k in ("n", "e", "d", "vn", "ve", "vd")]
        faults = [(("n",), _beyond(lim.max_distance_m) * 2, "n/e"), (("d",), -_beyond(lim.max_altitude_m) * 2, "d"),
                  (("vn",), _beyond(lim.max_speed_m_s), "vn/ve"), (("vd",), _beyond(lim.max_vertical_speed_m_s), "vd")]
        off = (0.0, 0.0, 0.0)
        if draw(st.booleans()):  # an offset that keeps target + offset inside the limits: shift the target back
            o = (draw(_fl(-3.0, 3.0)), draw(_fl(-3.0, 3.0)), draw(_fl(-0.2, 0.2)))
            obj["offset"] = list(o)
            obj["n"], obj["e"], obj["d"] = tn - o[0], te - o[1], td - o[2]
            off = o
            nums += [(("offset", j), True) for j in range(3)]
            faults.append((("offset",), [_beyond(lim.max_distance_m) * 2, 0.0, 0.0], "offset"))
        acc = None
        if draw(st.booleans()):
            a = draw(_fl(0.0, lim.max_acceleration_m_s2 * 0.99))
            th2 = draw(_fl(-math.pi, math.pi))
            acc = (a * math.cos(th2), a * math.sin(th2), 0.0)
            obj.update(an=acc[0], ae=acc[1], ad=acc[2])
            nums += [((k,), True) for k in ("an", "ae", "ad")]
            faults.append((("an",), _beyond(lim.max_acceleration_m_s2), "an/ae/ad"))
        want = K.FollowCmd(_f(obj["n"]), _f(obj["e"]), _f(obj["d"]), _f(obj["vn"]), _f(obj["ve"]), _f(vd), off, acc)
        return Case(obj, want, tuple(nums), (), tuple(faults))
    raise AssertionError(name)


TOO_MANY_POINTS = "__too_many_points__"  # made when the line is (limits.max_waypoints + 1 points)


@functools.lru_cache(maxsize=None)
def valid_requests(lim: LimitsConfig, commands: tuple[str, ...] = tuple(ARGS)) -> st.SearchStrategy[Case]:
    """A valid request of one of ``commands`` (every command by default)."""
    return st.one_of([_case(name, lim) for name in sorted(commands)])


def _set(obj: dict[str, Any], path: tuple[Any, ...], value: Any, lim: LimitsConfig | None = None) -> dict[str, Any]:
    if value == TOO_MANY_POINTS:
        value = [[0.0, 0.0, -2.0]] * ((lim or LimitsConfig()).max_waypoints + 1)
    out = json.loads(json.dumps(obj))  # a deep copy
    tgt: Any = out
    for k in path[:-1]:
        tgt = tgt[k]
    tgt[path[-1]] = value
    return out


def _name(path: tuple[Any, ...]) -> str:
    return str(path[0]) + "".join(f"[{i}]" for i in path[1:])


NON_FINITE = ("NaN", "Infinity", "-Infinity", "1e400", "-1e999")
WRONG_FOR_NUMBER = ("1", "", "north", True, False, [], [1.0], {}, {"v": 1})
WRONG_FOR_STRING = (1, 2.5, True, [], ["POSCTL"], {})
_MARK = "__one_fault_here__"
BAD_STRINGS = {  # strings that are not a valid value of the field
    "mode": ("", "STABILIZED", "offboard ", "HOLD", "../etc/passwd", "sim"),
    "name": ("", "x" * 65, "../etc/passwd", "sim\n", "9lives", "a b", "_x", "sim.yaml"),
}


@dataclass(frozen=True)
class Fault:
    line: str  # the request line
    command: str
    kind: str  # non_finite | out_of_limit | wrong_type | missing | unknown_field
    field: str  # what the error must name


@st.composite
def _one_fault(draw: Any, lim: LimitsConfig, commands: tuple[str, ...]) -> Fault:
    case = draw(valid_requests(lim, commands))
    name = case.obj["cmd"]
    kinds = ["unknown_field"]
    if case.numbers:
        kinds += ["non_finite", "wrong_type"]
    if case.strings:
        kinds.append("wrong_string")
    if case.out_of_limit:
        kinds.append("out_of_limit")
    required = [p[0] for p, req in case.numbers if req and len(p) == 1] + [p[0] for p in case.strings]
    required += ["points"] if name == "waypoints" else []
    if required:
        kinds.append("missing")
    kind = draw(st.sampled_from(kinds))
    if kind == "unknown_field":
        key = draw(st.sampled_from(["x", "yw", "speed", "N", "alt", "mode_", "points_", "cmd2"]).filter(lambda k: k not in ARGS[name]))
        return Fault(json.dumps({**case.obj, key: draw(st.integers(0, 3))}), name, kind, f"'{key}'")
    if kind == "non_finite":
        path, _ = draw(st.sampled_from(case.numbers))
        lit = draw(st.sampled_from(NON_FINITE))
        return Fault(json.dumps(_set(case.obj, path, _MARK)).replace(f'"{_MARK}"', lit), name, kind, _name(path))
    if kind == "wrong_type":
        path, _ = draw(st.sampled_from(case.numbers))
        return Fault(json.dumps(_set(case.obj, path, draw(st.sampled_from(WRONG_FOR_NUMBER)))), name, kind, _name(path))
    if kind == "wrong_string":
        path = draw(st.sampled_from(case.strings))
        bad = draw(st.sampled_from(WRONG_FOR_STRING + BAD_STRINGS[path[0]]))
        return Fault(json.dumps(_set(case.obj, path, bad)), name, "wrong_value", _name(path))
    if kind == "missing":
        path = (draw(st.sampled_from(required)),)
        obj = {k: v for k, v in case.obj.items() if k != path[0]}
        if draw(st.booleans()):
            obj[path[0]] = None  # null is absent
        return Fault(json.dumps(obj), name, kind, _name(path))
    path, value, named = draw(st.sampled_from(case.out_of_limit))
    return Fault(json.dumps(_set(case.obj, path, value, lim)), name, kind, named)


WITH_ARGUMENTS = tuple(n for n, a in ARGS.items() if a)


def one_fault_requests(lim: LimitsConfig, commands: tuple[str, ...] = WITH_ARGUMENTS) -> st.SearchStrategy[Fault]:
    """A request of one of ``commands`` (every command with arguments by default) that is valid
    except for exactly one fault, and the field its error must name."""
    return _one_fault(lim, tuple(commands))
