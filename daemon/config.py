"""The daemon's configuration: one YAML file parsed once into frozen dataclasses.

Everything past this module sees only ``Config`` (never YAML). A bad file is rejected as a
whole with a ``ConfigError`` whose text is ``"FILE: key.path: reason"`` so that
``offboardd check-config`` and a SIGHUP reload can say exactly what to fix.

Where things live:
- the schema is the dataclasses below (field metadata: doc, range, choices);
- gain profiles are keyed by PX4 parameter name and validated against the metadata of
  ``daemon.control.params.ControlParams``;
- the built-in profiles are ``daemon/profiles/*.yaml`` INSIDE the package (so an installed,
  non-editable package finds them); ``config/offboardd.yaml`` in the repository is the
  documented example of a full file.

The YAML is read defensively: size, nesting depth and alias expansion are bounded (a
"billion laughs" file is rejected, not expanded), duplicate keys are errors, and every
error carries the line number when one is known.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import re
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from typing import Any

import yaml

from daemon.control.params import PARAM_FIELDS, ControlParams, from_px4

DEFAULT_PATH = "/etc/offboardd/offboardd.yaml"
BUILTIN_SOURCE = "<built-in defaults>"

MAX_FILE_BYTES = 1 << 20  # a config is a few kB; anything near this is not a config
MAX_DEPTH = 32  # the schema nests 3 levels deep
MAX_NODES = 100_000  # after alias expansion

ENGAGE_MODES = ("MANUAL", "ALTCTL", "POSCTL", "OFFBOARD", "AUTO")
LOG_LEVELS = ("debug", "info", "warning", "error")
LOG_FORMATS = ("auto", "json", "console")
PROFILE_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,63}$")
PROFILE_META_KEYS = ("extends", "description")


class ConfigError(ValueError):
    """A configuration that cannot be used. ``str(err)`` is ``"FILE: key.path: reason"``."""

    def __init__(self, file: str, key_path: str, reason: str, line: int | None = None):
        self.file = file
        self.key_path = key_path
        self.reason = reason
        self.line = line
        where = f"{file}: {key_path}" if key_path else file
        text = f"{where}: {reason}"
        if line is not None:
            text += f" (line {line})"
        super().__init__(text)


# ---------------------------------------------------------------------------------------------
# Schema. Field metadata: doc (shown by check-config --dump and in the example file), min/max
# (inclusive unless min_exclusive), choices, and for ranges ("(min, max)" pairs) nothing more.


def _f(default: Any, doc: str, lo: float | None = None, hi: float | None = None, **extra: Any) -> Any:
    meta = {"doc": doc, "min": lo, "max": hi, **extra}
    if isinstance(default, (list, dict)):
        raise TypeError("use tuples for defaults")  # frozen means frozen
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class ConnectionConfig:
    url: str = _f("udpin://0.0.0.0:14540", "MAVSDK connection URL: udpin://HOST:PORT for PX4 SITL, "
                  "serial:///dev/ttyAMA0:921600 for a flight controller's TELEM port")
    system_timeout_s: float = _f(10.0, "wait this long for an autopilot before retrying", 0.5, 600.0)
    retry_backoff_max_s: float = _f(5.0, "longest pause between connection attempts (backoff doubles up to it)", 0.1, 300.0)
    command_timeout_s: float = _f(3.0, "timeout of one vehicle command (hold, land, mode, param)", 0.1, 60.0)
    unused_streams_off: bool = _f(True, "ask the vehicle to stop streams the daemon does not read on this link "
                                  "(ATTITUDE, GLOBAL_POSITION_INT, HIGHRES_IMU, ...); off when another program shares the link")
    standby_position_hz: float = _f(5.0, "position rate asked for while not engaged (health and landed state then 1 Hz); "
                                    "raised to 2.5 samples per failsafe.position/attitude_stale_s at least, and to "
                                    "control.rate_hz when an engage begins; 0 = always at control.rate_hz", 0.0, 50.0)


@dataclass(frozen=True)
class ControlConfig:
    rate_hz: float = _f(50.0, "control loop rate", 10.0, 250.0)
    phase_lock: bool = _f(True, "move the loop's deadlines to just after the position samples' arrivals "
                          "(only with sample_triggered false)")
    sample_triggered: bool = _f(True, "run the law as soon as a new position sample arrives, like PX4's mc_pos_control "
                                "on each new estimate; a tick still comes a period + 9 ms after the last sample when the "
                                "next one is missing, then every period")
    profile: str = _f("sim", "gain profile flown (a built-in or one under profiles:)")
    hover_warn_diff: float = _f(0.1, "warn when the profile's MPC_THR_HOVER differs from the vehicle's by more", 0.0, 1.0)


@dataclass(frozen=True)
class GeofenceConfig:
    enabled: bool = _f(True, "leave the box -> failsafe (Hold)")
    north_m: tuple[float, float] = _f((-200.0, 200.0), "allowed north range [min, max], m, local frame")
    east_m: tuple[float, float] = _f((-200.0, 200.0), "allowed east range [min, max], m, local frame")
    down_m: tuple[float, float] = _f((-100.0, 5.0), "allowed down range [min, max], m (negative = above the origin)")


@dataclass(frozen=True)
class FailsafeConfig:
    position_stale_s: float = _f(0.3, "position sample older than this -> failsafe", 0.02, 5.0)
    attitude_stale_s: float = _f(0.3, "attitude sample older than this -> failsafe", 0.02, 5.0)
    reset_jump_max_m: float = _f(2.0, "estimator reset jump larger than this -> failsafe", 0.0, 100.0)
    loop_stall_s: float = _f(0.25, "control loop silent this long (watchdog task) -> failsafe", 0.05, 5.0)
    setpoint_ttl_s: float = _f(1.0, "default time to live of a velocity / follow setpoint", 0.05, 60.0)
    tracking_error_max_m: float = _f(5.0, "position tracking error above this ...", 0.1, 1000.0)
    tracking_error_time_s: float = _f(3.0, "... for longer than this -> failsafe", 0.0, 60.0)
    tilt_max_deg: float = _f(60.0, "measured tilt beyond this -> failsafe", 5.0, 90.0)
    battery_land_pct: float = _f(15.0, "battery below this -> land (0 = off)", 0.0, 100.0)
    link_lost_s: float = _f(3.0, "no heartbeat from the autopilot this long -> failsafe", 0.5, 60.0)
    link_latency_max_s: float = _f(0.15, "link round trip (PING) above this on 3 answers in a row -> failsafe (0 = off)", 0.0, 5.0)
    rc_lost_s: float = _f(0.5, "RC lost this long while flying a stick mode -> failsafe", 0.05, 30.0)
    geofence: GeofenceConfig = field(default_factory=GeofenceConfig, metadata={"doc": "geofence box"})


@dataclass(frozen=True)
class RcConfig:
    source: str = _f("vehicle", "channel map from the vehicle's RC_MAP_* parameters, or from this section",
                     choices=("vehicle", "config"))
    roll: int = _f(1, "roll channel (1-based)", 1, 18)
    pitch: int = _f(2, "pitch channel", 1, 18)
    throttle: int = _f(3, "throttle channel", 1, 18)
    yaw: int = _f(4, "yaw channel", 1, 18)
    mode_switch: int = _f(0, "mode switch channel (0 = none)", 0, 18)
    mode_switch_modes: tuple[str, ...] = _f(("POSCTL", "ALTCTL", "MANUAL"),
                                            "modes for the switch positions, low to high", choices=ENGAGE_MODES)
    pwm_min: int = _f(1000, "channel value at stick minimum, us", 800, 1500)
    pwm_max: int = _f(2000, "channel value at stick maximum, us", 1500, 2200)


@dataclass(frozen=True)
class LimitsConfig:
    """Bounds a command must respect to be accepted at all (checked by daemon.commands)."""

    max_distance_m: float = _f(500.0, "horizontal distance of a position target from the local origin", 1.0, 100_000.0)
    max_goto_distance_m: float = _f(200.0, "distance of a goto / waypoint / follow target from where the vehicle is "
                                    "(checked by the daemon when the command arrives)", 1.0, 100_000.0)
    min_altitude_m: float = _f(0.5, "lowest altitude (-D) of a position target; go lower with land", -1000.0, 10_000.0)
    max_altitude_m: float = _f(120.0, "highest altitude (-D) of a position target", 0.0, 10_000.0)
    min_takeoff_alt_m: float = _f(1.0, "lowest takeoff altitude", 0.1, 1000.0)
    max_takeoff_alt_m: float = _f(50.0, "highest takeoff altitude", 0.1, 1000.0)
    max_speed_m_s: float = _f(10.0, "horizontal speed of a velocity / follow / cruise command", 0.1, 50.0)
    max_vertical_speed_m_s: float = _f(3.0, "vertical speed of a velocity / follow command", 0.1, 20.0)
    max_acceleration_m_s2: float = _f(5.0, "acceleration feed-forward of a follow command (|a|)", 0.1, 50.0)
    max_yaw_rate_deg_s: float = _f(90.0, "yaw rate of a velocity command", 1.0, 1000.0)
    max_ttl_s: float = _f(10.0, "longest time to live a velocity command may ask for", 0.1, 600.0)
    max_waypoints: int = _f(1000, "most points in one waypoints command", 1, 100_000)
    min_acceptance_radius_m: float = _f(0.1, "smallest acceptance radius", 0.01, 100.0)
    max_acceptance_radius_m: float = _f(20.0, "largest acceptance radius", 0.01, 1000.0)
    max_request_bytes: int = _f(1 << 20, "longest request line on the control socket", 1024, 64 << 20)


@dataclass(frozen=True)
class SocketConfig:
    path: str | None = _f(None, "control socket; null = $RUNTIME_DIRECTORY/offboardd.sock, "
                          "else /run/offboardd/offboardd.sock")
    mode: int = _f(0o660, "file mode of the socket (octal in YAML: 0o660 or '0660'; no world bits)", 0, 0o777)
    max_clients: int = _f(8, "simultaneous client connections", 1, 256)


@dataclass(frozen=True)
class LogConfig:
    level: str = _f("info", "log level", choices=LOG_LEVELS)
    format: str = _f("auto", "auto: JSON lines unless stderr is a terminal; json; console", choices=LOG_FORMATS)
    flight_log_dir: str | None = _f(None, "directory for flight logs (null = none recorded)")
    flight_log_keep: int = _f(50, "flight logs kept; older ones are deleted (0 = keep all)", 0, 100_000)
    status_interval_s: float = _f(5.0, "period of the periodic status event (0 = off)", 0.0, 3600.0)


@dataclass(frozen=True)
class Config:
    connection: ConnectionConfig = field(default_factory=ConnectionConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    rc: RcConfig = field(default_factory=RcConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    socket: SocketConfig = field(default_factory=SocketConfig)
    log: LogConfig = field(default_factory=LogConfig)
    # Resolved profiles (built-ins plus the file's, ``extends:`` applied), read-only mapping.
    profiles: Mapping[str, ControlParams] = field(default_factory=lambda: types.MappingProxyType({}))
    source: str = BUILTIN_SOURCE  # the file it came from
    profile_descriptions: Mapping[str, str] = field(default_factory=lambda: types.MappingProxyType({}))

    def params(self, name: str | None = None) -> ControlParams:
        """The gains of profile ``name`` (None -> ``control.profile``). KeyError if unknown."""
        name = self.control.profile if name is None else name
        try:
            return self.profiles[name]
        except KeyError:
            raise KeyError(f"unknown profile {name!r}{_hint(name, self.profiles)}; known: "
                           f"{', '.join(sorted(self.profiles))}") from None

    def with_overrides(self, *, profile: str | None = None, url: str | None = None) -> Config:
        """The command line's ``--profile`` / ``--connect`` applied, validated like the file."""
        cfg = self
        if profile is not None:
            if profile not in self.profiles:
                raise ConfigError("--profile", "", f"unknown profile {profile!r}{_hint(profile, self.profiles)}"
                                  f"; known: {', '.join(sorted(self.profiles))}")
            tilt_air_deg = math.degrees(self.profiles[profile].tilt_max_air_rad)
            if cfg.failsafe.tilt_max_deg <= tilt_air_deg + 1e-9:
                raise ConfigError("--profile", "", f"profile {profile!r} allows MPC_TILTMAX_AIR {tilt_air_deg:g} deg, "
                                  f"not below failsafe.tilt_max_deg {cfg.failsafe.tilt_max_deg:g} deg")
            cfg = dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, profile=profile))
        if url is not None:
            reason = _check_url(url)
            if reason:
                raise ConfigError("--connect", "", reason)
            cfg = dataclasses.replace(cfg, connection=dataclasses.replace(cfg.connection, url=url))
        return cfg


SECTIONS: dict[str, type] = {
    name: tp for name, tp in typing.get_type_hints(Config).items() if dataclasses.is_dataclass(tp)
}


def socket_path(cfg: Config | SocketConfig | None = None, env: Mapping[str, str] | None = None) -> str:
    """Where the control socket is: configured path, else $RUNTIME_DIRECTORY, else /run/offboardd."""
    sock = cfg.socket if isinstance(cfg, Config) else cfg
    if sock is not None and sock.path:
        return sock.path
    env = os.environ if env is None else env
    runtime = env.get("RUNTIME_DIRECTORY", "")
    if runtime:
        # systemd may pass several, colon separated (one per RuntimeDirectory= entry): use the first
        return os.path.join(runtime.split(":")[0], "offboardd.sock")
    return "/run/offboardd/offboardd.sock"


# ---------------------------------------------------------------------------------------------
# Loading


def load_config(path: str | os.PathLike[str] | None) -> Config:
    """Parse and validate a config file (None -> built-in defaults). Raises ConfigError."""
    if path is None:
        return _build_config({}, BUILTIN_SOURCE, {})
    name = os.fspath(path)
    try:
        with open(name, "rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(name, "", f"cannot read: {exc.strerror or exc}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(name, "", f"file larger than {MAX_FILE_BYTES} bytes; not a config file")
    return loads(raw, name)


def loads(text: str | bytes, source: str = "<string>") -> Config:
    """Parse and validate config text (``source`` names it in errors)."""
    if isinstance(text, bytes):
        if len(text) > MAX_FILE_BYTES:
            raise ConfigError(source, "", f"larger than {MAX_FILE_BYTES} bytes; not a config file")
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ConfigError(source, "", f"not UTF-8 text (byte {exc.start})") from None
    data, lines = _read_yaml(text, source)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(source, "", f"the top level must be a mapping of sections, got {_tname(data)}", lines.get(()))
    return _build_config(data, source, lines)


def resolve_path(arg: str | os.PathLike[str] | None) -> str | None:
    """The file to load: ``--config`` if given, else the default path when it exists, else None."""
    if arg is not None:
        return os.fspath(arg)
    return DEFAULT_PATH if os.path.exists(DEFAULT_PATH) else None


def load_default(arg: str | os.PathLike[str] | None = None) -> Config:
    """What ``offboardd run`` loads: ``--config`` or /etc/offboardd/offboardd.yaml or built-ins."""
    return load_config(resolve_path(arg))


# ---------------------------------------------------------------------------------------------
# Safe YAML: compose nodes with bounded depth, then convert ourselves (bounded expansion,
# duplicate keys rejected, a line number for every key).

Lines = dict[tuple[str, ...], int]


class _BoundedLoader(yaml.SafeLoader):
    def __init__(self, stream: str):
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:  # noqa: D401 - PyYAML hook
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                mark = self.peek_event().start_mark
                raise _TooDeep(mark.line + 1)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


# YAML 1.1 (PyYAML) reads 1e-3 and 1.0e3 as strings; a PX4 user writes them as numbers
# (HTE_HT_NOISE: 3.6e-3), so resolve exponent forms as floats too, as YAML 1.2 does.
_BoundedLoader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_BoundedLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


class _TooDeep(Exception):
    def __init__(self, line: int):
        self.line = line


def _read_yaml(text: str, source: str) -> tuple[Any, Lines]:
    try:
        loader = _BoundedLoader(text)  # checks the characters already
    except yaml.reader.ReaderError as exc:
        line = text.count("\n", 0, exc.position) + 1
        raise ConfigError(source, "", f"invalid YAML: control character {chr(exc.character) if isinstance(exc.character, int) else exc.character!r} is not allowed", line) from None
    except yaml.YAMLError as exc:
        raise ConfigError(source, "", f"invalid YAML: {' '.join(str(exc).split())}") from None
    try:
        try:
            node = loader.get_single_node()
        except _TooDeep as exc:
            raise ConfigError(source, "", f"nested deeper than {MAX_DEPTH} levels", exc.line) from None
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark or exc.context_mark
            reason = f"invalid YAML: {exc.problem or exc.context or exc}"
            raise ConfigError(source, "", reason, mark.line + 1 if mark else None) from None
        except yaml.YAMLError as exc:
            raise ConfigError(source, "", f"invalid YAML: {exc}") from None
        except RecursionError:
            raise ConfigError(source, "", "invalid YAML: nested too deeply") from None
        if node is None:
            return None, {}
        _check_size(node, source)
        lines: Lines = {}
        try:
            value = _convert(node, loader, (), lines, source)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            raise ConfigError(source, "", f"invalid YAML: {getattr(exc, 'problem', None) or exc}",
                              mark.line + 1 if mark else None) from None
        return value, lines
    finally:
        loader.dispose()


def _check_size(root: yaml.Node, source: str) -> None:
    """Measure the tree as if aliases were expanded: node count and depth (memoised per node,
    so measuring a bomb costs nothing; an alias chain cannot nest deeper than MAX_DEPTH)."""
    memo: dict[int, tuple[int, int]] = {}
    active: set[int] = set()

    def measure(node: yaml.Node) -> tuple[int, int]:
        key = id(node)
        if key in memo:
            return memo[key]
        if key in active:
            raise ConfigError(source, "", "recursive YAML alias", node.start_mark.line + 1)
        active.add(key)
        children: list[yaml.Node] = []
        if isinstance(node, yaml.SequenceNode):
            children = list(node.value)
        elif isinstance(node, yaml.MappingNode):
            children = [n for pair in node.value for n in pair]
        total, depth = 1, 1
        for child in children:
            n, d = measure(child)
            total += n
            depth = max(depth, d + 1)
            if total > MAX_NODES:
                break
        if depth > MAX_DEPTH:
            raise ConfigError(source, "", f"nested deeper than {MAX_DEPTH} levels once aliases are expanded",
                              node.start_mark.line + 1)
        active.discard(key)
        memo[key] = (total, depth)
        return total, depth

    if measure(root)[0] > MAX_NODES:
        raise ConfigError(source, "", f"more than {MAX_NODES} values once aliases are expanded "
                          "(an alias bomb?); not a config file")


_PLAIN_TAGS = {f"tag:yaml.org,2002:{t}" for t in ("str", "int", "float", "bool", "null", "seq", "map", "timestamp")}


def _convert(node: yaml.Node, loader: yaml.SafeLoader, path: tuple[str, ...], lines: Lines, source: str) -> Any:
    lines.setdefault(path, node.start_mark.line + 1)
    if node.tag not in _PLAIN_TAGS:
        raise ConfigError(source, ".".join(path), f"invalid YAML: unsupported tag {node.tag!r}", node.start_mark.line + 1)
    if isinstance(node, yaml.ScalarNode):
        return loader.construct_object(node)
    if isinstance(node, yaml.SequenceNode):
        return [_convert(child, loader, path + (str(i),), lines, source) for i, child in enumerate(node.value)]
    if isinstance(node, yaml.MappingNode):
        out: dict[str, Any] = {}
        for knode, vnode in node.value:
            line = knode.start_mark.line + 1
            where = ".".join(path)
            if knode.tag == "tag:yaml.org,2002:merge":
                raise ConfigError(source, where, "YAML merge keys (<<) are not supported", line)
            if not isinstance(knode, yaml.ScalarNode):
                raise ConfigError(source, where, "keys must be plain names", line)
            key = loader.construct_object(knode)
            if not isinstance(key, str):
                key = str(key)  # e.g. a key written as 1 or yes: reported as unknown by name below
            if key in out:
                raise ConfigError(source, _join(path, key), f"duplicate key (first at line {lines[path + (key,)]})", line)
            lines[path + (key,)] = line
            out[key] = _convert(vnode, loader, path + (key,), lines, source)
            lines[path + (key,)] = line  # the key's line, not the value's
        return out
    raise ConfigError(source, ".".join(path), "unsupported YAML node")


# ---------------------------------------------------------------------------------------------
# Validation


def _join(path: tuple[str, ...], key: str) -> str:
    return ".".join(path + (key,))


def _tname(v: Any) -> str:
    if v is None:
        return "null"
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "a mapping"}.get(type(v), type(v).__name__)


def _hint(name: str, known: Any) -> str:
    known = list(known)
    lower = {k.lower(): k for k in known}
    if isinstance(name, str) and name.lower() in lower and lower[name.lower()] != name:
        return f" (did you mean {lower[name.lower()]!r}?)"
    match = difflib.get_close_matches(str(name), known, n=1, cutoff=0.6)
    if not match:
        match = difflib.get_close_matches(str(name).lower(), list(lower), n=1, cutoff=0.6)
        match = [lower[m] for m in match]
    return f" (did you mean {match[0]!r}?)" if match else ""


class _Ctx:
    def __init__(self, source: str, lines: Lines):
        self.source = source
        self.lines = lines

    def error(self, path: tuple[str, ...], reason: str) -> ConfigError:
        line = None
        for n in range(len(path), -1, -1):
            if path[:n] in self.lines:
                line = self.lines[path[:n]]
                break
        return ConfigError(self.source, ".".join(path), reason, line)


def _number(ctx: _Ctx, path: tuple[str, ...], v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ctx.error(path, f"must be a number, got {_tname(v)} {v!r}")
    try:
        x = float(v)
    except OverflowError:
        raise ctx.error(path, "number too large") from None
    if not math.isfinite(x):
        raise ctx.error(path, f"must be finite, got {v!r}")
    return x


def _check_range(ctx: _Ctx, path: tuple[str, ...], x: float, lo: float | None, hi: float | None, unit: str = "") -> None:
    u = f" {unit}" if unit and unit not in ("1", "bool") else ""
    if lo is not None and hi is not None and not lo <= x <= hi:
        raise ctx.error(path, f"{x:g}{u} is out of range [{lo:g}, {hi:g}]{u}")
    if lo is not None and x < lo:
        raise ctx.error(path, f"{x:g}{u} is below the minimum {lo:g}{u}")
    if hi is not None and x > hi:
        raise ctx.error(path, f"{x:g}{u} is above the maximum {hi:g}{u}")


def _value(ctx: _Ctx, path: tuple[str, ...], tp: Any, v: Any, meta: Mapping[str, Any]) -> Any:
    """Validate one leaf against its annotated type and metadata."""
    optional = False
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        optional = len(args) < len(typing.get_args(tp))
        tp = args[0]
        origin = typing.get_origin(tp)
    if v is None:
        if optional:
            return None
        raise ctx.error(path, "must not be null")
    if tp is bool:
        if not isinstance(v, bool):
            raise ctx.error(path, f"must be true or false, got {_tname(v)} {v!r}")
        return v
    if tp is int:
        if path[-1] == "mode" and isinstance(v, str) and re.fullmatch(r"0?o?[0-7]{1,4}", v):
            v = int(v.replace("o", ""), 8)  # '0660' as a string: octal, like chmod
        if isinstance(v, bool) or not isinstance(v, int):
            raise ctx.error(path, f"must be an integer, got {_tname(v)} {v!r}")
        if path[-1] == "mode" and not 0 <= v <= 0o777:
            raise ctx.error(path, f"{oct(v) if v >= 0 else v} is not a file mode (0o000..0o777)")
        _check_range(ctx, path, v, meta.get("min"), meta.get("max"))
        return v
    if tp is float:
        x = _number(ctx, path, v)
        _check_range(ctx, path, x, meta.get("min"), meta.get("max"))
        return x
    if tp is str:
        if not isinstance(v, str):
            raise ctx.error(path, f"must be a string, got {_tname(v)} {v!r}")
        choices = meta.get("choices")
        if choices and v not in choices:
            raise ctx.error(path, f"must be one of {', '.join(choices)}, got {v!r}{_hint(v, choices)}")
        if not v:
            raise ctx.error(path, "must not be empty")
        return v
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(v, list):
            raise ctx.error(path, f"must be a list, got {_tname(v)} {v!r}")
        if len(args) == 2 and args[1] is Ellipsis:  # tuple[str, ...]
            if not v:
                raise ctx.error(path, "must not be empty")
            return tuple(_value(ctx, path + (str(i),), args[0], item, meta) for i, item in enumerate(v))
        # (min, max) range
        if len(v) != 2:
            raise ctx.error(path, f"must be a [min, max] pair, got {len(v)} values")
        lo, hi = (_number(ctx, path + (str(i),), item) for i, item in enumerate(v))
        if not lo < hi:
            raise ctx.error(path, f"min {lo:g} must be below max {hi:g}")
        return (lo, hi)
    raise TypeError(f"unsupported schema type {tp!r}")  # a bug in the schema, not in the file


def _section(ctx: _Ctx, cls: type, data: Any, path: tuple[str, ...]) -> Any:
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ctx.error(path, f"must be a mapping, got {_tname(data)}")
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in fields(cls)}
    for key in data:
        if key not in known:
            raise ctx.error(path + (key,), f"unknown key{_hint(key, known)}; expected one of: {', '.join(known)}")
    kwargs = {}
    for name, f in known.items():
        if name not in data:
            continue
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            kwargs[name] = _section(ctx, tp, data[name], path + (name,))
        else:
            kwargs[name] = _value(ctx, path + (name,), tp, data[name], f.metadata)
    return cls(**kwargs)


def _check_url(url: str) -> str:
    schemes = ("udpin://", "udpout://", "udp://", "tcpin://", "tcpout://", "tcp://", "serial://", "serial_flowcontrol://")
    if not url.startswith(schemes):
        return f"connection URL {url!r} must start with one of {', '.join(schemes)}"
    if len(url) <= len(url.split("://")[0]) + 3:
        return f"connection URL {url!r} has no address"
    return ""


def _cross_checks(ctx: _Ctx, cfg: Config, data: Mapping[str, Any]) -> None:
    reason = _check_url(cfg.connection.url)
    if reason:
        raise ctx.error(("connection", "url"), reason)
    sock = cfg.socket.path
    if sock is not None:
        if not os.path.isabs(sock):
            raise ctx.error(("socket", "path"), f"{sock!r} must be an absolute path")
        if len(os.fsencode(sock)) > 107:  # sun_path is 108 bytes with the terminating NUL
            raise ctx.error(("socket", "path"), "longer than 107 bytes, the limit of a Unix socket path")
    if cfg.socket.mode & 0o007:  # the socket flies the vehicle: other users must not get in (issue 8)
        raise ctx.error(("socket", "mode"), f"{cfg.socket.mode:#o} gives other users access (world bits "
                                            f"{cfg.socket.mode & 0o007:#o}); use 0o660 or stricter")
    # The failsafe must not fire on a tilt the controller itself is allowed to command.
    tilt_air_deg = math.degrees(cfg.params().tilt_max_air_rad)
    if cfg.failsafe.tilt_max_deg <= tilt_air_deg + 1e-9:
        raise ctx.error(("failsafe", "tilt_max_deg"),
                        f"{cfg.failsafe.tilt_max_deg:g} deg must be above MPC_TILTMAX_AIR {tilt_air_deg:g} deg of "
                        f"profile {cfg.control.profile!r} (the controller may tilt that far)")
    lim = cfg.limits
    if lim.min_altitude_m >= lim.max_altitude_m:
        raise ctx.error(("limits", "min_altitude_m"), f"{lim.min_altitude_m:g} must be below max_altitude_m {lim.max_altitude_m:g}")
    if lim.min_takeoff_alt_m > lim.max_takeoff_alt_m:
        raise ctx.error(("limits", "min_takeoff_alt_m"), f"{lim.min_takeoff_alt_m:g} must not exceed max_takeoff_alt_m {lim.max_takeoff_alt_m:g}")
    if lim.min_acceptance_radius_m > lim.max_acceptance_radius_m:
        raise ctx.error(("limits", "min_acceptance_radius_m"), "must not exceed max_acceptance_radius_m")
    rc = cfg.rc
    if rc.pwm_min >= rc.pwm_max:
        raise ctx.error(("rc", "pwm_min"), f"{rc.pwm_min} must be below pwm_max {rc.pwm_max}")
    chans = {"roll": rc.roll, "pitch": rc.pitch, "throttle": rc.throttle, "yaw": rc.yaw}
    if rc.mode_switch:
        chans["mode_switch"] = rc.mode_switch
    given = data.get("rc") or {}
    seen: dict[int, str] = {}
    for name, ch in chans.items():
        if ch in seen:
            # blame the key the file set (a clash with an untouched default is the file's doing)
            blame, other = (seen[ch], name) if seen[ch] in given and name not in given else (name, seen[ch])
            raise ctx.error(("rc", blame), f"channel {ch} is already used by {other}")
        seen[ch] = name
    if len(rc.mode_switch_modes) > 6:
        raise ctx.error(("rc", "mode_switch_modes"), "at most 6 switch positions")
    if rc.mode_switch_modes != tuple(m.upper() for m in rc.mode_switch_modes):
        raise ctx.error(("rc", "mode_switch_modes"), "mode names are upper case")


# ---------------------------------------------------------------------------------------------
# Profiles


@dataclass(frozen=True)
class _RawProfile:
    source: str
    values: dict[str, Any]
    lines: Lines
    path: tuple[str, ...]  # key path of the profile in its file


def _builtin_profiles() -> dict[str, _RawProfile]:
    """Read daemon/profiles/*.yaml (shipped as package data). One profile per file, named by it."""
    out: dict[str, _RawProfile] = {}
    base = resources.files("daemon") / "profiles"
    for entry in sorted(base.iterdir(), key=lambda e: e.name):
        if not entry.name.endswith(".yaml"):
            continue
        name = entry.name[: -len(".yaml")]
        source = f"daemon/profiles/{entry.name}"
        data, lines = _read_yaml(entry.read_text(encoding="utf-8"), source)
        if not isinstance(data, dict):
            raise ConfigError(source, "", "a profile file must be a mapping of PX4 names")
        out[name] = _RawProfile(source, data, lines, ())
    return out


_BUILTINS: dict[str, _RawProfile] | None = None


def builtin_profile_names() -> tuple[str, ...]:
    return tuple(sorted(_builtins()))


def _builtins() -> dict[str, _RawProfile]:
    global _BUILTINS
    if _BUILTINS is None:
        _BUILTINS = _builtin_profiles()
    return _BUILTINS


def _validate_profile_values(raw: _RawProfile) -> tuple[dict[str, float], str | None, str]:
    ctx = _Ctx(raw.source, raw.lines)
    values: dict[str, float] = {}
    extends = raw.values.get("extends")
    description = raw.values.get("description", "")
    if extends is not None and not isinstance(extends, str):
        raise ctx.error(raw.path + ("extends",), f"must be a profile name, got {_tname(extends)} {extends!r}")
    if not isinstance(description, str):
        raise ctx.error(raw.path + ("description",), f"must be a string, got {_tname(description)}")
    for key, v in raw.values.items():
        if key in PROFILE_META_KEYS:
            continue
        path = raw.path + (key,)
        f = PARAM_FIELDS.get(key)
        if f is None:
            raise ctx.error(path, f"unknown parameter{_hint(key, list(PARAM_FIELDS) + list(PROFILE_META_KEYS))}; "
                            "profile keys are PX4 parameter names (see daemon/control/params.py) or extends/description")
        meta = f.metadata
        if meta["unit"] == "bool" and isinstance(v, bool):
            v = 1.0 if v else 0.0
        x = _number(ctx, path, v)
        if meta["unit"] == "bool" and x not in (0.0, 1.0):
            raise ctx.error(path, f"must be 0 or 1 (or true/false), got {v!r}")
        _check_range(ctx, path, x, meta["min"], meta["max"], meta["unit"])
        values[key] = x
    return values, extends, description


def _resolve_profiles(raws: dict[str, _RawProfile]) -> tuple[dict[str, ControlParams], dict[str, str]]:
    parsed = {name: _validate_profile_values(raw) for name, raw in raws.items()}
    resolved: dict[str, ControlParams] = {}
    descriptions: dict[str, str] = {}

    def resolve(name: str, chain: tuple[str, ...]) -> ControlParams:
        if name in resolved:
            return resolved[name]
        values, parent, description = parsed[name]
        raw = raws[name]
        ctx = _Ctx(raw.source, raw.lines)
        base = ControlParams()
        if parent is not None:
            if parent not in raws:
                raise ctx.error(raw.path + ("extends",), f"unknown profile {parent!r}{_hint(parent, raws)}; "
                                f"known: {', '.join(sorted(raws))}")
            if parent in chain or parent == name:
                cycle = " -> ".join(chain[chain.index(parent):] + (name, parent)) if parent in chain else f"{name} -> {name}"
                raise ctx.error(raw.path + ("extends",), f"extends cycle: {cycle}")
            base = resolve(parent, chain + (name,))
        params = from_px4(values, base)
        _check_profile_consistency(ctx, raw.path, params, values)
        resolved[name] = params
        descriptions[name] = description or (descriptions.get(parent, "") if parent else "")
        return params

    for name in raws:
        resolve(name, ())
    return resolved, descriptions


def _check_profile_consistency(ctx: _Ctx, path: tuple[str, ...], p: ControlParams, own: dict[str, float]) -> None:
    """Relations between parameters that PX4 assumes (the law divides by hover thrust etc.)."""

    def key(*names: str) -> tuple[str, ...]:
        for n in names:
            if n in own:
                return path + (n,)
        return path + (names[0],)

    if not p.thr_min < p.hover_thrust < p.thr_max:
        raise ctx.error(key("MPC_THR_HOVER", "MPC_THR_MIN", "MPC_THR_MAX"),
                        f"needs MPC_THR_MIN < MPC_THR_HOVER < MPC_THR_MAX, got {p.thr_min:g} / "
                        f"{p.hover_thrust:g} / {p.thr_max:g}")


# ---------------------------------------------------------------------------------------------


def _build_config(data: dict[str, Any], source: str, lines: Lines) -> Config:
    ctx = _Ctx(source, lines)
    for key in data:
        if key not in SECTIONS and key != "profiles":
            raise ctx.error((key,), f"unknown section{_hint(key, list(SECTIONS) + ['profiles'])}; "
                            f"expected one of: {', '.join(list(SECTIONS) + ['profiles'])}")
    sections = {name: _section(ctx, cls, data.get(name), (name,)) for name, cls in SECTIONS.items()}

    raws = dict(_builtins())
    user = data.get("profiles")
    if user is not None:
        if not isinstance(user, dict):
            raise ctx.error(("profiles",), f"must be a mapping of profile name -> parameters, got {_tname(user)}")
        for name, body in user.items():
            path = ("profiles", name)
            if not PROFILE_NAME_RE.match(name):
                raise ctx.error(path, "profile names are letters, digits, _ and - (starting with a letter)")
            if body is None:
                body = {}
            if not isinstance(body, dict):
                raise ctx.error(path, f"must be a mapping of PX4 parameter names, got {_tname(body)}")
            # A file's profile may reuse a built-in's name: it replaces it (and may extend nothing
            # but another profile, never itself).
            raws[name] = _RawProfile(source, body, lines, path)
    profiles, descriptions = _resolve_profiles(raws)

    cfg = Config(**sections, profiles=types.MappingProxyType(profiles), source=source,
                 profile_descriptions=types.MappingProxyType(descriptions))
    if cfg.control.profile not in profiles:
        raise ctx.error(("control", "profile"), f"unknown profile {cfg.control.profile!r}"
                        f"{_hint(cfg.control.profile, profiles)}; known: {', '.join(sorted(profiles))}")
    _cross_checks(ctx, cfg, data)
    return cfg


def schema_keys() -> list[str]:
    """Every key path of the schema (sections, nested sections, leaves): for tests and docs."""
    out: list[str] = []

    def walk(cls: type, prefix: str) -> None:
        hints = typing.get_type_hints(cls)
        for f in fields(cls):
            out.append(prefix + f.name)
            if dataclasses.is_dataclass(hints[f.name]):
                walk(hints[f.name], prefix + f.name + ".")

    for name, cls in SECTIONS.items():
        out.append(name)
        walk(cls, name + ".")
    return out


def as_dict(cfg: Config) -> dict[str, Any]:
    """The effective config as plain data (profiles in PX4 units), e.g. for check-config --dump."""
    from daemon.control.params import to_px4

    out: dict[str, Any] = {}
    for name in SECTIONS:
        out[name] = _plain(getattr(cfg, name))
    out["profiles"] = {n: {k: round(v, 6) for k, v in to_px4(p).items()} for n, p in sorted(cfg.profiles.items())}
    return out


def _plain(v: Any) -> Any:
    if dataclasses.is_dataclass(v):
        return {f.name: _plain(getattr(v, f.name)) for f in fields(v)}
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


__all__ = [
    "Config", "ConfigError", "ConnectionConfig", "ControlConfig", "FailsafeConfig", "GeofenceConfig",
    "RcConfig", "LimitsConfig", "SocketConfig", "LogConfig", "load_config", "loads", "load_default",
    "resolve_path", "socket_path", "builtin_profile_names", "schema_keys", "as_dict", "DEFAULT_PATH",
    "ENGAGE_MODES",
]
