"""What became of a command: the daemon judges each tracked command's outcome, the client asks.

A command that starts something on the vehicle (takeoff, engage, land, goto, waypoints,
release) is accepted with an id; from then on every control tick the service builds a
``View`` of what it sees and ``judge`` moves the command from pending to succeeded or failed,
with the reason in words a person at the keyboard understands. Pure functions on frozen
dataclasses, no clock of their own (``now_s`` is passed in): tested with a fake clock.

Success, per command (the issue's words: "engaged and climbing; landed and disarmed; arrived;
released"):
  engage     the supervisor is engaged (OFFBOARD confirmed by the heartbeat)
  takeoff    engaged and the estimate CLIMB_CONFIRM_M above where the takeoff began (or the
             takeoff task done)
  land       disarmed (PX4 disarms once its land detector says landed)
  goto, waypoints  the task this command set is done (arrived within the acceptance radius)
  release    no longer commanding and PX4 shows Hold (or the vehicle is disarmed)
Failure: a failsafe, an engage that failed (arm or OFFBOARD refused: PX4's reason), the vehicle
taken over or disconnected, or another command replacing this one's setpoint source.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

TRACKED = frozenset({"takeoff", "engage", "land", "goto", "waypoints", "release"})
PENDING, SUCCEEDED, FAILED = "pending", "succeeded", "failed"
CLIMB_CONFIRM_M = 0.5  # "climbing": this far above the take-off start, by the estimate
PX4_LAND_GRACE_S = 3.0  # a PX4 Land must show in the (1 Hz) heartbeat within this


@dataclass(frozen=True)
class View:
    """What the service sees this tick (plain values, built by the app)."""

    state: str  # supervisor state value
    mode: str | None  # our mode (AUTO, OFFBOARD, ...)
    connected: bool
    armed: bool
    flight_mode: str
    pos_d: float  # estimate, NED down (NaN when unknown)
    source_owner: int | None  # id of the command whose setpoint source is flown now
    auto_done: bool  # the current auto task is done
    commanding: bool
    fallback_pending: bool  # a Hold/Land we commanded is not confirmed yet
    failsafe_t_s: float | None = None  # when the last failsafe fired
    failsafe: str = ""  # its text, e.g. "position stale -> Hold"
    engage_failure_t_s: float | None = None
    engage_failure: str = ""
    released_by: str | None = None
    src_kind: str | None = None


@dataclass(frozen=True)
class Tracked:
    id: int
    cmd: str
    started_s: float
    start_d: float = math.nan  # the estimate's down position when accepted
    target: str = ""  # words for the progress line, e.g. "3.0 m" or "(5, 0, -3)"
    via_px4: bool = False  # land/hold handed to PX4 (not engaged): judged by PX4's mode
    outcome: str = PENDING
    reason: str = ""
    progress: str = "accepted"
    done_s: float | None = None

    def as_dict(self, now_s: float) -> dict[str, Any]:
        end = self.done_s if self.done_s is not None else now_s
        return {"id": self.id, "cmd": self.cmd, "outcome": self.outcome, "reason": self.reason,
                "progress": self.progress, "elapsed_s": end - self.started_s}


def _done(tr: Tracked, outcome: str, reason: str, now_s: float) -> Tracked:
    return replace(tr, outcome=outcome, reason=reason, done_s=now_s, progress=reason)


def _after(t: float | None, tr: Tracked) -> bool:
    return t is not None and t >= tr.started_s


def judge(tr: Tracked, v: View, now_s: float) -> Tracked:
    """One tick: the command's outcome so far (unchanged once decided)."""
    if tr.outcome != PENDING:
        return tr
    climb = tr.start_d - v.pos_d if math.isfinite(tr.start_d) and math.isfinite(v.pos_d) else math.nan
    cmd = tr.cmd

    # success first: a land that ends disarmed is a success even though disarming releases us
    if cmd == "land" and not v.armed and v.connected:
        return _done(tr, SUCCEEDED, "landed and disarmed", now_s)
    if cmd == "release" and not v.commanding and not v.fallback_pending and (v.flight_mode == "HOLD" or not v.armed):
        return _done(tr, SUCCEEDED, "released: PX4 in Hold" if v.armed else "released (disarmed)", now_s)
    if cmd == "engage" and v.state == "engaged":
        return _done(tr, SUCCEEDED, f"engaged {v.mode or ''}".rstrip(), now_s)
    if cmd == "takeoff" and v.state == "engaged" and v.source_owner == tr.id and (
            v.auto_done or (math.isfinite(climb) and climb >= CLIMB_CONFIRM_M)):
        return _done(tr, SUCCEEDED, f"engaged and climbing ({climb:.1f} m up, target {tr.target})", now_s)
    if cmd in ("goto", "waypoints") and v.source_owner == tr.id and v.auto_done and v.commanding:
        return _done(tr, SUCCEEDED, f"arrived at {tr.target}", now_s)

    # failures
    if not v.connected:
        return _done(tr, FAILED, "vehicle disconnected", now_s)
    if _after(v.failsafe_t_s, tr):
        return _done(tr, FAILED, f"failsafe: {v.failsafe}", now_s)
    if cmd in ("engage", "takeoff") and _after(v.engage_failure_t_s, tr):
        return _done(tr, FAILED, v.engage_failure, now_s)
    if tr.via_px4:
        if now_s - tr.started_s > PX4_LAND_GRACE_S and v.flight_mode != "LAND":
            return _done(tr, FAILED, f"PX4 is not landing (flight mode {v.flight_mode})", now_s)
        return replace(tr, progress=f"PX4 landing ({v.flight_mode})")
    if cmd != "release" and v.state in ("released", "standby"):
        if v.state == "released":
            return _done(tr, FAILED, f"released by {v.released_by or 'someone else'}", now_s)
        return _done(tr, FAILED, "no longer engaged (standby)", now_s)
    if cmd in ("takeoff", "land", "goto", "waypoints") and v.source_owner is not None and v.source_owner != tr.id:
        return _done(tr, FAILED, f"superseded by command {v.source_owner} ({v.src_kind})", now_s)
    return replace(tr, progress=_progress(tr, v, climb))


def _progress(tr: Tracked, v: View, climb: float) -> str:
    if v.state == "engaging":
        return "engaging: " + ("arming" if not v.armed else "waiting for OFFBOARD")
    if tr.cmd == "takeoff":
        return f"climbing {climb:.1f} m of {tr.target}" if math.isfinite(climb) else "climbing"
    if tr.cmd == "land":
        return f"descending, {-v.pos_d:.1f} m above the origin" if math.isfinite(v.pos_d) else "descending"
    if tr.cmd in ("goto", "waypoints"):
        return f"flying to {tr.target}"
    if tr.cmd == "release":
        return f"waiting for PX4's Hold (flight mode {v.flight_mode})"
    return v.state


# --- a bounded record of recent commands -----------------------------------------------------

KEEP = 32


@dataclass(frozen=True)
class Book:
    """The recent tracked commands (newest last), and the next id."""

    items: tuple[Tracked, ...] = ()
    next_id: int = 1

    def add(self, tr: Tracked) -> "Book":
        return Book((self.items + (tr,))[-KEEP:], max(self.next_id, tr.id + 1))

    def get(self, cid: int) -> Tracked | None:
        return next((t for t in self.items if t.id == cid), None)

    def pending(self) -> tuple[Tracked, ...]:
        return tuple(t for t in self.items if t.outcome == PENDING)

    def judge_all(self, v: View, now_s: float) -> tuple["Book", tuple[Tracked, ...]]:
        """Judge every pending command; returns the new book and the ones decided just now."""
        if not any(t.outcome == PENDING for t in self.items):
            return self, ()
        out, decided = [], []
        for t in self.items:
            n = judge(t, v, now_s)
            if n.outcome != t.outcome:
                decided.append(n)
            out.append(n)
        return Book(tuple(out), self.next_id), tuple(decided)
