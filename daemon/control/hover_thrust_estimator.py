"""Hover-thrust estimator: PX4's zero-order (one-state) Kalman filter, mc_hover_thrust_estimator.

State: the hover thrust h (normalised thrust that cancels gravity). Measurement: the upward
acceleration a_up, predicted from the upward thrust T as a_up = g T / h - g. The state is
constant (random walk with HTE_HT_NOISE); measurements outside the HTE_ACC_GATE gate are
rejected, and a persistent one-sided rejection (a sudden payload change) bumps the variance so
the filter re-converges. The accelerometer noise variance is learnt from the residuals.

PX4 runs this on the autopilot, but not while we fly attitude offboard, so we run our own.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .control_math import G, clamp

LPF_TIME_CONSTANT_S = 1.0
NOISE_LEARNING_TIME_CONSTANT_S = 2.0
ACC_VAR_INIT = 5.0
VALID_VAR_MAX = 1e-3  # estimate trusted below this variance (std ~0.03)


class HteState(NamedTuple):
    hover: float
    var: float
    acc_var: float = ACC_VAR_INIT
    residual_lpf: float = 0.0
    ratio_lpf: float = 0.0  # signed innovation test ratio, low-passed

    @property
    def valid(self) -> bool:
        return self.var < VALID_VAR_MAX and abs(self.ratio_lpf) < 0.2


def hte_init(hover: float, err_init: float) -> HteState:
    return HteState(hover=clamp(hover, 0.1, 0.9), var=err_init * err_init)


def hte_step(
    s: HteState, acc_up: float, thrust_up: float, dt: float, ht_noise: float, gate: float
) -> HteState:
    """Predict over dt, then fuse one measurement (PX4 predict + fuseAccZ)."""
    if not (math.isfinite(acc_up) and math.isfinite(thrust_up)) or dt <= 0.0:
        return s
    process_var = ht_noise * ht_noise
    var = s.var + process_var * dt * dt
    h = s.hover
    H = -G * thrust_up / (h * h)
    R = s.acc_var
    innov_var = max(H * var * H + R, R)
    innov = acc_up - (G * thrust_up / h - G)
    K = var * H / innov_var
    ratio = innov * innov / (gate * gate * innov_var)
    residual = innov
    if ratio < 1.0:
        h = clamp(h + K * innov, 0.1, 0.9)
        var = clamp((1.0 - K * H) * var, 1e-10, 1.0)
        residual = acc_up - (G * thrust_up / h - G)
    elif abs(s.ratio_lpf) > 0.2:
        # rejecting everything for a while: the hover thrust jumped (payload) -> re-open
        var = var + 1e3 * process_var * dt
    alpha = dt / (LPF_TIME_CONSTANT_S + dt)
    residual_lpf = (1.0 - alpha) * s.residual_lpf + alpha * residual
    signed_ratio = clamp(math.copysign(ratio, innov), -1.0, 1.0)
    ratio_lpf = (1.0 - alpha) * s.ratio_lpf + alpha * signed_ratio
    beta = dt / (NOISE_LEARNING_TIME_CONSTANT_S + dt)
    res_nb = residual - residual_lpf
    acc_var = clamp((1.0 - beta) * R + beta * (res_nb * res_nb + H * var * H), 1.0, 400.0)
    return HteState(hover=h, var=var, acc_var=acc_var, residual_lpf=residual_lpf, ratio_lpf=ratio_lpf)
