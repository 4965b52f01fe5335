"""Break the behaviours that matter most, one line at a time, and see which tests notice.

Each mutant is a small source edit (the line(s) of one behaviour broken: a failsafe trigger, the
hand-over to a pilot or ground station, the tilt and thrust limits, anti-windup, the request
parser's finiteness and limits, the control socket's mode...). It is applied to a temporary copy
of the repository (the checkout itself is never touched), the tests relevant to it run there
(``python -m pytest <tests>``, with a time budget per mutant), and a table says which tests
failed, each classed as

- ``property``: a hypothesis property or fuzz test,
- ``integration``: flies a closed loop (the daemon, real MAVSDK and the simulated vehicle, or
  the controller against a simulated quadrotor), or runs the daemon's processes / socket,
- ``example``: a hand-written example (a unit test of one case).

A mutant is **caught** only when a property or an integration test fails: a break that only
an example notices is reported as ``examples only`` (the generators and flights should have
seen it too). Exit status 0 when every mutant is caught.

    .venv/bin/python bench/mutants.py                  # the default set (below)
    .venv/bin/python bench/mutants.py --list
    .venv/bin/python bench/mutants.py --only parser_accepts_nonfinite watchdog_off
    .venv/bin/python bench/mutants.py --law             # + the control-law mutants (tests/control)

The control-law mutants (``--law``) are the seed steps broken one at a time, checked against
tests/control: they superseded tests/control/check_mutants.py (same breaks, same mechanism as
the rest: a temp copy, the tests run there, one table; the steps that are whole functions are
replaced by a monkeypatch loaded as a pytest plugin in the copy).

Last line: ``mutants total=N caught=C examples_only=E survived=S timeout=T wall_s=W``.
"""

from __future__ import annotations

import argparse
import ast
import os
import re
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Mutant:
    name: str
    behaviour: str
    path: str  # file in the repository
    edits: tuple[tuple[str, str], ...]  # (old, new): old must occur exactly once
    tests: tuple[str, ...]  # pytest arguments (paths, node ids, -k ...)
    budget_s: float = 420.0
    extra: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = ()  # edits in other files
    group: str = "safety"
    patch: str = ""  # instead of edits: a named monkeypatch applied before the tests import the law


PROTOCOL_TESTS = ("tests/config/test_commands_protocol.py", "tests/reliability/test_hostile_socket.py::test_hostile_requests_while_flying")
# the control law's properties and closed-loop flights, and the unit tests of the step
CONTROL_TESTS = ("tests/control/test_control_properties.py", "tests/control/test_control_closed_loop.py",
                 "tests/control/test_control_math.py", "tests/control/test_position_control.py")

MUTANTS: tuple[Mutant, ...] = (
    # ---- the request parser (the socket's only door)
    Mutant("parser_accepts_nonfinite", "a NaN / Infinity number in a request is refused",
           "daemon/commands.py",
           (("        non_finite.append(_NonFinite(text))\n        return non_finite[-1]", "        return float(text)"),
            ("        if not math.isfinite(x):\n            raise self.err(where, f\"must be finite, got {x}\")", "        pass")),
           PROTOCOL_TESTS),
    Mutant("parser_no_range_limit", "a number outside its configured limit is refused (takeoff alt, vd, ttl, radius...)",
           "daemon/commands.py", (("    if not lo <= x <= hi:\n        raise a.err(field, f\"{x:g} is out of the configured limits", "    if False:\n        raise a.err(field, f\"{x:g} is out of the configured limits"),),
           PROTOCOL_TESTS),
    Mutant("parser_no_distance_limit", "a position target beyond limits.max_distance_m is refused",
           "daemon/commands.py", (("    if dist > limits.max_distance_m:", "    if False:"),), PROTOCOL_TESTS),
    Mutant("parser_speed_limit", "a velocity above limits.max_speed_m_s is refused",
           "daemon/commands.py", (("    speed = math.hypot(vn, ve)  # type: ignore[arg-type]\n    if speed > limits.max_speed_m_s:\n        raise a.err(\"vn/ve\", f\"horizontal speed",
                                   "    speed = math.hypot(vn, ve)  # type: ignore[arg-type]\n    if False:\n        raise a.err(\"vn/ve\", f\"horizontal speed"),),
           PROTOCOL_TESTS),
    Mutant("parser_unknown_field", "an unknown argument is refused (a misspelt field must not be ignored)",
           "daemon/commands.py", (("        if key not in allowed:", "        if False:"),), PROTOCOL_TESTS),
    # ---- failsafe triggers
    Mutant("failsafe_position_stale_off", "a stale position (stream stopped) fails safe to Hold",
           "daemon/service/supervisor.py",
           (("    if _enabled(lim.position_stale_s) and obs.pos_age_s > lim.position_stale_s:", "    if False:"),),
           ("tests/service/test_supervisor.py", "tests/service/test_failsafes.py::test_recoverable_failsafes",
            "tests/reliability/test_matrix.py::test_fault_row[packet_loss_1_of_2]")),
    Mutant("failsafe_link_lost_off", "no heartbeat for link_lost_s fails safe",
           "daemon/service/supervisor.py",
           (("    if _enabled(lim.link_lost_s) and obs.link_age_s > lim.link_lost_s:", "    if False:"),),
           ("tests/service/test_supervisor.py", "tests/reliability/test_matrix.py::test_fault_row[packet_loss_5_of_6]")),
    Mutant("failsafe_setpoint_ttl_off", "a velocity setpoint past its time to live fails safe",
           "daemon/service/supervisor.py", (("    if obs.setpoint_overdue_s > 0.0:", "    if False:"),),
           ("tests/service/test_supervisor.py", "tests/service/test_flight.py::test_takeoff_hover_goto_waypoints_velocity_expiry_land")),
    Mutant("watchdog_off", "a stalled event loop is caught by the watchdog thread (Hold during the stall)",
           "daemon/service/control_task.py", (("            if not latched and self._armed():", "            if False:"),),
           ("tests/service/test_control_task.py", "tests/service/test_pilot.py::test_loop_stall_detected_then_estimate_invalid_lands")),
    # ---- hand-over
    Mutant("takeover_fought", "when a pilot or a ground station takes the vehicle out of OFFBOARD, the daemon lets go",
           "daemon/service/supervisor.py",
           (("    if obs.flight_mode != OFFBOARD and obs.flight_mode != \"UNKNOWN\":\n        who = _who_took_over(obs.flight_mode)",
             "    if False:\n        who = _who_took_over(obs.flight_mode)"),),
           ("tests/service/test_supervisor.py", "tests/service/test_pilot.py::test_stick_modes_and_pilot_takeover")),
    # ---- limits in the control law
    Mutant("tilt_limit_off", "the thrust vector never tilts past MPC_TILTMAX_AIR",
           "daemon/control/control_math.py", (("    if angle <= max_angle:\n        return bz\n", "    return bz\n"),), CONTROL_TESTS),
    Mutant("thrust_limit_off", "|thrust| stays within MPC_THR_MAX (horizontal part capped)",
           "daemon/control/control_math.py", (("    if nxy > max_xy:\n        k = max_xy / nxy", "    if False:\n        k = max_xy / nxy"),), CONTROL_TESTS),
    Mutant("vertical_antiwindup_off", "the vertical integrator does not wind up into a saturated side",
           "daemon/control/position_control.py", (("            ez = 0.0\n            sat_z = True", "            sat_z = True"),), CONTROL_TESTS),
    Mutant("tracking_antiwindup_off", "horizontal tracking anti-windup (ARW gain)",
           "daemon/control/position_control.py", (("arw = 2.0 / max(gains_p[0], 1e-2)", "arw = 0.0"),), CONTROL_TESTS),
    # ---- the control socket
    Mutant("socket_world_bits_allowed", "a socket mode with world bits is refused (config and start-up)",
           "daemon/config.py", (("    if cfg.socket.mode & 0o007:", "    if False:"),),
           ("tests/service/test_socket.py", "tests/config/test_config_load.py",
            "tests/reliability/test_hostile_socket.py::test_world_accessible_socket_refused_at_startup"),
           extra=(("daemon/service/socket_server.py", (("        if self.mode & 0o007 or not 0 <= self.mode <= 0o777:", "        if not 0 <= self.mode <= 0o777:"),)),)),
    Mutant("socket_mode_not_applied", "the socket gets the configured mode (0o660), not the umask's",
           "daemon/service/socket_server.py", (("        os.chmod(self.path, self.mode)", "        pass"),),
           ("tests/service/test_socket.py", "tests/reliability/test_hostile_socket.py::test_world_accessible_socket_refused_at_startup")),
)

# The seed steps of the control law (was tests/control/check_mutants.py's SOURCE table).
LAW = (
    ("int_clamp", "daemon/control/position_control.py", "vi[2] = clamp(vi[2], -G, G)", "pass"),
    ("track_pos_xy", "daemon/control/controller.py", "self._pos_sp[0], self._pos_sp[1] = pos[0], pos[1]  # seed: _pos_sp = _pos", "pass"),
    ("track_pos_z", "daemon/control/controller.py", "self._pos_sp[2] = pos[2]  # seed: _pos_sp(2) = _pos(2)", "pass"),
    ("throttle_curve", "daemon/control/sticks.py", "    t = clamp(throttle, 0.0, 1.0)\n", "    t = clamp(throttle, 0.0, 1.0)\n    return thr_min + (thr_max - thr_min) * t\n"),
    ("offboard_idle", "daemon/control/controller.py", "if mode_ok and mode is Mode.OFFBOARD and isinstance(ofb, OffboardSetpoint) and ofb.idle is True:", "if False:"),
    ("wp_advance", "daemon/control/auto.py", "            if dist < radius:", "            if False:"),
    ("follow_ff", "daemon/control/auto.py", "vel=tv, acc=ta)", "vel=NAN3, acc=ta)"),
    ("ground_yaw", "daemon/control/controller.py", "self._yaw_sp = t.yaw  # do not move yaw while sitting on the ground", "pass"),
    ("hte_update", "daemon/control/hover_thrust_estimator.py", "h = clamp(h + K * innov, 0.1, 0.9)", "pass"),
    ("tilt_comp", "daemon/control/control_math.py", "    collective /= bz[2]\n", ""),
    ("hover_scale", "daemon/control/control_math.py", "collective = acc[2] * (hover_thrust / G) - hover_thrust", "collective = acc[2] * 0.05 - hover_thrust"),
    ("ramp", "daemon/control/takeoff.py", "        return init + s.ramp_progress * (desired_up - init)", "        return desired_up"),
    ("spoolup", "daemon/control/takeoff.py", "if st == SPOOLUP and armed_for >= spoolup_time_s:", "if st == SPOOLUP:"),
    ("tilt_lnd", "daemon/control/controller.py", "tilt = p.tilt_max_air_rad if flying else p.tilt_max_lnd_rad", "tilt = p.tilt_max_air_rad"),
    ("land_low_thrust", "daemon/control/land_detector.py", "    if low_thrust and slow:", "    if slow:"),
    ("yaw_stick", "daemon/control/sticks.py", "    return deadzone(s.yaw, p.man_deadzone) * p.man_yaw_max_rad_s", "    return 0.0"),
    ("takeoff_rel", "daemon/control/auto.py", "target_z = o[2] - float(task.alt_m)", "target_z = -float(task.alt_m)"),
    ("cruise", "daemon/control/auto.py", "lim_xy = cruise if math.isfinite(cruise) and cruise > 0 else p.xy_cruise", "lim_xy = p.xy_vel_max"),
)
# The seed steps that are whole functions: replaced by a monkeypatch (``_patch``) when pytest
# starts (this file is then loaded as a pytest plugin in the temp copy), before the tests import
# the law. Same mechanism otherwise: a temp copy, the tests run there, the same table.
LAW_PATCHES = [
    "arming", "estreset", "veld", "hold", "deadzone", "expo", "acclim", "intreset", "bumpless", "drag",
    "bymode", "mindown", "tilt", "priority", "valid", "failsafe", "landavg", "rollpitch", "yawlead",
    "constrainxy", "ground", "htereset", "hoverrescale", "bodyz_yaw",
]

LAW_MUTANTS = tuple(Mutant(f"law_{n}", f"control law step {n}", path, ((old, new),), ("tests/control",), 420.0, group="law")
                    for n, path, old, new in LAW) + tuple(
    Mutant(f"law_{n}", f"control law step {n} (function replaced)", "", (), ("tests/control",), 420.0, group="law", patch=n)
    for n in LAW_PATCHES)


def _patch(m: str) -> None:  # noqa: C901 -- one branch per mutant, on purpose
    import math

    import daemon.control.control_math as cm
    import daemon.control.controller as C
    import daemon.control.land_detector as L
    import daemon.control.position_control as pcm
    import daemon.control.sticks as S
    from daemon.control.auto import Setpoint

    PC = C.PositionController
    if m == "arming":
        PC._seed_arming_edge = lambda self, armed: setattr(self, "_was_armed", armed)
    elif m == "estreset":
        def f(self, state, pos):
            self._xy_reset_counter, self._z_reset_counter = int(state.xy_reset_counter), int(state.z_reset_counter)
            self._pos_prev = pos
        PC._seed_estimator_reset = f
    elif m == "veld":
        orig = PC._seed_vel_err_d
        PC._seed_vel_err_d = lambda self, vel, dt: (orig(self, vel, dt), (0.0, 0.0, 0.0))[1]
    elif m == "hold":
        C.hold_engaged = lambda engaged, centred, speed, hold_max: False
    elif m == "deadzone":
        S.expo_deadzone = lambda v, e, dz: S.expo(v, e)  # no dead zone
    elif m == "expo":
        S.expo_deadzone = lambda v, e, dz: S.deadzone(v, dz)
    elif m == "acclim":
        PC._seed_limit_acceleration = lambda self, v, vel, dt: v
    elif m == "intreset":
        PC._seed_reset_integrals = lambda self, flags: None
    elif m == "bumpless":
        PC._seed_bumpless_velocity_entry = lambda self, v, vel, vd: v
    elif m == "drag":
        PC._drag_feed_forward = lambda self, a, v: a
    elif m == "bymode":
        PC._seed_thrust_by_mode = lambda self, v, flags: v
    elif m == "mindown":
        orig = cm.acc_to_thrust
        pcm.acc_to_thrust = lambda acc, h, tilt, tmin: orig(acc, h, tilt, -10.0)
    elif m == "tilt":
        cm.limit_tilt = lambda bz, a: bz
    elif m == "priority":
        pcm.thrust_priority = lambda thr, tmax, marg, tilt=None, tmin=None: thr
    elif m == "valid":
        C.input_valid = lambda *a: True
    elif m == "failsafe":
        PC._failsafe_setpoint = lambda self, vel: Setpoint()
    elif m == "landavg":
        orig = L.land_detector_step
        L.land_detector_step = C.land_detector_step = lambda s, *a, **k: orig(s, *a, **k)._replace(vel_avg=(0.0, 0.0, 0.0))
    elif m == "rollpitch":
        C.stick_roll_pitch = lambda s, t: (S.clamp(s.roll, -1, 1) * t, -S.clamp(s.pitch, -1, 1) * t)
    elif m == "yawlead":
        C.update_yaw_sp = lambda yaw_sp, yaw, rate, dt, rmax: yaw_sp if rate == 0.0 else cm.wrap_pi(yaw_sp + rate * dt)
    elif m == "constrainxy":
        def f(v0, v1, vmax):
            x, y = v0[0] + v1[0], v0[1] + v1[1]
            n = math.hypot(x, y)
            return (x, y) if n <= vmax else (x / n * vmax, y / n * vmax)
        pcm.constrain_xy = f
    elif m == "ground":
        orig = C.before
        C.before = lambda s, st: False if st == C.RAMPUP else orig(s, st)
    elif m == "htereset":
        orig = PC._seed_arming_edge
        def f(self, armed):
            h = self._hte
            orig(self, armed)
            self._hte = h
        PC._seed_arming_edge = f
    elif m == "hoverrescale":
        pcm.PositionControl.update_hover_thrust = lambda self, h: setattr(self, "hover_thrust", h)
    elif m == "bodyz_yaw":
        orig = cm.bodyz_to_dcm
        C.cm.bodyz_to_dcm = lambda bz, yaw: orig(bz, 0.0)
    else:
        raise SystemExit(f"unknown mutant {m}")



def pytest_configure(config):  # plugin entry, in the temp copy only (-p mutants, MUT_PATCH set)
    name = os.environ.get("MUT_PATCH", "")
    if name:
        _patch(name)

INTEGRATION_DIRS = ("tests/service/", "tests/reliability/", "tests/sim_link/", "tests/ops/", "tests/vehicle/", "tests/sim_physics/")
UNIT_FILES = ("tests/service/test_supervisor.py", "tests/service/test_control_task.py")  # fake clock / threads only
CLOSED_LOOP_FILES = ("tests/control/test_control_closed_loop.py", "tests/flightlog/test_sim_flight.py")


# ---------------------------------------------------------------------------- classification
_given_cache: dict[str, set[str]] = {}


def _property_tests(path: str) -> set[str]:
    """Test functions in ``path`` that run a hypothesis property (decorated with @given, or
    defining and calling one inside)."""
    if path not in _given_cache:
        names: set[str] = set()
        try:
            tree = ast.parse((ROOT / path).read_text())
        except (OSError, SyntaxError):
            tree = ast.Module(body=[], type_ignores=[])
        for node in tree.body:
            if isinstance(node, ast.FunctionDef) and node.name.startswith("test"):
                for sub in ast.walk(node):
                    if isinstance(sub, (ast.FunctionDef, ast.AsyncFunctionDef)):
                        for d in sub.decorator_list:
                            f = d.func if isinstance(d, ast.Call) else d
                            if (isinstance(f, ast.Name) and f.id == "given") or (isinstance(f, ast.Attribute) and f.attr == "given"):
                                names.add(node.name)
        # a test that calls a helper holding the property (the hostile socket's attack functions)
        helpers = {n.name for n in tree.body if isinstance(n, ast.FunctionDef) and not n.name.startswith("test")
                   and any(isinstance(s, ast.FunctionDef) and any((isinstance(d.func if isinstance(d, ast.Call) else d, ast.Name)
                           and (d.func if isinstance(d, ast.Call) else d).id == "given") for d in s.decorator_list) for s in ast.walk(n))}
        for node in tree.body:
            if isinstance(node, ast.FunctionDef) and node.name.startswith("test"):
                if any(isinstance(c, ast.Name) and c.id in helpers for c in ast.walk(node)):
                    names.add(node.name)
        _given_cache[path] = names
    return _given_cache[path]


def classify(nodeid: str) -> str:
    path, _, rest = nodeid.partition("::")
    func = re.split(r"[\[:]", rest)[0]
    kinds = []
    if func in _property_tests(path):
        kinds.append("property")
    if path in CLOSED_LOOP_FILES or (path.startswith(INTEGRATION_DIRS) and path not in UNIT_FILES):
        kinds.append("integration")
    return "+".join(kinds) or "example"


# ---------------------------------------------------------------------------- running
@dataclass
class Outcome:
    mutant: Mutant
    failed: list[str] = field(default_factory=list)
    passed: int = 0
    timed_out: bool = False
    error: str = ""
    wall_s: float = 0.0

    @property
    def strong(self) -> list[str]:
        return [t for t in self.failed if classify(t) != "example"]

    @property
    def verdict(self) -> str:
        if self.error:
            return "ERROR"
        if self.strong:
            return "caught"
        if self.failed:
            return "examples only"
        return "TIMEOUT" if self.timed_out else "SURVIVED"


def _copy_repo(dst: Path) -> None:
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout.split(b"\0")
    for f in files:
        if not f:
            continue
        rel = f.decode()
        src = ROOT / rel
        if not src.is_file():
            continue  # deleted in the work tree
        out = dst / rel
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, out)


def _apply(root: Path, path: str, edits: tuple[tuple[str, str], ...]) -> None:
    p = root / path
    text = p.read_text()
    for old, new in edits:
        n = text.count(old)
        if n != 1:
            raise ValueError(f"{path}: the line to break occurs {n} times (not once): {old[:70]!r}")
        text = text.replace(old, new)
    p.write_text(text)


_RESULT = re.compile(r"^(tests/\S.*?) (PASSED|FAILED|ERROR|SKIPPED|XFAIL|XPASS)\b")


def run_mutant(m: Mutant, quiet: bool = False) -> Outcome:
    out = Outcome(m)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="offboardd-mutant-") as tmp:
        root = Path(tmp) / "repo"
        _copy_repo(root)
        try:
            if m.edits:
                _apply(root, m.path, m.edits)
            for path, edits in m.extra:
                _apply(root, path, edits)
        except ValueError as e:
            out.error = str(e)
            return out
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(root), str(root / "bench")]), PYTHONDONTWRITEBYTECODE="1",
                   MUT_PATCH=m.patch)
        env.pop("PYTEST_XDIST_WORKER", None)
        cmd = [sys.executable, "-m", "pytest", *m.tests, "-v", "-n", "0", "-p", "no:cacheprovider", "--hypothesis-seed=0",
               "--hypothesis-profile=mutants", "-o", "addopts=", "--timeout", str(int(m.budget_s))] + (["-p", "mutants"] if m.patch else [])
        proc = subprocess.Popen(cmd, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                start_new_session=True)
        end = time.monotonic() + m.budget_s
        assert proc.stdout is not None
        try:
            fd = proc.stdout.fileno()
            buf = ""
            tail = ""
            while True:
                if time.monotonic() > end:
                    out.timed_out = True
                    break
                ready, _, _ = select.select([fd], [], [], 0.5)
                chunk = os.read(fd, 1 << 16).decode(errors="replace") if ready else ""
                if ready and not chunk:
                    proc.wait()
                    break
                if chunk:
                    tail = (tail + chunk)[-3000:]
                    buf += chunk
                    *lines, buf = buf.split("\n")
                    for line in lines:
                        mres = _RESULT.match(line)
                        if mres:
                            if mres.group(2) in ("FAILED", "ERROR"):
                                if mres.group(1) not in out.failed:
                                    out.failed.append(mres.group(1))
                            elif mres.group(2) == "PASSED":
                                out.passed += 1
                elif proc.poll() is not None:
                    break
        finally:
            if proc.poll() is None:
                with_suppress = (ProcessLookupError, PermissionError)
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except with_suppress:
                    pass
            proc.wait()
        if not out.failed and not out.passed and not out.timed_out:
            out.error = "no test ran: " + tail[-600:].replace("\n", " ")
    out.wall_s = time.monotonic() - t0
    if not quiet:
        print(f"MUTANT {m.name:30s} {out.verdict:13s} failed={len(out.failed)} passed={out.passed} {out.wall_s:.0f} s",
              file=sys.stderr, flush=True)
    return out


def table(results: list[Outcome]) -> str:
    rows = ["| Mutant | Behaviour broken | Verdict | Caught by (class) |", "|---|---|---|---|"]
    for r in results:
        names = [f"`{t}` ({classify(t)})" for t in (r.strong or r.failed)]
        shown = ", ".join(names[:5]) + (f", +{len(names) - 5} more" if len(names) > 5 else "")
        if r.error:
            shown = r.error
        rows.append(f"| `{r.mutant.name}` | {r.mutant.behaviour} | {r.verdict} | {shown or '-'} |")
    return "\n".join(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="*", metavar="NAME")
    ap.add_argument("--law", action="store_true", help="also the control-law mutants (tests/control)")
    ap.add_argument("--list", action="store_true")
    args = ap.parse_args()
    pool = MUTANTS + LAW_MUTANTS
    chosen = [m for m in pool if (args.only and m.name in args.only) or (not args.only and (m.group == "safety" or args.law))]
    unknown = set(args.only or ()) - {m.name for m in pool}
    if unknown:
        print(f"unknown mutants: {', '.join(sorted(unknown))}", file=sys.stderr)
        return 64
    if args.list:
        for m in pool:
            print(f"{m.name:30s} {m.group:7s} {m.behaviour}")
        return 0
    t0 = time.monotonic()
    results = [run_mutant(m) for m in chosen]
    print(table(results))
    n = len(results)
    caught = sum(r.verdict == "caught" for r in results)
    weak = sum(r.verdict == "examples only" for r in results)
    survived = sum(r.verdict in ("SURVIVED", "ERROR") for r in results)
    timeouts = sum(r.verdict == "TIMEOUT" for r in results)
    print(f"mutants total={n} caught={caught} examples_only={weak} survived={survived} timeout={timeouts} "
          f"wall_s={time.monotonic() - t0:.0f}")
    return 0 if caught == n else 1


if __name__ == "__main__":
    sys.exit(main())
