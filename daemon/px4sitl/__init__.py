"""Fly against a real PX4 SITL (the SIH quadrotor) from tests and benches.

``launcher``: find PX4's ``run.sh``, allocate a free instance (a lock file per instance number, so
concurrent test runs and benches never share one), start it in its own working dir, wait until
PX4 says it is ready for take-off, stop and reap it. ``ground_truth``: read SIH's ground truth
(HIL_STATE_QUATERNION) and PX4's simulation clock (HIL_ACTUATOR_CONTROLS.time_usec) from PX4's
SIH display link, and PX4's own mode from the HEARTBEAT on that link.

Nothing here imports mavsdk: the daemon's one boundary to MAVSDK stays ``daemon/vehicle``.
"""
