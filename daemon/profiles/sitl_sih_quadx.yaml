# Built-in profile "sitl_sih_quadx": PX4 SITL with SIH (`make px4_sitl sihsim_quadx`, airframe
# 10040). Same physics as the built-in simulator (1 kg, 4 x 5 N linear rotors, 1.0 N/(m/s) drag),
# so the same numbers. See daemon/profiles/px4_default.yaml for where built-ins live.
description: PX4 SITL SIH quadrotor X (airframe 10040)
extends: px4_default
MPC_THR_HOVER: 0.49
OFB_DRAG_XY: 1.0
OFB_DRAG_Z: 1.0
