"""The seed's module loop: PX4's mc_pos_control main loop as one pure ``update`` per estimate.

``PositionController.update(state, inputs, dt_s)`` walks the steps of
``shared/seed/mc_pos_control_notes.en.md`` in the seed's order; each step is a method named
after it (``_seed_*``) so a reader of the seed finds it. Where the 2016 formulation and today's
PX4 differ, today's is flown and the seed's line is quoted in the docstring. No I/O, no clock:
time is ``dt_s``; same inputs give the same outputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import control_math as cm
from .auto import NAN3, AutoState, Setpoint, auto_setpoint, shift_auto_state
from .smoothing import attitude_lag_lead, shaped_drag_velocity
from .control_math import G, Vec3, clamp, finite3
from .hover_thrust_estimator import HteState, hte_init, hte_step
from .land_detector import LandDetectorState, land_detector_step
from .modes import LoopFlags, begin_tick, mode_flags
from .params import ControlParams
from .position_control import PositionControl, VelocityResult, input_valid, position_control
from .sticks import (
    hold_engaged,
    stick_climb_rate,
    stick_roll_pitch,
    stick_velocity_xy,
    stick_yaw_rate,
    sticks_valid,
    throttle_to_thrust,
    update_yaw_sp,
)
from .takeoff import FLIGHT, RAMPUP, TakeoffStatus, before, ramp_initial_vz, takeoff_step, upward_velocity_limit
from .types import ControlInput, ControlOutput, Mode, OffboardSetpoint, Sticks, VehicleState, make_output

NAN = math.nan
_isf = math.isfinite
DT_MIN_S, DT_MAX_S = 0.002, 0.040
# Acceleration commanded while sitting on the ground before the ramp-up: far more than gravity
# downwards, so the thrust goes to its minimum (PX4 uses the same trick, 100 m/s^2).
GROUND_IDLE_ACC_DOWN = 100.0
# Failsafe without vertical velocity: a gentle descent, a bit below hover (PX4: 0.3 m/s^2).
FAILSAFE_BLIND_DESCENT_ACC = 0.3
# FlightTask::_checkTakeoff: a setpoint this far above / this fast upwards asks for a takeoff.
TAKEOFF_MIN_ALT_M = 0.2
TAKEOFF_MIN_CLIMB_M_S = 0.3


def _vec3(a: object) -> Vec3:
    """np array / sequence of 3 -> float tuple; anything else -> NaN (bad input, not a crash)."""
    try:
        v = a.tolist() if type(a) is np.ndarray else list(a)  # type: ignore[union-attr]
        if len(v) == 3:
            return (float(v[0]), float(v[1]), float(v[2]))
    except (TypeError, ValueError):
        pass
    return NAN3


def _quat(a: object) -> tuple[float, float, float, float] | None:
    try:
        v = a.tolist() if type(a) is np.ndarray else list(a)  # type: ignore[union-attr]
        if len(v) == 4:
            w, x, y, z = float(v[0]), float(v[1]), float(v[2]), float(v[3])
            n = math.sqrt(w * w + x * x + y * y + z * z)
            if _isf(n) and n > 1e-6:
                return (w / n, x / n, y / n, z / n)
    except (TypeError, ValueError):
        pass
    return None


def _float(x: object) -> float:
    """Any number -> float; anything else -> NaN (bad input is handled as invalid, never raised)."""
    try:
        return float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return NAN


def _counter(x: object, prev: int | None) -> int | None:
    try:
        return int(x)  # type: ignore[call-overload]
    except (TypeError, ValueError):
        return prev


def _same3(a: Vec3, b: Vec3) -> bool:
    """Equal element-wise, NaN equal to NaN (an unchanged setpoint with uncontrolled axes)."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return (a0 == b0 or (a0 != a0 and b0 != b0)) and (a1 == b1 or (a1 != a1 and b1 != b1)) and (a2 == b2 or (a2 != a2 and b2 != b2))


@dataclass(slots=True)
class _Tick:
    """Per-tick scratch the steps share (not kept across ticks)."""

    pos: Vec3
    vel: Vec3
    yaw: float
    dt: float
    acc_z: float = NAN  # measured vertical acceleration (NED, gravity removed), if given
    flying: bool = False
    failsafe: bool = False
    valid: bool = True


class PositionController:
    """PX4-style multicopter position controller; see the module docstring."""

    def __init__(self, params: ControlParams) -> None:
        self._p = params
        self._g = self._gains(params)
        self.reset()

    # ------------------------------------------------------------------ public API
    def set_params(self, params: ControlParams) -> None:
        """Apply new gains/limits without an output bump.

        A hover-thrust change is absorbed into the vertical integrator (PX4 updateHoverThrust);
        a P or D gain change is absorbed too (the integrator takes the old minus the new term,
        using the last error), so the next output equals the last one for the same state.
        """
        old, self._p = self._p, params
        self._g = self._gains(params)
        pc = self._pc
        e, vd = self._last_vel_err, self._last_vel_dot
        gp_old, gp_new = self._gains(old)[0], self._gains(params)[0]
        gd_old, gd_new = self._gains(old)[2], self._gains(params)[2]
        for i in range(3):
            if _isf(e[i]):
                pc.vel_int[i] += (gp_old[i] - gp_new[i]) * e[i]
            if _isf(vd[i]):
                pc.vel_int[i] -= (gd_old[i] - gd_new[i]) * vd[i]
        pc.vel_int[2] = clamp(pc.vel_int[2], -G, G)
        if params.hover_thrust != old.hover_thrust and not self._flying_hte():
            pc.update_hover_thrust(params.hover_thrust)
        if not self._was_armed:
            self._hte = hte_init(params.hover_thrust, params.hte_ht_err_init)

    def reset(self) -> None:
        """Forget everything: as freshly constructed (disarmed, on the ground)."""
        p = self._p
        self._pc = PositionControl(p.hover_thrust)
        self._was_armed = False
        # the seed's setpoint/integral reset flags
        self._reset_pos_sp = self._reset_alt_sp = self._reset_yaw_sp = True
        self._reset_int_xy = self._reset_int_z = True
        self._pos_hold_engaged = self._alt_hold_engaged = False
        # True unless the last tick flew MANUAL/ALTCTL in the air: only that entry is bumpless
        self._control_vel_enabled_prev = True
        self._pos_sp: list[float] = [NAN, NAN, NAN]  # the seed's _pos_sp (held setpoints)
        self._yaw_sp = NAN
        self._vel_sp_prev: Vec3 = (0.0, 0.0, 0.0)
        self._vel_sp_prev_from_state = False  # next tick: start from the measured velocity
        # velocity derivative (the seed's vel_err_d input), low-passed at MPC_VELD_LP
        self._vel_prev: Vec3 | None = None
        self._vel_dot: Vec3 = (0.0, 0.0, 0.0)
        self._mode: Mode | None = None
        self._xy_reset_counter: int | None = None
        self._z_reset_counter: int | None = None
        self._pos_prev: Vec3 = NAN3
        self._ofb_raw_pos: Vec3 = NAN3
        self._ofb_shift: Vec3 = (0.0, 0.0, 0.0)
        self._auto = AutoState()
        self._takeoff = TakeoffStatus()
        self._land = LandDetectorState()
        self._hte: HteState = hte_init(p.hover_thrust, p.hte_ht_err_init)
        self._thr_prev: Vec3 = (0.0, 0.0, 0.0)
        self._acc_sp_prev: Vec3 = (0.0, 0.0, 0.0)
        self._last_vel_err: Vec3 = NAN3
        self._last_vel_dot: Vec3 = NAN3

    def restart_in_air(self) -> None:
        """Take over (or restart on) a vehicle that is already flying.

        Like ``reset()`` -- integrators, held setpoints, filters, mode and task forgotten -- but
        armed and in the air: no arming edge, no spool-up or ramp (which would drop the
        vehicle), the land detector starts "not landed", the velocity setpoint continues from
        the measured velocity, and the hover-thrust estimate is kept (same vehicle).
        """
        hte = self._hte
        self.reset()
        self._hte = hte
        self._was_armed = True
        self._takeoff = TakeoffStatus(FLIGHT, self._p.spoolup_time_s, 1.0)
        self._land = LandDetectorState(landed=False)
        self._vel_sp_prev_from_state = True

    @property
    def params(self) -> ControlParams:
        return self._p

    def update(self, state: VehicleState, inputs: ControlInput, dt_s: float) -> ControlOutput:
        dt = _float(dt_s)
        dt = clamp(dt, DT_MIN_S, DT_MAX_S) if _isf(dt) else DT_MAX_S
        pos, vel = _vec3(state.pos_ned), _vec3(state.vel_ned)
        yaw = _float(state.yaw_rad)
        if not _isf(yaw):  # the heading from the attitude only when it is not given
            q = _quat(state.q_ned_frd)
            yaw = cm.yaw_from_quat(q) if q else NAN
        try:
            armed = bool(state.armed)
        except (TypeError, ValueError):
            armed = self._was_armed  # unreadable flag: no arming edge from it
        mode_ok = isinstance(inputs.mode, Mode)
        mode = inputs.mode if mode_ok else Mode.OFFBOARD  # an unknown mode flies the failsafe
        t = _Tick(pos=pos, vel=vel, yaw=yaw, dt=dt)
        try:
            t.acc_z = float(state.acc_ned[2])
        except (TypeError, ValueError, IndexError, AttributeError):
            pass  # no acceleration in the state: the filtered velocity derivative stands in (NaN default)

        self._seed_arming_edge(armed)
        self._seed_estimator_reset(state, pos)
        vel_dot = self._seed_vel_err_d(vel, dt)
        if mode is not self._mode:
            self._on_mode_change(self._mode, mode)
        self._mode = mode
        if self._reset_yaw_sp or not _isf(self._yaw_sp):
            self._yaw_sp = yaw if _isf(yaw) else 0.0
            self._reset_yaw_sp = False
        self._seed_update_hover_thrust()
        flags = mode_flags(mode)

        # --- setpoint from the mode (control_manual / control_offboard / control_auto) --------
        if mode is Mode.MANUAL and sticks_valid(inputs.sticks):
            return self._seed_manual_attitude(inputs, t, armed)
        ofb = inputs.offboard
        if mode_ok and mode is Mode.OFFBOARD and isinstance(ofb, OffboardSetpoint) and ofb.idle is True:
            return self._seed_offboard_idle(t, armed)

        sp: Setpoint | None = None
        try:
            if not mode_ok:
                pass
            elif flags.manual:
                if sticks_valid(inputs.sticks):
                    loop = begin_tick(mode, self._pos_hold_engaged, self._alt_hold_engaged)
                    sp = self._seed_control_manual(inputs, loop, t)
            elif flags.offboard:
                sp = self._seed_control_offboard(ofb, t)
            else:
                sp = self._seed_control_auto(inputs.auto, t)
        except (TypeError, ValueError, AttributeError, IndexError):
            sp = None  # a malformed setpoint is an invalid one: the failsafe below flies

        # --- input validity at the door, failsafe setpoint otherwise --------------------------
        valid = sp is not None and input_valid(sp.pos, sp.vel, sp.acc, pos, vel, vel_dot)
        if not valid:
            sp = self._failsafe_setpoint(vel)
            t.failsafe = True
            if not input_valid(sp.pos, sp.vel, sp.acc, pos, vel, vel_dot):  # vel NaN too
                sp = Setpoint(acc=(0.0, 0.0, FAILSAFE_BLIND_DESCENT_ACC))
        assert sp is not None
        t.valid = valid

        return self._seed_normal_modes(sp, flags, t, armed, vel_dot)

    # ------------------------------------------------------------------ seed steps
    def _seed_arming_edge(self, armed: bool) -> None:
        """Seed: ``if (flag_armed && !was_armed)`` reset pos/alt/yaw setpoints, ``_vel_sp_prev``
        and both integrals. Disarming resets the hover-thrust estimate to the profile's value."""
        if armed and not self._was_armed:
            self._reset_pos_sp = self._reset_alt_sp = True
            self._vel_sp_prev = (0.0, 0.0, 0.0)
            self._reset_int_z = self._reset_int_xy = True
            self._reset_yaw_sp = True
            self._pc.reset_integral()
            self._pos_sp = [NAN, NAN, NAN]
            self._pos_hold_engaged = self._alt_hold_engaged = False
            self._control_vel_enabled_prev = True
        if not armed and self._was_armed:
            self._hte = hte_init(self._p.hover_thrust, self._p.hte_ht_err_init)
        self._was_armed = armed

    def _seed_estimator_reset(self, state: VehicleState, pos: Vec3) -> None:
        """Estimator reset (counter changed): shift every held setpoint by the observed jump and
        restart the derivative filter, so a reset is not flown as a step (PX4 today)."""
        xy_c = _counter(state.xy_reset_counter, self._xy_reset_counter)
        z_c = _counter(state.z_reset_counter, self._z_reset_counter)
        prev = self._pos_prev
        dx = dy = dz = 0.0
        if self._xy_reset_counter is not None and xy_c != self._xy_reset_counter:
            if _isf(pos[0]) and _isf(prev[0]) and _isf(pos[1]) and _isf(prev[1]):
                dx, dy = pos[0] - prev[0], pos[1] - prev[1]
            self._vel_prev = None
        if self._z_reset_counter is not None and z_c != self._z_reset_counter:
            if _isf(pos[2]) and _isf(prev[2]):
                dz = pos[2] - prev[2]
            self._vel_prev = None
        if dx or dy or dz:
            d = (dx, dy, dz)
            self._pos_sp = [self._pos_sp[i] + d[i] for i in range(3)]
            self._auto = shift_auto_state(self._auto, d)
            s = self._ofb_shift
            self._ofb_shift = (s[0] + dx, s[1] + dy, s[2] + dz)
        self._xy_reset_counter, self._z_reset_counter = xy_c, z_c
        self._pos_prev = pos

    def _seed_vel_err_d(self, vel: Vec3, dt: float) -> Vec3:
        """Seed ``vel_err_d``: derivative of the measured velocity, low-passed at MPC_VELD_LP.

        (The seed's sign convention is negated; today's law subtracts ``Kd * vel_dot``.)
        """
        prev = self._vel_prev
        fc = self._p.vel_deriv_lp_hz
        if prev is None or not finite3(vel) and not finite3(prev):
            out = (0.0, 0.0, 0.0)
        else:
            a = 1.0
            if fc > 0.0:
                b = 2.0 * math.pi * fc * dt
                a = b / (1.0 + b)
            vd = self._vel_dot

            def axis(v: float, pv: float, d: float) -> float:
                if _isf(v) and _isf(pv):
                    return d + a * ((v - pv) / dt - d)
                return 0.0 if _isf(v) else NAN  # restart from zero when the axis comes back

            out = (axis(vel[0], prev[0], vd[0]), axis(vel[1], prev[1], vd[1]), axis(vel[2], prev[2], vd[2]))
        self._vel_prev = vel
        self._vel_dot = out
        return out

    def _on_mode_change(self, prev: Mode | None, mode: Mode) -> None:
        """Entering a mode: hold where we are (pos/alt setpoints reset on the next use), hold
        the current heading, forget the previous AUTO task and offboard shift."""
        self._reset_pos_sp = self._reset_alt_sp = True
        self._reset_yaw_sp = True
        self._auto = AutoState()
        self._ofb_shift = (0.0, 0.0, 0.0)
        self._ofb_raw_pos = NAN3

    def _seed_update_hover_thrust(self) -> None:
        """Fly the hover-thrust estimate once it is trusted (else MPC_THR_HOVER); a change is
        absorbed by the integrator (no thrust bump)."""
        p = self._p
        if self._flying_hte():
            if self._hte.valid:
                self._pc.update_hover_thrust(self._hte.hover)
        elif before(self._takeoff, RAMPUP):
            # on the ground the integrators are zero anyway: take the profile's value as is
            self._pc.set_hover_thrust(p.hover_thrust)

    def _flying_hte(self) -> bool:
        return self._p.use_hte >= 0.5 and not before(self._takeoff, RAMPUP)

    def _seed_control_manual(self, inputs: ControlInput, loop: LoopFlags, t: _Tick) -> Setpoint:
        """Seed ``control_manual(dt)``: sticks -> velocity setpoints, hold engaging when centred.

        Vertical (ALTCTL, POSCTL): throttle -> climb rate; alt hold when centred and |vz| is
        below MPC_HOLD_MAX_Z. Horizontal: POSCTL sticks -> velocity, position hold when centred
        and slow (MPC_HOLD_MAX_XY); ALTCTL sticks -> roll/pitch (as a horizontal acceleration,
        today's formulation, which the thrust mapping turns back into exactly that tilt).
        Where a position is not held it "takes the current position as setpoint", so that a
        hold engages where the vehicle is.
        """
        p, s = self._p, inputs.sticks
        assert s is not None
        pos, vel, yaw = t.pos, t.vel, t.yaw
        flags = mode_flags(inputs.mode)
        run_pos, run_alt = loop.run_pos_control, loop.run_alt_control
        # vertical axis
        vz_req = stick_climb_rate(s, p)
        speed_z = abs(vel[2]) if _isf(vel[2]) else math.inf
        self._alt_hold_engaged = hold_engaged(loop.alt_hold_engaged, vz_req == 0.0, speed_z, p.hold_max_z)
        if self._alt_hold_engaged:
            if self._reset_alt_sp or not _isf(self._pos_sp[2]):
                self._pos_sp[2] = pos[2]
                self._reset_alt_sp = False
        else:
            run_alt = False
            self._pos_sp[2] = pos[2]  # seed: _pos_sp(2) = _pos(2)
            self._reset_alt_sp = False
        pos_sp = [NAN, NAN, self._pos_sp[2] if run_alt else NAN]
        vel_ff = [NAN, NAN, NAN if run_alt else vz_req]
        acc_ff = [NAN, NAN, NAN]
        # horizontal axes
        if flags.position:
            vxy = stick_velocity_xy(s, yaw if _isf(yaw) else self._yaw_sp, p)
            speed_xy = math.hypot(vel[0], vel[1]) if _isf(vel[0]) and _isf(vel[1]) else math.inf
            self._pos_hold_engaged = hold_engaged(loop.pos_hold_engaged, vxy == (0.0, 0.0), speed_xy, p.hold_max_xy)
            if self._pos_hold_engaged:
                if self._reset_pos_sp or not (_isf(self._pos_sp[0]) and _isf(self._pos_sp[1])):
                    self._pos_sp[0], self._pos_sp[1] = pos[0], pos[1]
                    self._reset_pos_sp = False
                pos_sp[0], pos_sp[1] = self._pos_sp[0], self._pos_sp[1]
            else:
                run_pos = False
                self._pos_sp[0], self._pos_sp[1] = pos[0], pos[1]  # seed: _pos_sp = _pos
                self._reset_pos_sp = False
                vel_ff[0], vel_ff[1] = vxy
        else:
            # ALTCTL: "roll / pitch in altctl and manual from the RC sticks". Today's law takes
            # an acceleration; a_xy = -g * z_b,xy / z_b,z gives back exactly that body z axis.
            # Seed: velocity control disabled -> ``_vel_sp(0) = 0; _vel_sp(1) = 0``.
            self._pos_hold_engaged = False
            self._pos_sp[0], self._pos_sp[1] = pos[0], pos[1]
            vel_ff[0] = vel_ff[1] = 0.0
            roll, pitch = stick_roll_pitch(s, p.man_tilt_max_rad)
            _, _, bz = cm.euler_to_dcm(roll, pitch, self._yaw_sp)
            acc_ff[0], acc_ff[1] = -G * bz[0] / bz[2], -G * bz[1] / bz[2]
        yaw_rate = self._seed_manual_yaw(s, t)
        return Setpoint(
            (pos_sp[0], pos_sp[1], pos_sp[2]),
            (vel_ff[0], vel_ff[1], vel_ff[2]),
            (acc_ff[0], acc_ff[1], acc_ff[2]),
            self._yaw_sp,
            yaw_rate,
        )

    def _seed_manual_yaw(self, s: Sticks, t: _Tick) -> float:
        """Seed: yaw (1) heading hold -- the setpoint stays; (2) yaw stick -> rate limited by
        MPC_MAN_Y_MAX, the setpoint not leading by more than it can track. Not on the ground.
        Returns the stick's yaw rate (the feed-forward)."""
        rate = stick_yaw_rate(s, self._p)
        if self._land.landed or before(self._takeoff, RAMPUP):
            if _isf(t.yaw):
                self._yaw_sp = t.yaw  # do not move yaw while sitting on the ground
            return 0.0
        self._yaw_sp = update_yaw_sp(self._yaw_sp, t.yaw, rate, t.dt, self._p.man_yaw_max_rad_s)
        return rate

    def _seed_control_offboard(self, ofb: OffboardSetpoint | None, t: _Tick) -> Setpoint | None:
        """Seed ``control_offboard``: external pos/vel/acc per axis (NaN = not controlled), yaw
        (NaN = hold heading) or yaw rate. A position setpoint that does not change is shifted
        by estimator resets (PX4 shifts setpoints older than the estimate)."""
        if not isinstance(ofb, OffboardSetpoint):
            return None
        raw = _vec3(ofb.pos_ned)
        if not _same3(raw, self._ofb_raw_pos):
            self._ofb_shift = (0.0, 0.0, 0.0)
            self._ofb_raw_pos = raw
        s = self._ofb_shift
        pos_sp = (raw[0] + s[0], raw[1] + s[1], raw[2] + s[2])
        yaw_sp, rate = _float(ofb.yaw_rad), _float(ofb.yaw_rate_rad_s)
        if _isf(yaw_sp):
            self._yaw_sp = cm.wrap_pi(yaw_sp)
        elif _isf(rate):
            self._yaw_sp = update_yaw_sp(self._yaw_sp, t.yaw, rate, t.dt, abs(rate))
        return Setpoint(pos_sp, _vec3(ofb.vel_ned), _vec3(ofb.acc_ned), self._yaw_sp, rate)

    def _seed_control_auto(self, task: object, t: _Tick) -> Setpoint:
        """Seed ``control_auto``: takeoff, land, waypoints, follow-target (see auto.py)."""
        sp, self._auto = auto_setpoint(task, self._auto, t.pos, self._land.landed, self._p, t.vel, t.dt)
        if _isf(sp.yaw):
            self._yaw_sp = cm.wrap_pi(sp.yaw)
        return sp._replace(yaw=self._yaw_sp)

    def _failsafe_setpoint(self, vel: Vec3) -> Setpoint:
        """PX4 failsafe: stop (zero velocity) where velocity is known; without horizontal
        velocity, no horizontal acceleration and descend at MPC_LAND_SPEED; without vertical
        velocity, a gentle blind descent just below hover."""
        vx = vy = vz = NAN
        ax = ay = az = NAN
        if _isf(vel[0]) and _isf(vel[1]):
            vx = vy = 0.0
        else:
            ax = ay = 0.0
            vz = self._p.land_speed
        if _isf(vel[2]):
            if not _isf(vz):
                vz = 0.0
        else:
            vz, az = NAN, FAILSAFE_BLIND_DESCENT_ACC
        return Setpoint(vel=(vx, vy, vz), acc=(ax, ay, az), yaw=self._yaw_sp)

    def _seed_manual_attitude(self, inputs: ControlInput, t: _Tick, armed: bool) -> ControlOutput:
        """MANUAL: "roll / pitch from the RC sticks", yaw hold or stick rate, "thrust: in manual,
        from the throttle stick". No position/velocity loop runs: the seed's
        ``thrust_sp`` is zero on all axes outside altctl/posctl, then the attitude is overwritten
        from the sticks. Flags for the next altitude/position mode entry are raised here."""
        p, s = self._p, inputs.sticks
        assert s is not None
        self._reset_int_z = self._reset_int_xy = True
        self._control_vel_enabled_prev = False
        self._pos_hold_engaged = self._alt_hold_engaged = False
        self._pos_sp = list(t.pos)
        self._vel_sp_prev = cm.nan_to_zero(t.vel)
        self._takeoff = takeoff_step(self._takeoff, armed, self._land.landed, False, True, t.dt, p.spoolup_time_s, p.tko_ramp_t_s)
        yaw_rate = self._seed_manual_yaw(s, t)
        roll, pitch = stick_roll_pitch(s, p.man_tilt_max_rad)
        cx, cy, cz = cm.euler_to_dcm(roll, pitch, self._yaw_sp)
        thrust = throttle_to_thrust(s.throttle, self._pc.hover_thrust, p.thr_min, p.thr_max) if armed else 0.0
        thr = (-cz[0] * thrust, -cz[1] * thrust, -cz[2] * thrust)
        return self._finish(t, armed, cx, cy, cz, thr, acc_sp=self._acc_from_thrust(thr), vel_sp=NAN3, pos_sp=NAN3,
                            res=None, yaw_rate=yaw_rate)

    def _seed_offboard_idle(self, t: _Tick, armed: bool) -> ControlOutput:
        """Seed: offboard IDLE -> "every attitude setpoint value is set to zero" and thrust to
        idle. We keep the current heading rather than the seed's yaw 0 (no yaw command on the
        ground); the loops do not run and the integrators stay at zero."""
        p = self._p
        self._pc.reset_integral()
        self._control_vel_enabled_prev = True  # nothing to continue from idle
        self._vel_sp_prev = cm.nan_to_zero(t.vel)
        self._takeoff = takeoff_step(self._takeoff, armed, self._land.landed, False, False, t.dt, p.spoolup_time_s, p.tko_ramp_t_s)
        yaw = t.yaw if _isf(t.yaw) else self._yaw_sp
        self._yaw_sp = yaw
        cx, cy, cz = cm.euler_to_dcm(0.0, 0.0, yaw)
        return self._finish(t, armed, cx, cy, cz, (0.0, 0.0, 0.0), acc_sp=(0.0, 0.0, G), vel_sp=NAN3, pos_sp=NAN3,
                            res=None, yaw_rate=NAN)

    def _seed_normal_modes(self, sp: Setpoint, flags, t: _Tick, armed: bool, vel_dot: Vec3) -> ControlOutput:
        """Seed "otherwise (the normal flying modes)": takeoff handling, P position loop,
        velocity limits, acceleration limiting against ``_vel_sp_prev``, integral resets,
        bumpless entry, velocity PID -> acceleration -> thrust, thrust -> attitude."""
        p, pos, vel, dt = self._p, t.pos, t.vel, t.dt

        # --- takeoff (spool-up, ramp-up, idle on the ground) --------------------------------
        want = self._want_takeoff(sp, pos, flags.offboard)
        self._takeoff = takeoff_step(self._takeoff, armed, self._land.landed, want, False, dt, p.spoolup_time_s, p.tko_ramp_t_s)
        flying = self._takeoff.state == FLIGHT
        t.flying = flying
        on_ground = before(self._takeoff, RAMPUP)
        if on_ground:
            # "no corrections before takeoff": idle thrust, integrators held at zero
            sp = Setpoint(acc=(0.0, 0.0, GROUND_IDLE_ACC_DOWN), yaw=sp.yaw)
            self._pc.reset_integral()
        elif not flying and (_isf(sp.pos[2]) or _isf(sp.vel[2])):
            sp = sp._replace(acc=(sp.acc[0], sp.acc[1], NAN))  # the ramp is not amended by feed-forward

        lim_xy = sp.lim_xy if _isf(sp.lim_xy) else p.xy_vel_max
        up = sp.lim_up if _isf(sp.lim_up) else p.z_vel_max_up
        lim_up = min(upward_velocity_limit(self._takeoff, up, p.z_vel_p_acc), p.z_vel_max_up)
        lim_dn = max(sp.lim_dn if _isf(sp.lim_dn) else p.z_vel_max_dn, 0.0)
        tilt = p.tilt_max_air_rad if flying else p.tilt_max_lnd_rad
        if flags.manual and not flags.velocity and not t.failsafe:
            tilt = min(tilt, p.man_tilt_max_rad)  # ALTCTL: the sticks' tilt limit holds throughout
        thr_min = p.thr_min if flying else 0.0

        # --- position P loop with the velocity limits (P before feed-forward) ---------------
        vel_sp = position_control(sp.pos, pos, sp.vel, p.xy_p, p.z_p, lim_xy, lim_up, lim_dn)

        if not t.failsafe:
            vel_sp = self._seed_thrust_by_mode(vel_sp, flags)

        # --- acceleration limiting against _vel_sp_prev -------------------------------------
        vel_sp = self._seed_limit_acceleration(vel_sp, vel, dt)
        if on_ground:
            # the velocity the ramp starts from (zero thrust), so the ramp has no step
            self._vel_sp_prev = (0.0, 0.0, -ramp_initial_vz(p.z_vel_p_acc))

        # --- integral resets (seed: reset_int_z / reset_int_xy) -----------------------------
        self._seed_reset_integrals(flags)

        # --- bumpless entry into velocity control from MANUAL/ALTCTL ------------------------
        if not self._control_vel_enabled_prev and flags.velocity and not on_ground:
            vel_sp = self._seed_bumpless_velocity_entry(vel_sp, vel, vel_dot)
        self._control_vel_enabled_prev = flags.velocity or on_ground

        # --- feed-forward: setpoint acceleration + linear drag (OFB_DRAG_XY/Z) --------------
        acc_ff, vel_drag = sp.acc, vel_sp
        if _isf(sp.jerk[0]) or _isf(sp.jerk[2]):
            # a shaped reference carries the motion in its own velocity: the drag is fed forward on
            # that, and the position correction keeps the drag's natural damping (no overshoot)
            vel_drag = shaped_drag_velocity(vel_sp, sp.vel, sp.jerk)
        if flying and p.att_lag_s > 0.0:  # OFB_ATT_LAG: lead a shaped reference by the attitude lag
            acc_ff, vel_drag = attitude_lag_lead(sp.acc, sp.jerk, vel_drag, p.att_lag_s)
        if flying and (p.drag_lin_xy > 0.0 or p.drag_lin_z > 0.0):
            acc_ff = self._drag_feed_forward(acc_ff, vel_drag)

        # --- velocity PID -> acceleration -> thrust (today's PX4) ---------------------------
        gp, gi, gd = self._g
        res = self._pc.velocity_control(
            vel_sp, vel, vel_dot, acc_ff, dt, gp, gi, gd, tilt, thr_min, p.thr_max, p.thr_xy_marg,
            integrate=not on_ground,
        )
        self._last_vel_err = (vel_sp[0] - vel[0], vel_sp[1] - vel[1], vel_sp[2] - vel[2])
        self._last_vel_dot = vel_dot
        thr = self._seed_no_downward_thrust(res.thr_sp)

        # --- thrust -> attitude (seed: body z from thrust, x from yaw, y = z x x) -----------
        yaw_sp = sp.yaw if _isf(sp.yaw) else self._yaw_sp
        cx, cy, cz = cm.bodyz_to_dcm((-thr[0], -thr[1], -thr[2]), yaw_sp)
        sp_pos = sp.pos
        pos_used = (
            sp_pos[0] if _isf(vel_sp[0]) else NAN,
            sp_pos[1] if _isf(vel_sp[1]) else NAN,
            sp_pos[2] if _isf(vel_sp[2]) else NAN,
        )
        return self._finish(t, armed, cx, cy, cz, thr, acc_sp=res.acc_sp, vel_sp=vel_sp, pos_sp=pos_used, res=res,
                            yaw_rate=sp.yaw_rate)

    def _seed_limit_acceleration(self, vel_sp: Vec3, vel: Vec3, dt: float) -> Vec3:
        """Seed: "limit the change of ``_vel_sp`` by the acceleration limits (against
        ``_vel_sp_prev``)": horizontal by MPC_ACC_HOR_MAX (as a vector), vertical by
        MPC_ACC_UP_MAX going up and MPC_ACC_DOWN_MAX going down. Uncontrolled axes remember the
        measured velocity, so control picks up from where the vehicle is."""
        p = self._p
        if self._vel_sp_prev_from_state:
            self._vel_sp_prev = cm.nan_to_zero(vel)
            self._vel_sp_prev_from_state = False
        prev = self._vel_sp_prev
        vx, vy, vz = vel_sp
        if _isf(vx) and _isf(vy):
            dx, dy = vx - prev[0], vy - prev[1]
            dv = math.hypot(dx, dy)
            dv_max = p.acc_hor_max * dt
            if dv > dv_max:
                vx, vy = prev[0] + dx / dv * dv_max, prev[1] + dy / dv * dv_max
        if _isf(vz):
            dz = vz - prev[2]
            dz_max = (p.acc_up_max if dz < 0.0 else p.acc_down_max) * dt
            if abs(dz) > dz_max:
                vz = prev[2] + math.copysign(dz_max, dz)
        out = (vx, vy, vz)
        self._vel_sp_prev = (
            vx if _isf(vx) else (vel[0] if _isf(vel[0]) else 0.0),
            vy if _isf(vy) else (vel[1] if _isf(vel[1]) else 0.0),
            vz if _isf(vz) else (vel[2] if _isf(vel[2]) else 0.0),
        )
        return (vx, vy, vz)

    def _seed_reset_integrals(self, flags) -> None:
        """Seed: in altctl/posctl ``reset_int_z: thrust_int(2) = -thr_hover`` and in posctl
        ``reset_int_xy: thrust_int(0) = thrust_int(1) = 0``. Today the hover thrust is a separate
        term, so "integral at minus hover" is ``vel_int_z = 0``. A reset is armed whenever the
        loop is off (and on arming) and taken once when it turns on."""
        vi = self._pc.vel_int
        if flags.climb_rate:
            if self._reset_int_z:
                self._reset_int_z = False
                vi[2] = 0.0
        else:
            self._reset_int_z = True
        if flags.velocity:
            if self._reset_int_xy:
                self._reset_int_xy = False
                vi[0] = vi[1] = 0.0
        else:
            self._reset_int_xy = True

    def _seed_bumpless_velocity_entry(self, vel_sp: Vec3, vel: Vec3, vel_dot: Vec3) -> Vec3:
        """Seed: ``if (!control_vel_enabled_prev && flag_control_velocity_enabled)`` choose the
        velocity setpoint so that the thrust setpoint continues the last attitude setpoint:
        ``_vel_sp = _vel + (thrust_prev - thrust_int - vel_err_d*vel_d) / vel_p``. Today's
        units: the last thrust as an acceleration, minus integral and D, over the P gain. The
        acceleration limiting then walks it to what the sticks ask."""
        gp, _, gd = self._g
        acc_prev = self._acc_from_thrust(self._thr_prev)
        vi = self._pc.vel_int
        out = list(vel_sp)
        for i in range(3):
            if _isf(vel_sp[i]) and _isf(vel[i]) and gp[i] > 1e-3:
                out[i] = vel[i] + (acc_prev[i] - vi[i] + gd[i] * vel_dot[i]) / gp[i]
        res = (out[0], out[1], out[2])
        self._vel_sp_prev = cm.nan_to_zero(res)
        return res

    def _drag_feed_forward(self, acc_ff: Vec3, vel_sp: Vec3) -> Vec3:
        """acc_ff += drag * vel_sp: a linear rotor-drag model (per unit mass) fed forward, as
        geometric controllers do; without it a tracked circle lags (PX4 SIH: ~0.5 s)."""
        p = self._p
        k = (p.drag_lin_xy, p.drag_lin_xy, p.drag_lin_z)
        out = []
        for i in range(3):
            if _isf(vel_sp[i]) and k[i] > 0.0:
                out.append((acc_ff[i] if _isf(acc_ff[i]) else 0.0) + k[i] * vel_sp[i])
            else:
                out.append(acc_ff[i])
        return (out[0], out[1], out[2])

    def _seed_thrust_by_mode(self, vel_sp: Vec3, flags) -> Vec3:
        """Seed: "outside posctl set the horizontal ``thrust_sp`` to zero; outside altctl the
        vertical" (the PID's output is dropped on axes whose loop the mode does not run, and
        the sticks provide that axis). Today's formulation: the velocity setpoint of such an
        axis becomes NaN before the PID, so the PID adds nothing there and the acceleration
        feed-forward (ALTCTL: the stick tilt) is all that is flown on it."""
        vx, vy, vz = vel_sp
        if not flags.velocity:
            vx = vy = NAN
        if not flags.climb_rate:
            vz = NAN
        return (vx, vy, vz)

    def _seed_no_downward_thrust(self, thr: Vec3) -> Vec3:
        """Seed: "limit the thrust so that it is never downward". ``acc_to_thrust`` already
        keeps at least thr_min upwards; this is the last guard (the seed clamped
        ``thrust_sp(2) > 0`` to 0)."""
        if thr[2] > 0.0:
            return (thr[0], thr[1], 0.0)
        return thr

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _gains(p: ControlParams) -> tuple[Vec3, Vec3, Vec3]:
        return (
            (p.xy_vel_p_acc, p.xy_vel_p_acc, p.z_vel_p_acc),
            (p.xy_vel_i_acc, p.xy_vel_i_acc, p.z_vel_i_acc),
            (p.xy_vel_d_acc, p.xy_vel_d_acc, p.z_vel_d_acc),
        )

    def _acc_from_thrust(self, thr: Vec3) -> Vec3:
        """Exact inverse of ``acc_to_thrust`` (away from its limits): the acceleration setpoint
        that maps back onto this thrust vector. Body z = normalize(-ax, -ay, g) must be along
        -thr, so a_xy = -g thr_xy / thr_z; the vertical part is T_z = a_z h/g - h."""
        h = self._pc.hover_thrust
        tz = thr[2]
        if tz > -1e-6:  # no upward thrust: stands for free fall
            return (0.0, 0.0, G)
        return (-G * thr[0] / tz, -G * thr[1] / tz, (tz + h) * G / h)

    def _want_takeoff(self, sp: Setpoint, pos: Vec3, offboard: bool) -> bool:
        """PX4 FlightTask::_checkTakeoff (+ the offboard rule for an upward acceleration)."""
        if _isf(sp.pos[2]) and _isf(pos[2]) and sp.pos[2] < pos[2] - TAKEOFF_MIN_ALT_M:
            return True
        if _isf(sp.vel[2]) and sp.vel[2] < -TAKEOFF_MIN_CLIMB_M_S:
            return True
        return offboard and _isf(sp.acc[2]) and sp.acc[2] < 0.0

    def _finish(
        self,
        t: _Tick,
        armed: bool,
        cx: Vec3,
        cy: Vec3,
        cz: Vec3,
        thr: Vec3,
        acc_sp: Vec3,
        vel_sp: Vec3,
        pos_sp: Vec3,
        res: VelocityResult | None,
        yaw_rate: float,
    ) -> ControlOutput:
        """Land detector, hover-thrust estimator, and the output (always finite)."""
        p = self._p
        t.flying = self._takeoff.state == FLIGHT
        thrust = math.sqrt(thr[0] * thr[0] + thr[1] * thr[1] + thr[2] * thr[2])
        qd = cm.dcm_to_quat(cx, cy, cz)
        roll, pitch, yaw_o = cm.dcm_to_euler(cx, cy, cz)
        if not (all(map(_isf, qd)) and _isf(thrust) and _isf(roll) and _isf(pitch) and _isf(yaw_o)):
            # last line of defence: level, heading held, a gentle descent
            yaw_safe = self._yaw_sp if _isf(self._yaw_sp) else 0.0
            cx, cy, cz = cm.euler_to_dcm(0.0, 0.0, yaw_safe)
            h = self._pc.hover_thrust
            thrust = h * (1.0 - FAILSAFE_BLIND_DESCENT_ACC / G) if armed else 0.0
            thr = (0.0, 0.0, -thrust)
            qd, (roll, pitch, yaw_o) = cm.dcm_to_quat(cx, cy, cz), (0.0, 0.0, yaw_safe)
            acc_sp = (0.0, 0.0, FAILSAFE_BLIND_DESCENT_ACC)
            t.failsafe = True
        self._land = land_detector_step(
            self._land, armed, thrust, self._pc.hover_thrust, p.thr_min, t.vel, t.dt,
            p.lnd_z_vel_max, p.lnd_xy_vel_max, p.lnd_trig_time_s,
        )
        # hover-thrust estimator: this tick's measured acceleration (the estimate's, else the
        # filtered velocity derivative) against last tick's thrust
        vel = t.vel
        acc_z = t.acc_z if _isf(t.acc_z) else self._vel_dot[2]
        if (
            armed and t.flying and not self._land.landed
            and _isf(vel[2]) and abs(vel[2]) < p.hte_vz_thr
            and _isf(vel[0]) and _isf(vel[1]) and math.hypot(vel[0], vel[1]) < p.hte_vxy_thr
        ):
            self._hte = hte_step(self._hte, -acc_z, -self._thr_prev[2], t.dt, p.hte_ht_noise, p.hte_acc_gate)
        self._thr_prev = thr
        self._acc_sp_prev = acc_sp = cm.nan_to_zero(acc_sp)

        if res is None:
            z3 = (0.0, 0.0, 0.0)
            tp, ti, td, sxy, sz = z3, tuple(self._pc.vel_int), z3, False, False
        else:
            tp, ti, td, sxy, sz = res.term_p, res.term_i, res.term_d, res.saturated_xy, res.saturated_z
        mode_done = self._auto.done if self._mode is Mode.AUTO else False
        # one allocation for all the output vectors (read-only views of it)
        buf = np.array((*qd, *thr, *acc_sp, *vel_sp, *pos_sp, *tp, *ti, *td))
        buf.flags.writeable = False
        return make_output(  # ControlOutput, fields in declaration order
            buf[0:4], roll, pitch, yaw_o, thrust,  # q_ned_frd, roll/pitch/yaw_rad, thrust
            buf[4:7], buf[7:10], buf[10:13], buf[13:16],  # thrust_ned, acc/vel/pos_sp_ned
            buf[16:19], buf[19:22], buf[22:25],  # term_p, term_i, term_d
            sxy, sz, self._pc.hover_thrust, t.valid, t.failsafe,
            self._land.landed, self._takeoff.state, mode_done,
            yaw_rate if _isf(yaw_rate) else NAN,  # yaw_rate_sp_rad_s
        )
