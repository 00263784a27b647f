# paretochair daemon configuration: every key with its default and unit.
#
# Install as /etc/paretochair/paretochair.yaml; `paretochair run --config FILE` reads it.
# Unknown keys are refused; every error names this file and the key path. Relative paths
# are relative to this file. Angles are in degrees (keys ending in _deg). Nothing here may
# exceed the clinician's limits file named by `limits` (the daemon refuses, never clips).
# The documentation of each key is the field docstring in paretochair/daemon/config.py.
version: 1

# This chair's name in the Zenoh key space: paretochair/<chair_id>/...
chair_id: chair-1

# The clinician's limits file (required): speed, reverse, turn, acceleration and jerk
# caps, the smallest dead-band, and the policies of a set that may drive.
limits: limits.example.yaml

# The Pareto set file; null: manual only (the chair still drives, with the fault shown).
pareto_set: null
# HMAC key file: if set, the Pareto set must be signed with it.
set_key: null
# Preference selection rule: nearest (paper §4.4) or asf.
selector: nearest
# The e-stop latch and the tick recording live here (systemd's StateDirectory=).
state_dir: /var/lib/paretochair

# The CAN bus: any python-can interface (socketcan on the chair).
bus:
  interface: socketcan
  channel: can0
  bitrate: 500000          # bit/s; on SocketCAN the link sets it (paretochair-can0.service)
  filters: []
  receive_own_messages: false
  options: {}

# The authenticated profile for the e-stop, reset and command frames (SecOC-like,
# AES-CMAC, keys made with `paretochair can keygen`); null: E2E protection only.
#   auth: {key_files: [keys/estop_state.json, keys/estop_reset.json, keys/command.json],
#          trip_file: daemon-trip.json}
auth: null

# The chair: outline, laser, and what its motor controller does.
chair:
  footprint:
    circle: {radius: 0.3}  # m; or rectangle: {length: m, width: m}; centred on the axle
  laser:
    range: 4.0             # m; a free segment reports this
    fov_deg: 180.0         # centred on the heading
    segments: 5            # segment 0 is the rightmost
    mount: [0.2, 0.0]      # m, laser origin in the chair frame (x forward, y left)
  v_max: 0.6               # m/s the motor controller allows (a set must be evolved for it)
  omega_max_deg: 45.0      # deg/s
  accel_max: 0.5           # m/s², the motor controller's own limit (also when slowing)
  alpha_max_deg: 90.0      # deg/s²
  hold_decel: 2.0          # m/s², its hold ramp (drive_enable = 0, or no valid command)
  hold_alpha_decel_deg: 180.0  # deg/s²
  command_timeout: 0.2     # s without a valid command before it ramps down

# The safety envelope (policy-independent).
envelope:
  v_max: 0.6               # m/s forward cap; at most v_max ≤ hold_decel·(0.5 s − t_stale − T_cmd)
  v_reverse_max: 0.3       # m/s reverse cap inside the retrace buffer
  omega_max_deg: 45.0      # deg/s turn cap
  accel: 0.5               # m/s² command acceleration limit
  jerk: 2.0                # m/s³ command jerk limit
  alpha_deg: 90.0          # deg/s² command angular acceleration limit
  angular_jerk_deg: 720.0  # deg/s³ command angular jerk limit
  tip_max: 0.8             # m/s², largest |v·ω| against tipping
  blind_v_max: 0.15        # m/s, reversing / tail swing the sensors cannot see (joystick, manual only)
  blind_omega_max: 0.3     # rad/s, likewise
  stale_periods: 3         # an input is stale after this many of its DBC periods ...
  stale_margin: 0.01       # ... plus this, s
  policy_dwell: 2.0        # s between two changes of the active policy
  zones:
    margin: 0.05           # m kept between footprint and obstacle when stopped
    hysteresis: 0.05       # m the path must clear beyond the margin to end a zone stop
    comfort_decel: 0.5     # m/s² the slow-down zone plans with (at most chair.accel_max)
    inflation: 0.02        # m the footprint is grown by for obstacle checks
    bearing_step_deg: 2.0  # deg, sampling of a segment's window (worst-case bearing)
    path_step: 0.02        # m, resolution of the swept-path check
    lookahead: 1.2         # m of path checked ahead
    odometry_error: 0.1    # share of the distance driven added when ageing a reading
    memory_path: 1.5       # m driven before what left the view at its edges is forgotten
  retrace:
    length: 3.0            # m of path whose swept area is kept
    spacing: 0.05          # m between kept footprints
    tolerance: 0.02        # m a point may lie outside the kept footprints and still count
  mismatch:
    runaway_tolerance: 0.1         # m/s measured above expected: runaway ...
    runaway_omega_tolerance: 0.3   # rad/s, likewise for the turn rate ...
    runaway_time: 0.2              # ... for this long, s: stop and latch
    stall_tolerance: 0.15          # m/s measured below expected: stall or slip ...
    stall_time: 1.0                # ... for this long, s: stop
  battery:
    low_percent: 20        # % at or below which the caps are reduced
    low_factor: 0.5        # factor on the caps while low, or while the battery frame is stale

# Modes and the chair's buttons.
modes:
  start: manual            # manual or standby; authority is raised only at the chair
  shared_k: 0.5            # shared: the policy may change ω by at most k·ω_cap·|v_j|/v_max
  dead_band: 5.0           # % of full deflection treated as neutral (≥ the clinician's)
  profile_hold: 1.0        # s: holding the profile button this long at standstill cycles the mode
  resume_neutral: 0.5      # s of neutral stick before driving resumes after a stop
  presets:                 # the profile button's short press cycles these; the first is in force at start
    - {name: careful, target: {laps: 0.0, power_per_lap: 1.0}}
    - {name: fast, target: {laps: 1.0, power_per_lap: 0.0}}
    - {name: balanced, target: {laps: 0.5, power_per_lap: 0.5}}

# The e-stop latch: cleared only by the chair's reset key.
estop:
  reset_delay: 0.1         # s after the release before a reset press counts
  reset_min_hold: 0.2      # s the key must be held at least ...
  reset_max_hold: 5.0      # ... and at most (longer: reset_stuck)

loop:
  deadline: 0.005          # s after its due time a command counts as late

recorder:
  enabled: false           # record every tick's inputs and decisions
  path: ticks.pcrec        # relative to state_dir
  max_bytes: 200000000     # stop recording (with a fault) beyond this size

# The audit log: one JSON line per event (every preference and mode request with who,
# which session and what became of it; every stop with its reason; start, reload, exit).
audit:
  path: audit.jsonl        # relative to $LOGS_DIRECTORY (systemd: /var/log/paretochair), else to state_dir
  max_bytes: 4194304       # rotate before a file would grow beyond this (audit.jsonl.1, .2, ...)
  backups: 5               # rotated files kept

# Zenoh: the remote contract under paretochair/<chair_id>/ (README "Zenoh"). The default
# listens on loopback only; listening beyond it is refused unless tls, auth and acl are
# all set, and only on tls/ or quic/ endpoints. `paretochair run --zenoh-listen` overrides
# listen (with the same check). Changing this section needs a restart.
zenoh:
  mode: peer               # peer | router | client (client: connect to a router)
  listen: [tcp/127.0.0.1:7447]
  connect: []              # other nodes (a client's router); beyond loopback only tls/ or quic/
  tls: null                # {root_ca_certificate: CA.pem, certificate: chair.pem, private_key: chair.key, mtls: true}
  auth: null               # {dictionary_file: users.txt}: user:password lines the listener accepts
  acl: null                # {users: [alice], viewers: [family]}: who may set its own preference/mode, who may only read
  request_rate: 20.0       # messages/s per connection Zenoh lets through on preference/* and on mode/*
  max_message_bytes: 65536 # larger messages on the chair's keys are dropped before Python
  max_sessions: 32         # remote sessions at once
  status_period: 0.25      # s: status published at least this often (>= 2 Hz) ...
  status_min_interval: 0.05  # ... and on every change, changes closer than this coalesced (s)
