"""Replay a flight log through the control law and compare with what was flown.

The law is deterministic (API.md section 1), and the log holds its inputs exactly (state,
ControlInput, dt as doubles, the gains as exact JSON, every set_params/reset with the tick
it preceded). So:

- with the flown gains, the replayed output must equal the logged output to float rounding:
  a determinism check of the law and of the log (``ReplayResult.identical``);
- with other gains it answers "what would these gains have commanded?", open loop: the states
  are the flown ones, not what the new gains would have made the vehicle do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from daemon.control.params import ControlParams, to_px4
from daemon.flightlog import schema, snapshot
from daemon.flightlog.reader import FlightLog, FlightLogError

# |replayed - flown| <= ABS_TOL + REL_TOL * |flown|: "identical to float rounding"
ABS_TOL = 1e-9
REL_TOL = 1e-9


def default_controller(params: ControlParams) -> Any:
    try:
        from daemon.control.controller import PositionController
    except ImportError as exc:  # pragma: no cover - only until daemon.control.controller exists
        raise RuntimeError(f"replay needs daemon.control.controller.PositionController: {exc}") from None
    return PositionController(params)


@dataclass(frozen=True)
class FieldDiff:
    name: str
    max_abs: float  # largest |replayed - flown| over all ticks and axes
    rms: float
    n_differ: int  # ticks where it differs beyond the tolerance
    first_seq: int | None  # first such tick


@dataclass(frozen=True)
class ReplayResult:
    path: str
    n_ticks: int  # ticks in the log
    n_compared: int  # ticks where the law ran (and was re-run)
    duration_s: float
    flown_params: ControlParams | None
    used_params: ControlParams
    same_params: bool  # replayed with exactly the gains that were flown
    param_diffs: tuple[tuple[str, float, float], ...]  # (PX4 name, flown, used)
    diffs: tuple[FieldDiff, ...]  # one per logged output field
    t_s: np.ndarray  # tick times (s since the first tick), for plots
    flown: dict[str, np.ndarray]  # field -> (n, k) as logged
    replayed: dict[str, np.ndarray]  # field -> (n, k) as recomputed
    missing_outputs: int  # ticks with inputs but no logged output (dropped / cut)
    same_law: bool | None = None  # the log was flown by this very control law source (None: unknown)
    ignored_param_changes: int = 0  # gain changes in flight not applied (replayed with other gains)
    missing_ticks: int = 0  # ticks the recorder had to drop (gaps in seq)
    first_gap_seq: int | None = None  # the first missing tick: the law's state diverges there

    @property
    def identical(self) -> bool:
        """No difference beyond rounding, up to the first tick missing from the log (after a
        gap the replayed law has missed an update the flown one made)."""
        return all(d.first_seq is None or (self.first_gap_seq is not None and d.first_seq >= self.first_gap_seq)
                   for d in self.diffs)


def _differs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-row mask: a and b differ beyond rounding (NaN matches NaN only)."""
    nan_a, nan_b = np.isnan(a), np.isnan(b)
    with np.errstate(invalid="ignore"):
        close = np.abs(a - b) <= ABS_TOL + REL_TOL * np.abs(b)
    same = np.where(nan_a | nan_b, nan_a & nan_b, close)
    return ~same.all(axis=1)


def replay(
    flight: FlightLog,
    params: ControlParams | None = None,
    controller_factory: Callable[[ControlParams], Any] | None = None,
) -> ReplayResult:
    """Re-run the law over the log. params None = the flown gains (incl. changes in flight)."""
    flown_params = flight.params
    if params is None and flown_params is None:
        raise ValueError(f"{flight.path}: the log has no gains ({schema.PARAMS_INFO_KEY}); give a profile")
    used = params if params is not None else flown_params
    assert used is not None
    follow_changes = params is None or (params == flown_params)
    ctrl = (controller_factory or default_controller)(used)

    names = [name for name, _, _ in schema.OUTPUT_FIELDS]
    fmt = schema.CONTROL_OUTPUT
    enc = schema.OutputEncoder()
    enc.takeoff_states = list(flight.takeoff_states)  # the log's codes
    packed: list[bytes] = []
    logged_rows: list[int] = []
    missing = 0
    for tick in flight.ticks():
        for kind, payload in flight.actions.get(tick.seq, ()):
            if kind == "params" and follow_changes:
                ctrl.set_params(payload)
            elif kind == "reset":
                ctrl.reset()
            elif kind == "state":
                try:
                    snapshot.restore(ctrl, payload)
                except snapshot.SnapshotError as exc:
                    raise FlightLogError(flight.path, -1, f"tick {tick.seq}: controller state: {exc}") from None
                if not follow_changes:  # what-if gains: the flown state, then the new gains
                    ctrl.set_params(used)
        if tick.inputs is None:
            continue
        out = ctrl.update(tick.state, tick.inputs, tick.dt_s)
        if tick.output_index is None:
            missing += 1
            continue
        # the replayed output in the very representation it was logged in
        row, _ = enc.encode(tick.t_us, tick.seq, out)
        packed.append(fmt.struct.pack(*row))
        logged_rows.append(tick.output_index)

    n_rows = len(logged_rows)
    flown_rec = flight.topic("control_output").records[np.array(logged_rows, dtype=np.int64)]
    mine_rec = np.frombuffer(b"".join(packed), dtype=fmt.dtype())
    seq_arr = flown_rec["seq"].astype(np.int64)
    times = flown_rec["timestamp"].astype(np.int64)
    width = {name: max(1, k) for name, _, k in schema.OUTPUT_FIELDS}
    flown_a = {n: flown_rec[n].astype(float).reshape(n_rows, width[n]) for n in names}
    mine_a = {n: mine_rec[n].astype(float).reshape(n_rows, width[n]) for n in names}
    diffs = []
    for n in names:
        a, b = mine_a[n], flown_a[n]
        if n_rows == 0:
            diffs.append(FieldDiff(n, 0.0, 0.0, 0, None))
            continue
        mask = _differs(a, b)
        with np.errstate(invalid="ignore", over="ignore"):
            d = np.abs(a - b)
        both_nan = np.isnan(a) & np.isnan(b)
        d = np.where(both_nan, 0.0, d)
        d = np.where(np.isnan(d), math.inf, d)  # NaN on one side only: infinitely different
        finite = d[np.isfinite(d)]
        max_abs = float(d.max()) if d.size else 0.0
        with np.errstate(over="ignore"):  # a damaged log may hold absurd values: rms inf, fine
            rms = float(np.sqrt(np.mean(finite**2))) if finite.size else 0.0
        first = int(seq_arr[np.argmax(mask)]) if mask.any() else None
        diffs.append(FieldDiff(n, max_abs, rms, int(mask.sum()), first))

    t_s = (times - times[0]) / 1e6 if len(times) else np.zeros(0)
    all_seq = flight.topic("vehicle_state").records["seq"].astype(np.int64)
    steps = np.diff(all_seq)
    gaps = np.nonzero(steps > 1)[0]
    first_gap = int(all_seq[gaps[0]] + 1) if len(gaps) else None
    missing_ticks = int((steps[gaps] - 1).sum()) if len(gaps) else 0
    vs = flight.topic("vehicle_state").records["timestamp"]
    duration = float((int(vs[-1]) - int(vs[0])) / 1e6) if len(vs) else 0.0
    return ReplayResult(
        path=flight.path,
        n_ticks=flight.n_ticks,
        n_compared=n_rows,
        duration_s=duration,
        flown_params=flown_params,
        used_params=used,
        same_params=params is None or params == flown_params,
        param_diffs=param_diffs(flown_params, used),
        diffs=tuple(diffs),
        t_s=t_s,
        flown=flown_a,
        replayed=mine_a,
        missing_outputs=missing,
        missing_ticks=missing_ticks,
        first_gap_seq=first_gap,
        ignored_param_changes=0 if follow_changes else len(flight.param_changes),
        same_law=(flight.info[schema.LAW_INFO_KEY] == schema.law_fingerprint()) if schema.LAW_INFO_KEY in flight.info else None,
    )


def param_diffs(a: ControlParams | None, b: ControlParams) -> tuple[tuple[str, float, float], ...]:
    if a is None:
        return ()
    pa, pb = to_px4(a), to_px4(b)
    return tuple((k, pa[k], pb[k]) for k in pa if pa[k] != pb[k])


def _g(x: float) -> str:
    return f"{x:.4g}" if math.isfinite(x) else str(x)


def summary(result: ReplayResult, profile_label: str = "flown") -> str:
    """The side-by-side difference summary printed by ``offboardd replay``."""
    lines = [
        f"replay {result.path}: {result.n_ticks} ticks ({result.duration_s:.1f} s), "
        f"law re-run on {result.n_compared}; gains: {profile_label}"
    ]
    if result.same_law is False:
        lines.append("  note: the log was flown by another version of the control law (daemon/control source "
                     "differs): differences are expected, they are the changes to the law")
    if result.ignored_param_changes:
        lines.append(f"  note: {result.ignored_param_changes} gain change(s) made in flight were not applied: "
                     "the replayed gains hold throughout")
    if result.missing_ticks:
        lines.append(f"  note: {result.missing_ticks} ticks missing from the log (recorder overrun), the first at tick "
                     f"{result.first_gap_seq}: the determinism check covers the ticks before it")
    if result.missing_outputs:
        lines.append(f"  note: {result.missing_outputs} ticks had inputs but no logged output (dropped records)")
    if result.param_diffs:
        lines.append("  gains changed (PX4 name: flown -> replayed):")
        lines.extend(f"    {k:<18} {_g(fa):>10} -> {_g(fb)}" for k, fa, fb in result.param_diffs)
    elif not result.same_params:
        lines.append("  gains: same PX4 values as flown")
    differing = [d for d in result.diffs if d.n_differ]
    if differing:
        lines.append(f"  {'output field':<18} {'max |diff|':>11} {'rms diff':>11} {'ticks differ':>13} {'first tick':>11}"
                     "   (inf: NaN on one side only)")
        for d in differing:
            lines.append(
                f"  {d.name:<18} {_g(d.max_abs):>11} {_g(d.rms):>11} "
                f"{d.n_differ:>6}/{result.n_compared:<6} {d.first_seq if d.first_seq is not None else '-':>11}"
            )
        same = [d.name for d in result.diffs if not d.n_differ]
        if same:
            lines.append(f"  unchanged: {', '.join(same)}")
    if result.same_params:
        if result.identical:
            lines.append("result: identical to the flown output (determinism check passed)")
        else:
            lines.append("result: DIFFERS from the flown output with the flown gains (determinism check FAILED)")
    else:
        lines.append(
            "result: " + ("no difference in output" if result.identical else "differences above")
            + " (open loop: the states are the flown ones)"
        )
    return "\n".join(lines)

