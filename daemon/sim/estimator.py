"""The simulated vehicle's state estimate: ground truth plus the errors PX4's EKF2 shows on SIH.

Two error models. The default (``EstimatorConfig()``) is the calm one the test suite is written
against: a slowly wandering position offset of tens of centimetres, mostly vertical, velocity error
of 0.1-0.3 m/s (the offset's own rate, a small correlated bias and white noise), heading drift of a
few degrees, a small tilt error that only builds up in the air. ``EstimatorConfig.ekf2_sih()`` is
EKF2 on SIH as real PX4 SITL shows it (shared/data/px4-sitl-sih and the ground truth of
bench/flight_quality.py --vehicle px4): a smooth correlated velocity error of 0.1-0.3 m/s which the
position integrates and the GNSS fusion pulls back within about a second (so a controller flying it
holds its setpoint off in the estimate and further off in the truth, as on PX4), plus a slower
position wander of its own, millimetre jitter, and a velocity error that fades on the ground
(``offboardd sim --estimator ekf2``; bench/flight_quality.py flies it; docs/SIM_FIDELITY.md says why
it is not the default). Every error is a seeded Gauss-Markov process, so a seed reproduces it.
Position and velocity become valid ``valid_after_s`` after start (PX4: about 1.7 s) unless
``instant``. Faults: a position jump with reset counters (an EKF reset), freeze, invalidate.
Ground truth is never touched.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, replace

from daemon.sim.onboard import qmul, quat_from_euler, yaw_from_quat

_DEG = math.pi / 180.0
_GROUND_RELAX_H_S = 2.0  # how fast the velocity error fades on the ground (horizontal, vertical)
_GROUND_RELAX_V_S = 0.5


@dataclass(frozen=True)
class EstimatorConfig:
    """Errors, rate and delay of the estimate (SI units; sigmas are stationary std devs)."""

    # EKF2 with EKF2_PREDICT_US 10 ms on a 250 Hz IMU runs every 2nd sample: the ODOMETRY
    # time_usec of the recorded SITL traces step in multiples of 8 ms (24/32/40 ms at 30 Hz).
    rate_hz: float = 125.0
    delay_s: float = 0.0
    valid_after_s: float = 1.7
    instant: bool = False
    # The position offset is smooth (its rate is itself a Gauss-Markov process, correlation
    # pos_offset_rate_tau_s) so that it wanders by centimetres per second, not jitters.
    pos_offset_sigma_m: tuple[float, float, float] = (0.10, 0.10, 0.25)
    pos_offset_tau_s: tuple[float, float, float] = (60.0, 60.0, 60.0)  # N, E, D
    pos_offset_rate_tau_s: float = 5.0
    pos_noise_m: float = 0.01
    # Velocity error = the rate of the position offset (consistent, as an EKF fusing GNSS
    # position and velocity) + a correlated bias + white noise: RMS ~0.12 m/s horizontally.
    vel_error_sigma_m_s: tuple[float, float, float] = (0.03, 0.03, 0.03)
    vel_error_tau_s: float = 1.0
    # EKF2's structure (ekf2_sih), off by default: the correlated velocity error made smooth (its
    # rate a Gauss-Markov acceleration error with this correlation), integrated into the position
    # and pulled back with these time constants (N, E, D), and fading on the ground.
    vel_error_rate_tau_s: float | None = None
    vel_error_pos_tau_s: tuple[float, float, float] | None = None
    vel_error_fades_on_ground: bool = False
    vel_noise_m_s: float = 0.08
    # EKF2 on SIH over-read vertical speed while the vehicle moved vertically: descending
    # 0.75 vs 0.61 m/s true (takeoff_land.csv, land), 0.69 vs 0.61 (offboard_loss.csv,
    # descend), climbing 1.26 vs 1.18 peak; its position did not (the altitude change matched).
    # Since PX4 flies its estimate, the true climb/descent rate is 1/(1 + this) of the setpoint.
    vz_scale_error: float = 0.13
    heading_drift_sigma_deg: float = 3.0
    heading_drift_tau_s: float = 60.0
    # PX4 showed 1-3 deg in the air; the default is smaller so that open-loop attitude
    # hovers (thrust-only tests) drift a few cm per second rather than tens.
    tilt_error_sigma_deg: float = 0.3
    tilt_error_tau_s: float = 20.0
    gyro_noise_rad_s: tuple[float, float, float] = (0.14, 0.07, 0.03)  # SIH's, in flight

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 250.0):
            raise ValueError(f"EstimatorConfig.rate_hz must be in [1, 250], got {self.rate_hz!r}")
        if not (math.isfinite(self.delay_s) and 0.0 <= self.delay_s <= 1.0):
            raise ValueError(f"EstimatorConfig.delay_s must be in [0, 1] s, got {self.delay_s!r}")
        for name in ("valid_after_s", "pos_noise_m", "vel_noise_m_s", "heading_drift_sigma_deg", "tilt_error_sigma_deg"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"EstimatorConfig.{name} must be >= 0, got {v!r}")
        for name in ("pos_offset_rate_tau_s", "vel_error_tau_s", "heading_drift_tau_s", "tilt_error_tau_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"EstimatorConfig.{name} must be > 0, got {v!r}")
        if not (math.isfinite(self.vz_scale_error) and -0.5 <= self.vz_scale_error <= 0.5):
            raise ValueError(f"EstimatorConfig.vz_scale_error must be in [-0.5, 0.5], got {self.vz_scale_error!r}")
        for name in ("pos_offset_sigma_m", "vel_error_sigma_m_s", "gyro_noise_rad_s"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(x) and x >= 0.0 for x in v):
                raise ValueError(f"EstimatorConfig.{name} must be 3 numbers >= 0, got {v!r}")
        for name in ("pos_offset_tau_s", "vel_error_pos_tau_s"):
            v = getattr(self, name)
            if v is None and name == "vel_error_pos_tau_s":
                continue
            if len(v) != 3 or not all(math.isfinite(x) and x > 0.0 for x in v):
                raise ValueError(f"EstimatorConfig.{name} must be 3 numbers > 0 (N, E, D), got {v!r}")
        v = self.vel_error_rate_tau_s
        if v is not None and not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"EstimatorConfig.vel_error_rate_tau_s must be > 0 or None, got {v!r}")

    @staticmethod
    def ekf2_sih(**overrides: object) -> "EstimatorConfig":
        """EKF2 on SIH as real PX4 SITL shows it (keyword args override). Fitted 2026-12-18:
        - the velocity error: EKF2's, averaged over 0.5 s, 0.13-0.30 m/s horizontally (median 0.21),
          0.05-0.19 vertically; autocorrelation to 1/e after 2.0-3.9 s in the 25 s hold of hold_brake
          (0.5-2 s in the 5-10 s phases, which cut it short); smooth sample to sample (EKF2 at 30 Hz:
          4-13 mm/s, the IMU integrated; position 0.7-1.6 mm);
        - EKF2's position error is that velocity error integrated and pulled back by the GNSS fusion:
          least squares per phase of the traces r^2 0.8-0.99, time constant 0.5-1.5 s horizontally
          (median 0.75; 1.0-1.5 over the 25 s hold) and 0.5-3 s vertically (median 2); its position
          moves against its own velocity by 0.11-0.33 m/s over 1 s windows;
        - with the wander of its own, against the bench's PX4 ground truth (145 s flights): std per
          axis N/E 0.11-0.22 m, D 0.33-0.40 m; autocorrelation to 1/e 3.3-5.3 s (N/E), 6-8.5 s (D);
        - on the ground EKF2's velocity agrees with the truth (0.02-0.09 m/s rms before take-off,
          0.03 vertically within 2 s of touchdown).
        A controller flying it hovers ~0.3 m rms off its setpoint in the estimate and further off in
        the truth on the same side (PX4 SITL, both PX4's controller and ours: 0.38 m, correlation
        +0.82..+0.94); the default's 0.03 m/s bias gives 0.03 m."""
        base = EstimatorConfig(
            pos_offset_sigma_m=(0.05, 0.05, 0.35),
            pos_offset_tau_s=(5.0, 5.0, 8.0),
            pos_offset_rate_tau_s=1.5,
            pos_noise_m=0.001,
            vel_error_sigma_m_s=(0.20, 0.20, 0.12),
            vel_error_tau_s=3.0,
            vel_error_rate_tau_s=0.5,
            vel_error_pos_tau_s=(1.0, 1.0, 2.0),
            vel_error_fades_on_ground=True,
            vel_noise_m_s=0.005,
        )
        return replace(base, **overrides)  # type: ignore[arg-type]

    @staticmethod
    def perfect(**overrides: object) -> "EstimatorConfig":
        """Estimate = truth (no noise, no drift, valid at once); keyword args override."""
        base = EstimatorConfig(
            instant=True,
            pos_offset_sigma_m=(0.0, 0.0, 0.0),
            pos_noise_m=0.0,
            vel_error_sigma_m_s=(0.0, 0.0, 0.0),
            vel_noise_m_s=0.0,
            vz_scale_error=0.0,
            heading_drift_sigma_deg=0.0,
            tilt_error_sigma_deg=0.0,
            gyro_noise_rad_s=(0.0, 0.0, 0.0),
        )
        return replace(base, **overrides)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Estimate:
    """What the vehicle believes (as PX4 publishes it). Positions NED about the start point."""

    t_s: float  # sample time of the estimate (vehicle clock)
    pos_ned: tuple[float, float, float]
    vel_ned: tuple[float, float, float]
    acc_ned: tuple[float, float, float]
    q_ned_frd: tuple[float, float, float, float]
    yaw_rad: float
    omega_frd: tuple[float, float, float]
    xy_valid: bool
    z_valid: bool
    v_xy_valid: bool
    v_z_valid: bool
    attitude_valid: bool
    xy_reset_counter: int
    z_reset_counter: int
    delta_xy_m: tuple[float, float]  # the last xy reset's jump
    delta_z_m: float  # the last z reset's jump
    dist_bottom_m: float  # range finder (SIH simulates one): height above ground
    frozen: bool

    @property
    def pos_valid(self) -> bool:
        return self.xy_valid and self.z_valid


def _ou(x: float, sigma: float, dt: float, tau: float, gauss: "random.Random.gauss") -> float:  # type: ignore[name-defined]
    if sigma <= 0.0:
        return 0.0
    k = dt / tau
    return x - k * x + sigma * math.sqrt(2.0 * k) * gauss(0.0, 1.0)


class Estimator:
    """Produces ``Estimate``s from truth samples; owns the error processes and the faults."""

    def __init__(self, config: EstimatorConfig, rng: random.Random, sim_dt_s: float) -> None:
        self.config = config
        self.rng = rng
        self.divider = max(1, int(round(1.0 / (config.rate_hz * sim_dt_s))))
        self.dt = self.divider * sim_dt_s
        self.delay_samples = int(round(config.delay_s / sim_dt_s))
        self._buf: deque[tuple] = deque(maxlen=self.delay_samples + 1)
        self.pos_off = [0.0, 0.0, 0.0]
        self.pos_off_rate = [0.0, 0.0, 0.0]
        # Rate std giving the configured stationary offset std: var(x) = s_r^2 tx^2 tr / (tx + tr).
        tr = config.pos_offset_rate_tau_s
        self._rate_sigma = tuple(s / math.sqrt(tx * tx * tr / (tx + tr))
                                 for s, tx in zip(config.pos_offset_sigma_m, config.pos_offset_tau_s))
        self.vel_err = [0.0, 0.0, 0.0]
        self.vel_err_rate = [0.0, 0.0, 0.0]
        tv, tvr = config.vel_error_tau_s, config.vel_error_rate_tau_s
        self._vel_rate_sigma = (tuple(s / math.sqrt(tv * tv * tvr / (tv + tvr)) for s in config.vel_error_sigma_m_s)
                                if tvr is not None else (0.0, 0.0, 0.0))
        self.pos_from_vel_err = [0.0, 0.0, 0.0]  # the velocity error integrated into the position
        self.jump = [0.0, 0.0, 0.0]  # accumulated injected jumps
        self.heading_err = 0.0
        self.tilt_err = [0.0, 0.0]
        self.xy_reset_counter = 0
        self.z_reset_counter = 0
        self.delta_xy = (0.0, 0.0)
        self.delta_z = 0.0
        self.frozen = False
        self.forced_invalid = False
        self.q_err = (1.0, 0.0, 0.0, 0.0)
        self.internal: Estimate | None = None  # what the onboard controllers fly on
        self.published: Estimate | None = None  # what the outside sees (may be frozen)

    def push_truth(self, sample: tuple) -> None:
        """Record the truth of this step: (t, pos, vel, acc, q, omega, height, in_air)."""
        self._buf.append(sample)

    def update(self) -> Estimate:
        cfg = self.config
        t, pos, vel, acc, q, omega, height, in_air = self._buf[0]
        dt = self.dt
        g = self.rng.gauss
        po, ve = self.pos_off, self.vel_err
        pr = self.pos_off_rate
        pv = self.pos_from_vel_err
        vr = self.vel_err_rate
        for i in range(3):
            pr[i] = _ou(pr[i], self._rate_sigma[i], dt, cfg.pos_offset_rate_tau_s, g)
            po[i] += (pr[i] - po[i] / cfg.pos_offset_tau_s[i]) * dt
            if cfg.vel_error_rate_tau_s is None:
                ve[i] = _ou(ve[i], cfg.vel_error_sigma_m_s[i], dt, cfg.vel_error_tau_s, g)
            elif in_air or not cfg.vel_error_fades_on_ground:
                vr[i] = _ou(vr[i], self._vel_rate_sigma[i], dt, cfg.vel_error_rate_tau_s, g)
                ve[i] += (vr[i] - ve[i] / cfg.vel_error_tau_s) * dt
            else:
                # On the ground EKF2's velocity agrees with the truth (SIH traces before take-off:
                # 0.02-0.09 m/s rms; vertically 0.03 within 2 s of touchdown, the range finder and
                # the ground fixing its height): the error relaxes, vertically faster.
                k = dt / (_GROUND_RELAX_V_S if i == 2 else _GROUND_RELAX_H_S)
                vr[i] -= vr[i] * k
                ve[i] -= ve[i] * k
            if cfg.vel_error_pos_tau_s is not None:
                pv[i] += (ve[i] - pv[i] / cfg.vel_error_pos_tau_s[i]) * dt
        self.heading_err = _ou(self.heading_err, cfg.heading_drift_sigma_deg * _DEG, dt, cfg.heading_drift_tau_s, g)
        te = self.tilt_err
        if in_air:
            te[0] = _ou(te[0], cfg.tilt_error_sigma_deg * _DEG, dt, cfg.tilt_error_tau_s, g)
            te[1] = _ou(te[1], cfg.tilt_error_sigma_deg * _DEG, dt, cfg.tilt_error_tau_s, g)
        else:
            # On the ground EKF2 and truth agreed within 0.6 deg: the error relaxes.
            te[0] -= te[0] * dt / 2.0
            te[1] -= te[1] * dt / 2.0
        self.q_err = quat_from_euler(te[0], te[1], self.heading_err)
        pn, vn = cfg.pos_noise_m, cfg.vel_noise_m_s
        j = self.jump
        est_pos = tuple(pos[i] + po[i] + pv[i] + j[i] + (g(0.0, pn) if pn > 0.0 else 0.0) for i in range(3))
        est_vel = (
            vel[0] + pr[0] + ve[0] + (g(0.0, vn) if vn > 0.0 else 0.0),
            vel[1] + pr[1] + ve[1] + (g(0.0, vn) if vn > 0.0 else 0.0),
            vel[2] * (1.0 + cfg.vz_scale_error) + pr[2] + ve[2] + (g(0.0, vn) if vn > 0.0 else 0.0),
        )
        q_est = qmul(self.q_err, q)
        valid = (cfg.instant or t >= cfg.valid_after_s) and not self.forced_invalid
        att_valid = (cfg.instant or t >= 0.5) and not self.forced_invalid
        est = Estimate(
            t_s=t,
            pos_ned=est_pos,  # type: ignore[arg-type]
            vel_ned=est_vel,  # type: ignore[arg-type]
            acc_ned=tuple(acc),  # type: ignore[arg-type]
            q_ned_frd=q_est,
            yaw_rad=yaw_from_quat(q_est),
            omega_frd=tuple(omega),  # type: ignore[arg-type]
            xy_valid=valid,
            z_valid=valid,
            v_xy_valid=valid,
            v_z_valid=valid,
            attitude_valid=att_valid,
            xy_reset_counter=self.xy_reset_counter,
            z_reset_counter=self.z_reset_counter,
            delta_xy_m=self.delta_xy,
            delta_z_m=self.delta_z,
            dist_bottom_m=height,
            frozen=self.frozen,
        )
        self.internal = est
        if not self.frozen or self.published is None:
            self.published = est
        return est

    def attitude(self, q_true: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        """The attitude estimate for this step (no delay: EKF2's output predictor)."""
        return qmul(self.q_err, q_true)

    def jump_position(self, dn: float, de: float, dd: float, count_reset: bool) -> None:
        for v, name in ((dn, "dn"), (de, "de"), (dd, "dd")):
            if not math.isfinite(v):
                raise ValueError(f"jump_estimate: {name} must be finite, got {v!r}")
        self.jump[0] += dn
        self.jump[1] += de
        self.jump[2] += dd
        if count_reset:
            if dn != 0.0 or de != 0.0:
                self.xy_reset_counter = (self.xy_reset_counter + 1) % 256
                self.delta_xy = (dn, de)
            if dd != 0.0:
                self.z_reset_counter = (self.z_reset_counter + 1) % 256
                self.delta_z = dd
