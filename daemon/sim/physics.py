"""Rigid-body physics of a quadrotor, one fixed step at a time (pure, no I/O).

Follows PX4's SIH (simulator_sih) step for step so that ``sihsim_quadx`` responds as PX4 SITL
does: first-order motor lag, per-rotor thrust along body -z, moments from the rotor positions,
linear drag on the velocity relative to the air, angular damping, forward-Euler velocity and
body rate, trapezoid position, ``q <- q * exp(omega dt)``. Added beyond SIH: a quadratic thrust
curve, quadratic drag, wind with gusts, battery sag, motor failure, a ground that also levels
the vehicle and stops it rotating (SIH's ground handles forces only), and crash detection.

Plain floats and tuples, not numpy: for 3-vectors the per-call overhead of numpy costs more
than the arithmetic (see bench/sim_step.py); one step must stay far below the 4 ms budget.
Frames: NED world (z down, d = 0 is the take-off ground), FRD body, q = (w, x, y, z) rotating
body FRD vectors into NED.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from daemon.sim.models import GRAVITY_M_S2, QuadModel


@dataclass(frozen=True)
class Wind:
    """Steady wind (m/s, NED, the direction the air moves) plus gusts.

    Gusts are a first-order Gauss-Markov process per axis with standard deviation
    ``gust_m_s`` (vertical at half of it) and correlation time ``gust_tau_s``; they are drawn
    from the simulator's seeded generator, so a seed gives the same gusts every run.
    """

    mean_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_m_s: float = 0.0
    gust_tau_s: float = 2.0

    def __post_init__(self) -> None:
        if len(self.mean_ned) != 3 or not all(math.isfinite(v) for v in self.mean_ned):
            raise ValueError(f"Wind.mean_ned must be 3 finite numbers, got {self.mean_ned!r}")
        if not (math.isfinite(self.gust_m_s) and self.gust_m_s >= 0.0):
            raise ValueError(f"Wind.gust_m_s must be >= 0, got {self.gust_m_s!r}")
        if not (math.isfinite(self.gust_tau_s) and self.gust_tau_s > 0.0):
            raise ValueError(f"Wind.gust_tau_s must be > 0, got {self.gust_tau_s!r}")


class Body:
    """Mutable state of the rigid body (the only mutable thing here; slots for speed)."""

    __slots__ = (
        "pn", "pe", "pd", "vn", "ve", "vd", "qw", "qx", "qy", "qz", "p", "q", "r",
        "u", "an", "ae", "ad", "fx", "fy", "fz", "thrust_n", "on_ground", "crashed",
        "crash_reason", "gust", "battery", "t_s",
    )

    def __init__(self) -> None:
        self.pn = self.pe = self.pd = 0.0
        self.vn = self.ve = self.vd = 0.0
        self.qw, self.qx, self.qy, self.qz = 1.0, 0.0, 0.0, 0.0
        self.p = self.q = self.r = 0.0
        self.u = [0.0, 0.0, 0.0, 0.0]  # motor state after the lag, 0..1
        self.an = self.ae = self.ad = 0.0  # kinematic acceleration, NED
        self.fx = self.fy = 0.0
        self.fz = -GRAVITY_M_S2  # specific force, body FRD (what an accelerometer reads)
        self.thrust_n = 0.0
        self.on_ground = True
        self.crashed = False
        self.crash_reason = ""
        self.gust = [0.0, 0.0, 0.0]
        self.battery = 1.0  # remaining charge 0..1
        self.t_s = 0.0


class Physics:
    """Steps a ``Body`` of a ``QuadModel``. Holds the model's constants unpacked for speed."""

    def __init__(self, model: QuadModel, dt_s: float, rng: random.Random) -> None:
        self.model = model
        self.dt = dt_s
        self.rng = rng
        self.body = Body()
        self.wind = Wind()
        self.motor_eff = [1.0, 1.0, 1.0, 1.0]
        self._alpha = dt_s / model.motor_tau_s
        self._quad = model.thrust_curve == "quadratic"
        self._rx = tuple(r.x_m for r in model.rotors)
        self._ry = tuple(r.y_m for r in model.rotors)
        self._ryaw = tuple(r.yaw_dir * model.torque_max_nm / model.thrust_max_n for r in model.rotors)
        self._drain_per_s = 1.0 / model.battery_hover_endurance_s
        self._hover_n = model.mass_kg * GRAVITY_M_S2

    def set_wind(self, wind: Wind) -> None:
        """Change the wind; with no gusts the gust state is zeroed at once (air = mean wind)."""
        self.wind = wind
        if wind.gust_m_s == 0.0:
            g = self.body.gust
            g[0] = g[1] = g[2] = 0.0

    def _touch_ground(self, vd: float) -> None:
        """On (or into) the floor: stop, level with the same heading; a fast arrival is a crash."""
        b = self.body
        if not b.on_ground:
            if vd > self.model.crash_speed_m_s and not b.crashed:
                b.crashed = True
                b.crash_reason = f"ground impact at {vd:.2f} m/s"
            b.on_ground = True
        b.vn = b.ve = b.vd = 0.0
        b.pd = 0.0
        b.p = b.q = b.r = 0.0
        b.an = b.ae = b.ad = 0.0
        qw, qx, qy, qz = b.qw, b.qx, b.qy, b.qz
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        b.qw, b.qx, b.qy, b.qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
        b.fx = b.fy = 0.0
        b.fz = -GRAVITY_M_S2

    def step(self, cmd: list[float] | tuple[float, ...]) -> None:
        """Advance one step with motor commands ``cmd`` (4 values, 0..1)."""
        b = self.body
        m = self.model
        dt = self.dt
        a = self._alpha
        u = b.u
        if b.crashed:
            cmd = (0.0, 0.0, 0.0, 0.0)
        # Motors: first-order lag, as SIH (u += dt/tau (c - u)).
        sag = 1.0 - m.battery_sag_at_empty * (1.0 - b.battery)
        tmax = m.thrust_max_n * sag
        eff = self.motor_eff
        thrust = 0.0
        mx = my = mz = 0.0
        rx, ry, ryaw = self._rx, self._ry, self._ryaw
        for i in range(4):
            c = cmd[i]
            c = 0.0 if c < 0.0 else (1.0 if c > 1.0 else c)
            ui = u[i] + a * (c - u[i])
            u[i] = ui
            ti = tmax * eff[i] * (ui * ui if self._quad else ui)
            thrust += ti
            mx -= ry[i] * ti
            my += rx[i] * ti
            mz += ryaw[i] * ti
        b.thrust_n = thrust
        kdw = m.ang_damping_nm_per_rad_s
        p, q, r = b.p, b.q, b.r
        mx -= kdw * p
        my -= kdw * q
        mz -= kdw * r

        # Rotation body -> NED (third column is body z in NED).
        qw, qx, qy, qz = b.qw, b.qx, b.qy, b.qz
        r02 = 2.0 * (qx * qz + qw * qy)
        r12 = 2.0 * (qy * qz - qw * qx)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)

        # Air-relative velocity, with gusts (Gauss-Markov, seeded).
        wn, we, wd = self.wind.mean_ned
        g = b.gust
        if self.wind.gust_m_s > 0.0:
            k = dt / self.wind.gust_tau_s
            s = self.wind.gust_m_s * math.sqrt(2.0 * k)
            gauss = self.rng.gauss
            g[0] += -k * g[0] + s * gauss(0.0, 1.0)
            g[1] += -k * g[1] + s * gauss(0.0, 1.0)
            g[2] += -k * g[2] + 0.5 * s * gauss(0.0, 1.0)
        elif g[0] != 0.0 or g[1] != 0.0 or g[2] != 0.0:
            # Gusts switched off: without the update above the last gust vector would stay
            # frozen in and act as a steady wind nobody set. Calm means exactly the mean wind.
            g[0] = g[1] = g[2] = 0.0
        vrn = b.vn - wn - g[0]
        vre = b.ve - we - g[1]
        vrd = b.vd - wd - g[2]
        kdv = m.drag_linear_n_per_m_s
        kq = m.drag_quadratic_n_per_m2_s2
        if kq > 0.0:
            kdv = kdv + kq * math.sqrt(vrn * vrn + vre * vre + vrd * vrd)
        mass = m.mass_kg
        fn = -thrust * r02 - kdv * vrn
        fe = -thrust * r12 - kdv * vre
        fd = -thrust * r22 - kdv * vrd + mass * GRAVITY_M_S2

        # Ground (d >= 0): as SIH, a net force pointing down is cancelled and the first contact
        # stops the vehicle. Unlike SIH, moving down into the ground also counts as contact even
        # when the net force is up (a braking touchdown), so nothing sinks below d = 0. Beyond SIH, the ground also levels the airframe and stops it
        # rotating (legs on flat ground), so sitting landed is stable.
        if b.pd >= 0.0 and (fd >= 0.0 or b.vd > 0.0):
            self._touch_ground(b.vd)
        else:
            b.on_ground = False
            an = fn / mass
            ae = fe / mass
            ad = fd / mass
            vn, ve, vd = b.vn, b.ve, b.vd
            nvn = vn + an * dt
            nve = ve + ae * dt
            nvd = vd + ad * dt
            b.pn += 0.5 * (vn + nvn) * dt
            b.pe += 0.5 * (ve + nve) * dt
            b.pd += 0.5 * (vd + nvd) * dt
            b.vn, b.ve, b.vd = nvn, nve, nvd
            b.an, b.ae, b.ad = an, ae, ad
            # Specific force in body FRD: R^T (a - g).
            sn, se, sd = an, ae, ad - GRAVITY_M_S2
            r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
            r01 = 2.0 * (qx * qy - qw * qz)
            r10 = 2.0 * (qx * qy + qw * qz)
            r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
            r20 = 2.0 * (qx * qz - qw * qy)
            r21 = 2.0 * (qy * qz + qw * qx)
            b.fx = r00 * sn + r10 * se + r20 * sd
            b.fy = r01 * sn + r11 * se + r21 * sd
            b.fz = r02 * sn + r12 * se + r22 * sd
            # Rotational dynamics: I dw/dt = M - w x I w (diagonal inertia).
            ixx, iyy, izz = m.ixx, m.iyy, m.izz
            dp = (mx - (q * r * (izz - iyy))) / ixx
            dq = (my - (r * p * (ixx - izz))) / iyy
            dr = (mz - (p * q * (iyy - ixx))) / izz
            wmax = m.omega_max_rad_s
            p = min(wmax, max(-wmax, p + dp * dt))
            q = min(wmax, max(-wmax, q + dq * dt))
            r = min(wmax, max(-wmax, r + dr * dt))
            b.p, b.q, b.r = p, q, r
            # q <- q * exp(omega dt)
            wn_ = math.sqrt(p * p + q * q + r * r)
            if wn_ > 1e-12:
                half = 0.5 * wn_ * dt
                s = math.sin(half) / wn_
                dw, dx, dy, dz = math.cos(half), p * s, q * s, r * s
                nw = qw * dw - qx * dx - qy * dy - qz * dz
                nx = qw * dx + qx * dw + qy * dz - qz * dy
                ny = qw * dy - qx * dz + qy * dw + qz * dx
                nz = qw * dz + qx * dy - qy * dx + qz * dw
                inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
                b.qw, b.qx, b.qy, b.qz = nw * inv, nx * inv, ny * inv, nz * inv
            # Tilted past 90 degrees: body z points above the horizon.
            if r22 < 0.0 and not b.crashed:
                b.crashed = True
                b.crash_reason = "tilt past 90 deg"
            if b.pd > 0.0:
                # Reached the floor within this step: stop there, not below it.
                self._touch_ground(nvd)

        # Battery drains with the thrust drawn (full endurance at hover thrust).
        if thrust > 0.0:
            b.battery = max(0.0, b.battery - self._drain_per_s * dt * thrust / self._hover_n)
        b.t_s += dt
