"""The topics offboardd writes into its ULog flight logs, and how our types map onto them.

One control tick writes, in this order and with the same ``timestamp`` (tick time, us on the
daemon's monotonic clock) and ``seq`` (tick number within the file):

- ``vehicle_state``   the estimate the law flew on, as received (vehicle timestamp, arrival
                      times of the position and attitude samples, reset counters, armed)
- ``control_input``   dt and the ControlInput (mode, sticks, offboard setpoint, auto task),
                      everything replay needs to rebuild it exactly
- ``control_output``  the ControlOutput: attitude, thrust, setpoints, P/I/D terms per axis,
                      saturation, hover thrust estimate, flags
- ``loop_timing``     jitter, state age, compute time, overruns, log records dropped so far

and, when they happen: ``auto_waypoint`` (the points of a new Waypoints task, one message per
point), ``control_reset`` (the controller was reset before tick ``seq``; also the info key
``offboardd_reset``), and the info key ``offboardd_controller_state`` (the controller's whole
state, see ``snapshot``, restored by replay before tick ``seq``). Supervisor state
changes, mode changes and failsafe events are logged strings ('L' messages:
``"<kind> key=value ..."``). The gains are ULog parameters under their PX4 names (float, for
PX4's tools) and, exactly, as JSON in the info key ``offboardd_params`` (SI field values with
``seq`` = the first tick they apply to), which is what replay uses.

Everything is a double where replay needs the exact value back: replay compares to the bit.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import numpy as np

from daemon.control.params import ControlParams
from daemon.control.types import (
    ControlInput,
    ControlOutput,
    Follow,
    Land,
    Mode,
    OffboardSetpoint,
    Sticks,
    Takeoff,
    VehicleState,
    Waypoints,
)
from daemon.flightlog.ulog import Format

VEHICLE_STATE = Format.of(
    "vehicle_state",
    "uint64_t timestamp;uint32_t seq;double t_vehicle_s;double pos_arrival_s;double att_arrival_s;"
    "double[3] pos_ned;double[3] vel_ned;double[4] q_ned_frd;double yaw_rad;double[3] acc_ned;"
    "int32_t xy_reset_counter;int32_t z_reset_counter;bool armed",
)
CONTROL_INPUT = Format.of(
    "control_input",
    "uint64_t timestamp;uint32_t seq;double dt_s;uint8_t mode;"
    "uint32_t sticks_seq;double[4] sticks;"
    "uint32_t offboard_seq;double[3] ob_pos_ned;double[3] ob_vel_ned;double[3] ob_acc_ned;"
    "double ob_yaw_rad;double ob_yaw_rate_rad_s;bool ob_idle;"
    "uint32_t auto_seq;uint8_t auto_kind;double takeoff_alt_m;"
    "uint16_t wp_count;double wp_cruise_speed_m_s;double wp_acceptance_radius_m;"
    "double[3] follow_target_pos_ned;double[3] follow_target_vel_ned;double[3] follow_offset_ned;"
    "double[3] follow_target_acc_ned",
)
AUTO_WAYPOINT = Format.of(
    "auto_waypoint",
    "uint64_t timestamp;uint32_t auto_seq;uint16_t index;uint16_t count;"
    "double n_m;double e_m;double d_m;double yaw_rad",
)
# ControlOutput fields logged, in order: (attribute, ULog type, array length or 0 for scalar).
# Replay compares exactly these.
OUTPUT_FIELDS: tuple[tuple[str, str, int], ...] = (
    ("q_ned_frd", "double", 4),
    ("roll_rad", "double", 0),
    ("pitch_rad", "double", 0),
    ("yaw_rad", "double", 0),
    ("yaw_rate_sp_rad_s", "double", 0),
    ("thrust", "double", 0),
    ("thrust_ned", "double", 3),
    ("acc_sp_ned", "double", 3),
    ("vel_sp_ned", "double", 3),
    ("pos_sp_ned", "double", 3),
    ("term_p", "double", 3),
    ("term_i", "double", 3),
    ("term_d", "double", 3),
    ("hover_thrust", "double", 0),
    ("takeoff_state", "uint8_t", 0),  # code into the info key takeoff_state_names
    ("saturated_xy", "bool", 0),
    ("saturated_z", "bool", 0),
    ("input_valid", "bool", 0),
    ("failsafe_setpoint", "bool", 0),
    ("landed", "bool", 0),
    ("auto_done", "bool", 0),
)
CONTROL_OUTPUT = Format.of(
    "control_output",
    "uint64_t timestamp;uint32_t seq;"
    + ";".join(f"{t}[{n}] {name}" if n else f"{t} {name}" for name, t, n in OUTPUT_FIELDS),
)
LOOP_TIMING = Format.of(
    "loop_timing",
    "uint64_t timestamp;uint32_t seq;double dt_s;double jitter_s;double state_age_s;double compute_s;"
    "uint32_t overruns;uint32_t log_dropped",
)
CONTROL_RESET = Format.of("control_reset", "uint64_t timestamp;uint32_t seq")

TOPICS = (VEHICLE_STATE, CONTROL_INPUT, CONTROL_OUTPUT, LOOP_TIMING, AUTO_WAYPOINT, CONTROL_RESET)

MODE_NAMES = tuple(m.value for m in Mode)
AUTO_KINDS = ("none", "takeoff", "land", "waypoints", "follow")
TAKEOFF_STATES = ("disarmed", "spoolup", "ready_for_takeoff", "rampup", "flight")
PARAMS_INFO_KEY = "offboardd_params"
STATE_INFO_KEY = "offboardd_controller_state"  # {"seq": N, "class": ..., "state": ...}
RESET_INFO_KEY = "offboardd_reset"  # {"seq": N}

_NAN3 = (math.nan,) * 3


LAW_INFO_KEY = "control_law_sha256"
_law_hash: str | None = None


def law_fingerprint() -> str:
    """sha256 of the control law's source (daemon/control/*.py): a log flown by another
    version of the law is not expected to replay identically, and replay says so."""
    global _law_hash
    if _law_hash is None:
        import hashlib
        from pathlib import Path

        import daemon.control

        h = hashlib.sha256()
        for f in sorted(Path(daemon.control.__file__).parent.glob("*.py")):
            h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
        _law_hash = h.hexdigest()
    return _law_hash


def us(t_s: float) -> int:
    """Seconds on the monotonic clock -> ULog microseconds (never negative)."""
    return max(0, int(round(t_s * 1e6)))


def vec(a: Any, n: int) -> tuple[float, ...]:
    """An array-like of n numbers as a tuple of floats (raises ValueError on a wrong shape)."""
    if type(a) is np.ndarray and a.dtype == np.float64 and a.shape == (n,):
        return tuple(a.tolist())  # the common case, and the fast one (record_tick runs per tick)
    values = tuple(float(x) for x in np.asarray(a, dtype=float).reshape(-1))
    if len(values) != n:
        raise ValueError(f"expected {n} values, got {len(values)}")
    return values


# --------------------------------------------------------------------------------------------
# parameters


def params_json(params: ControlParams, seq: int) -> str:
    """Exact (SI) field values; repr of a float round-trips, so replay gets the very gains."""
    values = {f.name: getattr(params, f.name) for f in dataclasses.fields(params)}
    return json.dumps({"seq": seq, "params": values}, sort_keys=True)


def params_from_json(text: str) -> tuple[int, ControlParams]:
    """Inverse of params_json. Unknown fields (a newer log) are ignored; missing ones default."""
    obj = json.loads(text)
    known = {f.name for f in dataclasses.fields(ControlParams)}
    values = {k: float(v) for k, v in obj["params"].items() if k in known}
    return int(obj["seq"]), ControlParams(**values)


# --------------------------------------------------------------------------------------------
# encoding (recorder side)


def encode_state(ts_us: int, seq: int, s: VehicleState, pos_arrival_s: float, att_arrival_s: float) -> tuple:
    return (
        ts_us,
        seq,
        float(s.t_s),
        float(pos_arrival_s),
        float(att_arrival_s),
        *vec(s.pos_ned, 3),
        *vec(s.vel_ned, 3),
        *vec(s.q_ned_frd, 4),
        float(s.yaw_rad),
        *vec(s.acc_ned, 3),
        int(s.xy_reset_counter),
        int(s.z_reset_counter),
        bool(s.armed),
    )


class InputEncoder:
    """Turns ControlInputs into control_input rows, numbering each sticks/offboard/auto object.

    A component's ``*_seq`` changes whenever the object or its values change (0 = None), so
    that replay can rebuild one object per seq: a controller that compares setpoints by
    identity or by value sees the same thing on replay as it did in flight.
    """

    def __init__(self) -> None:
        self._next = 1
        self._last: dict[str, tuple[Any, tuple, int]] = {}

    def _seq(self, slot: str, obj: Any, values: tuple) -> int:
        if obj is None:
            self._last.pop(slot, None)
            return 0
        last = self._last.get(slot)
        if last is not None and last[0] is obj:
            # frozen and holding only tuples/floats: the same object has the same values
            if isinstance(obj, (Sticks, Takeoff, Land, Waypoints)):
                return last[2]
            # may hold numpy arrays, mutable in place: compare values (repr: NaN == NaN)
            if repr(last[1]) == repr(values):
                return last[2]
        seq = self._next
        self._next += 1
        self._last[slot] = (obj, values, seq)
        return seq

    def encode(self, ts_us: int, seq: int, dt_s: float, inp: ControlInput) -> tuple[tuple, list[tuple]]:
        """-> (control_input row, auto_waypoint rows to write first: non-empty for a new task)."""
        sticks = inp.sticks
        st_vals = (
            (float(sticks.roll), float(sticks.pitch), float(sticks.yaw), float(sticks.throttle))
            if sticks is not None
            else (math.nan,) * 4
        )
        sticks_seq = self._seq("sticks", sticks, st_vals)

        ob = inp.offboard
        if ob is not None:
            ob_vals = (
                *vec(ob.pos_ned, 3),
                *vec(ob.vel_ned, 3),
                *vec(ob.acc_ned, 3),
                float(ob.yaw_rad),
                float(ob.yaw_rate_rad_s),
                bool(ob.idle),
            )
        else:
            ob_vals = (*_NAN3, *_NAN3, *_NAN3, math.nan, math.nan, False)
        ob_seq = self._seq("offboard", ob, ob_vals)

        task = inp.auto
        kind = 0
        alt = math.nan
        wp = (0, math.nan, math.nan)
        fol = (*_NAN3, *_NAN3, *_NAN3, *_NAN3)
        points: tuple = ()
        if isinstance(task, Takeoff):
            kind, alt = 1, float(task.alt_m)
        elif isinstance(task, Land):
            kind = 2
        elif isinstance(task, Waypoints):
            kind = 3
            points = tuple(vec(p, 4) for p in task.points_ned_yaw)
            if len(points) > 0xFFFF:
                raise ValueError(f"{len(points)} waypoints: at most 65535 can be logged")
            wp = (len(points), float(task.cruise_speed_m_s), float(task.acceptance_radius_m))
        elif isinstance(task, Follow):
            kind = 4
            fol = (*vec(task.target_pos_ned, 3), *vec(task.target_vel_ned, 3), *vec(task.offset_ned, 3), *vec(task.target_acc_ned, 3))
        elif task is not None:
            raise ValueError(f"unknown auto task type {type(task).__name__}")
        prev = self._last.get("auto")
        auto_seq = self._seq("auto", task, (kind, alt, wp, fol, points))
        wp_rows: list[tuple] = []
        if kind == 3 and (prev is None or prev[2] != auto_seq):
            wp_rows = [(ts_us, auto_seq, i, len(points), *p) for i, p in enumerate(points)]

        row = (
            ts_us,
            seq,
            float(dt_s),
            MODE_NAMES.index(inp.mode.value),
            sticks_seq,
            *st_vals,
            ob_seq,
            *ob_vals,
            auto_seq,
            kind,
            alt,
            *wp,
            *fol,
        )
        return row, wp_rows


class OutputEncoder:
    def __init__(self) -> None:
        self.takeoff_states: list[str] = list(TAKEOFF_STATES)

    def encode(self, ts_us: int, seq: int, out: ControlOutput) -> tuple[tuple, bool]:
        """-> (control_output row, True if takeoff_state_names grew and must be re-logged).

        The row is written out field by field in OUTPUT_FIELDS' order (checked at import by
        ``_check_output_order``) rather than by a loop over OUTPUT_FIELDS: this runs on every
        tick, and the loop's per-field dispatch was most of its cost."""
        v = out.takeoff_state
        names = self.takeoff_states
        grew = False
        if v not in names:
            if len(names) >= 255:
                raise ValueError("more than 255 takeoff states")
            names.append(str(v))
            grew = True
        row = (
            ts_us, seq,
            *vec(out.q_ned_frd, 4),
            float(out.roll_rad), float(out.pitch_rad), float(out.yaw_rad), float(out.yaw_rate_sp_rad_s), float(out.thrust),
            *vec(out.thrust_ned, 3), *vec(out.acc_sp_ned, 3), *vec(out.vel_sp_ned, 3), *vec(out.pos_sp_ned, 3),
            *vec(out.term_p, 3), *vec(out.term_i, 3), *vec(out.term_d, 3),
            float(out.hover_thrust),
            names.index(v),
            bool(out.saturated_xy), bool(out.saturated_z), bool(out.input_valid), bool(out.failsafe_setpoint),
            bool(out.landed), bool(out.auto_done),
        )
        return row, grew


# the order OutputEncoder.encode writes the fields in (with their types and sizes)
_ENCODE_ORDER = (
    ("q_ned_frd", "double", 4), ("roll_rad", "double", 0), ("pitch_rad", "double", 0), ("yaw_rad", "double", 0),
    ("yaw_rate_sp_rad_s", "double", 0), ("thrust", "double", 0), ("thrust_ned", "double", 3), ("acc_sp_ned", "double", 3),
    ("vel_sp_ned", "double", 3), ("pos_sp_ned", "double", 3), ("term_p", "double", 3), ("term_i", "double", 3),
    ("term_d", "double", 3), ("hover_thrust", "double", 0), ("takeoff_state", "uint8_t", 0), ("saturated_xy", "bool", 0),
    ("saturated_z", "bool", 0), ("input_valid", "bool", 0), ("failsafe_setpoint", "bool", 0), ("landed", "bool", 0),
    ("auto_done", "bool", 0),
)


def _check_output_order() -> None:
    if OUTPUT_FIELDS != _ENCODE_ORDER:
        raise RuntimeError("schema.OUTPUT_FIELDS changed: update OutputEncoder.encode and _ENCODE_ORDER to match")


_check_output_order()


# --------------------------------------------------------------------------------------------
# decoding (replay side): rows of the structured arrays from ulog.read_ulog


def decode_state(r: np.void) -> VehicleState:
    return VehicleState(
        t_s=float(r["t_vehicle_s"]),
        pos_ned=np.array(r["pos_ned"], dtype=float),
        vel_ned=np.array(r["vel_ned"], dtype=float),
        q_ned_frd=np.array(r["q_ned_frd"], dtype=float),
        yaw_rad=float(r["yaw_rad"]),
        armed=bool(r["armed"]),
        xy_reset_counter=int(r["xy_reset_counter"]),
        z_reset_counter=int(r["z_reset_counter"]),
        acc_ned=np.array(r["acc_ned"], dtype=float),
    )


class InputDecoder:
    """Rebuilds ControlInputs from control_input rows: one object per logged component seq."""

    def __init__(self, mode_names: tuple[str, ...], waypoints: dict[int, list[tuple[float, ...]]]) -> None:
        self._modes = [Mode(name) for name in mode_names]
        self._waypoints = waypoints
        self._cache: dict[str, tuple[int, Any]] = {}

    def _get(self, slot: str, seq: int, build: Any) -> Any:
        if seq == 0:
            return None
        hit = self._cache.get(slot)
        if hit is not None and hit[0] == seq:
            return hit[1]
        obj = build()
        self._cache[slot] = (seq, obj)
        return obj

    def decode(self, r: np.void) -> tuple[ControlInput, float]:
        code = int(r["mode"])
        if code >= len(self._modes):
            raise ValueError(f"mode code {code} not in mode_names")
        sticks = self._get("sticks", int(r["sticks_seq"]), lambda: Sticks(*(float(x) for x in r["sticks"])))
        offboard = self._get(
            "offboard",
            int(r["offboard_seq"]),
            lambda: OffboardSetpoint(
                pos_ned=np.array(r["ob_pos_ned"], dtype=float),
                vel_ned=np.array(r["ob_vel_ned"], dtype=float),
                acc_ned=np.array(r["ob_acc_ned"], dtype=float),
                yaw_rad=float(r["ob_yaw_rad"]),
                yaw_rate_rad_s=float(r["ob_yaw_rate_rad_s"]),
                idle=bool(r["ob_idle"]),
            ),
        )
        auto_seq = int(r["auto_seq"])
        task = self._get("auto", auto_seq, lambda: self._task(r, auto_seq))
        return ControlInput(mode=self._modes[code], sticks=sticks, offboard=offboard, auto=task), float(r["dt_s"])

    def _task(self, r: np.void, auto_seq: int) -> Any:
        kind = AUTO_KINDS[int(r["auto_kind"])] if int(r["auto_kind"]) < len(AUTO_KINDS) else "?"
        if kind == "takeoff":
            return Takeoff(float(r["takeoff_alt_m"]))
        if kind == "land":
            return Land()
        if kind == "waypoints":
            pts = self._waypoints.get(auto_seq)
            if pts is None or len(pts) != int(r["wp_count"]):
                raise ValueError(f"waypoints of auto task {auto_seq} missing from the log")
            return Waypoints(
                tuple(tuple(p) for p in pts),
                float(r["wp_cruise_speed_m_s"]),
                float(r["wp_acceptance_radius_m"]),
            )
        if kind == "follow":
            return Follow(
                np.array(r["follow_target_pos_ned"], dtype=float),
                np.array(r["follow_target_vel_ned"], dtype=float),
                np.array(r["follow_offset_ned"], dtype=float),
                np.array(r["follow_target_acc_ned"] if "follow_target_acc_ned" in (r.dtype.names or ()) else (math.nan,) * 3, dtype=float),  # absent in older logs
            )
        raise ValueError(f"auto task {auto_seq}: unknown kind code {int(r['auto_kind'])}")

