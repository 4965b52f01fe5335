"""The built-in simulated PX4 quadrotor, spoken to over real MAVLink 2 on UDP loopback."""
