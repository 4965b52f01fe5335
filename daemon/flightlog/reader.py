"""Read an offboardd flight log back: typed ticks for replay, columns and events for plots.

``load_flight(path)`` parses the ULog with our own reader (``ulog.read_ulog``; no pyulog
needed) and checks that it is an offboardd log. Any problem raises ``FlightLogError`` (a
``ULogError``, i.e. ValueError) whose message names the file and the byte offset (or tick)
of what is wrong; the CLIs turn it into exit status 65.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np

from daemon.control.params import ControlParams
from daemon.control.types import ControlInput, Mode, VehicleState
from daemon.flightlog import schema
from daemon.flightlog.snapshot import checksum
from daemon.flightlog.ulog import Topic, ULogError, ULogFile, read_ulog

REQUIRED = ("vehicle_state", "control_input", "control_output", "loop_timing")


class FlightLogError(ULogError):
    """Not a usable offboardd flight log (also raised for ULog-level corruption)."""


@dataclass(frozen=True)
class Event:
    t_us: int
    level: int  # 0..7, syslog numbering (4 = warning)
    kind: str  # first word: supervisor, failsafe, vehicle_mode, params_changed, ...
    fields: dict[str, str]
    text: str


@dataclass(frozen=True)
class Tick:
    seq: int
    t_us: int
    state: VehicleState
    inputs: ControlInput | None  # None: the law did not run this tick (standby)
    dt_s: float
    output: np.void | None  # the logged control_output row (fields as schema.OUTPUT_FIELDS)
    output_index: int | None = None  # its row in topic("control_output").records


@dataclass
class FlightLog:
    path: str
    ulog: ULogFile
    params: ControlParams | None  # gains at the start of the file (exact)
    param_changes: dict[int, ControlParams]  # seq -> gains applied from that tick on
    resets: set[int]  # seqs before which the controller was reset
    events: list[Event]
    takeoff_states: list[str]
    mode_names: tuple[str, ...]
    waypoints: dict[int, list[tuple[float, ...]]] = field(default_factory=dict)
    # what happened to the controller before tick seq, in the order it happened:
    # ("params", ControlParams) | ("reset", None) | ("state", snapshot dict)
    actions: dict[int, list[tuple[str, Any]]] = field(default_factory=dict)

    def topic(self, name: str) -> Topic:
        return self.ulog.topics[name]

    @property
    def n_ticks(self) -> int:
        return len(self.topic("vehicle_state"))

    @property
    def info(self) -> dict[str, Any]:
        return self.ulog.info

    def ticks(self) -> Iterator[Tick]:
        """Every tick in order, with the state, inputs and dt rebuilt exactly as flown."""
        vs = self.topic("vehicle_state").records
        ci = self.topic("control_input").records
        co = self.topic("control_output").records
        ci_at = {int(s): i for i, s in enumerate(ci["seq"])}
        co_at = {int(s): i for i, s in enumerate(co["seq"])}
        decoder = schema.InputDecoder(self.mode_names, self.waypoints)
        for r in vs:
            seq = int(r["seq"])
            inputs, dt = None, float("nan")
            i = ci_at.get(seq)
            try:
                if i is not None:
                    inputs, dt = decoder.decode(ci[i])
                state = schema.decode_state(r)
            except (ValueError, IndexError, KeyError) as exc:
                raise FlightLogError(self.path, -1, f"tick {seq}: {exc}") from None
            j = co_at.get(seq)
            yield Tick(seq, int(r["timestamp"]), state, inputs, dt, co[j] if j is not None else None, j)


_KV = re.compile(r'(\w+)=("[^"]*"|\S+)')


def parse_event(text: str) -> tuple[str, dict[str, str]]:
    kind, _, rest = text.partition(" ")
    return kind, {k: v.strip('"') for k, v in _KV.findall(rest)}


def load_flight(path: str | os.PathLike, allow_truncated: bool = False) -> FlightLog:
    path = os.fspath(path)
    try:
        u = read_ulog(path, allow_truncated=allow_truncated)
    except FlightLogError:
        raise
    except ULogError as exc:
        raise FlightLogError(exc.path, exc.offset, exc.reason, exc.truncated) from None
    missing = [t for t in REQUIRED if t not in u.topics]
    if missing:
        raise FlightLogError(path, -1, f"not an offboardd flight log: no topic {', '.join(missing)}")
    for t in REQUIRED:
        fmt_have, fmt_want = u.formats[t], next(f for f in schema.TOPICS if f.name == t)
        if fmt_have.fields != fmt_want.fields:
            raise FlightLogError(path, -1, f"topic {t}: written by a different offboardd version (format differs)")

    params: ControlParams | None = None
    changes: dict[int, ControlParams] = {}
    timeline: list[tuple[int, int, str, Any]] = []  # (file offset, seq, kind, payload)
    for k, (off, text) in enumerate(u.info_all.get(schema.PARAMS_INFO_KEY, [])):
        try:
            seq, p = schema.params_from_json(text)
        except (ValueError, KeyError, TypeError) as exc:
            raise FlightLogError(path, off, f"bad {schema.PARAMS_INFO_KEY} info: {exc}") from None
        if k == 0:
            params = p
        else:
            changes[seq] = p
            timeline.append((off, seq, "params", p))
    for key, kind in ((schema.RESET_INFO_KEY, "reset"), (schema.STATE_INFO_KEY, "state")):
        for off, text in u.info_all.get(key, []):
            try:
                obj = json.loads(text)
                seq = int(obj.pop("seq"))
                if kind == "state" and obj.pop("sha256", None) != checksum(obj):
                    raise ValueError("checksum mismatch (damaged)")
            except (ValueError, KeyError, TypeError, AttributeError) as exc:
                raise FlightLogError(path, off, f"bad {key} info: {exc}") from None
            timeline.append((off, seq, kind, obj if kind == "state" else None))
    actions: dict[int, list[tuple[str, Any]]] = {}
    for _, seq, kind, payload in sorted(timeline, key=lambda e: e[0]):
        actions.setdefault(seq, []).append((kind, payload))

    modes = tuple(str(u.info.get("mode_names", ",".join(schema.MODE_NAMES))).split(","))
    known_modes = {m.value for m in Mode}
    bad_modes = [m for m in modes if m not in known_modes]
    if bad_modes:
        raise FlightLogError(path, -1, f"info mode_names: unknown mode {bad_modes[0]!r} (corrupt, or a newer offboardd)")
    takeoff_states = str(u.info.get("takeoff_state_names", ",".join(schema.TAKEOFF_STATES))).split(",")

    waypoints: dict[int, list[tuple[float, ...]]] = {}
    wp = u.topics.get("auto_waypoint")
    if wp is not None:
        for r in wp.records:
            pts = waypoints.setdefault(int(r["auto_seq"]), [])
            if int(r["index"]) == len(pts):
                pts.append((float(r["n_m"]), float(r["e_m"]), float(r["d_m"]), float(r["yaw_rad"])))

    resets = set()
    if "control_reset" in u.topics:
        resets = {int(s) for s in u.topics["control_reset"].records["seq"]}

    events = []
    for m in u.messages:
        kind, fields = parse_event(m.text)
        events.append(Event(m.timestamp_us, m.level, kind, fields, m.text))

    seqs = u.topics["vehicle_state"].records["seq"]
    if len(seqs) and np.any(np.diff(seqs.astype(np.int64)) <= 0):
        bad = int(np.argmax(np.diff(seqs.astype(np.int64)) <= 0)) + 1
        raise FlightLogError(path, -1, f"vehicle_state message {bad}: tick numbers not increasing (corrupt)")

    return FlightLog(
        path=path,
        ulog=u,
        params=params,
        param_changes=changes,
        resets=resets,
        events=events,
        takeoff_states=takeoff_states,
        mode_names=modes,
        waypoints=waypoints,
        actions=actions,
    )
