# SIMULATION config of ROBOT 1 (loopback only: mock autopilot, local Zenoh), for `mission run robot1-sim.yaml`
# on its Raspberry Pi. Every key is checked at start-up: a typo, a wrong type or a value out of range
# stops the runner with a message naming the key. Units: SI (m, s, m/s); angles in degrees where the
# key ends in _deg. Positions are in the world frame W: origin at the RTK base, x north, y west, z up.
# Relative paths are relative to this file's folder.

robot: 1                    # which end of the rope this robot holds: 1 (camera side, +d/2 on y_T) or 2
role: leader                # leader: runs the rope perception and the shape servo for both robots;
                            # follower: applies the corrections it receives. Default: robot 1 leads.
autopilot_url: udpin://127.0.0.1:14541   # MAVSDK 4 URL: listen for the mock autopilot / PX4 SITL on loopback
                            # (udpin://IP:PORT listens, udpout://IP:PORT sends, serial:///dev/X:BAUD)

world_origin:               # geodetic position of the RTK base = origin of the world frame W
  lat_deg: 37.4125          # latitude, degrees (WGS-84)  -- MEASURE AND SET FOR YOUR SITE
  lon_deg: -6.0011          # longitude, degrees
  alt_m: 10.0               # altitude AMSL (above mean sea level), metres: what PX4 reports for its EKF
                            # origin, NOT the ellipsoidal height a GNSS survey gives (~50 m apart in Spain)

link:                       # Zenoh link to the ground computer and to robot 2
  prefix: litter            # key prefix; each robot pair sharing a network needs its own
  listen: [tcp/127.0.0.1:7451]                      # where this robot listens (loopback)
  connect: [tcp/127.0.0.1:7450, tcp/127.0.0.1:7452]   # the ground (7450) and robot 2
  key_file: sim-keys/link.key  # shared HMAC key of ground and robots (relative: to this folder)
  generate_key: true        # simulation only: create the key file on first use

setpoint_rate_hz: 50        # rate of position + velocity + yaw setpoints to PX4 (5..250 Hz)
auto_takeoff: true          # simulation: the runner arms and takes off by itself (never on a real robot)
                            # On the real robot the PILOT takes off (auto_takeoff: false).
takeoff_altitude: 2.5       # m above the take-off point, used only with auto_takeoff

transit:                    # on `prepare`: fly from where the pilot left the robot to the plan's start
  speed: 0.5                # m/s, cruise speed of the straight-line transit
  accel: 0.5                # m/s², peak acceleration (jerk-limited ramps at both ends)
  yaw_rate_deg: 30          # deg/s, yaw turn rate towards the start yaw
  arrive_radius: 0.3        # m, within this of the start position the robot is "ready"
  arrive_yaw_deg: 10        # deg, and within this of the start yaw
  timeout_margin: 15        # s beyond the planned transit time before giving up (abort)
  offboard_timeout: 3       # s for PX4 to report OFFBOARD after the runner first asked (retried meanwhile; else abort)
  offboard_warmup: 1.2      # s of setpoints before asking for OFFBOARD (PX4 wants > 1 s of stream)
  offboard_retry: 0.5       # s between requests while PX4 refuses (TEMPORARILY_REJECTED)
  start_skew: 1.5           # s: the two transits are checked for start delays up to this (separation)
  ready_timeout: 120        # s in ready (at the start pose) without a start: then HOLD (abort)
  peer_join_timeout: 3      # s: a new run (prepare after a finished or aborted one) aborts unless the
                            # other robot leaves its finished/aborted state within this

limits:
  correction:               # shape visual-servoing corrections added to the planned position
    max: 0.5                # m, largest correction ever applied
    rate_max: 0.3           # m/s, fastest change of the applied correction
    stale_after: 0.5        # s; an older correction decays back to zero at rate_max
  geofence:                 # the robot must stay inside; leaving it (or a setpoint leaving it) aborts
    box: {min: [-20.0, -20.0], max: [20.0, 20.0]}    # x, y limits in W, metres
    # polygon: [[-20, -20], [20, -20], [20, 20], [-20, 20]]   # instead of box: any simple polygon
    z_min: 0.4              # m, floor (above the water / ground at the base's height)
    z_max: 15.0             # m, ceiling
  min_separation: 0.8       # m, the two robots closer than this abort (3-D distance): X500 frames with
                            # 10" props span ~0.61 m, so 0.8 m leaves ~0.2 m between the props
  max_speed: 2.0            # m/s, fastest this vehicle is asked to fly: the plan's samples and feed-forward,
                            # and the setpoint guard (no setpoint further from the last one than
                            # (max_speed + correction.rate_max) x period + setpoint_tolerance)
  max_accel: 4.0            # m/s², largest acceleration between the plan's samples
  setpoint_tolerance: 0.02  # m added to the setpoint guard's step
  datum_tolerance: 10.0     # m: prepare/start are refused when world_origin.alt_m and the vehicle's EKF
                            # origin altitude (both AMSL) differ by more (a wrong datum puts every setpoint off)
  takeover_distance: 1.0    # m: the first setpoint when the runner takes control at most this far from the
                            # vehicle (else abort): a frame or origin error shows here, not as a dash
  plan:                     # a plan is refused (push fails naming the rule and the time) unless it keeps
                            # these; every rule is listed in mission/plan_rules.py and the README
    separation_margin: 0.15 # m the planned separation keeps above min_separation (tracking, the servo's
                            # corrections and the transit's overshoot eat into it; the scenarios plan 1.0 m)
    slack_margin: 0.1       # m the planned separation keeps below the rope's length (a taut rope is a failure)
    velocity_tolerance: 0.1 # m/s (+10 %): the feed-forward velocity vs the planned positions' differences
    hook_tolerance: 0.03    # m: the hook reference vs the robots' attachment points and the rope model
  tracking_error:           # distance between the robot and its setpoint
    max: 1.0                # m ...
    duration: 2.0           # ... exceeded continuously for this long aborts
  battery_min_percent: 30   # % remaining; below it the run aborts and prepare/start are refused
  gps_fix_min: fix_3d       # fix_2d, fix_3d, fix_dgps, rtk_float, rtk_fixed; below it: abort / refuse
  peer_timeout:             # robot 2 silent (liveliness lost or no pose)
    freeze_after: 0.3       # s: corrections freeze (held) at once
    abort_after: 0.8        # s without an authenticated pose from the peer: both abort (hold). The bound on
                            # detecting a dead peer whatever an attacker forges (liveliness proves nothing)
    lost_abort_after: 0.3   # s after the peer's liveliness is lost (its session ended: a crash or kill is
                            # seen at once, a frozen peer within the link lease, 1 s): both abort (hold)
  clock_skew_max: 0.05      # s; start is refused (and a flight aborted) when the robots' clocks disagree by
                            # more (measured symmetrically from the poses: both robots see the same figure)
  start_commit_s: 0.5       # s after t0: a robot executing whose peer is not seen executing by then aborts
  start_lead_max: 30        # s; a start time t0 further ahead than this is refused (so is one already past)
  telemetry_timeout: 1.0    # s without a position from the autopilot = autopilot lost (abort)

log_dir: ../out/logs         # one MCAP flight log per run is written here (open it in Foxglove)

camera:                     # RGB-D source for the rope perception (robot 1 only)
  source: synthetic         # realsense, recorded (replay a .npz), synthetic (simulation) or none
  worker: process           # where camera + estimator run: process (a child process: the
                            # 50 Hz setpoint loop keeps its timing) or thread (in the runner)

servo:                      # shape visual-servoing controller (mission/servo.py)
  enabled: true             # false: fly the plan without corrections
  k_c: 0.5                  # 1/s, proportional gain (decay rate of the shape error)
  k_i: 0.05                 # 1/s², integral gain
  v_rel_max: 0.3            # m/s, bound on the relative correction velocity
  dp_max: 0.5               # m, bound on each robot's accumulated correction

perception:                 # rope estimator (perception/settings.py documents every key)
  rope_length: 2.8          # m, optional: the plan is the one source of the rope's constants (the estimator
                            # and the servo take them from the held plan); stated here, a plan for another
                            # rope is refused naming both values -- a check that this robot carries that rope
  weights:                  # trust in each source (the rope points locate A2; robot 2's GPS is a prior)
    depth_sigma: 0.01       # m, 1-σ of a rope point measured by robot 1's camera
    a2_sigma: 0.2          # m, 1-σ of A2 from robot 2's position: the simulated robot 2's GPS; RTK: 0.02-0.05
  synthetic: {width: 640, height: 480}   # the synthetic RGB-D camera
