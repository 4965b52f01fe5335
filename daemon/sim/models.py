"""Vehicle models for the built-in simulated quadrotor.

A ``QuadModel`` holds the physical numbers of one airframe (SI units, body FRD, rotors in the
body frame) and the PX4 parameters its onboard controllers fly with by default (keyed by PX4
name, in PX4's units, as `param get` would show them). ``MODELS`` maps a name to a model.

``sihsim_quadx`` copies PX4 SIH airframe 10040 exactly (see
shared/data/px4-sitl-sih/README.md, "The SIH quadrotor model"), so gains tuned against it carry
over to PX4 SITL. ``x500`` is a heavier quad with quadratic props (thrust ~ command squared,
no THR_MDL_FAC compensation), so it hovers near 0.65 of full command like real hardware.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

GRAVITY_M_S2 = 9.808  # SIH's Somigliana value at the SIH home location


@dataclass(frozen=True)
class Rotor:
    """One rotor: position in body FRD (m), yaw-torque sign, and PX4's CA_ROTORn_* geometry.

    ``yaw_dir`` is +1 when the rotor's reaction torque is +z body (PX4: CA_ROTORn_KM > 0).
    ``ca_px/ca_py/ca_km`` are what PX4's control allocation uses to build its mixer; they may
    differ from the physical numbers (SIH uses unit positions and KM 0.05 while the physics has
    0.2 m arms and Q_MAX/T_MAX = 0.02), exactly as on PX4.
    """

    x_m: float
    y_m: float
    yaw_dir: float
    ca_px: float
    ca_py: float
    ca_km: float


# PX4 v1.16 defaults that the onboard controllers read (PX4 units: deg, deg/s, m, m/s, s).
PX4_DEFAULTS: Mapping[str, float] = MappingProxyType(
    {
        "MC_ROLL_P": 6.5,
        "MC_PITCH_P": 6.5,
        "MC_YAW_P": 2.8,
        "MC_YAW_WEIGHT": 0.4,
        "MC_ROLLRATE_MAX": 220.0,
        "MC_PITCHRATE_MAX": 220.0,
        "MC_YAWRATE_MAX": 200.0,
        "MC_ROLLRATE_P": 0.15,
        "MC_ROLLRATE_I": 0.2,
        "MC_ROLLRATE_D": 0.003,
        "MC_ROLLRATE_K": 1.0,
        "MC_ROLLRATE_FF": 0.0,
        "MC_RR_INT_LIM": 0.30,
        "MC_PITCHRATE_P": 0.15,
        "MC_PITCHRATE_I": 0.2,
        "MC_PITCHRATE_D": 0.003,
        "MC_PITCHRATE_K": 1.0,
        "MC_PITCHRATE_FF": 0.0,
        "MC_PR_INT_LIM": 0.30,
        "MC_YAWRATE_P": 0.2,
        "MC_YAWRATE_I": 0.1,
        "MC_YAWRATE_D": 0.0,
        "MC_YAWRATE_K": 1.0,
        "MC_YAWRATE_FF": 0.0,
        "MC_YR_INT_LIM": 0.30,
        "MC_AIRMODE": 0,
        "MC_YAW_TQ_CUTOFF": 2.0,
        "IMU_GYRO_CUTOFF": 40.0,
        "IMU_DGYRO_CUTOFF": 30.0,
        "THR_MDL_FAC": 0.0,
        "MPC_THR_HOVER": 0.5,
        "MPC_USE_HTE": 1,
        "MPC_THR_MIN": 0.12,
        "MPC_THR_MAX": 1.0,
        "MPC_MANTHR_MIN": 0.08,
        "MPC_XY_P": 0.95,
        "MPC_XY_VEL_P_ACC": 1.8,
        "MPC_XY_VEL_I_ACC": 0.4,
        "MPC_XY_VEL_D_ACC": 0.2,
        "MPC_Z_P": 1.0,
        "MPC_Z_VEL_P_ACC": 4.0,
        "MPC_Z_VEL_I_ACC": 2.0,
        "MPC_Z_VEL_D_ACC": 0.0,
        "MPC_VELD_LP": 5.0,
        "MPC_XY_VEL_MAX": 12.0,
        "MPC_XY_CRUISE": 5.0,
        "MPC_VEL_MANUAL": 10.0,
        "MPC_Z_VEL_MAX_UP": 3.0,
        "MPC_Z_VEL_MAX_DN": 1.5,
        "MPC_Z_V_AUTO_UP": 3.0,
        "MPC_Z_V_AUTO_DN": 1.5,
        "MPC_ACC_HOR": 3.0,
        "MPC_ACC_HOR_MAX": 5.0,
        "MPC_ACC_UP_MAX": 4.0,
        "MPC_ACC_DOWN_MAX": 3.0,
        "MPC_JERK_AUTO": 4.0,
        "MPC_JERK_MAX": 8.0,
        "MPC_TILTMAX_AIR": 45.0,
        "MPC_MAN_TILT_MAX": 35.0,
        "MPC_MAN_Y_MAX": 150.0,
        "MPC_HOLD_DZ": 0.1,
        "MPC_TKO_SPEED": 1.5,
        "MPC_TKO_RAMP_T": 3.0,
        "MPC_LAND_SPEED": 0.7,
        "MPC_LAND_CRWL": 0.3,
        "MPC_LAND_ALT1": 10.0,
        "MPC_LAND_ALT2": 5.0,
        "MPC_LAND_ALT3": 1.0,
        "MPC_XY_ERR_MAX": 2.0,
        "MPC_YAWRAUTO_MAX": 45.0,
        "MIS_TAKEOFF_ALT": 2.5,
        "NAV_ACC_RAD": 2.0,
        "NAV_MC_ALT_RAD": 0.8,
        "RTL_RETURN_ALT": 30.0,
        "COM_SPOOLUP_TIME": 1.0,
        "LNDMC_Z_VEL_MAX": 0.25,
        "LNDMC_XY_VEL_MAX": 1.5,
        "LNDMC_TRIG_TIME": 1.0,
        "LNDMC_ROT_MAX": 20.0,
        "COM_DISARM_LAND": 2.0,
    }
)


@dataclass(frozen=True)
class QuadModel:
    """Physical numbers of one quadrotor (SI units, body FRD) plus its PX4 parameter defaults."""

    name: str
    mass_kg: float
    ixx: float
    iyy: float
    izz: float
    thrust_max_n: float  # per rotor, at command 1 and a full battery
    torque_max_nm: float  # per rotor reaction torque at command 1 (SIH_Q_MAX)
    thrust_curve: str  # "linear" (SIH) or "quadratic" (real props)
    motor_tau_s: float
    rotors: tuple[Rotor, ...]
    drag_linear_n_per_m_s: float  # SIH_KDV
    drag_quadratic_n_per_m2_s2: float
    ang_damping_nm_per_rad_s: float  # SIH_KDW
    omega_max_rad_s: float = 6.0 * math.pi  # SIH clamps body rates to +-6 pi
    # Battery: full-charge endurance at hover and how much thrust is lost when empty.
    battery_cells: int = 4
    battery_hover_endurance_s: float = 1200.0
    battery_sag_at_empty: float = 0.15  # fraction of thrust lost at 0 % charge
    # Ground contact faster than this (m/s, down) is a crash, not a landing.
    crash_speed_m_s: float = 2.5
    px4_params: Mapping[str, float] = field(default_factory=lambda: PX4_DEFAULTS)

    def __post_init__(self) -> None:
        if self.thrust_curve not in ("linear", "quadratic"):
            raise ValueError(f"QuadModel {self.name}: thrust_curve must be 'linear' or 'quadratic', got {self.thrust_curve!r}")
        for name in ("mass_kg", "ixx", "iyy", "izz", "thrust_max_n", "motor_tau_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"QuadModel {self.name}: {name} must be > 0")
        if len(self.rotors) != 4:
            raise ValueError(f"QuadModel {self.name}: exactly 4 rotors are supported, got {len(self.rotors)}")

    @property
    def hover_command(self) -> float:
        """Motor command (0..1) that hovers at full battery with all rotors working."""
        frac = self.mass_kg * GRAVITY_M_S2 / (len(self.rotors) * self.thrust_max_n)
        return math.sqrt(frac) if self.thrust_curve == "quadratic" else frac

    def param(self, name: str) -> float:
        return float(self.px4_params[name])


def _with(overrides: Mapping[str, float]) -> Mapping[str, float]:
    merged = dict(PX4_DEFAULTS)
    merged.update(overrides)
    return MappingProxyType(merged)


# SIH quadrotor X (airframe 10040): rotor 0 front-right, 1 rear-left, 2 front-left, 3 rear-right.
SIHSIM_QUADX = QuadModel(
    name="sihsim_quadx",
    mass_kg=1.0,
    ixx=0.025,
    iyy=0.025,
    izz=0.030,
    thrust_max_n=5.0,
    torque_max_nm=0.1,
    thrust_curve="linear",
    motor_tau_s=0.05,
    rotors=(
        Rotor(0.2, 0.2, +1.0, 1.0, 1.0, 0.05),
        Rotor(-0.2, -0.2, +1.0, -1.0, -1.0, 0.05),
        Rotor(0.2, -0.2, -1.0, 1.0, -1.0, -0.05),
        Rotor(-0.2, 0.2, -1.0, -1.0, 1.0, -0.05),
    ),
    drag_linear_n_per_m_s=1.0,
    drag_quadratic_n_per_m2_s2=0.0,  # SIH has no other aerodynamics
    ang_damping_nm_per_rad_s=0.025,
    px4_params=PX4_DEFAULTS,
)

# An x500-like frame: 2 kg, 0.25 m from centre to each motor (500 mm diagonal), props whose
# thrust grows with the command squared. Inertia as PX4's gz x500 model. Hover command
# sqrt(2 * 9.808 / (4 * 11.5)) = 0.653. Its rate gains are lower than SIH's because the
# quadratic curve gives ~2.6x more thrust per unit command at hover (PX4's x500 airframe
# uses similar values).
X500 = QuadModel(
    name="x500",
    mass_kg=2.0,
    ixx=0.0217,
    iyy=0.0217,
    izz=0.040,
    thrust_max_n=11.5,
    torque_max_nm=0.184,  # km 0.016 m
    thrust_curve="quadratic",
    motor_tau_s=0.03,
    rotors=(
        Rotor(0.177, 0.177, +1.0, 0.177, 0.177, 0.016),
        Rotor(-0.177, -0.177, +1.0, -0.177, -0.177, 0.016),
        Rotor(0.177, -0.177, -1.0, 0.177, -0.177, -0.016),
        Rotor(-0.177, 0.177, -1.0, -0.177, 0.177, -0.016),
    ),
    drag_linear_n_per_m_s=0.6,
    drag_quadratic_n_per_m2_s2=0.08,
    ang_damping_nm_per_rad_s=0.02,
    battery_hover_endurance_s=1000.0,
    px4_params=_with(
        {
            "MC_ROLLRATE_P": 0.08,
            "MC_ROLLRATE_I": 0.15,
            "MC_ROLLRATE_D": 0.0012,
            "MC_PITCHRATE_P": 0.08,
            "MC_PITCHRATE_I": 0.15,
            "MC_PITCHRATE_D": 0.0012,
            "MC_YAWRATE_P": 0.15,
            "MC_YAWRATE_I": 0.1,
            "MPC_THR_HOVER": 0.6,
        }
    ),
)

MODELS: Mapping[str, QuadModel] = MappingProxyType({m.name: m for m in (SIHSIM_QUADX, X500)})


def get_model(name: str) -> QuadModel:
    """The model called ``name``; a clear error lists the known names."""
    try:
        return MODELS[name]
    except KeyError:
        raise ValueError(f"unknown vehicle model {name!r}; known: {', '.join(sorted(MODELS))}") from None
