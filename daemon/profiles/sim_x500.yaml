# Built-in profile "sim_x500": the built-in simulator's x500 model (`offboardd sim --model x500`,
# daemon/sim/models.py): 2.0 kg, thrust ~ command squared, 4 x 11.5 N, so hover needs
# sqrt(2 * 9.808 / 46) = 0.65 of full command; linear drag 0.6 N/(m/s) on 2 kg = 0.3 1/s (its
# small quadratic drag is left to the integrator). The hover-thrust estimator (OFB_USE_HTE)
# takes out what the non-linear curve leaves. See daemon/profiles/px4_default.yaml for where
# built-ins live.
description: built-in simulated vehicle, x500 model
extends: px4_default
MPC_THR_HOVER: 0.65
OFB_DRAG_XY: 0.3
OFB_DRAG_Z: 0.3
