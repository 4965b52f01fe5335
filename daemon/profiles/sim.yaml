# Built-in profile "sim": the built-in simulated vehicle (daemon.sim, model sihsim_quadx), which
# models PX4's SIH quadrotor X: 1.0 kg, 4 x 5 N rotors linear in the command (hover needs
# 9.81 / 20 = 0.49 of full thrust) and 1.0 N/(m/s) linear drag, i.e. 1.0 1/s per unit mass.
# See daemon/profiles/px4_default.yaml for where built-ins live.
description: built-in simulated vehicle (sihsim_quadx model)
extends: px4_default
MPC_THR_HOVER: 0.49
# Feed the known linear drag forward so a moving setpoint is tracked without lag.
OFB_DRAG_XY: 1.0
OFB_DRAG_Z: 1.0
# As sitl_sih_quadx (the same vehicle on real PX4): shaped position targets, attitude-lag lead.
OFB_SHAPE_AUTO: 1
MPC_ACC_HOR: 5.0
MPC_JERK_AUTO: 10.0
OFB_ATT_LAG: 0.1
HTE_HT_NOISE: 0.05
