"""A small in-process rigid-body quadrotor for closed-loop tests of the law (no MAVLink).

Point mass with gravity, collective thrust along body z, linear drag against the air (wind),
attitude following the commanded quaternion as a first-order lag, thrust as a first-order lag,
flat ground at z = 0. ``hover_thrust`` is the truth the hover-thrust estimator must find;
``payload()`` scales the mass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from daemon.control.types import VehicleState

G = 9.80665


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def _slerp_towards(q: np.ndarray, q_sp: np.ndarray, frac: float) -> np.ndarray:
    if float(np.dot(q, q_sp)) < 0.0:
        q_sp = -q_sp
    out = q + frac * (q_sp - q)  # nlerp: fine for a lag model
    return out / np.linalg.norm(out)


def _body_z(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def _yaw(q: np.ndarray) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@dataclass
class Quad:
    hover_thrust: float = 0.5  # truth: normalised thrust that holds the vehicle
    drag: float = 0.3  # linear drag per unit mass, 1/s
    tau_att_s: float = 0.05
    tau_thr_s: float = 0.02
    dt_s: float = 0.002
    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    vel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    thrust: float = 0.0
    wind: np.ndarray = field(default_factory=lambda: np.zeros(3))
    armed: bool = True
    t_s: float = 0.0
    max_tilt_seen: float = 0.0
    max_speed_seen: float = 0.0

    def payload(self, factor: float) -> None:
        """Mass times ``factor``: the thrust that hovers grows by the same factor."""
        self.hover_thrust *= factor
        self.drag /= factor

    def step(self, q_sp: np.ndarray, thrust_sp: float, duration_s: float) -> None:
        n = max(1, int(round(duration_s / self.dt_s)))
        for _ in range(n):
            self.q = _slerp_towards(self.q, np.asarray(q_sp, float), min(1.0, self.dt_s / self.tau_att_s))
            cmd = thrust_sp if self.armed else 0.0
            self.thrust += min(1.0, self.dt_s / self.tau_thr_s) * (cmd - self.thrust)
            acc = np.array([0.0, 0.0, G]) - _body_z(self.q) * self.thrust * (G / self.hover_thrust)
            acc -= self.drag * (self.vel - self.wind)
            self.vel = self.vel + acc * self.dt_s
            self.pos = self.pos + self.vel * self.dt_s
            if self.pos[2] >= 0.0:  # ground
                self.pos[2] = 0.0
                if self.vel[2] > 0.0:
                    self.vel = np.zeros(3)
                self.vel[:2] *= 0.5
            self.t_s += self.dt_s
            bz = _body_z(self.q)
            self.max_tilt_seen = max(self.max_tilt_seen, math.acos(max(-1.0, min(1.0, bz[2]))))
            self.max_speed_seen = max(self.max_speed_seen, float(np.linalg.norm(self.vel)))

    def state(self) -> VehicleState:
        return VehicleState(
            t_s=self.t_s, pos_ned=self.pos.copy(), vel_ned=self.vel.copy(), q_ned_frd=self.q.copy(),
            yaw_rad=_yaw(self.q), armed=self.armed,
        )


def fly(ctrl, quad: Quad, inputs, seconds: float, rate_hz: float = 100.0, on_step=None):
    """Run law + vehicle for ``seconds``; returns the list of outputs."""
    dt = 1.0 / rate_hz
    outs = []
    for _ in range(int(round(seconds * rate_hz))):
        inp = inputs(quad) if callable(inputs) else inputs
        out = ctrl.update(quad.state(), inp, dt)
        outs.append(out)
        if on_step is not None:
            on_step(quad, out)
        quad.step(out.q_ned_frd, out.thrust, dt)
    return outs
