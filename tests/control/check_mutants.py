"""Break each seed step in turn and check that tests/control notices (not collected by pytest).

Usage: /work/venv/bin/python tests/control/check_mutants.py [NAME ...]
Each mutant runs ``pytest tests/control -x`` in a subprocess with this file loaded as a plugin
(``MUT=<name>``), which patches one step out before the tests import the law. Prints one line
per mutant, ``killed`` (some test failed, as it must) or ``SURVIVED``; last line
``mutants killed=K survived=S``. Exit status 1 if any survived.
"""

from __future__ import annotations

import os
import subprocess
import sys
import types
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent

# Source mutations: (module, old text, new text) -- the step's line(s) removed or broken.
SOURCE = {
    "vertical_aw": ("daemon.control.position_control", "            ez = 0.0\n            sat_z = True", "            sat_z = True"),
    "tracking_aw": ("daemon.control.position_control", "arw = 2.0 / max(gains_p[0], 1e-2)", "arw = 0.0"),
    "int_clamp": ("daemon.control.position_control", "vi[2] = clamp(vi[2], -G, G)", "pass"),
    "track_pos_xy": ("daemon.control.controller", "self._pos_sp[0], self._pos_sp[1] = pos[0], pos[1]  # seed: _pos_sp = _pos", "pass"),
    "track_pos_z": ("daemon.control.controller", "self._pos_sp[2] = pos[2]  # seed: _pos_sp(2) = _pos(2)", "pass"),
    "throttle_curve": ("daemon.control.sticks", "    t = clamp(throttle, 0.0, 1.0)\n", "    t = clamp(throttle, 0.0, 1.0)\n    return thr_min + (thr_max - thr_min) * t\n"),
    "offboard_idle": ("daemon.control.controller", "if mode_ok and mode is Mode.OFFBOARD and isinstance(ofb, OffboardSetpoint) and ofb.idle is True:", "if False:"),
    "wp_advance": ("daemon.control.auto", "            if dist < radius:", "            if False:"),
    "follow_ff": ("daemon.control.auto", "vel=tv)", "vel=NAN3)"),
    "ground_yaw": ("daemon.control.controller", "self._yaw_sp = t.yaw  # do not move yaw while sitting on the ground", "pass"),
    "hte_update": ("daemon.control.hover_thrust_estimator", "h = clamp(h + K * innov, 0.1, 0.9)", "pass"),
    "tilt_comp": ("daemon.control.control_math", "    collective /= bz[2]\n", ""),
    "hover_scale": ("daemon.control.control_math", "collective = acc[2] * (hover_thrust / G) - hover_thrust", "collective = acc[2] * 0.05 - hover_thrust"),
    "ramp": ("daemon.control.takeoff", "        return init + s.ramp_progress * (desired_up - init)", "        return desired_up"),
    "spoolup": ("daemon.control.takeoff", "if st == SPOOLUP and armed_for >= spoolup_time_s:", "if st == SPOOLUP:"),
    "tilt_lnd": ("daemon.control.controller", "tilt = p.tilt_max_air_rad if flying else p.tilt_max_lnd_rad", "tilt = p.tilt_max_air_rad"),
    "land_low_thrust": ("daemon.control.land_detector", "    if low_thrust and slow:", "    if slow:"),
    "yaw_stick": ("daemon.control.sticks", "    return deadzone(s.yaw, p.man_deadzone) * p.man_yaw_max_rad_s", "    return 0.0"),
    "takeoff_rel": ("daemon.control.auto", "target_z = o[2] - float(task.alt_m)", "target_z = -float(task.alt_m)"),
    "cruise": ("daemon.control.auto", "lim_xy = cruise if math.isfinite(cruise) and cruise > 0 else p.xy_cruise", "lim_xy = p.xy_vel_max"),
}
PATCH = [
    "arming", "estreset", "veld", "hold", "deadzone", "expo", "acclim", "intreset", "bumpless", "drag",
    "bymode", "mindown", "tilt", "priority", "valid", "failsafe", "landavg", "rollpitch", "yawlead",
    "constrainxy", "ground", "htereset", "hoverrescale", "bodyz_yaw",
]


def _load_mutated(modname: str, old: str, new: str) -> None:
    path = ROOT / (modname.replace(".", "/") + ".py")
    src = path.read_text()
    if old not in src:
        raise SystemExit(f"mutant text not found in {path}: {old!r}")
    mod = types.ModuleType(modname)
    mod.__file__ = str(path)
    mod.__package__ = modname.rpartition(".")[0]
    sys.modules[modname] = mod
    exec(compile(src.replace(old, new, 1), str(path), "exec"), mod.__dict__)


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


def pytest_configure(config):  # plugin entry: runs before the tests import the law
    m = os.environ.get("MUT", "")
    if m in SOURCE:
        modname, old, new = SOURCE[m]
        # load the law's modules in dependency order so the mutated one is what the others import
        _load_mutated(modname, old, new)
    elif m:
        _patch(m)


def main(names: list[str]) -> int:
    names = names or [*PATCH, *SOURCE]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), str(ROOT), os.environ.get("PYTHONPATH", "")]))
    killed = survived = 0
    for m in names:
        r = subprocess.run(
            [sys.executable, "-m", "pytest", str(HERE), "-x", "-q", "-p", "no:cacheprovider", "-p", "check_mutants",
             "--hypothesis-seed=0"],
            env=dict(env, MUT=m), cwd=ROOT, capture_output=True, text=True, timeout=600,
        )
        if r.returncode == 1:
            killed += 1
            print(f"{m}: killed")
        elif r.returncode == 0:
            survived += 1
            print(f"{m}: SURVIVED")
        else:
            survived += 1
            print(f"{m}: ERROR rc={r.returncode}\n{r.stdout[-2000:]}{r.stderr[-2000:]}")
    print(f"mutants killed={killed} survived={survived}")
    return 1 if survived else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
