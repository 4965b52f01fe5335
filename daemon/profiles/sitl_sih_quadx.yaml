# Built-in profile "sitl_sih_quadx": PX4 SITL with SIH (`make px4_sitl sihsim_quadx`, airframe
# 10040). Same physics as the built-in simulator (1 kg, 4 x 5 N linear rotors, 1.0 N/(m/s) drag),
# so the same numbers. See daemon/profiles/px4_default.yaml for where built-ins live.
description: PX4 SITL SIH quadrotor X (airframe 10040)
extends: px4_default
MPC_THR_HOVER: 0.49
OFB_DRAG_XY: 1.0
OFB_DRAG_Z: 1.0
# Position targets (goto, follow) through the jerk-limited reference generator; measured on real
# PX4 SITL (docs/BENCHMARKS.md, flight quality on PX4): a raw 5 m step overshoots 9 % through the
# attitude and estimator lag, the shaped one reaches it faster than PX4's own controller does.
OFB_SHAPE_AUTO: 1
MPC_ACC_HOR: 5.0
MPC_JERK_AUTO: 10.0
# PX4's attitude + rate loop (MC_ROLL_P 6.5, rate P 0.15) rises 10-90 % in ~0.17 s: lead the
# reference's acceleration by about that lag.
OFB_ATT_LAG: 0.1
# PX4's default HTE_HT_NOISE (0.0036) lets the hover-thrust estimate follow a +20 % payload with a
# ~14 s time constant (on PX4 SITL: 16 % off 5 s after, PX4's own estimator 7 %); 0.05 settles it
# in ~1-2 s. The integrator absorbs each change, so the faster estimate costs no thrust bumps.
HTE_HT_NOISE: 0.05
