"""``offboardd demo``: one command that shows the whole thing working, no hardware needed.

It starts the built-in simulated vehicle (``offboardd sim``, its own process on free loopback
ports) and the daemon (``offboardd run``, its own process, a temporary config and socket),
takes off, flies a square, lands, and prints a summary judged by the simulator's ground truth
(not by what the daemon believes). Everything it started is stopped on the way out, also after
an error or Ctrl-C; the simulator additionally exits by itself when this process is gone
(``--watch-pid``) and the daemon gets SIGTERM from the kernel (PR_SET_PDEATHSIG).

Files left in ``--output-dir``: the daemon's JSON log (daemon.log), the simulator's log
(sim.log), the ground-truth track (track.csv), summary.json, the daemon's ULog flight log
(offboardd-*.ulg, when the daemon records one) and the plots (PNG, with matplotlib).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, TextIO

from daemon import exitcodes

help = "fly a short demo flight against the built-in simulated vehicle (no hardware needed)"
description = """Start the built-in simulated vehicle and the daemon (two subprocesses on free
loopback ports), take off, fly a square, land, and print a summary judged by the
simulator's ground truth: the worst distance of the true position from the planned path
(tracking error), flight time, failsafes. Finishes in well under a minute and stops every
process it started, also on Ctrl-C.

Left in --output-dir: daemon.log (the daemon's JSON log), sim.log, track.csv (ground truth,
about 10 samples/s), summary.json, the daemon's ULog flight log (offboardd-*.ulg) when the
daemon records one, and PNG plots when matplotlib is installed (pip install 'offboardd[plot]').

demo exit status: 0 the vehicle landed and disarmed, no crash, no failsafe; 1 the flight
went wrong (the summary says how); 69 the simulator or the daemon did not start, connect or
answer; 70 a bug in the demo; 73 cannot create --output-dir; 130 interrupted."""

# model -> the built-in gain profile tuned for it (daemon/profiles/)
PROFILE_FOR_MODEL = {"sihsim_quadx": "sim", "x500": "sim_x500"}
CRUISE_M_S = 2.0
ACCEPT_RADIUS_M = 0.3
REACHED_M = 0.55  # the true position this close (horizontally) to a corner: on to the next one
WALL_FACTOR = 3.0  # a sim-time bound is also a wall bound of 3x + 20 s (slow, shared host)
READY_WALL_S = 45.0


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a number > 0: {text!r}")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--output-dir", metavar="DIR", default="offboardd-demo",
                   help="where the logs, track and plots go (default ./offboardd-demo; created, files in it replaced)")
    p.add_argument("--model", default="sihsim_quadx", choices=sorted(PROFILE_FOR_MODEL),
                   help="simulated vehicle (default sihsim_quadx, PX4's SIH quadrotor X); flown with the matching profile")
    p.add_argument("--seed", type=int, default=0, help="simulator random seed (sensor noise, estimator wander); default 0")
    p.add_argument("--alt", type=_positive, default=2.0, metavar="M", help="take-off altitude, m (default 2)")
    p.add_argument("--side", type=_positive, default=3.0, metavar="M", help="side of the square, m (default 3)")
    p.add_argument("--keep", action="store_true",
                   help="after landing, keep the simulator and the daemon running (print how to reach them) until Ctrl-C")
    p.add_argument("--no-plot", action="store_true", help="do not draw plots (they need matplotlib)")


class DemoError(Exception):
    def __init__(self, message: str, code: int = exitcodes.FAILURE) -> None:
        super().__init__(message)
        self.code = code


# ---- progress ----------------------------------------------------------------------------------
class Progress:
    """Phase lines, plus a live line (rewritten in place on a terminal, else every 2 s)."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.t0 = time.monotonic()
        self.tty = stream.isatty()
        self._live = False
        self._last_live = -math.inf

    def _stamp(self) -> str:
        return f"[{time.monotonic() - self.t0:5.1f}s]"

    def phase(self, text: str) -> None:
        self._clear()
        print(f"{self._stamp()} {text}", file=self.stream, flush=True)

    def live(self, text: str) -> None:
        if self.tty:
            self.stream.write(f"\r\x1b[K{self._stamp()}   {text}")
            self.stream.flush()
            self._live = True
        elif time.monotonic() - self._last_live >= 2.0:
            self._last_live = time.monotonic()
            print(f"{self._stamp()}   {text}", file=self.stream, flush=True)

    def _clear(self) -> None:
        if self._live:
            self.stream.write("\r\x1b[K")
            self._live = False


# ---- processes ---------------------------------------------------------------------------------
def _die_with_parent() -> None:
    """In the daemon child: SIGTERM when the demo dies, whatever killed it (Linux)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _stop_group(proc: subprocess.Popen, grace_s: float = 8.0) -> int | None:
    """SIGTERM the process group (the daemon hands a flying vehicle to Hold first), then SIGKILL."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            pass
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=5.0)
    return proc.returncode


def config_text(profile: str, flight_log_dir: str) -> str:
    """The daemon's config for the demo: the model's profile, JSON logs, flight logs on."""
    return (
        "# written by `offboardd demo`\n"
        "control:\n"
        f"  profile: {profile}\n"
        "log:\n"
        "  level: info\n"
        "  format: json\n"
        f"  flight_log_dir: {json.dumps(flight_log_dir)}\n"
    )


@dataclass
class Daemon:
    proc: subprocess.Popen
    sock: str
    log_path: str

    def tail(self, n: int = 15) -> str:
        try:
            with open(self.log_path, "rb") as f:
                lines = f.read()[-20000:].decode(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-n:])

    def request(self, cmd: str, **kw: Any) -> dict[str, Any]:
        from daemon.ctl import request

        return request(self.sock, {"cmd": cmd, **kw}, timeout_s=10.0)

    def ok(self, cmd: str, **kw: Any) -> dict[str, Any]:
        rep = self.request(cmd, **kw)
        if not rep.get("ok"):
            raise DemoError(f"the daemon refused {cmd!r}: {rep.get('error')}")
        return rep["state"]

    def events(self) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        try:
            with open(self.log_path, "rb") as f:
                for line in f:
                    with contextlib.suppress(ValueError):
                        ev = json.loads(line)
                        if isinstance(ev, dict):
                            out.append(ev)
        except OSError:
            pass
        return out


def start_daemon(url: str, workdir: str, out_dir: Path, profile: str) -> Daemon:
    cfg_path = os.path.join(workdir, "offboardd.yaml")
    with open(cfg_path, "w") as f:
        f.write(config_text(profile, str(out_dir.resolve())))
    sock = os.path.join(workdir, "offboardd.sock")
    log_path = str(out_dir / "daemon.log")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    for k in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID", "JOURNAL_STREAM", "OFFBOARDD_SOCKET"):
        env.pop(k, None)
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "daemon", "run", "--config", cfg_path, "--connect", url, "--socket", sock],
            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True, env=env,
            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
    return Daemon(proc, sock, log_path)


# ---- geometry ----------------------------------------------------------------------------------
def square(start_ned: tuple[float, float, float], side_m: float) -> list[tuple[float, float, float]]:
    """Corners of the square flown from ``start_ned`` (north, then east, back): the last is the start."""
    n, e, d = start_ned
    return [(n + side_m, e, d), (n + side_m, e + side_m, d), (n, e + side_m, d), (n, e, d)]


def dist_to_segment(p: Any, a: Any, b: Any) -> float:
    ab = [b[i] - a[i] for i in range(3)]
    ap = [p[i] - a[i] for i in range(3)]
    L2 = sum(x * x for x in ab)
    t = 0.0 if L2 == 0 else max(0.0, min(1.0, sum(ap[i] * ab[i] for i in range(3)) / L2))
    return math.dist(p, [a[i] + t * ab[i] for i in range(3)])


def dist_to_path(p: Any, path: list[tuple[float, float, float]]) -> float:
    """Distance of point ``p`` from the polyline ``path``."""
    return min(dist_to_segment(p, path[i], path[i + 1]) for i in range(len(path) - 1))


# ---- the flight ----------------------------------------------------------------------------------
@dataclass
class Record:
    rows: list[dict[str, Any]] = field(default_factory=list)
    path: list[tuple[float, float, float]] = field(default_factory=list)  # planned, while on the square
    path_err_max: float = 0.0
    corner_miss: list[float] = field(default_factory=list)  # closest true approach to each corner
    next_corner: int = 0  # corners are reached in order; this one is next
    failsafes: list[dict[str, Any]] = field(default_factory=list)
    max_tilt_deg: float = 0.0


@dataclass
class Flight:
    sim: Any
    daemon: Daemon
    progress: Progress
    rec: Record = field(default_factory=Record)
    state: dict[str, Any] = field(default_factory=dict)
    truth: dict[str, Any] = field(default_factory=dict)

    def sample(self, phase: str) -> None:
        tr = self.sim.control.truth()
        try:
            rep = self.daemon.request("status")
            st = rep.get("state", {}) if rep.get("ok") else {}
        except Exception:  # a slow reply this once: the next poll tries again
            st = self.state
        self.truth, self.state = tr, st
        fs = st.get("last_failsafe")
        if fs and fs not in self.rec.failsafes:
            self.rec.failsafes.append(fs)
        r, p, _ = tr["euler_deg"]
        self.rec.max_tilt_deg = max(self.rec.max_tilt_deg, math.hypot(r, p))
        pos = tr["pos_ned"]
        if phase == "square" and self.rec.path:
            self.rec.path_err_max = max(self.rec.path_err_max, dist_to_path(pos, self.rec.path))
            corners = self.rec.path[1:]
            i = self.rec.next_corner
            # the corner ahead and the one just passed (the closest approach may come after
            # the "reached" threshold)
            for j in (i - 1, i):
                if 0 <= j < len(corners):
                    self.rec.corner_miss[j] = min(self.rec.corner_miss[j], math.dist(pos[:2], corners[j][:2]))
            if i < len(corners) and math.dist(pos[:2], corners[i][:2]) < REACHED_M:
                self.rec.next_corner = i + 1
        self.rec.rows.append({
            "t_s": tr["t_s"], "phase": phase, "n": pos[0], "e": pos[1], "d": pos[2],
            "vn": tr["vel_ned"][0], "ve": tr["vel_ned"][1], "vd": tr["vel_ned"][2],
            "mode": tr["mode"], "armed": tr["armed"], "daemon": st.get("state", ""),
            "path_err": dist_to_path(pos, self.rec.path) if phase == "square" and self.rec.path else "",
        })

    def until(self, phase: str, done: Callable[[dict[str, Any], dict[str, Any]], bool], sim_timeout_s: float,
              what: str, show: Callable[[dict[str, Any], dict[str, Any]], str]) -> None:
        """Poll (~10 Hz) until done(truth, status), bounded in sim time (and 3x + 20 s wall)."""
        self.sample(phase)
        t_end = self.truth["t_s"] + sim_timeout_s
        wall_end = time.monotonic() + WALL_FACTOR * sim_timeout_s + 20.0
        while True:
            tr, st = self.truth, self.state
            if tr.get("crashed"):
                raise DemoError(f"the vehicle crashed during {phase}: {tr.get('crash_reason') or 'impact'}")
            if self.daemon.proc.poll() is not None:
                raise DemoError(f"the daemon exited ({self.daemon.proc.returncode}) during {phase}:\n{self.daemon.tail()}")
            if self.rec.failsafes:
                fs = self.rec.failsafes[-1]
                raise DemoError(f"failsafe during {phase}: {fs.get('reason')} (value {fs.get('value')}, bound {fs.get('bound')}); "
                                f"the vehicle was handed to PX4 ({fs.get('action')})")
            if done(tr, st):
                return
            if tr["t_s"] > t_end or time.monotonic() > wall_end:
                raise DemoError(f"{what} not done within {sim_timeout_s:g} s (sim time): vehicle mode {tr['mode']}, "
                                f"position {[round(x, 2) for x in tr['pos_ned']]}, daemon {st.get('state')}")
            self.progress.live(show(tr, st))
            time.sleep(0.1)
            self.sample(phase)


def _alt(tr: dict[str, Any], ground_d: float) -> float:
    return ground_d - tr["pos_ned"][2]


def _takeoff_settled(st: dict[str, Any]) -> bool:
    sp = st.get("setpoint") or {}
    pos, target = st.get("position_ned"), sp.get("pos_sp_ned")
    if sp.get("kind") != "takeoff" or not sp.get("auto_done") or not pos or not target or target[2] is None:
        return False
    return abs(float(pos[2]) - float(target[2])) < 0.15


def fly(f: Flight, alt_m: float, side_m: float) -> dict[str, Any]:
    """Take off, fly the square, land. Raises DemoError. Returns the figures of the summary."""
    pr = f.progress
    f.sample("ground")
    ground = f.truth["pos_ned"]
    t_start = f.truth["t_s"]

    pr.phase(f"take-off to {alt_m:g} m (the daemon arms, engages OFFBOARD and climbs)")
    f.daemon.ok("takeoff", alt_m=alt_m)
    f.until("takeoff",
            # judged on the daemon's estimate (which may read a few tenths off in height): its
            # take-off task done and within 0.15 m of its target; the truth clearly up and still
            lambda tr, st: st.get("state") == "engaged" and _takeoff_settled(st)
            and _alt(tr, ground[2]) > 0.5 * alt_m and abs(tr["vel_ned"][2]) < 0.2,
            30.0, "take-off",
            lambda tr, st: f"climbing: {_alt(tr, ground[2]):4.2f} / {alt_m:g} m   vehicle {tr['mode']}, daemon {st.get('state')}")
    hover = tuple(f.truth["pos_ned"])
    pr.phase(f"airborne at {_alt(f.truth, ground[2]):.2f} m (true altitude), mode {f.truth['mode']}")

    # the square at the take-off altitude, planned from where the take-off ended
    start = (ground[0], ground[1], ground[2] - alt_m)
    corners = square(start, side_m)
    f.rec.path = [hover] + corners  # the first leg starts where the vehicle is
    f.rec.corner_miss = [math.inf] * len(corners)
    pts = [[c[0], c[1], c[2], None] for c in corners]
    pr.phase(f"square: {side_m:g} m sides at {CRUISE_M_S:g} m/s (one waypoints command, 4 corners)")
    f.daemon.ok("waypoints", points=pts, cruise_speed_m_s=CRUISE_M_S, acceptance_radius_m=ACCEPT_RADIUS_M)

    # done when the truth has passed every corner (horizontally: the daemon flies its estimate,
    # which sits a little off the truth), the daemon says its waypoint task is finished, and the
    # vehicle has nearly stopped
    f.until("square",
            lambda tr, st: f.rec.next_corner >= len(corners) and (st.get("setpoint") or {}).get("kind") == "waypoints"
            and bool((st.get("setpoint") or {}).get("auto_done")) and math.hypot(*tr["vel_ned"]) < 0.2,
            8.0 * side_m / CRUISE_M_S + 15.0, "the square",
            lambda tr, st: f"corner {min(f.rec.next_corner + 1, 4)}/4   tracking error now {dist_to_path(tr['pos_ned'], f.rec.path):4.2f} m, "
                           f"max {f.rec.path_err_max:4.2f} m")
    pr.phase(f"square done: max tracking error {f.rec.path_err_max:.2f} m (true position vs planned path)")

    pr.phase("landing (the daemon's land task; PX4 disarms on the ground)")
    f.daemon.ok("land")
    f.until("land", lambda tr, st: tr["on_ground"] and not tr["armed"], 40.0, "landing",
            lambda tr, st: f"descending: {_alt(tr, ground[2]):4.2f} m   vehicle {tr['mode']}, armed {tr['armed']}")
    tr = f.truth
    pr.phase(f"landed and disarmed ({math.dist(tr['pos_ned'][:2], ground[:2]):.2f} m from the take-off point)")
    # the daemon lets go once the (1 Hz) heartbeat shows the disarm; its flight log ends there
    try:
        f.until("landed", lambda tr, st: st.get("state") in ("released", "standby"), 5.0, "release after the disarm",
                lambda tr, st: f"waiting for the daemon to release the vehicle: {st.get('state')}")
        pr.phase(f"the daemon released the vehicle ({f.state.get('released_by') or f.state.get('state')})")
    except DemoError as exc:
        pr.phase(f"note: {exc}")
    tr = f.truth
    return {
        "landed": bool(tr["on_ground"]),
        "disarmed": not tr["armed"],
        "crashed": bool(tr["crashed"]),
        "flight_time_s": round(float(tr["time_in_air_s"]), 2),
        "demo_sim_time_s": round(float(tr["t_s"]) - float(t_start), 2),
        "max_tracking_error_m": round(f.rec.path_err_max, 3),
        "corner_miss_max_m": round(max(f.rec.corner_miss), 3),
        "max_tilt_deg": round(f.rec.max_tilt_deg, 1),
        "landing_offset_m": round(math.dist(tr["pos_ned"][:2], ground[:2]), 3),
        "final_truth": {k: tr[k] for k in ("t_s", "pos_ned", "on_ground", "armed", "crashed", "mode")},
        "loop": dict(f.state.get("loop") or {}),  # the daemon's own figures, from its status
    }


# ---- outputs -------------------------------------------------------------------------------------
def write_track(path: Path, rows: list[dict[str, Any]]) -> None:
    cols = ["t_s", "phase", "n", "e", "d", "vn", "ve", "vd", "mode", "armed", "daemon", "path_err"]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items()})


def have_matplotlib() -> bool:
    import importlib.util

    return importlib.util.find_spec("matplotlib") is not None


def plot_track(path: Path, rec: Record) -> None:
    """Ground truth: top view against the planned square, altitude and tracking error over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = rec.rows
    t0 = rows[0]["t_s"]
    t = [r["t_s"] - t0 for r in rows]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 5))
    ax1.plot([r["e"] for r in rows], [r["n"] for r in rows], label="true position")
    if rec.path:
        ax1.plot([p[1] for p in rec.path], [p[0] for p in rec.path], "k--", lw=1, label="planned square")
    ax1.set_xlabel("east, m")
    ax1.set_ylabel("north, m")
    ax1.set_aspect("equal", adjustable="datalim")
    ax1.set_title("top view (ground truth)")
    ax1.legend(loc="best")
    ax2.plot(t, [-r["d"] for r in rows], label="altitude (-d), m")
    ax2.plot(t, [r["path_err"] if r["path_err"] != "" else math.nan for r in rows], label="tracking error, m")
    ax2.set_xlabel("sim time, s")
    ax2.set_title("altitude and distance from the planned path")
    ax2.grid(True, alpha=0.3)
    ax2.legend(loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_ulog(log: Path, out: Path) -> tuple[bool, str]:
    p = subprocess.run([sys.executable, "-m", "daemon", "plot", str(log), "-o", str(out)],
                       capture_output=True, text=True, timeout=180)
    return p.returncode == 0, (p.stderr or p.stdout).strip()


def summary_lines(fig: dict[str, Any]) -> list[str]:
    fs = fig.get("failsafes") or []
    return [
        "summary (judged by the simulator's ground truth):",
        f"  landed and disarmed   {'yes' if fig.get('landed') and fig.get('disarmed') else 'NO'}"
        f"{'  (CRASHED)' if fig.get('crashed') else ''}",
        f"  max tracking error    {fig['max_tracking_error_m']:.2f} m  (true position vs the planned square; "
        f"every corner passed within {fig['corner_miss_max_m']:.2f} m horizontally)",
        f"  flight time           {fig['flight_time_s']:.1f} s in the air ({fig['demo_sim_time_s']:.1f} s from take-off command to disarmed)",
        f"  max tilt              {fig['max_tilt_deg']:.1f} deg",
        f"  failsafes             {'none' if not fs else ', '.join(str(f.get('reason')) for f in fs)}",
    ] + _loop_line(fig.get("loop") or {})


def _loop_line(loop: dict[str, Any]) -> list[str]:
    def num(key: str) -> str:
        v = loop.get(key)
        return f"{v:.1f}" if isinstance(v, (int, float)) else "?"

    if not loop:
        return []
    # a sample-triggered loop has no deadline grid to jitter against: its figure is how long a new
    # sample waits for the tick that flies it
    timing = (f"sample-to-tick p99 {num('state_age_p99_ms')} ms" if loop.get("sample_triggered") and loop.get("jitter_p99_ms") is None
              else f"jitter p99 {num('jitter_p99_ms')} ms")
    return [f"  control loop          {num('rate_hz')} Hz, {timing}, compute p99 {num('compute_p99_ms')} ms, "
            f"{loop.get('overruns', '?')} overruns, {loop.get('watchdog_trips', '?')} watchdog trips (the daemon's figures)"]


# ---- main ----------------------------------------------------------------------------------------
def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def main(args: argparse.Namespace) -> int:
    out = Path(args.output_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        for old in list(out.glob("offboardd-*.ulg")) + [out / n for n in ("summary.json", "track.csv", "track.png", "flight.png")]:
            with contextlib.suppress(FileNotFoundError):
                old.unlink()
    except OSError as exc:
        print(f"offboardd demo: --output-dir {args.output_dir}: {exc.strerror or exc}", file=sys.stderr)
        return 73  # EX_CANTCREAT
    pr = Progress(sys.stdout)
    # Our own handlers from the start, whatever dispositions we inherited: a demo started from a
    # non-interactive shell's background job inherits SIGINT *ignored* (and Python then installs
    # no KeyboardInterrupt handler), so Ctrl-C / kill -INT would not stop it. SIGTERM cleans up
    # like Ctrl-C.
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt)
    workdir = tempfile.mkdtemp(prefix="offboardd-demo-")
    sim = None
    daemon: Daemon | None = None
    flight: Flight | None = None
    figures: dict[str, Any] = {}
    code = exitcodes.FAILURE
    try:
        try:
            from daemon.sim.testing import SimError, start_sim

            pr.phase(f"starting the simulated vehicle ({args.model}, seed {args.seed})")
            try:
                sim = start_sim(model=args.model, seed=args.seed, instant=True)
            except SimError as exc:
                raise DemoError(f"the simulator did not start: {exc}", exitcodes.UNAVAILABLE) from None
            profile = PROFILE_FOR_MODEL[args.model]
            pr.phase(f"starting the daemon: offboardd run --connect {sim.mavlink_url} (profile {profile})")
            daemon = start_daemon(sim.mavlink_url, workdir, out, profile)
            _wait_connected(daemon, pr)
            flight = Flight(sim, daemon, pr)
            figures = fly(flight, args.alt, args.side)
            figures["failsafes"] = list(flight.rec.failsafes)
            ok = figures["landed"] and figures["disarmed"] and not figures["crashed"] and not figures["failsafes"]
            code = exitcodes.OK if ok else exitcodes.FAILURE
        except DemoError as exc:
            pr.phase(f"FAILED: {exc}")
            code = exc.code
        except KeyboardInterrupt:
            pr.phase("interrupted: stopping the daemon and the simulator")
            return 130
        except Exception as exc:
            from daemon.ctl import DaemonUnreachable
            from daemon.sim.testing import SimError

            if isinstance(exc, (DaemonUnreachable, SimError)):
                pr.phase(f"FAILED: lost the {'daemon' if isinstance(exc, DaemonUnreachable) else 'simulator'}: {exc}")
                code = exitcodes.UNAVAILABLE
            else:  # a bug in the demo: say so, still clean up
                import traceback

                traceback.print_exc()
                pr.phase(f"FAILED: internal error {exc!r}")
                code = exitcodes.SOFTWARE
        if args.keep and sim is not None and daemon is not None and daemon.proc.poll() is None:
            if "max_tracking_error_m" in figures:
                print("\n".join(summary_lines(figures)), flush=True)
            _keep_running(sim, daemon, pr)
    except KeyboardInterrupt:
        pr.phase("interrupted: stopping the daemon and the simulator")
        return 130
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not skip the cleanup
        try:
            rc = _stop_group(daemon.proc) if daemon is not None else None
            if sim is not None:
                with contextlib.suppress(OSError):
                    shutil.copyfile(sim.stderr_path, out / "sim.log")
                sim.close()
            shutil.rmtree(workdir, ignore_errors=True)
            if daemon is not None and rc not in (0, None):
                pr.phase(f"note: the daemon exited with {rc} (log: {daemon.log_path})")
        finally:
            signal.signal(signal.SIGINT, old_int if old_int is not None else signal.SIG_DFL)  # None: set outside Python
            signal.signal(signal.SIGTERM, old_term)
    if flight is not None:
        _outputs(out, flight, figures, args, pr, code)
    return code


def _wait_connected(d: Daemon, pr: Progress) -> None:
    from daemon.ctl import DaemonUnreachable

    end = time.monotonic() + READY_WALL_S
    last = "no reply yet"
    while time.monotonic() < end:
        if d.proc.poll() is not None:
            raise DemoError(f"the daemon exited with {d.proc.returncode}:\n{d.tail()}", exitcodes.UNAVAILABLE)
        try:
            rep = d.request("status")
            st = rep.get("state") or {}
            if st.get("connected") and st.get("state") == "standby" and st.get("flight_mode") != "UNKNOWN" and st.get("position_ned"):
                pr.phase(f"daemon connected: standby, vehicle in {st['flight_mode']}")
                return
            last = f"state {st.get('state')}, connected {st.get('connected')}, mode {st.get('flight_mode')}"
        except DaemonUnreachable as exc:
            last = f"starting ({exc})"

        pr.live(f"waiting for the daemon to connect: {last}")
        time.sleep(0.2)
    raise DemoError(f"the daemon did not connect within {READY_WALL_S:g} s ({last}); log:\n{d.tail()}", exitcodes.UNAVAILABLE)


def _keep_running(sim: Any, d: Daemon, pr: Progress) -> None:
    pr.phase("--keep: the simulator and the daemon keep running; try in another shell:")
    print(f"    offboardd ctl --socket {d.sock} status\n"
          f"    offboardd ctl --socket {d.sock} takeoff 3\n"
          f"    offboardd ctl --socket {d.sock} goto 2 2 -3\n"
          f"    offboardd ctl --socket {d.sock} land\n"
          f"  (MAVLink for a ground station: {sim.gcs_url or 'off'}; daemon log {d.log_path})\n"
          "  Ctrl-C stops both.", flush=True)
    try:
        while d.proc.poll() is None and sim.alive():
            time.sleep(0.5)
        pr.phase("the daemon or the simulator exited")
    except KeyboardInterrupt:  # the way out of --keep: not a failure of the flight
        pr.phase("stopping the daemon and the simulator")


def _outputs(out: Path, flight: Flight, figures: dict[str, Any], args: argparse.Namespace, pr: Progress, code: int) -> None:
    rec = flight.rec
    if rec.rows:
        write_track(out / "track.csv", rec.rows)
    logs = sorted(p.resolve() for p in out.glob("offboardd-*.ulg"))
    figures = dict(figures, exit_code=code, flight_logs=[str(p) for p in logs], daemon_log=str(out / "daemon.log"),
                   model=args.model, seed=args.seed)
    ev = [e.get("event") for e in flight.daemon.events()]
    figures["daemon_failsafe_events"] = ev.count("failsafe")
    plots: list[str] = []
    if not args.no_plot and rec.rows:
        if have_matplotlib():
            try:
                plot_track(out / "track.png", rec)
                plots.append(str(out / "track.png"))
            except Exception as exc:  # a plot must not hide the flight's result
                pr.phase(f"track plot failed: {exc!r}")
            if logs:
                pr.phase(f"plotting the flight log: offboardd plot {logs[-1]}")
                ok, msg = plot_ulog(logs[-1], out / "flight.png")
                if ok:
                    plots.append(str(out / "flight.png"))
                else:
                    pr.phase(f"offboardd plot failed: {msg}")
        else:
            pr.phase("plots skipped: matplotlib is not installed (pip install 'offboardd[plot]')")
    figures["plots"] = plots
    (out / "summary.json").write_text(json.dumps(figures, indent=2) + "\n")
    if "max_tracking_error_m" in figures:
        print("\n".join(summary_lines(figures)))
    print(f"files in {out}/:")
    print(f"  daemon.log            the daemon's JSON log ({len(ev)} events)")
    if logs:
        print(f"  {logs[-1].name}\n                        the daemon's ULog flight log (offboardd plot / offboardd replay)")
    else:
        print("  (no ULog flight log: the daemon writes one per engagement, to log.flight_log_dir)")
    print("  track.csv             ground truth, ~10 samples/s;  summary.json")
    for p in plots:
        print(f"  {Path(p).name:<21} plot")
    print("result: " + ("OK" if code == 0 else f"FAILED (exit {code})"))
