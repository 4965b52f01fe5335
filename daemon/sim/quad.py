"""``SimQuad``: the simulated PX4 quadrotor as a pure object (no I/O, no asyncio, no MAVLink).

One ``step()`` advances 4 ms (250 Hz, as PX4's SIH lockstep). Each step, in PX4's order:
the estimator samples the truth (every 2nd step, like EKF2 on a 250 Hz IMU); the active
flight task and the position controller run on that new ESTIMATE (as PX4 does, not on truth);
the attitude and rate controllers and the mixer run every step on the attitude estimate and
the noisy gyro; then the physics moves the body. The commander (daemon/sim/commander.py,
SIM-LINK) decides which ``fly_*`` is active, arms and disarms, and reads ``landed``.

Flight-stack inputs (what PX4 flies this step):
  fly_attitude(q_ned_frd, thrust, body_rates=None)   attitude offboard (q None: rate offboard)
  fly_position(pos_ned, vel_ned, acc_ned, yaw_rad, yaw_rate_rad_s=nan)   offboard pos/vel/acc
  fly_hold()  fly_takeoff(alt_m)  fly_land()  fly_rtl(home_ned, alt_m)  fly_descend()
  fly_sticks(sticks)   POSCTL (sticks: .roll .pitch .yaw .throttle or a 4-sequence)
  set_armed(bool)      the commander's decision (no checks here)
Outputs: ``truth`` (Truth, exact), ``estimate`` (Estimate, what PX4 publishes: noisy, delayed,
validity flags, reset counters), ``landed`` / ``ground_contact`` / ``maybe_landed`` (PX4's land
detector chain; the commander disarms COM_DISARM_LAND after ``landed``), ``auto_done`` (take-off
altitude reached within NAV_MC_ALT_RAD, or landed in land/RTL/descend), ``attitude_setpoint``
(ATTITUDE_TARGET), ``pos_sp``/``vel_sp``/``acc_sp`` (POSITION_TARGET_LOCAL_NED, NaN = unused),
``hover_thrust``, ``takeoff_state``, ``mode``, ``home_ned`` (estimate at arming), ``params``.
Faults: set_wind, fail_motor, kill_battery, jump_estimate, freeze_estimate, set_estimate_valid.
Parameters: set_param(PX4 name, value) for the MC_*/MPC_*/LNDMC_*/... the controllers read.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from daemon.sim.estimator import Estimate, Estimator, EstimatorConfig
from daemon.sim.models import GRAVITY_M_S2, QuadModel, get_model
from daemon.sim.onboard import (
    NAN,
    HoverThrustEstimator,
    LandDetector,
    Mixer,
    PositionControl,
    RateControl,
    Trajectory,
    attitude_rate_sp,
    bodyz_to_attitude,
    qnormalize,
    quat_from_euler,
    wrap_pi,
    yaw_from_quat,
)
from daemon.sim.physics import Physics, Wind

DT_S = 0.004
# Loop latencies. Outputs act on the next physics step, as in SIH's lockstep. The attitude the
# attitude controller sees lags the truth by 2 steps (8 ms): with it the roll/pitch +10 deg step
# matches PX4's (t10 0.083 s vs 0.080 s, 10-90 % 0.166 s vs 0.164 s, overshoot 11.0 % vs
# 9.9-12.0 %); without it the overshoot is 7.5 %. (EKF2's attitude output and the uORB hops.)
ACTUATOR_DELAY_STEPS = 1
ATT_DELAY_STEPS = 2
_DEG = math.pi / 180.0
_isfinite = math.isfinite

ATTITUDE_MODES = ("attitude", "rates")
POSITION_MODES = ("position", "hold", "takeoff", "land", "rtl", "descend", "sticks")


@dataclass(frozen=True)
class Truth:
    """Ground truth (exact), NED about the start point, body FRD."""

    t_s: float
    pos_ned: tuple[float, float, float]
    vel_ned: tuple[float, float, float]
    acc_ned: tuple[float, float, float]
    q_ned_frd: tuple[float, float, float, float]
    omega_frd: tuple[float, float, float]
    accel_frd: tuple[float, float, float]  # specific force an accelerometer reads (m/s^2, FRD)
    thrust: float  # collective thrust setpoint flown, 0..1
    thrust_n: float  # total rotor thrust, N
    motors: tuple[float, ...]  # motor commands 0..1 (before the motor lag)
    on_ground: bool
    crashed: bool
    crash_reason: str
    time_in_air_s: float
    armed: bool
    battery_remaining: float  # 0..1
    battery_voltage_v: float
    wind_ned: tuple[float, float, float]  # mean + gust now

    @property
    def yaw_rad(self) -> float:
        return yaw_from_quat(self.q_ned_frd)


def _vec3(v: Any, name: str, allow_nan: bool = True) -> tuple[float, float, float]:
    if v is None:
        return (NAN, NAN, NAN)
    try:
        t = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be 3 numbers, got {v!r}") from None
    if len(t) != 3:
        raise ValueError(f"{name} must be 3 numbers, got {len(t)}")
    for x in t:
        if math.isinf(x) or (not allow_nan and math.isnan(x)):
            raise ValueError(f"{name} must be finite{' or NaN' if allow_nan else ''}, got {v!r}")
    return t  # type: ignore[return-value]


class SimQuad:
    """A simulated PX4 multicopter: physics + PX4-like onboard controllers + estimator."""

    dt_s = DT_S

    def __init__(
        self,
        model: QuadModel | str = "sihsim_quadx",
        seed: int = 0,
        wind: Wind | None = None,
        estimator: EstimatorConfig | None = None,
        params: Mapping[str, float] | None = None,
    ) -> None:
        self.model = get_model(model) if isinstance(model, str) else model
        self.seed = int(seed)
        master = random.Random(self.seed)
        self._rng_est = random.Random(master.getrandbits(64))
        self._rng_gyro = random.Random(master.getrandbits(64))
        self._rng_wind = random.Random(master.getrandbits(64))
        self.params: dict[str, float] = dict(self.model.px4_params)
        if params:
            for k, v in params.items():
                self._check_param(k, v)
                self.params[k] = float(v)
        self.phys = Physics(self.model, DT_S, self._rng_wind)
        if wind is not None:
            self.phys.set_wind(wind)
        self.est_cfg = estimator if estimator is not None else EstimatorConfig()
        self.est = Estimator(self.est_cfg, self._rng_est, DT_S)
        self.rate_ctrl = RateControl(self.params, 1.0 / DT_S)
        self.mixer = Mixer(self.model)
        self.pos_ctrl = PositionControl(self.params)
        self.traj = Trajectory()
        self.land_det = LandDetector(self.params)
        self.hte = HoverThrustEstimator(self.params["MPC_THR_HOVER"])
        self._k = 0
        self.armed = False
        self._armed_t = 0.0
        self.time_in_air_s = 0.0
        self.mode = "hold"
        self._gyro_sigma = self.est_cfg.gyro_noise_rad_s
        # Attitude setpoint (what the attitude controller tracks).
        self.q_sp: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
        self.thrust_sp = 0.0
        self.yawspeed_ff = NAN
        self.rate_sp_cmd: tuple[float, float, float] | None = None
        self.rate_sp = (0.0, 0.0, 0.0)
        self.motor_cmd = [0.0, 0.0, 0.0, 0.0]
        self._out_delay: deque[list[float]] = deque([[0.0] * 4] * ACTUATOR_DELAY_STEPS, maxlen=ACTUATOR_DELAY_STEPS)
        self._sat = ((False, False, False), (False, False, False))
        self._att_delay: deque = deque([(1.0, 0.0, 0.0, 0.0)], maxlen=ATT_DELAY_STEPS + 1)
        # Position-control state.
        self.takeoff_state = "disarmed"
        self._ramp = 0.0
        self._ramp_vz_init = 0.0
        self._vel_prev: tuple[float, float, float] | None = None
        self._vel_dot = [0.0, 0.0, 0.0]
        self.pos_sp: tuple[float, float, float] = (NAN, NAN, NAN)
        self.vel_sp: tuple[float, float, float] = (NAN, NAN, NAN)
        self.acc_sp: tuple[float, float, float] = (NAN, NAN, NAN)
        self._task_acc_sp: tuple[float, float, float] = (NAN, NAN, NAN)
        self._yaw_sp = 0.0
        self._yaw_hold: float | None = None
        self._target: list[float] = [NAN, NAN, NAN]
        self._sp_in: tuple = ((NAN,) * 3, (NAN,) * 3, (NAN,) * 3, NAN, NAN)
        self._sticks = (0.0, 0.0, 0.0, 0.5)
        self._stick_lock_xy = False
        self._stick_lock_z = False
        self._rtl_phase = ""
        self._rtl_home = (0.0, 0.0, 0.0)
        self._rtl_alt = 0.0
        self.auto_done = False
        self._seen_resets = (0, 0)
        self.home_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._prime()

    # ------------------------------------------------------------------ parameters
    def _check_param(self, name: str, value: float) -> None:
        if name not in self.model.px4_params:
            raise ValueError(f"unknown simulator parameter {name!r}")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"parameter {name} must be a number, got {value!r}") from None
        if not math.isfinite(v):
            raise ValueError(f"parameter {name} must be finite, got {value!r}")

    def set_param(self, name: str, value: float) -> None:
        """Set a PX4 parameter the onboard controllers use (PX4 name and unit)."""
        self._check_param(name, value)
        self.params[name] = float(value)
        if name.startswith(("MC_", "IMU_")):
            integ = list(self.rate_ctrl.integral)
            self.rate_ctrl.configure(self.params)
            self.rate_ctrl.integral = integ
        if name.startswith("MPC_"):
            self.pos_ctrl.configure(self.params)
        if name.startswith(("LNDMC_", "MPC_THR_MIN")):
            self.land_det.configure(self.params)
        if name == "MPC_THR_HOVER":
            self.hte.value = float(value)

    # ------------------------------------------------------------------ flight-stack inputs
    def fly_attitude(
        self,
        q_ned_frd: Sequence[float] | None,
        thrust: float,
        body_rates: Sequence[float] | None = None,
    ) -> None:
        """Track an attitude (q rotates NED into body FRD, w x y z) and collective thrust
        0..1; with ``q_ned_frd`` None, track ``body_rates`` (rad/s, FRD) instead."""
        thrust = float(thrust)
        if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
            raise ValueError(f"thrust must be in [0, 1], got {thrust!r}")
        rates = None
        if body_rates is not None:
            rates = _vec3(body_rates, "body_rates", allow_nan=False)
        if q_ned_frd is None:
            if rates is None:
                raise ValueError("fly_attitude needs q_ned_frd or body_rates")
            self.mode = "rates"
            self.rate_sp_cmd = rates
        else:
            q = tuple(float(x) for x in q_ned_frd)
            if len(q) != 4 or not all(math.isfinite(x) for x in q):
                raise ValueError(f"q_ned_frd must be 4 finite numbers (w, x, y, z), got {q_ned_frd!r}")
            n = math.sqrt(sum(x * x for x in q))
            if not 0.5 < n < 1.5:
                raise ValueError(f"q_ned_frd must be a unit quaternion, norm is {n:.3f}")
            self.mode = "attitude"
            self.q_sp = qnormalize(q)
            self.yawspeed_ff = rates[2] if rates is not None else NAN
        self.thrust_sp = thrust

    def fly_position(
        self,
        pos_ned: Sequence[float] | None,
        vel_ned: Sequence[float] | None = None,
        acc_ned: Sequence[float] | None = None,
        yaw_rad: float = NAN,
        yaw_rate_rad_s: float = NAN,
    ) -> None:
        """Offboard position/velocity/acceleration (NaN per axis: not controlled, as PX4)."""
        p = _vec3(pos_ned, "pos_ned")
        v = _vec3(vel_ned, "vel_ned")
        a = _vec3(acc_ned, "acc_ned")
        yaw, yr = float(yaw_rad), float(yaw_rate_rad_s)
        if math.isinf(yaw) or math.isinf(yr):
            raise ValueError("yaw_rad and yaw_rate_rad_s must be finite or NaN")
        if self.mode != "position":
            self._enter_position_mode()
        self._sp_in = (p, v, a, yaw, yr)

    def fly_hold(self) -> None:
        """Hold where it is now, braking like PX4's Hold (AUTO.LOITER)."""
        e = self.est.internal
        prev, prev_target = self.mode, list(self._target)
        self._enter_position_mode()
        self.mode = "hold"
        if prev == "takeoff" and _isfinite(prev_target[2]):
            self._target = prev_target  # navigator loiters at the take-off point and altitude
        else:
            self._target = self._stop_point(e, self.params["MPC_ACC_HOR"])

    def fly_takeoff(self, alt_m: float) -> None:
        """Climb ``alt_m`` above the position where the take-off began (PX4 AUTO.TAKEOFF)."""
        alt = float(alt_m)
        if not (math.isfinite(alt) and 0.0 < alt <= 1000.0):
            raise ValueError(f"takeoff altitude must be in (0, 1000] m, got {alt_m!r}")
        e = self.est.internal
        self._enter_position_mode()
        self.mode = "takeoff"
        self._target = [e.pos_ned[0], e.pos_ned[1], e.pos_ned[2] - alt]

    def fly_land(self) -> None:
        """Land where it is (PX4 AUTO.LAND): brake, descend by the MPC_LAND_* schedule."""
        e = self.est.internal
        self._enter_position_mode()
        self.mode = "land"
        t = self._stop_point(e, self.params["MPC_ACC_HOR"])
        self._target = [t[0], t[1], NAN]

    def fly_rtl(self, home_ned: Sequence[float], alt_m: float) -> None:
        """Return: climb to ``alt_m`` above home (if lower), fly to home, land."""
        h = _vec3(home_ned, "home_ned", allow_nan=False)
        alt = float(alt_m)
        if not (math.isfinite(alt) and 0.0 <= alt <= 1000.0):
            raise ValueError(f"RTL altitude must be in [0, 1000] m, got {alt_m!r}")
        e = self.est.internal
        self._enter_position_mode()
        self.mode = "rtl"
        self._rtl_home = h
        self._rtl_alt = alt
        self._rtl_phase = "climb"
        self._target = [e.pos_ned[0], e.pos_ned[1], min(e.pos_ned[2], h[2] - alt)]

    def fly_descend(self) -> None:
        """PX4's emergency descend (offboard loss without RC): level, MPC_LAND_SPEED down,
        no horizontal position hold, then land detection."""
        self._enter_position_mode()
        self.mode = "descend"

    def fly_sticks(self, sticks: Any) -> None:
        """POSCTL with sticks: roll/pitch/yaw in [-1, 1] (pitch +1 = forward, roll +1 =
        right, yaw +1 = clockwise), throttle 0..1 with 0.5 = hold altitude."""
        if hasattr(sticks, "throttle"):
            vals = (sticks.roll, sticks.pitch, sticks.yaw, sticks.throttle)
        else:
            vals = tuple(sticks)
        if len(vals) != 4:
            raise ValueError(f"sticks must be (roll, pitch, yaw, throttle), got {sticks!r}")
        r, p, y, t = (float(v) for v in vals)
        for name, v, lo in (("roll", r, -1.0), ("pitch", p, -1.0), ("yaw", y, -1.0), ("throttle", t, 0.0)):
            if not (math.isfinite(v) and lo <= v <= 1.0):
                raise ValueError(f"sticks.{name} must be in [{lo:g}, 1], got {v!r}")
        if self.mode != "sticks":
            self._enter_position_mode()
            self.mode = "sticks"
            self._stick_lock_xy = False
            self._stick_lock_z = False
        self._sticks = (r, p, y, t)

    def set_armed(self, armed: bool) -> None:
        """Arm or disarm (the commander's decision; no checks here)."""
        armed = bool(armed)
        if armed and not self.armed:
            self._armed_t = self.phys.body.t_s
            self.takeoff_state = "spoolup"
            e = self.est.internal
            self.home_ned = e.pos_ned
            self.rate_ctrl.reset()
            self.pos_ctrl.reset()
        if not armed:
            self.takeoff_state = "disarmed"
            self.motor_cmd = [0.0, 0.0, 0.0, 0.0]
            self.rate_ctrl.reset()
            self.pos_ctrl.reset()
        self.armed = armed

    # ------------------------------------------------------------------ faults
    def set_wind(
        self,
        north_m_s: float | Wind = 0.0,
        east_m_s: float = 0.0,
        down_m_s: float = 0.0,
        gust_m_s: float = 0.0,
        gust_tau_s: float = 2.0,
    ) -> None:
        """Steady wind (m/s NED, where the air goes) plus gusts (std dev, correlation time)."""
        if isinstance(north_m_s, Wind):
            self.phys.set_wind(north_m_s)
        else:
            self.phys.set_wind(Wind((float(north_m_s), float(east_m_s), float(down_m_s)), float(gust_m_s), float(gust_tau_s)))

    def fail_motor(self, i: int, efficiency: float = 0.0) -> None:
        """Motor ``i`` (0..3, SIH numbering) gives ``efficiency`` of its thrust (0 = dead)."""
        if not (isinstance(i, int) and 0 <= i < len(self.model.rotors)):
            raise ValueError(f"motor index must be 0..{len(self.model.rotors) - 1}, got {i!r}")
        eff = float(efficiency)
        if not (math.isfinite(eff) and 0.0 <= eff <= 1.0):
            raise ValueError(f"motor efficiency must be in [0, 1], got {efficiency!r}")
        self.phys.motor_eff[i] = eff

    def kill_battery(self, remaining: float = 0.03) -> None:
        """Drop the battery to ``remaining`` (0..1): low voltage, sagging thrust."""
        rem = float(remaining)
        if not (math.isfinite(rem) and 0.0 <= rem <= 1.0):
            raise ValueError(f"battery remaining must be in [0, 1], got {remaining!r}")
        self.phys.body.battery = rem

    def jump_estimate(self, dn: float, de: float, dd: float, count_reset: bool = True) -> None:
        """Shift the estimated position (an EKF reset when ``count_reset``: counters bump)."""
        self.est.jump_position(float(dn), float(de), float(dd), bool(count_reset))

    def freeze_estimate(self, frozen: bool) -> None:
        """Published estimate stops changing (stale timestamp); PX4 inside flies on."""
        self.est.frozen = bool(frozen)

    def set_estimate_valid(self, valid: bool) -> None:
        """Mark position/velocity/attitude invalid (or valid again)."""
        self.est.forced_invalid = not bool(valid)

    # ------------------------------------------------------------------ outputs
    @property
    def truth(self) -> Truth:
        b = self.phys.body
        w = self.phys.wind
        g = b.gust
        n = len(self.model.rotors)
        return Truth(
            t_s=b.t_s,
            pos_ned=(b.pn, b.pe, b.pd),
            vel_ned=(b.vn, b.ve, b.vd),
            acc_ned=(b.an, b.ae, b.ad),
            q_ned_frd=(b.qw, b.qx, b.qy, b.qz),
            omega_frd=(b.p, b.q, b.r),
            accel_frd=(b.fx, b.fy, b.fz),
            thrust=self.thrust_sp if self.armed else 0.0,
            thrust_n=b.thrust_n,
            motors=tuple(self.motor_cmd),
            on_ground=b.on_ground,
            crashed=b.crashed,
            crash_reason=b.crash_reason,
            time_in_air_s=self.time_in_air_s,
            armed=self.armed,
            battery_remaining=b.battery,
            battery_voltage_v=self.model.battery_cells * (3.5 + 0.7 * b.battery) - 0.02 * b.thrust_n / max(1, n),
            wind_ned=(w.mean_ned[0] + g[0], w.mean_ned[1] + g[1], w.mean_ned[2] + g[2]),
        )

    @property
    def estimate(self) -> Estimate:
        assert self.est.published is not None
        return self.est.published

    @property
    def landed(self) -> bool:
        return self.land_det.landed

    @property
    def ground_contact(self) -> bool:
        return self.land_det.ground_contact.state

    @property
    def maybe_landed(self) -> bool:
        return self.land_det.maybe_landed.state

    @property
    def in_descend(self) -> bool:
        return self.land_det.in_descend

    @property
    def hover_thrust(self) -> float:
        return self.hte.value

    @property
    def attitude_setpoint(self) -> tuple[tuple[float, float, float, float], float]:
        """(q_ned_frd, thrust) the attitude controller tracks now (ATTITUDE_TARGET)."""
        return self.q_sp, self.thrust_sp

    # ------------------------------------------------------------------ stepping
    def _prime(self) -> None:
        b = self.phys.body
        self.est.push_truth((b.t_s, (b.pn, b.pe, b.pd), (b.vn, b.ve, b.vd), (b.an, b.ae, b.ad),
                             (b.qw, b.qx, b.qy, b.qz), (b.p, b.q, b.r), 0.0, False))
        e = self.est.update()
        self._yaw_sp = e.yaw_rad

    def step(self) -> None:
        """Advance the vehicle by ``dt_s`` (4 ms)."""
        b = self.phys.body
        self._k += 1
        est = self.est
        est.push_truth((b.t_s, (b.pn, b.pe, b.pd), (b.vn, b.ve, b.vd), (b.an, b.ae, b.ad),
                        (b.qw, b.qx, b.qy, b.qz), (b.p, b.q, b.r), -b.pd, not b.on_ground))
        if self._k % est.divider == 0:
            e = est.update()
            if self.mode in POSITION_MODES and self.armed:
                self._position_tick(e, est.dt)
            self._land_tick(e, est.dt)
        # PX4's outputs reach SIH one lockstep later (SIH reads the newest output at the start
        # of its next step), plus the output module: ACTUATOR_DELAY_STEPS steps in all.
        cmd = self._out_delay[0]
        self.phys.step(cmd)
        self._attitude_step()
        self._out_delay.append(self.motor_cmd)
        if not b.on_ground:
            self.time_in_air_s += DT_S

    def run(self, seconds: float) -> None:
        """Step for ``seconds`` of sim time."""
        for _ in range(int(round(seconds / DT_S))):
            self.step()

    def _attitude_step(self) -> None:
        if not self.armed or self.phys.body.crashed:
            self.motor_cmd = [0.0, 0.0, 0.0, 0.0]
            return
        b = self.phys.body
        self._att_delay.append((b.qw, b.qx, b.qy, b.qz))
        q_est = self.est.attitude(self._att_delay[0])
        p = self.params
        if self.mode == "rates" and self.rate_sp_cmd is not None:
            rsp = self.rate_sp_cmd
        else:
            rsp = attitude_rate_sp(
                q_est, self.q_sp, self.yawspeed_ff,
                (p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"]), p["MC_YAW_WEIGHT"],
                (p["MC_ROLLRATE_MAX"] * _DEG, p["MC_PITCHRATE_MAX"] * _DEG, p["MC_YAWRATE_MAX"] * _DEG),
            )
        self.rate_sp = rsp
        s = self._gyro_sigma
        if not b.on_ground and (s[0] > 0.0 or s[1] > 0.0 or s[2] > 0.0):
            g = self._rng_gyro.gauss
            gyro = (b.p + g(0.0, s[0]), b.q + g(0.0, s[1]), b.r + g(0.0, s[2]))
        else:
            gyro = (b.p, b.q, b.r)
        landed = self.land_det.maybe_landed.state or self.land_det.landed
        tx, ty, tz = self.rate_ctrl.update(rsp, gyro, DT_S, landed, self._sat[0], self._sat[1])
        cmd, sp, sn = self.mixer.mix(tx, ty, tz, self.thrust_sp)
        self._sat = (sp, sn)
        self.motor_cmd = cmd

    def _land_tick(self, e: Estimate, dt: float) -> None:
        vz_sp = self.vel_sp[2] if self.mode in POSITION_MODES else NAN
        vel = e.vel_ned if e.v_xy_valid else (NAN, NAN, NAN)
        self.land_det.update(self.armed, vel, e.omega_frd, self.thrust_sp, vz_sp, self.hte.value, dt,
                             climb_rate_controlled=self.mode in POSITION_MODES)
        if self.armed and self.mode in ATTITUDE_MODES:
            # mc_pos_control skips its take-off logic when the climb rate is not controlled.
            if not self.land_det.landed:
                self.takeoff_state = "flight"
            elif self.phys.body.t_s - self._armed_t >= self.params["COM_SPOOLUP_TIME"]:
                self.takeoff_state = "ready"
        if self.mode in ("land", "rtl", "descend") and self.armed and self.land_det.landed:
            self.auto_done = True

    # ------------------------------------------------------------------ position modes
    def _enter_position_mode(self) -> None:
        e = self.est.internal
        if self.mode not in POSITION_MODES:
            # Start the integrators from the current thrust so the switch is bumpless.
            self.pos_ctrl.reset()
        self._yaw_hold = None
        self.auto_done = False
        self._yaw_sp = e.yaw_rad
        # PositionSmoothing restarts from the vehicle's position and velocity and from the
        # previous task's acceleration setpoint (not the controller's drag-compensating output).
        acc0 = self._task_acc_sp if all(_isfinite(x) for x in self._task_acc_sp) else (0.0, 0.0, 0.0)
        self.traj.reset(e.pos_ned, e.vel_ned, acc0)
        self._target = [NAN, NAN, NAN]
        self.mode = "position"
        self._sp_in = ((NAN,) * 3, (0.0, 0.0, 0.0), (NAN,) * 3, NAN, NAN)

    def _stop_point(self, e: Estimate, acc: float) -> list[float]:
        """Navigator's braking stop point: v (v / 2a + 0.6 jerk / jerk) ahead, current altitude."""
        vn, ve = e.vel_ned[0], e.vel_ned[1]
        v = math.hypot(vn, ve)
        d = v * (v / (2.0 * acc) + 0.6)
        if v > 1e-3:
            return [e.pos_ned[0] + vn / v * d, e.pos_ned[1] + ve / v * d, e.pos_ned[2]]
        return [e.pos_ned[0], e.pos_ned[1], e.pos_ned[2]]

    def _auto_traj(self, target: Sequence[float], vel_target: Sequence[float], dt: float, v_up: float | None = None) -> None:
        p = self.params
        self.traj.update(
            target, vel_target, p["MPC_XY_CRUISE"], v_up if v_up is not None else p["MPC_Z_V_AUTO_UP"],
            p["MPC_Z_V_AUTO_DN"], p["MPC_ACC_HOR"], p["MPC_ACC_UP_MAX"], p["MPC_ACC_DOWN_MAX"],
            p["MPC_JERK_AUTO"], dt,
        )

    def _land_speed(self, e: Estimate) -> float:
        p = self.params
        h = e.dist_bottom_m if _isfinite(e.dist_bottom_m) else -(e.pos_ned[2] - self.home_ned[2])
        alt1, alt2 = p["MPC_LAND_ALT1"], p["MPC_LAND_ALT2"]
        v_land, v_auto = p["MPC_LAND_SPEED"], p["MPC_Z_V_AUTO_DN"]
        if h <= alt2:
            v = v_land
        elif h >= alt1:
            v = v_auto
        else:
            v = v_land + (h - alt2) / (alt1 - alt2) * (v_auto - v_land)
        if h <= p["MPC_LAND_ALT3"]:
            v = min(v, p["MPC_LAND_CRWL"])
        return v

    def _task_setpoint(self, e: Estimate, dt: float) -> tuple:
        """(pos_sp, vel_sp, acc_sp, yaw_sp, yawspeed_sp) from the active flight task."""
        mode = self.mode
        p = self.params
        traj = self.traj
        if mode == "position":
            return self._sp_in
        if mode == "descend":
            return (NAN, NAN, NAN), (NAN, NAN, p["MPC_LAND_SPEED"]), (0.0, 0.0, NAN), NAN, NAN
        if mode == "takeoff":
            # FlightTaskAuto below MPC_LAND_ALT1: climb at most MPC_TKO_SPEED, accelerate at most
            # MPC_TKO_SPEED / MPC_TKO_RAMP_T (emulating the motor ramp), and keep the
            # trajectory's altitude at the vehicle's so it cannot run ahead of a slow lift-off.
            # Before the ramp the trajectory runs free: PX4 starts its take-off ramp once that
            # setpoint is 0.2 m above the vehicle (_checkTakeoff), ~0.8 s after the command.
            low = -(e.pos_ned[2] - self.home_ned[2]) < p["MPC_LAND_ALT1"]
            if low and self.takeoff_state in ("rampup", "flight"):
                traj.p[2] = e.pos_ned[2]
            a_up = min(p["MPC_ACC_UP_MAX"], p["MPC_TKO_SPEED"] / max(0.1, p["MPC_TKO_RAMP_T"])) if low else p["MPC_ACC_UP_MAX"]
            self.traj.update(
                self._target, (NAN, NAN, NAN), p["MPC_XY_CRUISE"], p["MPC_TKO_SPEED"] if low else p["MPC_Z_V_AUTO_UP"],
                p["MPC_Z_V_AUTO_DN"], p["MPC_ACC_HOR"], a_up, p["MPC_ACC_DOWN_MAX"], p["MPC_JERK_AUTO"], dt,
            )
            if e.pos_ned[2] <= self._target[2] + p["NAV_MC_ALT_RAD"]:  # navigator: item reached
                self.auto_done = True
            return tuple(traj.p), tuple(traj.v), tuple(traj.a), NAN, NAN
        if mode == "hold":
            self._auto_traj(self._target, (NAN, NAN, NAN), dt)
            return tuple(traj.p), tuple(traj.v), tuple(traj.a), NAN, NAN
        if mode == "land":
            vz = self._land_speed(e)
            self._auto_traj((self._target[0], self._target[1], NAN), (NAN, NAN, vz), dt)
            return (traj.p[0], traj.p[1], NAN), tuple(traj.v), tuple(traj.a), NAN, NAN
        if mode == "rtl":
            return self._rtl_setpoint(e, dt)
        if mode == "sticks":
            return self._sticks_setpoint(e, dt)
        return (NAN, NAN, NAN), (0.0, 0.0, 0.0), (NAN, NAN, NAN), NAN, NAN

    def _rtl_setpoint(self, e: Estimate, dt: float) -> tuple:
        p = self.params
        traj = self.traj
        h = self._rtl_home
        if self._rtl_phase == "climb" and abs(e.pos_ned[2] - self._target[2]) < p["NAV_MC_ALT_RAD"]:
            self._rtl_phase = "return"
            self._target = [h[0], h[1], self._target[2]]
        if self._rtl_phase == "return" and math.hypot(e.pos_ned[0] - h[0], e.pos_ned[1] - h[1]) < 0.5 and \
                math.hypot(e.vel_ned[0], e.vel_ned[1]) < 0.3:
            self._rtl_phase = "land"
            # Landing: no altitude target any more. (Keeping the return altitude here read as
            # "wants to take off" once landed, and the vehicle spooled up again and again.)
            self._target = [h[0], h[1], NAN]
        if self._rtl_phase == "land":
            vz = self._land_speed(e)
            self._auto_traj((h[0], h[1], NAN), (NAN, NAN, vz), dt)
            return (traj.p[0], traj.p[1], NAN), tuple(traj.v), tuple(traj.a), NAN, NAN
        self._auto_traj(self._target, (NAN, NAN, NAN), dt)
        return tuple(traj.p), tuple(traj.v), tuple(traj.a), NAN, NAN

    def _sticks_setpoint(self, e: Estimate, dt: float) -> tuple:
        p = self.params
        traj = self.traj
        r, pi, y, t = self._sticks
        dz = p["MPC_HOLD_DZ"]

        def dead(x: float) -> float:
            return 0.0 if abs(x) < dz else (x - math.copysign(dz, x)) / (1.0 - dz)

        r, pi, y, t = dead(r), dead(pi), dead(y), dead((t - 0.5) * 2.0)
        self._yaw_sp = wrap_pi(self._yaw_sp + y * p["MPC_MAN_Y_MAX"] * _DEG * dt)
        yaw = self._yaw_sp
        vmax = p["MPC_VEL_MANUAL"]
        vx_b, vy_b = pi * vmax, r * vmax
        vt = [math.cos(yaw) * vx_b - math.sin(yaw) * vy_b, math.sin(yaw) * vx_b + math.cos(yaw) * vy_b, NAN]
        vt[2] = -t * p["MPC_Z_VEL_MAX_UP"] if t > 0.0 else -t * p["MPC_Z_VEL_MAX_DN"]
        target = [NAN, NAN, NAN]
        if r == 0.0 and pi == 0.0:
            if not self._stick_lock_xy:
                self._stick_lock_xy = True
                sp = self._stop_point(e, p["MPC_ACC_HOR_MAX"])
                self._target[0], self._target[1] = sp[0], sp[1]
            target[0], target[1] = self._target[0], self._target[1]
        else:
            self._stick_lock_xy = False
        if t == 0.0:
            if not self._stick_lock_z:
                self._stick_lock_z = True
                self._target[2] = traj.p[2] + traj.v[2] * abs(traj.v[2]) / (2.0 * p["MPC_ACC_DOWN_MAX"])
            target[2] = self._target[2]
        else:
            self._stick_lock_z = False
        self.traj.update(
            target, vt, vmax, p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"], p["MPC_ACC_HOR_MAX"],
            p["MPC_ACC_UP_MAX"], p["MPC_ACC_DOWN_MAX"], p["MPC_JERK_MAX"], dt,
        )
        return tuple(traj.p), tuple(traj.v), tuple(traj.a), yaw, NAN

    def _handle_resets(self, e: Estimate) -> None:
        """EKF reset: shift our own setpoints by the jump, as mc_pos_control does."""
        xy, z = e.xy_reset_counter, e.z_reset_counter
        sxy, sz = self._seen_resets
        if xy != sxy:
            dn, de = e.delta_xy_m
            self.traj.p[0] += dn
            self.traj.p[1] += de
            if _isfinite(self._target[0]):
                self._target[0] += dn
                self._target[1] += de
        if z != sz:
            self.traj.p[2] += e.delta_z_m
            if _isfinite(self._target[2]):
                self._target[2] += e.delta_z_m
        self._seen_resets = (xy, z)

    def _position_tick(self, e: Estimate, dt: float) -> None:
        p = self.params
        self._handle_resets(e)
        pos = e.pos_ned if (e.xy_valid and e.z_valid) else (NAN, NAN, NAN)
        vel = e.vel_ned if e.v_xy_valid else (NAN, NAN, NAN)
        # Velocity derivative for the D term, low-passed at MPC_VELD_LP.
        if self._vel_prev is not None and _isfinite(vel[0]):
            k = min(1.0, 2.0 * math.pi * p["MPC_VELD_LP"] * dt)
            for i in range(3):
                d = (vel[i] - self._vel_prev[i]) / dt
                self._vel_dot[i] += k * (d - self._vel_dot[i])
        self._vel_prev = vel if _isfinite(vel[0]) else None

        pos_sp, vel_sp, acc_sp, yaw_sp, yawspeed = self._task_setpoint(e, dt)
        self._task_acc_sp = acc_sp
        if not _isfinite(vel[0]):
            # No velocity estimate: PX4 cannot run position modes; descend level, open loop.
            self.q_sp = quat_from_euler(0.0, 0.0, self._yaw_sp)
            self.thrust_sp = 0.9 * self.hte.value if self.takeoff_state == "flight" else 0.0
            self.pos_sp, self.vel_sp, self.acc_sp = (NAN,) * 3, (NAN,) * 3, (NAN,) * 3
            return

        # Yaw: NaN holds the heading at the moment it became NaN.
        if _isfinite(yaw_sp):
            self._yaw_sp = yaw_sp
            self._yaw_hold = None
        elif _isfinite(yawspeed):
            self._yaw_sp = wrap_pi(self._yaw_sp + yawspeed * dt)
        else:
            if self._yaw_hold is None:
                self._yaw_hold = self._yaw_sp if self.mode != "position" else e.yaw_rad
            self._yaw_sp = self._yaw_hold

        tz = self._target[2]
        want_takeoff = (
            (self.mode in ("hold", "rtl") and _isfinite(tz) and _isfinite(pos[2]) and tz < pos[2] - 0.2)
            or (self.mode == "sticks" and self._sticks[3] > 0.5 + self.params["MPC_HOLD_DZ"] / 2.0 + 0.1)
            or (_isfinite(pos_sp[2]) and _isfinite(pos[2]) and pos_sp[2] < pos[2] - 0.2)
            or (_isfinite(vel_sp[2]) and vel_sp[2] < -0.3)
        )
        self._update_takeoff(want_takeoff, dt)
        ts = self.takeoff_state
        gc = self.land_det.ground_contact.state
        self.pos_sp, self.vel_sp, self.acc_sp = pos_sp, vel_sp, acc_sp
        if ts in ("disarmed", "spoolup", "ready"):
            # Not taken off: no corrections, zero thrust, integrators held at zero.
            self.q_sp = quat_from_euler(0.0, 0.0, self._yaw_sp)
            self.thrust_sp = 0.0
            self.pos_ctrl.reset()
            if self.mode != "takeoff":
                # (A take-off's trajectory starts at the command: PX4 enters its ramp when
                # that trajectory is 0.2 m above the vehicle.)
                self.traj.reset(e.pos_ned, (0.0, 0.0, 0.0))
            return
        if ts == "flight" and gc:
            # Flying but ground contact: PX4 commands zero thrust. Ramped here (1/s) so that a
            # false contact in the air costs only a short sag before movement clears it.
            self.q_sp = quat_from_euler(0.0, 0.0, self._yaw_sp)
            self.thrust_sp = max(0.0, self.thrust_sp - dt * 1.0)
            self.pos_ctrl.reset()
            return
        if ts == "rampup":
            prog = self._ramp
            speed_up = self._ramp_vz_init + prog * (p["MPC_TKO_SPEED"] - self._ramp_vz_init)
        else:
            speed_up = p["MPC_Z_VEL_MAX_UP"]
        thr_min = p["MPC_THR_MIN"] if ts == "flight" else 0.0
        thr, vsp, acc = self.pos_ctrl.update(
            pos, vel, self._vel_dot, pos_sp, vel_sp, acc_sp, self.hte.value, thr_min,
            min(speed_up, p["MPC_Z_VEL_MAX_UP"]), max(p["MPC_Z_VEL_MAX_DN"], 0.0), dt,
        )
        self.vel_sp = tuple(vsp)  # type: ignore[assignment]
        self.acc_sp = tuple(acc)  # type: ignore[assignment]
        coll = math.sqrt(thr[0] * thr[0] + thr[1] * thr[1] + thr[2] * thr[2])
        if coll > 1e-6:
            self.q_sp = bodyz_to_attitude((-thr[0] / coll, -thr[1] / coll, -thr[2] / coll), self._yaw_sp)
        else:
            self.q_sp = quat_from_euler(0.0, 0.0, self._yaw_sp)
        self.thrust_sp = min(1.0, coll)
        self.yawspeed_ff = yawspeed if _isfinite(yawspeed) else NAN
        if ts == "flight" and p["MPC_USE_HTE"] >= 1:
            self.hte.update(-thr[2], e.acc_ned[2], e.vel_ned[2], dt)

    def _update_takeoff(self, want_takeoff: bool, dt: float) -> None:
        p = self.params
        ts = self.takeoff_state
        t = self.phys.body.t_s
        if not self.armed:
            ts = "disarmed"
        elif ts == "disarmed":
            ts = "spoolup"
            self._armed_t = t
        if ts == "spoolup" and t - self._armed_t >= p["COM_SPOOLUP_TIME"]:
            ts = "ready"
        if ts == "ready" and want_takeoff:
            ts = "rampup"
            self._ramp = 0.0
            self._ramp_vz_init = -GRAVITY_M_S2 / max(0.01, p["MPC_Z_VEL_P_ACC"])
        if ts == "rampup":
            rt = p["MPC_TKO_RAMP_T"]
            self._ramp = self._ramp + dt / rt if rt > dt else 1.0
            if self._ramp >= 1.0:
                ts = "flight"
        if ts == "flight" and self.land_det.landed:
            ts = "ready"
        if ts in ("rampup", "flight") and self.land_det.landed and not want_takeoff:
            ts = "ready"
        self.takeoff_state = ts
