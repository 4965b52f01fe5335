"""FlightRecorder: ULog flight logs written off the control loop.

Use (from the control task; every call returns at once and never raises)::

    rec = from_log_config(cfg.log)  # None when log.flight_log_dir is not set, else:
    rec = FlightRecorder("/var/log/offboardd", max_files=50, max_total_bytes=2_000_000_000)
    rec.start_flight(params, {"profile": "sim", "vehicle": "sihsim_quadx"}, controller)  # engage
    # each tick, after controller.update():
    rec.record_tick(t_mono_s, state, inputs, dt_s, output,
                    TickTiming(jitter_s=..., state_age_s=..., compute_s=...,
                               pos_arrival_s=..., att_arrival_s=...),
                    vehicle_mode="OFFBOARD")
    rec.event("supervisor", state="engaged", prev="standby")    # a logged string
    rec.event("failsafe", reason="position_stale", age_s=0.41)  # marked in plots
    rec.params_changed(t_mono_s, new_params)   # after controller.set_params(new_params)
    rec.controller_reset(t_mono_s)             # after controller.reset()
    rec.controller_state(t_mono_s, controller) # after any other change (restart in the air)
    rec.end_flight()                           # release / landed
    rec.close()                                # at shutdown (waits up to timeout_s)

Times (``t_mono_s``) are seconds on the recorder's ``clock`` (``time.monotonic`` by default,
the same clock as asyncio's loop.time()): the file header takes its start time from it at
``start_flight``, and ULog tools measure the log's duration from there.

For replay to reproduce a flight exactly, pass the controller to ``start_flight`` (its state
is stored in the file: see ``snapshot``) and report every change made to it other than by
``update`` while a file is open: ``params_changed``, ``controller_reset``, ``controller_state``.

How it never stalls the loop: each call packs its record into bytes on the caller (tens of
microseconds, see bench/flightlog_record.py) and puts them on an unbounded SimpleQueue whose
length we bound ourselves: beyond ``queue_max`` tick records are dropped and counted (the
count is logged in ``loop_timing.log_dropped`` and as a ULog dropout), so a stalled disk
costs log data, not control ticks. A background thread writes the file. If opening or
writing fails (disk full, I/O error) that is reported once per flight with structlog
(``flight_log_failed``) and that flight's log stops; the next ``start_flight`` tries again.

Files: ``offboardd-YYYYmmdd-HHMMSS-NNN[-standby].ulg`` in ``directory``. Before a file is
opened, and while it grows, the oldest of these files are deleted so that at most
``max_files`` remain (0 = no limit) and their total size stays under ``max_total_bytes``
(None = no limit). A file that alone
exceeds ``max_total_bytes`` stops growing (``flight_log_size_limit``).

With ``log_standby=True`` ticks recorded outside a flight go to a ``-standby`` file (opened
at the first such tick, closed by ``start_flight``).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import queue
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Callable, Mapping

import structlog

from daemon import __version__
from daemon.control.params import ControlParams, to_px4
from daemon.control.types import ControlInput, ControlOutput, VehicleState
from daemon.flightlog import schema, snapshot, ulog

FILE_RE = re.compile(r"^offboardd-\d{8}-\d{6}-\d{3}(-standby)?\.ulg$")
_SYNC_EVERY_S = 1.0  # sync message + flush: a crash loses at most about this much
_BATCH_S = 0.1  # the writer drains the queue in batches: ~10 wake-ups a second, not one per tick


@dataclass(frozen=True)
class TickTiming:
    """Loop timing of one tick (seconds; NaN = not measured)."""

    jitter_s: float = math.nan  # tick start - its scheduled time
    state_age_s: float = math.nan  # tick time - arrival of the newest state sample used
    compute_s: float = math.nan  # time spent in controller.update()
    pos_arrival_s: float = math.nan  # monotonic arrival time of the position sample
    att_arrival_s: float = math.nan  # monotonic arrival time of the attitude sample
    overruns: int = 0  # ticks missed so far


@dataclass(frozen=True)
class RecorderStatus:
    path: str | None  # file being written (None between flights)
    flight: bool  # an engaged-flight file is open
    failed: bool  # the current file failed and stopped
    dropped: int  # tick records dropped so far (queue full or write failure)
    queued: int


def _level(kind: str) -> str:
    if kind.startswith("failsafe") or kind.startswith("warn"):
        return "warning"
    if kind.startswith("error"):
        return "error"
    return "info"


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    text = str(v)
    return f'"{text}"' if (" " in text or not text) else text


def event_text(kind: str, fields: Mapping[str, Any]) -> str:
    """'failsafe reason=position_stale age_s=0.41' (what ``event`` logs; parse_event inverts)."""
    return " ".join([kind, *(f"{k}={_fmt(v)}" for k, v in fields.items())])


def from_log_config(log_cfg: Any, **kw: Any) -> "FlightRecorder | None":
    """The recorder ``config.log`` asks for, or None when flight logs are off (no directory).

    Reads ``flight_log_dir``, ``flight_log_keep`` (0 = keep all) and, if the config has them,
    ``flight_log_max_mb`` (total size) and ``flight_log_standby``."""
    directory = getattr(log_cfg, "flight_log_dir", None)
    if not directory:
        return None
    max_mb = getattr(log_cfg, "flight_log_max_mb", None)
    return FlightRecorder(
        directory,
        max_files=int(getattr(log_cfg, "flight_log_keep", 50)),
        max_total_bytes=int(max_mb * 1_000_000) if max_mb else 2_000_000_000,
        log_standby=bool(getattr(log_cfg, "flight_log_standby", False)),
        **kw,
    )


class FlightRecorder:
    def __init__(
        self,
        directory: str | os.PathLike,
        *,
        max_files: int = 50,
        max_total_bytes: int | None = 2_000_000_000,
        log_standby: bool = False,
        queue_max: int = 2000,
        opener: Callable[[Path], BinaryIO] | None = None,
        log: Any = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if max_files < 0:
            raise ValueError(f"max_files must be >= 0 (0 = no limit), got {max_files}")
        if max_total_bytes is not None and max_total_bytes < 4096:
            raise ValueError(f"max_total_bytes must be >= 4096 or None (no limit), got {max_total_bytes}")
        self.directory = Path(directory)
        self.max_files = max_files or 1 << 62  # 0 = keep all (config log.flight_log_keep: 0)
        self.max_total_bytes = max_total_bytes if max_total_bytes is not None else 1 << 62
        self.log_standby = log_standby
        self._queue_max = queue_max
        self._open = opener or (lambda p: open(p, "xb", buffering=256 * 1024))
        self._log = log if log is not None else structlog.get_logger("offboardd.flightlog")
        self._clock = clock
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        # caller-side state (the control loop's thread only)
        self._file_id = 0  # id of the current file; 0 = none open
        self._id_counter = 0
        self._in_flight = False
        self._seq = 0
        self._params: ControlParams | None = None
        self._controller: Any = None
        self._snapshot_error_reported = False
        self._meta: dict[str, Any] = {}
        self._inputs = schema.InputEncoder()
        self._outputs = schema.OutputEncoder()
        self._vehicle_mode: str | None = None
        self._dropped = 0
        self._dropped_unreported = 0
        self._drop_since: float | None = None
        self._overrun_reported = False
        self._encode_error_reported = False
        self._name_counter = 0
        self._closed = False
        # written by the writer thread, read by the caller
        self._failed_id = 0
        self._path: str | None = None
        self._thread = threading.Thread(target=self._writer, name="flightlog-writer", daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------- public API (caller side)

    def start_flight(self, params: ControlParams, meta: Mapping[str, Any] | None = None, controller: Any = None) -> None:
        """Close any open file and start a new flight log with these gains and metadata.

        Give the controller so that its state is stored and replay starts from it (it is also
        remembered for standby files)."""
        self._params = params
        self._meta = dict(meta or {})
        if controller is not None:
            self._controller = controller
        self._open_file(standby=False)

    def end_flight(self) -> None:
        """Close the flight's file (no-op if none). Standby logging resumes at the next tick."""
        self._close_file()

    def record_tick(
        self,
        t_mono_s: float,
        state: VehicleState,
        inputs: ControlInput | None,
        dt_s: float,
        output: ControlOutput | None,
        timing: TickTiming | None = None,
        *,
        vehicle_mode: str | None = None,
    ) -> None:
        """Queue one tick. inputs/output None (standby without the law running) log the state only."""
        if self._closed:
            return
        if not self._file_id:
            if not self.log_standby:
                return
            self._open_file(standby=True)
        if self._failed_id == self._file_id:
            self._dropped += 1
            return
        if self._q.qsize() >= self._queue_max:
            self._drop(t_mono_s)
            self._seq += 1  # the gap in seq tells replay a tick is missing
            return
        timing = timing or TickTiming()
        ts = schema.us(t_mono_s)
        seq = self._seq
        try:
            parts = []
            if vehicle_mode is not None and vehicle_mode != self._vehicle_mode:
                parts.append(ulog.logged_string("info", ts, event_text("vehicle_mode", {"mode": vehicle_mode, "prev": self._vehicle_mode or "none"})))
                self._vehicle_mode = vehicle_mode
            if self._dropped_unreported:
                ms = (t_mono_s - self._drop_since) * 1000.0 if self._drop_since is not None else 0.0
                parts.append(ulog.dropout(int(ms)))
                self._dropped_unreported = 0
                self._drop_since = None
            parts.append(self._data(schema.VEHICLE_STATE, schema.encode_state(ts, seq, state, timing.pos_arrival_s, timing.att_arrival_s)))
            if inputs is not None:
                row, wp_rows = self._inputs.encode(ts, seq, dt_s, inputs)
                parts.extend(self._data(schema.AUTO_WAYPOINT, r) for r in wp_rows)
                parts.append(self._data(schema.CONTROL_INPUT, row))
            if output is not None:
                row, grew = self._outputs.encode(ts, seq, output)
                if grew:
                    parts.append(ulog.info("takeoff_state_names", ",".join(self._outputs.takeoff_states)))
                parts.append(self._data(schema.CONTROL_OUTPUT, row))
            parts.append(
                self._data(
                    schema.LOOP_TIMING,
                    (ts, seq, float(dt_s), float(timing.jitter_s), float(timing.state_age_s),
                     float(timing.compute_s), int(timing.overruns) & 0xFFFFFFFF, self._dropped & 0xFFFFFFFF),
                )
            )
        except Exception as exc:  # a bad value must never reach the control loop
            self._dropped += 1
            if not self._encode_error_reported:
                self._encode_error_reported = True
                self._log.error("flight_log_bad_record", error=str(exc), error_type=type(exc).__name__, seq=seq)
            return
        self._seq += 1
        self._q.put(("data", self._file_id, b"".join(parts)))

    def event(self, kind: str, t_mono_s: float | None = None, /, **fields: Any) -> None:
        """A logged string '<kind> k=v ...' (failsafe* -> warning level, error* -> error).
        ``kind`` and ``t_mono_s`` are positional-only: the supervisor's events carry fields of
        those names too (fallback_confirmed kind=hold), which a keyword would collide with."""
        if self._closed or not self._file_id or self._failed_id == self._file_id:
            return
        ts = schema.us(self._clock() if t_mono_s is None else t_mono_s)
        try:
            msg = ulog.logged_string(_level(kind), ts, event_text(kind, fields))
        except Exception as exc:
            self._log.error("flight_log_bad_event", kind=kind, error=str(exc))
            return
        self._put_extra(msg)

    def params_changed(self, t_mono_s: float, params: ControlParams) -> None:
        """The controller's gains changed (set_params); they apply from the next recorded tick."""
        self._params = params
        if self._closed or not self._file_id or self._failed_id == self._file_id:
            return
        parts = [ulog.parameter(name, float(v)) for name, v in to_px4(params).items()]
        parts.append(ulog.info(schema.PARAMS_INFO_KEY, schema.params_json(params, self._seq)))
        parts.append(ulog.logged_string("info", schema.us(t_mono_s), event_text("params_changed", {"seq": self._seq})))
        # never dropped: rare (a human asks for them) and replay cannot do without them
        self._q.put(("data", self._file_id, b"".join(parts)))

    def controller_reset(self, t_mono_s: float) -> None:
        """The controller was reset(); replay resets it before the next recorded tick."""
        if self._closed or not self._file_id or self._failed_id == self._file_id:
            return
        msg = self._data(schema.CONTROL_RESET, (schema.us(t_mono_s), self._seq))
        msg += ulog.info(schema.RESET_INFO_KEY, json.dumps({"seq": self._seq}))
        self._q.put(("data", self._file_id, msg))

    def controller_state(self, t_mono_s: float, controller: Any) -> None:
        """Store the controller's whole state (after the service changed it other than by
        update/set_params/reset, e.g. an in-air restart); replay restores it before the next
        tick. Costs a few hundred microseconds: call it on such events, not every tick."""
        self._controller = controller
        if self._closed or not self._file_id or self._failed_id == self._file_id:
            return
        msg = self._state_info(controller, self._seq)
        if msg:
            msg += ulog.logged_string("info", schema.us(t_mono_s), event_text("controller_state", {"seq": self._seq}))
            self._q.put(("data", self._file_id, msg))

    def _state_info(self, controller: Any, seq: int) -> bytes:
        try:
            snap = snapshot.snapshot(controller)
            text = json.dumps({"seq": seq, "sha256": snapshot.checksum(snap), **snap})
            if len(text) > 60_000:
                raise snapshot.SnapshotError(f"{len(text)} bytes, more than a ULog message holds")
            return ulog.info(schema.STATE_INFO_KEY, text)
        except (snapshot.SnapshotError, ValueError, TypeError) as exc:
            if not self._snapshot_error_reported:
                self._snapshot_error_reported = True
                self._log.warning("flight_log_no_controller_state", error=str(exc),
                                  note="replay will start from a fresh controller")
            return b""

    def _put_extra(self, payload: bytes) -> None:
        # events: a looser bound than ticks (they are rare and matter more), but still a
        # bound, so a stalled disk cannot grow memory without limit
        if self._q.qsize() >= 2 * self._queue_max:
            self._dropped += 1
            return
        self._q.put(("data", self._file_id, payload))

    def status(self) -> RecorderStatus:
        return RecorderStatus(
            path=self._path,
            flight=self._in_flight,
            failed=bool(self._file_id) and self._failed_id == self._file_id,
            dropped=self._dropped,
            queued=self._q.qsize(),
        )

    def wait_idle(self, timeout_s: float = 5.0) -> bool:
        """Block until everything queued so far is written and flushed (for tests, shutdown)."""
        done = threading.Event()
        self._q.put(("barrier", done))
        return done.wait(timeout_s)

    def close(self, timeout_s: float = 2.0) -> bool:
        """Close the file and stop the writer; False if it did not finish within timeout_s."""
        if not self._closed:
            self._closed = True
            self._q.put(("stop",))
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    # ---------------------------------------------------------------- caller-side helpers

    _IDS = {fmt.name: i for i, fmt in enumerate(schema.TOPICS)}

    def _data(self, fmt: ulog.Format, row: tuple) -> bytes:
        return ulog.data(self._IDS[fmt.name], fmt.struct.pack(*row))

    def _drop(self, t_mono_s: float) -> None:
        self._dropped += 1
        self._dropped_unreported += 1
        if self._drop_since is None:
            self._drop_since = t_mono_s
        if not self._overrun_reported:
            self._overrun_reported = True
            self._log.warning("flight_log_overrun", queued=self._q.qsize(), path=self._path,
                              note="writer is behind; dropping tick records, the flight is unaffected")

    def _open_file(self, standby: bool) -> None:
        if self._closed:
            return
        self._close_file()
        self._name_counter = (self._name_counter + 1) % 1000
        stamp = _dt.datetime.now(_dt.timezone.utc)
        name = f"offboardd-{stamp:%Y%m%d-%H%M%S}-{self._name_counter:03d}{'-standby' if standby else ''}.ulg"
        t0 = self._clock()
        self._seq = 0
        self._inputs = schema.InputEncoder()
        self._outputs = schema.OutputEncoder()
        self._vehicle_mode = None
        self._overrun_reported = False
        self._encode_error_reported = False
        self._id_counter += 1
        self._file_id = self._id_counter
        self._in_flight = not standby
        try:
            head = self._definitions(t0, stamp, standby)
        except Exception as exc:
            self._log.error("flight_log_bad_params", error=str(exc))
            self._failed_id = self._file_id
            return
        self._q.put(("open", self._file_id, name, head))

    def _close_file(self) -> None:
        if self._file_id:
            self._q.put(("close", self._file_id))
        self._file_id = 0
        self._in_flight = False

    def _definitions(self, t0: float, stamp: _dt.datetime, standby: bool) -> bytes:
        parts = [ulog.header(schema.us(t0)), ulog.flag_bits()]
        parts.append(ulog.info("sys_name", "offboardd"))
        parts.append(ulog.info("ver_sw", __version__))
        parts.append(ulog.info(schema.LAW_INFO_KEY, schema.law_fingerprint()))
        parts.append(ulog.info("start_utc", stamp.isoformat(timespec="milliseconds")))
        parts.append(ulog.info("log_kind", "standby" if standby else "flight"))
        parts.append(ulog.info("mode_names", ",".join(schema.MODE_NAMES)))
        parts.append(ulog.info("auto_kinds", ",".join(schema.AUTO_KINDS)))
        parts.append(ulog.info("takeoff_state_names", ",".join(self._outputs.takeoff_states)))
        for key, value in self._meta.items():
            v = value if isinstance(value, (int, float, str)) and not isinstance(value, bool) else str(value)
            name = re.sub(r"\W", "_", str(key)) or "meta"
            if name[0].isdigit():
                name = "_" + name
            parts.append(ulog.info(name[:200], v))
        if self._params is not None:
            parts.append(ulog.info(schema.PARAMS_INFO_KEY, schema.params_json(self._params, 0)))
            parts.extend(ulog.parameter(n, float(v)) for n, v in to_px4(self._params).items())
        if self._controller is not None:
            parts.append(self._state_info(self._controller, 0))
        parts.extend(ulog.format_message(fmt) for fmt in schema.TOPICS)
        parts.extend(ulog.add_logged(self._IDS[fmt.name], fmt.name) for fmt in schema.TOPICS)
        return b"".join(parts)

    # ---------------------------------------------------------------- writer thread

    def _writer(self) -> None:
        fh: BinaryIO | None = None
        fid = 0
        path: Path | None = None
        written = 0
        others: list[tuple[Path, int]] = []  # older log files (oldest first) and their sizes
        last_sync = time.monotonic()
        next_size_check = 0
        check_every = max(4096, min(256 * 1024, self.max_total_bytes // 16))

        def fail(what: str, exc: BaseException) -> None:
            nonlocal fh
            self._failed_id = fid
            self._log.error("flight_log_failed", path=str(path), during=what, error=str(exc),
                            note="flight logging stopped for this flight; the vehicle is unaffected")
            if fh is not None:
                try:
                    fh.close()
                except Exception:
                    pass
            fh = None

        def close() -> None:
            nonlocal fh
            if fh is not None:
                try:
                    fh.close()
                except Exception as exc:
                    if self._failed_id != fid:
                        fail("close", exc)
                fh = None
            self._path = None

        while True:
            try:
                item = self._q.get(timeout=_SYNC_EVERY_S)
            except queue.Empty:
                item = None
            kind = item[0] if item else None
            try:
                if kind == "data":
                    if fh is not None and item[1] == fid:
                        fh.write(item[2])
                        written += len(item[2])
                        if written >= next_size_check:
                            next_size_check = written + check_every
                            others = self._enforce_total(others, written, path)
                            if written > self.max_total_bytes:
                                self._log.warning("flight_log_size_limit", path=str(path), bytes=written,
                                                  max_total_bytes=self.max_total_bytes)
                                self._failed_id = fid
                                close()
                elif kind == "open":
                    close()
                    fid, name, head = item[1], item[2], item[3]
                    path = self.directory / name
                    try:
                        self.directory.mkdir(parents=True, exist_ok=True)
                        others = self._rotate(exclude=name)
                        fh, path = self._create(path)
                        fh.write(head)
                        written = len(head)
                        next_size_check = 0
                        self._path = str(path)
                        last_sync = time.monotonic()
                    except Exception as exc:
                        fail("open", exc)
                elif kind == "close":
                    if item[1] == fid:
                        close()
                elif kind == "barrier":
                    if fh is not None:
                        fh.flush()
                    item[1].set()
                elif kind == "stop":
                    close()
                    return
                if fh is not None and time.monotonic() - last_sync >= _SYNC_EVERY_S:
                    last_sync = time.monotonic()
                    fh.write(ulog.sync())
                    written += 11
                    fh.flush()
                if kind == "data" and self._q.empty():
                    time.sleep(_BATCH_S)  # let a batch of ticks queue up (a thread wake-up costs)
            except Exception as exc:
                if self._failed_id != fid:
                    fail("write", exc)
                if kind == "barrier":
                    item[1].set()

    def _create(self, path: Path) -> tuple[BinaryIO, Path]:
        """Open a new file; if the name is taken (a restart within the same second), take
        the next free -NNN number rather than overwrite or fail."""
        stem, _, rest = path.name.partition(".ulg")
        head, n, tail = stem[:25], int(stem[26:29]), stem[29:]  # offboardd-YYYYmmdd-HHMMSS, NNN, [-standby]
        for k in range(1000):
            candidate = path.with_name(f"{head}-{(n + k) % 1000:03d}{tail}.ulg")
            try:
                return self._open(candidate), candidate
            except FileExistsError:
                continue
        raise FileExistsError(f"no free file name like {path}")

    def _log_files(self, exclude: str | None = None) -> list[tuple[Path, int]]:
        files = []
        try:
            entries = sorted(os.scandir(self.directory), key=lambda e: e.name)
        except OSError:
            return []
        for e in entries:
            if FILE_RE.match(e.name) and e.name != exclude:
                try:
                    files.append((Path(e.path), e.stat().st_size))
                except OSError:
                    pass
        return files

    def _remove(self, p: Path) -> None:
        try:
            p.unlink()
            self._log.info("flight_log_rotated", removed=str(p))
        except OSError as exc:
            self._log.warning("flight_log_rotate_failed", path=str(p), error=str(exc))

    def _rotate(self, exclude: str) -> list[tuple[Path, int]]:
        """Delete the oldest logs so that, with the new one, at most max_files remain."""
        files = self._log_files(exclude)
        while files and (len(files) + 1 > self.max_files or sum(s for _, s in files) > self.max_total_bytes):
            self._remove(files.pop(0)[0])
        return files

    def _enforce_total(self, others: list[tuple[Path, int]], current: int, path: Path | None) -> list[tuple[Path, int]]:
        while others and sum(s for _, s in others) + current > self.max_total_bytes:
            self._remove(others.pop(0)[0])
        return others
