"""The position control law: PX4's mc_pos_control loop (the seed) as a pure library."""
