# offboardd configuration: an example with EVERY key, each set to its default.
#
# Install as /etc/offboardd/offboardd.yaml (the default path; `offboardd run --config FILE`
# overrides it; without a file the built-in defaults below apply). Check a file with
#   offboardd check-config /etc/offboardd/offboardd.yaml     (exit 0 valid, 78 invalid)
# and print the effective configuration with `offboardd check-config --dump`.
#
# Units are in the key names (_s seconds, _m metres, _m_s m/s, _deg degrees, _hz hertz).
# Positions are in PX4's local NED frame (north, east, DOWN: altitude is -d). Every key is
# optional; unknown keys are errors, so a typo is caught instead of silently ignored.
# A running daemon re-reads this file on SIGHUP (`systemctl reload offboardd`); a bad file
# is rejected with the reason and the old configuration keeps flying.

connection:
  # MAVSDK connection URL.
  #   PX4 SITL (make px4_sitl sihsim_quadx / gz_x500), or the built-in simulator: udpin://0.0.0.0:14540
  #   Raspberry Pi on the flight controller's TELEM2 (MAV_1_CONFIG=TELEM2, SER_TEL2_BAUD=921600):
  #     serial:///dev/ttyAMA0:921600
  url: udpin://0.0.0.0:14540
  system_timeout_s: 10.0         # wait this long for an autopilot before retrying
  retry_backoff_max_s: 5.0       # longest pause between connection attempts (backoff doubles up to it)
  command_timeout_s: 3.0         # timeout of one vehicle command (hold, land, mode, param)
  # Ask PX4 to stop the streams offboardd does not read on this link (ATTITUDE, ATTITUDE_QUATERNION,
  # GLOBAL_POSITION_INT, HIGHRES_IMU, ALTITUDE, VFR_HUD, ATTITUDE_TARGET, GPS_RAW_INT): ~400 messages
  # a second that MAVSDK would parse for nobody. Set false when another program (a GCS bridge,
  # mavlink-router, a ROS node) reads the same link; PX4 restores its rates when it reboots.
  unused_streams_off: true
  # While nobody is flying (not engaged) the position is asked for at this rate (at least 2.5 samples
  # per failsafe.position_stale_s / attitude_stale_s) and health/landed state at 1 Hz; an engage
  # raises them to control.rate_hz before the law's first tick. 0: always at control.rate_hz.
  standby_position_hz: 5.0

control:
  rate_hz: 50.0                  # control loop rate, 10..250 Hz (position and attitude are requested at it)
  sample_triggered: true         # run the law as soon as a new position sample arrives (PX4's own
                                 # position controller runs on each new estimate); a tick still comes
                                 # a period + 9 ms after the last sample if the next one is missing
  phase_lock: true               # with sample_triggered false only: move the fixed-rate deadlines to
                                 # just after the samples arrive (off: a fixed grid from start-up)
  # Gain profile flown: a built-in (px4_default, sim, sim_x500, sitl_sih_quadx, sitl_x500) or one defined
  # under `profiles:` below. `offboardd run --profile NAME` and `offboardd ctl profile NAME`
  # override it.
  profile: sim
  hover_warn_diff: 0.1           # warn at start-up when the profile's MPC_THR_HOVER differs
                                 # from the vehicle's by more than this

failsafe:
  # Each trigger hands the vehicle to PX4's Hold (Land if Hold is refused or the position is
  # invalid) and logs the reason, the measured value and this bound.
  position_stale_s: 0.3          # position sample older than this
  attitude_stale_s: 0.3          # attitude sample older than this
  reset_jump_max_m: 2.0          # estimator reset jump larger than this
  loop_stall_s: 0.25             # the control loop silent this long (separate watchdog task)
  setpoint_ttl_s: 1.0            # default time to live of a velocity / follow setpoint
  tracking_error_max_m: 5.0      # position tracking error above this ...
  tracking_error_time_s: 3.0     # ... for longer than this
  tilt_max_deg: 60.0             # measured tilt beyond this (must be above the profile's MPC_TILTMAX_AIR)
  battery_land_pct: 15.0         # battery below this -> Land (0 = off)
  link_lost_s: 3.0               # no heartbeat from the autopilot this long
  link_latency_max_s: 0.15       # link round trip above this on 3 TIMESYNC answers in a row (0 = off):
                                 # the law flown on samples 0.2 s old wanders by metres; a delay shorter
                                 # than position_stale_s is invisible to the sample-age checks
  rc_lost_s: 0.5                 # RC lost this long while flying a stick mode
  geofence:                      # a box in the local frame; leaving it -> failsafe
    enabled: true
    north_m: [-200.0, 200.0]     # [min, max]
    east_m: [-200.0, 200.0]
    down_m: [-100.0, 5.0]        # -100 = 100 m above the origin; 5 = 5 m below it

rc:
  # Channel map for the stick modes (MANUAL/ALTCTL/POSCTL) flown from a real RC.
  source: vehicle                # vehicle: read RC_MAP_* from PX4; config: use the channels below
  roll: 1                        # channels are 1-based, 1..18
  pitch: 2
  throttle: 3
  yaw: 4
  mode_switch: 0                 # mode switch channel (0 = none)
  mode_switch_modes: [POSCTL, ALTCTL, MANUAL]   # modes for the switch positions, low to high (max 6)
  pwm_min: 1000                  # channel value at stick minimum, us
  pwm_max: 2000                  # channel value at stick maximum, us

limits:
  # A command outside these bounds is rejected (with the reason) and changes nothing.
  max_distance_m: 500.0          # horizontal distance of a position target from the local origin
  max_goto_distance_m: 200.0     # distance of a goto / waypoint / follow target from where the vehicle is
  min_altitude_m: 0.5            # lowest altitude (-d) of a goto / waypoint / follow target (use land to go lower)
  max_altitude_m: 120.0          # highest altitude (-d) of a target
  min_takeoff_alt_m: 1.0
  max_takeoff_alt_m: 50.0
  max_speed_m_s: 10.0            # horizontal speed of velocity / follow / cruise commands
  max_vertical_speed_m_s: 3.0    # vertical speed of velocity / follow commands
  max_acceleration_m_s2: 5.0     # |acceleration| a follow command may feed forward
  max_yaw_rate_deg_s: 90.0       # yaw rate of velocity commands
  max_ttl_s: 10.0                # longest time to live a velocity command may ask for (ctl velocity --for)
  max_waypoints: 1000            # most points in one waypoints command
  min_acceptance_radius_m: 0.1
  max_acceptance_radius_m: 20.0
  max_request_bytes: 1048576     # longest request line on the control socket

socket:
  # The local control socket used by `offboardd ctl` (JSON lines; no network listener).
  # null = $RUNTIME_DIRECTORY/offboardd.sock (set by systemd's RuntimeDirectory=), else
  # /run/offboardd/offboardd.sock.
  path: null
  mode: 0o660                    # file mode; members of the daemon's group may use ctl
  max_clients: 8                 # simultaneous client connections

log:
  level: info                    # debug | info | warning | error
  format: auto                   # auto: JSON lines unless stderr is a terminal (journald); json; console
  flight_log_dir: null           # directory for flight logs, e.g. /var/lib/offboardd/flightlogs
                                 # (the unit's StateDirectory); null = none recorded
  flight_log_keep: 50            # flight logs kept; older ones are deleted (0 = keep all)
  status_interval_s: 5.0         # period of the periodic status event (0 = off)

# Gain profiles, keyed by PX4 parameter name in PX4's units, so a PX4 user recognises them.
# The built-in profiles ship inside the installed package (daemon/profiles/*.yaml):
#   px4_default     PX4's defaults
#   sim             the built-in simulated vehicle (sihsim_quadx model: hover 0.49, drag 1.0)
#   sim_x500        the built-in simulated vehicle's x500 model (hover 0.65, drag 0.3)
#   sitl_sih_quadx  PX4 SITL SIH quadrotor X (same numbers)
#   sitl_x500       PX4 SITL Gazebo x500 (hover 0.60)
# A profile here may `extends:` another (a built-in or one of these) and changes only what it
# names; a profile named like a built-in replaces it. Values out of PX4's range, negative
# gains, NaN and unknown names are errors.
profiles:
  # An example listing every parameter at PX4's default (so it equals px4_default).
  # Copy it, give it your airframe's name, and keep only the lines you change.
  my_quad:
    description: every parameter, PX4 defaults (template)
    extends: px4_default
    # Position P loop
    MPC_XY_P:          0.95      # 1/s, [0, 10]; horizontal position gain
    MPC_Z_P:           1.0       # 1/s, [0, 10]; vertical position gain
    # Velocity PID, output acceleration (today's PX4)
    MPC_XY_VEL_P_ACC:  1.8       # 1/s, [0, 20]
    MPC_XY_VEL_I_ACC:  0.4       # 1/s^2, [0, 20]
    MPC_XY_VEL_D_ACC:  0.2       # 1, [0, 5]
    MPC_Z_VEL_P_ACC:   4.0       # 1/s, [0, 30]
    MPC_Z_VEL_I_ACC:   2.0       # 1/s^2, [0, 30]
    MPC_Z_VEL_D_ACC:   0.0       # 1, [0, 5]
    MPC_VELD_LP:       5.0       # Hz, [0, 100]; velocity derivative low-pass cutoff; 0 = off
    # Thrust (normalised 0..1). MPC_THR_MIN < MPC_THR_HOVER < MPC_THR_MAX.
    MPC_THR_HOVER:     0.5       # the thrust that hovers: the most important number here
    MPC_THR_MIN:       0.12      # [0, 0.9]
    MPC_THR_MAX:       1.0       # [0.1, 1]
    MPC_THR_XY_MARG:   0.3       # [0, 0.5]; thrust kept for horizontal control at full climb
    MPC_TILTMAX_AIR:   45.0      # deg, [1, 89]
    MPC_TILTMAX_LND:   12.0      # deg, [1, 89]; until airborne
    # Velocity and acceleration limits
    MPC_XY_VEL_MAX:    12.0      # m/s, [0, 30]
    MPC_Z_VEL_MAX_UP:  3.0       # m/s, [0, 10]
    MPC_Z_VEL_MAX_DN:  1.5       # m/s, [0, 10]
    MPC_ACC_HOR_MAX:   5.0       # m/s^2, [0.1, 20]
    MPC_ACC_UP_MAX:    4.0       # m/s^2, [0.1, 20]
    MPC_ACC_DOWN_MAX:  3.0       # m/s^2, [0.1, 20]
    MPC_JERK_MAX:      8.0       # m/s^3, [0.5, 500]
    MPC_XY_CRUISE:     5.0       # m/s, [0.1, 30]; auto-mode cruise speed
    # Manual (stick) modes
    MAN_DEADZONE:      0.1       # [0, 0.9]
    MPC_XY_MAN_EXPO:   0.6       # [0, 1]
    MPC_Z_MAN_EXPO:    0.6       # [0, 1]
    MPC_VEL_MANUAL:    10.0      # m/s, [0.1, 30]; max horizontal speed from the sticks
    MPC_MAN_TILT_MAX:  35.0      # deg, [1, 89]
    MPC_MAN_Y_MAX:     150.0     # deg/s, [0, 400]
    MPC_HOLD_MAX_XY:   0.8       # m/s, [0, 3]
    MPC_HOLD_MAX_Z:    0.6       # m/s, [0, 3]
    # Takeoff and landing
    COM_SPOOLUP_TIME:  1.0       # s, [0, 30]
    MPC_TKO_RAMP_T:    3.0       # s, [0, 10]
    MPC_TKO_SPEED:     1.5       # m/s, [0.1, 5]
    MPC_LAND_SPEED:    0.7       # m/s, [0.1, 3]
    MIS_TAKEOFF_ALT:   2.5       # m, [0.5, 100]; `ctl takeoff` without an altitude
    NAV_ACC_RAD:       0.5       # m, [0.05, 20]; waypoint reached radius (PX4's default is 2 m; we fly tighter)
    LNDMC_Z_VEL_MAX:   0.25      # m/s, [0.05, 2]
    LNDMC_XY_VEL_MAX:  1.5       # m/s, [0.1, 5]
    LNDMC_TRIG_TIME:   1.0       # s, [0.1, 10]
    # Hover-thrust estimator (as PX4's mc_hover_thrust_estimator)
    HTE_HT_NOISE:      0.0036    # 1/s, [0.0001, 1]; process noise of the hover thrust
    HTE_ACC_GATE:      3.0       # SD, [1, 10]
    HTE_HT_ERR_INIT:   0.1       # [0, 0.5]
    HTE_VXY_THR:       10.0      # m/s, [0, 20]
    HTE_VZ_THR:        2.0       # m/s, [0, 10]
    # offboardd's own (not PX4 parameters)
    OFB_DRAG_XY:       0.0       # 1/s, [0, 5]; linear drag per unit mass fed forward horizontally (SIH quadx: 1.0)
    OFB_DRAG_Z:        0.0       # 1/s, [0, 5]; the same vertically
    OFB_USE_HTE:       1         # 1: fly the hover-thrust estimate; 0: fly MPC_THR_HOVER
