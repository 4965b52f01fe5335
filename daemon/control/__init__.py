"""The position control law: PX4's mc_pos_control loop (the seed) as a pure library.

No I/O, no asyncio, no mavsdk, no clock: time comes in as ``dt_s``.

Public API (API.md section 1):
- ``types``: ``Mode``, ``VehicleState``, ``Sticks``, ``OffboardSetpoint``, ``Takeoff``, ``Land``,
  ``Waypoints``, ``Follow``, ``ControlInput``, ``ControlOutput`` (+ ``make_output``).
- ``controller.PositionController(params)``: ``update(state, inputs, dt_s) -> ControlOutput``,
  ``set_params(params)``, ``reset()``.
- ``params.ControlParams``: gains and limits keyed by PX4 parameter name.

Inside: ``control_math`` (ControlMath), ``position_control`` (PositionControl: P loop, velocity
PID, thrust mapping, anti-windup, validity), ``sticks``, ``modes``, ``auto``, ``takeoff``,
``land_detector``, ``hover_thrust_estimator``. docs/SEED_MAP.md maps each seed step to its
function and test.
"""
