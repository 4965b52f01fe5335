# Built-in profile "sitl_x500": PX4 SITL in Gazebo (`make px4_sitl gz_x500`, airframe 4001).
# PX4's airframe file sets MPC_THR_HOVER 0.60 for it. Gazebo's rotor model is not linear and its
# drag is small and not linear either, so no drag feed-forward; the hover-thrust estimator
# (OFB_USE_HTE, on by default) takes out the rest. See daemon/profiles/px4_default.yaml for where
# built-ins live.
description: PX4 SITL Gazebo x500 (airframe 4001)
extends: px4_default
MPC_THR_HOVER: 0.60
